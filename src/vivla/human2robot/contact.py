"""Video parsing: contact start and end from point-cloud distances (the paper's interaction
markers), and the grasping and manipulation phases between them.

d_t is the distance between the hand's points and an object's points at frame t (open3d's
nearest-neighbour distances); contact starts at t_b where d_{t-1} > eps and d_t <= eps and ends
at t_e where d_{t-1} <= eps and d_t > eps. The grasped object is the one with the longest
contact; its target is the object it is closest to when the contact ends (where the hand
released it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vivla.human2robot.demo_format import HumanDemo
from vivla.human2robot.hand import FINGER_RADIUS, digit_points


class ContactError(ValueError):
    """No contact to segment a demonstration by (names the demo and the closest approach)."""


def cloud_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The smallest distance between two point clouds (N, 3) and (M, 3)."""
    import open3d as o3d

    pa = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(a, np.float64)))
    pb = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(b, np.float64)))
    return float(np.min(np.asarray(pa.compute_point_cloud_distance(pb))))


def posed_points(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, 3) points of an object's frame placed by its (4, 4) pose."""
    return points @ pose[:3, :3].T + pose[:3, 3]


def hand_object_distances(demo: HumanDemo) -> np.ndarray:
    """(T, K) distance of the surface of the hand's thumb and index (``FINGER_RADIUS`` around
    their bones) to every object, per frame; negative where the keypoints say the finger
    sinks into it."""
    hand = digit_points(demo.keypoints_world())
    poses = demo.object_poses_world()
    return np.array([[cloud_distance(hand[t], posed_points(demo.object_points[name], poses[t, k]))
                      for k, name in enumerate(demo.object_names)]
                     for t in range(demo.length)]) - FINGER_RADIUS


def median_filter(series: np.ndarray, frames: int) -> np.ndarray:
    """A running median over ``frames`` (odd) along axis 0, edges repeated: the estimators'
    per-frame noise would otherwise split one contact into many."""
    if frames <= 1:
        return np.asarray(series)
    half = frames // 2
    padded = np.concatenate([series[:1].repeat(half, 0), series, series[-1:].repeat(half, 0)])
    windows = np.lib.stride_tricks.sliding_window_view(padded, frames, axis=0)
    return np.median(windows, axis=-1)


def contact_intervals(distance: np.ndarray, eps: float) -> list[tuple[int, int]]:
    """[(t_b, t_e)] of a distance series: the frames from contact start to the last frame in
    contact (t_e - 1 in the paper's notation; a contact still on at the end ends at T - 1)."""
    near = np.asarray(distance) <= eps
    edges = np.diff(near.astype(np.int8))
    starts = list(np.flatnonzero(edges == 1) + 1)
    ends = list(np.flatnonzero(edges == -1))
    if near[0]:
        starts.insert(0, 0)
    if near[-1]:
        ends.append(len(near) - 1)
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


@dataclass(frozen=True)
class Segmentation:
    """The phases of a pick-and-place demonstration (frame indices, inclusive)."""

    grasped: int            # index of the grasped object in the demo's objects
    contact_start: int      # first frame of the hand-object contact (end of the grasping phase)
    contact_end: int        # last frame of the contact (end of the manipulation phase)
    target: int | None      # the object the grasped one is brought to (None: no other object)
    target_distance: float  # their distance when the contact ends (m)


def segment(demo: HumanDemo, hand_eps: float, smooth_frames: int = 1) -> Segmentation:
    """Contact start and end of the longest hand-object contact (distances median-filtered over
    ``smooth_frames``), and its target object."""
    dist = median_filter(hand_object_distances(demo), smooth_frames)
    best: tuple[int, int, int] | None = None
    for k in range(dist.shape[1]):
        for s, e in contact_intervals(dist[:, k], hand_eps):
            if best is None or e - s > best[2] - best[1]:
                best = (k, s, e)
    if best is None:
        k = int(np.argmin(dist.min(axis=0)))
        raise ContactError(f"{demo.name}: the hand never comes within {hand_eps} m of an object "
                           f"(closest: {demo.object_names[k]!r} at {dist[:, k].min():.3f} m)")
    k, s, e = best
    poses = demo.object_poses_world()
    grasped = demo.object_points[demo.object_names[k]]
    target, target_distance = None, float("inf")
    for j, name in enumerate(demo.object_names):
        if j == k:
            continue
        # at the contact's end the grasped object is where the hand brought it
        d = cloud_distance(posed_points(grasped, poses[e, k]),
                           posed_points(demo.object_points[name], poses[e, j]))
        if d < target_distance:
            target, target_distance = j, d
    return Segmentation(k, s, e, target, target_distance)
