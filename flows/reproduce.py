"""Prefect flow: the DVC pipeline's stages as Prefect tasks, in the DAG's order.

The DAG is read from DVC (``dvc.yaml`` through DVC's own graph), never
re-declared here. Each task runs ``dvc repro --single-item <stage>``, so DVC
still decides what is up to date and caches outputs; Prefect adds retries,
logs, the run history and schedules (``flows/deployments.py``).

    python flows/reproduce.py                # whole pipeline, one stage at a time
    python flows/reproduce.py demos          # one stage and what it needs

Each finished stage publishes its metrics and tables as a Prefect artifact
(``<stage>-report``); its output reaches the Prefect log line by line, a
progress bar as its last state only.

No Prefect server has to be started by hand: without ``PREFECT_API_URL``
Prefect runs against a temporary local server.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_HOME", str(Path(__file__).resolve().parents[1] / ".prefect"))
# Prefect waits 20 s for its temporary server; with a training run on the same two cores it
# took longer (the flow test timed out beside a demos run), so wait up to two minutes.
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.futures import as_completed


def dvc_stage_graph(repo_dir: str | os.PathLike = ".") -> dict[str, list[str]]:
    """Stage name -> names of the stages it depends on, from DVC's own graph."""
    from dvc.repo import Repo

    with Repo(str(repo_dir)) as repo:
        graph = repo.index.graph  # edges point from a stage to the stages it depends on
        # Stages of the top-level dvc.yaml, by name (.dvc data sources have no command).
        stages = [s for s in graph.nodes if getattr(s, "cmd", None)]
        return {s.name: sorted(d.name for d in graph.successors(s) if d in stages)
                for s in stages}


def stage_order(graph: dict[str, list[str]], targets: list[str] | None = None) -> list[str]:
    """Topological order of ``targets`` (default: all) and everything upstream of them."""
    wanted: list[str] = []
    seen: set[str] = set()

    def visit(name: str, path: tuple[str, ...]) -> None:
        if name in path:
            raise ValueError(f"cycle in the DVC graph: {' -> '.join(path + (name,))}")
        if name in seen:
            return
        if name not in graph:
            raise ValueError(f"unknown stage {name!r}; stages: {', '.join(sorted(graph))}")
        for dep in graph[name]:
            visit(dep, path + (name,))
        seen.add(name)
        wanted.append(name)

    for name in targets or sorted(graph):
        visit(name, ())
    return wanted


def log_lines(stream: IO[bytes], chunk: int = 4096) -> Iterator[str]:
    """Lines of a subprocess's output as a terminal would leave them: a carriage return
    (tqdm redrawing its bar) overwrites the line, so only the bar's last state is kept."""
    line, returned = b"", False
    while block := stream.read1(chunk):
        for part in re.split(rb"(\r|\n)", block):
            if part == b"\n":
                yield line.decode(errors="replace").rstrip()
                line, returned = b"", False
            elif part == b"\r":
                returned = True  # what follows (unless a newline) redraws the line
            elif part:
                line, returned = (part, False) if returned else (line + part, False)
    if line:
        yield line.decode(errors="replace").rstrip()


def stage_report(repo_dir: str | os.PathLike, stage: str) -> str:
    """Markdown of what a finished stage reports: its metrics' scalars and its tables."""
    from vivla.config import load_params
    from vivla.stages import STAGES

    root = Path(repo_dir)
    sections = [f"# {stage}"]
    metrics_dir = (load_params(str(root / "params.yaml")).metrics_dir
                   if (root / "params.yaml").exists() else "metrics")
    metrics_file = root / metrics_dir / STAGES[stage].metrics_file if stage in STAGES else None
    if metrics_file is not None and metrics_file.exists():
        metrics = json.loads(metrics_file.read_text())
        rows = [f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |"
                for k, v in sorted(metrics.items()) if isinstance(v, (int, float, str, bool))]
        sections.append("\n".join([f"## {metrics_file.relative_to(root)}", "",
                                    "| metric | value |", "|---|---|", *rows]))
    for table in stage_tables(root, stage):
        sections.append(f"## {table.relative_to(root)}\n\n{table.read_text()}")
    return "\n\n".join(sections)


def stage_tables(repo_dir: str | os.PathLike, stage: str) -> list[Path]:
    """The Markdown outputs DVC knows for a stage (its tables), that exist."""
    from dvc.repo import Repo

    with Repo(str(repo_dir)) as repo:
        outs = [Path(o.fs_path) for s in repo.index.stages if s.name == stage for o in s.outs]
    return [p for p in outs if p.suffix == ".md" and p.is_file()]


def _not_a_timeout(task, task_run, state) -> bool:
    """Retry a failed stage, but not one that ran out of time (it would only run out again)."""
    try:
        state.result()
    except TimeoutError:
        return False
    except Exception:
        return True
    return True


def _stop(proc: subprocess.Popen, grace_s: float = 30.0) -> None:
    """SIGTERM to the stage's process group (its atomic writes clean up), SIGKILL after
    ``grace_s``."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 10.0)):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            continue


def run_logged(cmd: list[str], cwd: str, what: str, timeout_s: float | None = None) -> None:
    """Run ``cmd``, its output to the Prefect log line by line; stopped (with its children)
    after ``timeout_s`` or when the flow run stops. Raises if it failed or timed out."""
    logger = get_run_logger()
    logger.info("%s (in %s)", " ".join(cmd), cwd)
    # Its own session: a timeout stops dvc and every process it started, nothing else.
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    assert proc.stdout is not None
    timed_out = threading.Event()

    def on_timeout() -> None:
        timed_out.set()
        _stop(proc)

    timer = threading.Timer(timeout_s, on_timeout) if timeout_s is not None else None
    if timer is not None:
        timer.start()
    try:
        for line in log_lines(proc.stdout):
            if line:
                logger.info(line)
        code = proc.wait()
    finally:
        if timer is not None:
            timer.cancel()
        _stop(proc)  # an interrupted or cancelled flow leaves nothing running
        proc.stdout.close()
    if timed_out.is_set():
        raise TimeoutError(f"{what} ran past its {timeout_s:g} s timeout and was stopped")
    if code != 0:
        raise RuntimeError(f"{what} failed: {' '.join(cmd)} exited {code}")


@task(retries=1, retry_delay_seconds=5, retry_condition_fn=_not_a_timeout,
      task_run_name="dvc-repro-{stage}")
def run_dvc_stage(stage: str, repo_dir: str, force: bool = False,
                  timeout_s: float | None = None) -> str:
    """``dvc repro --single-item stage``, then its report as a Prefect artifact."""
    logger = get_run_logger()
    cmd = ["dvc", "repro", "--single-item", stage] + (["--force"] if force else [])
    run_logged(cmd, repo_dir, f"stage {stage!r}", timeout_s)
    try:
        create_markdown_artifact(key=f"{stage.replace('_', '-')}-report",
                                 markdown=stage_report(repo_dir, stage),
                                 description=f"metrics and tables of stage {stage}")
    except Exception as err:  # the stage succeeded; a missing report is not its failure
        logger.warning("stage %s: no Prefect artifact (%s: %s)", stage, type(err).__name__, err)
    return stage


@flow(name="vivla-reproduce", log_prints=True)
def reproduce(targets: list[str] | None = None, repo_dir: str = ".", force: bool = False,
              concurrency: int = 1, stage_timeout_s: float | None = 48 * 3600) -> list[str]:
    """Run the DVC stages (all, or ``targets`` and their upstream) as Prefect tasks.

    ``concurrency`` stages run at once (default 1: stages share the cores and DVC's
    repository lock, so independent branches one after the other); a stage still
    running after ``stage_timeout_s`` (a guard against a hung stage, not a budget:
    none = no limit) is stopped and fails the flow, without a retry.
    """
    if concurrency < 1:
        raise ValueError(f"concurrency must be at least 1, got {concurrency}")
    repo_dir = str(Path(repo_dir).resolve())
    graph = dvc_stage_graph(repo_dir)
    order = stage_order(graph, targets)
    done: list[str] = []
    running: dict[Any, str] = {}
    waiting = list(order)
    while waiting or running:
        for name in list(waiting):
            if len(running) >= concurrency:
                break
            if all(d in done for d in graph[name] if d in order):
                waiting.remove(name)
                running[run_dvc_stage.submit(name, repo_dir, force, stage_timeout_s)] = name
        finished = next(as_completed(list(running)))
        finished.result()  # raises the stage's error: the flow stops
        done.append(running.pop(finished))
    return [name for name in order if name in done]


if __name__ == "__main__":
    reproduce(sys.argv[1:] or None)
