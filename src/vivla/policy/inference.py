"""The ViVLA policy as a `BatchPolicy`: load a folder, reset with an expert video, act.

The expert video and the instruction are fixed for an episode, so ``reset``
encodes the video prefix once (its key/value cache) and every ``act`` runs only
the observation, the instruction and the answer on top of it; episodes with the
same prefix layout are batched into one forward.

Execution follows LIBERO peers (ACT, OpenVLA-OFT): of each predicted chunk only
the first ``actions_per_call`` actions run before the policy re-plans (receding
horizon), and the gripper command is binarised to -1 / +1 (the demonstrations'
gripper is binary; a regressed value near 0 would half-close it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vivla.models.vivla import SequenceBuilder, ViVLAForActionPrediction, load_tokenizer
from vivla.models.vivla.decoding import Prefix, encode_prefix, parallel_decode, token_by_token
from vivla.models.vivla.processing_vivla import sample_video_frames
from vivla.policy.interface import Observation

DEFAULT_CAMERA = "agentview"
DEFAULT_WRIST_CAMERA = "robot0_eye_in_hand"


class ViVLAPolicy:
    def __init__(self, model: ViVLAForActionPrediction, tokenizer, fps: float = 20.0,
                 camera: str = DEFAULT_CAMERA, actions_per_call: int | None = None,
                 binarize_gripper: bool = True, wrist_camera: str = DEFAULT_WRIST_CAMERA):
        chunk = model.config.action_chunk
        if actions_per_call is not None and not 1 <= actions_per_call <= chunk:
            raise ValueError(f"actions_per_call must be in [1, {chunk}] (the model's action_chunk), "
                             f"got {actions_per_call}")
        self.actions_per_call = actions_per_call or chunk
        self.binarize_gripper = binarize_gripper
        self.model = model.eval()
        self.builder = SequenceBuilder(model.config, tokenizer)
        self.fps, self.camera = fps, camera
        # the observation's cameras, in the order the model was trained on
        self.cameras = (camera, wrist_camera) if model.config.wrist_view else (camera,)
        self._episodes: dict[int, tuple[Prefix, str | None]] = {}
        self.last_output = None

    @classmethod
    def from_pretrained(cls, folder: str | Path, **kwargs) -> ViVLAPolicy:
        folder = Path(folder)
        if (folder / "merged" / "config.json").exists():   # a posttrain output folder
            folder = folder / "merged"
        if not (folder / "config.json").exists():
            raise FileNotFoundError(f"{folder}: not a ViVLA model folder (no config.json)")
        return cls(ViVLAForActionPrediction.from_pretrained(folder), load_tokenizer(folder), **kwargs)

    def reset(self, slot: int, expert_video: np.ndarray | None, instruction: str | None) -> None:
        video = times = None
        if expert_video is not None:
            idx = sample_video_frames(len(expert_video), self.model.config.video_frames)
            video, times = expert_video[idx], idx / self.fps
        with torch.no_grad():
            self._episodes[slot] = (encode_prefix(self.model, self.builder, video, times), instruction)

    def _state(self, observation: Observation) -> np.ndarray | None:
        if not self.model.config.state_dim:
            return None
        if "state" not in observation:
            raise KeyError("the policy reads the proprioceptive state; the observation has none")
        return np.asarray(observation["state"], dtype=np.float32)

    def _execute(self, chunk: np.ndarray) -> np.ndarray:
        """The part of a predicted chunk that runs before re-planning, gripper binarised."""
        chunk = np.array(chunk[: self.actions_per_call], dtype=np.float32)
        if self.binarize_gripper:
            chunk[:, -1] = np.where(chunk[:, -1] >= 0.0, 1.0, -1.0)
        return chunk

    def _frame(self, observation: Observation) -> np.ndarray:
        """The model's observation: (H, W, 3), or (2, H, W, 3) static and wrist camera."""
        images = observation["images"] if "images" in observation else observation
        missing = [c for c in self.cameras if c not in images]
        if missing:
            raise KeyError(f"observation has no camera {missing[0]!r} (the policy reads "
                           f"{list(self.cameras)}); cameras: {sorted(images)}")
        if len(self.cameras) == 1:
            return images[self.camera]
        return np.stack([images[c] for c in self.cameras])

    def act(self, observations: dict[int, Observation]) -> dict[int, np.ndarray]:
        missing = [s for s in observations if s not in self._episodes]
        if missing:
            raise KeyError(f"slots {missing} were never reset")
        groups: dict[tuple[int, bool], list[int]] = {}
        for slot in observations:
            p = self._episodes[slot][0]
            groups.setdefault((p.length, p.with_video), []).append(slot)
        out: dict[int, np.ndarray] = {}
        for slots in groups.values():
            prefixes = [self._episodes[s][0] for s in slots]
            if self.model.config.decoding == "autoregressive":
                results = [token_by_token(self.model, self.builder, p, self._frame(observations[s]),
                                          self._episodes[s][1], self._state(observations[s]))
                           for s, p in zip(slots, prefixes, strict=True)]
                actions = [r.actions[0] for r in results]
            else:
                r = parallel_decode(self.model, self.builder, prefixes,
                                    [self._frame(observations[s]) for s in slots],
                                    [self._episodes[s][1] for s in slots],
                                    [self._state(observations[s]) for s in slots])
                self.last_output = r
                actions = list(r.actions)
            out.update({s: self._execute(a) for s, a in zip(slots, actions, strict=True)})
        return out


def load_policy(folder: str | Path, **kwargs) -> ViVLAPolicy:
    """The evaluation harness's entry point for a trained ViVLA folder."""
    return ViVLAPolicy.from_pretrained(folder, **kwargs)
