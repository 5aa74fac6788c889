import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.data.episodes import AGENT, WRIST, make_episode, write
from vivla.data import schema
from vivla.data.store import EpisodeStore, EpisodeStoreWriter, StoreError


@pytest.fixture
def episodes():
    rng = np.random.default_rng(0)
    return [
        make_episode(rng, 9, "pick up the soup", suite="libero_object", suite_task_index=0,
                     init_state_index=3, source="scripted", seed=11),
        make_episode(rng, 5, "pick up the milk", embodiment="UR5e", role="expert",
                     suite="libero_object", suite_task_index=4, split="unseen", seed=12),
        make_episode(rng, 7, "pick up the soup", success=True, suite="libero_object"),
    ]


def test_round_trip_every_field(tmp_path, episodes):
    store = write(tmp_path / "store", episodes)
    assert len(store) == 3 and store.tasks == ["pick up the soup", "pick up the milk"]
    assert store.info["codebase_version"] == "v3.0" and store.info["total_frames"] == 21
    for i, ep in enumerate(episodes):
        back = store.load_episode(i)
        assert back.task == ep.task and back.meta() == ep.meta()
        for key in (AGENT, WRIST):
            np.testing.assert_array_equal(back.frames[key], ep.frames[key])
        np.testing.assert_array_equal(back.state, ep.state)
        np.testing.assert_array_equal(back.action, ep.action)
        np.testing.assert_array_equal(back.extra["latent_codes"], ep.extra["latent_codes"])
    # LeRobot's frame-level index columns are consistent with the episode table.
    table = pq.read_table(tmp_path / "store" / schema.DATA_PATH.format(chunk_index=0, file_index=0))
    assert table.column("index").to_pylist() == list(range(21))
    assert table.column("episode_index").to_pylist() == [0] * 9 + [1] * 5 + [2] * 7
    assert table.column("task_index").to_pylist() == [0] * 9 + [1] * 5 + [0] * 7
    assert table.column("frame_index").to_pylist()[9:14] == list(range(5))
    np.testing.assert_allclose(table.column("timestamp").to_numpy()[:3], [0, 0.05, 0.1], rtol=1e-6)
    stats = json.loads((tmp_path / "store" / schema.STATS_PATH).read_text())
    all_actions = np.concatenate([e.action for e in episodes])
    np.testing.assert_allclose(stats["action"]["mean"], all_actions.mean(0), rtol=1e-5, atol=1e-6)
    assert np.array(stats[AGENT]["mean"]).shape == (3, 1, 1)


def test_summary_counts(tmp_path, episodes):
    s = write(tmp_path / "store", episodes).summary()
    assert s["episodes"] == 3 and s["frames"] == 21 and s["tasks"] == 2
    assert s["embodiments"] == {"Panda": 2, "UR5e": 1}
    assert s["splits"] == {"train": 2, "unseen": 1}
    assert s["roles"] == {"agent": 2, "expert": 1}
    assert s["tasks_by_embodiment"] == {"Panda": 1, "UR5e": 1}


def test_contact_sheet_has_a_row_per_task_and_a_block_per_embodiment(tmp_path, episodes):
    from PIL import Image

    from vivla.data.contact_sheet import contact_sheet

    store = write(tmp_path / "store", episodes)
    out = contact_sheet(store, tmp_path / "sheet.png", frames_per_episode=3, thumb=32)
    img = Image.open(out)
    # 2 embodiments x (3 frames x 32 px + 6 px gap); header + 2 tasks x (24 px thumb + label).
    assert img.size == (2 * (3 * 32 + 6), 14 + 2 * (24 + 14))


def test_frame_and_vector_access_by_index(tmp_path, episodes):
    store = write(tmp_path / "store", episodes)
    np.testing.assert_array_equal(store.read_frames(2, AGENT, [0, 6]), episodes[2].frames[AGENT][[0, 6]])
    np.testing.assert_array_equal(store.read_vectors(1, "action", [4]), episodes[1].action[[4]])
    with pytest.raises(KeyError, match="no feature 'observation.images.top'"):
        store.read_frames(0, "observation.images.top")


def test_resume_keeps_added_episodes_across_writers(tmp_path, episodes):
    w = EpisodeStoreWriter(tmp_path / "store", fps=20)
    w.add(episodes[0], "ep-000")
    # A new writer (a restarted job) sees what the previous one persisted.
    w2 = EpisodeStoreWriter(tmp_path / "store", fps=20)
    assert w2.has("ep-000") and not w2.has("ep-001")
    w2.add(episodes[1], "ep-001")
    assert len(w2.finalize()) == 2
    assert not (tmp_path / "store.partial").exists()
    # resume=False starts over.
    w3 = EpisodeStoreWriter(tmp_path / "other", fps=20)
    w3.add(episodes[0], "a")
    assert EpisodeStoreWriter(tmp_path / "other", fps=20, resume=False).keys() == []


def test_a_failing_rewrite_leaves_the_old_store(tmp_path, episodes, monkeypatch):
    root = tmp_path / "store"
    write(root, episodes[:2])
    w = EpisodeStoreWriter(root, fps=20)
    w.add(episodes[2], "ep-002")

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(EpisodeStoreWriter, "_consolidate", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        w.finalize()
    assert len(EpisodeStore(root)) == 2  # the previous store, intact
    assert not list(tmp_path.glob(".store.tmp-*"))
    assert w.has("ep-002")  # and the new work is kept for a retry


def test_episode_with_mismatched_features_is_refused(tmp_path, episodes):
    w = EpisodeStoreWriter(tmp_path / "store", fps=20)
    w.add(episodes[0], "a")
    bad = episodes[1]
    bad.state = bad.state[:, :6].copy()
    with pytest.raises(StoreError, match="'observation.state'"):
        w.add(bad, "b")


def test_episode_with_inconsistent_lengths_is_refused(tmp_path, episodes):
    ep = episodes[0]
    ep.action = ep.action[:-1].copy()
    with pytest.raises(ValueError, match="field 'action'"):
        EpisodeStoreWriter(tmp_path / "store", fps=20).add(ep, "a")


# ---- corrupted stores: the error names the file and the field --------------------------------

def _edit_info(root, edit):
    info_path = root / schema.INFO_PATH
    info = json.loads(info_path.read_text())
    edit(info)
    info_path.write_text(json.dumps(info))


@pytest.mark.parametrize("edit, message", [
    (lambda info: info.pop("fps"), r"meta/info.json: field 'fps' is missing"),
    (lambda info: info.update(codebase_version="v2.1"), r"field 'codebase_version' is 'v2.1'"),
    (lambda info: info.update(fps=-1), r"field 'fps' must be a positive number"),
    (lambda info: info.update(total_frames=22),
     r"field 'total_frames' is 22 but the episodes hold 21"),
    (lambda info: info["features"]["action"].update(dtype="complex"),
     r"field 'features.action'"),
])
def test_bad_info_json(tmp_path, episodes, edit, message):
    root = tmp_path / "store"
    write(root, episodes)
    _edit_info(root, edit)
    with pytest.raises(StoreError, match=message):
        EpisodeStore(root)


def test_data_file_with_wrong_column_type(tmp_path, episodes):
    root = tmp_path / "store"
    write(root, episodes)
    path = root / schema.DATA_PATH.format(chunk_index=0, file_index=0)
    table = pq.read_table(path)
    i = table.schema.get_field_index("action")
    table = table.set_column(i, "action", pa.array([[0.0] * 6] * table.num_rows,
                                                   type=pa.list_(pa.float32(), 6)))
    pq.write_table(table, path)
    with pytest.raises(StoreError, match=r"file-000.parquet: field 'action' has type"):
        EpisodeStore(root)


def test_truncated_data_file(tmp_path, episodes):
    root = tmp_path / "store"
    write(root, episodes)
    path = root / schema.DATA_PATH.format(chunk_index=0, file_index=0)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(StoreError, match=r"data/chunk-000/file-000.parquet: unreadable parquet"):
        EpisodeStore(root)


def test_missing_episode_column(tmp_path, episodes):
    root = tmp_path / "store"
    write(root, episodes)
    path = root / schema.EPISODES_PATH.format(chunk_index=0, file_index=0)
    pq.write_table(pq.read_table(path).drop(["vivla/embodiment"]), path)
    with pytest.raises(StoreError, match=r"episodes/chunk-000/file-000.parquet: field 'vivla/embodiment' is missing"):
        EpisodeStore(root)


def test_a_store_written_before_perturbed_steps_existed_reads_it_as_zero(tmp_path, episodes):
    root = tmp_path / "store"
    write(root, episodes)
    path = root / schema.EPISODES_PATH.format(chunk_index=0, file_index=0)
    pq.write_table(pq.read_table(path).drop(["vivla/perturbed_steps"]), path)
    store = EpisodeStore(root)
    assert [e["vivla/perturbed_steps"] for e in store.episodes] == [0, 0, 0]
    assert store.load_episode(0).perturbed_steps == 0


def test_a_per_frame_flag_is_a_scalar_column_and_must_agree_with_its_count(tmp_path, episodes):
    ep = episodes[0]
    pushed = np.zeros((ep.length, 1), np.int64)
    pushed[2:5] = 1
    ep.extra[schema.PERTURBED_KEY] = pushed
    with pytest.raises(ValueError, match="'perturbed_steps' is 0 but extra 'action.perturbed' marks 3"):
        ep.validate()
    ep.perturbed_steps = 3
    for other in episodes[1:]:
        other.extra[schema.PERTURBED_KEY] = np.zeros((other.length, 1), np.int64)
    store = write(tmp_path / "store", episodes)
    # shape [1] is a scalar column in LeRobot's layout, as info.json declares it
    table = pq.read_table(tmp_path / "store" / schema.DATA_PATH.format(chunk_index=0, file_index=0))
    assert table.schema.field(schema.PERTURBED_KEY).type == pa.int64()
    assert store.features[schema.PERTURBED_KEY]["shape"] == [1]
    np.testing.assert_array_equal(store.read_vectors(0, schema.PERTURBED_KEY), pushed)
    assert store.load_episode(0).perturbed_steps == 3 and store.episodes[0]["vivla/perturbed_steps"] == 3


def test_not_a_store(tmp_path):
    with pytest.raises(StoreError, match="not found"):
        EpisodeStore(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(StoreError, match="meta/info.json: missing"):
        EpisodeStore(tmp_path / "empty")


# ---- vivla data verify: checksums recorded at finalize, every row read -------------------------

def _zero_middle(path, n=64):
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid:mid + n] = bytes(n)
    path.write_bytes(bytes(data))


def test_a_finalized_store_verifies(tmp_path, episodes):
    store = write(tmp_path / "store", episodes)
    report = store.verify()
    assert report["ok"] and report["problems"] == []
    assert report["frames_decoded"] == 2 * 21 and report["frames"] == 21
    recorded = json.loads((store.root / schema.CHECKSUMS_PATH).read_text())
    assert schema.INFO_PATH in recorded and schema.DATA_PATH.format(chunk_index=0,
                                                                      file_index=0) in recorded
    assert report["checksums"] == f"{len(recorded)} files checked"


def test_zeros_in_the_middle_of_a_data_file_are_found_and_named(tmp_path, episodes):
    root = tmp_path / "store"
    write(root, episodes)
    path = root / schema.DATA_PATH.format(chunk_index=0, file_index=0)
    _zero_middle(path)
    store = EpisodeStore(root)  # the footer is intact: opening alone cannot tell
    report = store.verify()
    assert not report["ok"]
    assert f"{path}: content differs from the checksum recorded at finalize" in report["problems"]
    # Reading the damaged rows fails with the file, the episode and the field named.
    errors = []
    for i in range(len(store)):
        for key in (AGENT, WRIST, "action", "observation.state"):
            try:
                store.read_frames(i, key) if key in (AGENT, WRIST) else store.read_vectors(i, key)
            except StoreError as err:
                errors.append(str(err))
    assert errors, "the zeroed bytes went unnoticed by every read"
    assert all(e.startswith(f"{path}: episode ") and "field '" in e for e in errors)


def test_verify_reports_missing_and_foreign_files_and_stores_without_checksums(tmp_path,
                                                                               episodes):
    root = tmp_path / "store"
    store = write(root, episodes)
    (root / schema.STATS_PATH).unlink()
    (root / "notes.txt").write_text("x")
    problems = store.verify()["problems"]
    assert f"{root / schema.STATS_PATH}: missing (recorded at finalize)" in problems
    assert f"{root / 'notes.txt'}: not part of the store as finalized" in problems
    (root / schema.CHECKSUMS_PATH).unlink()
    report = store.verify()
    assert report["ok"] and report["checksums"].startswith("none recorded")


def test_a_store_split_over_data_files_reads_the_same_and_caches_as_asked(tmp_path, episodes,
                                                                          monkeypatch):
    monkeypatch.setattr(schema, "DATA_FILES_SIZE_IN_MB", 1e-6)  # one data file per episode
    store = write(tmp_path / "store", episodes)
    assert len({(e["data/chunk_index"], e["data/file_index"]) for e in store.episodes}) == 3
    for i, ep in enumerate(episodes):
        np.testing.assert_array_equal(store.read_frames(i, AGENT), ep.frames[AGENT])
    assert len(store._cache) == 3  # the default keeps 4 files
    bounded = EpisodeStore(store.root, cache_files=1)
    unbounded = EpisodeStore(store.root, cache_files=None)
    for s in (bounded, unbounded):
        for i in (0, 1, 2, 0):
            np.testing.assert_array_equal(s.read_vectors(i, "action"), episodes[i].action)
    assert len(bounded._cache) == 1 and len(unbounded._cache) == 3


def test_an_expert_video_without_actions_round_trips(tmp_path, episodes):
    for ep in episodes:
        ep.action = np.zeros((ep.length, 0), np.float32)
    store = write(tmp_path / "store", episodes)
    assert store.features["action"]["shape"] == [0]
    assert store.load_episode(1).action.shape == (5, 0)
    assert store.verify()["ok"]
