"""The robot's end-effector trajectory from the hand's, the phases and the optimised grasp.

Grasping phase (before contact): the hand's gripper track, bent progressively onto the
optimised grasp so that it arrives there at contact start. Manipulation phase (contact start
to end): the object's motion composed with the grasp in the object's frame (the gripper-object
pose stays fixed, the paper's assumption). After the contact: the hand's track, shifted by the
offset it had when it let go. The gripper is open, closed during the contact, open again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vivla.human2robot.contact import Segmentation
from vivla.human2robot.grasp import GraspResult, rotation_about
from vivla.human2robot.gripper_pose import GripperTrack
from vivla.sim.scripted.scene import GRIP_CLOSE, GRIP_OPEN


@dataclass(frozen=True)
class RobotTrajectory:
    poses: np.ndarray      # (T, 4, 4) grip-site poses in the world
    gripper: np.ndarray    # (T,) GRIP_OPEN / GRIP_CLOSE
    contact_start: int
    contact_end: int

    def __len__(self) -> int:
        return len(self.poses)


def partial_rotation(r: np.ndarray, w: float) -> np.ndarray:
    """The rotation ``r`` (3, 3) with its angle scaled by ``w``, about the same axis."""
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))
    if angle < 1e-9:
        return np.eye(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if np.linalg.norm(axis) < 1e-9:   # a half turn: the axis is what the rotation keeps
        axis = np.linalg.svd(r - np.eye(3))[2][-1]
    return rotation_about(axis, w * angle)


def robot_trajectory(track: GripperTrack, seg: Segmentation, grasp: GraspResult,
                     object_poses: np.ndarray) -> RobotTrajectory:
    """``track`` and ``object_poses`` (T, K, 4, 4) in the world frame."""
    t_b, t_e = seg.contact_start, seg.contact_end
    hand = np.stack([track.pose(t) for t in range(len(track))])
    poses = hand.copy()
    # approach: the correction grows from nothing at frame 0 to all of it at contact start,
    # turning about the hand's grasp point and moving it onto the optimised one
    p_b, g = hand[t_b, :3, 3], grasp.pose[:3, 3]
    turn = grasp.pose[:3, :3] @ hand[t_b, :3, :3].T
    for t in range(t_b):
        w = t / t_b
        r = partial_rotation(turn, w)
        poses[t, :3, :3] = r @ hand[t, :3, :3]
        poses[t, :3, 3] = r @ (hand[t, :3, 3] - p_b) + p_b + w * (g - p_b)
    for t in range(t_b, t_e + 1):
        poses[t] = object_poses[t, seg.grasped] @ grasp.object_from_grasp
    release = poses[t_e] @ np.linalg.inv(hand[t_e])
    for t in range(t_e + 1, len(hand)):
        poses[t] = release @ hand[t]
    gripper = np.full(len(hand), GRIP_OPEN)
    gripper[t_b:t_e + 1] = GRIP_CLOSE
    return RobotTrajectory(poses, gripper, t_b, t_e)
