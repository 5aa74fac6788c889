"""Grasp optimisation: candidate grasps around the hand's, scored against the object's points.

As in the paper: N candidates are sampled in a 6-D neighbourhood of the hand-derived grasp at
the contact frame; a candidate is feasible if (I) the open gripper's fingers and palm hold none
of the object's points and (II) the object lies in the grasping region between the jaws (and is
narrower than the jaws open). Among the feasible ones the score prefers a stable grasp (the
object's centre of gravity close to the gripper plane, the plane of the closing and approach
axes; AnyGrasp's criterion) and a grasp close to the hand's. The winner is expressed in the
object's frame, so the manipulation phase composes it with the object's motion.

Grip frame (``vivla.sim.scripted.scene``): x is the closing axis, z the approach direction, the
origin between the finger pads; the gripper's dimensions are its ``GripperGeometry``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vivla.config import GraspSearchParams

if TYPE_CHECKING:
    from vivla.sim.scripted.scene import GripperGeometry

PALM_HEIGHT = 0.08   # m of the hand above its bottom that must be clear (the wrist beyond it)


class GraspError(ValueError):
    """No feasible grasp near the hand's (names the demo, the candidates and why they failed)."""


@dataclass(frozen=True)
class GraspResult:
    pose: np.ndarray               # (4, 4) world pose of the chosen grasp
    object_from_grasp: np.ndarray  # (4, 4) the same in the object's frame
    score: float
    feasible: int                  # feasible candidates of the ones drawn
    drawn: int
    hand_feasible: bool            # the hand's own grasp passed (I) and (II)


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (rad) of the rotation between two rotation matrices."""
    return float(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1.0, 1.0)))


def sample_candidates(pose: np.ndarray, search: GraspSearchParams, rng: np.random.Generator) -> np.ndarray:
    """(N, 4, 4): the hand's grasp first, then N - 1 perturbations of it."""
    out = np.tile(np.asarray(pose, float), (search.candidates, 1, 1))
    for i in range(1, search.candidates):
        out[i, :3, 3] += rng.normal(scale=search.position_std_m, size=3)
        angle = np.deg2rad(rng.normal(scale=search.rotation_std_deg))
        out[i, :3, :3] = rotation_about(rng.normal(size=3), angle) @ out[i, :3, :3]
    return out


def in_grip_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (N, 3) in the grip frame of ``pose`` (4, 4)."""
    return (points - pose[:3, 3]) @ pose[:3, :3]


def check_grasp(local: np.ndarray, gripper: GripperGeometry, min_region_points: int) -> str:
    """"" if the open gripper at the origin of the grip frame can close on these object points
    (N, 3), else why not."""
    u, v, a = np.abs(local[:, 0]), np.abs(local[:, 1]), local[:, 2]
    fingers_a = (a >= -gripper.hand_bottom) & (a <= gripper.fingertip_below_site)
    inner = gripper.finger_gap / 2
    if np.any(fingers_a & (u >= inner) & (u <= gripper.finger_span[1])
              & (v <= gripper.finger_half_v)):
        return "finger collision"
    if np.any((a < -gripper.hand_bottom) & (a >= -gripper.hand_bottom - PALM_HEIGHT)
              & (u <= gripper.hand_half[0]) & (v <= gripper.hand_half[1])):
        return "palm collision"
    region = fingers_a & (u < inner) & (v <= gripper.finger_half_v)
    if region.sum() < min_region_points:
        return "object not between the jaws"
    width = np.ptp(local[region, 0])
    if width > gripper.max_grasp_width:
        return f"object {width:.3f} m wide between the jaws"
    return ""


def stability(local_cog: np.ndarray, extent: float) -> float:
    """1 with the centre of gravity on the gripper plane (y = 0 in the grip frame), falling
    with its distance normalised by the object's extent."""
    return float(1.0 - min(abs(local_cog[1]) / max(extent, 1e-6), 1.0))


def optimise_grasp(hand_pose: np.ndarray, object_points: np.ndarray, object_pose: np.ndarray,
                   gripper: GripperGeometry, search: GraspSearchParams, rng: np.random.Generator,
                   where: str = "demo") -> GraspResult:
    """The best feasible grasp near ``hand_pose`` (4, 4, world) on the object whose points
    (N, 3, object frame) are placed by ``object_pose`` (4, 4, world)."""
    world = object_points @ object_pose[:3, :3].T + object_pose[:3, 3]
    cog = world.mean(axis=0)
    extent = float(np.linalg.norm(np.ptp(world, axis=0))) / 2
    candidates = sample_candidates(hand_pose, search, rng)
    best, best_score, feasible, reasons = None, -np.inf, 0, {}
    hand_ok = False
    for i, pose in enumerate(candidates):
        why = check_grasp(in_grip_frame(world, pose), gripper, search.min_region_points)
        if why:
            reasons[why] = reasons.get(why, 0) + 1
            continue
        hand_ok |= i == 0
        feasible += 1
        offset = (np.linalg.norm(pose[:3, 3] - hand_pose[:3, 3]) / max(search.position_std_m, 1e-9)
                  + rotation_angle(pose[:3, :3], hand_pose[:3, :3])
                  / max(np.deg2rad(search.rotation_std_deg), 1e-9)) / 2
        score = stability(in_grip_frame(cog[None], pose)[0], extent) - search.closeness_weight * offset
        if score > best_score:
            best, best_score = pose, score
    if best is None:
        why = ", ".join(f"{r}: {n}" for r, n in sorted(reasons.items(), key=lambda x: -x[1]))
        raise GraspError(f"{where}: none of {len(candidates)} grasps near the hand's is feasible ({why})")
    return GraspResult(best, np.linalg.inv(object_pose) @ best, float(best_score), feasible,
                       len(candidates), hand_ok)
