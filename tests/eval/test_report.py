import imageio.v3 as iio
import numpy as np
from PIL import Image

from vivla.eval.records import TrialRecord
from vivla.eval.report import (
    bar_plot,
    markdown_table,
    progress_of,
    side_by_side,
    summarize,
    write_mp4,
)


def _rec(suite, task, split, trial, cond, emb, status, reason=""):
    return TrialRecord(key=f"{suite}-{task}-{cond}-{emb}-{trial}", suite=suite, task_index=task,
                       split=split, trial=trial, init_state_index=trial, condition=cond,
                       expert_embodiment=emb, expert_store="s", expert_episode=0,
                       expert_init_state_index=1, seed=0, max_steps=10, status=status, steps=3,
                       reason=reason, instruction=f"task {task}")


RECORDS = [
    _rec("libero_object", 0, "seen", 0, "full", "Panda", "success"),
    _rec("libero_object", 0, "seen", 1, "full", "Panda", "failure", "no success within 10 steps"),
    _rec("libero_object", 4, "unseen", 0, "full", "Panda", "error", "simulator error: boom"),
    _rec("libero_object", 4, "unseen", 1, "full", "Panda", "success"),
    _rec("libero_object", 4, "unseen", 0, "full", "UR5e", "skipped", "no UR5e expert"),
    _rec("libero_goal", 2, "unseen", 0, "no_video", "none", "success"),
]


def test_graded_measure_says_how_far_beside_the_object_the_hand_closed():
    recs = [_rec("libero_object", 0, "seen", k, "full", "Panda", "failure") for k in range(3)]
    for r, off in zip(recs, ([0.03, 0.04, -0.02], None, [0.0, 0.01, -0.05]), strict=True):
        r.progress = {"closest_approach_m": 0.02, "max_lift_m": 0.0, "lifted": False,
                      "first_close_offset_m": off}
    g = progress_of(recs)
    assert g["closed_trials"] == 2 and g["graded_trials"] == 3
    assert g["median_first_close_xy_m"] == np.median([0.05, 0.01])   # horizontal only
    recs[0].progress.pop("first_close_offset_m")                     # a record before the field
    recs[2].progress["first_close_offset_m"] = None
    assert "median_first_close_xy_m" not in progress_of(recs)


def test_summary_counts_errors_as_failures_and_leaves_skipped_trials_out():
    s = summarize(RECORDS)
    assert s["results"]["libero_object"]["seen"]["full"]["Panda"] == {
        "success_rate": 0.5, "successes": 1, "trials": 2, "wilson95": [0.0945, 0.9055],
        "errors": 0, "skipped": 0}
    unseen = s["results"]["libero_object"]["unseen"]["full"]
    assert unseen["Panda"]["success_rate"] == 0.5 and unseen["Panda"]["errors"] == 1
    assert unseen["UR5e"] == {"success_rate": None, "successes": 0, "trials": 0, "wilson95": None,
                              "errors": 0, "skipped": 1}
    assert s["trials"] == 6 and s["trials_run"] == 5 and s["successes"] == 3
    assert s["success_rate"] == 3 / 5 and s["errors"] == 1 and s["skipped"] == 1
    assert {f["status"] for f in s["failures"]} == {"failure", "error", "skipped"}
    assert s["tasks"]["libero_object/4"]["runs"]["full/Panda"]["successes"] == 1
    assert s["averages"]["full/Panda"]["unseen"]["trials"] == 2


def test_table_has_the_papers_layout():
    md = markdown_table(summarize(RECORDS), ["libero_object", "libero_goal"], "ViVLA")
    header = next(line for line in md.splitlines() if line.startswith("| Policy"))
    assert header == ("| Policy | Condition | Expert | Object Seen | Object Unseen | Goal Seen "
                      "| Goal Unseen | Avg Seen | Avg Unseen |")
    row = next(line for line in md.splitlines() if line.startswith("| ViVLA | full | Panda"))
    assert row == "| ViVLA | full | Panda | 0.50 (1/2) [0.09, 0.91] | 0.50 (1/2) [0.09, 0.91] | – | – | 0.50 (1/2) [0.09, 0.91] | 0.50 (1/2) [0.09, 0.91] |"
    assert "| ViVLA | full | UR5e | – | – |" in md  # only a skipped trial: no rate
    assert "| error: simulator error: boom | 1 |" in md


def test_bar_plot_and_rollout_video(tmp_path):
    png = bar_plot(summarize(RECORDS), ["libero_object", "libero_goal"], tmp_path / "p.png", "t")
    assert Image.open(png).size[0] > 100
    expert = np.full((5, 64, 64, 3), 200, np.uint8)      # higher resolution, shorter
    agent = np.zeros((9, 32, 32, 3), np.uint8)
    frames = side_by_side(expert, agent)
    assert frames.shape == (9, 32, 64, 3)
    assert frames[8, :, :32].mean() > 150 and frames[8, :, 32:].max() == 0  # expert held at its end
    assert side_by_side(None, agent).shape == (9, 32, 64, 3)
    path = write_mp4(tmp_path / "v" / "a.mp4", frames, fps=20)
    back = iio.imread(path, plugin="pyav")
    assert back.shape == (9, 32, 64, 3)
    assert abs(float(back[:, :, :32].mean()) - 200) < 10
    assert not list((tmp_path / "v").glob(".*"))  # no temporary file left


def test_a_table_made_only_of_errors_is_refused(tmp_path):
    import pytest

    from vivla.eval.stage import EvalError, require_measurement

    require_measurement(summarize(RECORDS), tmp_path)  # one error among five: a measurement
    errors = [r for r in RECORDS if r.status in ("error", "skipped")]
    with pytest.raises(EvalError, match=r"every one of 1 trials .*simulator error: boom"):
        require_measurement(summarize(errors), tmp_path)


def test_wilson_interval_matches_the_textbook_values():
    from vivla.eval.report import wilson_interval

    lo, hi = wilson_interval(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    assert wilson_interval(0, 20)[0] == 0.0 and 0.16 < wilson_interval(0, 20)[1] < 0.17
    assert wilson_interval(0, 0) is None
