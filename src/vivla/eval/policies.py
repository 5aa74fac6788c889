"""The policies ``eval_libero`` can drive: the trained ViVLA, and two harness checks.

- ``vivla``: ``vivla.policy.load_policy(model_folder)`` (imported lazily) returns a
  ``BatchPolicy``.
- ``scripted``: the privileged scripted demonstrator, run inside each worker next
  to its simulator (``ScriptedWorkerPolicy``); a working harness reproduces its
  known success rate (libero_object: 300/300 in bench/demonstrator_success.py).
- ``random``: uniform random actions (``RandomPolicy``); a working harness gives
  about 0%.
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vivla.config import DemoNoiseParams, EvalPolicyParams


class PolicyLoadError(RuntimeError):
    """The configured policy cannot be built; the message names the field and value."""


class RandomPolicy:
    """Uniform random arm deltas in [-1, 1] and a random open / close gripper, per slot.

    Each episode draws from its own generator (``seed_episode``), so a trial's
    actions do not depend on which slot or in which order it ran.
    """

    def __init__(self, chunk_size: int = 1, seed: int = 0):
        self.chunk_size = chunk_size
        self.seed = seed
        self._rngs: dict[int, np.random.Generator] = {}

    def seed_episode(self, slot: int, seed: int) -> None:
        self._rngs[slot] = np.random.default_rng(zlib.crc32(f"{self.seed}/{seed}".encode()))

    def reset(self, slot: int, expert_video: np.ndarray | None, instruction: str | None) -> None:
        self._rngs.setdefault(slot, np.random.default_rng(self.seed + slot))

    def act(self, observations: dict[int, Any]) -> dict[int, np.ndarray]:
        out = {}
        for slot in observations:
            rng = self._rngs[slot]
            arm = rng.uniform(-1.0, 1.0, (self.chunk_size, 6))
            grip = rng.choice([-1.0, 1.0], (self.chunk_size, 1))
            out[slot] = np.concatenate([arm, grip], axis=1).astype(np.float32)
        return out


@dataclass(frozen=True)
class ScriptedWorkerPolicy:
    """The scripted demonstrator as an in-worker policy (it reads the live simulator).

    Its noise is the demos stage's default (``DemoNoiseParams()``) drawn from the
    trial's seed, so a trial is reproducible.
    """

    noise: DemoNoiseParams = DemoNoiseParams()
    chunk_size: int = 1

    def controller(self, env: Any, seed: int) -> Callable[[dict[str, Any]], np.ndarray]:
        from vivla.sim.scripted import ScriptedDemonstrator

        demo = ScriptedDemonstrator(env, self.noise, np.random.default_rng(seed))
        demo.reset()  # plans from the simulator state right after the trial's reset
        return lambda obs: demo.act()


def make_policy(p: EvalPolicyParams, root: Path, seed: int = 0):
    """The policy of ``eval.policy``: a ``BatchPolicy`` or an ``InWorkerPolicy``."""
    if p.kind == "random":
        return RandomPolicy(p.chunk_size, seed)
    if p.kind == "scripted":
        return ScriptedWorkerPolicy(chunk_size=p.chunk_size)
    folder = root / p.model
    if not folder.exists():
        raise PolicyLoadError(f"eval.policy.model: {folder} does not exist (policy kind 'vivla' "
                              "needs a trained model folder)")
    try:
        import vivla.policy as policy_pkg
    except ImportError as err:
        raise PolicyLoadError(f"eval.policy.kind 'vivla': cannot import vivla.policy ({err})") from err
    load = getattr(policy_pkg, "load_policy", None)
    if load is None:
        raise PolicyLoadError("eval.policy.kind 'vivla' needs vivla.policy.load_policy(path) -> "
                              "BatchPolicy, which this checkout does not define")
    return load(folder, actions_per_call=p.actions_per_call, binarize_gripper=p.binarize_gripper)


def policy_fingerprint(p: EvalPolicyParams, root: Path) -> str:
    """What identifies the policy's behaviour: its params, and for vivla the model's files."""
    digest = hashlib.sha256(p.model_dump_json().encode())
    if p.kind == "vivla" and p.model:
        folder = root / p.model
        files = sorted(f for f in folder.rglob("*") if f.is_file()) if folder.is_dir() else []
        for f in files:
            digest.update(str(f.relative_to(folder)).encode() + b"\0")
            with f.open("rb") as fh:
                for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                    digest.update(block)
    elif p.kind == "scripted":
        from vivla.data.sources.scripted_demos import demo_code_fingerprint

        digest.update(demo_code_fingerprint().encode())
    return digest.hexdigest()[:16]
