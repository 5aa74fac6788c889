"""Waypoint phases, the unit every primitive yields, and the per-episode plan context."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vivla.config import DemoNoiseParams
from vivla.sim.scripted.scene import GRIP_OPEN, Scene

Target = Callable[[], tuple[np.ndarray, np.ndarray]]


@dataclass
class Phase:
    """Track a (possibly moving) waypoint with a fixed gripper command until reached."""

    name: str
    target: Target                 # () -> (grip-site position, orientation matrix)
    gripper: float
    tol: float = 0.01              # position tolerance (m) to finish
    speed: float = 0.85            # max |arm action| component
    min_steps: int = 0
    max_steps: int = 60
    until: Callable[[], bool] | None = None   # alternative finish condition
    settle: float | None = None    # also require eef speed below this (m/step) to finish
    align_xy: float | None = None  # hold height while the horizontal error exceeds this (m)
    steps: int = 0


@dataclass
class EpisodeParams:
    """Per-episode randomness, drawn at reset."""

    speed: float
    rng: np.random.Generator
    noise: DemoNoiseParams

    def approach_offset(self, horizontal_only: bool = False) -> np.ndarray:
        s = self.noise.approach_offset_m
        off = np.clip(self.rng.normal(0.0, s, 3), -2.5 * s, 2.5 * s) if s > 0 else np.zeros(3)
        if horizontal_only:
            off[2] = 0.0
        return off


@dataclass
class PlanContext:
    scene: Scene
    params: EpisodeParams
    failures: list[str] = field(default_factory=list)


RELEASE_MIN_STEPS = 6   # the fingers open for at least this long
RELEASE_MAX_STEPS = 20  # the opening fingers' longest wait for the object to come free


def release(scene: Scene, obj: str, at: np.ndarray, rot: np.ndarray) -> Phase:
    """Open the fingers where the hand is until the object no longer touches the gripper
    (libero_object/2: a bottle's neck on a finger pad rose with the retreating hand after the
    6 steps the release used to have)."""
    return Phase("release", lambda: (at, rot), GRIP_OPEN, tol=0.0, min_steps=RELEASE_MIN_STEPS,
                 max_steps=RELEASE_MAX_STEPS, until=lambda: not scene.gripper_touches(obj))
