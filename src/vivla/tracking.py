"""MLflow and the logs, in one place: where runs go, how they are named and tagged,
and how a stage's log lines look and reach its run (``logs/<stage>.log``).

Default: a sqlite backend and an artifact folder inside the project
(``params.tracking``); ``MLFLOW_TRACKING_URI`` in the environment wins. Runs
are named ``<stage>-<params hash>`` and tagged with the stage, the hash of the
stage's params, the scale and the git commit, so the MLflow UI can group and
compare them (ablations are runs of one stage with different hashes).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import subprocess
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from vivla.config import Params, TrackingParams, params_hash

# URIs this process handed to mlflow.set_tracking_uri(), which writes MLFLOW_TRACKING_URI
# itself: such a value is ours, not the user's, and must not send a second project's runs
# to the first one's store.
_SET_HERE: set[str] = set()


def resolve_tracking_uri(tracking: TrackingParams, root: Path) -> str:
    env = os.environ.get("MLFLOW_TRACKING_URI")
    uri = env if env and env not in _SET_HERE else tracking.tracking_uri
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri[len(prefix):].startswith("/"):
        uri = prefix + str((root / uri[len(prefix):]).resolve())
    return uri


def artifact_location(tracking: TrackingParams, root: Path) -> str:
    return (root / tracking.artifact_dir).resolve().as_uri()


def use_experiment(tracking: TrackingParams, root: Path) -> str:
    """Point MLflow at the project's store and experiment (created with the project's
    artifact folder if new); returns the tracking URI."""
    import mlflow

    uri = resolve_tracking_uri(tracking, root)
    _SET_HERE.add(uri)
    mlflow.set_tracking_uri(uri)
    if mlflow.get_experiment_by_name(tracking.experiment) is None:
        mlflow.create_experiment(tracking.experiment,
                                 artifact_location=artifact_location(tracking, root))
    mlflow.set_experiment(tracking.experiment)
    return uri


def project_root(root: Path) -> Path:
    """The project a stage belongs to: inside a DVC experiment's temporary copy, the
    workspace it was queued from (DVC sets ``DVC_ROOT``), so its runs and artifacts land in
    the project's MLflow store, not in a folder deleted after the run."""
    return Path(os.environ.get("DVC_ROOT") or root).resolve()


def experiment_tags(mlflow_module: Any) -> dict[str, str]:
    """Inside DVC experiment ``$DVC_EXP_NAME``: its name, and the variant run an ablation
    sweep opened for it (``AblationRuns``) as the parent, so the stage's run nests under it."""
    name = os.environ.get("DVC_EXP_NAME")
    if not name:
        return {}
    tags = {"vivla.experiment": name}
    found = mlflow_module.search_runs(
        filter_string=f"tags.`vivla.experiment` = '{name}' and tags.`vivla.kind` = "
                      "'ablation-variant' and attributes.status = 'RUNNING'",
        order_by=["attributes.start_time DESC"], max_results=1, output_format="list")
    if found:
        variant = found[0]
        tags.update({"mlflow.parentRunId": variant.info.run_id,
                     "vivla.sweep": variant.data.tags.get("vivla.sweep", ""),
                     "vivla.variant": variant.data.tags.get("vivla.variant", "")})
    return tags


def _git_commit(root: Path) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                             capture_output=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(obj: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in obj.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


class StageRun:
    """A handle that logs to an active MLflow run, or does nothing when tracking is off."""

    def __init__(self, mlflow_module: Any | None):
        self._mlflow = mlflow_module

    @property
    def active(self) -> bool:
        return self._mlflow is not None

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        if self._mlflow is None:
            return
        numeric = {metric_name(k): float(v) for k, v in flatten(metrics).items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool)}
        if numeric:
            self._mlflow.log_metrics(numeric, step=step)

    def log_artifact(self, path: str | os.PathLike, artifact_path: str | None = None) -> None:
        if self._mlflow is not None and Path(path).exists():
            self._mlflow.log_artifact(str(path), artifact_path=artifact_path)


def metric_name(key: str) -> str:
    """MLflow accepts only alphanumerics and ``_-. :/`` in names; map anything else to ``_``."""
    return re.sub(r"[^\w\-. :/]", "_", key)


def is_main_process() -> bool:
    """False in the non-zero ranks of an ``accelerate launch`` / torchrun job."""
    return int(os.environ.get("RANK", "0")) == 0


LOG_FORMAT = "%(asctime)s %(levelname)s [rank %(rank)s] %(name)s: %(message)s"


class _RankFilter(logging.Filter):
    """Every record names its process's rank (0 outside multi-process launches)."""

    def filter(self, record: logging.LogRecord) -> bool:
        record.rank = os.environ.get("RANK", "0")
        return True


def log_handler(handler: logging.Handler) -> logging.Handler:
    """``handler`` with the pipeline's format: timestamp, level, rank, logger."""
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    handler.addFilter(_RankFilter())
    return handler


def configure_logging(level: int = logging.INFO) -> None:
    """Timestamped, rank-labelled log lines on stderr, beside tqdm's bars."""
    root = logging.getLogger()
    root.setLevel(level)
    if not any(getattr(h, "_vivla", False) for h in root.handlers):
        handler = log_handler(logging.StreamHandler())
        handler._vivla = True  # type: ignore[attr-defined]
        root.addHandler(handler)


@contextlib.contextmanager
def _stage_log(stage: str, mlflow_module: Any) -> Iterator[None]:
    """Everything logged while the stage runs also goes to ``<stage>.log``, attached to the
    MLflow run (under ``logs/``) when the stage ends, whether it succeeded or not."""
    with tempfile.TemporaryDirectory(prefix="vivla-log-") as tmp:
        path = Path(tmp) / f"{stage}.log"
        handler = log_handler(logging.FileHandler(path, encoding="utf-8"))
        handler.setLevel(logging.INFO)
        root = logging.getLogger()
        level = root.level
        root.addHandler(handler)
        root.setLevel(min(level or logging.INFO, logging.INFO))
        try:
            yield
        finally:
            root.removeHandler(handler)
            root.setLevel(level)
            handler.close()
            mlflow_module.log_artifact(str(path), artifact_path="logs")


@contextlib.contextmanager
def stage_run(stage: str, params: Params, section: BaseModel,
              root: str | os.PathLike = ".") -> Iterator[StageRun]:
    """Open an MLflow run for one execution of ``stage`` with its params logged."""
    if not params.tracking.enabled or not is_main_process():
        yield StageRun(None)  # in a multi-process launch only rank 0 logs
        return
    import mlflow

    root = project_root(Path(root))
    use_experiment(params.tracking, root)
    digest = params_hash(section)
    tags = {**experiment_tags(mlflow), "vivla.stage": stage, "vivla.params_hash": digest,
            "vivla.scale": params.scale, "vivla.git_commit": _git_commit(root)}
    with mlflow.start_run(run_name=f"{stage}-{digest}", tags=tags), _stage_log(stage, mlflow):
        logged = flatten(section.model_dump(mode="json"))
        logged.update({f"sim.{k}": v for k, v in flatten(params.sim.model_dump(mode="json")).items()})
        mlflow.log_params({k: str(v)[:500] for k, v in logged.items()})
        yield StageRun(mlflow)


class AblationRuns:
    """MLflow runs of one ablation sweep: a parent run, a child run per variant (nothing
    when tracking is off). Every run still open when the sweep ends is closed as FAILED."""

    def __init__(self, params: Params, root: Path, sweep: str):
        self.client = None
        self.sweep = sweep
        self.open: set[str] = set()
        if not params.tracking.enabled:
            return
        import mlflow

        use_experiment(params.tracking, root)
        self.client = mlflow.MlflowClient(tracking_uri=resolve_tracking_uri(params.tracking, root))
        self.experiment_id = self.client.get_experiment_by_name(
            params.tracking.experiment).experiment_id
        self.parent = self._start(f"ablation-{sweep}", {"vivla.kind": "ablation-sweep"})

    def _start(self, name: str, tags: dict[str, str]) -> str:
        run_id = self.client.create_run(self.experiment_id, run_name=name,
                                        tags={"vivla.sweep": self.sweep, **tags}).info.run_id
        self.open.add(run_id)
        return run_id

    def variant(self, variant: str, experiment: str, overrides: list[str]) -> str | None:
        """Open the variant's run (stages of its DVC experiment nest under it)."""
        if self.client is None:
            return None
        from mlflow.entities import Param

        run_id = self._start(f"{self.sweep}/{variant}", {
            "mlflow.parentRunId": self.parent, "vivla.variant": variant,
            "vivla.experiment": experiment, "vivla.kind": "ablation-variant"})
        self.client.log_batch(run_id, params=[
            Param(f"override.{o.split('=', 1)[0]}", o.split("=", 1)[1][:500])
            for o in overrides] or [Param("override", "(reference)")])
        return run_id

    def finish(self, run_id: str | None, metrics: dict[str, float], ok: bool,
               log: str | None = None) -> None:
        if self.client is None or run_id is None:
            return
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self.client.log_batch(run_id, metrics=[Metric(metric_name(k), v, now, 0)
                                               for k, v in metrics.items()])
        if log:
            self.client.log_text(run_id, log, "dvc_experiment_log.txt")
        self.client.set_terminated(run_id, "FINISHED" if ok else "FAILED")
        self.open.discard(run_id)

    def close(self, artifacts: list[Path], ok: bool) -> None:
        if self.client is None:
            return
        for path in artifacts:
            self.client.log_artifact(self.parent, str(path))
        for run_id in sorted(self.open - {self.parent}):
            self.client.set_terminated(run_id, "FAILED")  # a variant the sweep never finished
        self.client.set_terminated(self.parent, "FINISHED" if ok else "FAILED")
        self.open.clear()

