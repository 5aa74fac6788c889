"""The demonstrator: a privileged waypoint controller that tracks the plan's phases."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from vivla.config import DemoNoiseParams
from vivla.sim.env import LiberoEnv
from vivla.sim.scripted.phases import EpisodeParams, Phase, PlanContext
from vivla.sim.scripted.planner import plan_goal
from vivla.sim.scripted.scene import GRIP_CLOSE, GRIP_OPEN, POS_SCALE, ROT_SCALE, Scene, rot_error

# The OSC moves the eef ~1/4 of a commanded delta per step; delta = 2*error - 1*velocity
# settles a 15 cm move in ~14 steps with < 1 mm overshoot (measured).
POS_GAIN = 2.0
POS_DAMP = 1.0
ROT_GAIN = 1.5


def servo_action(err: np.ndarray, vel: np.ndarray, rerr: np.ndarray, speed_limit: float,
                 gripper: float) -> np.ndarray:
    """The OSC action that moves the grip site by ``err`` (m) and turns it by ``rerr``
    (world axis-angle), damped by its velocity ``vel`` (m/step), translation at most
    ``speed_limit`` (1 = 5 cm/step)."""
    arm = np.zeros(6)
    arm[:3] = (POS_GAIN * err - POS_DAMP * vel) / POS_SCALE
    limit = min(1.0, speed_limit)
    peak = np.abs(arm[:3]).max()
    if peak > limit:   # scale, not clip per axis, so the path stays straight
        arm[:3] *= limit / peak
    arm[3:] = np.clip(ROT_GAIN * rerr / ROT_SCALE, -1.0, 1.0)
    return np.concatenate([np.clip(arm, -1.0, 1.0), [gripper]]).astype(np.float32)


class ScriptedDemonstrator:
    """Privileged waypoint controller; ``act()`` reads the simulator and returns an action."""

    ROT_TOL = 0.08   # rad, orientation must be this close before a phase finishes

    def __init__(self, env: LiberoEnv, noise: DemoNoiseParams | None = None,
                 rng: np.random.Generator | None = None):
        self.env = env
        self.noise = noise if noise is not None else DemoNoiseParams()
        self.rng = rng if rng is not None else np.random.default_rng()
        self._phases: Iterator[Phase] | None = None
        self._phase: Phase | None = None
        self._done = True
        self._gripper = GRIP_OPEN
        self._prev_eef: np.ndarray | None = None
        self.ctx: PlanContext | None = None
        self.phase_log: list[tuple[str, int, float]] = []
        self._push_left = 0
        self._push = np.zeros(3)
        self._push_phase: Phase | None = None
        self._push_rng: np.random.Generator | None = None
        self._closed_once = False
        self.plan_size = 0   # primitives in the current plan (run_demo's step limit grows with it)

    # -- public API -----------------------------------------------------------------------
    def reset(self) -> None:
        """Build the plan for the current episode; call right after ``env.reset(...)``."""
        scene = Scene(self.env)
        s = self.noise.speed_scale
        speed = 1.0 + (self.rng.uniform(-s, s) if s > 0 else 0.0)
        self.ctx = PlanContext(scene, EpisodeParams(speed, self.rng, self.noise))
        goal = self.env.robosuite_env.parsed_problem["goal_state"]
        primitives = plan_goal(self.ctx, goal)
        self.plan_size = len(primitives)
        self._phases = (ph for make in primitives for ph in make())
        self._phase = None
        self._done = False
        self._gripper = GRIP_OPEN
        self._prev_eef = scene.eef_pos()
        self.phase_log = []
        self._push_left = 0
        self._closed_once = False
        # pushes draw from their own stream: the plan's noise does not depend on their timing
        self._push_rng = (np.random.default_rng(self.rng.integers(2**63))
                          if self.noise.perturb_every_steps > 0 else None)
        self._advance()

    @property
    def done(self) -> bool:
        return self._done

    @property
    def phase(self) -> str | None:
        return None if self._phase is None else self._phase.name

    def act(self) -> np.ndarray:
        if self.ctx is None:
            raise RuntimeError("call reset() after env.reset() before act()")
        scene = self.ctx.scene
        eef = scene.eef_pos()
        vel = eef - self._prev_eef
        self._prev_eef = eef
        for _ in range(8):  # finish phases whose goal is already met, then act on the next
            ph = self._phase
            if ph is None:
                break
            pos, rot = ph.target()
            err = pos - eef
            rerr = rot_error(rot, scene.eef_mat())
            reached = (np.linalg.norm(err) <= ph.tol and np.linalg.norm(rerr) <= self.ROT_TOL
                       and (ph.settle is None or np.linalg.norm(vel) <= ph.settle))
            finished = ph.steps >= ph.min_steps and (
                reached or (ph.until is not None and ph.until()))
            if ph.steps >= ph.max_steps or finished:
                self._advance(float(np.linalg.norm(err)))
                continue
            break
        if self._phase is None:  # plan over: hold still with the last gripper command
            return np.array([0, 0, 0, 0, 0, 0, self._gripper], dtype=np.float32)
        ph.steps += 1
        self._gripper = ph.gripper
        self._closed_once |= ph.gripper == GRIP_CLOSE
        if ph.align_xy is not None and np.linalg.norm(err[:2]) > ph.align_xy:
            err = np.array([err[0], err[1], 0.0])
        return self._action(err, vel, rerr, ph)

    def executed(self, action: np.ndarray) -> np.ndarray:
        """The action to send for ``act()``'s ``action``: itself, or during a perturbation
        (``noise.perturb_*``) a push that the following actions correct. The caller stores
        ``action``, so an episode teaches the way back (DART-style recovery data)."""
        n, ph = self.noise, self._phase
        # Only on the way to the first grasp, where the policy's misses happen: a push
        # while holding, releasing or after success would undo the task, not teach it.
        pushable = ph is not None and ph.gripper == GRIP_OPEN and not self._closed_once
        if self._push_left and (ph is not self._push_phase or not pushable):
            self._push_left = 0   # a push ends with its phase
        if self._push_left == 0 and self._push_rng is not None and pushable \
                and self._push_rng.random() < 1 / n.perturb_every_steps:
            d = self._push_rng.normal(size=3)
            d[2] = abs(d[2])  # horizontal or up: a push into the table could break the scene
            self._push = n.perturb_magnitude * d / np.linalg.norm(d)
            self._push_left, self._push_phase = n.perturb_steps, ph
        if self._push_left == 0:
            return action
        self._push_left -= 1
        ph.steps -= 1  # a pushed step does not use up the phase's step budget
        sent = action.copy()
        sent[:3] = self._push
        return sent

    # -- internals ------------------------------------------------------------------------
    def _advance(self, err: float = 0.0) -> None:
        if self._phase is not None:  # (name, steps, final position error) for diagnostics
            self.phase_log.append((self._phase.name, self._phase.steps, round(err, 4)))
        try:
            self._phase = next(self._phases) if self._phases is not None else None
        except StopIteration:
            self._phase = None
        if self._phase is None:
            self._done = True

    def _action(self, err: np.ndarray, vel: np.ndarray, rerr: np.ndarray, ph: Phase) -> np.ndarray:
        return servo_action(err, vel, rerr, ph.speed * self.ctx.params.speed, ph.gripper)
