"""Synthetic human demonstrations to test the conversion against (no human video exists here).

The scripted demonstrator does the task in a LIBERO scene; at every step a hand is put where
its gripper is (``hand.pinch_keypoints``: tips on the finger pads, a per-demo hand size,
per-joint noise like an estimator's), and the human video is rendered from the scene's
agentview camera with the robot hidden and the hand drawn as capsules along its bones, with a
forearm. What an estimator would give is written in the demo format (keypoints and object
poses in the camera frame, the objects' points); what it would not know is kept as truth: the
contact frames from MuJoCo's own contacts between the gripper's fingers and the grasped
object, the grasped and target objects, and the gripper track.

The video is the camera's true pinhole image (``mujoco.Renderer``); LIBERO's stored frames are
its mirror image (``LiberoEnv`` flips both axes of robosuite's bottom-up render), which the
``human2robot`` stage undoes when it stores the video beside robot episodes.
"""

from __future__ import annotations

import numpy as np

from vivla.config import SyntheticHumanParams
from vivla.human2robot.contact import contact_intervals
from vivla.human2robot.demo_format import HumanDemo, HumanDemoMeta
from vivla.human2robot.hand import BONES, FINGER_RADIUS, WRIST, pinch_keypoints
from vivla.sim.env import LiberoEnv
from vivla.sim.scripted import EpisodeClock, ScriptedDemonstrator
from vivla.sim.scripted.scene import Scene

CAMERA = "agentview"
FOREARM = (0.2, 0.025)     # length behind the wrist and radius (m)
SKIN = (0.87, 0.68, 0.55, 1.0)
ROBOT_BODY_PREFIXES = ("robot0_", "gripper0_", "mount0_")


def camera_matrices(env: LiberoEnv, camera: str = CAMERA) -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), world_from_camera (4, 4)) of a scene camera, OpenCV axes (MuJoCo's camera
    looks along -z with y up; OpenCV's along +z with y down)."""
    import mujoco

    model, data = env.sim.model._model, env.sim.data._data
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    size = env.spec.image_size
    f = 0.5 * size / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    k = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = data.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = data.cam_xpos[cam]
    return k, pose


def object_points(scene: Scene, obj: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points on an object's collision geoms, in its body frame: sampled uniformly over
    mesh surfaces (a collision mesh has few vertices, centimetres apart), and on the surfaces of
    the boxes MuJoCo bounds other geoms with."""
    import mujoco
    import open3d as o3d

    m, d = scene.model, scene.data
    pts = []
    for g in scene.collision_geoms(obj):
        mesh = m.geom_dataid[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and mesh >= 0:
            v0, f0 = m.mesh_vertadr[mesh], m.mesh_faceadr[mesh]
            surface = o3d.geometry.TriangleMesh(
                o3d.utility.Vector3dVector(m.mesh_vert[v0:v0 + m.mesh_vertnum[mesh]].astype(np.float64)),
                o3d.utility.Vector3iVector(m.mesh_face[f0:f0 + m.mesh_facenum[mesh]].astype(np.int32)))
            o3d.utility.random.seed(int(rng.integers(2**31)))   # the demo's seed decides
            local = np.asarray(surface.sample_points_uniformly(number_of_points=n).points)
        else:
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            local = rng.uniform(-1, 1, (200, 3))
            face = rng.integers(0, 3, 200)
            local[np.arange(200), face] = np.sign(local[np.arange(200), face])
            local = c + local * h
        pts.append(local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
    world = np.concatenate(pts)
    pos, mat = scene.body_pose(obj)
    local = (world - pos) @ mat
    return local[rng.choice(len(local), size=n, replace=len(local) < n)]


def object_pose(scene: Scene, obj: str) -> np.ndarray:
    pos, mat = scene.body_pose(obj)
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = mat, pos
    return m


class HandRenderer:
    """The scene from a camera with the robot moved out of sight and a hand drawn in."""

    def __init__(self, env: LiberoEnv, camera: str = CAMERA):
        import mujoco

        self.model, self.data = env.sim.model._model, env.sim.data._data
        size = env.spec.image_size
        self.renderer = mujoco.Renderer(self.model, size, size)
        self.camera = camera
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
                 for b in range(self.model.nbody)]
        robot_bodies = {b for b, n in enumerate(names) if n.startswith(ROBOT_BODY_PREFIXES)}
        self.robot_geoms = {g for g in range(self.model.ngeom)
                            if self.model.geom_bodyid[g] in robot_bodies}

    def render(self, keypoints: np.ndarray, approach: np.ndarray) -> np.ndarray:
        import mujoco

        r = self.renderer
        r.update_scene(self.data, camera=self.camera)
        scene = r.scene
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in self.robot_geoms:
                g.pos[:] = (0.0, 0.0, -100.0)   # out of every camera's view
        segments = [(keypoints[a], keypoints[b], FINGER_RADIUS) for a, b in BONES]
        segments.append((keypoints[WRIST], keypoints[WRIST] - FOREARM[0] * approach, FOREARM[1]))
        for start, end, radius in segments:
            if scene.ngeom >= scene.maxgeom:
                break
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                                np.eye(3).ravel(), np.asarray(SKIN, np.float32))
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, radius,
                                 np.asarray(start, float), np.asarray(end, float))
            scene.ngeom += 1
        return r.render().copy()

    def close(self) -> None:
        self.renderer.close()


def goal_objects(env: LiberoEnv, scene: Scene) -> tuple[str, str | None]:
    """(grasped object, target object) of a single pick-and-place goal (``in`` / ``on``)."""
    goal = env.robosuite_env.parsed_problem["goal_state"]
    if len(goal) != 1 or goal[0][0] not in ("in", "on") or not scene.has_object(goal[0][1]):
        raise ValueError(f"{env.spec.suite} task {env.spec.task_index}: synthetic human demos "
                         f"cover single pick-and-place goals, not {goal}")
    target = goal[0][2]
    owner = scene.region_owner(target) if scene.has_region(target) else target
    return goal[0][1], owner if owner and scene.has_object(owner) else None


def record_human_demo(env: LiberoEnv, init_state_index: int, seed: int,
                      params: SyntheticHumanParams, rng: np.random.Generator,
                      settle_steps: int = 10) -> tuple[HumanDemo, bool]:
    """A synthetic human demonstration of the env's task from one init state, and whether the
    scripted demonstrator behind it succeeded (a failed one is no demonstration). After
    LIBERO's success (the object usually still held) the hand goes on to let go and retreat
    as ``run_demo``'s episodes do (``EpisodeClock``); the goal must still hold at the end."""
    env.reset(init_state_index=init_state_index, seed=seed, settle_steps=settle_steps)
    demo = ScriptedDemonstrator(env, rng=np.random.default_rng(seed))
    demo.reset()
    scene = Scene(env)
    grasped, target = goal_objects(env, scene)
    names = [grasped] + ([target] if target else []) + sorted(
        o for o in scene.object_names() if o not in (grasped, target))
    intrinsics, world_from_camera = camera_matrices(env)
    camera_from_world = np.linalg.inv(world_from_camera)
    size = float(rng.uniform(*params.hand_size))
    renderer = HandRenderer(env)
    # the truth is a grasp contact: the fingers and their pads, not the palm (which touches
    # a tall bottle's cap before the fingers close on it)
    finger_geoms = {g for g in renderer.robot_geoms
                    if scene.model.body(scene.model.geom_bodyid[g]).name.startswith("gripper0_")
                    and "finger" in (scene.model.geom(g).name or "")}
    grasped_geoms = set(scene.collision_geoms(grasped).tolist())
    keypoints, poses, frames, touching, grip_pos, grip_rot, opening = [], [], [], [], [], [], []
    success, clock = False, EpisodeClock(params.max_steps, params.post_success_steps)
    try:
        while clock.may_act():
            pos, rot = scene.eef_pos(), scene.eef_mat()
            aperture = float(np.abs(scene.finger_qpos()).sum()) + 2 * FINGER_RADIUS
            kp = pinch_keypoints(pos, rot, aperture, rng, size=size, noise_m=params.keypoint_noise_m)
            frames.append(renderer.render(kp, rot[:, 2]))
            keypoints.append(kp @ camera_from_world[:3, :3].T + camera_from_world[:3, 3])
            poses.append([camera_from_world @ object_pose(scene, o) for o in names])
            contacts = scene.data.contact[:scene.data.ncon]
            touching.append(any((int(c.geom1) in finger_geoms and int(c.geom2) in grasped_geoms)
                                or (int(c.geom2) in finger_geoms and int(c.geom1) in grasped_geoms)
                                for c in contacts))
            grip_pos.append(pos)
            grip_rot.append(rot)
            opening.append(aperture)
            action = demo.act()
            _, success = env.step(action)
            clock.record(action, success)
            if clock.over(demo.done, scene.objects_at_rest):
                break
    finally:
        renderer.close()
    # the longest run of finger contact (a 0/1 series under the threshold 0.5)
    runs = contact_intervals(1.0 - np.asarray(touching, float), 0.5)
    if not runs and success:
        raise ValueError(f"{env.spec.suite} task {env.spec.task_index}, init state "
                         f"{init_state_index}: the fingers never touched {grasped!r}")
    start, end = max(runs or [(0, 0)], key=lambda r: r[1] - r[0])   # a failed run: no truth
    meta = HumanDemoMeta.model_validate({
        "format": "vivla-human-demo/1", "instruction": env.task.language, "hand": "right",
        "fps": float(env.spec.control_freq),
        "camera": {"width": env.spec.image_size, "height": env.spec.image_size,
                   "intrinsics": intrinsics.tolist(), "world_from_camera": world_from_camera.tolist()},
        "objects": [{"name": o, "geometry": f"{o}.ply"} for o in names],
        "scene": {"suite": env.spec.suite, "task_index": env.spec.task_index,
                  "init_state_index": init_state_index},
        "truth": {"contact_start": start, "contact_end": end, "grasped_object": grasped,
                  "target_object": target}})
    points = {o: object_points(scene, o, params.points_per_object, rng) for o in names}
    truth = {"grip_position": np.asarray(grip_pos, np.float32),
             "grip_rotation": np.asarray(grip_rot, np.float32),
             "opening": np.asarray(opening, np.float32)}
    return HumanDemo(meta, np.asarray(keypoints, np.float32), np.asarray(poses, np.float32),
                     points, np.stack(frames), truth_arrays=truth), bool(success)
