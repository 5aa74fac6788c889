import h5py
import numpy as np
import pytest

import vivla.data.io.libero_hdf5 as mod
from tests.data.io.source_files import LIBERO_TASK, libero_demo, write_libero
from vivla.data import schema
from vivla.data.io import InputError
from vivla.data.io.libero_hdf5 import import_libero_hdf5, quat_to_axis_angle
from vivla.data.store import EpisodeStoreWriter

AGENT = schema.CAMERA_FEATURES["agentview"]
WRIST = schema.CAMERA_FEATURES["robot0_eye_in_hand"]


def assert_no_output(out):
    assert not out.exists()
    assert not out.with_name(out.name + ".partial").exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def test_import_maps_every_field(tmp_path, libero_file):
    path, demos = libero_file
    store = import_libero_hdf5([path], tmp_path / "store")
    assert len(store) == 2 and store.fps == 20 and store.tasks == [LIBERO_TASK]
    assert [e["length"] for e in store.episodes] == [5, 4]
    for i, name in enumerate(["demo_0", "demo_1"]):
        demo, ep = demos[name], store.load_episode(i)
        # LIBERO's images are upside down: flipped like LiberoEnv does.
        np.testing.assert_array_equal(ep.frames[AGENT], demo["obs/agentview_rgb"][:, ::-1, ::-1])
        np.testing.assert_array_equal(ep.frames[WRIST], demo["obs/eye_in_hand_rgb"][:, ::-1, ::-1])
        want = np.concatenate([demo["obs/ee_pos"], demo["obs/ee_ori"], demo["obs/gripper_states"]], 1)
        np.testing.assert_array_equal(ep.state, want.astype(np.float32))
        np.testing.assert_array_equal(ep.action, demo["actions"].astype(np.float32))
        assert ep.task == LIBERO_TASK
        assert (ep.source, ep.embodiment, ep.role, ep.suite) == ("libero_hdf5", "Panda", "agent",
                                                                 "libero_object")
        # Task 0 of libero_object is the alphabet soup (LIBERO's benchmark order).
        assert ep.suite_task_index == 0
    assert store.features[schema.STATE_KEY]["names"] == schema.STATE_NAMES


def test_flags_and_resume(tmp_path, libero_file, monkeypatch):
    path, _ = libero_file
    rng = np.random.default_rng(5)
    other = write_libero(tmp_path / "misc" / "other_demo.hdf5", {"demo_3": libero_demo(rng, 3)},
                         task="open the drawer", bddl="x/other.bddl")
    out = tmp_path / "store"
    flags = {"embodiment": "UR5e", "role": "expert", "split": "seen"}
    calls = []
    real = mod.load_demo

    def load(header, demo, *a, **k):
        calls.append(demo)
        if demo == "demo_3" and calls.count(demo) == 1:
            raise KeyboardInterrupt  # the first run stops after writing demo_0 and demo_1
        return real(header, demo, *a, **k)

    monkeypatch.setattr(mod, "load_demo", load)
    with pytest.raises(KeyboardInterrupt):
        import_libero_hdf5([path, other], out, **flags)
    assert not out.exists() and out.with_name("store.partial").exists()
    store = import_libero_hdf5([path, other], out, **flags)
    assert calls == ["demo_0", "demo_1", "demo_3", "demo_3"]  # the resume read demo_3 alone
    assert len(store) == 3 and store.tasks == ["open the drawer", LIBERO_TASK]
    ep = store.load_episode(0)  # keys sort by file name: other_demo first
    assert (ep.embodiment, ep.role, ep.split, ep.suite, ep.suite_task_index) == \
        ("UR5e", "expert", "seen", "", -1)
    with pytest.raises(InputError, match="already exists"):
        import_libero_hdf5([path], out)


@pytest.mark.parametrize("left_by", ["other inputs", "other flags", "an unknown writer"])
def test_a_partial_of_another_import_is_started_over(tmp_path, libero_file, monkeypatch,
                                                     caplog, left_by):
    path, _ = libero_file
    rng = np.random.default_rng(6)
    other = write_libero(tmp_path / "misc" / "other_demo.hdf5",
                         {"demo_3": libero_demo(rng, 3), "demo_4": libero_demo(rng, 4)},
                         task="open the drawer", bddl="x/other.bddl")
    out = tmp_path / "store"
    if left_by == "an unknown writer":
        header = mod.read_header(other)
        EpisodeStoreWriter(out, fps=20).add(mod.load_demo(header, "demo_3"),
                                            mod.episode_key(header, "demo_3"))
    else:
        real = mod.load_demo

        def load(header, demo, *a, **k):
            if demo in ("demo_4", "demo_1"):
                raise KeyboardInterrupt  # stops after writing demo_3 or demo_0
            return real(header, demo, *a, **k)

        monkeypatch.setattr(mod, "load_demo", load)
        with pytest.raises(KeyboardInterrupt):
            if left_by == "other inputs":
                import_libero_hdf5([other], out)
            else:
                import_libero_hdf5([path], out, embodiment="UR5e")
        monkeypatch.setattr(mod, "load_demo", real)
    with caplog.at_level("WARNING", logger="vivla.data.store"):
        store = import_libero_hdf5([path], out)
    assert len(store) == 2 and store.tasks == [LIBERO_TASK]
    assert {store.load_episode(i).embodiment for i in range(2)} == {"Panda"}
    assert "store.partial: left by a run of other inputs or params" in caplog.text
    assert "starting over" in caplog.text


def test_quaternion_orientation_is_converted():
    # 90 degrees about z: xyzw = (0, 0, sin 45, cos 45) -> axis-angle (0, 0, pi/2).
    q = np.array([[0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], [0, 0, 0, 1]])
    np.testing.assert_allclose(quat_to_axis_angle(q), [[0, 0, np.pi / 2], [0, 0, 0]], atol=1e-12)


def _edit(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)


def _replace(key, value):
    def fn(f):
        del f[key]
        f.create_dataset(key, data=value)
    return fn


BAD = {
    "missing key": (lambda f: f.__delitem__("data/demo_1/obs/ee_pos"), "data/demo_1/obs/ee_pos"),
    "missing problem_info": (lambda f: f["data"].attrs.__delitem__("problem_info"), "problem_info"),
    "lengths disagree": (_replace("data/demo_0/obs/agentview_rgb",
                                  np.zeros((4, 16, 16, 3), np.uint8)), "data/demo_0/obs/agentview_rgb"),
    "wrong image dtype": (_replace("data/demo_0/obs/eye_in_hand_rgb",
                                   np.zeros((5, 16, 16, 3), np.float32)), "data/demo_0/obs/eye_in_hand_rgb"),
    "wrong action shape": (_replace("data/demo_1/actions", np.zeros((4, 6))), "data/demo_1/actions"),
    "wrong state width": (_replace("data/demo_0/obs/ee_pos", np.zeros((5, 2))), "data/demo_0/obs/ee_pos"),
    "no demos": (lambda f: [f.__delitem__(f"data/demo_{i}") for i in range(2)], "'data'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_file_and_key(tmp_path, libero_file, case):
    path, _ = libero_file
    edit, key = BAD[case]
    _edit(path, edit)
    out = tmp_path / "store"
    with pytest.raises(InputError) as err:
        import_libero_hdf5([path], out)
    assert str(path) in str(err.value) and key in str(err.value)
    assert_no_output(out)


def test_truncated_file(tmp_path, libero_file):
    path, _ = libero_file
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    out = tmp_path / "store"
    with pytest.raises(InputError, match="truncated") as err:
        import_libero_hdf5([path], out)
    assert str(path) in str(err.value)
    assert_no_output(out)


def test_error_while_writing_discards_the_partial_store(tmp_path, libero_file):
    # The NaN is only seen when demo_1's data is read, after demo_0 was written.
    path, demos = libero_file
    bad = demos["demo_1"]["actions"].copy()
    bad[2, 3] = np.nan
    _edit(path, _replace("data/demo_1/actions", bad))
    out = tmp_path / "store"
    with pytest.raises(InputError, match="data/demo_1/actions") as err:
        import_libero_hdf5([path], out)
    assert str(path) in str(err.value)
    assert_no_output(out)


def test_unknown_camera_and_missing_file(tmp_path, libero_file):
    path, _ = libero_file
    out = tmp_path / "store"
    with pytest.raises(InputError, match="unknown camera 'front'"):
        import_libero_hdf5([path], out, cameras={"agentview_rgb": "front"})
    with pytest.raises(InputError, match="data/demo_0/obs/depth"):
        import_libero_hdf5([path], out, cameras={"depth": "agentview"})
    with pytest.raises(InputError, match="nothere.hdf5: file not found"):
        import_libero_hdf5([tmp_path / "nothere.hdf5"], out)
    assert_no_output(out)
