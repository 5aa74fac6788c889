"""Putting an object into a container through its front opening: a fixture with a roof."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from vivla.sim.scripted.geometry import approach_height, geom_box, over_height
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


def front_opening(scene: Scene, region: str) -> FrontOpening | None:
    """The opening of the fixture that owns ``region``, if the region lies under a roof of it,
    with walls on three sides: rays from the region's centre up, down and along the four
    horizontal axes, where a wall is a collision geom of the fixture's own body (not its door,
    nor anything movable). None for a region open above, a movable container's, or a drawer's
    (the drawer's floor moves with it: it is not the fixture's own body).
    """
    owner = scene.region_owner(region) if scene.has_region(region) else None
    if owner is None or scene.has_object(owner):
        return None
    root = scene.body_id(owner)
    centre = scene.region_box(region).center

    def wall(direction: np.ndarray) -> tuple[float, int] | None:
        hit = scene.ray(centre, direction)
        if hit is None or scene.model.geom_bodyid[hit[1]] != root:
            return None
        return hit

    roof, floor = wall(UP), wall(-UP)
    if roof is None or floor is None:
        return None
    axes = [np.array(v, float) for v in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))]
    sides = [(v, wall(v)) for v in axes]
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
    return FrontOpening(inward=inward, front=float((corners @ inward[:2]).min()),
                        floor=float(centre[2] - floor[0]), roof=float(centre[2] + roof[0]),
                        middle=(centre + 0.5 * (reach[1] - reach[-1]) * across)[:2])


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
    over = over_height(scene, obj, scene.eef_pos(), pre)
    if over is not None and over > scene.eef_pos()[2] + 0.01:
        here = scene.eef_pos()
        yield Phase("rise_clear", lambda: (np.array([*here[:2], over]), rot), GRIP_OPEN,
                    tol=0.015, max_steps=40)
        yield Phase("over", lambda: (np.array([*pre[:2], max(over, pre[2])]), rot), GRIP_OPEN,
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
        ctx.failures.append(f"{obj} ({height:.3f} m) does not fit under {region}'s roof")
    carry_z = opening.floor + max(clearance, 0.0) + hang
    # Level with the opening's mid-line, straight on from INSERT_RUN before the deepest point.
    eef = scene.eef_pos()
    held_across = (scene.body_pose(obj)[0][:2] - eef[:2]) @ np.array([-inward[1], inward[0]])
    across = np.array([-inward[1], inward[0], 0.0])
    mid = float(opening.middle @ across[:2]) - held_across
    deep = across * mid + inward * stop
    start = across * mid + inward * min(float(eef[:2] @ inward[:2]), stop - INSERT_RUN)
    yield Phase("raise", lambda: (np.array([*eef[:2], max(carry_z, eef[2])]), rot), GRIP_CLOSE,
                tol=0.01, speed=0.5, max_steps=40)
    yield Phase("line_up", lambda: (np.array([start[0], start[1], carry_z]), rot), GRIP_CLOSE,
                tol=0.01, speed=0.5, max_steps=80)
    yield Phase("go_in", lambda: (np.array([deep[0], deep[1], carry_z]), rot), GRIP_CLOSE,
                tol=0.006, speed=0.4, max_steps=80)
    yield Phase("set_down", lambda: (np.array([deep[0], deep[1], opening.floor + SET_DOWN + hang]),
                                     rot), GRIP_CLOSE, tol=0.006, speed=0.3, max_steps=40)
    here = scene.eef_pos()
    yield release(scene, obj, here, rot)
    out = here - WITHDRAW * inward
    yield Phase("withdraw", lambda: (out, rot), GRIP_OPEN, tol=0.01, max_steps=30)
    yield Phase("retreat", lambda: (out + UP * 0.10, rot), GRIP_OPEN, tol=0.02, max_steps=30)
