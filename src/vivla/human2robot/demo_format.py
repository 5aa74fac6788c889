"""The input of Human2Robot: one folder per human demonstration, read and validated.

The hand and object estimators (HaMeR aligned to depth, FoundationPose) run upstream and
write their outputs here; nothing in the pipeline downloads a model. A folder holds::

    demo.json            what HumanDemoMeta says (instruction, hand, fps, camera, objects,
                         optionally the LIBERO scene and, for synthetic demos, the truth)
    tracks.safetensors   hand_keypoints (T, 21, 3) float32: MANO joint order, camera frame
                         object_poses   (T, K, 4, 4) float32: camera_from_object of the K
                                        objects of demo.json, in its order
    video.mp4            the human video, T frames (the expert video of the pair)
    objects/<file>       each object's mesh or point cloud in its own frame (PLY, OBJ, STL,
                         PCD: anything open3d reads), metres

The camera frame has OpenCV's axes (x right, y down, z forward, as HaMeR and FoundationPose
give poses); ``camera.world_from_camera`` maps it to the world (the robot scene's frame).
Every error names the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, ValidationError

from vivla.atomic import atomic_directory
from vivla.config import StrictModel, Suite
from vivla.human2robot.hand import NUM_KEYPOINTS

FORMAT = "vivla-human-demo/1"
META_FILE, TRACKS_FILE, VIDEO_FILE, OBJECTS_DIR = ("demo.json", "tracks.safetensors",
                                                   "video.mp4", "objects")
Matrix = list[list[float]]


class DemoFormatError(ValueError):
    """A human demonstration folder that does not match the format (names file and field)."""


class CameraMeta(StrictModel):
    width: Annotated[int, Field(ge=1)]
    height: Annotated[int, Field(ge=1)]
    intrinsics: Matrix = Field(description="3x3 pinhole matrix K (pixels)")
    world_from_camera: Matrix = Field(description="4x4 pose of the camera (OpenCV axes) in the world")


class ObjectMeta(StrictModel):
    name: str = Field(min_length=1)
    geometry: str = Field(min_length=1, description="file under objects/: mesh or point cloud")


class SceneMeta(StrictModel):
    """The LIBERO scene the demonstration was recorded in (the robot executes it there);
    object names are then the scene's object names."""

    suite: Suite
    task_index: Annotated[int, Field(ge=0, le=9)]
    init_state_index: Annotated[int, Field(ge=0)]


class TruthMeta(StrictModel):
    """What a synthetic demonstration knows and a real one does not (for measuring)."""

    contact_start: Annotated[int, Field(ge=0)]
    contact_end: Annotated[int, Field(ge=0)]
    grasped_object: str
    target_object: str | None = None


class HumanDemoMeta(StrictModel):
    format: Literal["vivla-human-demo/1"]
    instruction: str = Field(min_length=1)
    hand: Literal["right", "left"]
    fps: Annotated[float, Field(gt=0)]
    camera: CameraMeta
    objects: list[ObjectMeta] = Field(min_length=1)
    scene: SceneMeta | None = None
    truth: TruthMeta | None = None


@dataclass
class HumanDemo:
    """A human demonstration in memory; poses as (4, 4) matrices, lengths in metres."""

    meta: HumanDemoMeta
    keypoints: np.ndarray                    # (T, 21, 3) camera frame
    object_poses: np.ndarray                 # (T, K, 4, 4) camera_from_object
    object_points: dict[str, np.ndarray]     # name -> (N, 3) in the object's frame
    frames: np.ndarray                       # (T, H, W, 3) uint8
    name: str = ""
    truth_arrays: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.meta.objects]

    def world_from_camera(self) -> np.ndarray:
        return np.asarray(self.meta.camera.world_from_camera, dtype=np.float64)

    def keypoints_world(self) -> np.ndarray:
        w = self.world_from_camera()
        return self.keypoints.astype(np.float64) @ w[:3, :3].T + w[:3, 3]

    def object_poses_world(self) -> np.ndarray:
        """(T, K, 4, 4) world_from_object."""
        return self.world_from_camera() @ self.object_poses.astype(np.float64)

    def object_index(self, name: str) -> int:
        try:
            return self.object_names.index(name)
        except ValueError:
            raise DemoFormatError(f"{self.name}: no object {name!r}; objects: "
                                  f"{', '.join(self.object_names)}") from None


def _matrix(value: Matrix, shape: tuple[int, int], where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape or not np.isfinite(arr).all():
        raise DemoFormatError(f"{where}: must be a finite {shape[0]}x{shape[1]} matrix, got "
                              f"shape {arr.shape}")
    return arr


def _check_rigid(poses: np.ndarray, where: str) -> None:
    """Every (4, 4) pose has a rotation block (orthonormal, det 1) and a last row 0 0 0 1."""
    flat = poses.reshape(-1, 4, 4)
    rot = flat[:, :3, :3]
    err = np.abs(rot @ np.swapaxes(rot, 1, 2) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((err > 1e-3) | (np.linalg.det(rot) < 0)
                         | (np.abs(flat[:, 3] - (0, 0, 0, 1)).max(axis=1) > 1e-6))
    if bad.size:
        index = tuple(int(i) for i in np.unravel_index(bad[0], poses.shape[:-2]))
        raise DemoFormatError(f"{where}: pose {index} is "
                              "not rigid (rotation not orthonormal, or last row not 0 0 0 1)")


def read_geometry(path: Path, points: int = 2048) -> np.ndarray:
    """(N, 3) points of a mesh (sampled uniformly over its surface) or a point cloud."""
    import open3d as o3d

    if not path.exists():
        raise DemoFormatError(f"{path}: missing (an object's geometry)")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh = o3d.io.read_triangle_mesh(str(path))   # warns on a point cloud: not a problem
        if len(mesh.triangles):
            o3d.utility.random.seed(0)   # the same points in every process and on every read
            cloud = mesh.sample_points_uniformly(number_of_points=points)
        else:
            cloud = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(cloud.points, dtype=np.float64)
    if not len(pts) or not np.isfinite(pts).all():
        raise DemoFormatError(f"{path}: no readable mesh or point cloud (open3d read "
                              f"{len(pts)} points)")
    return pts


def read_video(path: Path) -> np.ndarray:
    import av

    if not path.exists():
        raise DemoFormatError(f"{path}: missing (the human video)")
    try:
        with av.open(str(path)) as container:
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    except av.error.FFmpegError as err:
        raise DemoFormatError(f"{path}: not a readable video ({err})") from None
    if not frames:
        raise DemoFormatError(f"{path}: no video frames")
    return np.stack(frames)


def write_video(path: Path, frames: np.ndarray, fps: float) -> None:
    import av

    h, w = frames.shape[1:3]
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=round(fps))
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": "18"}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def read_human_demo(folder: str | Path) -> HumanDemo:
    """Read and validate one demonstration folder."""
    from safetensors.numpy import load_file

    folder = Path(folder)
    meta_path = folder / META_FILE
    if not meta_path.exists():
        raise DemoFormatError(f"{meta_path}: missing (not a human demonstration folder)")
    try:
        meta = HumanDemoMeta.model_validate(json.loads(meta_path.read_text()))
    except json.JSONDecodeError as err:
        raise DemoFormatError(f"{meta_path}: not JSON ({err})") from None
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise DemoFormatError(f"{meta_path}: field '{loc}': {first['msg']}") from None
    _matrix(meta.camera.intrinsics, (3, 3), f"{meta_path}: field 'camera.intrinsics'")
    pose = _matrix(meta.camera.world_from_camera, (4, 4), f"{meta_path}: field 'camera.world_from_camera'")
    _check_rigid(pose, f"{meta_path}: field 'camera.world_from_camera'")
    names = [o.name for o in meta.objects]
    if len(set(names)) != len(names):
        raise DemoFormatError(f"{meta_path}: field 'objects': names repeat: {names}")
    if meta.truth is not None:
        for key in ("grasped_object", "target_object"):
            if (value := getattr(meta.truth, key)) is not None and value not in names:
                raise DemoFormatError(f"{meta_path}: field 'truth.{key}': {value!r} is not "
                                      f"one of the objects {names}")

    tracks_path = folder / TRACKS_FILE
    if not tracks_path.exists():
        raise DemoFormatError(f"{tracks_path}: missing (hand keypoints and object poses)")
    try:
        tracks = load_file(str(tracks_path))
    except Exception as err:  # safetensors raises its own error types for corrupt files
        raise DemoFormatError(f"{tracks_path}: unreadable ({type(err).__name__}: {err})") from None
    for key in ("hand_keypoints", "object_poses"):
        if key not in tracks:
            raise DemoFormatError(f"{tracks_path}: field '{key}' is missing; has {sorted(tracks)}")
    kp, poses = tracks["hand_keypoints"], tracks["object_poses"]
    t = kp.shape[0] if kp.ndim else 0
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3) or t < 2:
        raise DemoFormatError(f"{tracks_path}: field 'hand_keypoints' must be (T >= 2, "
                              f"{NUM_KEYPOINTS}, 3), got {kp.shape}")
    if poses.shape != (t, len(names), 4, 4):
        raise DemoFormatError(f"{tracks_path}: field 'object_poses' must be ({t}, {len(names)}, "
                              f"4, 4) (frames, objects of {META_FILE}), got {poses.shape}")
    for key, arr in (("hand_keypoints", kp), ("object_poses", poses)):
        if not np.isfinite(arr).all():
            raise DemoFormatError(f"{tracks_path}: field '{key}' has non-finite values")
    _check_rigid(poses, f"{tracks_path}: field 'object_poses'")

    frames = read_video(folder / VIDEO_FILE)
    if len(frames) != t:
        raise DemoFormatError(f"{folder / VIDEO_FILE}: {len(frames)} frames, but "
                              f"'hand_keypoints' has {t}")
    if frames.shape[1:3] != (meta.camera.height, meta.camera.width):
        raise DemoFormatError(f"{folder / VIDEO_FILE}: frames are {frames.shape[2]}x"
                              f"{frames.shape[1]}, {META_FILE} field 'camera' says "
                              f"{meta.camera.width}x{meta.camera.height}")
    points = {o.name: read_geometry(folder / OBJECTS_DIR / o.geometry) for o in meta.objects}
    truth = {k[len("truth/"):]: v for k, v in tracks.items() if k.startswith("truth/")}
    return HumanDemo(meta, kp, poses, points, frames, name=str(folder), truth_arrays=truth)


def write_human_demo(folder: str | Path, demo: HumanDemo) -> Path:
    """Write a demonstration folder atomically (a reader never sees half of one)."""
    import open3d as o3d
    from safetensors.numpy import save_file

    folder = Path(folder)
    with atomic_directory(folder) as tmp:
        (tmp / META_FILE).write_text(json.dumps(demo.meta.model_dump(mode="json"), indent=1) + "\n")
        arrays = {"hand_keypoints": np.ascontiguousarray(demo.keypoints, dtype=np.float32),
                  "object_poses": np.ascontiguousarray(demo.object_poses, dtype=np.float32)}
        arrays.update({f"truth/{k}": np.ascontiguousarray(v) for k, v in demo.truth_arrays.items()})
        save_file(arrays, str(tmp / TRACKS_FILE))
        write_video(tmp / VIDEO_FILE, demo.frames, demo.meta.fps)
        (tmp / OBJECTS_DIR).mkdir()
        for o in demo.meta.objects:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(demo.object_points[o.name]))
            if not o3d.io.write_point_cloud(str(tmp / OBJECTS_DIR / o.geometry), cloud):
                raise DemoFormatError(f"{folder / OBJECTS_DIR / o.geometry}: open3d could not write it")
    return folder
