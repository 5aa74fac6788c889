"""Running one demo: reset to a LIBERO init state and record the demonstrator's episode."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vivla.sim.env import LiberoEnv
from vivla.sim.scripted.controller import ScriptedDemonstrator
from vivla.sim.scripted.scene import GRIP_CLOSE


@dataclass
class EpisodeClock:
    """When a scripted episode ends: at ``max_steps`` without LIBERO's success; after it, once
    the plan is done and the scene is at rest, or once ``post_success_steps`` have passed
    since the latest of the success, the last closed-gripper step and the plan's end.
    Success often fires while the object is still held (UR5e libero_10/8: 30 steps after it
    the pot was still being lowered); closed is also a fist that pushes; and a released
    object may still be falling when the hand has retreated (libero_goal/9: the wine bottle,
    let go upright over the lip of the rack's sloped shelf, tipped onto the table; the
    episode ended while it fell, and LIBERO's check of that instant could call it a
    success). In all at most ``max_steps + post_success_steps`` steps."""

    max_steps: int
    post_success_steps: int = 0
    steps: int = 0
    succeeded_at: int | None = None
    last_closed: int = 0
    plan_done_at: int = 0

    def may_act(self) -> bool:
        limit = self.max_steps if self.succeeded_at is None else self.max_steps + self.post_success_steps
        return self.steps < limit

    def record(self, action: np.ndarray, success: bool) -> None:
        """One step was taken with ``action``; ``success`` is LIBERO's after it."""
        self.steps += 1
        if action[6] == GRIP_CLOSE:
            self.last_closed = self.steps
        if success and self.succeeded_at is None:
            self.succeeded_at = self.steps

    def over(self, plan_done: bool, at_rest: Callable[[], bool]) -> bool:
        """Is the episode over after the step just recorded? ``at_rest()``: no object moves."""
        if plan_done and not self.plan_done_at:
            self.plan_done_at = self.steps
        return self.succeeded_at is not None and (
            (plan_done and at_rest()) or self.steps - max(self.succeeded_at, self.last_closed,
                                                        self.plan_done_at) >= self.post_success_steps)


@dataclass
class DemoResult:
    frames: dict[str, np.ndarray]   # camera -> (T, H, W, 3) uint8, observation before action t
    states: np.ndarray              # (T, 8) float32
    actions: np.ndarray             # (T, 7) float32, the demonstrator's (sent unless perturbed)
    perturbed: np.ndarray           # (T,) bool, a perturbation was sent instead
    success: bool
    steps: int
    seconds: float


def run_demo(env: LiberoEnv, demonstrator: ScriptedDemonstrator, init_state_index: int,
             seed: int, max_steps: int, settle_steps: int = 10,
             post_success_steps: int = 0, steps_per_extra_primitive: int = 0) -> DemoResult:
    """Reset to a LIBERO init state and run the demonstrator until success or the step limit:
    ``max_steps``, plus ``steps_per_extra_primitive`` for each primitive of its plan past the
    first (opening a drawer before placing into it takes steps a one-primitive task does not).

    LIBERO's success usually fires while the object is still held (its centre is
    already inside the target region), so with ``post_success_steps > 0`` the
    plan goes on (release, retreat) as ``EpisodeClock`` says, and the episode counts as a
    success only if the goal still holds at its end.

    The demonstrator's perturbations come from its own generator (``rng`` at
    construction), not from ``seed``, which seeds the environment.
    """
    t0 = time.perf_counter()
    obs = env.reset(init_state_index=init_state_index, seed=seed, settle_steps=settle_steps)
    demonstrator.reset()
    max_steps += steps_per_extra_primitive * max(0, demonstrator.plan_size - 1)
    frames: dict[str, list[np.ndarray]] = {cam: [] for cam in obs["images"]}
    states, actions, perturbed = [], [], []
    success = False
    clock = EpisodeClock(max_steps, post_success_steps)
    while clock.may_act():
        action = demonstrator.act()
        for cam, img in obs["images"].items():
            frames[cam].append(img)
        states.append(obs["state"])
        actions.append(action)
        sent = demonstrator.executed(action)
        perturbed.append(sent is not action)
        obs, success = env.step(sent)
        clock.record(action, success)
        if clock.over(demonstrator.done, lambda: demonstrator.ctx.scene.objects_at_rest()):
            break
    steps = len(actions)
    h = w = env.spec.image_size
    return DemoResult(
        frames={cam: (np.stack(f) if f else np.zeros((0, h, w, 3), np.uint8))
                for cam, f in frames.items()},
        states=np.asarray(states, dtype=np.float32).reshape(steps, 8),
        actions=np.asarray(actions, dtype=np.float32).reshape(steps, 7),
        perturbed=np.asarray(perturbed, dtype=bool),
        success=bool(success),
        steps=steps,
        seconds=time.perf_counter() - t0,
    )
