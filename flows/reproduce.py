"""Prefect flow: the DVC pipeline's stages as Prefect tasks, in the DAG's order.

The DAG is read from DVC (``dvc.yaml`` through DVC's own graph), never
re-declared here. Each task runs ``dvc repro --single-item <stage>``, so DVC
still decides what is up to date and caches outputs; Prefect adds retries,
logs, the run history and schedules (``flows/deployments.py``).

    python flows/reproduce.py                # whole pipeline
    python flows/reproduce.py demos          # one stage and what it needs

No Prefect server has to be started by hand: without ``PREFECT_API_URL``
Prefect runs against a temporary local server.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_HOME", str(Path(__file__).resolve().parents[1] / ".prefect"))

from prefect import flow, get_run_logger, task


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


@task(retries=1, retry_delay_seconds=5, task_run_name="dvc-repro-{stage}")
def run_dvc_stage(stage: str, repo_dir: str, force: bool = False) -> str:
    logger = get_run_logger()
    cmd = ["dvc", "repro", "--single-item", stage] + (["--force"] if force else [])
    logger.info("%s (in %s)", " ".join(cmd), repo_dir)
    proc = subprocess.Popen(cmd, cwd=repo_dir, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        logger.info(line.rstrip())
    if proc.wait() != 0:
        raise RuntimeError(f"stage {stage!r} failed: {' '.join(cmd)} exited {proc.returncode}")
    return stage


@flow(name="vivla-reproduce", log_prints=True)
def reproduce(targets: list[str] | None = None, repo_dir: str = ".", force: bool = False) -> list[str]:
    """Run the DVC stages (all, or ``targets`` and their upstream) as Prefect tasks."""
    repo_dir = str(Path(repo_dir).resolve())
    graph = dvc_stage_graph(repo_dir)
    order = stage_order(graph, targets)
    futures = {}
    for name in order:
        upstream = [futures[d] for d in graph[name] if d in futures]
        futures[name] = run_dvc_stage.submit(name, repo_dir, force, wait_for=upstream)
    return [futures[name].result() for name in order]


if __name__ == "__main__":
    reproduce(sys.argv[1:] or None)
