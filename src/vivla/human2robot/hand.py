"""The 21 hand keypoints, and a synthetic hand that holds a pinch grasp.

Joint order: MANO's 21 joints as HaMeR returns them (the OpenPose hand order): 0 wrist,
then four per digit from the palm out: thumb 1-4 (CMC, MCP, IP, tip), index 5-8 (MCP, PIP,
DIP, tip), middle 9-12, ring 13-16, little 17-20.

The synthetic hand (``pinch_keypoints``) is the ground truth the conversion is tested against:
it puts the thumb and index tips ``aperture`` apart on the gripper's closing axis, both
digits in the plane of the closing and approach axes, the wrist behind, and the other three
fingers curled beside the index, with a per-hand size and per-joint noise.
"""

from __future__ import annotations

import numpy as np

NUM_KEYPOINTS = 21
WRIST = 0
THUMB = (1, 2, 3, 4)
INDEX = (5, 6, 7, 8)
MIDDLE = (9, 10, 11, 12)
RING = (13, 14, 15, 16)
LITTLE = (17, 18, 19, 20)
THUMB_TIP, INDEX_TIP = THUMB[-1], INDEX[-1]
# An adult finger's radius about its bones: the hand's surface is this far from its keypoints.
FINGER_RADIUS = 0.008
# The bones of the two digits that touch an object in a pinch grasp (for contact distances).
DIGIT_BONES = ((WRIST, 1), (1, 2), (2, 3), (3, 4), (WRIST, 5), (5, 6), (6, 7), (7, 8))
BONES = DIGIT_BONES + tuple(
    (a, b) for chain in (MIDDLE, RING, LITTLE) for a, b in zip((WRIST, *chain[:-1]), chain, strict=True))

# A right hand in the grip frame (u: closing axis towards the index tip, v: across, a: approach
# direction), metres, without the tips (placed by the aperture). An adult hand: index 9.5 cm
# from MCP to tip, the wrist 15 cm behind the grasp point.
_WRIST = (0.01, 0.0, -0.15)
_THUMB = ((-0.005, 0.0, -0.10), (-0.02, 0.0, -0.07))           # CMC, MCP; IP from the tip
_INDEX = ((0.035, 0.0, -0.085), (0.018, 0.0, -0.045), (0.006, 0.0, -0.022))  # MCP; PIP, DIP
_CURLED = ((0.035, -0.08), (0.05, -0.06), (0.045, -0.045), (0.03, -0.05))    # (u, a) MCP..tip
_CURLED_V = (-0.02, -0.038, -0.054)                             # middle, ring, little


def pinch_keypoints(position: np.ndarray, rotation: np.ndarray, aperture: float,
                    rng: np.random.Generator | None = None, size: float = 1.0,
                    noise_m: float = 0.0, right: bool = True) -> np.ndarray:
    """(21, 3) keypoints of a hand pinching at ``position`` with its tips ``aperture`` apart.

    ``rotation`` (3, 3) has the grip frame's axes as columns: x the closing axis (thumb tip to
    index tip), z the approach direction (wrist to grasp point). ``size`` scales the hand
    (not the aperture); ``noise_m`` is the std of an independent offset of every joint.
    """
    half = aperture / 2
    local = np.zeros((NUM_KEYPOINTS, 3))
    local[WRIST] = _WRIST
    local[THUMB[0]], local[THUMB[1]] = _THUMB
    local[THUMB[2]] = (-half - 0.008, 0.0, -0.028)
    local[THUMB_TIP] = (-half, 0.0, 0.0)
    local[INDEX[0]] = _INDEX[0]
    local[INDEX[1]] = (half + _INDEX[1][0], 0.0, _INDEX[1][2])
    local[INDEX[2]] = (half + _INDEX[2][0], 0.0, _INDEX[2][2])
    local[INDEX_TIP] = (half, 0.0, 0.0)
    for chain, v in zip((MIDDLE, RING, LITTLE), _CURLED_V, strict=True):
        for joint, (u, a) in zip(chain, _CURLED, strict=True):
            local[joint] = (u, v, a)
    tips = np.zeros((NUM_KEYPOINTS, 1), bool)
    tips[[THUMB_TIP, INDEX_TIP]] = True
    local = np.where(tips, local, local * size)   # a bigger hand, the same pinch
    if not right:
        local[:, 1] *= -1
    if noise_m and rng is not None:
        local = local + rng.normal(scale=noise_m, size=local.shape)
    return np.asarray(position, float) + local @ np.asarray(rotation, float).T


def digit_points(keypoints: np.ndarray, per_bone: int = 6) -> np.ndarray:
    """(..., len(DIGIT_BONES) * per_bone, 3) points along the thumb's and index's bones: the
    hand's surface as far as a pinch grasp touches an object."""
    kp = np.asarray(keypoints, float)
    s = np.linspace(0.0, 1.0, per_bone)[:, None]
    return np.concatenate([kp[..., a, None, :] * (1 - s) + kp[..., b, None, :] * s
                           for a, b in DIGIT_BONES], axis=-2)
