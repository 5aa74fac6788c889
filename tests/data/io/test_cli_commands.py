"""`vivla data import-libero | import-lerobot | export-lerobot`."""

import json

from tests.data.io.source_files import FRONT, SIDE
from vivla.cli import main
from vivla.data import schema
from vivla.data.store import EpisodeStore


def test_import_export_commands(tmp_path, libero_file, lerobot_dir, capsys):
    path, _ = libero_file
    root, _ = lerobot_dir
    assert main(["data", "import-libero", str(path), "--out", str(tmp_path / "a"),
                 "--embodiment", "UR5e", "--split", "seen"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 2 and summary["embodiments"] == {"UR5e": 2}
    assert summary["splits"] == {"seen": 2} and summary["suites"] == {"libero_object": 2}
    assert main(["data", "export-lerobot", str(tmp_path / "a"), "--out", str(tmp_path / "lr")]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "lr")
    assert main(["data", "import-lerobot", str(root), "--out", str(tmp_path / "b"),
                 "--camera", f"{FRONT}=agentview", "--camera", f"{SIDE}=robot0_eye_in_hand",
                 "--role", "expert"]) == 0
    store = EpisodeStore(tmp_path / "b")
    assert len(store) == 2 and {e["vivla/role"] for e in store.episodes} == {"expert"}
    assert len(store.image_keys) == 2


def test_bad_input_exits_1_and_names_file_and_key(tmp_path, lerobot_dir, capsys):
    root, _ = lerobot_dir
    out = tmp_path / "b"
    assert main(["data", "import-lerobot", str(root), "--out", str(out),
                 "--camera", "observation.images.top=agentview"]) == 1
    err = capsys.readouterr().err
    assert str(root / "meta/info.json") in err and "observation.images.top" in err
    assert main(["data", "import-lerobot", str(root), "--out", str(out),
                 "--camera", "agentview"]) == 1
    assert "expected SRC=DST" in capsys.readouterr().err
    assert main(["data", "import-libero", str(tmp_path / "none.hdf5"), "--out", str(out)]) == 1
    assert "none.hdf5: file not found" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "b.partial").exists()


def test_verify_and_export_refuse_a_damaged_store(tmp_path, libero_file, capsys):
    path, _ = libero_file
    store = tmp_path / "a"
    assert main(["data", "import-libero", str(path), "--out", str(store)]) == 0
    capsys.readouterr()
    assert main(["data", "verify", str(store)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["episodes"] == 2 and report["frames_decoded"] == 2 * 9
    data = store / schema.DATA_PATH.format(chunk_index=0, file_index=0)
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 64] = bytes(64)
    data.write_bytes(bytes(raw))
    assert main(["data", "info", str(store)]) == 0  # the footer still reads
    capsys.readouterr()
    assert main(["data", "verify", str(store)]) == 1
    report = json.loads(capsys.readouterr().out)
    assert not report["ok"] and f"{data}: content differs" in report["problems"][0]
    assert main(["data", "export-lerobot", str(store), "--out", str(tmp_path / "lr")]) == 1
    err = capsys.readouterr().err
    assert f"{store}: does not verify, nothing exported" in err and str(data) in err
    assert not (tmp_path / "lr").exists()
