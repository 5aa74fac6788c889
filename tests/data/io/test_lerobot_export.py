import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import vivla.data.io.lerobot_export as mod
from tests.data.io.source_files import FRONT, LR_FPS, SIDE
from vivla.data import schema
from vivla.data.io import InputError
from vivla.data.io.lerobot_export import export_lerobot
from vivla.data.io.lerobot_import import import_lerobot
from vivla.data.io.libero_hdf5 import import_libero_hdf5
from vivla.data.store import EpisodeStore, StoreError

AGENT = schema.CAMERA_FEATURES["agentview"]
WRIST = schema.CAMERA_FEATURES["robot0_eye_in_hand"]
DATA = schema.DATA_PATH.format(chunk_index=0, file_index=0)


def assert_same_store(a: EpisodeStore, b: EpisodeStore, ignore=()):
    """Every field: frames, state, action, task, metadata, boundaries, timestamps, fps."""
    assert a.fps == b.fps and a.tasks == b.tasks and len(a) == len(b)
    assert a.info["total_frames"] == b.info["total_frames"]
    cols = ["episode_index", "length", "dataset_from_index", "dataset_to_index", "tasks",
            *(c for c in schema.VIVLA_EPISODE_COLUMNS if c not in ignore)]
    assert [{k: e[k] for k in cols} for e in a.episodes] == \
        [{k: e[k] for k in cols} for e in b.episodes]
    for i in range(len(a)):
        x, y = a.load_episode(i), b.load_episode(i)
        skip = {c.split("/", 1)[1] for c in ignore}
        assert x.task == y.task and x.frames.keys() == y.frames.keys()
        assert {k: v for k, v in x.meta().items() if k not in skip} == \
            {k: v for k, v in y.meta().items() if k not in skip}
        for k in x.frames:
            np.testing.assert_array_equal(x.frames[k], y.frames[k])
        np.testing.assert_array_equal(x.state, y.state)
        np.testing.assert_array_equal(x.action, y.action)
    ta, tb = pq.read_table(a.root / DATA), pq.read_table(b.root / DATA)
    for col in schema.INDEX_COLUMNS:
        assert ta.column(col).to_pylist() == tb.column(col).to_pylist()


def test_libero_import_export_import_round_trip(tmp_path, libero_file):
    path, demos = libero_file
    store = import_libero_hdf5([path], tmp_path / "store")
    export_lerobot(store, tmp_path / "lerobot")
    back = import_lerobot(tmp_path / "lerobot", tmp_path / "back")
    # The re-import keeps the vivla/* columns but marks its source.
    assert_same_store(store, back, ignore=("vivla/source",))
    assert {e["vivla/source"] for e in back.episodes} == {"lerobot"}
    for i, name in enumerate(["demo_0", "demo_1"]):
        ep, demo = back.load_episode(i), demos[name]
        np.testing.assert_array_equal(ep.frames[AGENT], demo["obs/agentview_rgb"][:, ::-1, ::-1])
        np.testing.assert_array_equal(ep.frames[WRIST], demo["obs/eye_in_hand_rgb"][:, ::-1, ::-1])
        np.testing.assert_array_equal(ep.action, demo["actions"].astype(np.float32))
        assert (ep.embodiment, ep.suite, ep.suite_task_index) == ("Panda", "libero_object", 0)
    t = pq.read_table(tmp_path / "lerobot" / DATA)
    np.testing.assert_allclose(t.column("timestamp").to_numpy()[5:], np.arange(4) / 20, rtol=1e-6)
    assert t.column("episode_index").to_pylist() == [0] * 5 + [1] * 4


def test_lerobot_round_trip_every_field(tmp_path, lerobot_dir):
    root, _ = lerobot_dir
    cams = {FRONT: "agentview", SIDE: "robot0_eye_in_hand"}
    store = import_lerobot(root, tmp_path / "store", cameras=cams)
    export_lerobot(tmp_path / "store", tmp_path / "export")
    again = import_lerobot(tmp_path / "export", tmp_path / "again")  # same-named cameras: no map
    assert_same_store(store, again)
    # Timestamps and boundaries also match the original LeRobot folder.
    src, out = pq.read_table(root / DATA), pq.read_table(tmp_path / "export" / DATA)
    for col in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert src.column(col).to_pylist() == out.column(col).to_pylist()


def test_export_metadata_follows_lerobot_v3(tmp_path, lerobot_dir):
    root, _ = lerobot_dir
    store = import_lerobot(root, tmp_path / "store", cameras={FRONT: "agentview"})
    out = export_lerobot(store, tmp_path / "export")
    info = json.loads((out / schema.INFO_PATH).read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == LR_FPS
    assert isinstance(info["fps"], int) and info["video_path"] is None
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, 9, 2)
    assert info["splits"] == {"train": "0:2"} and info["robot_type"] == "so100"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"][AGENT] == {"dtype": "image", "shape": [16, 16, 3],
                                       "names": ["height", "width", "channels"]}
    for k in (*schema.INDEX_COLUMNS, schema.STATE_KEY, schema.ACTION_KEY):
        assert info["features"][k]["shape"] in ([1], [8], [7])
    stats = json.loads((out / schema.STATS_PATH).read_text())
    assert set(stats) == {AGENT, schema.STATE_KEY, schema.ACTION_KEY, *schema.INDEX_COLUMNS}
    assert stats["frame_index"]["max"] == [4] and stats["index"]["count"] == [9]
    tasks = pd.read_parquet(out / schema.TASKS_PATH)
    assert tasks.index.name == "task" and tasks["task_index"].tolist() == [0, 1]
    eps = pq.read_table(out / schema.EPISODES_PATH.format(chunk_index=0, file_index=0))
    for col in schema.EPISODE_COLUMNS:
        assert col in eps.column_names


def test_export_refuses_and_replaces(tmp_path, lerobot_dir, monkeypatch):
    root, _ = lerobot_dir
    store = import_lerobot(root, tmp_path / "store", cameras={FRONT: "agentview"})
    out = export_lerobot(store, tmp_path / "export")
    with pytest.raises(InputError, match="already exists"):
        export_lerobot(store, out)
    with pytest.raises(InputError, match="overwrite the input"):
        export_lerobot(store, store.root, overwrite=True)
    with pytest.raises(StoreError, match="episode store not found"):
        export_lerobot(tmp_path / "nothing", tmp_path / "x")
    # A failure half-way leaves the previous export and no temporary folder.
    before = (out / schema.INFO_PATH).read_text()

    def boom(_):
        raise OSError("disk full")

    monkeypatch.setattr(mod, "_index_stats", boom)
    with pytest.raises(OSError, match="disk full"):
        export_lerobot(store, out, overwrite=True)
    assert (out / schema.INFO_PATH).read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export", "so100_blocks", "store"]
    monkeypatch.undo()
    export_lerobot(store, out, overwrite=True)
    assert len(EpisodeStore(out)) == 2


def test_the_push_flags_survive_export_and_import_without_being_asked_for(tmp_path):
    from tests.data.episodes import make_episode, write

    rng = np.random.default_rng(0)
    eps = [make_episode(rng, 6, "pick up the soup", init_state_index=i) for i in range(2)]
    for ep, pushed in zip(eps, ([0, 1, 1, 0, 0, 0], [0] * 6), strict=True):
        ep.extra = {schema.PERTURBED_KEY: np.asarray(pushed, np.int64)[:, None]}
        ep.perturbed_steps = sum(pushed)
    store = write(tmp_path / "store", eps)
    export_lerobot(store, tmp_path / "lerobot")
    back = import_lerobot(tmp_path / "lerobot", tmp_path / "back")
    assert [e["vivla/perturbed_steps"] for e in back.episodes] == [2, 0]
    np.testing.assert_array_equal(back.read_vectors(0, schema.PERTURBED_KEY)[:, 0], [0, 1, 1, 0, 0, 0])
