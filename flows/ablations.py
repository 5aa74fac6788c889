"""Prefect flow: the paper's ablations (the ``ablations:`` sweeps of params.yaml) as DVC
experiments, compared in MLflow and in ``reports/ablations/<sweep>/``.

Each variant is one DVC experiment, ``dvc exp run --temp -n <sweep>-<variant> -S ...``: it
runs in a temporary copy of the workspace (the workspace's params.yaml is never edited, and
variants can run side by side), and DVC's run-cache restores every stage whose command,
dependencies and params it has already seen. A policy variant therefore reuses the data
and the tokenizer, a tokenizer variant reuses the data, the reference variants of all
sweeps are one computation, and a second run of the flow recomputes nothing.

MLflow: one parent run per sweep (tag ``vivla.sweep``), one child run per variant (tags
``vivla.sweep``, ``vivla.variant``, ``vivla.experiment``; its overrides as params, its
metrics and the paper's numbers as metrics), and under the child the runs of the stages
its experiment ran. The compare view of a sweep's children is its ablation table.

    python flows/ablations.py                     # every sweep of params.yaml
    python flows/ablations.py masking decoding    # some of them
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from prefect import flow, get_run_logger, task
from prefect.futures import as_completed

from flows.reproduce import run_logged

DEFAULT_TARGETS = ("eval_libero",)
EVAL_METRICS = "eval_libero.json"
_KEY = re.compile(r"^[A-Za-z_][\w\-]*$")


def hydra_value(value: Any) -> str:
    """``value`` in the override grammar of ``dvc exp run -S`` (Hydra's): strings quoted,
    so that ``none`` or ``1e-4`` stay strings."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"
    if isinstance(value, list):
        return "[" + ", ".join(hydra_value(v) for v in value) + "]"
    if isinstance(value, dict):
        bad = [k for k in value if not _KEY.match(str(k))]
        if bad:
            raise ValueError(f"key {bad[0]!r} cannot be passed to dvc exp run -S")
        return "{" + ", ".join(f"{k}: {hydra_value(v)}" for k, v in value.items()) + "}"
    raise ValueError(f"{value!r} ({type(value).__name__}) cannot be passed to dvc exp run -S")


def dvc_set_args(base: dict[str, Any], variant: dict[str, Any], prefix: str = "") -> list[str]:
    """``-S`` overrides that turn params ``base`` into ``variant``. Hydra merges a dict into
    a dict, so the diff goes down to the changed leaves: ``key=v`` for a changed value,
    ``+key=v`` for a new key, ``~key`` for a removed one."""
    args: list[str] = []
    for key in base.keys() - variant.keys():
        args.append(f"~{prefix}{key}")
    for key, new in variant.items():
        name = f"{prefix}{key}"
        if key not in base:
            args.append(f"+{name}={hydra_value(new)}")
        elif isinstance(new, dict) and isinstance(base[key], dict):
            args += dvc_set_args(base[key], new, name + ".")
        elif new != base[key]:
            if isinstance(new, dict) or isinstance(base[key], dict):
                args += [f"~{name}", f"+{name}={hydra_value(new)}"]  # a value became a section
            else:
                args.append(f"{name}={hydra_value(new)}")
    return args


def first_difference(got: Any, want: Any, path: str = "") -> str | None:
    """The first key path where two params trees differ, with both values, or None."""
    if isinstance(got, dict) and isinstance(want, dict):
        for key in sorted(got.keys() | want.keys(), key=str):
            if key not in got or key not in want:
                return f"{path}{key}: {'missing' if key not in got else got[key]!r} vs " \
                       f"{'missing' if key not in want else want[key]!r}"
            if diff := first_difference(got[key], want[key], f"{path}{key}."):
                return diff
        return None
    return None if got == want else f"{path.rstrip('.')}: {got!r} vs {want!r}"


def experiment_name(sweep: str, variant: str) -> str:
    return f"{sweep}-{variant}".replace("_", "-")


def dvc_experiments(repo_dir: str) -> dict[str, dict[str, Any]]:
    """The experiments of the workspace's baseline by name: rev, params, metrics files.

    The metrics files are read from the experiment's commit: ``dvc exp show`` keeps only
    their numbers, and the table needs the Wilson intervals too."""
    out = subprocess.run(["dvc", "exp", "show", "--json"], cwd=repo_dir, check=True,
                         capture_output=True, text=True).stdout
    found: dict[str, dict[str, Any]] = {}
    for row in json.loads(out):
        for exp in row.get("experiments") or []:
            for rev in exp.get("revs") or []:
                data = rev.get("data") or {}
                found[rev["name"]] = {
                    "rev": rev["rev"], "error": rev.get("error"),
                    "params": (data.get("params") or {}).get("params.yaml", {}).get("data", {}),
                    "metrics_files": list(data.get("metrics") or {})}
    return found


def experiment_metrics(repo_dir: str, rev: str, files: list[str]) -> dict[str, dict[str, Any]]:
    """File name -> content of each metrics file as the experiment's commit holds it."""
    out = {}
    for path in files:
        text = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=repo_dir, check=True,
                              capture_output=True, text=True).stdout
        out[Path(path).name] = json.loads(text)
    return out


@task(task_run_name="dvc-exp-{name}")
def run_experiment(name: str, set_args: list[str], repo_dir: str, targets: list[str],
                   timeout_s: float | None, env: dict[str, str]) -> str:
    """``dvc exp run --temp`` of one variant (an earlier experiment of that name is removed
    first: the run-cache, not the old experiment, keeps what it computed)."""
    listed = subprocess.run(["dvc", "exp", "list", "--name-only"], cwd=repo_dir, check=True,
                            capture_output=True, text=True).stdout.split()
    if name in listed:
        subprocess.run(["dvc", "exp", "remove", name], cwd=repo_dir, check=True,
                       capture_output=True)
    cmd = ["dvc", "exp", "run", "--temp", "-n", name]
    for arg in set_args:
        cmd += ["-S", arg]
    run_logged(cmd + list(targets), repo_dir, f"experiment {name!r}", timeout_s, env)
    return name


def variant_metrics(metrics_files: dict[str, dict[str, Any]], condition: str, embodiment: str
                    ) -> dict[str, float]:
    """What a variant's MLflow run shows: its headline rates first, then every number of
    its metrics files (without the per-task and per-failure detail)."""
    from vivla.eval.ablation_report import variant_rates
    from vivla.tracking import flatten, metric_name

    out: dict[str, float] = {}
    for suite, splits in variant_rates(metrics_files.get(EVAL_METRICS, {}), condition,
                                       embodiment).items():
        for split, rate in splits.items():
            if rate and rate.get("trials"):
                out[f"{suite}/{split}/success_rate"] = rate["success_rate"]
                out[f"{suite}/{split}/trials"] = rate["trials"]
    for file, data in metrics_files.items():
        body = {k: v for k, v in data.items() if k not in ("tasks", "failures")}
        for key, value in flatten(body).items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out[metric_name(f"{Path(file).stem}.{key}")] = float(value)
    return out


class SweepTracker:
    """The parent run of a sweep and its variants' child runs (nothing when tracking is off)."""

    def __init__(self, params, root: Path, sweep: str):
        self.client = self.parent = None
        if not params.tracking.enabled:
            return
        import mlflow

        from vivla.tracking import use_experiment

        self.uri = use_experiment(params.tracking, root)
        self.client = mlflow.MlflowClient(tracking_uri=self.uri)
        self.experiment_id = self.client.get_experiment_by_name(
            params.tracking.experiment).experiment_id
        self.sweep = sweep
        self.parent = self.client.create_run(
            self.experiment_id, run_name=f"ablation-{sweep}",
            tags={"vivla.sweep": sweep, "vivla.kind": "ablation-sweep"}).info.run_id

    def child(self, variant: str, experiment: str, overrides: list[str]) -> str | None:
        if self.client is None:
            return None
        run = self.client.create_run(
            self.experiment_id, run_name=f"{self.sweep}/{variant}",
            tags={"mlflow.parentRunId": self.parent, "vivla.sweep": self.sweep,
                  "vivla.variant": variant, "vivla.experiment": experiment,
                  "vivla.kind": "ablation-variant"})
        from mlflow.entities import Param

        self.client.log_batch(run.info.run_id, params=[
            Param(f"override.{o.split('=', 1)[0]}", o.split("=", 1)[1][:500])
            for o in overrides] or [Param("override", "(reference)")])
        return run.info.run_id

    def finish(self, run_id: str | None, metrics: dict[str, float], ok: bool) -> None:
        if self.client is None or run_id is None:
            return
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self.client.log_batch(run_id, metrics=[Metric(k, v, now, 0) for k, v in metrics.items()])
        self.client.set_terminated(run_id, "FINISHED" if ok else "FAILED")

    def close(self, report: dict[str, Path], ok: bool) -> None:
        if self.client is None:
            return
        for path in report.values():
            self.client.log_artifact(self.parent, str(path))
        self.client.set_terminated(self.parent, "FINISHED" if ok else "FAILED")


def stage_env(tracker: SweepTracker, run_id: str | None, sweep: str, variant: str
              ) -> dict[str, str]:
    """The experiment's environment: its stages log to the workspace's MLflow store (not to
    the temporary copy's), nested under the variant's run."""
    from vivla.tracking import PARENT_RUN_ENV, RUN_TAGS_ENV

    env = dict(os.environ)
    if tracker.client is not None:
        env["MLFLOW_TRACKING_URI"] = tracker.uri
        env[PARENT_RUN_ENV] = run_id or ""
        env[RUN_TAGS_ENV] = json.dumps({"vivla.sweep": sweep, "vivla.variant": variant})
    return env


def run_sweep(sweep: str, variants: dict[str, list[str]], base: dict[str, Any], params,
              root: Path, targets: list[str], concurrency: int, timeout_s: float | None,
              embodiment: str) -> dict[str, dict[str, Any]]:
    """Every variant of one sweep as an experiment, the reference first and alone (the
    others reuse what it computes); returns the rows of its table, in the file's order."""
    from vivla.config import apply_overrides
    from vivla.eval.ablation_report import variant_condition, variant_rates, write_sweep_report

    logger = get_run_logger()
    tracker = SweepTracker(params, root, sweep)
    rows: dict[str, dict[str, Any]] = {}
    runs: dict[str, str | None] = {}
    expected: dict[str, dict[str, Any]] = {}

    def submit(variant: str):
        overrides = variants[variant]
        expected[variant] = apply_overrides(base, overrides)
        name = experiment_name(sweep, variant)
        runs[variant] = tracker.child(variant, name, overrides)
        rows[variant] = {"overrides": overrides, "experiment": name}
        return run_experiment.submit(name, dvc_set_args(base, expected[variant]), str(root),
                                     targets, timeout_s,
                                     stage_env(tracker, runs[variant], sweep, variant))

    def collect(variant: str, future) -> None:
        row = rows[variant]
        try:
            future.result()
            record = dvc_experiments(str(root))[row["experiment"]]
            if diff := first_difference(record["params"], expected[variant]):
                raise RuntimeError(f"experiment {row['experiment']!r} ran with other params "
                                   f"than variant {sweep}.{variant} (at {diff})")
            metrics = experiment_metrics(str(root), record["rev"], record["metrics_files"])
            condition = variant_condition(
                record["params"].get("eval", {}).get("conditions") or params.eval.conditions)
            row.update(rev=record["rev"], condition=condition, rates=variant_rates(
                metrics.get(EVAL_METRICS, {}), condition, embodiment))
            tracker.finish(runs[variant], variant_metrics(metrics, condition, embodiment),
                           ok=True)
        except Exception as err:  # recorded; the other variants go on
            logger.error("variant %s.%s failed: %s: %s", sweep, variant, type(err).__name__, err)
            row.update(error=f"{type(err).__name__}: {err}", condition="–", rates={})
            tracker.finish(runs[variant], {}, ok=False)

    names = list(variants)
    collect(names[0], submit(names[0]))
    running: dict[Any, str] = {}
    waiting = names[1:]
    while waiting or running:
        while waiting and len(running) < concurrency:
            variant = waiting.pop(0)
            running[submit(variant)] = variant
        finished = next(as_completed(list(running)))
        collect(running.pop(finished), finished)
    ordered = {name: rows[name] for name in names}
    report = write_sweep_report(root / "reports/ablations" / sweep, sweep, ordered, embodiment)
    tracker.close(report, ok=not any("error" in r for r in ordered.values()))
    logger.info("sweep %s: %s", sweep, report["table"])
    return ordered


@flow(name="vivla-ablations", log_prints=True)
def ablations(sweeps: list[str] | None = None, repo_dir: str = ".",
              targets: list[str] | None = None, concurrency: int = 1,
              variant_timeout_s: float | None = 48 * 3600, expert_embodiment: str = "UR5e"
              ) -> dict[str, dict[str, Any]]:
    """Run ``sweeps`` (default: all) of params.yaml's ``ablations`` through ``targets``
    (default: eval_libero), ``concurrency`` experiments at once after each sweep's reference
    variant; write ``reports/ablations/<sweep>/`` and return the rows by sweep and variant.

    A failed variant is recorded (its MLflow run FAILED, its row in the table) and the others
    go on; the flow fails at the end if any did.
    """
    from vivla.config import load_params, read_yaml_mapping

    if concurrency < 1:
        raise ValueError(f"concurrency must be at least 1, got {concurrency}")
    root = Path(repo_dir).resolve()
    params_file = root / "params.yaml"
    params = load_params(params_file)
    chosen = sweeps or list(params.ablations)
    unknown = [s for s in chosen if s not in params.ablations]
    if unknown:
        raise ValueError(f"{params_file}: no sweep {unknown[0]!r} under ablations "
                         f"(sweeps: {', '.join(params.ablations) or 'none'})")
    base = read_yaml_mapping(params_file)
    results = {sweep: run_sweep(sweep, params.ablations[sweep], base, params, root,
                                list(targets or DEFAULT_TARGETS), concurrency,
                                variant_timeout_s, expert_embodiment)
               for sweep in chosen}
    failed = [f"{s}.{v}" for s, rows in results.items() for v, r in rows.items() if "error" in r]
    if failed:
        raise RuntimeError(f"variants failed: {', '.join(failed)} (see their rows in "
                           "reports/ablations/<sweep>/table.md and their MLflow runs)")
    return results


if __name__ == "__main__":
    ablations(sys.argv[1:] or None)
