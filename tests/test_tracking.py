import mlflow
import pytest

from vivla.config import parse_params
from vivla.tracking import flatten, resolve_tracking_uri, stage_run


@pytest.fixture
def params(tmp_path):
    return parse_params({"tracking": {"tracking_uri": "sqlite:///runs/mlruns.db",
                                      "artifact_dir": "art", "experiment": "test-exp"}})


def test_relative_sqlite_uri_is_inside_the_project(tmp_path, params, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert resolve_tracking_uri(params.tracking, tmp_path) == f"sqlite:///{tmp_path}/runs/mlruns.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:////elsewhere/x.db")
    assert resolve_tracking_uri(params.tracking, tmp_path) == "sqlite:////elsewhere/x.db"


def test_stage_run_is_named_tagged_and_logs(tmp_path, params, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    (tmp_path / "runs").mkdir()
    with stage_run("demos", params, params.demos, tmp_path) as run:
        run.log_metrics({"success_rate": 0.75, "tasks": {"a": {"steps": 3}}, "name": "x"})
        run_id = mlflow.active_run().info.run_id
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/runs/mlruns.db")
    r = client.get_run(run_id)
    assert r.info.run_name.startswith("demos-")
    assert r.data.tags["vivla.stage"] == "demos" and r.data.tags["vivla.scale"] == "tiny"
    assert r.info.run_name == f"demos-{r.data.tags['vivla.params_hash']}"
    assert r.data.metrics == {"success_rate": 0.75, "tasks.a.steps": 3.0}
    assert r.data.params["max_attempts_per_task"] == "12"
    exp = client.get_experiment_by_name("test-exp")
    assert exp.artifact_location == (tmp_path / "art").resolve().as_uri()


def test_a_stage_of_a_dvc_experiment_logs_to_the_project_under_its_variant(tmp_path, params,
                                                                          monkeypatch):
    from vivla.tracking import AblationRuns

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    (tmp_path / "runs").mkdir()
    runs = AblationRuns(params, tmp_path, "masking")
    variant = runs.variant("none", "masking-none", ["policy.model.temporal_mask_max=0"])
    forgotten = runs.variant("spatial_only", "masking-spatial_only", [])
    # the stage runs in DVC's temporary copy of the project, which DVC names in DVC_ROOT
    copy = tmp_path / ".dvc/tmp/exps/tmpabc"
    copy.mkdir(parents=True)
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    monkeypatch.setenv("DVC_EXP_NAME", "masking-none")
    with stage_run("demos", params, params.demos, copy):
        run_id = mlflow.active_run().info.run_id
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/runs/mlruns.db")
    tags = client.get_run(run_id).data.tags
    assert tags["mlflow.parentRunId"] == variant
    assert (tags["vivla.sweep"], tags["vivla.variant"], tags["vivla.experiment"]) == (
        "masking", "none", "masking-none")
    assert not (copy / "runs").exists()  # nothing in the copy, deleted after the run
    assert client.get_run(variant).data.params == {
        "override.policy.model.temporal_mask_max": "0"}
    runs.finish(variant, {"libero_object/seen/success_rate": 0.5}, ok=True, log="ran")
    runs.close([], ok=True)
    assert client.get_run(variant).info.status == "FINISHED"
    assert client.get_run(forgotten).info.status == "FAILED"  # the sweep never finished it
    assert client.get_run(variant).data.metrics == {"libero_object/seen/success_rate": 0.5}


def test_disabled_tracking_does_nothing(tmp_path):
    params = parse_params({"tracking": {"enabled": False}})
    with stage_run("demos", params, params.demos, tmp_path) as run:
        assert not run.active
        run.log_metrics({"x": 1})
    assert not list(tmp_path.iterdir())


def test_flatten():
    assert flatten({"a": {"b": 1, "c": {"d": 2}}, "e": 3}) == {"a.b": 1, "a.c.d": 2, "e": 3}


def test_metric_names_are_made_valid_for_mlflow():
    from vivla.tracking import metric_name

    assert metric_name("pairs.Panda->UR5e (x)") == "pairs.Panda-_UR5e _x_"
    assert metric_name("tasks.libero_goal/3:ok") == "tasks.libero_goal/3:ok"


def test_a_second_project_logs_to_its_own_store(tmp_path, monkeypatch):
    """mlflow.set_tracking_uri() exports MLFLOW_TRACKING_URI; the next project must not inherit it."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    p = parse_params({"tracking": {"tracking_uri": "sqlite:///mlruns.db"}})
    for name in ("a", "b"):
        root = tmp_path / name
        root.mkdir()
        (root / "x.md").write_text(name)
        with stage_run("pairs", p, p.pairs, root) as run:
            run.log_artifact(root / "x.md")
    for name in ("a", "b"):
        found = list((tmp_path / name / "mlartifacts").rglob("x.md"))
        assert [f.read_text() for f in found] == [name]


def test_a_stage_run_keeps_its_log_lines_as_an_artifact_even_when_it_fails(tmp_path, params,
                                                                          monkeypatch):
    import logging

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("RANK", "0")
    (tmp_path / "runs").mkdir()
    with pytest.raises(RuntimeError, match="simulator gone"), \
            stage_run("demos", params, params.demos, tmp_path):
        logging.getLogger("vivla.data.sources.scripted_demos").info("task 3: 2/3 attempts")
        run_id = mlflow.active_run().info.run_id
        raise RuntimeError("simulator gone")
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/runs/mlruns.db")
    assert client.get_run(run_id).info.status == "FAILED"
    log = (tmp_path / "art" / run_id / "artifacts" / "logs" / "demos.log").read_text()
    line = log.splitlines()[0]
    # timestamped, with level, rank and logger
    assert line.endswith(" INFO [rank 0] vivla.data.sources.scripted_demos: task 3: 2/3 attempts")
    assert line[:4].isdigit()
    assert not [h for h in logging.getLogger().handlers  # the stage's handler is gone
                if getattr(h, "baseFilename", "").endswith("demos.log")]
