"""Pushing a flat object, too wide to grasp, across the table into a region."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from vivla.sim.scripted.geometry import footprint, hand_clearance, object_widths, wrap_half_turn
from vivla.sim.scripted.phases import Phase, PlanContext
from vivla.sim.scripted.scene import GRIP_CLOSE, UP, Scene, down_mat

# The pushing hand leans this far (rad) away from the robot: pointing straight down behind a
# plate at the table's far side, the Panda's arm stretched to its elbow limit and never moved it.
PUSH_LEAN = math.radians(30)


def push_to_region(ctx: PlanContext, obj: str, region: str, tries: int = 4) -> Iterator[Phase]:
    """Slide a flat object (too wide to grasp) across the table into a region.

    The closed fingers go down just above the table behind the object's edge
    and push towards the region's centre, the hand leaning away from the robot
    (``PUSH_LEAN``) to reach far. Where the hand would not fit behind
    the object (a cabinet there), it turns its long side away, then the push
    bends by up to 90 degrees and goes part of the way; after each push the
    object is measured again.
    """
    scene, p = ctx.scene, ctx.params
    goal_pred = ["on", obj, region]
    aim = p.approach_offset(horizontal_only=True)[:2] * 0.3
    for attempt in range(tries):
        if scene.rs._eval_predicate(goal_pred):
            return
        goal = scene.region_box(region).center[:2] + aim
        centre = scene.body_pose(obj)[0][:2]
        gap = goal - centre
        dist = float(np.linalg.norm(gap))
        if dist < 0.01:
            return
        radius = float(object_widths(scene, obj)[1][1]) / 2
        table = scene.world_box(obj).lo[2]
        z = table + 0.016   # fingertips ~6 mm over the table
        obstacles = _push_obstacles(scene, obj)
        heading = math.atan2(gap[1], gap[0])
        chosen = None
        for deg in (0, 15, -15, 30, -30, 45, -45, 60, -60, 75, -75, 90, -90):
            a = heading + math.radians(deg)
            d = np.array([math.cos(a), math.sin(a), 0.0])
            start = np.array([*(centre - d[:2] * (radius + 0.025)), z])
            # The closed fingers push whichever way the hand is turned: turn its long side
            # (the palm, ~21 cm on the Panda) away from a neighbour before bending the push.
            for turn in (0, 15, -15, 30, -30, 45, -45, 60, -60, 90):
                yaw = a + math.pi / 2 + math.radians(turn)
                if hand_clearance(scene, obj, start, yaw, obstacles) >= 0.01:
                    chosen = (deg, d, start, yaw)
                    break
            if chosen is not None:
                break
        if chosen is None:
            ctx.failures.append(f"no room behind {obj} to push it")
            return
        deg, push, start, yaw = chosen
        # A bent push is a detour leg (it moves the object where the hand fits behind it).
        length = dist if deg == 0 else 0.12
        end = start + push * (length + 0.005)
        yaw = scene.reachable_close_yaw(wrap_half_turn(yaw - math.pi / 2) + math.pi / 2, [start, end])
        rot = scene.leaning_away(down_mat(yaw), start, _lean(scene, start, yaw, z - table))
        yield Phase("above_push", lambda s=start, r=rot: (s + UP * 0.07, r), GRIP_CLOSE,
                    tol=0.012, max_steps=80)
        yield Phase("lower_push", lambda s=start, r=rot: (s, r), GRIP_CLOSE, tol=0.006,
                    speed=0.6, settle=0.004, align_xy=0.006, max_steps=40)
        yield Phase("push", lambda e=end, r=rot: (e, r), GRIP_CLOSE, tol=0.015, speed=0.4,
                    max_steps=100, until=lambda g=goal: bool(
                        np.linalg.norm(scene.body_pose(obj)[0][:2] - g) < 0.01))
        here = scene.eef_pos()
        yield Phase("lift_off", lambda h=here - push * 0.02, r=rot: (h + UP * 0.06, r),
                    GRIP_CLOSE, tol=0.015, max_steps=25)
        if not scene.rs._eval_predicate(goal_pred):
            ctx.failures.append(f"push {attempt} left {obj} outside {region}")


def _lean(scene: Scene, at: np.ndarray, yaw: float, site_height: float) -> float:
    """The largest lean up to ``PUSH_LEAN`` that keeps the palm 1 cm above the table: leaning
    lowers the palm's end toward the robot by its reach along the lean times sin(lean)."""
    g = scene.gripper
    away = np.asarray(at)[:2] - scene.base_xy()
    along = abs(math.cos(yaw - math.atan2(away[1], away[0]))) * g.hand_half[0]
    lean = PUSH_LEAN
    while lean > 0 and site_height + g.hand_bottom * math.cos(lean) - along * math.sin(lean) < 0.01:
        lean -= math.radians(5)
    return max(lean, 0.0)


def _push_obstacles(scene: Scene, obj: str) -> dict:
    """Footprints and tops of what the pushing hand must not hit (objects and fixtures)."""
    bottom = scene.world_box(obj).lo[2]
    names = [o for o in scene.object_names() if o != obj]
    names += [f for f in scene.fixture_names() if scene.world_box(f).hi[2] > bottom + 0.01]
    return {n: (footprint(scene, n), scene.world_box(n).hi[2]) for n in names}
