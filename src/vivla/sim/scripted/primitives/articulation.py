"""Articulation skills for the scripted demonstrator: drawers, doors, knobs.

Each skill is a primitive like ``pick_and_place``: a generator of waypoint
``Phase``s that reads the articulation's joint, its moving body and that body's
collision geoms from the live simulator (handle, door edge, knob ridge), so no
position is hard-coded. Joint targets come from LIBERO's own articulation
ranges, the ones its ``open`` / ``close`` / ``turnon`` predicates check.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

from vivla.sim.scripted.geometry import geom_box, object_widths, wrap_half_turn
from vivla.sim.scripted.phases import Phase, PlanContext
from vivla.sim.scripted.scene import (
    GRIP_CLOSE,
    GRIP_HOLD,
    GRIP_OPEN,
    UP,
    Box,
    Scene,
    UnsupportedTaskError,
    down_mat,
    leaning,
    rot_error,
)

# A drawer-closing hand leans this far (rad) into the push, its fingers leading: pointing
# straight down at libero_10's bottom drawer, the Panda's forearm met the cabinet's front
# 5 cm before the drawer shut.
CLOSE_LEAN = math.radians(20)
# How far (rad) a frontal handle grasp points below level, per robot. Level and across the
# arm's reach, a UR5e's hand is at its wrist's singular pose (wrist 1 and 3 axes parallel,
# wrist 2 at -pi): UR5e libero_goal/0's reach stopped 2.8 cm short of the bar, the forearm on
# the Robotiq's knuckle. The Panda's seventh joint keeps it out of that pose.
HANDLE_TILT = {"UR5e": math.radians(15)}
# A tilted hand's fingers close this much from open before it reaches for the bar: fully open,
# the Robotiq's upper fingertip met the drawer above. Its linkage goes on closing a little
# after the command stops (pads 9.9 cm apart open, 7.0 after the 4 closing steps, 6.3 settled).
HANDLE_NARROW = 0.025
# and holds the bar this much deeper (m): at the level hand's depth 2 of UR5e libero_goal/0's
# first 10 attempts closed on the bar with the upper fingertip alone and slid off it.
HANDLE_TILTED_DEPTH = 0.005

# ----------------------------------------------------------------------------------------
# Articulations in the simulator
# ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Articulation:
    """One joint of a fixture (a drawer's slide, a door's or knob's hinge)."""

    name: str            # the BDDL name the goal uses (object or region)
    owner: str           # the fixture or object that has the joint
    joint: int           # MuJoCo joint id
    body: int            # the body the joint moves

    def qpos(self, scene: Scene) -> float:
        return float(scene.data.qpos[scene.model.jnt_qposadr[self.joint]])

    def is_slide(self, scene: Scene) -> bool:
        return int(scene.model.jnt_type[self.joint]) == mujoco.mjtJoint.mjJNT_SLIDE

    def axis(self, scene: Scene) -> np.ndarray:
        return scene.data.xaxis[self.joint].copy()

    def anchor(self, scene: Scene) -> np.ndarray:
        return scene.data.xanchor[self.joint].copy()

    def ranges(self, scene: Scene) -> dict:
        return scene.rs.get_object(self.owner).object_properties["articulation"]


def articulation(scene: Scene, name: str) -> Articulation:
    """The joint a goal's ``open`` / ``close`` / ``turnon`` argument refers to."""
    rs = scene.rs
    if scene.has_region(name):
        joints = list(getattr(rs.object_sites_dict[name], "joints", []) or [])
        owner = scene.region_owner(name)
    else:
        obj = rs.get_object(name)
        joints = list(getattr(obj, "joints", []) or []) if obj is not None else []
        owner = name
    m = scene.model
    ids = [m.joint(j).id for j in joints if m.jnt_type[m.joint(j).id]
           in (mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE)]
    if not ids or owner is None:
        raise UnsupportedTaskError(f"{name!r} has no slide or hinge joint to move")
    j = ids[0]
    return Articulation(name, owner, j, int(m.jnt_bodyid[j]))


def moving_geoms(scene: Scene, body: int) -> list[int]:
    """Collision geoms of a body and its children (a drawer with its handle, a door)."""
    m = scene.model
    bodies = {body}
    for b in range(body + 1, m.nbody):
        if m.body_parentid[b] in bodies:
            bodies.add(b)
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] in bodies
            and (m.geom_contype[g] or m.geom_conaffinity[g])]


def _extreme_geom(scene: Scene, geoms: list[int], direction: np.ndarray) -> Box:
    """World box of the geom that reaches furthest along ``direction`` (a drawer's handle)."""
    boxes = [geom_box(scene, g) for g in geoms]
    reach = [max(lo @ direction, hi @ direction) for lo, hi in boxes]
    lo, hi = boxes[int(np.argmax(reach))]
    return Box(lo, hi)


def _range_target(ranges: dict, key: str, current: float) -> float:
    """A joint value just inside LIBERO's range for ``key`` (open, close, turnon).

    The predicates compare against the range's near end; aim a little past it,
    short of the far end (often the joint limit). A joint already inside the range
    stays where it is: some of libero_10/8's initial states have the stove on, and
    aiming past the range's near end turned it off.
    """
    lo, hi = sorted(ranges[key])
    if lo <= current <= hi:
        return current
    near, far = (lo, hi) if abs(current - lo) < abs(current - hi) else (hi, lo)
    step = min(0.6 * abs(far - near), 0.25)
    return near + math.copysign(step, far - near)


def _horizontal(v: np.ndarray) -> np.ndarray:
    v = np.array([v[0], v[1], 0.0])
    return v / max(np.linalg.norm(v), 1e-9)


def facing_mat(approach: np.ndarray, close_axis: np.ndarray) -> np.ndarray:
    """Gripper pointing along ``approach`` with the fingers closing along ``close_axis``."""
    z = approach / np.linalg.norm(approach)
    x = close_axis - (close_axis @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _closer_mat(scene: Scene, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cur = scene.eef_mat()
    return a if np.linalg.norm(rot_error(a, cur)) <= np.linalg.norm(rot_error(b, cur)) else b


# ----------------------------------------------------------------------------------------
# Drawers
# ----------------------------------------------------------------------------------------

def _drawer(scene: Scene, art: Articulation, key: str) -> tuple[float, np.ndarray, Box]:
    """Target joint value, the horizontal direction the drawer moves to reach it, its handle."""
    ranges = art.ranges(scene)
    target = _range_target(ranges, key, art.qpos(scene))
    # From the ranges, not the current value: a drawer already past the target still opens outwards.
    opening = _horizontal(art.axis(scene) * np.sign(
        np.mean(ranges["default_open_ranges"]) - np.mean(ranges["default_close_ranges"])))
    move = opening if key.endswith("open_ranges") else -opening
    handle = _extreme_geom(scene, moving_geoms(scene, art.body), opening)
    return target, move, handle


def _reached(scene: Scene, art: Articulation, target: float, start: float, frac: float = 1.0):
    """Has the joint gone ``frac`` of the way from ``start`` to ``target``?"""
    goal = start + frac * (target - start)
    return (art.qpos(scene) - goal) * np.sign(target - start) >= 0


def open_drawer(ctx: PlanContext, art: Articulation) -> Iterator[Phase]:
    """Grasp the handle bar from the front (fingers closing vertically) and pull it out.

    Seen from above, the gap between a handle bar and the drawer front is
    narrower than a fingertip, so a top-down hook does not fit; a frontal grasp
    holds the bar itself. A robot in ``HANDLE_TILT`` points its hand that far below level
    and narrows its fingers (``HANDLE_NARROW``) before it reaches for the bar.
    """
    scene, p = ctx.scene, ctx.params
    start = art.qpos(scene)
    target, pull, handle = _drawer(scene, art, "default_open_ranges")
    if _reached(scene, art, target, start) or abs(target - start) < 1e-4:
        return
    tilt = HANDLE_TILT.get(scene.robot, 0.0)
    into = -pull * math.cos(tilt) - UP * math.sin(tilt)
    rot = _closer_mat(scene, facing_mat(into, UP), facing_mat(into, -UP))
    along = np.cross(UP, pull)
    s = p.noise.grasp_offset_m
    o_along = float(np.clip(p.rng.normal(0, s), -2 * s, 2 * s)) if s > 0 else 0.0
    body0 = scene.data.xpos[art.body].copy()
    # Pads (centred ~4 mm behind the site) on the bar's middle; follows the drawer as it moves.
    # Tilted, the site goes deeper (horizontally), or only the upper fingertip holds the bar.
    depth = 0.004 + (HANDLE_TILTED_DEPTH if tilt else 0.0)
    local = handle.center - body0 + o_along * along - depth * pull

    def grip_point():
        return scene.data.xpos[art.body] + local

    fingers = GRIP_OPEN
    if tilt:
        pos0, mat0 = scene.eef_pos(), scene.eef_mat()
        # min_steps: the target is the pose itself, which would count as reached at once
        yield Phase("open_grip", lambda p0=pos0, m0=mat0: (p0, m0), GRIP_OPEN, tol=0.0,
                    min_steps=1, max_steps=12,
                    until=lambda: scene.pad_gap() >= scene.gripper.finger_gap)
        narrowed = scene.pad_gap() - HANDLE_NARROW
        yield Phase("narrow_grip", lambda p0=pos0, m0=mat0: (p0, m0), GRIP_CLOSE, tol=0.0,
                    min_steps=1, max_steps=8, until=lambda: scene.pad_gap() <= narrowed)
        fingers = GRIP_HOLD
    pre = p.approach_offset() * 0.5 - into * 0.10
    yield Phase("to_handle", lambda: (grip_point() + pre + UP * 0.04, rot), fingers,
                tol=0.015, max_steps=90)
    yield Phase("face_handle", lambda: (grip_point() - into * 0.08, rot), fingers, tol=0.008,
                settle=0.004, max_steps=50)
    yield Phase("reach_handle", lambda: (grip_point(), rot), fingers, tol=0.005, speed=0.5,
                max_steps=40)
    at_handle = scene.eef_pos()
    yield Phase("grip_handle", lambda: (at_handle, rot), GRIP_CLOSE, tol=0.0,
                min_steps=8, max_steps=8)
    distance = abs(target - art.qpos(scene)) + 0.03
    end = scene.eef_pos() + pull * distance
    yield Phase("pull", lambda: (end, rot), GRIP_CLOSE, tol=0.01, speed=0.5, max_steps=80,
                until=lambda: _reached(scene, art, target, start))
    if not _reached(scene, art, target, start, 0.9):
        ctx.failures.append(f"{art.name} only reached {art.qpos(scene):.3f} of {target:.3f}")
    here = scene.eef_pos()
    yield Phase("let_go", lambda: (here, rot), GRIP_OPEN, tol=0.0, min_steps=6, max_steps=6)
    yield Phase("back_off", lambda: (here + pull * 0.06, rot), GRIP_OPEN, tol=0.015,
                max_steps=30)
    yield from _rise(scene, here + pull * 0.06, 0.10)


def close_drawer(ctx: PlanContext, art: Articulation) -> Iterator[Phase]:
    """Push the handle with the closed fingers, gripper pointing down."""
    scene, p = ctx.scene, ctx.params
    start = art.qpos(scene)
    target, push, handle = _drawer(scene, art, "default_close_ranges")
    if _reached(scene, art, target, start) or abs(target - start) < 1e-4:
        return
    # Closing axis across the push: the fingers' thin side meets the handle.
    yaw = math.atan2(push[1], push[0]) + math.pi / 2
    rot = leaning(_closer_mat(scene, down_mat(yaw), down_mat(yaw + math.pi)), push, CLOSE_LEAN)
    front = handle.center - push * (handle.size @ np.abs(push) / 2 + 0.02)
    front[2] = handle.center[2]
    front += p.approach_offset(horizontal_only=True) * np.abs(np.cross(UP, push))
    yield Phase("above_handle", lambda: (front + UP * 0.08, rot), GRIP_CLOSE, tol=0.012,
                max_steps=90)
    yield Phase("lower_to_handle", lambda: (front, rot), GRIP_CLOSE, tol=0.006, speed=0.6,
                settle=0.004, max_steps=40)
    # Aim well past the closed position: the drawer's damping needs the force of a large
    # position error; the phase ends as soon as LIBERO would call it closed.
    end = front + push * (abs(target - start) + 0.10)
    yield Phase("push", lambda: (end, rot), GRIP_CLOSE, tol=0.008, speed=0.8, max_steps=90,
                until=lambda: _reached(scene, art, target, start))
    if not _reached(scene, art, target, start):
        ctx.failures.append(f"{art.name} stopped at {art.qpos(scene):.4f}, target {target:.4f}")
    here = scene.eef_pos()
    yield Phase("back_off", lambda: (here - push * 0.05, rot), GRIP_CLOSE, tol=0.015,
                max_steps=30)
    yield from _rise(scene, here - push * 0.05, 0.08)


def _rise(scene: Scene, base: np.ndarray, height: float) -> Iterator[Phase]:
    """Move straight up and turn the gripper back to pointing down."""
    top = base + UP * height
    yield Phase("rise", lambda: (top, down_mat(math.pi / 2)), GRIP_OPEN, tol=0.02, max_steps=40)


# ----------------------------------------------------------------------------------------
# Doors (hinged, vertical axis)
# ----------------------------------------------------------------------------------------

def close_door(ctx: PlanContext, art: Articulation) -> Iterator[Phase]:
    """Sweep the door shut from its outer face, the fingers leading it round the hinge."""
    scene = ctx.scene
    start = art.qpos(scene)
    target = _range_target(art.ranges(scene), "default_close_ranges", start)
    if _reached(scene, art, target, start) or abs(target - start) < 1e-4:
        return
    axis_z = float(np.sign(art.axis(scene)[2]) or 1.0)
    turn = float(np.sign(target - start)) * axis_z      # world yaw direction that closes it
    hinge = art.anchor(scene)
    boxes = [geom_box(scene, g) for g in moving_geoms(scene, art.body)]
    lo = np.min([b[0] for b in boxes], 0)
    hi = np.max([b[1] for b in boxes], 0)
    centres = [0.5 * (b[0] + b[1]) for b in boxes]
    far = max(centres, key=lambda c: np.linalg.norm(c[:2] - hinge[:2]))
    angle0 = math.atan2(far[1] - hinge[1], far[0] - hinge[0])
    radius = 0.75 * float(np.linalg.norm(far[:2] - hinge[:2]))
    z = lo[2] + 0.6 * (hi[2] - lo[2])
    standoff = 0.035   # site off the door's mid-plane: half the door plus the fingers

    def door_angle() -> float:
        return angle0 + (art.qpos(scene) - start) * axis_z

    def pusher(lead: float) -> np.ndarray:
        a = door_angle() + turn * lead
        d = np.array([math.cos(a), math.sin(a), 0.0])
        n = turn * np.cross(UP, d)   # the way the door's face moves as it closes
        return np.array([*(hinge[:2] + radius * d[:2] - standoff * n[:2]), z])

    def facing(lead: float = 0.0) -> np.ndarray:
        yaw = door_angle() + turn * lead   # closing axis along the door: thin side against it
        return down_mat(wrap_half_turn(yaw - math.pi / 2) + math.pi / 2)

    yield Phase("above_door", lambda: (pusher(0.0) + UP * 0.10, facing()), GRIP_CLOSE,
                tol=0.015, max_steps=90)
    yield Phase("beside_door", lambda: (pusher(0.0), facing()), GRIP_CLOSE, tol=0.008,
                speed=0.6, max_steps=50)
    yield Phase("sweep", lambda: (pusher(0.35), facing(0.2)), GRIP_CLOSE, tol=0.0, speed=0.6,
                max_steps=120, until=lambda: _reached(scene, art, target, start))
    if not _reached(scene, art, target, start):
        ctx.failures.append(f"{art.name} stopped at {art.qpos(scene):.3f}, target {target:.3f}")
    yield from _rise(scene, scene.eef_pos(), 0.08)


# ----------------------------------------------------------------------------------------
# Knobs
# ----------------------------------------------------------------------------------------

def turn_knob(ctx: PlanContext, art: Articulation, key: str = "default_turnon_ranges"
              ) -> Iterator[Phase]:
    """Grip the knob's ridge on its rotation axis and twist the wrist."""
    scene, p = ctx.scene, ctx.params
    start = art.qpos(scene)
    target = _range_target(art.ranges(scene), key, start)
    if _reached(scene, art, target, start):
        return
    axis = art.axis(scene)
    anchor = art.anchor(scene)
    boxes = [geom_box(scene, g) for g in moving_geoms(scene, art.body)]
    top = max(b[1][2] for b in boxes)
    # The ridge: the geoms that stand well above the knob's base.
    ridge = [b for b in boxes if b[1][2] > top - 0.02]
    pts = np.concatenate([np.array([[b[0][0], b[0][1]], [b[1][0], b[1][1]],
                                    [b[0][0], b[1][1]], [b[1][0], b[0][1]]]) for b in ridge])
    centred = pts - pts.mean(0)
    long_axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    yaw = math.atan2(long_axis[1], long_axis[0]) + math.pi / 2   # close across the ridge
    base_top = min(b[1][2] for b in boxes)
    grip = np.array([anchor[0], anchor[1], max(top - 0.012, base_top + 0.022)])
    turn = float(np.sign(target - start)) * float(np.sign(axis[2]) or 1.0)
    twist = abs(target - start) + 0.25
    rot0 = _closer_mat(scene, down_mat(yaw), down_mat(yaw + math.pi))
    yaw0 = math.atan2(rot0[1, 0], rot0[0, 0])
    pre = p.approach_offset() * 0.5 + UP * 0.08
    yield Phase("above_knob", lambda: (grip + pre, rot0), GRIP_OPEN, tol=0.01, settle=0.004,
                max_steps=90)
    yield Phase("onto_knob", lambda: (grip, rot0), GRIP_OPEN, tol=0.005, speed=0.5,
                align_xy=0.004, max_steps=40)
    yield Phase("grip_knob", lambda h=grip: (h, rot0), GRIP_CLOSE, tol=0.0, min_steps=8,
                max_steps=8)
    yield Phase("twist", lambda: (grip, down_mat(yaw0 + turn * twist)), GRIP_CLOSE, tol=0.0,
                max_steps=60, until=lambda: _reached(scene, art, target, start))
    if not _reached(scene, art, target, start):
        ctx.failures.append(f"{art.name} turned to {art.qpos(scene):.3f}, target {target:.3f}")
    here = scene.eef_pos()
    twisted = scene.eef_mat()
    yield Phase("release_knob", lambda: (here, twisted), GRIP_OPEN, tol=0.0, min_steps=6,
                max_steps=6)
    yield Phase("rise", lambda: (here + UP * 0.10, twisted), GRIP_OPEN, tol=0.02, max_steps=30)


# ----------------------------------------------------------------------------------------
# Drawers as places
# ----------------------------------------------------------------------------------------

def opened_drawer_box(scene: Scene, art: Articulation) -> Box:
    """Where the drawer will be once pulled open (its geoms moved by the travel)."""
    target, pull, _ = _drawer(scene, art, "default_open_ranges")
    shift = pull * abs(target - art.qpos(scene))
    boxes = [geom_box(scene, g) for g in moving_geoms(scene, art.body)]
    return Box(np.min([b[0] for b in boxes], 0) + shift, np.max([b[1] for b in boxes], 0) + shift)


def is_drawer_region(scene: Scene, region: str) -> bool:
    """A region inside a drawer (a site moved by a slide joint with open/close ranges)."""
    if not scene.has_region(region) or not getattr(scene.rs.object_sites_dict[region], "joints", None):
        return False
    try:
        art = articulation(scene, region)
    except UnsupportedTaskError:
        return False
    return art.is_slide(scene) and "default_open_ranges" in art.ranges(scene)


def is_closed_drawer(scene: Scene, region: str) -> bool:
    """A region inside a drawer that is not open (things cannot go in yet)."""
    return is_drawer_region(scene, region) and not scene.rs.object_states_dict[region].is_open()


def drawer_front_spot(scene: Scene, region: str, obj: str, place):
    """Shift a release point in a drawer towards its open end.

    The drawer's back half is under the cabinet's next front panel; an object
    lowered there hits it.
    """
    art = articulation(scene, region)
    _, pull, _ = _drawer(scene, art, "default_open_ranges")
    half = float(scene.region_box(region).size @ np.abs(pull)) / 2
    radius = float(object_widths(scene, obj)[1][1]) / 2
    shift = pull * max(0.0, half - radius - 0.012)

    def spot(hang: float) -> np.ndarray:
        return place(hang) + shift
    return spot
