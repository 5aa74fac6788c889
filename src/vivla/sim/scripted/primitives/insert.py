"""Putting an object into a container through its front opening: a fixture with a roof."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from vivla.sim.scripted.geometry import (
    CLEAR_OK,
    approach_height,
    geom_box,
    geom_footprint,
    hand_clearance,
    over_height,
)
from vivla.sim.scripted.grasps import handle_grasp
from vivla.sim.scripted.phases import Phase, PlanContext, release
from vivla.sim.scripted.scene import (
    GRIP_CLOSE,
    GRIP_OPEN,
    UP,
    Scene,
    UnsupportedTaskError,
    down_mat,
)

INSERT_CLEARANCE = 0.03  # the carried object's bottom above the container's floor on the way in
ROOF_CLEARANCE = 0.005   # and its top at least this far below the roof
INSERT_RUN = 0.15        # the straight run (m) along the way in, from where it starts
SET_DOWN = 0.004         # the bottom this far above the floor when the fingers open
INSERT_SPEED = 0.7       # the way in (1 = 5 cm/step): quick, the Robotiq's handle grip creeps
WITHDRAW = 0.06          # the open hand backs out this far before it rises
HANDLE_FACING = 0.7      # the handle must point out of the opening within acos(0.7) = 45 deg


@dataclass(frozen=True)
class FrontOpening:
    """The inside of a container open on one side (a microwave with its door open)."""

    inward: np.ndarray   # horizontal unit vector from the opening into the container
    front: float         # where the roof's front face lies along ``inward`` (a hand stays short of it)
    floor: float         # the floor's top (z)
    roof: float          # the roof's underside (z)
    middle: np.ndarray   # a point (x, y) on the line midway between the side walls
    walls: tuple[float, float]   # the side walls' inner faces, as coordinates across the opening


def front_opening(scene: Scene, region: str) -> FrontOpening | None:
    """The opening of the fixture that owns ``region``, if the region lies under a roof of it,
    with walls on three sides: rays from the region's centre up, down and along the four
    horizontal axes. Roof and floor must be collision geoms of the fixture's own body, a side
    wall any of its parts (a closed door walls the opening); what is movable is no wall. None
    for a region open above, a movable container's, or a drawer's (the drawer's floor moves
    with it: it is not the fixture's own body).
    """
    owner = scene.region_owner(region) if scene.has_region(region) else None
    if owner is None or scene.has_object(owner):
        return None
    root = scene.body_id(owner)
    parts = {int(scene.model.geom_bodyid[g]) for g in scene.collision_geoms(owner)}
    centre = scene.region_box(region).center

    def hit_on(direction: np.ndarray, bodies: set[int]) -> tuple[float, int] | None:
        hit = scene.ray(centre, direction)
        return hit if hit is not None and int(scene.model.geom_bodyid[hit[1]]) in bodies else None

    roof, floor = hit_on(UP, {root}), hit_on(-UP, {root})
    if roof is None or floor is None:
        return None
    axes = [np.array(v, float) for v in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))]
    # A side is walled by any part of the fixture, its door too: a closed door is no opening.
    sides = [(v, hit_on(v, parts)) for v in axes]
    open_sides = [v for v, hit in sides if hit is None]
    if len(open_sides) != 1:
        return None
    inward = -open_sides[0]
    across = np.array([-inward[1], inward[0], 0.0])
    reach = {sign: hit[0] for v, hit in sides if hit is not None
             for sign in (1, -1) if np.allclose(v, sign * across)}
    if len(reach) != 2:
        return None
    lo, hi = geom_box(scene, roof[1])
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    c = float(centre @ across)
    return FrontOpening(inward=inward, front=float((corners @ inward[:2]).min()),
                        floor=float(centre[2] - floor[0]), roof=float(centre[2] + roof[0]),
                        middle=(centre + 0.5 * (reach[1] - reach[-1]) * across)[:2],
                        walls=(c - reach[-1], c + reach[1]))


def insert_through_front(ctx: PlanContext, obj: str, region: str,
                         opening: FrontOpening) -> Iterator[Phase]:
    """Hold ``obj`` by its handle, carry it level through the opening, set it down, back out.

    A hand above the object cannot follow it under the roof, so the fingers pinch the handle,
    which must point out of the opening, and the hand, narrow along the way in, stops with
    its far side at the roof's front face: the object goes as deep as the handle's length
    takes it. libero_10/9's mug then stands 1-2 cm inside the heating region's front.
    """
    scene, p = ctx.scene, ctx.params
    g = scene.gripper
    found = handle_grasp(scene, obj)
    if found is None:
        raise UnsupportedTaskError(f"{obj!r} has no handle to carry it through {region!r}'s opening")
    grasp, point, outward = found
    if float(outward @ -opening.inward) < HANDLE_FACING:
        raise UnsupportedTaskError(
            f"{obj!r}'s handle points {np.round(outward, 2).tolist()}, not out of {region!r}'s "
            f"opening ({np.round(-opening.inward, 2).tolist()})")
    inward = opening.inward
    stop = opening.front - g.hand_half[1]     # the hand's centre along ``inward`` at the deepest
    rot = down_mat(scene.reachable_close_yaw(grasp.yaw, [point, point + (stop - point[:2] @ inward[:2]) * inward]))
    pre = point + p.approach_offset() + UP * 0.07
    pre[2] = max(pre[2], point[2] + approach_height(scene, obj, point))
    # The container's open door stands beside the way (libero_10/9, inits 3 and 9: the fingers
    # met it on the way to the handle and pushed it half shut, across the opening).
    root = scene.body_id(scene.region_owner(region))
    parts = [(geom_footprint(scene, gid), float(geom_box(scene, gid)[1][2]))
             for gid in scene.collision_geoms(scene.region_owner(region))
             if scene.model.geom_bodyid[gid] != root]
    over = over_height(scene, obj, scene.eef_pos(), pre, also=parts)
    if over is not None:
        here = scene.eef_pos()
        over = max(over, here[2], pre[2])   # as pick_and_place: the flat way then clears too
        if over > here[2] + 0.01:
            yield Phase("rise_clear", lambda: (np.array([*here[:2], over]), rot), GRIP_OPEN,
                        tol=0.015, max_steps=40)
        yield Phase("over", lambda: (np.array([*pre[:2], over]), rot), GRIP_OPEN,
                    tol=0.015, max_steps=80)
    yield Phase("approach", lambda: (pre, rot), GRIP_OPEN, tol=0.01, settle=0.004, max_steps=100)
    yield Phase("descend", lambda: (point, rot), GRIP_OPEN, tol=0.006, speed=0.6, align_xy=0.004,
                max_steps=60)
    hold = scene.eef_pos()
    yield Phase("grasp", lambda: (hold, rot), GRIP_CLOSE, tol=0.0, min_steps=10, max_steps=14)
    lifted = hold + UP * 0.05
    yield Phase("lift", lambda: (lifted, rot), GRIP_CLOSE, tol=0.01, speed=0.5, max_steps=40)
    hang = scene.eef_pos()[2] - scene.world_box(obj).lo[2]
    height = scene.world_box(obj).size[2]
    clearance = min(INSERT_CLEARANCE, opening.roof - ROOF_CLEARANCE - height - opening.floor)
    if clearance <= 0:
        raise UnsupportedTaskError(f"{obj!r} ({height:.3f} m) does not fit under {region!r}'s roof")
    carry_z = opening.floor + clearance + hang
    # Straight on from INSERT_RUN before the deepest point, on the line nearest the opening's
    # middle that keeps the hand clear of the door.
    eef = scene.eef_pos()
    across = np.array([-inward[1], inward[0], 0.0])
    held_across = float((scene.body_pose(obj)[0][:2] - eef[:2]) @ across[:2])
    start_in = min(float(eef[:2] @ inward[:2]), stop - INSERT_RUN)
    line = _clear_line(scene, obj, opening, rot, held_across, carry_z, (start_in, stop), parts)
    deep = across * line + inward * stop
    start = across * line + inward * start_in
    yield Phase("raise", lambda: (np.array([*eef[:2], max(carry_z, eef[2])]), rot), GRIP_CLOSE,
                tol=0.01, speed=0.5, max_steps=40)
    yield Phase("line_up", lambda: (np.array([start[0], start[1], carry_z]), rot), GRIP_CLOSE,
                tol=0.01, speed=0.5, max_steps=80)
    yield Phase("go_in", lambda: (np.array([deep[0], deep[1], carry_z]), rot), GRIP_CLOSE,
                tol=0.006, speed=INSERT_SPEED, max_steps=80)
    yield Phase("set_down", lambda: (np.array([deep[0], deep[1], opening.floor + SET_DOWN + hang]),
                                     rot), GRIP_CLOSE, tol=0.006, speed=0.3, max_steps=40)
    set_at = scene.eef_pos()
    yield release(scene, obj, set_at, rot)
    out = set_at - WITHDRAW * inward
    yield Phase("withdraw", lambda: (out, rot), GRIP_OPEN, tol=0.01, max_steps=30)
    yield Phase("retreat", lambda: (out + UP * 0.10, rot), GRIP_OPEN, tol=0.02, max_steps=30)


LINE_STEP = 0.005   # the grid (m) of ways in tried across the opening
WALL_GAP = 0.005    # the object's box keeps this far from the side walls


def _clear_line(scene: Scene, obj: str, opening: FrontOpening, rot: np.ndarray,
                held_across: float, z: float, along: tuple[float, float],
                parts: list[tuple[np.ndarray, float]]) -> float:
    """The hand's line (its coordinate across the opening) for the way in: the one nearest the
    opening's middle whose hand stays CLEAR_OK from ``parts`` (the open door) at every point
    of the way (``along``: from, to, along ``inward``), the object inside the side walls; if
    none, the clearest. libero_10/9 init 9: on the middle line the hand's end (the Panda's
    palm, 21 cm along the closing axis) met the door, 81 deg open, and stopped 23 cm short."""
    inward = opening.inward
    across = np.array([-inward[1], inward[0], 0.0])
    half = 0.5 * float(np.abs(across) @ scene.world_box(obj).size)
    lo, hi = opening.walls[0] + half + WALL_GAP, opening.walls[1] - half - WALL_GAP
    mid = float(opening.middle @ across[:2])
    if hi < lo:
        return mid - held_across
    offsets = sorted(np.arange(lo, hi + 1e-9, LINE_STEP), key=lambda c: abs(c - mid))
    yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
    obstacles = {f"part{k}": part for k, part in enumerate(parts)}
    best = None
    for c in offsets:
        line = c - held_across
        clear = min(hand_clearance(scene, obj, across * line + inward * d + UP * z, yaw, obstacles)
                    for d in np.linspace(*along, 8))
        if clear >= CLEAR_OK:
            return line
        if best is None or clear > best[0]:
            best = (clear, line)
    return best[1]
