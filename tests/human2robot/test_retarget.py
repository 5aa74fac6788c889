"""The retargeted trajectory: the hand's approach bent onto the grasp, the object's motion
carried with the grasp, the release shifted with it."""

import numpy as np

from tests.human2robot.shapes import DOWN, pick_and_place_demo
from vivla.config import GraspSearchParams
from vivla.human2robot.contact import segment
from vivla.human2robot.grasp import optimise_grasp, rotation_about, rotation_angle
from vivla.human2robot.gripper_pose import gripper_from_hand
from vivla.human2robot.retarget import partial_rotation, robot_trajectory
from vivla.sim.scripted.scene import GRIP_CLOSE, GRIP_OPEN, PANDA


def test_partial_rotation_scales_the_angle_about_the_same_axis():
    r = rotation_about([1.0, 2.0, 0.5], 1.2)
    np.testing.assert_allclose(partial_rotation(r, 0.5) @ partial_rotation(r, 0.5), r, atol=1e-12)
    np.testing.assert_allclose(partial_rotation(r, 0.0), np.eye(3), atol=1e-12)
    half_turn = rotation_about([0.0, 0.0, 1.0], np.pi)
    np.testing.assert_allclose(partial_rotation(half_turn, 1.0), half_turn, atol=1e-9)


def test_the_trajectory_meets_the_grasp_follows_the_object_and_lets_go():
    demo = pick_and_place_demo(t_touch=6, t_release=14)
    # the hand grasps 3 cm off the box's axis, a finger on it: the optimised grasp moves it
    demo.keypoints = demo.keypoints + (0.03, 0.0, 0.0)
    track = gripper_from_hand(demo.keypoints_world())
    seg = segment(demo, hand_eps=0.005)
    poses = demo.object_poses_world()
    grasp = optimise_grasp(track.pose(seg.contact_start), demo.object_points["box"],
                           poses[seg.contact_start, 0], PANDA, GraspSearchParams(candidates=128),
                           np.random.default_rng(0))
    traj = robot_trajectory(track, seg, grasp, poses)
    b, e = seg.contact_start, seg.contact_end
    np.testing.assert_allclose(traj.poses[0], track.pose(0), atol=1e-12)   # starts as the hand
    np.testing.assert_allclose(traj.poses[b], grasp.pose, atol=1e-9)       # arrives on the grasp
    for t in range(b, e + 1):   # carried rigidly with the box
        np.testing.assert_allclose(np.linalg.inv(poses[t, 0]) @ traj.poses[t],
                                   grasp.object_from_grasp, atol=1e-9)
    # the release keeps the offset the robot had from the hand when it let go
    shift = traj.poses[e] @ np.linalg.inv(track.pose(e))
    np.testing.assert_allclose(traj.poses[e + 1], shift @ track.pose(e + 1), atol=1e-9)
    # the approach bends smoothly: no step larger than the hand's own plus the correction
    steps = np.linalg.norm(np.diff(traj.poses[:b + 1, :3, 3], axis=0), axis=1)
    hand_steps = np.linalg.norm(np.diff(track.position[:b + 1], axis=0), axis=1)
    moved = np.linalg.norm(grasp.pose[:3, 3] - track.position[b])
    assert moved > 0.005 and steps.max() <= hand_steps.max() + moved
    assert rotation_angle(traj.poses[b, :3, :3], DOWN) < np.pi / 2
    assert list(traj.gripper) == [GRIP_OPEN] * b + [GRIP_CLOSE] * (e - b + 1) + [GRIP_OPEN] * (19 - e)
