"""Training samples for ViVLA from expert-agent pairs, latent labels and the episode stores.

A sample is a pure function of (seed, step, index in batch): a resumed run draws
exactly the samples an uninterrupted one would. Only pairs of the requested
split are used (``seen`` for training: no episode of an unseen task is ever a
training input); post-training also restricts the agent's embodiment.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from vivla.data import schema
from vivla.data.pairs import EPISODES_FILE, PAIRS_FILE
from vivla.data.store import EpisodeStore
from vivla.latent.label import read_labels
from vivla.models.vivla.configuration_vivla import ViVLAConfig
from vivla.models.vivla.processing_vivla import PolicySample, sample_video_frames


@dataclass(frozen=True)
class SampleMix:
    """Probabilities of the auxiliary sample kinds (the rest are full samples)."""

    reasoning: float = 0.4       # expert latent actions only (the paper's 0.4)
    no_video: float = 0.1        # the expert video removed (seen tasks work without one)
    localisation: float = 0.1    # where in the video is the agent's observation?

    def __post_init__(self) -> None:
        if min(self.reasoning, self.no_video, self.localisation) < 0 or \
                self.reasoning + self.no_video + self.localisation > 1:
            raise ValueError(f"sample mix probabilities must be >= 0 and sum to <= 1: {self}")

    def draw(self, rng: np.random.Generator) -> str:
        u = rng.random()
        for kind, p in (("reasoning", self.reasoning), ("no_video", self.no_video),
                        ("localisation", self.localisation)):
            if u < p:
                return kind
            u -= p
        return "full"


class PairDataset:
    """Expert-agent pairs of one split, with frames, actions and latent codes on demand."""

    def __init__(self, root: Path, pairs_dir: str, labels_dir: str, config: ViVLAConfig,
                 image_key: str, horizon: int, fps: float, split: str = "seen",
                 agent_embodiments: list[str] | None = None,
                 holdout_init_states: list[int] | None = None, holdout: bool = False,
                 state_key: str = schema.STATE_KEY, random_shift_px: int = 0,
                 store_cache_files: int | None = None, wrist_image_key: str | None = None):
        """``holdout_init_states``: training (``holdout=False``) drops every pair whose agent
        OR expert episode starts from one of these init states, so a held-out scene is never a
        training input; ``holdout=True`` keeps the pairs whose agent starts from one.
        ``store_cache_files``: data files each store keeps read (None: all of them).
        ``wrist_image_key``: the wrist camera's column, read for a model with ``wrist_view``."""
        if config.wrist_view and not wrist_image_key:
            raise ValueError("the model reads a wrist view (wrist_view) but no wrist_image_key "
                             "names the stores' wrist camera column")
        path = root / pairs_dir / PAIRS_FILE
        if not path.exists():
            raise FileNotFoundError(f"{path}: missing; run the `pairs` stage first")
        pairs = pd.read_parquet(path)
        pairs = pairs[pairs.split == split]
        if agent_embodiments:
            pairs = pairs[pairs.agent_embodiment.isin(agent_embodiments)]
        if holdout_init_states or holdout:
            init = pd.read_parquet(root / pairs_dir / EPISODES_FILE).init_state_index.to_numpy()
            held = np.isin(init, holdout_init_states or [])
            agent_held = held[pairs.agent_row.to_numpy()]
            pairs = pairs[agent_held if holdout else ~(agent_held | held[pairs.expert_row.to_numpy()])]
        what = (f"{split!r} pairs" + (f" with agent embodiment in {agent_embodiments}"
                                      if agent_embodiments else "")
                + (f" whose agent starts from init states {holdout_init_states}" if holdout else
                   f" outside init states {holdout_init_states}" if holdout_init_states else ""))
        if pairs.empty:
            raise ValueError(f"{path}: no {what}")
        self.description = what
        self.pairs = pairs.reset_index(drop=True)
        self.root, self.config, self.image_key = root, config, image_key
        self.horizon, self.fps = horizon, fps
        self.state_key, self.random_shift_px = state_key, random_shift_px
        self.wrist_image_key = wrist_image_key
        self.store_cache_files = store_cache_files
        self.labels = read_labels(root / labels_dir)
        self.stores: dict[str, EpisodeStore] = {}
        self._instructions: dict[tuple[str, int], str] = {}
        for (store, ep) in set(zip(self.pairs.expert_store, self.pairs.expert_episode, strict=True)) | \
                set(zip(self.pairs.agent_store, self.pairs.agent_episode, strict=True)):
            if (store, int(ep)) not in self.labels:
                raise KeyError(f"{root / labels_dir}: no latent labels for episode {ep} of "
                               f"{store}; rerun `lat_label`")

    def __len__(self) -> int:
        return len(self.pairs)

    def store(self, name: str) -> EpisodeStore:
        if name not in self.stores:
            # Samples draw episodes at random over the whole store: with fewer data files
            # cached than it has, most samples re-read (decompress) a ~100 MB file.
            self.stores[name] = EpisodeStore(self.root / name, cache_files=self.store_cache_files)
        return self.stores[name]

    def instruction(self, store: str, ep: int) -> str:
        key = (store, ep)
        if key not in self._instructions:
            self._instructions[key] = self.store(store).episode_meta(ep)["tasks"][0]
        return self._instructions[key]

    def expert_video(self, store: str, ep: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frames (F, H, W, 3), seconds (F,), expert codes (video_latents, l_z))."""
        s = self.store(store)
        codes = self.labels[(store, ep)]
        length = len(codes) + self.horizon
        idx = sample_video_frames(length, self.config.video_frames)
        frames = s.read_frames(ep, self.image_key, idx)
        anchors = np.linspace(0, len(codes) - 1, self.config.video_latents).round().astype(int)
        return frames, idx / self.fps, codes[anchors]

    def agent_state(self, store: str, ep: int, t: int) -> np.ndarray | None:
        """The proprioceptive state at frame t (robot units), if the model reads one."""
        if not self.config.state_dim:
            return None
        state = self.store(store).read_vectors(ep, self.state_key, [t])[0]
        if state.shape != (self.config.state_dim,):
            raise ValueError(f"{self.root / store}: {self.state_key!r} has {state.shape[0]} values, "
                             f"the model's state_dim is {self.config.state_dim}")
        return state

    def agent_step(self, store: str, ep: int, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(observation (H, W, 3), or (2, H, W, 3) with the wrist view; agent codes
        (agent_latents, l_z); actions (chunk, 7) raw; mask)."""
        c = self.config
        s = self.store(store)
        codes = self.labels[(store, ep)]
        length = len(codes) + self.horizon
        obs = s.read_frames(ep, self.image_key, [t])[0]
        if c.wrist_view:
            obs = np.stack([obs, s.read_frames(ep, self.wrist_image_key, [t])[0]])
        steps = np.minimum(t + self.horizon * np.arange(c.agent_latents), len(codes) - 1)
        idx = np.arange(t, t + c.action_chunk)
        mask = (idx < length).astype(np.float32)
        actions = s.read_vectors(ep, schema.ACTION_KEY, np.minimum(idx, length - 1))
        if schema.PERTURBED_KEY in s.features:
            # Action t + j is a target from frame t only if the stored actions t .. t + j - 1
            # were the ones sent: after a recovery push the trajectory left them.
            pushed = s.read_vectors(ep, schema.PERTURBED_KEY, np.minimum(idx, length - 1))[:, 0]
            mask[1:] *= np.cumsum(pushed[:-1]) == 0
        return obs, codes[steps], actions, mask

    def sample(self, rng: np.random.Generator, mix: SampleMix, action_mean: np.ndarray,
               action_std: np.ndarray, kind: str | None = None, pair: int | None = None) -> PolicySample:
        row = self.pairs.iloc[int(rng.integers(len(self.pairs))) if pair is None else pair]
        kind = kind or mix.draw(rng)
        a_store, a_ep = row.agent_store, int(row.agent_episode)
        n_codes = len(self.labels[(a_store, a_ep)])
        t = int(rng.integers(n_codes))
        obs, agent_codes, actions, mask = self.agent_step(a_store, a_ep, t)
        if self.random_shift_px:
            obs = (random_shift(obs, self.random_shift_px, rng) if obs.ndim == 3 else
                   np.stack([random_shift(view, self.random_shift_px, rng) for view in obs]))
        video = times = expert_codes = None
        if kind != "no_video":
            video, times, expert_codes = self.expert_video(row.expert_store, int(row.expert_episode))
        insert = None
        if kind == "localisation":
            # The agent's progress through its episode, as a group index of the expert video.
            groups = self.config.video_frames // 2
            insert = int(round(t / max(n_codes - 1, 1) * groups))
        return PolicySample(observation=obs, instruction=self.instruction(a_store, a_ep),
                            video=video, video_times=times, kind=kind, expert_codes=expert_codes,
                            agent_codes=agent_codes,
                            actions=(actions - action_mean) / action_std, action_mask=mask,
                            insert_group=insert, state=self.agent_state(a_store, a_ep, t))

    def agent_episodes(self) -> list[tuple[str, int]]:
        return sorted({(s, int(e)) for s, e in zip(self.pairs.agent_store, self.pairs.agent_episode,
                                                  strict=True)})

    def vector_stats(self, key: str = schema.ACTION_KEY) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std of a vector column (actions, gripper included) over the agent episodes."""
        vals = np.concatenate([self.store(s).read_vectors(e, key) for s, e in self.agent_episodes()])
        return vals.mean(0), np.maximum(vals.std(0), 1e-3)

    def action_stats(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vector_stats(schema.ACTION_KEY)

    def state_stats(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vector_stats(self.state_key)

    def instructions(self) -> list[str]:
        eps = set(zip(self.pairs.agent_store, self.pairs.agent_episode, strict=True)) | \
            set(zip(self.pairs.expert_store, self.pairs.expert_episode, strict=True))
        return sorted({self.instruction(s, int(e)) for s, e in eps})


def random_shift(frame: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """The frame moved by up to ``pad`` px each way (edge-replicated), DrQ's augmentation."""
    h, w = frame.shape[:2]
    padded = np.pad(frame, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    dy, dx = rng.integers(0, 2 * pad + 1, size=2)
    return padded[dy: dy + h, dx: dx + w]


def step_rng(seed: int, step: int, item: int) -> np.random.Generator:
    return np.random.default_rng([seed, step, item])
