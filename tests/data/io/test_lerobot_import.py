import json
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.data.io.source_files import (
    FRONT,
    LR_FPS,
    LR_TASKS,
    SIDE,
    lerobot_episodes,
    write_lerobot,
)
from vivla.data import schema
from vivla.data.io import InputError
from vivla.data.io.lerobot_import import import_lerobot, parse_camera_mapping

AGENT = schema.CAMERA_FEATURES["agentview"]
WRIST = schema.CAMERA_FEATURES["robot0_eye_in_hand"]
CAMS = {FRONT: "agentview", SIDE: "robot0_eye_in_hand"}


def assert_no_output(out):
    assert not out.exists()
    assert not out.with_name(out.name + ".partial").exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def check_store(store, eps, side_atol=0):
    assert len(store) == len(eps) and store.fps == LR_FPS
    assert [e["length"] for e in store.episodes] == [len(e["state"]) for e in eps]
    for i, src in enumerate(eps):
        ep = store.load_episode(i)
        assert ep.task == LR_TASKS[src["task_index"]]
        np.testing.assert_array_equal(ep.frames[AGENT], src["front"])
        np.testing.assert_allclose(ep.frames[WRIST], src["side"], atol=side_atol)
        np.testing.assert_array_equal(ep.state, src["state"])
        np.testing.assert_array_equal(ep.action, src["action"])
        assert (ep.source, ep.embodiment, ep.role, ep.suite) == ("lerobot", "so100", "agent",
                                                                 "so100_blocks")


def test_import_parquet_images(tmp_path, lerobot_dir):
    root, eps = lerobot_dir
    store = import_lerobot(root, tmp_path / "store", cameras=CAMS)
    check_store(store, eps)


def test_import_mp4_video_feature(tmp_path):
    eps = lerobot_episodes(np.random.default_rng(2))
    root = write_lerobot(tmp_path / "so100_blocks", eps, video=True)
    store = import_lerobot(root, tmp_path / "store", cameras=CAMS)
    # Episode 1 starts 5 frames into the shared MP4 (its from_timestamp).
    check_store(store, eps, side_atol=2)


def test_video_without_pyav_names_the_feature(tmp_path, monkeypatch):
    root = write_lerobot(tmp_path / "ds", lerobot_episodes(np.random.default_rng(2)), video=True)
    monkeypatch.setitem(sys.modules, "av", None)  # import av -> ImportError
    out = tmp_path / "store"
    with pytest.raises(InputError, match=f"feature '{SIDE}' is an MP4 video and PyAV"):
        import_lerobot(root, out, cameras=CAMS)
    assert_no_output(out)


def test_flags_override_and_resume(tmp_path, lerobot_dir, monkeypatch):
    root, eps = lerobot_dir
    out = tmp_path / "store"
    import vivla.data.io.lerobot_import as mod

    calls = []
    real = mod.load_episode

    def load(src, ep, *a, **k):
        calls.append(int(ep["episode_index"]))
        if calls == [0, 1]:
            raise KeyboardInterrupt  # the first run stops after writing episode 0
        return real(src, ep, *a, **k)

    monkeypatch.setattr(mod, "load_episode", load)
    flags = {"cameras": {FRONT: "observation.images.agentview"}, "embodiment": "UR5e",
             "role": "expert", "suite": "s", "split": "x"}
    with pytest.raises(KeyboardInterrupt):
        import_lerobot(root, out, **flags)
    store = import_lerobot(root, out, **flags)
    assert calls == [0, 1, 1]  # the resume read episode 1 alone
    assert len(store) == 2 and store.image_keys == [AGENT]
    assert {(e["vivla/embodiment"], e["vivla/role"], e["vivla/suite"], e["vivla/split"])
            for e in store.episodes} == {("UR5e", "expert", "s", "x")}


def test_output_inside_the_input_folder_is_refused(tmp_path, lerobot_dir):
    root, _ = lerobot_dir
    with pytest.raises(InputError, match="inside the input folder"):
        import_lerobot(root, root / "sub")
    assert not (root / "sub").exists() and not (root / "sub.partial").exists()


def test_parse_camera_mapping():
    assert parse_camera_mapping(["a=agentview", "b=robot0_eye_in_hand"]) == \
        {"a": "agentview", "b": "robot0_eye_in_hand"}
    with pytest.raises(InputError, match="expected SRC=DST"):
        parse_camera_mapping(["agentview"])


DATA = "data/chunk-000/file-000.parquet"


def _info(root, fn):
    path = root / "meta/info.json"
    info = json.loads(path.read_text())
    fn(info)
    path.write_text(json.dumps(info))
    return path


def _data(root, fn):
    path = root / "data/chunk-000/file-000.parquet"
    pq.write_table(fn(pq.read_table(path)), path)
    return path


def _episodes(root, fn):
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    pq.write_table(fn(pq.read_table(path)), path)
    return path


def _set_column(name, values):
    def fn(t):
        i = t.column_names.index(name)
        return t.set_column(i, name, pa.array(values, t.schema.field(name).type))
    return fn


def _corrupt_image(t):
    col = t.column(FRONT).to_pylist()
    col[3] = {"bytes": b"not a png", "path": None}
    return t.set_column(t.column_names.index(FRONT), FRONT,
                        pa.array(col, t.schema.field(FRONT).type))


def _truncate(path):
    path.write_bytes(path.read_bytes()[:200])
    return path


BAD = {
    # case: (edit(root) -> file the error must name, key it must name, camera mapping)
    "unknown source camera": (lambda r: r / "meta/info.json", "observation.images.top",
                              {"observation.images.top": "agentview"}),
    "unknown target camera": (lambda r: r / "meta/info.json", "unknown camera 'front'",
                              {FRONT: "front"}),
    "missing state feature": (lambda r: _info(r, lambda i: i["features"].pop("observation.state")),
                              "observation.state", CAMS),
    "wrong action dtype": (lambda r: _info(r, lambda i: i["features"]["action"].update(dtype="string")),
                           "action", CAMS),
    "wrong version": (lambda r: _info(r, lambda i: i.update(codebase_version="v2.1")),
                      "codebase_version", CAMS),
    "missing data column": (lambda r: _data(r, lambda t: t.drop_columns(["action"])), "'action'", CAMS),
    "length disagrees": (lambda r: _episodes(r, _set_column("length", [6, 4])), "length", CAMS),
    # info.json and the data disagree: the error names the data file.
    "wrong state width": (lambda r: _info(r, lambda i: i["features"]["observation.state"].update(
        shape=[9])) and r / DATA, "observation.state", CAMS),
    "wrong image size": (lambda r: _info(r, lambda i: i["features"][FRONT].update(
        shape=[8, 16, 3])) and r / DATA, FRONT, CAMS),
    "corrupt image": (lambda r: _data(r, _corrupt_image), FRONT, CAMS),
    "bad timestamps": (lambda r: _data(r, _set_column("timestamp", [0.0, 0.1, 0.3, 0.4, 0.5,
                                                                    0.0, 0.1, 0.2, 0.3])),
                       "timestamp", CAMS),
    "truncated data file": (lambda r: _truncate(r / "data/chunk-000/file-000.parquet"),
                            "unreadable parquet", CAMS),
    "missing tasks": (lambda r: (r / "meta/tasks.parquet").unlink() or r / "meta/tasks.parquet",
                      "missing", CAMS),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_file_and_key(tmp_path, lerobot_dir, case):
    root, _ = lerobot_dir
    edit, key, cams = BAD[case]
    path = edit(root)
    out = tmp_path / "store"
    with pytest.raises(InputError) as err:
        import_lerobot(root, out, cameras=cams)
    assert str(path) in str(err.value) and key in str(err.value), str(err.value)
    assert_no_output(out)


def test_missing_video_file(tmp_path):
    root = write_lerobot(tmp_path / "ds", lerobot_episodes(np.random.default_rng(2)), video=True)
    video = root / f"videos/{SIDE}/chunk-000/file-000.mp4"
    video.unlink()
    out = tmp_path / "store"
    with pytest.raises(InputError, match=f"{video}: missing \\(video of feature '{SIDE}'\\)"):
        import_lerobot(root, out, cameras=CAMS)
    assert_no_output(out)
