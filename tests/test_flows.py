"""The Prefect flow runs DVC's own DAG, in order, with a temporary Prefect server."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# The temporary Prefect server logs its shutdown at exit, after pytest closed the
# captured stream ("I/O operation on closed file"); keep its console to warnings.
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

from flows.reproduce import dvc_stage_graph, reproduce, stage_order  # noqa: E402

DVC = str(Path(sys.executable).parent / "dvc")


@pytest.fixture
def dvc_project(tmp_path):
    (tmp_path / "dvc.yaml").write_text(
        "stages:\n"
        "  second:\n"
        "    cmd: cat first.txt > second.txt && echo b >> second.txt\n"
        "    deps: [first.txt]\n"
        "    outs: [second.txt]\n"
        "  first:\n"
        "    cmd: echo a > first.txt\n"
        "    outs: [first.txt]\n"
        "  third:\n"
        "    cmd: cat second.txt first.txt > third.txt\n"
        "    deps: [second.txt, first.txt]\n"
        "    outs: [third.txt]\n")
    subprocess.run([DVC, "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    return tmp_path


def test_graph_comes_from_dvc(dvc_project):
    graph = dvc_stage_graph(dvc_project)
    assert graph == {"first": [], "second": ["first"], "third": ["first", "second"]}
    assert stage_order(graph) == ["first", "second", "third"]
    assert stage_order(graph, ["second"]) == ["first", "second"]
    with pytest.raises(ValueError, match="unknown stage 'fourth'"):
        stage_order(graph, ["fourth"])


def test_project_dag_has_the_demos_stage():
    assert "demos" in dvc_stage_graph(ROOT)


def test_flow_runs_the_stages_through_dvc(dvc_project, tmp_path_factory, monkeypatch):
    monkeypatch.setenv("PATH", f"{Path(DVC).parent}{os.pathsep}{os.environ['PATH']}")
    done = reproduce(repo_dir=str(dvc_project))
    assert done == ["first", "second", "third"]
    assert (dvc_project / "third.txt").read_text() == "a\nb\na\n"
    assert (dvc_project / "dvc.lock").exists()  # DVC recorded the runs


def test_scheduled_deployments_are_defined():
    from flows.deployments import NIGHTLY_CRON, WEEKLY_CRON, deployments

    by_name = {d.name: d for d in deployments()}
    assert set(by_name) == {"vivla-nightly-eval", "vivla-weekly-reproduce"}
    nightly = by_name["vivla-nightly-eval"]
    assert nightly.parameters["targets"] == ["eval_libero"]
    crons = {d.name: [s.schedule.cron for s in d.schedules] for d in by_name.values()}
    assert crons == {"vivla-nightly-eval": [NIGHTLY_CRON], "vivla-weekly-reproduce": [WEEKLY_CRON]}
    # the nightly target is a stage of the project's DAG (the stage list lives in dvc.yaml)
    import yaml

    assert "eval_libero" in yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
