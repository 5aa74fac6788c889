"""One human demonstration to one robot episode: the conversion's steps in order, and how
far each is from the truth when the demonstration is synthetic."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vivla.config import Human2RobotParams
from vivla.human2robot.contact import Segmentation, segment
from vivla.human2robot.demo_format import DemoFormatError, HumanDemo
from vivla.human2robot.execute import Execution, execute
from vivla.human2robot.grasp import GraspResult, optimise_grasp, rotation_angle
from vivla.human2robot.gripper_pose import GripperTrack, gripper_from_hand, transform_track
from vivla.human2robot.retarget import RobotTrajectory, robot_trajectory
from vivla.sim.env import LiberoEnv
from vivla.sim.scripted.scene import gripper_geometry


@dataclass
class Conversion:
    track: GripperTrack           # the hand's gripper track, world frame
    segmentation: Segmentation
    grasp: GraspResult
    trajectory: RobotTrajectory
    execution: Execution

    def report(self, demo: HumanDemo) -> dict[str, Any]:
        """What a conversion record keeps; with truth, the errors against it."""
        seg, g = self.segmentation, self.grasp
        out: dict[str, Any] = {
            "success": self.execution.success, "steps": len(self.execution.actions),
            "grasped_object": demo.object_names[seg.grasped],
            "target_object": None if seg.target is None else demo.object_names[seg.target],
            "contact_start": seg.contact_start, "contact_end": seg.contact_end,
            "grasp_feasible": g.feasible, "grasp_candidates": g.drawn,
            "hand_grasp_feasible": g.hand_feasible,
            "grasp_shift_m": float(np.linalg.norm(g.pose[:3, 3] - self.track.position[seg.contact_start])),
            "tracking_error_m": self.execution.tracking_error_m,
        }
        truth = demo.meta.truth
        if truth is not None:
            out["contact_start_error"] = seg.contact_start - truth.contact_start
            out["contact_end_error"] = seg.contact_end - truth.contact_end
            out["grasped_object_correct"] = out["grasped_object"] == truth.grasped_object
        if {"grip_position", "grip_rotation"} <= set(demo.truth_arrays):
            pos, rot = demo.truth_arrays["grip_position"], demo.truth_arrays["grip_rotation"]
            out["gripper_position_error_m"] = float(np.linalg.norm(self.track.position - pos, axis=1).mean())
            out["gripper_rotation_error_deg"] = float(np.degrees(np.mean(
                [rotation_angle(a, b.astype(np.float64)) for a, b in
                 zip(self.track.rotation, rot, strict=True)])))
        return out


def convert(demo: HumanDemo, env: LiberoEnv, params: Human2RobotParams, rng: np.random.Generator,
            seed: int, settle_steps: int = 10) -> Conversion:
    """Hand -> gripper track -> phases -> optimised grasp -> trajectory -> the robot in the scene."""
    scene = demo.meta.scene
    if scene is None:
        raise DemoFormatError(f"{demo.name}: field 'scene' is missing: the robot executes a "
                              "demonstration in its LIBERO scene")
    if (scene.suite, scene.task_index) != (env.spec.suite, env.spec.task_index):
        raise ValueError(f"{demo.name}: recorded in {scene.suite} task {scene.task_index}, the "
                         f"environment is {env.spec.suite} task {env.spec.task_index}")
    track = transform_track(gripper_from_hand(demo.keypoints), demo.world_from_camera())
    seg = segment(demo, params.contact_m, params.contact_smooth_frames)
    poses = demo.object_poses_world()
    gripper = gripper_geometry(type(env.robosuite_env.robots[0].gripper).__name__)
    name = demo.object_names[seg.grasped]
    grasp = optimise_grasp(track.pose(seg.contact_start), demo.object_points[name],
                           poses[seg.contact_start, seg.grasped], gripper, params.grasp, rng,
                           where=demo.name)
    traj = robot_trajectory(track, seg, grasp, poses)
    result = execute(env, traj, scene.init_state_index, seed, demo.object_names, poses[0],
                     params.execution, settle_steps)
    return Conversion(track, seg, grasp, traj, result)
