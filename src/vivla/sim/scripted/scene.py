"""The simulator as the demonstrator sees it: gripper tables, the scene reader, rotations."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from vivla.sim.env import LiberoEnv

# LIBERO's default OSC_POSE controller: |action| = 1 means 5 cm / 0.5 rad per step.
POS_SCALE = 0.05
ROT_SCALE = 0.5
GRIP_OPEN, GRIP_CLOSE = -1.0, 1.0
# robosuite's grippers are rate-controlled (the fingers move by sign(action) each substep),
# so 0 keeps them as they are: how a hand stays half open. Only the UR5e's handle grasp sends
# it (`HANDLE_TILT`); a policy's binarised gripper (`policy/inference.py`) cannot, so UR5e
# episodes with a drawer to open serve as expert videos (the UR5e's role), not action targets.
GRIP_HOLD = 0.0
# Keep the wrist's last joint this far (rad) from its limit (the Panda's joint 7: +-2.9 rad).
REST_SPEED = 0.02  # m/s: an object slower than this is at rest (``objects_at_rest``)
REST_SPIN = 0.3   # rad/s: and turning slower than this
WRIST_MARGIN = 0.35


class UnsupportedTaskError(ValueError):
    """The BDDL goal has a predicate (or object) this demonstrator cannot plan."""


# ----------------------------------------------------------------------------------------
# Grippers
# ----------------------------------------------------------------------------------------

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
        self._pads = [self.model.geom(gripper.important_geoms[side][0]).id
                      for side in ("left_fingerpad", "right_fingerpad")]
        self.robot = env.spec.robot
        self._gripper_geoms = {g for g in range(self.model.ngeom) if (mujoco.mj_id2name(
            self.model, mujoco.mjtObj.mjOBJ_BODY, self.model.geom_bodyid[g]) or "").startswith(
                gripper.naming_prefix)}
        arm = self.rs.robots[0].robot_joints
        self._base_joint = self.model.joint(arm[0]).id
        self._wrist_joint = self.model.joint(arm[-1]).id
        self._geoms: dict[str, np.ndarray] = {}

    # -- robot ------------------------------------------------------------------------
    def eef_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()

    def eef_mat(self) -> np.ndarray:
        return self.data.site_xmat[self._grip_site].reshape(3, 3).copy()

    def finger_qpos(self) -> np.ndarray:
        return self.data.qpos[self._finger_qpos].copy()

    def pad_gap(self) -> float:
        """The inner distance between the finger pads (their collision boxes) along the
        closing axis."""
        axis = self.eef_mat()[:, 0]
        left, right = self._pads
        centres = self.data.geom_xpos[right] - self.data.geom_xpos[left]
        half = [np.abs(self.data.geom_xmat[g].reshape(3, 3).T @ axis) @ self.model.geom_size[g]
                for g in self._pads]
        return float(abs(centres @ axis) - sum(half))

    def gripper_touches(self, obj: str) -> bool:
        """Is any of the gripper's geoms in contact with one of ``obj``'s?"""
        theirs = set(self.collision_geoms(obj).tolist())
        d = self.data
        return any({int(c.geom1), int(c.geom2)} & theirs and
                   {int(c.geom1), int(c.geom2)} & self._gripper_geoms for c in d.contact[:d.ncon])

    def base_xy(self) -> np.ndarray:
        """Where the arm's first joint turns (the robot's base), from above."""
        return self.data.xanchor[self._base_joint][:2].copy()

    def wrist_margin(self, close_yaw: float, at: np.ndarray) -> float:
        """Predicted distance (rad) of the arm's last joint, the hand's turn about its approach
        axis, to its nearer limit once the hand points down at ``at`` closing along
        ``close_yaw``. The joint turns by the yaw change less what the base joint's swing
        toward ``at`` already turns the hand."""
        m, d = self.model, self.data
        j = self._wrist_joint
        axis_z = d.xaxis[j][2]
        if not m.jnt_limited[j] or abs(axis_z) < 0.5:   # unlimited, or the hand is not vertical
            return math.inf
        closing = self.eef_mat()[:, 0]
        turn = wrap_turn(close_yaw - math.atan2(closing[1], closing[0]))
        pivot = self.base_xy()
        to_eef, to_at = self.eef_pos()[:2] - pivot, np.asarray(at)[:2] - pivot
        swing = wrap_turn(math.atan2(to_at[1], to_at[0]) - math.atan2(to_eef[1], to_eef[0]))
        q = d.qpos[m.jnt_qposadr[j]] + (turn - swing) / axis_z
        lo, hi = m.jnt_range[j]
        return float(min(q - lo, hi - q))

    def leaning_away(self, rot: np.ndarray, at: np.ndarray, angle: float) -> np.ndarray:
        """``rot`` turned so that its approach axis leans ``angle`` (rad) away from the robot's
        base at ``at``: the wrist stays nearer the base, and the hand reaches farther at
        table height."""
        return leaning(rot, np.asarray(at)[:2] - self.base_xy(), angle)

    def reachable_close_yaw(self, close_yaw: float, points: list[np.ndarray]) -> float:
        """``close_yaw``, or the same parallel-jaw grasp half a turn round if ``close_yaw``
        would bring the wrist joint within ``WRIST_MARGIN`` of its limit at any of ``points``
        (where the hand goes with that grip): at its limit the OSC can neither turn the hand
        nor track the position."""
        def margin(yaw: float) -> float:
            return min(self.wrist_margin(yaw, p) for p in points)

        if margin(close_yaw) >= WRIST_MARGIN:
            return close_yaw
        return max((close_yaw, close_yaw + math.pi), key=margin)

    # -- objects ------------------------------------------------------------------------
    def object_names(self) -> list[str]:
        """The scene's objects, but those taken out of it (no collision geom left, see
        ``vivla.sim.variations.remove_objects``): they are no obstacle."""
        return [o for o in self.rs.objects_dict if len(self.collision_geoms(o))]

    def fixture_names(self) -> list[str]:
        return [f for f in getattr(self.rs, "fixtures_dict", {}) if f in self.rs.obj_body_id]

    def objects_at_rest(self, speed: float = REST_SPEED, spin: float = REST_SPIN) -> bool:
        """Does every object move slower than ``speed`` (m/s) and turn slower than ``spin``
        (rad/s)? A bottle tipping over turns fast while its origin barely moves."""
        v = np.zeros(6)
        for o in self.object_names():
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY,
                                     self.body_id(o), v, 0)
            if np.linalg.norm(v[3:]) >= speed or np.linalg.norm(v[:3]) >= spin:
                return False
        return True

    def has_object(self, name: str) -> bool:
        return name in self.rs.objects_dict

    def has_region(self, name: str) -> bool:
        return name in getattr(self.rs, "object_sites_dict", {})

    def body_id(self, obj: str) -> int:
        return int(self.rs.obj_body_id[obj])

    def body_pose(self, obj: str) -> tuple[np.ndarray, np.ndarray]:
        b = self.body_id(obj)
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def collision_geoms(self, obj: str) -> np.ndarray:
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
        ids = self.collision_geoms(obj)
        aabb = self.model.geom_aabb[ids]                       # (n, 6): center, half size
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        local = aabb[:, None, :3] + signs[None] * aabb[:, None, 3:]   # (n, 8, 3)
        mats = self.data.geom_xmat[ids].reshape(-1, 3, 3)
        return (np.einsum("nij,nkj->nki", mats, local) + self.data.geom_xpos[ids][:, None]).reshape(-1, 3)

    def world_box(self, obj: str) -> Box:
        c = self._geom_corners(obj)
        return Box(c.min(0), c.max(0))

    def ray(self, start: np.ndarray, direction: np.ndarray) -> tuple[float, int] | None:
        """(distance, geom id) of the first visible collision geom along the unit
        ``direction`` from ``start``, or None (MuJoCo's ray skips geoms of alpha 0, which some
        LIBERO objects' are)."""
        geom = np.zeros(1, np.int32)
        groups = np.zeros(mujoco.mjNGROUP, np.uint8)
        groups[0] = 1   # robosuite puts collision geoms in group 0, visual meshes in 1
        d = mujoco.mj_ray(self.model, self.data, np.asarray(start, float),
                          np.asarray(direction, float), groups, 1, -1, geom)
        return None if d < 0 else (float(d), int(geom[0]))

    def surface_below(self, xy: np.ndarray, z_from: float) -> float | None:
        """Height of the first visible collision surface straight below (x, y, z_from)."""
        hit = self.ray(np.array([xy[0], xy[1], z_from]), -UP)
        return None if hit is None else z_from - hit[0]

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
# Rotations
# ----------------------------------------------------------------------------------------

UP = np.array([0.0, 0.0, 1.0])


def down_mat(close_yaw: float) -> np.ndarray:
    """Gripper pointing down, fingers closing along the horizontal angle ``close_yaw``.

    The grip site's x axis is the finger-closing axis and its z axis the approach
    direction (Panda home pose: closing along world y, i.e. yaw pi/2; UR5e with the
    Robotiq 85: along world x, yaw 0).
    """
    c, s = math.cos(close_yaw), math.sin(close_yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def leaning(rot: np.ndarray, toward: np.ndarray, angle: float) -> np.ndarray:
    """``rot`` turned so that its approach axis (pointing down) leans ``angle`` (rad) toward
    the horizontal direction ``toward``: the fingers lead that way, the wrist trails. A
    ``toward`` with no horizontal part (a vertical slide) leaves ``rot`` as it is."""
    norm = np.linalg.norm(toward[:2])
    if norm < 1e-9:
        return rot
    axis = np.cross([*(toward[:2] / norm), 0.0], UP)
    q, m = np.empty(4), np.empty(9)
    mujoco.mju_axisAngle2Quat(q, axis, angle)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3) @ rot


def wrap_turn(a: float) -> float:
    """Angle into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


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
