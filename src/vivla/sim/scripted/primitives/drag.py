"""Dragging a plate, too wide to grasp, across the table into a region."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from vivla.sim.scripted.geometry import (
    CLEAR_OK,
    footprint,
    hand_clearance,
    min_dist,
    object_widths,
    wrap_half_turn,
)
from vivla.sim.scripted.phases import Phase, PlanContext
from vivla.sim.scripted.scene import GRIP_CLOSE, UP, Scene, UnsupportedTaskError, down_mat

# The closed fingers, pressed on the plate's floor, lead its centre by DRAG_LEAD: they bear on
# the inside of its leading rim, whose slope turns the hand's push into a push down and forward.
# libero_goal/5, Panda attempts 0 and 3 (throwaway scripts): a lead of 3.5 cm moved the plate
# too slowly for the step limit, 4.5 and 5.5 cm brought it into the region; led from the plate's
# centre with the hand's target fixed, the fingers slid over the plate's floor (finger geoms of
# friction 1 on a plate of 0.95 on the table) onto the rim and over it.
DRAG_LEAD = 0.045
DRAG_PRESS = 0.015      # the fingertips aimed this far below the floor: the OSC presses them on it
DRAG_SPEED = 0.5
PRESS_MIN_STEPS = 16    # the press goes on this long (the fingers bear down), then until they touch the plate
DRAG_TOL = 0.008        # a leg ends with the plate's centre this close to its waypoint
DRAG_GAP = 0.01         # the plate's footprint keeps this far from its neighbours
# A press that ends with the gripper not touching the plate met something else, the arm (UR5e
# libero_goal/5: its forearm on the cabinet's top at the plate's first press, the fingertips
# 3 mm above the floor): it presses again leaning this far away from the robot.
DRAG_LEAN = math.radians(20)
CORNER_SHIFTS = (0.0, 0.02, -0.02, 0.04, -0.04, 0.06, -0.06)   # a corner moved sideways by these (m)
SPOT_STEP = 0.01        # the grid (m) on which the plate's final spot moves within the region
SPOT_MARGIN = 0.01      # the spot stays this far inside the region's edge


def drag_to_region(ctx: PlanContext, obj: str, region: str) -> Iterator[Phase]:
    """Drag a plate into a free region of the table, around its neighbours.

    The plate's spot in the region is the one nearest the region's centre that keeps DRAG_GAP
    from the neighbours (``drag_spot``); the way there is straight or turns at one corner,
    whichever its outline sweeps clear (``drag_legs``). For each leg the closed
    fingers press on the plate's floor at its centre and lead its centre by DRAG_LEAD towards
    the waypoint until it is there; between legs they lift and press again at the new centre.
    """
    scene, p = ctx.scene, ctx.params
    box = scene.world_box(obj)
    centre = footprint(scene, obj).mean(0)
    floor = scene.surface_below(centre, box.hi[2] + 0.001)
    if floor is None or box.hi[2] - floor < 0.005:
        raise UnsupportedTaskError(f"{obj!r} has no rim to drag it by")
    depth = box.hi[2] - floor   # the floor below the plate's top: found again after each leg
    # varied by at most 2.3 mm, inside DRAG_GAP's and SPOT_MARGIN's room
    spot = drag_spot(scene, obj, region) + p.approach_offset(horizontal_only=True)[:2] * 0.3
    legs = drag_legs(scene, obj, centre, spot)
    goal_pred = ["on", obj, region]
    for k, waypoint in enumerate(legs):
        here = footprint(scene, obj).mean(0)
        z = scene.world_box(obj).hi[2] - depth + scene.gripper.fingertip_below_site - DRAG_PRESS
        press_at = np.array([*here, z])
        rot = _drag_rot(scene, obj, press_at, waypoint - here)
        above = press_at + UP * (0.07 if k == 0 else 0.03)
        yield Phase("above_plate", lambda a=above, r=rot: (a, r), GRIP_CLOSE, tol=0.01, max_steps=80)
        # The target lies below the floor: the press ends once the fingers bear on the plate.
        yield Phase("press", lambda a=press_at, r=rot: (a, r), GRIP_CLOSE, tol=0.0, speed=0.3,
                    min_steps=PRESS_MIN_STEPS, max_steps=40, until=lambda: scene.gripper_touches(obj))
        if not scene.gripper_touches(obj):
            up = scene.eef_pos() + UP * 0.03
            rot = scene.leaning_away(rot, press_at, DRAG_LEAN)
            yield Phase("press_up", lambda u=up, r=rot: (u, r), GRIP_CLOSE, tol=0.01, max_steps=30)
            yield Phase("press_leaning", lambda a=press_at, r=rot: (a, r), GRIP_CLOSE, tol=0.0,
                        speed=0.3, min_steps=PRESS_MIN_STEPS, max_steps=40,
                        until=lambda: scene.gripper_touches(obj))
        last = k == len(legs) - 1

        def lead(w=waypoint, r=rot, z=z):
            at = scene.body_pose(obj)[0][:2]
            gap = w - at
            return np.array([*(at + gap / max(float(np.linalg.norm(gap)), 1e-6) * DRAG_LEAD), z]), r

        def there(w=waypoint, last=last) -> bool:
            near = float(np.linalg.norm(scene.body_pose(obj)[0][:2] - w)) < DRAG_TOL
            return near and (not last or bool(scene.rs._eval_predicate(goal_pred)))

        yield Phase("drag", lead, GRIP_CLOSE, tol=0.0, speed=DRAG_SPEED, max_steps=150, until=there)
        up = scene.eef_pos() + UP * (0.06 if last else 0.03)
        yield Phase("lift_off", lambda u=up, r=rot: (u, r), GRIP_CLOSE, tol=0.015, max_steps=25)
    if not scene.rs._eval_predicate(goal_pred):
        ctx.failures.append(f"the drag left {obj} outside {region}")


def _drag_rot(scene: Scene, obj: str, at: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """The hand pointing down, its closing axis across the drag (the palm's long side off the
    way), turned as little as keeps it CLEAR_OK from the neighbours."""
    obstacles = _neighbours(scene, obj)
    base = math.atan2(heading[1], heading[0]) + math.pi / 2
    for turn in (0, 15, -15, 30, -30, 45, -45, 60, -60, 90):
        yaw = base + math.radians(turn)
        if hand_clearance(scene, obj, at, yaw, obstacles) >= CLEAR_OK:
            break
    else:
        yaw = base
    yaw = wrap_half_turn(yaw - math.pi / 2) + math.pi / 2
    return down_mat(scene.reachable_close_yaw(yaw, [at]))


def _neighbours(scene: Scene, obj: str) -> dict[str, tuple[np.ndarray, float]]:
    """Outlines and tops of what the plate and the hand must keep off: the other objects and
    the fixtures that stand above the table."""
    bottom = scene.world_box(obj).lo[2]
    names = [o for o in scene.object_names() if o != obj]
    names += [f for f in scene.fixture_names() if scene.world_box(f).hi[2] > bottom + 0.01]
    return {n: (outline(scene, n), scene.world_box(n).hi[2]) for n in names}


def outline(scene: Scene, name: str, spacing: float = 0.005) -> np.ndarray:
    """Points round ``name`` seen from above: a circle for a round object (a plate, a bowl),
    whose box's corners would stand 4 cm out from a plate, else its footprint."""
    if scene.has_object(name):
        _, widths, round_ish = object_widths(scene, name)
        if round_ish:
            r = float(max(widths)) / 2
            a = np.linspace(0.0, 2 * math.pi, max(8, math.ceil(2 * math.pi * r / spacing)),
                            endpoint=False)
            return footprint(scene, name).mean(0) + r * np.stack([np.cos(a), np.sin(a)], 1)
    return footprint(scene, name, spacing)


def _gaps(neighbours: dict, shape: np.ndarray, at: np.ndarray) -> dict[str, float]:
    """The distance from an outline ``shape`` moved to centre ``at`` to each neighbour."""
    moved = shape + at
    return {n: min_dist(moved, pts) for n, (pts, _) in neighbours.items()}


def drag_spot(scene: Scene, obj: str, region: str) -> np.ndarray:
    """Where in ``region`` the plate's centre goes: the point of a SPOT_STEP grid (SPOT_MARGIN
    inside the region's edge) nearest its centre whose footprint keeps DRAG_GAP from the
    neighbours; if none does, the freest. libero_goal/5: the cream cheese stands just in front
    of the stove's front region, so the plate goes to the region's back."""
    box = scene.region_box(region)
    shape = outline(scene, obj) - footprint(scene, obj).mean(0)
    neighbours = _neighbours(scene, obj)
    centre = box.center[:2]
    axes = [np.arange(box.lo[i] + SPOT_MARGIN, box.hi[i] - SPOT_MARGIN + 1e-9, SPOT_STEP)
            for i in range(2)]
    spots = sorted((np.array([x, y]) for x in axes[0] for y in axes[1]),
                   key=lambda s: float(np.linalg.norm(s - centre)))
    best = None
    for s in spots or [centre]:
        gap = min(_gaps(neighbours, shape, s).values(), default=np.inf)
        if gap >= DRAG_GAP:
            return s
        if best is None or gap > best[0]:
            best = (gap, s)
    return best[1]


def drag_legs(scene: Scene, obj: str, start: np.ndarray, spot: np.ndarray) -> list[np.ndarray]:
    """The waypoints from ``start`` to ``spot``: straight, or by one corner (along the table's
    x or y axis first, that leg shifted by up to 6 cm; the shorter ways first), the first way
    whose swept outline keeps half DRAG_GAP from each neighbour (from one it starts nearer to,
    never nearer than it starts); if none does, the clearest. libero_goal/5: the straight way
    would drag the plate into the cream cheese, and straight along y it brushes the cheese."""
    shape = outline(scene, obj) - footprint(scene, obj).mean(0)
    neighbours = _neighbours(scene, obj)
    need = {n: min(DRAG_GAP / 2, g - 0.002) for n, g in _gaps(neighbours, shape, start).items()}
    corners = [np.array([start[0] + d, spot[1]]) for d in CORNER_SHIFTS]
    corners += [np.array([spot[0], start[1] + d]) for d in CORNER_SHIFTS]
    ways = [[spot]] + sorted(([c, spot] for c in corners), key=lambda w: float(
        np.linalg.norm(w[0] - start) + np.linalg.norm(spot - w[0])))
    best = None
    for way in ways:
        points, at = [], start
        for w in way:
            points += [at + t * (w - at) for t in np.linspace(0.0, 1.0, 11)[1:]]
            at = w
        margin = min((g - need[n] for q in points for n, g in _gaps(neighbours, shape, q).items()),
                     default=np.inf)
        if margin >= 0:
            return way
        if best is None or margin > best[0]:
            best = (margin, way)
    return best[1]
