"""Top-down grasp choices: across an object's body, on a bowl's rim, on a lid's knob, or across
a mug's handle."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from vivla.sim.scripted.geometry import (
    CLEAR_OK,
    footprint,
    geom_box,
    hand_clearance,
    object_widths,
    wrap_half_turn,
)
from vivla.sim.scripted.scene import Box, Scene, UnsupportedTaskError


@dataclass(frozen=True)
class GraspChoice:
    yaw: float            # finger-closing direction (world, radians)
    width: float          # object width along it
    shift: float          # grasp point offset from the footprint centre, across the closing axis
    clearance: float      # gap from hand and fingers to other objects


def body_grasp_height(scene: Scene, obj: str) -> float:
    """Where a body grasp holds ``obj``: mid-height (at most 4 cm up), but high enough on a
    tall object to keep the palm clear of its top and on a flat one to keep the fingertips
    off the table."""
    g = scene.gripper
    box = scene.world_box(obj)
    height = box.size[2]
    return box.lo[2] + max(g.fingertip_below_site + 0.001, min(height / 2, 0.04),
                           height - g.finger_depth)


def choose_grasp(scene: Scene, obj: str, z_grasp: float) -> GraspChoice:
    """Closing direction across the object's narrow side, turned or shifted if the palm would
    hit a neighbour.

    The palm is much longer than the object along the closing axis, so next to a
    tall neighbour the straight grasp collides; rotating the wrist (while the
    object still fits between the fingers) or gripping off-centre along the
    object's long side usually frees it. The cheapest free candidate wins.
    """
    axes, widths, round_ish = object_widths(scene, obj)
    base = math.atan2(axes[0][1], axes[0][0])
    outline = footprint(scene, obj)
    center = outline.mean(0)
    rel = outline - center
    obstacles = {o: (footprint(scene, o), scene.world_box(o).hi[2])
                 for o in scene.object_names() if o != obj}
    candidates = []
    for deg in (0, 10, -10, 20, -20, 30, -30, 45, -45, 60, -60, 75, -75, 90):
        yaw = base + math.radians(deg)
        u = np.array([math.cos(yaw), math.sin(yaw)])
        v = np.array([-u[1], u[0]])
        width = float(widths[1]) if round_ish else float(np.ptp(rel @ u))
        if width > scene.gripper.max_grasp_width:
            continue
        # Off-centre grasps keep the finger pads (~1.5 cm wide) on the object.
        reach = 0.008 if round_ish else max(0.0, np.ptp(rel @ v) / 2 - 0.015)
        for shift in (0.0, 0.01, -0.01, 0.02, -0.02, 0.03, -0.03):
            if abs(shift) > reach:
                continue
            point = np.array([*(center + shift * v), z_grasp])
            cost = abs(deg) / 10 + abs(shift) / 0.01
            candidates.append((cost, yaw, width, shift, point))
    if not candidates:
        raise UnsupportedTaskError(f"{obj!r} is too wide for a top-down grasp")
    best: tuple[GraspChoice, float] | None = None
    for _, yaw, width, shift, point in sorted(candidates, key=lambda c: c[0]):
        c = GraspChoice(wrap_half_turn(yaw - math.pi / 2) + math.pi / 2, width, shift,
                        hand_clearance(scene, obj, point, yaw, obstacles))
        if c.clearance >= CLEAR_OK:
            return _same_side(c, yaw)
        if best is None or c.clearance > best[0].clearance:
            best = (c, yaw)
    return _same_side(*best)


def _same_side(c: GraspChoice, yaw: float) -> GraspChoice:
    """Flip the shift's sign if wrapping the yaw by a half turn flipped the across axis."""
    if math.cos(c.yaw - yaw) < 0:
        return dataclasses.replace(c, shift=-c.shift)
    return c


def graspable_width(scene: Scene, obj: str) -> float:
    return float(object_widths(scene, obj)[1][0])


RIM_GRIP_DEPTH = 0.02    # grip site below the rim of an open-top object (README: 1.5 cm slipped)
RIM_WALL = 0.006         # assumed wall thickness: the site sits this far inside the outline
RIM_GRIP_SLACK = 0.004   # grasp noise across the wall, small so both fingers stay on their side


def is_open_top(scene: Scene, obj: str) -> bool:
    """Nothing tall stands at the middle of the footprint: a bowl or mug (graspable by its rim)."""
    ids = scene.collision_geoms(obj)
    box = scene.world_box(obj)
    c = footprint(scene, obj).mean(0)
    for g in ids:
        lo, hi = geom_box(scene, g)
        if np.all(lo[:2] <= c + 0.005) and np.all(hi[:2] >= c - 0.005) \
                and hi[2] > box.lo[2] + 0.5 * box.size[2]:
            return False
    return True


def choose_rim_grasp(scene: Scene, obj: str, z_grasp: float) -> tuple[GraspChoice, np.ndarray]:
    """A point on the rim with the fingers closing radially, on the freest side.

    Sides facing the robot (-x) are preferred: the arm reaches them without
    stretching over the object.
    """
    outline = footprint(scene, obj)
    center = outline.mean(0)
    radius = float(np.median(np.linalg.norm(outline - center, axis=1)))
    obstacles = {o: (footprint(scene, o), scene.world_box(o).hi[2])
                 for o in scene.object_names() if o != obj}
    # The hand reaches ~5 cm past the object's middle: open drawers and cabinets count too.
    bottom = scene.world_box(obj).lo[2]
    for f in scene.fixture_names():
        top = scene.world_box(f).hi[2]
        if top > bottom + 0.01:   # not the table the object stands on
            obstacles[f] = (footprint(scene, f), top)
    best = None
    for deg in range(0, 360, 30):
        a = math.radians(deg)
        radial = np.array([math.cos(a), math.sin(a)])
        point = np.array([*(center + (radius - RIM_WALL) * radial), z_grasp])
        # The hand's long side runs radially, mostly over the object itself.
        clearance = hand_clearance(scene, obj, point, a, obstacles)
        cost = (1 - math.cos(a - math.pi)) * 0.5 - min(clearance, 0.05) * 20
        if best is None or cost < best[0]:
            best = (cost, a, clearance, point)
    _, a, clearance, point = best
    return GraspChoice(wrap_half_turn(a - math.pi / 2) + math.pi / 2, 2 * RIM_WALL, 0.0,
                       clearance), point


KNOB_MAX = 0.03   # widest top part gripped as a knob


def _knob_geoms(scene: Scene, obj: str) -> tuple[Box, float] | None:
    """The small part standing highest on an object, and the surface it stands on."""
    boxes = [geom_box(scene, g) for g in scene.collision_geoms(obj)]
    top = max(b[1][2] for b in boxes)
    knob = [b for b in boxes if b[1][2] > top - 0.004]
    rest = [b for b in boxes if b[1][2] <= top - 0.004]
    if not rest:
        return None
    lo, hi = np.min([b[0] for b in knob], 0), np.max([b[1] for b in knob], 0)
    shoulder = max(b[1][2] for b in rest)
    if max(hi[:2] - lo[:2]) > KNOB_MAX or top - shoulder < 0.015:
        return None
    return Box(lo, hi), shoulder


def choose_knob_grasp(scene: Scene, obj: str) -> tuple[GraspChoice, np.ndarray]:
    """Fingers across the knob, fingertips just above the surface it stands on."""
    found = _knob_geoms(scene, obj)
    if found is None:
        raise UnsupportedTaskError(f"{obj!r} has no knob to grip")
    knob, shoulder = found
    point = np.array([*knob.center[:2], shoulder + scene.gripper.fingertip_below_site + 0.003])
    size = knob.size
    yaw = 0.0 if size[0] <= size[1] else math.pi / 2   # across the knob's narrow side
    yaw = wrap_half_turn(yaw - math.pi / 2) + math.pi / 2
    return GraspChoice(yaw, float(min(size[:2])), 0.0, 1.0), point


def grip_kind(scene: Scene, obj: str) -> str | None:
    """How to hold an object: straddle it, pinch its rim, or grip its knob (None: cannot)."""
    if graspable_width(scene, obj) <= scene.gripper.max_grasp_width:
        return "body"
    if is_open_top(scene, obj):
        return "rim"
    if _knob_geoms(scene, obj) is not None:
        return "knob"
    return None


HANDLE_STANDS_OUT = 0.015  # a handle's outer geom lies this much farther from the axis than the median
HANDLE_GRIP_DOWN = 0.02    # the grip site this far below the top of the handle's outer part


def handle_grasp(scene: Scene, obj: str) -> tuple[GraspChoice, np.ndarray, np.ndarray] | None:
    """A top-down pinch across a mug's handle: (grasp, grip-site point, the handle's outward
    horizontal direction), or None if ``obj`` has no handle.

    The handle is the collision geom farthest from the object's vertical axis (the mean of its
    geoms' centres), if it lies HANDLE_STANDS_OUT beyond the median geom. The fingers close
    across it (the closing axis at right angles to the outward direction), so the hand is
    narrow along the handle's direction: the object can go through an opening with the hand
    left outside (libero_10/9's microwave, whose roof a hand above the mug would hit)."""
    geoms = scene.collision_geoms(obj)
    if len(geoms) < 3:
        return None
    centres = scene.data.geom_xpos[geoms][:, :2]
    axis = centres.mean(0)
    dist = np.linalg.norm(centres - axis, axis=1)
    k = int(np.argmax(dist))
    if dist[k] - float(np.median(dist)) < HANDLE_STANDS_OUT:
        return None
    lo, hi = geom_box(scene, int(geoms[k]))
    outward = (centres[k] - axis) / dist[k]
    across = np.array([-outward[1], outward[0]])
    yaw = wrap_half_turn(math.atan2(across[1], across[0]) - math.pi / 2) + math.pi / 2
    width = float(np.abs(across) @ (hi[:2] - lo[:2]))
    point = np.array([*(0.5 * (lo[:2] + hi[:2])), hi[2] - HANDLE_GRIP_DOWN])
    return GraspChoice(yaw, width, 0.0, 1.0), point, np.array([*outward, 0.0])
