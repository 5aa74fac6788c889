"""`vivla demos-coverage`: the demos stage's attempts without cameras, resumed from its file."""

import json
from dataclasses import replace
from pathlib import Path

import pytest

from vivla.config import load_params
from vivla.data.sources import demos_coverage as cov
from vivla.data.sources.scripted_demos import record_task, task_job

PUSHES = ["demos.noise.perturb_every_steps=15", "demos.noise.unperturbed_attempts=1"]


def _params(tmp_path, *overrides):
    return load_params(None, ["sim.image_size=32", "demos.tasks=[0]", "demos.workers=1",
                              "demos.max_attempts_per_task=2", "tracking.enabled=false",
                              "demos.robots=[{robot: Panda, episodes_per_task: 2}]", *overrides])


def test_a_torn_last_line_is_dropped_and_a_torn_middle_one_is_an_error(tmp_path):
    path = tmp_path / "rec.jsonl"
    path.write_text('{"key": "a", "fingerprint": "f"}\n{"key": "b", "fi')
    assert list(cov.load_records(path)) == ["a"]
    assert path.read_text() == '{"key": "a", "fingerprint": "f"}\n'
    path.write_text('{"key": "a", "fi\n{"key": "b", "fingerprint": "f"}\n')
    with pytest.raises(cov.CoverageError, match=r"rec.jsonl: line 1 is not JSON"):
        cov.load_records(path)
    path.write_text('{"key": "a", "fingerprint": "f"}\n[1, 2]\n')
    with pytest.raises(cov.CoverageError, match=r"rec.jsonl: line 2 is not an attempt record"):
        cov.load_records(path)


@pytest.mark.sim
def test_coverage_attempts_are_the_stages_and_a_rerun_resumes_them(tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(Path(__file__).resolve().parents[3])   # params.yaml
    params = _params(tmp_path, *PUSHES)
    stage = record_task(replace(task_job(params, tmp_path, "libero_object", 0, "Panda", "agent",
                                         2, 2, 0), store=str(tmp_path / "store")))
    records = tmp_path / "cov" / "rec.jsonl"
    metrics = cov.run_coverage(params, tmp_path, records)
    rows = [json.loads(line) for line in records.read_text().splitlines()]
    fields = ("key", "init_state_index", "seed", "success", "steps", "perturbed_steps")
    assert [{f: r[f] for f in fields} for r in rows] == [{f: getattr(r, f) for f in fields}
                                                         for r in stage]
    assert rows[1]["perturbed_steps"] > 0 and rows[0]["perturbed_steps"] == 0
    assert metrics["attempts"] == 2
    assert "| libero_object | 0 |" in records.with_suffix(".md").read_text()

    # interrupted in the middle of the second line: only that attempt runs again
    text = records.read_text()
    records.write_text(text[:len(text) - 20])
    caplog.set_level("INFO")
    cov.run_coverage(params, tmp_path, records)
    again = [json.loads(line) for line in records.read_text().splitlines()]
    assert [{f: r[f] for f in fields} for r in again] == [{f: r[f] for f in fields} for r in rows]
    assert again[0] == rows[0] and "1 to run in 1 tasks" in caplog.text
    with pytest.raises(cov.CoverageError, match="other demonstrator code or params"):
        cov.run_coverage(_params(tmp_path, *PUSHES, "demos.seed=1"), tmp_path, records)
