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
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_HOME", str(Path(__file__).resolve().parents[1] / ".prefect"))

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact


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
    from vivla.stages import STAGES

    root = Path(repo_dir)
    sections = [f"# {stage}"]
    metrics_file = root / "metrics" / STAGES[stage].metrics_file if stage in STAGES else None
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


@task(retries=1, retry_delay_seconds=5, task_run_name="dvc-repro-{stage}")
def run_dvc_stage(stage: str, repo_dir: str, force: bool = False,
                  timeout_s: float | None = None) -> str:
    """``dvc repro --single-item stage``; killed (with its children) after ``timeout_s``."""
    logger = get_run_logger()
    cmd = ["dvc", "repro", "--single-item", stage] + (["--force"] if force else [])
    logger.info("%s (in %s)", " ".join(cmd), repo_dir)
    proc = subprocess.Popen(cmd, cwd=repo_dir, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)
    assert proc.stdout is not None
    timer = None
    if timeout_s is not None:
        timer = threading.Timer(timeout_s, os.killpg, (proc.pid, signal.SIGKILL))
        timer.start()
    try:
        for line in log_lines(proc.stdout):
            if line:
                logger.info(line)
        code = proc.wait()
    finally:
        if timer is not None:
            timer.cancel()
    if timer is not None and timer.finished.is_set() and code == -signal.SIGKILL:
        raise TimeoutError(f"stage {stage!r} ran past its {timeout_s:g} s timeout and was killed")
    if code != 0:
        raise RuntimeError(f"stage {stage!r} failed: {' '.join(cmd)} exited {code}")
    create_markdown_artifact(key=f"{stage.replace('_', '-')}-report",
                             markdown=stage_report(repo_dir, stage),
                             description=f"metrics and tables of stage {stage}")
    return stage


@flow(name="vivla-reproduce", log_prints=True)
def reproduce(targets: list[str] | None = None, repo_dir: str = ".", force: bool = False,
              concurrency: int = 1, stage_timeout_s: float | None = 12 * 3600) -> list[str]:
    """Run the DVC stages (all, or ``targets`` and their upstream) as Prefect tasks.

    ``concurrency`` stages run at once (default 1: stages share the cores and DVC's
    repository lock, so independent branches one after the other); a stage still
    running after ``stage_timeout_s`` is killed and fails the flow.
    """
    if concurrency < 1:
        raise ValueError(f"concurrency must be at least 1, got {concurrency}")
    repo_dir = str(Path(repo_dir).resolve())
    graph = dvc_stage_graph(repo_dir)
    order = stage_order(graph, targets)
    done: list[str] = []
    running: dict[str, Any] = {}
    waiting = list(order)
    while waiting or running:
        for name in list(waiting):
            if len(running) >= concurrency:
                break
            if all(d in done for d in graph[name] if d in order):
                waiting.remove(name)
                running[name] = run_dvc_stage.submit(name, repo_dir, force, stage_timeout_s)
        finished = [n for n, f in running.items() if f.state.is_final()]
        if not finished:
            time.sleep(0.2)
        for name in finished:
            running.pop(name).result()  # raises the stage's error: the flow stops
            done.append(name)
    return [name for name in order if name in done]


if __name__ == "__main__":
    reproduce(sys.argv[1:] or None)
