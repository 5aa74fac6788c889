"""The Prefect flow runs DVC's own DAG, in order, with a temporary Prefect server."""

import json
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


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_server")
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


def test_progress_bar_redraws_reach_the_log_as_their_last_state():
    import io

    from flows.reproduce import log_lines

    out = b"start\npretrain:  10%|#  | 1/10\rpretrain:  20%|## | 2/10\rpretrain: 100%|###| 10/10\n"
    out += b"crlf line\r\nno newline at the end"
    assert list(log_lines(io.BufferedReader(io.BytesIO(out)), chunk=7)) == [
        "start", "pretrain: 100%|###| 10/10", "crlf line", "no newline at the end"]


@pytest.fixture
def timed_project(tmp_path):
    # Two independent stages that note when they start and end, and a slow one.
    (tmp_path / "dvc.yaml").write_text(
        "stages:\n"
        "  a:\n"
        "    cmd: echo start a >> order.log && sleep 2 && echo end a >> order.log && echo > a.txt\n"
        "    outs: [a.txt]\n"
        "  b:\n"
        "    cmd: echo start b >> order.log && sleep 2 && echo end b >> order.log && echo > b.txt\n"
        "    outs: [b.txt]\n"
        "  slow:\n"
        "    cmd: echo start slow >> order.log && sleep 300 && echo > slow.txt\n"
        "    outs: [slow.txt]\n")
    subprocess.run([DVC, "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    return tmp_path


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_server")
def test_independent_stages_run_one_at_a_time_and_a_stage_times_out(timed_project, monkeypatch):
    import time

    monkeypatch.setenv("PATH", f"{Path(DVC).parent}{os.pathsep}{os.environ['PATH']}")
    assert reproduce(["a", "b"], repo_dir=str(timed_project)) == ["a", "b"]
    assert (timed_project / "order.log").read_text().split("\n")[:4] == [
        "start a", "end a", "start b", "end b"]
    t0 = time.perf_counter()
    # 20 s: DVC itself needs seconds to start on loaded cores (1 s stopped it before the command).
    with pytest.raises(TimeoutError, match="stage 'slow' ran past its 20 s timeout"):
        reproduce(["slow"], repo_dir=str(timed_project), stage_timeout_s=20)
    assert time.perf_counter() - t0 < 150  # stopped, not waited for
    assert (timed_project / "order.log").read_text().count("start slow") == 1  # not retried
    with pytest.raises(ValueError, match="concurrency must be at least 1"):
        reproduce(["a"], repo_dir=str(timed_project), concurrency=0)


def test_stage_report_has_the_metrics_and_the_tables(tmp_path):
    from flows.reproduce import stage_report

    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics/demos.json").write_text(json.dumps(
        {"episodes": 12, "success_rate": 0.91666, "tasks": {"nested": 1}}))
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports/demos_success.md").write_text("| suite | Panda |\n|---|---|\n| o | 6/6 |\n")
    (tmp_path / "dvc.yaml").write_text(
        "stages:\n  demos:\n    cmd: 'true'\n    outs:\n      - reports/demos_success.md:\n"
        "          cache: false\n    metrics:\n      - metrics/demos.json:\n          cache: false\n")
    subprocess.run([DVC, "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    report = stage_report(tmp_path, "demos")
    assert report.startswith("# demos")
    assert "| episodes | 12 |" in report and "| success_rate | 0.9167 |" in report
    assert "nested" not in report  # scalars only
    assert "## reports/demos_success.md" in report and "| o | 6/6 |" in report
