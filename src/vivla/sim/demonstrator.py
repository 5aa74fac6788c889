"""Scripted, privileged demonstrator for LIBERO tasks (Panda or UR5e, OSC_POSE delta actions).

The demonstrator reads object, region and gripper poses straight from the
MuJoCo simulator each step and drives LIBERO's OSC controller towards waypoints
with a clipped proportional law (plus a little velocity damping). A task is planned from its BDDL goal
(``parsed_problem["goal_state"]``) into a sequence of *primitives*; each
primitive is a generator of waypoint *phases*, so it can branch on what
happened in the simulator (e.g. re-grasp after a missed grasp).

Supported: ``in`` / ``on`` goals as ``pick_and_place`` (body, rim or knob
grasp), ``on`` a table region for flat objects too wide to grasp as a push, and
``open`` / ``close`` / ``turnon`` via the articulation skills in
``vivla.sim.skills``; ``plan_goal`` orders them. A new skill is a primitive
generator plus a case in ``plan_goal``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import mujoco
import numpy as np

from vivla.config import DemoNoiseParams
from vivla.sim.env import LiberoEnv

# LIBERO's default OSC_POSE controller: |action| = 1 means 5 cm / 0.5 rad per step.
POS_SCALE = 0.05
ROT_SCALE = 0.5
GRIP_OPEN, GRIP_CLOSE = -1.0, 1.0



class UnsupportedTaskError(ValueError):
    """The BDDL goal has a predicate (or object) this demonstrator cannot plan."""


@dataclass(frozen=True)
class GripperGeometry:
    """Parallel-jaw gripper dimensions the planner needs, in the grip-site frame (metres).

    Frame convention (same for every gripper here, checked in the MuJoCo models): the
    grip site sits between the finger pads, its x axis is the finger-closing axis and
    its z axis the approach direction, so ``down_mat`` serves all of them. Footprints
    are in the grasp frame (u: closing axis, v: across it), measured from the collision
    geoms of the open gripper (``bench/gripper_geometry.py``) plus a few mm of margin.
    """

    max_grasp_width: float       # widest object side the open fingers straddle safely
    finger_gap: float            # inner distance between the open finger pads
    fingertip_below_site: float  # lowest fingertip point below the site (open or closing)
    finger_depth: float          # how far below an object's top the grip site may go (palm clear)
    hand_half: tuple[float, float]    # half-extents (u, v) of everything above hand_bottom
    hand_bottom: float                # the palm/knuckles start this far above the site
    finger_span: tuple[float, float]  # the open fingers below hand_bottom reach from..to along u
    finger_half_v: float              # and this far across


# Panda: fingertips reach ~1 cm below the site and the palm starts ~3 cm above it; the palm
# is ~21 cm long along u; the open fingers reach from 3 to 7 cm along u and ~1.3 cm across.
PANDA = GripperGeometry(max_grasp_width=0.072, finger_gap=0.076, fingertip_below_site=0.010,
                        finger_depth=0.035, hand_half=(0.105, 0.038), hand_bottom=0.03,
                        finger_span=(0.030, 0.070), finger_half_v=0.013)
# Robotiq 2F-85 (UR5e's default): pads 9.9 cm apart when open (inner-finger links at
# +-4.8 cm); the tips dip to 1.1 cm below the site while closing; knuckles and outer
# links reach +-7.5 cm along u from 4.2 cm above the site, the base +-3.75 cm across
# from 5.5 cm up; the fingers below 4.2 cm span 4.8..7.5 cm along u, +-1.35 cm across.
ROBOTIQ_85 = GripperGeometry(max_grasp_width=0.088, finger_gap=0.096, fingertip_below_site=0.012,
                             finger_depth=0.040, hand_half=(0.077, 0.039), hand_bottom=0.042,
                             finger_span=(0.046, 0.077), finger_half_v=0.014)
GRIPPER_GEOMETRY = {"PandaGripper": PANDA, "Robotiq85Gripper": ROBOTIQ_85}


def gripper_geometry(gripper_class: str) -> GripperGeometry:
    """Geometry of a robosuite gripper, by its model class name (e.g. ``Robotiq85Gripper``)."""
    try:
        return GRIPPER_GEOMETRY[gripper_class]
    except KeyError:
        raise UnsupportedTaskError(
            f"no gripper geometry for {gripper_class!r}; known: {', '.join(GRIPPER_GEOMETRY)}"
        ) from None


# ----------------------------------------------------------------------------------------
# Privileged view of the scene
# ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Box:
    """Axis-aligned box given by its low and high corners."""

    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo


class Scene:
    """Reads poses from the live simulator.

    With ``sim.hard_reset`` robosuite rebuilds the MuJoCo model on every
    reset, so a Scene must be made after ``env.reset`` and not kept across
    episodes.
    """

    def __init__(self, env: LiberoEnv):
        self.rs = env.robosuite_env
        self.sim = env.sim
        self.model = self.sim.model._model
        self.data = self.sim.data._data
        gripper = self.rs.robots[0].gripper
        self.gripper = gripper_geometry(type(gripper).__name__)
        self._grip_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE,
                                            gripper.important_sites["grip_site"])
        # All finger joints (Robotiq: 6, of which 2 actuated, the rest coupled by tendons).
        self._finger_qpos = [self.model.jnt_qposadr[self.model.joint(j).id]
                             for j in gripper.joints]
        self._geoms: dict[str, np.ndarray] = {}

    # -- robot ------------------------------------------------------------------------
    def eef_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()

    def eef_mat(self) -> np.ndarray:
        return self.data.site_xmat[self._grip_site].reshape(3, 3).copy()

    def finger_qpos(self) -> np.ndarray:
        return self.data.qpos[self._finger_qpos].copy()

    # -- objects ------------------------------------------------------------------------
    def object_names(self) -> list[str]:
        """The scene's objects, but those taken out of it (no collision geom left, see
        ``vivla.sim.variations.remove_objects``): they are no obstacle."""
        return [o for o in self.rs.objects_dict if len(self._collision_geoms(o))]

    def fixture_names(self) -> list[str]:
        return [f for f in getattr(self.rs, "fixtures_dict", {}) if f in self.rs.obj_body_id]

    def has_object(self, name: str) -> bool:
        return name in self.rs.objects_dict

    def has_region(self, name: str) -> bool:
        return name in getattr(self.rs, "object_sites_dict", {})

    def body_id(self, obj: str) -> int:
        return int(self.rs.obj_body_id[obj])

    def body_pose(self, obj: str) -> tuple[np.ndarray, np.ndarray]:
        b = self.body_id(obj)
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def _collision_geoms(self, obj: str) -> np.ndarray:
        if obj not in self._geoms:
            root = self.body_id(obj)
            m = self.model
            bodies = {root}
            for b in range(root + 1, m.nbody):  # MuJoCo orders children after parents
                if m.body_parentid[b] in bodies:
                    bodies.add(b)
            ids = [g for g in range(m.ngeom) if m.geom_bodyid[g] in bodies
                   and (m.geom_contype[g] or m.geom_conaffinity[g])]
            self._geoms[obj] = np.array(ids, dtype=int)
        return self._geoms[obj]

    def _geom_corners(self, obj: str) -> np.ndarray:
        """World-frame corners of the bounding boxes of an object's collision geoms."""
        ids = self._collision_geoms(obj)
        aabb = self.model.geom_aabb[ids]                       # (n, 6): center, half size
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        local = aabb[:, None, :3] + signs[None] * aabb[:, None, 3:]   # (n, 8, 3)
        mats = self.data.geom_xmat[ids].reshape(-1, 3, 3)
        return (np.einsum("nij,nkj->nki", mats, local) + self.data.geom_xpos[ids][:, None]).reshape(-1, 3)

    def world_box(self, obj: str) -> Box:
        c = self._geom_corners(obj)
        return Box(c.min(0), c.max(0))

    def local_box(self, obj: str) -> Box:
        """Bounding box of the object in its own body frame (pose-independent shape)."""
        pos, mat = self.body_pose(obj)
        c = (self._geom_corners(obj) - pos) @ mat
        return Box(c.min(0), c.max(0))

    def region_box(self, region: str) -> Box:
        """A site region as LIBERO's ``in_box`` sees it (axis-aligned, |R @ size|)."""
        site = self.rs.object_sites_dict[region]
        pos = self.sim.data.get_site_xpos(region).copy()
        mat = self.sim.data.get_site_xmat(region).reshape(3, 3)
        half = np.abs(mat @ np.asarray(site.size, dtype=float))
        return Box(pos - half, pos + half)

    def region_owner(self, region: str) -> str | None:
        site = self.rs.object_sites_dict[region]
        parent = getattr(site, "parent_name", None)
        if parent in self.rs.objects_dict or parent in getattr(self.rs, "fixtures_dict", {}):
            return parent
        for name in list(self.rs.objects_dict) + list(getattr(self.rs, "fixtures_dict", {})):
            if region.startswith(name + "_"):
                return name
        return None

    def obstacle_top(self, exclude: str) -> float:
        """Highest point of every other movable object (what a carried object must clear)."""
        tops = [self.world_box(o).hi[2] for o in self.object_names() if o != exclude]
        return max(tops, default=0.0)


# ----------------------------------------------------------------------------------------
# Phases and rotations
# ----------------------------------------------------------------------------------------

def down_mat(close_yaw: float) -> np.ndarray:
    """Gripper pointing down, fingers closing along the horizontal angle ``close_yaw``.

    The grip site's x axis is the finger-closing axis and its z axis the approach
    direction (Panda home pose: closing along world y, i.e. yaw pi/2; UR5e with the
    Robotiq 85: along world x, yaw 0).
    """
    c, s = math.cos(close_yaw), math.sin(close_yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def rot_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """World-frame axis-angle taking ``current`` to ``target`` (OSC premultiplies deltas)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, (target @ current.T).ravel())   # w, x, y, z
    if q[0] < 0:
        q = -q
    v = q[1:]
    n = np.linalg.norm(v)
    if n < 1e-9:
        return np.zeros(3)
    return v / n * 2.0 * math.atan2(n, q[0])


Target = Callable[[], tuple[np.ndarray, np.ndarray]]


@dataclass
class Phase:
    """Track a (possibly moving) waypoint with a fixed gripper command until reached."""

    name: str
    target: Target                 # () -> (grip-site position, orientation matrix)
    gripper: float
    tol: float = 0.01              # position tolerance (m) to finish
    speed: float = 0.85            # max |arm action| component
    min_steps: int = 0
    max_steps: int = 60
    until: Callable[[], bool] | None = None   # alternative finish condition
    settle: float | None = None    # also require eef speed below this (m/step) to finish
    align_xy: float | None = None  # hold height while the horizontal error exceeds this (m)
    steps: int = 0


def _wrap_half_turn(a: float) -> float:
    """Angle mod pi into [-pi/2, pi/2): parallel-jaw grasps are symmetric under a half turn."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


# ----------------------------------------------------------------------------------------
# Primitives
# ----------------------------------------------------------------------------------------

@dataclass
class EpisodeParams:
    """Per-episode randomness, drawn at reset."""

    speed: float
    rng: np.random.Generator
    noise: DemoNoiseParams

    def approach_offset(self, horizontal_only: bool = False) -> np.ndarray:
        s = self.noise.approach_offset_m
        off = np.clip(self.rng.normal(0.0, s, 3), -2.5 * s, 2.5 * s) if s > 0 else np.zeros(3)
        if horizontal_only:
            off[2] = 0.0
        return off


@dataclass
class PlanContext:
    scene: Scene
    params: EpisodeParams
    failures: list[str] = field(default_factory=list)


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
    hull = _convex_hull(corners[:, :2])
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


def _hand_clearance(scene: Scene, obj: str, point: np.ndarray, yaw: float,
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


@dataclass(frozen=True)
class GraspChoice:
    yaw: float            # finger-closing direction (world, radians)
    width: float          # object width along it
    shift: float          # grasp point offset from the footprint centre, across the closing axis
    clearance: float      # gap from hand and fingers to other objects


def _object_widths(scene: Scene, obj: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """Horizontal body axes (world, 2-D) sorted narrow-first, their widths, round-ish flag."""
    _, mat = scene.body_pose(obj)
    size = scene.local_box(obj).size
    up = int(np.argmax(np.abs(mat[2])))          # body axis closest to world vertical
    horiz = sorted((i for i in range(3) if i != up), key=lambda i: size[i])
    widths = np.array([size[i] for i in horiz])
    axes = np.array([mat[:2, i] / max(np.linalg.norm(mat[:2, i]), 1e-9) for i in horiz])
    return axes, widths, bool(widths[1] < 1.15 * widths[0])


def choose_grasp(scene: Scene, obj: str, z_grasp: float) -> GraspChoice:
    """Closing direction across the object's narrow side, turned or shifted if the palm would
    hit a neighbour.

    The palm is much longer than the object along the closing axis, so next to a
    tall neighbour the straight grasp collides; rotating the wrist (while the
    object still fits between the fingers) or gripping off-centre along the
    object's long side usually frees it. The cheapest free candidate wins.
    """
    axes, widths, round_ish = _object_widths(scene, obj)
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
        c = GraspChoice(_wrap_half_turn(yaw - math.pi / 2) + math.pi / 2, width, shift,
                        _hand_clearance(scene, obj, point, yaw, obstacles))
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
    return float(_object_widths(scene, obj)[1][0])


RIM_GRIP_DEPTH = 0.015   # grip site below the rim of an open-top object
RIM_WALL = 0.006         # assumed wall thickness: the site sits this far inside the outline
RIM_GRIP_SLACK = 0.004   # grasp noise across the wall, small so both fingers stay on their side


def is_open_top(scene: Scene, obj: str) -> bool:
    """Nothing tall stands at the middle of the footprint: a bowl or mug (graspable by its rim)."""
    ids = scene._collision_geoms(obj)
    box = scene.world_box(obj)
    c = footprint(scene, obj).mean(0)
    for g in ids:
        lo, hi = _geom_box(scene, g)
        if np.all(lo[:2] <= c + 0.005) and np.all(hi[:2] >= c - 0.005) \
                and hi[2] > box.lo[2] + 0.5 * box.size[2]:
            return False
    return True


def _geom_box(scene: Scene, g: int) -> tuple[np.ndarray, np.ndarray]:
    aabb = scene.model.geom_aabb[g]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    w = (aabb[:3] + signs * aabb[3:]) @ scene.data.geom_xmat[g].reshape(3, 3).T + scene.data.geom_xpos[g]
    return w.min(0), w.max(0)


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
        clearance = _hand_clearance(scene, obj, point, a, obstacles)
        cost = (1 - math.cos(a - math.pi)) * 0.5 - min(clearance, 0.05) * 20
        if best is None or cost < best[0]:
            best = (cost, a, clearance, point)
    _, a, clearance, point = best
    return GraspChoice(_wrap_half_turn(a - math.pi / 2) + math.pi / 2, 2 * RIM_WALL, 0.0,
                       clearance), point


KNOB_MAX = 0.03   # widest top part gripped as a knob


def _knob_geoms(scene: Scene, obj: str) -> tuple[Box, float] | None:
    """The small part standing highest on an object, and the surface it stands on."""
    boxes = [_geom_box(scene, g) for g in scene._collision_geoms(obj)]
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
    yaw = _wrap_half_turn(yaw - math.pi / 2) + math.pi / 2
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


def pick_and_place(ctx: PlanContext, obj: str, place: Callable[[float], np.ndarray],
                   rim_z: float, retries: int = 2, grip: str = "body",
                   align: float | None = None) -> Iterator[Phase]:
    """Top-down grasp of ``obj``, carry above obstacles, lower and release.

    ``place(hang)`` gives the grip-site release position for an object hanging
    ``hang`` metres below the grip site (so the primitive is target-agnostic);
    ``rim_z`` is the height the carried object must clear to reach it. ``grip``:
    "body" straddles the object, "rim" pinches the wall of a bowl or mug, "knob"
    holds a small part on top of a wide object (a lid's knob). ``align``: a world
    angle the object's long horizontal side is turned to (mod pi) before it is
    lowered, for narrow compartments.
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
            # Grasp mid-height, but high enough on tall objects to keep the palm clear of the top.
            z_rel = max(g.fingertip_below_site + 0.001, min(height / 2, 0.04), height - g.finger_depth)
            grasp = choose_grasp(scene, obj, box.lo[2] + z_rel)
        if grasp.clearance < CLEAR_OK:
            ctx.failures.append(f"grasp of {obj} has only {grasp.clearance:.3f} m clearance")
        yaw, width = grasp.yaw, grasp.width
        rot = down_mat(yaw)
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

        pre_off = p.approach_offset() + np.array([0, 0, 0.06 + 0.01 * attempt])
        pre_off[2] = max(pre_off[2], 0.04)
        # Settle above the object so the descent starts without lateral drift.
        yield Phase("approach", lambda g=grasp_point, o=pre_off, r=rot: (g() + o, r),
                    GRIP_OPEN, tol=0.01, settle=0.004, max_steps=80)
        yield Phase("descend", lambda g=grasp_point, r=rot: (g(), r), GRIP_OPEN, tol=0.006,
                    speed=0.6, align_xy=0.004, max_steps=50)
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
        hang = eef0[2] - bottom0
        carry_z = max(scene.obstacle_top(obj), rim_z) + 0.03 + hang
        # Always up: an object picked from high up (a cabinet top) may be carried lower.
        lift_to = np.array([eef0[0], eef0[1], eef0[2] + max(0.04, min(0.06, carry_z - eef0[2]))])
        yield Phase("lift", lambda t=lift_to, r=rot: (t, r), GRIP_CLOSE, tol=0.015,
                    speed=0.7, max_steps=40)
        rise_eef = scene.eef_pos()[2] - eef0[2]
        rise_obj = scene.world_box(obj).lo[2] - bottom0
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
        long_side = _object_widths(scene, obj)[0][1]
        turn = _wrap_half_turn(align - math.atan2(long_side[1], long_side[0]))
        if abs(turn) > 0.1:
            rot = down_mat(yaw + turn)
            top = np.array([up[0], up[1], carry_z])
            yield Phase("turn", lambda: (top, rot), GRIP_CLOSE, tol=0.02, max_steps=40)
    # ``place`` says where the object's origin goes (what LIBERO checks); the grip holds it
    # off-centre (rim grasps, grasp noise), so shift the release by the measured offset.
    held = np.zeros(3)
    held[:2] = scene.body_pose(obj)[0][:2] - scene.eef_pos()[:2]
    release = place(hang) - held
    pre_place = release + p.approach_offset(horizontal_only=True)
    yield Phase("transit", lambda: (np.array([pre_place[0], pre_place[1], carry_z]), rot),
                GRIP_CLOSE, tol=0.015, max_steps=90)
    # Keep the palm (much wider than a basket) above the rim; the object hangs below it.
    lowest_grip_z = rim_z - g.hand_bottom + 0.01

    def lowered():
        t = place(hang) - held
        return np.array([t[0], t[1], max(t[2], lowest_grip_z)]), rot

    yield Phase("lower", lowered, GRIP_CLOSE, tol=0.01, speed=0.6, align_xy=0.02, max_steps=50)
    here = scene.eef_pos()
    yield Phase("release", lambda: (here, rot), GRIP_OPEN, tol=0.0, min_steps=6, max_steps=6)
    yield Phase("retreat", lambda: (here + np.array([0, 0, 0.08]), rot), GRIP_OPEN, tol=0.02,
                max_steps=30)


def _in_region_place(scene: Scene, region: str, owner: str | None) -> Callable[[float], np.ndarray]:
    """Release point: object bottom 3 cm above the floor of the region, at its centre."""
    def place(hang: float) -> np.ndarray:
        box = scene.region_box(region)
        z_floor = box.lo[2]
        if owner is not None and scene.has_object(owner):
            z_floor = max(z_floor, scene.world_box(owner).lo[2])
        return np.array([box.center[0], box.center[1], z_floor + 0.03 + hang])
    return place


def _on_place(scene: Scene, target: str) -> Callable[[float], np.ndarray]:
    """Release point: object bottom 1.5 cm above the target's top (region or object)."""
    def place(hang: float) -> np.ndarray:
        if scene.has_region(target):
            box = scene.region_box(target)
            owner = scene.region_owner(target)
            top = scene.world_box(owner).hi[2] if owner and scene.has_object(owner) else box.lo[2]
        else:
            box = scene.world_box(target)
            top = box.hi[2]
        return np.array([box.center[0], box.center[1], top + 0.015 + hang])
    return place


# ----------------------------------------------------------------------------------------
# Planning from the BDDL goal
# ----------------------------------------------------------------------------------------

def _spot_in(scene: Scene, region: str, place: Callable[[float], np.ndarray], k: int, n: int
             ) -> Callable[[float], np.ndarray]:
    """The k-th of n spots spread along a region's longer side (y if square: across the reach)."""
    size = scene.region_box(region).size
    axis = np.array([1.0, 0.0, 0.0]) if size[0] > 1.2 * size[1] else np.array([0.0, 1.0, 0.0])
    span = float(size @ axis)
    offset = (k - (n - 1) / 2) * span / n * axis

    def spot(hang: float) -> np.ndarray:
        return place(hang) + offset
    return spot


def plan_goal(ctx: PlanContext, goal_state: list) -> list[Callable[[], Iterator[Phase]]]:
    """One primitive per goal predicate (LIBERO goals are conjunctions), in an order that works.

    Knobs and drawers to open come first (a drawer must be open before anything
    goes in; a pot on the stove would be in the way of the knob), then the
    placements, then closing, which would shut a drawer before it is filled.
    A drawer an ``in`` goal needs open is opened even if the goal does not say so.
    """
    from vivla.sim import skills  # the skills build on this module's scene and phases

    scene = ctx.scene
    first: list[Callable[[], Iterator[Phase]]] = []
    middle: list[Callable[[], Iterator[Phase]]] = []
    last: list[Callable[[], Iterator[Phase]]] = []
    opened: set[str] = set()
    # Several objects going to one region get side-by-side spots instead of the same centre.
    sharing = [str(p[2]) for p in goal_state if str(p[0]).lower() in ("in", "on") and len(p) == 3]
    placed: dict[str, int] = {}
    for pred in goal_state:
        name = str(pred[0]).lower()
        args = [str(a) for a in pred[1:]]
        if name in ("open", "close", "turnon") and len(args) == 1:
            art = skills.articulation(scene, args[0])
            if name == "turnon" and not art.is_slide(scene):
                first.append(lambda a=art: skills.turn_knob(ctx, a))
            elif name == "open" and art.is_slide(scene):
                opened.add(args[0])
                first.append(lambda a=art: skills.open_drawer(ctx, a))
            elif name == "close":
                skill = skills.close_drawer if art.is_slide(scene) else skills.close_door
                last.append(lambda a=art, f=skill: f(ctx, a))
            else:
                raise UnsupportedTaskError(f"goal predicate {name!r} on {args[0]!r} is not supported")
        elif name in ("in", "on") and len(args) == 2:
            obj, target = args
            if not scene.has_object(obj):
                raise UnsupportedTaskError(f"goal predicate {name!r}: {obj!r} is not a movable object")
            grip = grip_kind(scene, obj)
            align = None
            if grip is None:
                if name == "on" and scene.has_region(target) and scene.region_owner(target) is None:
                    middle.append(lambda o=obj, t=target: skills.push_to_region(ctx, o, t))
                    continue
                raise UnsupportedTaskError(
                    f"goal predicate {name!r}: {obj!r} is too wide for a top-down grasp")
            if name == "in":
                if not scene.has_region(target):
                    raise UnsupportedTaskError(f"goal predicate 'in': target {target!r} is not a region")
                if skills.is_closed_drawer(scene, target) and target not in opened:
                    opened.add(target)
                    drawer = skills.articulation(scene, target)
                    opened_box = skills.opened_drawer_box(scene, drawer)
                    if grip == "rim" and skills.blocks_grasp(scene, obj, opened_box):
                        # The open drawer would leave no room for the hand: move the object aside.
                        aside = skills.staging_place(scene, obj, opened_box)
                        top = scene.world_box(obj).hi[2]
                        first.append(lambda o=obj, pl=aside, r=top: pick_and_place(ctx, o, pl, r, grip="rim"))
                    first.append(lambda a=drawer: skills.open_drawer(ctx, a))
                owner = scene.region_owner(target)
                place = _in_region_place(scene, target, owner)
                if skills.is_drawer_region(scene, target):
                    place = skills.drawer_front_spot(scene, target, obj, place)
                size = scene.region_box(target).size
                if max(size[:2]) > 1.5 * min(size[:2]):   # a slot: the object's long side along it
                    align = 0.0 if size[0] > size[1] else math.pi / 2
                rim_z = scene.world_box(owner).hi[2] if owner and scene.has_object(owner) \
                    else scene.region_box(target).hi[2]
            else:
                if not (scene.has_region(target) or scene.has_object(target)):
                    raise UnsupportedTaskError(f"goal predicate 'on': unknown target {target!r}")
                place = _on_place(scene, target)
                rim_z = place(0.0)[2]
            if sharing.count(target) > 1 and scene.has_region(target):
                k = placed.get(target, 0)
                placed[target] = k + 1
                place = _spot_in(scene, target, place, k, sharing.count(target))
            middle.append(lambda o=obj, pl=place, r=rim_z, g=grip, a=align:
                          pick_and_place(ctx, o, pl, r, grip=g, align=a))
        else:
            raise UnsupportedTaskError(f"goal predicate {name!r} is not supported: {pred}")
    return first + middle + last


# ----------------------------------------------------------------------------------------
# The demonstrator
# ----------------------------------------------------------------------------------------

class ScriptedDemonstrator:
    """Privileged waypoint controller; ``act()`` reads the simulator and returns an action."""

    # The OSC moves the eef ~1/4 of a commanded delta per step; delta = 2*error - 1*velocity
    # settles a 15 cm move in ~14 steps with < 1 mm overshoot (measured).
    POS_GAIN = 2.0
    POS_DAMP = 1.0
    ROT_GAIN = 1.5
    ROT_TOL = 0.08   # rad, orientation must be this close before a phase finishes

    def __init__(self, env: LiberoEnv, noise: DemoNoiseParams | None = None,
                 rng: np.random.Generator | None = None):
        self.env = env
        self.noise = noise if noise is not None else DemoNoiseParams()
        self.rng = rng if rng is not None else np.random.default_rng()
        self._phases: Iterator[Phase] | None = None
        self._phase: Phase | None = None
        self._done = True
        self._gripper = GRIP_OPEN
        self._prev_eef: np.ndarray | None = None
        self.ctx: PlanContext | None = None
        self.phase_log: list[tuple[str, int, float]] = []
        self._push_left = 0
        self._push = np.zeros(3)

    # -- public API -----------------------------------------------------------------------
    def reset(self) -> None:
        """Build the plan for the current episode; call right after ``env.reset(...)``."""
        scene = Scene(self.env)
        s = self.noise.speed_scale
        speed = 1.0 + (self.rng.uniform(-s, s) if s > 0 else 0.0)
        self.ctx = PlanContext(scene, EpisodeParams(speed, self.rng, self.noise))
        goal = self.env.robosuite_env.parsed_problem["goal_state"]
        primitives = plan_goal(self.ctx, goal)
        self._phases = (ph for make in primitives for ph in make())
        self._phase = None
        self._done = False
        self._gripper = GRIP_OPEN
        self._prev_eef = scene.eef_pos()
        self.phase_log = []
        self._push_left = 0
        self._advance()

    @property
    def done(self) -> bool:
        return self._done

    @property
    def phase(self) -> str | None:
        return None if self._phase is None else self._phase.name

    def act(self) -> np.ndarray:
        if self.ctx is None:
            raise RuntimeError("call reset() after env.reset() before act()")
        scene = self.ctx.scene
        eef = scene.eef_pos()
        vel = eef - self._prev_eef
        self._prev_eef = eef
        for _ in range(8):  # finish phases whose goal is already met, then act on the next
            ph = self._phase
            if ph is None:
                break
            pos, rot = ph.target()
            err = pos - eef
            rerr = rot_error(rot, scene.eef_mat())
            reached = (np.linalg.norm(err) <= ph.tol and np.linalg.norm(rerr) <= self.ROT_TOL
                       and (ph.settle is None or np.linalg.norm(vel) <= ph.settle))
            finished = ph.steps >= ph.min_steps and (
                reached or (ph.until is not None and ph.until()))
            if ph.steps >= ph.max_steps or finished:
                self._advance(float(np.linalg.norm(err)))
                continue
            break
        if self._phase is None:  # plan over: hold still with the last gripper command
            return np.array([0, 0, 0, 0, 0, 0, self._gripper], dtype=np.float32)
        ph.steps += 1
        self._gripper = ph.gripper
        if ph.align_xy is not None and np.linalg.norm(err[:2]) > ph.align_xy:
            err = np.array([err[0], err[1], 0.0])
        return self._action(err, vel, rerr, ph)

    def executed(self, action: np.ndarray) -> np.ndarray:
        """The action to send for ``act()``'s ``action``: itself, or during a perturbation
        (``noise.perturb_*``) a push that the following actions correct. The caller stores
        ``action``, so an episode teaches the way back (DART-style recovery data)."""
        n = self.noise
        if self._push_left == 0 and n.perturb_every_steps > 0 and self._phase is not None \
                and self._phase.gripper == GRIP_OPEN and self.rng.random() < 1 / n.perturb_every_steps:
            d = self.rng.normal(size=3)
            d[2] = abs(d[2])  # horizontal or up: a push into the table could break the scene
            self._push = n.perturb_magnitude * d / np.linalg.norm(d)
            self._push_left = n.perturb_steps
        if self._push_left == 0:
            return action
        self._push_left -= 1
        sent = action.copy()
        sent[:3] = self._push
        return sent

    # -- internals ------------------------------------------------------------------------
    def _advance(self, err: float = 0.0) -> None:
        if self._phase is not None:  # (name, steps, final position error) for diagnostics
            self.phase_log.append((self._phase.name, self._phase.steps, round(err, 4)))
        try:
            self._phase = next(self._phases) if self._phases is not None else None
        except StopIteration:
            self._phase = None
        if self._phase is None:
            self._done = True

    def _action(self, err: np.ndarray, vel: np.ndarray, rerr: np.ndarray, ph: Phase) -> np.ndarray:
        p = self.ctx.params
        arm = np.zeros(6)
        arm[:3] = (self.POS_GAIN * err - self.POS_DAMP * vel) / POS_SCALE
        limit = min(1.0, ph.speed * p.speed)
        peak = np.abs(arm[:3]).max()
        if peak > limit:   # scale, not clip per axis, so the path stays straight
            arm[:3] *= limit / peak
        arm[3:] = np.clip(self.ROT_GAIN * rerr / ROT_SCALE, -1.0, 1.0)
        action = np.concatenate([np.clip(arm, -1.0, 1.0), [ph.gripper]])
        return action.astype(np.float32)


# ----------------------------------------------------------------------------------------
# Running one demo
# ----------------------------------------------------------------------------------------

@dataclass
class DemoResult:
    frames: dict[str, np.ndarray]   # camera -> (T, H, W, 3) uint8, observation before action t
    states: np.ndarray              # (T, 8) float32
    actions: np.ndarray             # (T, 7) float32, the demonstrator's (sent unless perturbed)
    perturbed: np.ndarray           # (T,) bool, a perturbation was sent instead
    success: bool
    steps: int
    seconds: float


def run_demo(env: LiberoEnv, demonstrator: ScriptedDemonstrator, init_state_index: int,
             seed: int, max_steps: int, settle_steps: int = 10,
             post_success_steps: int = 0) -> DemoResult:
    """Reset to a LIBERO init state and run the demonstrator until success or ``max_steps``.

    LIBERO's success usually fires while the object is still held (its centre is
    already inside the target region), so with ``post_success_steps > 0`` the
    plan goes on (release, retreat) for at most that many steps and the episode
    counts as a success only if the goal still holds at its end.

    The demonstrator's perturbations come from its own generator (``rng`` at
    construction), not from ``seed``, which seeds the environment.
    """
    t0 = time.perf_counter()
    obs = env.reset(init_state_index=init_state_index, seed=seed, settle_steps=settle_steps)
    demonstrator.reset()
    frames: dict[str, list[np.ndarray]] = {cam: [] for cam in obs["images"]}
    states, actions, perturbed = [], [], []
    success = False
    succeeded_at = None
    for _ in range(max_steps + post_success_steps):
        if succeeded_at is None and len(actions) >= max_steps:
            break
        action = demonstrator.act()
        for cam, img in obs["images"].items():
            frames[cam].append(img)
        states.append(obs["state"])
        actions.append(action)
        sent = demonstrator.executed(action)
        perturbed.append(sent is not action)
        obs, success = env.step(sent)
        if success and succeeded_at is None:
            succeeded_at = len(actions)
        if succeeded_at is not None and (
                demonstrator.done or len(actions) - succeeded_at >= post_success_steps):
            break
    steps = len(actions)
    h = w = env.spec.image_size
    return DemoResult(
        frames={cam: (np.stack(f) if f else np.zeros((0, h, w, 3), np.uint8))
                for cam, f in frames.items()},
        states=np.asarray(states, dtype=np.float32).reshape(steps, 8),
        actions=np.asarray(actions, dtype=np.float32).reshape(steps, 7),
        perturbed=np.asarray(perturbed, dtype=bool),
        success=bool(success),
        steps=steps,
        seconds=time.perf_counter() - t0,
    )
