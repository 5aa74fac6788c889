"""LIBERO task environments: any suite and task, robot as a parameter, upright images.

``LiberoEnv`` wraps LIBERO's ``OffScreenRenderEnv`` with the project's
conventions: images flipped upright, an 8-D proprioceptive state (end-effector
position, axis-angle, gripper fingers), LIBERO's own init states and success
check. The raw robosuite environment stays reachable (``robosuite_env``) for
the privileged scripted demonstrator.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vivla.config import SUITES, SimParams

SUITE_MAX_STEPS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float32)


@dataclass(frozen=True)
class EnvSpec:
    """Everything needed to build one task environment (picklable, for workers)."""

    suite: str
    task_index: int
    robot: str = "Panda"
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")
    image_size: int = 128
    control_freq: int = 20
    render_backend: str = "egl"
    hard_reset: bool = False

    def __post_init__(self) -> None:
        if self.suite not in SUITES:
            raise ValueError(f"unknown suite {self.suite!r}; allowed: {', '.join(SUITES)}")
        if not 0 <= self.task_index <= 9:
            raise ValueError(f"task_index must be in 0..9, got {self.task_index}")

    @classmethod
    def from_params(cls, sim: SimParams, suite: str, task_index: int, robot: str) -> EnvSpec:
        return cls(suite=suite, task_index=task_index, robot=robot, cameras=tuple(sim.cameras),
                   image_size=sim.image_size, control_freq=sim.control_freq,
                   render_backend=sim.render_backend, hard_reset=sim.hard_reset)


@dataclass(frozen=True)
class TaskInfo:
    suite: str
    task_index: int
    name: str
    language: str
    bddl_file: str


def _benchmark():
    from vivla.sim.libero_config import import_libero

    import_libero()
    from libero.libero import benchmark

    return benchmark


def _suite(suite: str):
    # LIBERO prints "[info] using task orders ..." on stdout; keep stdout for our output (JSON).
    with contextlib.redirect_stdout(sys.stderr):
        return _benchmark().get_benchmark_dict()[suite]()


def task_info(suite: str, task_index: int) -> TaskInfo:
    """Name, instruction and BDDL file of a task, without building a simulator."""
    bench = _suite(suite)
    task = bench.get_task(task_index)
    from libero.libero import get_libero_path

    bddl = Path(get_libero_path("bddl_files")) / task.problem_folder / task.bddl_file
    return TaskInfo(suite, task_index, task.name, task.language, str(bddl))


def init_states(suite: str, task_index: int) -> np.ndarray:
    """LIBERO's fixed initial states of a task (50 per task), as flattened MuJoCo states."""
    bench = _suite(suite)
    return np.asarray(bench.get_task_init_states(task_index))


def state_vector(raw_obs: dict[str, Any]) -> np.ndarray:
    """8-D proprioception: eef position, eef axis-angle, gripper finger positions."""
    from robosuite.utils.transform_utils import quat2axisangle

    grip = np.asarray(raw_obs["robot0_gripper_qpos"], dtype=np.float32).ravel()
    if grip.size == 6:  # Robotiq 85, joints in model order: keep the two actuated outer knuckles
        grip = grip[[0, 3]]        # finger_joint, right_outer_knuckle_joint (the rest are coupled)
    elif grip.size != 2:
        grip = np.array([grip[0], grip[-1]], dtype=np.float32)
    return np.concatenate([
        np.asarray(raw_obs["robot0_eef_pos"], dtype=np.float32),
        quat2axisangle(np.asarray(raw_obs["robot0_eef_quat"])).astype(np.float32),
        grip,
    ])


class LiberoEnv:
    """One LIBERO task for one robot, with upright camera images."""

    def __init__(self, spec: EnvSpec):
        os.environ.setdefault("MUJOCO_GL", spec.render_backend)
        if spec.render_backend == "osmesa":
            os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        self.spec = spec
        self.task = task_info(spec.suite, spec.task_index)
        from libero.libero.envs import OffScreenRenderEnv

        import vivla.sim.robots  # noqa: F401  (registers the UR5e variants)

        t0 = time.perf_counter()
        self._env = OffScreenRenderEnv(
            bddl_file_name=self.task.bddl_file,
            robots=[spec.robot],
            camera_names=list(spec.cameras),
            camera_heights=spec.image_size,
            camera_widths=spec.image_size,
            control_freq=spec.control_freq,
            hard_reset=spec.hard_reset,
        )
        self.make_seconds = time.perf_counter() - t0
        self._init_states: np.ndarray | None = None
        self.last_raw_obs: dict[str, Any] | None = None
        self._edited = False  # the model carries a scene edit (vivla.sim.variations)

    # -- access for privileged controllers --------------------------------------------------
    @property
    def robosuite_env(self):
        """The underlying robosuite/LIBERO problem environment (privileged access)."""
        return self._env.env

    @property
    def sim(self):
        return self._env.env.sim

    @property
    def init_states(self) -> np.ndarray:
        if self._init_states is None:
            self._init_states = init_states(self.spec.suite, self.spec.task_index)
        return self._init_states

    # -- episode API ------------------------------------------------------------------------
    def reset(self, init_state_index: int | None = None, seed: int = 0,
              settle_steps: int = 0,
              edit: Callable[[LiberoEnv], None] | None = None) -> dict[str, Any]:
        """Reset; with ``init_state_index``, start from LIBERO's fixed init state (without
        it, LIBERO's placement sampler seeded by ``seed`` places the objects).

        LIBERO's init states are flattened MuJoCo states of the Panda scene; for
        another robot the object poses are transferred by joint name instead.
        ``edit`` (a ``vivla.sim.variations.SceneEdit``) changes the model after the
        placement and before settling; the next reset rebuilds the model, so an edit
        never outlives its episode.
        """
        self._env.seed(seed)
        raw = self._rebuilding_reset() if self._edited else self._env.reset()
        self._edited = False
        # robosuite integrates gripper commands into ``current_action`` and keeps
        # it across soft resets, so without this an episode would start from the
        # previous episode's last grip and its trajectory depend on that history.
        for robot in self._env.robots:
            robot.gripper.current_action = np.zeros_like(robot.gripper.current_action)
        if init_state_index is not None:
            state = self.init_states[init_state_index]
            if self.spec.robot == "Panda":
                raw = self._env.set_init_state(state)
            else:
                raw = self._transfer_object_state(state)
        if edit is not None:
            self._edited = True
            edit(self)
            # Observing again shifts robosuite's observable timers: the episode's states
            # then differ by ~1e-3 from an unedited one (measured); settling observes anyway.
            if not settle_steps:
                raw = self._env.env._get_observations(force_update=True)
        for _ in range(settle_steps):
            raw, _, _, _ = self._env.step(NOOP_ACTION)
        return self._observation(raw)

    def _rebuilding_reset(self) -> dict[str, Any]:
        """A reset that reloads the model (robosuite's hard reset), whatever the spec says."""
        env = self._env.env
        hard, env.hard_reset = env.hard_reset, True
        try:
            return self._env.reset()
        finally:
            env.hard_reset = hard

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], bool]:
        """Apply one 7-D OSC action; return the observation and LIBERO's success flag."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (7,):
            raise ValueError(f"action must have shape (7,), got {action.shape}")
        raw, _, _, _ = self._env.step(action)
        return self._observation(raw), self.check_success()

    def check_success(self) -> bool:
        return bool(self._env.check_success())

    @property
    def closed(self) -> bool:
        return getattr(self, "_env", None) is None

    def close(self) -> None:
        env, self._env = getattr(self, "_env", None), None
        if env is not None:
            env.close()

    def __enter__(self) -> LiberoEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------
    def _observation(self, raw: dict[str, Any]) -> dict[str, Any]:
        self.last_raw_obs = raw
        # MuJoCo renders bottom-up; flip both axes as the LIBERO community does.
        images = {cam: np.ascontiguousarray(raw[f"{cam}_image"][::-1, ::-1])
                  for cam in self.spec.cameras}
        return {"images": images, "state": state_vector(raw)}

    def _transfer_object_state(self, panda_state: np.ndarray) -> dict[str, Any]:
        """Place every object as in a Panda init state, keeping this robot's own joints.

        A flattened MuJoCo state is ``[time, qpos, qvel]``. In LIBERO's Panda
        scenes the robot's 9 joints (7 arm, 2 fingers) come first, then the
        objects' joints in BDDL order, the same order as in this scene, so the
        objects' block is read at a fixed offset (checked against the length).
        """
        sim = self.sim
        model = sim.model
        joints = [j for j in range(model.njnt)
                  if not (model.joint_id2name(j) or "").startswith(("robot", "gripper", "mount"))]
        joints.sort(key=lambda j: model.jnt_qposadr[j])
        nq = sum(_joint_qpos_size(model.jnt_type[j]) for j in joints)
        nv = sum(_joint_dof_size(model.jnt_type[j]) for j in joints)
        expected = 1 + PANDA_SCENE_ROBOT_DOFS + nq + PANDA_SCENE_ROBOT_DOFS + nv
        if panda_state.shape != (expected,):
            raise ValueError(f"{self.spec.suite} task {self.spec.task_index}: init state has "
                             f"length {panda_state.shape[0]}, expected {expected} for a Panda scene "
                             f"with {nq} object qpos")
        src = 1 + PANDA_SCENE_ROBOT_DOFS
        for j in joints:
            n = _joint_qpos_size(model.jnt_type[j])
            a = model.jnt_qposadr[j]
            sim.data.qpos[a:a + n] = panda_state[src:src + n]
            sim.data.qvel[model.jnt_dofadr[j]:model.jnt_dofadr[j] + _joint_dof_size(model.jnt_type[j])] = 0
            src += n
        sim.forward()
        return self._env.regenerate_obs_from_state(sim.get_state().flatten())


PANDA_SCENE_ROBOT_DOFS = 9


def _joint_qpos_size(joint_type: int) -> int:
    import mujoco  # not at the top: mujoco reads MUJOCO_GL when first imported, set by LiberoEnv

    j = mujoco.mjtJoint
    return {j.mjJNT_FREE: 7, j.mjJNT_BALL: 4, j.mjJNT_SLIDE: 1, j.mjJNT_HINGE: 1}[int(joint_type)]


def _joint_dof_size(joint_type: int) -> int:
    import mujoco

    j = mujoco.mjtJoint
    return {j.mjJNT_FREE: 6, j.mjJNT_BALL: 3, j.mjJNT_SLIDE: 1, j.mjJNT_HINGE: 1}[int(joint_type)]
