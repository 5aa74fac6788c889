"""2-D geometry of the scene from above: footprints, hulls, the hand's clearance, widths, and
the heights at which the fingertips pass over the neighbours."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vivla.sim.scripted.scene import Scene


def wrap_half_turn(a: float) -> float:
    """Angle mod pi into [-pi/2, pi/2): parallel-jaw grasps are symmetric under a half turn."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _convex_hull(pts: np.ndarray) -> np.ndarray:
    """2-D convex hull (monotone chain), counter-clockwise."""
    pts = np.unique(np.round(pts, 6), axis=0)
    if len(pts) < 3:
        return pts

    def half(points):
        out: list[np.ndarray] = []
        for q in points:
            while len(out) >= 2 and _cross2(out[-1] - out[-2], q - out[-2]) <= 0:
                out.pop()
            out.append(q)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def footprint(scene: Scene, obj: str, spacing: float = 0.005) -> np.ndarray:
    """Points on the outline of an object's horizontal footprint (its body-frame box)."""
    pos, mat = scene.body_pose(obj)
    box = scene.local_box(obj)
    signs = np.array([[sx, sy, sz] for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)])
    corners = pos + (box.lo + signs * box.size) @ mat.T
    return _outline(corners[:, :2], spacing)


def geom_footprint(scene: Scene, g: int, spacing: float = 0.005) -> np.ndarray:
    """Points on the outline of a geom's bounding box seen from above (a fixture's part)."""
    return _outline(geom_corners(scene, g)[:, :2], spacing)


def _outline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` along the convex hull of 2-D ``points``."""
    hull = _convex_hull(points)
    pts = []
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        pts.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(pts) if pts else hull


def _inside_hull(hull: np.ndarray, q: np.ndarray) -> bool:
    if len(hull) < 3:
        return False
    edges = np.roll(hull, -1, axis=0) - hull
    return bool(np.all(_cross2(edges, q - hull) >= 0))


CLEAR_OK = 0.012   # clearance (m) to other objects that counts as free


def hand_clearance(scene: Scene, obj: str, point: np.ndarray, yaw: float,
                    obstacles: dict[str, tuple[np.ndarray, float]]) -> float:
    """Smallest horizontal gap between the hand/fingers at a grasp pose and other objects."""
    g = scene.gripper
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    best = np.inf
    for name, (pts, top) in obstacles.items():
        if name == obj:
            continue
        rel = pts - point[:2]
        pu, pv = np.abs(rel @ u), np.abs(rel @ v)
        if top > point[2] + g.hand_bottom:   # tall enough to reach the palm
            du, dv = np.maximum(pu - g.hand_half[0], 0), np.maximum(pv - g.hand_half[1], 0)
            best = min(best, float(np.hypot(du, dv).min()))
            if _inside_hull(_convex_hull(pts), point[:2]):
                best = 0.0
        if top > point[2] - g.fingertip_below_site:
            du = np.maximum(np.maximum(g.finger_span[0] - pu, pu - g.finger_span[1]), 0)
            dv = np.maximum(pv - g.finger_half_v, 0)
            best = min(best, float(np.hypot(du, dv).min()))
    return best


def object_widths(scene: Scene, obj: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """Horizontal body axes (world, 2-D) sorted narrow-first, their widths, round-ish flag."""
    _, mat = scene.body_pose(obj)
    size = scene.local_box(obj).size
    up = int(np.argmax(np.abs(mat[2])))          # body axis closest to world vertical
    horiz = sorted((i for i in range(3) if i != up), key=lambda i: size[i])
    widths = np.array([size[i] for i in horiz])
    axes = np.array([mat[:2, i] / max(np.linalg.norm(mat[:2, i]), 1e-9) for i in horiz])
    return axes, widths, bool(widths[1] < 1.15 * widths[0])


def geom_corners(scene: Scene, g: int) -> np.ndarray:
    """The 8 world-frame corners of a geom's bounding box (in its own frame)."""
    aabb = scene.model.geom_aabb[g]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return (aabb[:3] + signs * aabb[3:]) @ scene.data.geom_xmat[g].reshape(3, 3).T + scene.data.geom_xpos[g]


def geom_box(scene: Scene, g: int) -> tuple[np.ndarray, np.ndarray]:
    w = geom_corners(scene, g)
    return w.min(0), w.max(0)


APPROACH_CLEAR = 0.02   # the fingertips come down this far above a neighbour's top


def approach_height(scene: Scene, obj: str, point: np.ndarray) -> float:
    """How far above the grasp point the hand must wait so that its fingertips come down past
    the neighbours within the palm's reach instead of sweeping through them on the way
    (libero_10/1: approaching 6 cm above a 2 cm cream cheese box, the fingers toppled the
    13 cm milk carton 3 cm beside it). Movable objects only: fixtures (a cabinet over a
    drawer) would lift it above what it must reach into."""
    g = scene.gripper
    reach = g.hand_half[0]
    tops = [scene.world_box(o).hi[2] for o in scene.object_names()
            if o != obj and min_dist(footprint(scene, o), point[None, :2]) < reach]
    return max(tops, default=-np.inf) + APPROACH_CLEAR + g.fingertip_below_site - point[2]


def over_height(scene: Scene, obj: str, start: np.ndarray, end: np.ndarray,
                also: Sequence[tuple[np.ndarray, float]] = ()) -> float | None:
    """The height to rise to before going from ``start`` to ``end`` (grip-site positions) so
    that the fingertips pass APPROACH_CLEAR above every other object within the palm's reach of
    the way; None if the straight way is clear (libero_10/7: from the basket it had just
    filled, the straight way down to the cream cheese swept the fingers through the basket's
    rim and toppled it). Movable objects only, as in ``approach_height``, and the (outline,
    top) pairs in ``also`` (a fixture's part the caller knows is in the way)."""
    g = scene.gripper
    reach = g.hand_half[0]
    others = [(footprint(scene, o), scene.world_box(o).hi[2])
              for o in scene.object_names() if o != obj] + list(also)
    need = None
    for t in np.linspace(0.0, 1.0, 21):
        at = start + t * (end - start)
        for pts, top in others:
            if top + APPROACH_CLEAR > at[2] - g.fingertip_below_site and \
                    min_dist(pts, at[None, :2]) < reach:
                z = top + APPROACH_CLEAR + g.fingertip_below_site
                need = z if need is None else max(need, z)
    return need


def min_dist(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min())
