"""Synthetic human demonstrations: a hand where the gripper was, the robot out of sight."""

import numpy as np
import pytest

from vivla.human2robot.demo_format import read_human_demo
from vivla.human2robot.gripper_pose import gripper_from_hand, transform_track

pytestmark = pytest.mark.sim


def test_a_synthetic_demo_keeps_its_truth_and_reads_back(soup_demo):
    folder, demo, ok = soup_demo
    assert ok and demo.length > 60
    truth = demo.meta.truth
    assert (truth.grasped_object, truth.target_object) == ("alphabet_soup_1", "basket_1")
    assert 0 < truth.contact_start < truth.contact_end < demo.length - 1
    back = read_human_demo(folder)
    assert back.meta == demo.meta and back.frames.shape == (demo.length, 64, 64, 3)
    # the keypoints in the camera frame map back onto the gripper's true track
    track = transform_track(gripper_from_hand(back.keypoints), back.world_from_camera())
    err = np.linalg.norm(track.position - back.truth_arrays["grip_position"], axis=1)
    assert np.median(err) < 0.005
    # the grasped object is carried: it ends in the basket, far from where it started
    poses = back.object_poses_world()
    k = back.object_index("alphabet_soup_1")
    assert np.linalg.norm(poses[-1, k, :3, 3] - poses[0, k, :3, 3]) > 0.1


def test_the_video_shows_a_hand_and_no_robot(soup_demo):
    from vivla.human2robot.synthetic import SKIN, camera_matrices
    from vivla.sim.env import EnvSpec, LiberoEnv

    _, demo, _ = soup_demo
    skin = np.asarray(SKIN[:3]) * 255
    # the projected wrist of frame 0 (OpenCV pinhole) lands on skin-coloured pixels
    with LiberoEnv(EnvSpec("libero_object", 0, image_size=64, cameras=("agentview",))) as env:
        obs = env.reset(init_state_index=10, seed=1, settle_steps=10)
        k, _ = camera_matrices(env)
    kp = demo.keypoints[0].astype(np.float64)
    uv = (kp @ k.T)[:, :2] / kp[:, 2:]
    u, v = np.round(uv[8]).astype(int)   # the index tip
    patch = demo.frames[0, max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].reshape(-1, 3)
    assert np.abs(patch.astype(float) - skin).sum(1).min() < 120
    # LIBERO's frame shows the robot where the hand video has none: they differ most there,
    # and the human frame is the mirror image of LIBERO's convention elsewhere
    robot_view = obs["images"]["agentview"][:, ::-1]
    diff = np.abs(robot_view.astype(int) - demo.frames[0].astype(int)).sum(-1)
    assert (diff > 60).mean() > 0.01 and np.median(diff) < 30
