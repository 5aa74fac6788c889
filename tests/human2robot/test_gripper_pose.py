"""The gripper pose from hand keypoints recovers the pinch the synthetic hand was built from."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vivla.human2robot.gripper_pose import HandPoseError, gripper_from_hand, transform_track
from vivla.human2robot.hand import INDEX_TIP, THUMB_TIP, digit_points, pinch_keypoints


def _angle(a, b):
    return np.degrees(Rotation.from_matrix(a.T @ b).magnitude())


@pytest.mark.parametrize("right", [True, False])
def test_an_exact_hand_gives_back_its_pinch(right):
    rng = np.random.default_rng(0)
    rots = Rotation.random(20, random_state=1).as_matrix()
    pos = rng.uniform(-0.5, 0.5, (20, 3))
    aperture = rng.uniform(0.01, 0.1, 20)
    kp = np.stack([pinch_keypoints(p, r, w, size=s, right=right) for p, r, w, s in
                   zip(pos, rots, aperture, rng.uniform(0.85, 1.15, 20), strict=True)])
    track = gripper_from_hand(kp)
    np.testing.assert_allclose(track.position, pos, atol=1e-12)
    np.testing.assert_allclose(track.opening, aperture, atol=1e-12)
    np.testing.assert_allclose(track.rotation, rots, atol=1e-9)
    assert np.allclose(np.linalg.det(track.rotation), 1)


def test_joint_noise_of_two_millimetres_moves_the_pose_little():
    rng = np.random.default_rng(2)
    rots = Rotation.random(200, random_state=3).as_matrix()
    kp = np.stack([pinch_keypoints(np.zeros(3), r, 0.06, rng=rng, noise_m=0.002) for r in rots])
    track = gripper_from_hand(kp)
    pos_err = np.linalg.norm(track.position, axis=1)
    rot_err = np.array([_angle(a, b) for a, b in zip(track.rotation, rots, strict=True)])
    assert np.median(pos_err) < 0.003 and np.median(rot_err) < 5 and rot_err.max() < 20


def test_the_track_moves_with_its_frame():
    kp = pinch_keypoints(np.array([0.1, 0.0, 0.3]), np.eye(3), 0.05)[None]
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    pose[:3, 3] = (1.0, 2.0, 3.0)
    moved = transform_track(gripper_from_hand(kp), pose)
    direct = gripper_from_hand(kp @ pose[:3, :3].T + pose[:3, 3])
    np.testing.assert_allclose(moved.position, direct.position, atol=1e-12)
    np.testing.assert_allclose(moved.rotation, direct.rotation, atol=1e-9)
    np.testing.assert_allclose(moved.pose(0)[:3, 3], (1.0, 2.1, 3.3), atol=1e-12)


def test_digit_points_run_along_thumb_and_index_from_wrist_to_tips():
    kp = pinch_keypoints(np.zeros(3), np.eye(3), 0.04)
    pts = digit_points(kp, per_bone=5)
    assert pts.shape == (40, 3)
    assert min(np.linalg.norm(pts - kp[THUMB_TIP], axis=1)) == 0
    assert min(np.linalg.norm(pts - kp[INDEX_TIP], axis=1)) == 0
    assert digit_points(np.stack([kp, kp]), per_bone=5).shape == (2, 40, 3)


def test_keypoints_without_a_pose_are_refused_with_the_frame():
    with pytest.raises(HandPoseError, match=r"\(T, 21, 3\)"):
        gripper_from_hand(np.zeros((4, 20, 3)))
    kp = np.stack([pinch_keypoints(np.zeros(3), np.eye(3), 0.05)] * 3)
    kp[2, INDEX_TIP] = kp[2, THUMB_TIP]
    with pytest.raises(HandPoseError, match="frame 2: thumb and index tips coincide"):
        gripper_from_hand(kp)
