"""Scene variations for the robustness conditions: MuJoCo model edits after a reset.

Each edit changes the live ``MjModel`` / ``MjData`` of a built ``LiberoEnv``:
camera pose (``cam_pos`` / ``cam_quat``), lights (``light_diffuse``, ``light_ambient``,
the headlight), a material's texture or colour (``mat_texid`` / ``mat_rgba``), and
objects moved (their positions permuted) or taken out of the scene. With LIBERO's hard reset the model is rebuilt at every
reset, so ``SceneEdit`` is applied after each one (``LiberoEnv.reset(edit=...)``).
LIBERO's own ``check_success`` still decides a trial. ``mujoco`` is imported inside the
functions: it picks its GL backend from MUJOCO_GL when first imported, which LiberoEnv sets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vivla.config import (
    CameraChangeParams,
    LayoutChangeParams,
    LightingChangeParams,
    RobustnessConditionParams,
)

if TYPE_CHECKING:
    import mujoco

PARKING_Z = 10.0   # m above the floor: far outside every camera's view


class VariationError(ValueError):
    """A variation names something the scene does not have (a camera, material, texture)."""


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str, what: str) -> int:
    import mujoco

    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        names = sorted(n for j in range(_count(model, kind))
                       if (n := mujoco.mj_id2name(model, kind, j)) and not n.startswith("robot"))
        raise VariationError(f"{what} {name!r} is not in the scene; it has: {', '.join(names)}")
    return i


def _count(model: mujoco.MjModel, kind: mujoco.mjtObj) -> int:
    import mujoco

    return {mujoco.mjtObj.mjOBJ_CAMERA: model.ncam, mujoco.mjtObj.mjOBJ_MATERIAL: model.nmat,
            mujoco.mjtObj.mjOBJ_TEXTURE: model.ntex}[kind]


def _quat(axis: np.ndarray, degrees: float) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, dtype=np.float64), np.deg2rad(degrees))
    return q


def _mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mulQuat(q, a, b)
    return q


def move_camera(model: mujoco.MjModel, change: CameraChangeParams) -> None:
    """Tilt, then move along the optical axis, raise, and orbit about the vertical axis
    through the workspace centre. The camera must be fixed in the world (agentview is)."""
    import mujoco

    cam = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, change.camera, "camera")
    if model.cam_bodyid[cam] != 0:
        raise VariationError(f"camera {change.camera!r} is attached to a moving body; only "
                             "world-fixed cameras can be moved")
    pos, quat = model.cam_pos[cam].copy(), model.cam_quat[cam].copy()
    quat = _mul(quat, _quat(np.array([1.0, 0.0, 0.0]), -change.tilt_deg))  # its own x axis
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    forward = -rot.reshape(3, 3)[:, 2]  # a MuJoCo camera looks along its -z axis
    pos = pos + change.forward_m * forward + np.array([0.0, 0.0, change.height_m])
    yaw = _quat(np.array([0.0, 0.0, 1.0]), change.orbit_deg)
    turn = np.zeros(9)
    mujoco.mju_quat2Mat(turn, yaw)
    model.cam_pos[cam] = turn.reshape(3, 3) @ pos
    model.cam_quat[cam] = _mul(yaw, quat)


def relight(model: mujoco.MjModel, change: LightingChangeParams, rng: np.random.Generator) -> None:
    """The diffuse and ambient colours of every light and the headlight scaled and offset,
    the diffuse ones then noised (``LightingChangeParams``)."""

    def shifted(colour: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(colour) * change.scale + change.offset, 0.0, 1.0)

    def noised(colour: np.ndarray) -> np.ndarray:
        return np.clip(colour * (1.0 + change.noise * rng.standard_normal(colour.shape)), 0, 1)

    model.light_diffuse[:] = noised(shifted(model.light_diffuse))
    model.light_ambient[:] = shifted(model.light_ambient)
    head = model.vis.headlight
    head.diffuse = noised(shifted(head.diffuse))
    head.ambient = shifted(head.ambient)


def retexture(sim, textures: dict[str, str], material_rgba: dict[str, tuple[float, ...]]) -> None:
    """Give materials another texture (RGB role) or another colour. A render context keeps
    its own copy of ``mat_texid`` (made with the context), so the one alive is edited too."""
    import mujoco

    model = sim.model._model
    context = getattr(sim, "_render_context_offscreen", None)
    rgb = mujoco.mjtTextureRole.mjTEXROLE_RGB
    for material, texture in sorted(textures.items()):
        m = _id(model, mujoco.mjtObj.mjOBJ_MATERIAL, material, "material")
        t = _id(model, mujoco.mjtObj.mjOBJ_TEXTURE, texture, "texture")
        model.mat_texid[m, rgb] = t
        if context is not None:
            context.con.mat_texid[m * mujoco.mjtTextureRole.mjNTEXROLE + rgb] = t
    for material, rgba in sorted(material_rgba.items()):
        model.mat_rgba[_id(model, mujoco.mjtObj.mjOBJ_MATERIAL, material, "material")] = rgba


def distractors(problem_env, instruction: str) -> list[str]:
    """Objects of a LIBERO scene that neither the goal, ``obj_of_interest`` nor the
    instruction names (a region ``<object>_<region>`` names its object; the instruction
    names an object by its category's last word, e.g. the ramekin of libero_spatial's
    "between the plate and the ramekin")."""
    goal = problem_env.parsed_problem["goal_state"]
    words = {w for pred in goal for w in _flatten(pred)} | set(problem_env.obj_of_interest)
    text = instruction.lower()

    def named(o: str) -> bool:
        noun = o.rsplit("_", 1)[0].split("_")[-1].rstrip("s")  # cookies_1 -> cookie
        return any(w == o or w.startswith(o + "_") for w in words) or noun in text

    return [o for o in problem_env.objects_dict if not named(o)]


def _flatten(pred) -> list[str]:
    if isinstance(pred, str):
        return [pred]
    return [w for p in pred for w in _flatten(p)]


def remove_objects(problem_env, names: list[str]) -> None:
    """Take objects out of the scene: invisible, without collision, parked far above it and
    held there by an upward force equal to their weight (``xfrc_applied`` lasts until the
    data is reset; MuJoCo's ``body_gravcomp`` is fixed when the model is compiled)."""
    import mujoco

    sim = problem_env.sim
    model = sim.model._model
    data = sim.data._data
    for k, name in enumerate(names):
        obj = problem_env.objects_dict[name]
        root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj.root_body)
        subtree = [b for b in range(model.nbody) if _descends(model, b, root)]
        for g in range(model.ngeom):
            if model.geom_bodyid[g] in subtree:
                model.geom_rgba[g, 3] = 0.0
                model.geom_contype[g] = model.geom_conaffinity[g] = 0
        for b in subtree:
            data.xfrc_applied[b] = [0, 0, -model.body_mass[b] * model.opt.gravity[2], 0, 0, 0]
        sim.data.set_joint_qpos(obj.joints[-1], np.array([0.0, 0.0, PARKING_Z + k, 1, 0, 0, 0]))
        sim.data.set_joint_qvel(obj.joints[-1], np.zeros(6))
    sim.forward()


SHUFFLE_SUITES = ("libero_object",)  # every object on the one floor


def shuffle_objects(problem_env, suite: str, rng: np.random.Generator) -> None:
    """Permute the objects' horizontal positions (heights and orientations stay): every
    object moves (a cyclic shift of a random order). Only where all objects stand on one
    floor: in the table suites an object would land inside a cabinet or on a stove, and a
    spatial instruction ("the bowl next to the plate") would name another object."""
    if suite not in SHUFFLE_SUITES:
        raise VariationError(f"layout.shuffle: {suite} is not supported (objects rest on "
                             f"fixtures); supported: {', '.join(SHUFFLE_SUITES)}")
    sim = problem_env.sim
    joints = [problem_env.objects_dict[n].joints[-1] for n in problem_env.objects_dict]
    poses = [sim.data.get_joint_qpos(j).copy() for j in joints]
    order = rng.permutation(len(joints))
    for k, i in enumerate(order):
        source = poses[order[(k + 1) % len(order)]]
        pose = poses[i].copy()
        pose[:2] = source[:2]
        sim.data.set_joint_qpos(joints[i], pose)
        sim.data.set_joint_qvel(joints[i], np.zeros(6))
    sim.forward()


def _descends(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = model.body_parentid[body]
    return root == 0


@dataclass(frozen=True)
class SceneEdit:
    """The edits of one side (expert video or agent scene) of a robustness condition,
    applied to a freshly reset ``LiberoEnv``; picklable, for the simulator workers."""

    condition: RobustnessConditionParams
    side: str          # "expert" | "agent"
    seed: int

    def __post_init__(self) -> None:
        if self.side not in ("expert", "agent"):
            raise ValueError(f"side must be 'expert' or 'agent', got {self.side!r}")

    def __call__(self, env) -> None:
        model = env.sim.model._model
        rng = np.random.default_rng(self.seed)
        c = self.condition
        if self.side == "expert":
            if c.camera is not None:
                move_camera(model, c.camera)
            if c.lighting is not None:
                relight(model, c.lighting, rng)
            retexture(env.sim, c.textures, c.material_rgba)
        elif c.layout is not None:
            if c.layout.shuffle:
                shuffle_objects(env.robosuite_env, env.spec.suite, rng)
            if c.layout.remove_distractors:
                remove_objects(env.robosuite_env, self._chosen(env, c.layout, rng))
        env.sim.forward()

    @staticmethod
    def _chosen(env, layout: LayoutChangeParams, rng: np.random.Generator) -> list[str]:
        pool = distractors(env.robosuite_env, env.task.language)
        if layout.remove_distractors > len(pool):
            raise VariationError(f"layout.remove_distractors = {layout.remove_distractors}, but "
                                 f"{env.spec.suite} task {env.spec.task_index} has "
                                 f"{len(pool)} distractor(s): {', '.join(pool)}")
        picked = rng.choice(len(pool), size=layout.remove_distractors, replace=False)
        return sorted(pool[i] for i in picked)
