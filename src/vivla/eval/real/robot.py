"""What the harness needs from a robot, and the LIBERO-backed stand-in for one.

Units. An action is float (7,): the same normalised delta end-effector command plus
gripper the policy was trained on (LIBERO's OSC_POSE controller convention): dx dy dz
(position delta, scaled so +-1 is the controller's largest step, 5 cm per step in
robosuite's defaults), droll dpitch dyaw (axis-angle delta, +-1 = 0.5 rad), gripper
(-1 open, +1 closed), every component in [-1, 1]. A hardware driver converts it to
its own controller's units. An observation is what ``LiberoEnv`` returns:
``{"images": {camera: uint8 (H, W, 3)}, "state": float32 (8,)}`` with the state
eef position (m), eef axis-angle (rad), gripper finger positions (m).

Adding a hardware driver: implement ``RobotInterface`` (raise ``RobotError`` for a
fault that ends one trial, e.g. a joint-limit reflex), add a builder to ``BACKENDS``
and its name to ``vivla.eval.real.config.Backend``. Everything else (safety layer,
control rate, operator, records, rollouts, report) is shared.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vivla.policy.interface import Observation


class RobotError(RuntimeError):
    """A robot fault that ends the current trial (recorded as an error); the session goes on."""


@runtime_checkable
class RobotInterface(Protocol):
    def connect(self) -> None:
        """Open the connection (called once per session, before the first trial)."""

    def observe(self) -> Observation:
        """The current camera images and proprioceptive state."""

    def apply(self, action: np.ndarray) -> None:
        """Send one 7-D command (see the module docstring for its units)."""

    def home(self) -> None:
        """Move to the home pose (after a trial, before the operator resets the scene)."""

    def stop(self) -> None:
        """Brake and hold where it is. Called on any error or Ctrl-C; must be safe to repeat."""

    def close(self) -> None:
        """Release the connection (end of the session)."""


class SimRobot:
    """``RobotInterface`` over a LIBERO simulator, so the harness runs without hardware.

    The scene is set per trial with ``reset_scene`` (``SimOperator`` calls it: the
    simulator's version of the operator putting the objects back). The simulator moves
    only when ``apply`` steps it, so ``stop`` has nothing to brake and ``home`` leaves
    the arm where it is: the next ``reset_scene`` puts the arm back with the objects.
    """

    def __init__(self, robot: str = "Panda", sim=None, seed: int = 0):
        from vivla.config import SimParams

        self.robot = robot
        self.sim = sim or SimParams()
        self.seed = seed
        self.env = None
        self._obs: Observation | None = None

    def connect(self) -> None:
        pass  # environments are built per task in reset_scene

    def reset_scene(self, suite: str, task_index: int, init_state_index: int,
                    seed: int = 0) -> Observation:
        from vivla.sim.env import EnvSpec, LiberoEnv

        spec = EnvSpec.from_params(self.sim, suite, task_index, self.robot)
        if self.env is None or self.env.spec != spec:
            self.close()
            self.env = LiberoEnv(spec)
        self._obs = self.env.reset(init_state_index=init_state_index, seed=seed,
                                   settle_steps=self.sim.settle_steps)
        return self._obs

    def _require_env(self):
        if self.env is None or self._obs is None:
            raise RobotError("SimRobot: no scene; reset_scene() must run before the trial")
        return self.env

    def observe(self) -> Observation:
        self._require_env()
        return self._obs

    def apply(self, action: np.ndarray) -> None:
        env = self._require_env()
        try:
            self._obs, _ = env.step(np.asarray(action, dtype=np.float64))
        except (ValueError, RuntimeError) as err:  # a MuJoCo instability fails this trial only
            raise RobotError(f"simulator error: {type(err).__name__}: {err}") from err

    def check_success(self) -> bool:
        return self._require_env().check_success()

    def home(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def close(self) -> None:
        env, self.env, self._obs = self.env, None, None
        if env is not None:
            env.close()


def _sim_backend(cfg: Any) -> SimRobot:
    return SimRobot(cfg.sim.robot, cfg.sim.sim, cfg.seed)


# Backend name (RealRobotParams.backend) -> builder taking the session's RealRobotParams.
BACKENDS: dict[str, Callable[[Any], RobotInterface]] = {"sim": _sim_backend}


def make_robot(cfg: Any) -> RobotInterface:
    if cfg.backend not in BACKENDS:
        raise ValueError(f"backend: {cfg.backend!r} has no driver; available: {sorted(BACKENDS)}")
    return BACKENDS[cfg.backend](cfg)
