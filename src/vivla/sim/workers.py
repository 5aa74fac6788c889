"""Run simulator jobs in worker processes, one MuJoCo environment cache per process.

MuJoCo and its EGL context are not shareable across processes, and one
simulator keeps one core busy, so parallelism is processes. Workers are started
with ``spawn`` (a forked EGL context is unusable) and each keeps the
environments it built, keyed by ``EnvSpec``, across the jobs it receives.
A worker exits when the stage's process dies: an orphan would go on with its
job (a whole task of demos, minutes) beside the resumed stage.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from vivla.cluster import run_jobs_on_ray
from vivla.config import ClusterParams
from vivla.sim.env import EnvSpec, LiberoEnv

J = TypeVar("J")
R = TypeVar("R")

_ENVS: dict[EnvSpec, LiberoEnv] = {}


def cached_env(spec: EnvSpec) -> LiberoEnv:
    """This process's environment for ``spec``, built on first use."""
    env = _ENVS.get(spec)
    if env is None:
        env = _ENVS[spec] = LiberoEnv(spec)
    return env


def close_cached_envs() -> None:
    while _ENVS:
        _, env = _ENVS.popitem()
        env.close()


def exit_with_parent(parent_pid: int) -> None:
    """Worker initializer: this process gets SIGTERM when ``parent_pid`` dies (Linux)."""
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os._exit(1)


def run_jobs(fn: Callable[[J], R], jobs: Iterable[J], workers: int,
             cluster: ClusterParams | None = None) -> Iterator[tuple[J, R]]:
    """Yield ``(job, fn(job))`` as jobs finish; ``workers == 1`` runs in this process, and
    ``cluster.backend == "ray"`` on Ray (``vivla.cluster``).

    An exception in a job propagates (after the other running jobs are
    cancelled), so a failing stage stops instead of silently losing work.
    """
    if cluster is not None and cluster.backend == "ray":
        yield from run_jobs_on_ray(fn, jobs, workers, cluster)
        return
    jobs = list(jobs)
    if workers <= 1:
        try:
            for job in jobs:
                yield job, fn(job)
        finally:
            close_cached_envs()
        return
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, max(len(jobs), 1)), mp_context=ctx,
                             initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
        pending: dict[Any, J] = {pool.submit(fn, job): job for job in jobs}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    job = pending.pop(fut)
                    yield job, fut.result()
        finally:
            for fut in pending:
                fut.cancel()
