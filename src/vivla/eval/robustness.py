"""The robustness conditions' inputs: expert videos re-rendered under a condition's scene
changes, and a picture of what each condition looks like.

MuJoCo is deterministic: replaying a scripted episode's actions from its init state and
seed reproduces its stored frames bit for bit (measured on Panda and UR5e episodes of
libero_object). Camera, light and texture edits change no physics, so every replay is
checked against the stored proprioceptive states; a replay that drifts is an error, not a
silently different demonstration. The videos are rendered once per condition and episode
before the trials start and kept beside the trial records (a rerun reuses them).
"""

from __future__ import annotations

import io
import re
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vivla.atomic import atomic_file, write_bytes_atomic
from vivla.config import SimParams, params_hash
from vivla.data import schema
from vivla.data.store import EpisodeStore
from vivla.eval.protocol import Expert, Trial
from vivla.sim.env import EnvSpec, LiberoEnv
from vivla.sim.variations import SceneEdit

REPLAY_TOLERANCE = 1e-4   # max |state difference| between a replay and its stored episode


class ReplayError(RuntimeError):
    """A stored episode cannot be replayed faithfully (names the store and episode)."""


def slug(name: str) -> str:
    """A store path as a file-name part."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def condition_seed(base: int, condition: str) -> int:
    """Seed of a condition's expert-side edit: one scene per condition (lighting noise
    included), the same for every trial, so the condition is one fixed variant."""
    return zlib.crc32(f"{base}/robustness/{condition}".encode())


def replay(env: LiberoEnv, store: EpisodeStore, episode_index: int, camera: str,
           settle_steps: int, edit: SceneEdit | None = None) -> np.ndarray:
    """The episode's ``camera`` frames, replayed under ``edit``: (T, H, W, 3) uint8."""
    meta = store.episode_meta(episode_index)
    where = f"{store.root}, episode {episode_index}"
    init = int(meta["vivla/init_state_index"])
    if init < 0:
        raise ReplayError(f"{where}: no init state (vivla/init_state_index = -1), "
                          "so it cannot be replayed")
    actions = store.read_vectors(episode_index, schema.ACTION_KEY)
    stored = store.read_vectors(episode_index, schema.STATE_KEY)
    obs = env.reset(init_state_index=init, seed=int(meta["vivla/seed"]),
                    settle_steps=settle_steps, edit=edit)
    frames, states = [], []
    for action in actions:
        frames.append(obs["images"][camera])
        states.append(obs["state"])
        obs, _ = env.step(action)
    drift = float(np.abs(np.asarray(states) - stored).max()) if len(states) else 0.0
    if drift > REPLAY_TOLERANCE:
        raise ReplayError(f"{where}: the replay drifts from the stored states by {drift:.2e} "
                          f"(tolerance {REPLAY_TOLERANCE:g}); the episode was not recorded "
                          "with this simulator and params")
    return np.stack(frames)


class RenderedExperts:
    """Re-rendered expert videos of the robustness conditions, cached in ``folder``."""

    def __init__(self, root: Path, folder: Path, sim: SimParams, camera: str, seed: int):
        self.root, self.folder, self.sim = Path(root), Path(folder), sim
        self.camera, self.seed = camera, seed
        self._stores: dict[str, EpisodeStore] = {}

    @staticmethod
    def needed(trial: Trial) -> bool:
        return (trial.expert is not None and trial.robustness is not None
                and trial.robustness.changes_expert)

    def path(self, trial: Trial) -> Path:
        e = trial.expert
        return (self.folder / f"{trial.condition}-{params_hash(trial.robustness)}"
                / f"{slug(e.store)}-e{e.episode_index:05d}.npz")

    def edit(self, trial: Trial) -> SceneEdit:
        return SceneEdit(trial.robustness, "expert", condition_seed(self.seed, trial.condition))

    def store(self, expert: Expert) -> EpisodeStore:
        if expert.store not in self._stores:
            self._stores[expert.store] = EpisodeStore(self.root / expert.store)
        return self._stores[expert.store]

    def spec(self, trial: Trial) -> EnvSpec:
        return EnvSpec(trial.suite, trial.task_index, robot=trial.expert.embodiment,
                       cameras=(self.camera,), image_size=self.sim.image_size,
                       control_freq=self.sim.control_freq, render_backend=self.sim.render_backend)

    def prepare(self, trials: Iterable[Trial]) -> dict[str, str]:
        """Render every missing video the trials need (one simulator per task and robot).
        Returns, per trial key, why its video cannot be made (a replay that drifts): such a
        trial is skipped with that reason, the others run."""
        todo: dict[Path, list[Trial]] = {}
        for t in trials:
            if self.needed(t) and not self.path(t).exists():
                todo.setdefault(self.path(t), []).append(t)
        by_env: dict[EnvSpec, list[tuple[Path, list[Trial]]]] = {}
        for path, ts in todo.items():
            by_env.setdefault(self.spec(ts[0]), []).append((path, ts))
        bar = tqdm(total=len(todo), desc="eval_libero (expert videos re-rendered)", unit="video",
                   disable=not todo)
        failed: dict[str, str] = {}
        for spec, jobs in by_env.items():
            with LiberoEnv(spec) as env:
                for path, ts in jobs:
                    t = ts[0]
                    try:
                        frames = replay(env, self.store(t.expert), t.expert.episode_index,
                                        self.camera, self.sim.settle_steps, self.edit(t))
                    except ReplayError as err:
                        failed.update({u.key: f"condition {t.condition}: {err}" for u in ts})
                    else:
                        with atomic_file(path, suffix=".npz") as tmp:
                            np.savez_compressed(tmp, frames=frames)
                    bar.update()
        bar.close()
        return failed

    def video(self, trial: Trial) -> np.ndarray:
        path = self.path(trial)
        if not path.exists():
            raise FileNotFoundError(f"{path}: the re-rendered expert video of {trial.key} is "
                                    "missing (RenderedExperts.prepare renders it)")
        with np.load(path, allow_pickle=False) as f:
            return f["frames"]


class Simulators:
    """One ``LiberoEnv`` per spec, built on first use and closed together."""

    def __init__(self):
        self._envs: dict[EnvSpec, LiberoEnv] = {}

    def __call__(self, spec: EnvSpec) -> LiberoEnv:
        if spec not in self._envs:
            self._envs[spec] = LiberoEnv(spec)
        return self._envs[spec]

    def __enter__(self) -> Simulators:
        return self

    def __exit__(self, *exc) -> None:
        for env in self._envs.values():
            env.close()


def first_frames(trial: Trial, agent_spec: EnvSpec, camera: str, settle_steps: int,
                 expert_frame: np.ndarray | None, rendered: RenderedExperts,
                 simulators: Simulators) -> dict[str, np.ndarray]:
    """What a trial's condition looks like, as first frames: the expert video's (and under a
    robustness condition's expert-side changes) and the agent's (and under its layout)."""
    r = trial.robustness
    out: dict[str, np.ndarray] = {}
    if expert_frame is not None:
        out["expert video"] = expert_frame
    if rendered.needed(trial):
        meta = rendered.store(trial.expert).episode_meta(trial.expert.episode_index)
        obs = simulators(rendered.spec(trial)).reset(
            init_state_index=int(meta["vivla/init_state_index"]), seed=int(meta["vivla/seed"]),
            settle_steps=settle_steps, edit=rendered.edit(trial))
        out["expert video, " + trial.condition] = obs["images"][rendered.camera]
    env = simulators(agent_spec)
    out["agent"] = env.reset(init_state_index=trial.trial, seed=trial.seed,
                             settle_steps=settle_steps)["images"][camera]
    if r is not None and r.changes_agent:
        out["agent, " + trial.condition] = env.reset(
            init_state_index=None if trial.resamples_layout else trial.trial,
            seed=trial.seed, settle_steps=settle_steps,
            edit=SceneEdit(r, "agent", trial.seed))["images"][camera]
    return out


def condition_sheet(rows: dict[str, dict[str, np.ndarray]], out: str | Path,
                    thumb: int = 160) -> Path:
    """A PNG: one row per condition, its first frames side by side, each labelled."""
    from PIL import Image, ImageDraw

    label_h, gap = 16, 6
    width = max([len(frames) for frames in rows.values()] + [1]) * (thumb + gap)
    sheet = Image.new("RGB", (width, max(len(rows), 1) * (thumb + 2 * label_h)), "white")
    draw = ImageDraw.Draw(sheet)
    if not rows:
        draw.text((2, 2), "no trial to run", fill="black")
    for r, (condition, frames) in enumerate(rows.items()):
        y = r * (thumb + 2 * label_h)
        draw.text((2, y + 1), condition, fill="black")
        for c, (label, frame) in enumerate(frames.items()):
            x = c * (thumb + gap)
            draw.text((x + 2, y + label_h + 1), label, fill="gray")
            sheet.paste(Image.fromarray(frame).resize((thumb, thumb), Image.BILINEAR),
                        (x, y + 2 * label_h))
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    return write_bytes_atomic(out, buf.getvalue())
