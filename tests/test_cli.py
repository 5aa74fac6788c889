import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from tests.data.episodes import make_episode, write
from vivla.cli import main

VIVLA = str(Path(sys.executable).parent / "vivla")


def test_help_lists_the_stages():
    out = subprocess.run([VIVLA, "--help"], capture_output=True, text=True, check=True).stdout
    assert "demos" in out and "params" in out and "data" in out


def test_params_typo_exits_2_with_the_key(tmp_path, capsys):
    bad = tmp_path / "p.yaml"
    bad.write_text("demos:\n  max_attempt_per_task: 2\n")
    assert main(["params", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'demos.max_attempt_per_task'" in err
    assert "demos.max_attempts_per_task" in err


def test_stage_with_invalid_params_does_not_run(tmp_path, capsys):
    bad = tmp_path / "p.yaml"
    bad.write_text("demos:\n  workers: many\n")
    assert main(["-p", str(bad), "--root", str(tmp_path), "demos"]) == 2
    assert "'demos.workers'" in capsys.readouterr().err
    assert not (tmp_path / "metrics").exists()


def test_data_info(tmp_path, capsys):
    rng = np.random.default_rng(0)
    write(tmp_path / "store", [make_episode(rng, 4, "t", embodiment="UR5e")])
    assert main(["data", "info", str(tmp_path / "store")]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 1 and summary["embodiments"] == {"UR5e": 1}
    assert main(["data", "info", str(tmp_path / "missing")]) == 1
    assert "episode store not found" in capsys.readouterr().err


def test_data_info_applies_the_params_split(tmp_path, capsys):
    rng = np.random.default_rng(0)
    write(tmp_path / "store", [
        make_episode(rng, 4, "put the bowl on the plate", suite="libero_goal", suite_task_index=8),
        make_episode(rng, 4, "put the bowl on the stove", suite="libero_goal", suite_task_index=1),
        make_episode(rng, 4, "Put the bowl on the plate")])  # no LIBERO metadata
    params = tmp_path / "p.yaml"
    params.write_text("split:\n  unseen: {libero_goal: [8]}\n")
    assert main(["-p", str(params), "data", "info", str(tmp_path / "store")]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary[f"split ({params})"] == {"seen": 1, "unseen": 2}
    assert summary["tasks_by_embodiment"] == {"Panda": 3}


def test_data_sheet_writes_a_png(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(0)
    write(tmp_path / "store", [make_episode(rng, 8, "a"), make_episode(rng, 5, "b", embodiment="UR5e")])
    out = tmp_path / "sheet.png"
    assert main(["data", "sheet", str(tmp_path / "store"), "--out", str(out)]) == 0
    with Image.open(out) as img:
        # a row per task, a block per embodiment: 5 thumbnails 64 px wide (12x16 frames -> 48 high)
        assert img.size == (2 * (5 * 64 + 6), 14 + 2 * (48 + 14))
