"""Pick and place, and where to release: in a region, on a target, beside the way."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np

from vivla.sim.scripted.geometry import (
    CLEAR_OK,
    approach_height,
    footprint,
    hand_clearance,
    min_dist,
    object_widths,
    over_height,
    wrap_half_turn,
)
from vivla.sim.scripted.grasps import (
    RIM_GRIP_DEPTH,
    RIM_GRIP_SLACK,
    body_grasp_height,
    choose_grasp,
    choose_knob_grasp,
    choose_rim_grasp,
)
from vivla.sim.scripted.phases import Phase, PlanContext, release
from vivla.sim.scripted.scene import GRIP_CLOSE, GRIP_OPEN, Box, Scene, down_mat, wrap_turn


def pick_and_place(ctx: PlanContext, obj: str, place: Callable[[float], np.ndarray],
                   rim_z: float, retries: int = 2, grip: str = "body",
                   align: float | None = None, inside: Box | None = None,
                   room: Box | None = None) -> Iterator[Phase]:
    """Top-down grasp of ``obj``, carry above obstacles, lower and release.

    ``place(hang)`` gives the grip-site release position for an object hanging
    ``hang`` metres below the grip site (so the primitive is target-agnostic);
    ``rim_z`` is the height the carried object must clear to reach it. ``grip``:
    "body" straddles the object, "rim" pinches the wall of a bowl or mug, "knob"
    holds a small part on top of a wide object (a lid's knob). ``align``: a world
    angle the object's long horizontal side is turned to (mod pi) before it is
    lowered, for narrow compartments. ``inside``: the container's inside (its region), which
    the fingers must fit across when they open below its rim. ``room``: a free region the
    release may move within, and the hand turn a quarter, to keep the hand off the neighbours.
    """
    scene, p = ctx.scene, ctx.params
    g = scene.gripper
    for attempt in range(retries + 1):
        local = scene.local_box(obj)
        box = scene.world_box(obj)
        height = box.size[2]
        center_local = local.center.copy()
        if grip in ("rim", "knob"):
            if grip == "rim":
                # Pinch the wall just below the rim: one finger inside the object, one outside.
                z_rel = height - RIM_GRIP_DEPTH
                grasp, point = choose_rim_grasp(scene, obj, box.lo[2] + z_rel)
            else:
                grasp, point = choose_knob_grasp(scene, obj)
                z_rel = point[2] - box.lo[2]
            pos, mat = scene.body_pose(obj)
            center_local = mat.T @ (point - pos)
        else:
            z_grasp = body_grasp_height(scene, obj)
            z_rel = z_grasp - box.lo[2]
            grasp = choose_grasp(scene, obj, z_grasp)
        if grasp.clearance < CLEAR_OK:
            ctx.failures.append(f"grasp of {obj} has only {grasp.clearance:.3f} m clearance")
        yaw, width = grasp.yaw, grasp.width
        close_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        along = np.array([-close_axis[1], close_axis[0], 0.0])
        # Horizontal grasp offset; along the closing axis it must not land a finger on the object.
        s = p.noise.grasp_offset_m
        margin = RIM_GRIP_SLACK if grip != "body" else max(0.0, (g.finger_gap - width) / 2 - 0.003)
        o_close = float(np.clip(p.rng.normal(0, s), -margin, margin)) if s > 0 else 0.0
        o_along = grasp.shift + (float(np.clip(p.rng.normal(0, s), -2 * s, 2 * s)) if s > 0 else 0.0)

        def grasp_point(center_local=center_local, o_close=o_close, o_along=o_along,
                        z_rel=z_rel, close_axis=close_axis, along=along):
            pos, mat = scene.body_pose(obj)
            c = pos + mat @ center_local
            bottom = scene.world_box(obj).lo[2]
            return np.array([c[0], c[1], bottom + z_rel]) + o_close * close_axis + o_along * along

        # The hand's turn: the grasp's yaw or half a turn round, whichever the wrist reaches at
        # the grasp and at the release (the closing axis above stays the grasp's).
        rot_yaw = scene.reachable_close_yaw(yaw, [grasp_point(), place(0.0)])
        rot = down_mat(rot_yaw)
        pre_off = p.approach_offset() + np.array([0, 0, 0.06 + 0.01 * attempt])
        pre_off[2] = max(pre_off[2], 0.04, approach_height(scene, obj, grasp_point()))
        over = over_height(scene, obj, scene.eef_pos(), grasp_point() + pre_off)
        if over is not None:
            here = scene.eef_pos()
            # Above both ends too: the flat way then clears whatever the straight one cleared.
            over = max(over, here[2], (grasp_point() + pre_off)[2])
            if over > here[2] + 0.01:
                yield Phase("rise_clear", lambda h=here, z=over, r=rot:
                            (np.array([h[0], h[1], z]), r), GRIP_OPEN, tol=0.015, max_steps=40)
            yield Phase("over", lambda g=grasp_point, o=pre_off, z=over, r=rot:
                        (np.array([*(g() + o)[:2], z]), r), GRIP_OPEN, tol=0.015, max_steps=80)
        # Settle above the object so the descent starts without lateral drift.
        yield Phase("approach", lambda g=grasp_point, o=pre_off, r=rot: (g() + o, r),
                    GRIP_OPEN, tol=0.01, settle=0.004, max_steps=80)
        yield Phase("descend", lambda g=grasp_point, r=rot: (g(), r), GRIP_OPEN, tol=0.006,
                    speed=0.6, align_xy=0.004, max_steps=max(50, round(pre_off[2] / 0.06 * 50)))
        hold = scene.eef_pos()
        last = [scene.finger_qpos()]

        def fingers_stopped(last=last):
            q = scene.finger_qpos()
            moved = np.abs(q - last[0]).max()
            last[0] = q
            return moved < 4e-4

        yield Phase("grasp", lambda h=hold, r=rot: (h, r), GRIP_CLOSE, tol=0.0, min_steps=5,
                    max_steps=14, until=fingers_stopped)
        eef0, bottom0 = scene.eef_pos(), scene.world_box(obj).lo[2]
        origin0 = scene.body_pose(obj)[0][2]
        hang = eef0[2] - bottom0
        carry_z = max(scene.obstacle_top(obj), rim_z) + 0.03 + hang
        # Always up: an object picked from high up (a cabinet top) may be carried lower.
        lift_to = np.array([eef0[0], eef0[1], eef0[2] + max(0.04, min(0.06, carry_z - eef0[2]))])
        yield Phase("lift", lambda t=lift_to, r=rot: (t, r), GRIP_CLOSE, tol=0.015,
                    speed=0.7, max_steps=40)
        rise_eef = scene.eef_pos()[2] - eef0[2]
        # The object's origin, not its lowest point: a mug pinched by the rim hangs from it and
        # tilts as it lifts (UR5e libero_10/4: 20 deg, its bottom rose 2.5 cm for the hand's 4.8).
        rise_obj = scene.body_pose(obj)[0][2] - origin0
        if rise_eef > 0.02 and rise_obj > 0.6 * rise_eef:
            break
        ctx.failures.append(f"grasp {attempt} of {obj} missed")
        up = scene.eef_pos() + np.array([0, 0, 0.03])
        yield Phase("regrasp_open", lambda u=up, r=rot: (u, r), GRIP_OPEN, tol=0.0,
                    min_steps=6, max_steps=6)
    else:
        ctx.failures.append(f"gave up on {obj} after {retries + 1} grasps")
        return
    # Measured hang: the object may have slipped a little in the fingers.
    hang = scene.eef_pos()[2] - scene.world_box(obj).lo[2]
    carry_z = max(scene.obstacle_top(obj), rim_z) + 0.03 + hang
    up = scene.eef_pos()
    carry_z = max(carry_z, up[2])   # leave the support before going down to the target
    yield Phase("carry_up", lambda: (np.array([up[0], up[1], carry_z]), rot), GRIP_CLOSE,
                tol=0.02, max_steps=40)
    if align is not None:
        long_side = object_widths(scene, obj)[0][1]
        turn = wrap_half_turn(align - math.atan2(long_side[1], long_side[0]))
        if abs(turn) > 0.1:
            top = np.array([up[0], up[1], carry_z])
            # the long side lines up half a turn round as well: whichever the wrist reaches
            rot = down_mat(scene.reachable_close_yaw(rot_yaw + turn, [top, place(0.0)]))
            yield Phase("turn", lambda: (top, rot), GRIP_CLOSE, tol=0.02, max_steps=40)
    elif room is not None:
        top = np.array([up[0], up[1], carry_z])
        # The quarter turn the wrist reaches (it may add half a turn: the same grip, the
        # object turned the other way round).
        quarter = wrap_turn(scene.reachable_close_yaw(rot_yaw + math.pi / 2, [top, place(hang)])
                            - rot_yaw)
        shift, turn = freest_release(scene, obj, place(hang), rot_yaw, room, quarter)
        if shift @ shift > 0:
            place = (lambda p0: lambda h: p0(h) + shift)(place)
        if turn:
            rot = down_mat(rot_yaw + turn)
            yield Phase("turn", lambda: (top, rot), GRIP_CLOSE, tol=0.02, max_steps=40)
    # ``place`` says where the object's origin goes (what LIBERO checks); the grip holds it
    # off-centre (rim grasps, grasp noise), so shift the release by the measured offset.
    held = np.zeros(3)
    held[:2] = scene.body_pose(obj)[0][:2] - scene.eef_pos()[:2]
    release_at = place(hang) - held
    pre_place = release_at + p.approach_offset(horizontal_only=True)
    yield Phase("transit", lambda: (np.array([pre_place[0], pre_place[1], carry_z]), rot),
                GRIP_CLOSE, tol=0.015, max_steps=90)
    # Keep the palm (much wider than a basket) above the rim; the object hangs below it.
    lowest_grip_z = rim_z - g.hand_bottom + 0.01
    if inside is not None and 2 * g.finger_span[1] > width_across(inside, rot[:, 0]):
        # Opened below the rim, the fingers would press both walls and the retreat would lift
        # the container (UR5e libero_10/1: the Robotiq's 13.8 cm across a 12.7 cm basket carried
        # it off with the cream cheese): they open above the rim and the object drops.
        lowest_grip_z = max(lowest_grip_z, rim_z + g.fingertip_below_site + 0.01)

    def lowered():
        t = place(hang) - held
        return np.array([t[0], t[1], max(t[2], lowest_grip_z)]), rot

    drop = carry_z - lowered()[0][2]
    yield Phase("lower", lowered, GRIP_CLOSE, tol=0.01, speed=0.6, align_xy=0.02,
                max_steps=max(50, math.ceil(drop / LOWER_RATE)))
    here = scene.eef_pos()
    yield release(scene, obj, here, rot)
    yield Phase("retreat", lambda: (here + np.array([0, 0, 0.08]), rot), GRIP_OPEN, tol=0.02,
                max_steps=30)


LOWER_RATE = 0.004      # m per step the lower's step limit allows for its drop (50 steps: 20 cm)


# ----------------------------------------------------------------------------------------
# Release points
# ----------------------------------------------------------------------------------------

RELEASE_STEP = 0.01   # the grid (m) on which a release moves within its region
TURN_COST = 0.02      # a quarter turn of the hand costs as much as this much of a move


def freest_release(scene: Scene, obj: str, point: np.ndarray, close_yaw: float, room: Box,
                   quarter: float) -> tuple[np.ndarray, float]:
    """Where in ``room`` to release ``obj`` and whether to turn the hand first.

    ``point`` is where the held object's origin was to go and ``quarter`` the quarter turn of
    the hand the wrist reaches. Candidates: ``point`` shifted on a RELEASE_STEP grid (the
    origin kept SPOT_MARGIN inside ``room``; no shift among them), the hand as it is or turned
    by ``quarter`` (the object and its offset from the hand turn with it). The cheapest (a
    turn counts as TURN_COST of shift) that leaves the hand CLEAR_OK from every other object
    and the object SPOT_GAP from them wins; if none does, the freest. Returns (shift, turn).

    UR5e libero_10/6: released at its region's centre, the pudding's hand, its long side
    towards the mug just put on the plate, knocked the mug off the plate.
    """
    others = {o: (footprint(scene, o), scene.world_box(o).hi[2])
              for o in scene.object_names() if o != obj}
    origin = scene.body_pose(obj)[0][:2]
    outline0 = footprint(scene, obj) - origin
    offset0 = origin - scene.eef_pos()[:2]        # the object's origin from the hand's
    lo, hi = room.lo[:2] + SPOT_MARGIN - point[:2], room.hi[:2] - SPOT_MARGIN - point[:2]
    grid = [np.union1d(RELEASE_STEP * np.arange(math.ceil(lo[i] / RELEASE_STEP),
                                                math.floor(hi[i] / RELEASE_STEP) + 1), [0.0])
            for i in range(2)]
    best = None
    for turn in (0.0, quarter):
        c, s_ = math.cos(turn), math.sin(turn)
        spin = np.array([[c, s_], [-s_, c]])   # row vectors turned by ``turn``
        outline, offset = outline0 @ spin, offset0 @ spin
        for dx in grid[0]:
            for dy in grid[1]:
                at = point[:2] + (dx, dy)
                gap = min((min_dist(outline + at, pts) for pts, _ in others.values()),
                          default=np.inf)
                hand = np.array([*(at - offset), point[2]])
                margin = min(hand_clearance(scene, obj, hand, close_yaw + turn, others) - CLEAR_OK,
                             gap - SPOT_GAP)
                cost = math.hypot(dx, dy) + (TURN_COST if turn else 0.0)
                key = (0, cost) if margin >= 0 else (1, -margin)
                if best is None or key < best[0]:
                    best = (key, np.array([dx, dy, 0.0]), turn)
    return best[1], best[2]


def in_region_place(scene: Scene, region: str, owner: str | None) -> Callable[[float], np.ndarray]:
    """Release point: object bottom 3 cm above the floor of the region, at its centre."""
    def place(hang: float) -> np.ndarray:
        box = scene.region_box(region)
        z_floor = box.lo[2]
        if owner is not None and scene.has_object(owner):
            z_floor = max(z_floor, scene.world_box(owner).lo[2])
        return np.array([box.center[0], box.center[1], z_floor + 0.03 + hang])
    return place


SHALLOW_FLOOR = 0.015   # a target whose floor lies at most this far below its top: a plate


def on_top(scene: Scene, target: str) -> tuple[Box, float]:
    """The target's box and the height an object put on it must clear: the top of the object
    that owns it (a plate, a region's owner) or a free region's floor."""
    if scene.has_region(target):
        box = scene.region_box(target)
        owner = scene.region_owner(target)
        if owner and scene.has_object(owner):
            return box, scene.world_box(owner).hi[2]
        return box, box.lo[2]
    box = scene.world_box(target)
    return box, box.hi[2]


def on_place(scene: Scene, target: str) -> Callable[[float], np.ndarray]:
    """Release point: object bottom 1.5 cm above the target's top (region or object), or, on a
    shallow object such as a plate, above its floor: a plate's floor lies 1.1 cm below its
    rim, and a bowl dropped from higher rolled off it. On a sloped shelf, moved uphill as
    far as ``uphill_shift`` says. Measured once, before anything is held above the target (the
    ray would find the held object); a deeper holder (a bowl) keeps the release above its rim,
    where the carried object still fits."""
    box, top = on_top(scene, target)
    holder = scene.region_owner(target) if scene.has_region(target) else target
    depth = 0.0
    if holder is not None and scene.has_object(holder):
        surface = scene.surface_below(box.center[:2], top + 0.001)
        if surface is not None and 0.0 < top - surface <= SHALLOW_FLOOR:
            depth = top - surface
    shift = uphill_shift(scene, box.center[:2], max(top, box.hi[2]) + SLOPE_RAY_FROM)

    def place(hang: float) -> np.ndarray:
        box, top = on_top(scene, target)
        return np.array([box.center[0] + shift[0], box.center[1] + shift[1],
                         top - depth + 0.015 + hang])
    return place


SLOPE_MIN = math.radians(15)  # a support steeper than this is a sloped shelf
SLOPE_PROBES = 0.005 * np.arange(-6, 7)   # where (m, from the release) its slope is measured
SLOPE_RAY_FROM = 0.05         # the probing rays start this far above the target's box
UPHILL_SHIFT = 0.005          # how far uphill of the region's centre the release goes there


def uphill_shift(scene: Scene, xy: np.ndarray, z_from: float) -> np.ndarray:
    """How far (x, y) to move a release at ``xy`` on a sloped shelf: UPHILL_SHIFT uphill.
    libero_goal/9: the wine rack's shelf slopes 31 deg down to a lip, and its region's centre
    lies over the lip. An upright bottle stands only with its bottom bridging the shelf and
    the lip; let go at the centre, its downhill half overhung the lip and it tipped over onto
    the table. Attempts 0-9: released 0.5 cm uphill it stood in 10 of 10 for each robot; 1 cm:
    Panda 10, UR5e 9; 3 cm: Panda 0 (alone on the slope, it tipped forward over the lip).

    The slope is the median rise between neighbouring rays along x and along y through ``xy``:
    the lip and the drop past it are single steps among a dozen on the shelf (and the lower
    shelf below slopes alike); on a flat support, a plate, a stove's grates, it is about 0."""
    grad = np.zeros(2)
    for axis in range(2):
        heights = []
        for t in SLOPE_PROBES:
            p = xy.astype(float).copy()
            p[axis] += t
            heights.append(scene.surface_below(p, z_from))
        if None in heights:
            return np.zeros(2)
        grad[axis] = float(np.median(np.diff(heights))) / float(SLOPE_PROBES[1] - SLOPE_PROBES[0])
    slope = float(np.linalg.norm(grad))
    if math.atan(slope) < SLOPE_MIN:
        return np.zeros(2)
    return UPHILL_SHIFT * grad / slope


SPOT_GAP = 0.01      # the least room between the footprints of objects sharing a region
SPOT_MARGIN = 0.01   # on a surface, how far inside the region's edge a centre must stay


def width_across(box: Box, axis: np.ndarray) -> float:
    """The length of the line through ``box``'s centre along the horizontal ``axis``."""
    a = np.abs(axis[:2]) / max(float(np.linalg.norm(axis[:2])), 1e-9)
    size = box.size[:2]
    return float(min(size[i] / a[i] if a[i] > 1e-9 else np.inf for i in range(2)))


def _extent(scene: Scene, obj: str, axis: np.ndarray) -> float:
    along = footprint(scene, obj) @ axis[:2]
    return float(along.max() - along.min())


def spot_in(scene: Scene, region: str, place: Callable[[float], np.ndarray], objs: list[str],
            k: int, *, contain: bool) -> Callable[[float], np.ndarray]:
    """The spot of ``objs[k]`` in a row of ``objs`` side by side, centred on ``place``.

    The row runs along the region's side on which the objects need the least room (the longer
    side, y if square, when both need the same), spaced by their footprints with equal gaps at
    least SPOT_GAP wide. In a container (``contain``) the row is squeezed to keep every
    footprint inside the region, its walls, even if they then touch; on a surface only the
    centres must stay inside, SPOT_MARGIN from its edge, which comes before the gap (LIBERO's
    ``on`` checks an object's position against the region, and two moka pots on a 15 cm stove
    need 17 cm side by side).
    """
    size = scene.region_box(region).size
    axes = [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])]
    longer = 0 if size[0] > 1.2 * size[1] else 1

    def slack(axis: np.ndarray) -> float:
        return float(size @ axis) - sum(_extent(scene, o, axis) for o in objs)
    best = max(slack(a) for a in axes)
    axis = axes[longer] if slack(axes[longer]) > best - 0.005 else axes[1 - longer]
    span = float(size @ axis)
    widths = [_extent(scene, o, axis) for o in objs]
    n = len(objs)
    gap = max(SPOT_GAP, (span - sum(widths)) / (n + 1))
    if contain and sum(widths) + gap * (n - 1) > span:
        gap = (span - sum(widths)) / (n - 1)
    row = sum(widths) + gap * (n - 1)
    centre = -row / 2 + sum(widths[:k]) + gap * k + widths[k] / 2
    if not contain:
        centre = float(np.clip(centre, -span / 2 + SPOT_MARGIN, span / 2 - SPOT_MARGIN))
    offset = centre * axis

    def spot(hang: float) -> np.ndarray:
        return place(hang) + offset
    return spot


# ----------------------------------------------------------------------------------------
# Making room
# ----------------------------------------------------------------------------------------

HAND_REACH = 0.11   # a rim grasp's palm reaches this far from the object's outline


def _gap_to_box(points: np.ndarray, box: Box) -> float:
    d = np.maximum(np.maximum(box.lo[:2] - points, points - box.hi[:2]), 0.0)
    return float(np.linalg.norm(d, axis=1).min())


def blocks_grasp(scene: Scene, obj: str, box: Box) -> bool:
    """Would the box be in the way of the hand grasping ``obj`` by its rim?"""
    return _gap_to_box(footprint(scene, obj), box) < HAND_REACH


def staging_place(scene: Scene, obj: str, keep_clear: Box):
    """A free spot on the table near ``obj``, out of the hand's way of ``keep_clear``."""
    centre = scene.body_pose(obj)[0][:2]
    outline = footprint(scene, obj) - centre
    others = [footprint(scene, o) for o in scene.object_names() if o != obj]
    others += [footprint(scene, f) for f in scene.fixture_names()
               if scene.world_box(f).hi[2] > scene.world_box(obj).lo[2] + 0.01]
    robot_xy = scene.data.xpos[scene.model.body("robot0_base").id][:2]
    best = None
    for dist in (0.10, 0.14, 0.18):
        for deg in range(0, 360, 20):
            a = math.radians(deg)
            spot = centre + dist * np.array([math.cos(a), math.sin(a)])
            pts = outline + spot
            free = min((min_dist(pts, o) for o in others), default=1.0)
            clear = _gap_to_box(pts, keep_clear)
            reach = float(np.linalg.norm(spot - robot_xy))
            if reach > 0.75 or reach < 0.35:
                continue
            score = min(free, 0.05) + min(clear, HAND_REACH + 0.02) - 0.1 * dist
            if best is None or score > best[0]:
                best = (score, spot)
    spot = best[1] if best is not None else centre
    floor = scene.world_box(obj).lo[2]

    def place(hang: float) -> np.ndarray:
        return np.array([spot[0], spot[1], floor + 0.015 + hang])
    return place
