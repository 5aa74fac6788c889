"""Prefect flow: the paper's ablations (the ``ablations:`` sweeps of params.yaml) as DVC
experiments, compared in MLflow and in ``reports/ablations/<sweep>/``.

Each variant is one named DVC experiment (``<sweep>-<variant>``) queued with its overrides
(``vivla.experiments``) and run by ``dvc exp run --run-all -j <concurrency>`` in temporary
copies of the workspace. DVC's run-cache restores every stage whose command, dependencies
and params it has already seen: a policy variant reuses the data and the tokenizer, a
tokenizer variant the data, the reference variants of all sweeps are one computation, and
a second run of the flow runs no stage. Each sweep's reference variant runs alone first,
so that the others reuse what it computed instead of computing it side by side.

MLflow (``vivla.tracking.AblationRuns``): a parent run per sweep, a child run per variant
with its overrides as params and its results as metrics, and under the child the runs of
the stages its experiment ran. The compare view of a sweep's children is its table.

    python flows/ablations.py                     # every sweep of params.yaml
    python flows/ablations.py masking decoding    # some of them
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from prefect import flow, get_run_logger, task

from flows.reproduce import dvc_stage_graph, run_logged, stage_order

DEFAULT_TARGETS = ("eval_libero",)
EVAL_METRICS = "eval_libero.json"


@task(task_run_name="dvc-exp-run-all")
def run_queued(repo_dir: str, jobs: int, timeout_s: float | None) -> bool:
    """``dvc exp run --run-all`` of the queued experiments, ``jobs`` at a time; False when
    one failed (each experiment's own state is read afterwards)."""
    try:
        run_logged(["dvc", "exp", "run", "--run-all", "-j", str(jobs)], repo_dir,
                   "the queued experiments", timeout_s)
    except RuntimeError as err:
        get_run_logger().warning("%s", err)
        return False
    return True


def metrics_files_of(repo_dir: Path, targets: list[str]) -> set[str]:
    """The metrics files the targets and the stages upstream of them write: the others in an
    experiment's commit are the baseline's, not the variant's."""
    from vivla.stages import STAGES

    stages = stage_order(dvc_stage_graph(repo_dir), targets)
    return {STAGES[s].metrics_file for s in stages if s in STAGES}


def variant_metrics(metrics_files: dict[str, dict[str, Any]], condition: str, embodiment: str
                    ) -> dict[str, float]:
    """What a variant's MLflow run shows: the headline rates, then every number of its
    metrics files but the per-task and per-failure detail."""
    from vivla.eval.ablation_report import variant_rates
    from vivla.tracking import flatten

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
                out[f"{Path(file).stem}.{key}"] = float(value)
    return out


def run_sweep(sweep: str, variants: dict[str, list[str]], base: dict[str, Any], params,
              root: Path, targets: list[str], concurrency: int, timeout_s: float | None,
              embodiment: str) -> dict[str, dict[str, Any]]:
    """Every variant of one sweep as an experiment; the rows of its table, in file order."""
    from vivla.config import apply_overrides, parse_params
    from vivla.eval.ablation_report import variant_condition, variant_rates, write_sweep_report
    from vivla.experiments import (
        dvc_set_args,
        experiment_log,
        experiment_metrics,
        experiment_name,
        experiments,
        first_difference,
        order_change,
        queue_experiment,
    )
    from vivla.tracking import AblationRuns

    logger = get_run_logger()
    runs = AblationRuns(params, root, sweep)
    rows: dict[str, dict[str, Any]] = {}
    run_ids: dict[str, str | None] = {}
    expected: dict[str, dict[str, Any]] = {}
    wanted_metrics = metrics_files_of(root, targets)

    def fail(variant: str, err: Exception, log: str | None = None) -> None:
        logger.error("variant %s.%s failed: %s", sweep, variant, err)
        rows[variant].update(error=f"{type(err).__name__}: {err}", condition="–", rates={})
        runs.finish(run_ids.get(variant), {}, ok=False, log=log)

    def queue(variant: str) -> bool:
        overrides = variants[variant]
        name = experiment_name(sweep, variant)
        rows[variant] = {"overrides": overrides, "experiment": name}
        run_ids[variant] = runs.variant(variant, name, overrides)
        try:
            expected[variant] = apply_overrides(base, overrides)
            if section := order_change(base, expected[variant]):
                raise ValueError(f"its overrides reorder the keys of {section}, which DVC does "
                                 "not see (it hashes params with sorted keys); use a param")
            args = dvc_set_args(base, expected[variant])
            queue_experiment(root, name, args, targets)
        except Exception as err:
            fail(variant, err)
            return False
        return True

    def collect(variant: str) -> None:
        name = rows[variant]["experiment"]
        try:
            record = experiments(root).get(name)
            if record is None or record["error"]:
                raise RuntimeError(f"experiment {name!r} did not finish"
                                   + (f": {record['error']}" if record else ""))
            want = parse_params(expected[variant], f"variant {sweep}.{variant}").model_dump()
            got = parse_params(record["params"], f"experiment {name}").model_dump()
            if diff := first_difference(got, want):
                raise RuntimeError(f"experiment {name!r} ran with other params than the "
                                   f"variant (at {diff})")
            metrics = experiment_metrics(root, record["rev"], [
                f for f in record["metrics_files"] if Path(f).name in wanted_metrics])
            condition = variant_condition(got["eval"]["conditions"])
            rows[variant].update(rev=record["rev"], condition=condition, rates=variant_rates(
                metrics.get(EVAL_METRICS, {}), condition, embodiment))
            runs.finish(run_ids[variant], variant_metrics(metrics, condition, embodiment),
                        ok=True, log=experiment_log(root, name, lines=400))
        except Exception as err:  # recorded; the other variants go on
            fail(variant, err, log=experiment_log(root, name, lines=400))

    names = list(variants)
    report: dict[str, Path] = {}
    try:
        for batch, jobs in ((names[:1], 1), (names[1:], concurrency)):
            queued = [v for v in batch if queue(v)]
            if queued:
                run_queued(str(root), jobs, timeout_s)
                for variant in queued:
                    collect(variant)
        ordered = {name: rows[name] for name in names}
        report = write_sweep_report(root / "reports/ablations" / sweep, sweep, ordered,
                                    embodiment)
    finally:  # an interrupted sweep leaves no MLflow run RUNNING
        runs.close(list(report.values()),
                   ok=bool(report) and not any("error" in r for r in rows.values()))
    logger.info("sweep %s: %s", sweep, report["table"])
    return ordered


@flow(name="vivla-ablations", log_prints=True)
def ablations(sweeps: list[str] | None = None, repo_dir: str = ".",
              targets: list[str] | None = None, concurrency: int = 1,
              run_timeout_s: float | None = 48 * 3600, expert_embodiment: str = "UR5e"
              ) -> dict[str, dict[str, Any]]:
    """Run ``sweeps`` (default: all) of params.yaml's ``ablations`` through ``targets``
    (default: eval_libero), ``concurrency`` experiments at a time after each sweep's
    reference variant, each batch stopped after ``run_timeout_s``; write
    ``reports/ablations/<sweep>/`` and return the rows by sweep and variant.

    A failed variant is recorded (its MLflow run FAILED with its log, its row in the table)
    and the others go on; the flow fails at the end if any did.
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
                                list(targets or DEFAULT_TARGETS), concurrency, run_timeout_s,
                                expert_embodiment)
               for sweep in chosen}
    failed = [f"{s}.{v}" for s, rows in results.items() for v, r in rows.items() if "error" in r]
    if failed:
        raise RuntimeError(f"variants failed: {', '.join(failed)} (see their rows in "
                           "reports/ablations/<sweep>/table.md and their MLflow runs)")
    return results


if __name__ == "__main__":
    ablations(sys.argv[1:] or None)
