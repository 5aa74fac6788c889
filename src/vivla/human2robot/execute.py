"""Execution: a robot (Panda or UR5e) follows the retargeted trajectory in the LIBERO scene,
through the OSC_POSE controller LIBERO uses, and LIBERO's own check says whether it worked.

The scene starts from the demonstration's LIBERO init state with every object moved to its
pose in the demonstration's first frame (the 4-D scene's objects). The robot follows the
trajectory frame by frame with the scripted demonstrator's servo law (``servo_action``): a
frame is passed once the grip site is within tolerance of it, or after a few steps, so the
robot keeps the human's pace where it can. At contact start it settles on the grasp and closes;
at contact end it opens before following the release.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vivla.config import TrajectoryExecutionParams
from vivla.human2robot.retarget import RobotTrajectory
from vivla.sim.env import LiberoEnv
from vivla.sim.scripted.controller import servo_action
from vivla.sim.scripted.scene import GRIP_CLOSE, GRIP_OPEN, Scene, rot_error


class ExecutionError(ValueError):
    """The scene lacks an object of the demonstration (names it and what the scene has)."""


@dataclass
class Execution:
    frames: dict[str, np.ndarray]   # camera -> (T, H, W, 3), the observation before action t
    states: np.ndarray              # (T, 8)
    actions: np.ndarray             # (T, 7)
    success: bool                   # LIBERO's check at the end
    tracking_error_m: float         # mean distance to the frame being followed


def place_objects(env: LiberoEnv, names: list[str], poses: np.ndarray) -> None:
    """Move each named object's free joint to its world pose (4, 4)."""
    import mujoco

    model, data = env.sim.model._model, env.sim.data._data
    for name, pose in zip(names, poses, strict=True):
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_joint0")
        if joint < 0 or model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE:
            have = sorted(n for n in env.robosuite_env.objects_dict)
            raise ExecutionError(f"{env.spec.suite} task {env.spec.task_index}: no movable object "
                                 f"{name!r} in the scene; it has {', '.join(have)}")
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(pose[:3, :3]).ravel())
        adr, dof = model.jnt_qposadr[joint], model.jnt_dofadr[joint]
        data.qpos[adr:adr + 7] = np.concatenate([pose[:3, 3], quat])
        data.qvel[dof:dof + 6] = 0
    mujoco.mj_forward(model, data)


def execute(env: LiberoEnv, traj: RobotTrajectory, init_state_index: int, seed: int,
            object_names: list[str], first_poses: np.ndarray, params: TrajectoryExecutionParams,
            settle_steps: int = 10) -> Execution:
    """Run the trajectory from the demonstration's scene; record the robot's episode."""
    obs = env.reset(init_state_index=init_state_index, seed=seed, settle_steps=settle_steps,
                    edit=lambda e: place_objects(e, object_names, first_poses))
    scene = Scene(env)
    frames: dict[str, list[np.ndarray]] = {cam: [] for cam in obs["images"]}
    states, actions, errors = [], [], []
    prev = scene.eef_pos()

    def step(target: np.ndarray, gripper: float) -> float:
        nonlocal obs, prev
        pos = scene.eef_pos()
        err = target[:3, 3] - pos
        action = servo_action(err, pos - prev, rot_error(target[:3, :3], scene.eef_mat()),
                              params.speed, gripper)
        prev = pos
        for cam, img in obs["images"].items():
            frames[cam].append(img)
        states.append(obs["state"])
        actions.append(action)
        obs, _ = env.step(action)
        return float(np.linalg.norm(err))

    def reached(target: np.ndarray, tol: float) -> bool:
        return (np.linalg.norm(target[:3, 3] - scene.eef_pos()) <= tol and np.linalg.norm(
            rot_error(target[:3, :3], scene.eef_mat())) <= params.rotation_tolerance_rad)

    for i, target in enumerate(traj.poses):
        grip = traj.gripper[i]
        if i == traj.contact_start:        # settle on the grasp, then close on the object
            for _ in range(params.grasp_settle_steps):
                if reached(target, params.grasp_tolerance_m):
                    break
                errors.append(step(target, GRIP_OPEN))
            for _ in range(params.close_steps):
                errors.append(step(target, GRIP_CLOSE))
        elif i == traj.contact_end + 1:    # let go where the hand did
            for _ in range(params.open_steps):
                errors.append(step(traj.poses[traj.contact_end], GRIP_OPEN))
        for _ in range(params.max_steps_per_frame):
            errors.append(step(target, grip))
            if reached(target, params.position_tolerance_m):
                break
    for _ in range(params.final_steps):
        step(traj.poses[-1], traj.gripper[-1])
    h = w = env.spec.image_size
    n = len(actions)
    return Execution(
        frames={c: np.stack(f) if f else np.zeros((0, h, w, 3), np.uint8) for c, f in frames.items()},
        states=np.asarray(states, np.float32).reshape(n, 8),
        actions=np.asarray(actions, np.float32).reshape(n, 7),
        success=env.check_success(), tracking_error_m=float(np.mean(errors)) if errors else 0.0)


REPLAY_TOLERANCE = 1e-4   # max |state difference| between a replay and the execution


def replay(env: LiberoEnv, execution: Execution, init_state_index: int, seed: int,
           object_names: list[str], first_poses: np.ndarray, edit, settle_steps: int = 10,
           where: str = "execution") -> dict[str, np.ndarray]:
    """The execution's frames rendered again under ``edit`` (camera, lights, textures: no
    physics), by replaying its actions from the same scene; a replay whose states drift
    from the execution's is an error."""
    def both(e: LiberoEnv) -> None:
        place_objects(e, object_names, first_poses)
        edit(e)

    obs = env.reset(init_state_index=init_state_index, seed=seed, settle_steps=settle_steps,
                    edit=both)
    frames: dict[str, list[np.ndarray]] = {cam: [] for cam in obs["images"]}
    drift = 0.0
    for state, action in zip(execution.states, execution.actions, strict=True):
        drift = max(drift, float(np.abs(obs["state"] - state).max()))
        for cam, img in obs["images"].items():
            frames[cam].append(img)
        obs, _ = env.step(action)
    if drift > REPLAY_TOLERANCE:
        raise ExecutionError(f"{where}: the replay drifts from the execution by {drift:.2e} "
                             f"(tolerance {REPLAY_TOLERANCE:g})")
    return {cam: np.stack(f) for cam, f in frames.items()}
