"""The human demonstration folder: written, read back, and every bad field named."""

import json

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from vivla.human2robot.demo_format import (
    DemoFormatError,
    HumanDemo,
    HumanDemoMeta,
    read_human_demo,
    write_human_demo,
)
from vivla.human2robot.hand import pinch_keypoints


def _demo(t=6):
    rng = np.random.default_rng(0)
    world_from_camera = np.eye(4)
    world_from_camera[:3, 3] = (0.5, 0.0, 1.0)
    meta = HumanDemoMeta.model_validate({
        "format": "vivla-human-demo/1", "instruction": "pick up the soup", "hand": "right",
        "fps": 20, "camera": {"width": 32, "height": 24,
                              "intrinsics": [[30, 0, 16], [0, 30, 12], [0, 0, 1]],
                              "world_from_camera": world_from_camera.tolist()},
        "objects": [{"name": "soup", "geometry": "soup.ply"}, {"name": "basket", "geometry": "b.ply"}],
        "scene": {"suite": "libero_object", "task_index": 0, "init_state_index": 3},
        "truth": {"contact_start": 2, "contact_end": 4, "grasped_object": "soup",
                  "target_object": "basket"}})
    kp = np.stack([pinch_keypoints(np.array([0, 0, 0.5 + 0.01 * i]), np.eye(3), 0.05)
                   for i in range(t)])
    poses = np.tile(np.eye(4), (t, 2, 1, 1))
    poses[:, 1, :3, 3] = (0.1, 0.0, 0.6)
    frames = rng.integers(0, 255, (t, 24, 32, 3), dtype=np.uint8)
    points = {"soup": rng.normal(scale=0.03, size=(50, 3)), "basket": rng.normal(scale=0.1, size=(80, 3))}
    return HumanDemo(meta, kp, poses, points, frames, truth_arrays={"opening": np.ones(t)})


def test_a_demo_reads_back_as_written(tmp_path):
    demo = _demo()
    back = read_human_demo(write_human_demo(tmp_path / "d", demo))
    assert back.meta == demo.meta and back.length == 6 and back.object_names == ["soup", "basket"]
    np.testing.assert_allclose(back.keypoints, demo.keypoints, atol=1e-6)
    np.testing.assert_allclose(back.object_poses, demo.object_poses, atol=1e-6)
    np.testing.assert_allclose(back.object_points["soup"], demo.object_points["soup"], atol=1e-6)
    assert back.frames.shape == demo.frames.shape          # lossy video: the count and size
    np.testing.assert_array_equal(back.truth_arrays["opening"], np.ones(6))
    # the world frame: the camera 1 m above, 0.5 m ahead
    np.testing.assert_allclose(back.keypoints_world()[0], demo.keypoints[0] + (0.5, 0, 1), atol=1e-6)
    assert back.object_poses_world()[0, 1, 2, 3] == pytest.approx(1.6)
    with pytest.raises(DemoFormatError, match="no object 'milk'; objects: soup, basket"):
        back.object_index("milk")


def _edit_meta(folder, edit):
    meta = json.loads((folder / "demo.json").read_text())
    edit(meta)
    (folder / "demo.json").write_text(json.dumps(meta))


def _edit_tracks(folder, key, value):
    tracks = load_file(str(folder / "tracks.safetensors"))
    tracks[key] = value.astype(np.float32)
    save_file(tracks, str(folder / "tracks.safetensors"))


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.update(hand="middle"), r"demo.json: field 'hand': Input should be 'right' or 'left'"),
    (lambda m: m.pop("fps"), r"demo.json: field 'fps': Field required"),
    (lambda m: m.update(colour="red"), r"demo.json: field 'colour': Extra inputs"),
    (lambda m: m["camera"].update(intrinsics=[[1, 0], [0, 1]]),
     r"field 'camera.intrinsics': must be a finite 3x3 matrix"),
    (lambda m: m["camera"]["world_from_camera"][0].__setitem__(0, 2.0),
     r"field 'camera.world_from_camera': pose \(\) is not rigid"),
    (lambda m: m["truth"].update(grasped_object="milk"),
     r"field 'truth.grasped_object': 'milk' is not one of the objects"),
    (lambda m: m["objects"][1].update(name="soup"), r"field 'objects': names repeat"),
])
def test_a_bad_demo_json_is_refused_naming_the_field(tmp_path, edit, message):
    folder = write_human_demo(tmp_path / "d", _demo())
    _edit_meta(folder, edit)
    with pytest.raises(DemoFormatError, match=message):
        read_human_demo(folder)


def test_bad_tracks_video_and_geometry_are_refused_naming_the_file(tmp_path):
    demo = _demo()
    folder = write_human_demo(tmp_path / "d", demo)
    _edit_tracks(folder, "object_poses", demo.object_poses[:, :1])
    with pytest.raises(DemoFormatError, match=r"tracks.safetensors: field 'object_poses' must be "
                                              r"\(6, 2, 4, 4\)"):
        read_human_demo(folder)
    sheared = demo.object_poses.copy()
    sheared[3, 1, 0, 1] = 0.5
    _edit_tracks(folder, "object_poses", sheared)
    with pytest.raises(DemoFormatError, match=r"'object_poses': pose \(3, 1\) is not rigid"):
        read_human_demo(folder)
    _edit_tracks(folder, "object_poses", demo.object_poses)
    _edit_tracks(folder, "hand_keypoints", demo.keypoints[:5])
    with pytest.raises(DemoFormatError, match=r"'object_poses' must be \(5, 2, 4, 4\)"):
        read_human_demo(folder)
    folder = write_human_demo(tmp_path / "d", demo)   # an atomic rewrite replaces it whole
    (folder / "video.mp4").write_bytes(b"not a video")
    with pytest.raises(DemoFormatError, match=r"video.mp4: not a readable video"):
        read_human_demo(folder)
    folder = write_human_demo(tmp_path / "d", demo)
    (folder / "objects" / "b.ply").unlink()
    with pytest.raises(DemoFormatError, match=r"objects/b.ply: missing"):
        read_human_demo(folder)
    with pytest.raises(DemoFormatError, match="demo.json: missing"):
        read_human_demo(tmp_path)
