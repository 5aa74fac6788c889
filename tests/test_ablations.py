"""flows/ablations.py: variants as DVC experiments that reuse DVC's run-cache, MLflow parent
and child runs, the sweep's table; on a toy project whose stages record each time they run."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

from flows.ablations import ablations  # noqa: E402
from vivla.config import apply_overrides  # noqa: E402

BIN = Path(sys.executable).parent

STAGE = '''
import json, sys, yaml
from pathlib import Path
p = yaml.safe_load(open("params.yaml"))
model = p.get("policy", {}).get("model", {})
with open(sys.argv[2], "a") as log:
    log.write(sys.argv[1] + " " + json.dumps(model, sort_keys=True) + " "
              + json.dumps(p.get("eval", {}), sort_keys=True) + "\\n")
if sys.argv[1] == "train":
    Path("models").mkdir(exist_ok=True)
    Path("models/toy.json").write_text(json.dumps(model))
else:
    model = json.loads(Path("models/toy.json").read_text())
    cond = p.get("eval", {}).get("conditions", ["full"])
    ok = 3 if model.get("decoding", "parallel") == "parallel" else 1
    ok -= cond == ["no_video"]
    rate = {"success_rate": ok / 4, "successes": ok, "trials": 4, "wilson95": [0.1, 0.9]}
    Path("metrics").mkdir(exist_ok=True)
    Path("metrics/eval_libero.json").write_text(json.dumps(
        {"results": {"libero_object": {"seen": {cond[0]: {
            "none" if cond == ["no_video"] else "UR5e": rate}}}},
         "success_rate": ok / 4, "tasks": {"libero_object/0": {"runs": {}}}}))
'''

PARAMS = {
    "policy": {"model": {"decoding": "parallel"}},
    "eval": {"conditions": ["full"]},
    "tracking": {"tracking_uri": "sqlite:///mlruns.db", "experiment": "toy"},
    "ablations": {
        "decoding": {"parallel": [], "autoregressive": ["policy.model.decoding=autoregressive"]},
        "language_video": {"full": ["eval.conditions=[full]"],
                           "no_video": ["eval.conditions=[no_video]"],
                           "no_language": ["eval.conditions=[no_language]"]},
    },
}


@pytest.fixture
def toy_repo(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    log = tmp_path / "stage_runs.log"  # outside the repo: the experiments' copies append here
    (repo / "stage.py").write_text(STAGE)
    py = sys.executable
    (repo / "dvc.yaml").write_text(yaml.safe_dump({"stages": {
        "train": {"cmd": f"{py} stage.py train {log}", "deps": ["stage.py"],
                  "params": ["policy.model"], "outs": ["models/toy.json"]},
        "eval_libero": {"cmd": f"{py} stage.py eval {log}", "deps": ["stage.py", "models/toy.json"],
                        "params": ["eval"],
                        "metrics": [{"metrics/eval_libero.json": {"cache": False}}]}}}))
    (repo / "params.yaml").write_text("# the toy's params\n" + yaml.safe_dump(PARAMS, sort_keys=False))
    (repo / ".gitignore").write_text("mlruns.db\nmlartifacts/\nreports/\n")
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    for cmd in (["git", "init", "-q"], ["dvc", "init", "-q"], ["git", "add", "-A"],
                ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "toy"]):
        subprocess.run(cmd, cwd=repo, check=True, env=env)
    return repo, log


def runs_of(log: Path) -> list[str]:
    return log.read_text().splitlines() if log.exists() else []


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_server")
def test_a_sweep_runs_as_experiments_reuses_the_run_cache_and_fills_mlflow(toy_repo, monkeypatch):
    import mlflow

    repo, log = toy_repo
    monkeypatch.setenv("PATH", f"{BIN}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    params_before = (repo / "params.yaml").read_bytes()
    results = ablations(repo_dir=str(repo), concurrency=2)  # no_video beside no_language

    # every stage ran once per distinct configuration: the reference variants share one
    ran = runs_of(log)
    assert sum(r.startswith("train") for r in ran) == 2          # parallel, autoregressive
    assert sum(r.startswith("eval") for r in ran) == 4           # + no_video's, no_language's
    rates = {(s, v): r["rates"]["libero_object"]["seen"]["success_rate"]
             for s, vs in results.items() for v, r in vs.items()}
    assert rates == {("decoding", "parallel"): 0.75, ("decoding", "autoregressive"): 0.25,
                     ("language_video", "full"): 0.75, ("language_video", "no_video"): 0.5,
                     ("language_video", "no_language"): 0.75}
    assert results["language_video"]["no_video"]["condition"] == "no_video"
    assert (repo / "params.yaml").read_bytes() == params_before  # the workspace is untouched

    table = (repo / "reports/ablations/decoding/table.md").read_text()
    assert "| autoregressive | `policy.model.decoding=autoregressive` | 0.25 (1/4)" in table
    assert "| 0.96 | 0.67 |" in table  # the paper's Object seen / unseen, auto-regressive
    assert (repo / "reports/ablations/decoding/success.png").stat().st_size > 0
    assert "0.44" in (repo / "reports/ablations/language_video/table.md").read_text()

    # the MLflow API finds each sweep's table: a parent run, a child per variant
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{repo}/mlruns.db")
    exp = client.get_experiment_by_name("toy")
    parent = client.search_runs([exp.experiment_id],
                                "tags.`vivla.sweep` = 'decoding' and "
                                "tags.`vivla.kind` = 'ablation-sweep'")[0]
    children = client.search_runs([exp.experiment_id],
                                  f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'")
    table = {c.data.tags["vivla.variant"]: c.data.metrics["libero_object/seen/success_rate"]
             for c in children}
    assert table == {"parallel": 0.75, "autoregressive": 0.25}
    auto = next(c for c in children if c.data.tags["vivla.variant"] == "autoregressive")
    assert auto.data.params == {"override.policy.model.decoding": "autoregressive"}
    assert {a.path for a in client.list_artifacts(parent.info.run_id)} >= {"table.md",
                                                                          "success.png"}

    # a second run recomputes nothing and finds the same numbers
    again = ablations(repo_dir=str(repo))
    assert runs_of(log) == ran
    assert {(s, v): r["rates"] for s, vs in again.items() for v, r in vs.items()} == {
        (s, v): r["rates"] for s, vs in results.items() for v, r in vs.items()}
    names = subprocess.run(["dvc", "exp", "list", "--name-only"], cwd=repo, check=True,
                           capture_output=True, text=True).stdout.split()
    assert sorted(names) == ["decoding-autoregressive", "decoding-parallel",
                             "language_video-full", "language_video-no_language",
                             "language_video-no_video"]
    assert json.loads((repo / "reports/ablations/decoding/results.json").read_text())[
        "expert_embodiment"] == "UR5e"


@pytest.mark.slow
@pytest.mark.usefixtures("prefect_server")
def test_a_failing_variant_is_recorded_and_the_others_still_run(toy_repo, monkeypatch):
    repo, log = toy_repo
    monkeypatch.setenv("PATH", f"{BIN}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    (repo / "stage.py").write_text(STAGE.replace(
        'if sys.argv[1] == "train":',
        'if sys.argv[1] == "train" and model.get("temporal_mask_max") == 0:\n'
        '    sys.exit("no masking here")\nif sys.argv[1] == "train":'))
    params["ablations"]["decoding"]["broken"] = ["policy.model.temporal_mask_max=0"]
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    with pytest.raises(Exception, match="variants failed: decoding.broken"):
        ablations(["decoding"], repo_dir=str(repo))
    table = (repo / "reports/ablations/decoding/table.md").read_text()
    assert "**failed**" in table and "| autoregressive |" in table


SLICE = [  # one seen task, a Panda agent episode and a UR5e expert one, a few training steps
    "demos.tasks=[0]", "demos.max_attempts_per_task=2",
    "demos.robots=[{robot: Panda, role: agent, episodes_per_task: 1},"
    " {robot: UR5e, role: expert, episodes_per_task: 1, first_init_state: 1}]",
    "lat.steps=4", "lat.vq_warmup_steps=1", "lat.vq_ramp_steps=1", "lat.a3c_start_step=2",
    "lat.a3c_ramp_steps=1", "lat.eval_pairs=8", "lat.log_every=1",
    "policy.pretrain.steps=2", "policy.pretrain.warmup_steps=1", "policy.pretrain.log_every=1",
    "policy.posttrain.steps=2", "policy.posttrain.warmup_steps=1", "policy.posttrain.log_every=1",
    "eval.tasks={libero_object: [0]}", "eval.trials_per_task=1", "eval.max_steps=4",
    "eval.videos_per_task=0", "eval.workers=1", "eval.expert_embodiments=[UR5e]",
    "human2robot.augmentations={}",
]


@pytest.mark.sim
@pytest.mark.timeout(3600)  # 13 variants, about 11 distinct configurations, then a second run
@pytest.mark.usefixtures("prefect_server")
def test_every_sweep_of_the_project_runs_end_to_end_on_a_slice(tmp_path, monkeypatch):
    """The project's own dvc.yaml and sweeps, at a slice of the tiny scale: every variant
    gets its row, and a second run of the flow runs no stage."""
    import mlflow

    from vivla.config import parse_params

    repo = tmp_path / "project"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT,
                           check=True, capture_output=True, text=True).stdout.split("\n")
    for name in filter(None, files):
        if (ROOT / name).is_file():
            (repo / name).parent.mkdir(parents=True, exist_ok=True)
            (repo / name).write_bytes((ROOT / name).read_bytes())
    params = apply_overrides(yaml.safe_load((ROOT / "params.yaml").read_text()), SLICE)
    parse_params(params, "slice")
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for cmd in (["git", "init", "-q"], ["git", "add", "-A"],
                ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "slice"]):
        subprocess.run(cmd, cwd=repo, check=True)
    monkeypatch.setenv("PATH", f"{BIN}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)

    results = ablations(repo_dir=str(repo))
    assert set(results) == set(params["ablations"])
    for sweep, rows in results.items():
        assert list(rows) == list(params["ablations"][sweep])
        for variant, row in rows.items():
            assert "error" not in row, (sweep, variant, row.get("error"))
            assert row["rates"]["libero_object"]["seen"]["trials"] == 1, (sweep, variant)
        assert (repo / f"reports/ablations/{sweep}/table.md").exists()

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{repo}/mlruns.db")
    exp = client.get_experiment_by_name(params["tracking"]["experiment"])

    def stage_runs():
        return {r.info.run_id for r in client.search_runs(
            [exp.experiment_id], "tags.`vivla.stage` != ''", max_results=1000)}

    first = stage_runs()
    # the stage runs nest under their variant's run; choosing the Genie tokenizer as the
    # labeller relabels and retrains the policy, and retrains no tokenizer
    genie = client.search_runs([exp.experiment_id], "tags.`vivla.variant` = 'genie' and "
                               "tags.`vivla.kind` = 'ablation-variant'")[0]
    nested = client.search_runs([exp.experiment_id],
                                f"tags.`mlflow.parentRunId` = '{genie.info.run_id}'")
    assert {r.data.tags["vivla.stage"] for r in nested} == {
        "lat_label", "pretrain", "posttrain", "eval_libero"}
    ablations(repo_dir=str(repo))
    assert stage_runs() == first  # every stage of every variant came from the run-cache
