"""The 6-D gripper pose and opening from the hand keypoints (the paper's hand-pose figure).

The grasp point is the midpoint of the thumb and index tips. The paper's hand frame has X
normal to the plane through every tracked point of both digits, Y from the grasp point to
the index tip and Z = X x Y; X's sign is chosen so that Z points from the wrist towards the
grasp (the approach). In the robot's grip-site frame (``vivla.sim.scripted.scene``: x the
closing axis, z the approach) that is x = Y, y = -X, z = Z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vivla.human2robot.hand import INDEX, INDEX_TIP, NUM_KEYPOINTS, THUMB, THUMB_TIP, WRIST


class HandPoseError(ValueError):
    """Keypoints from which no gripper pose follows (wrong shape, degenerate digits)."""


@dataclass(frozen=True)
class GripperTrack:
    """Per frame: grasp point (T, 3), grip-site rotation (T, 3, 3) and tip distance (T,)."""

    position: np.ndarray
    rotation: np.ndarray
    opening: np.ndarray

    def __len__(self) -> int:
        return len(self.position)

    def pose(self, t: int) -> np.ndarray:
        """(4, 4) homogeneous pose of frame t."""
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.rotation[t], self.position[t]
        return m


def gripper_from_hand(keypoints: np.ndarray) -> GripperTrack:
    """The gripper track of (T, 21, 3) keypoints (any frame: camera or world)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
        raise HandPoseError(f"keypoints must be (T, {NUM_KEYPOINTS}, 3), got {kp.shape}")
    thumb, index = kp[:, THUMB_TIP], kp[:, INDEX_TIP]
    grasp = (thumb + index) / 2
    y = index - grasp
    norm = np.linalg.norm(y, axis=1)
    if (bad := np.flatnonzero(norm < 1e-6)).size:
        raise HandPoseError(f"frame {bad[0]}: thumb and index tips coincide")
    y /= norm[:, None]
    digits = kp[:, list(THUMB + INDEX)]
    centred = digits - digits.mean(axis=1, keepdims=True)
    normal = np.linalg.svd(centred)[2][:, -1]          # least-variance direction of the digits
    x = normal - (normal * y).sum(1, keepdims=True) * y
    xn = np.linalg.norm(x, axis=1)
    if (bad := np.flatnonzero(xn < 1e-6)).size:
        raise HandPoseError(f"frame {bad[0]}: the digits' plane is undefined")
    x /= xn[:, None]
    z = np.cross(x, y)
    flip = ((grasp - kp[:, WRIST]) * z).sum(1) < 0   # Z must point from the wrist to the grasp
    x[flip], z[flip] = -x[flip], -z[flip]
    rotation = np.stack([y, -x, z], axis=2)          # columns: site x, y, z
    return GripperTrack(grasp, rotation, np.linalg.norm(index - thumb, axis=1))


def transform_track(track: GripperTrack, pose: np.ndarray) -> GripperTrack:
    """The track expressed in another frame: ``pose`` (4, 4) maps its frame to the new one."""
    r, t = np.asarray(pose)[:3, :3], np.asarray(pose)[:3, 3]
    return GripperTrack(track.position @ r.T + t, r @ track.rotation, track.opening)


def rotation_vectors(rotation: np.ndarray) -> np.ndarray:
    """(T, 3) axis-angle vectors of (T, 3, 3) rotation matrices (the store's eef_ax..az)."""
    r = np.asarray(rotation, dtype=np.float64)
    angle = np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
    axis = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], 1)
    norm = np.linalg.norm(axis, axis=1)
    out = np.zeros((len(r), 3))
    ok = norm > 1e-9
    out[ok] = axis[ok] / norm[ok, None] * angle[ok, None]
    # a half turn: the axis is the rotation's fixed direction, from the symmetric part
    for i in np.flatnonzero(~ok & (angle > 1.0)):
        out[i] = np.linalg.svd(r[i] - np.eye(3))[2][-1] * angle[i]
    return out
