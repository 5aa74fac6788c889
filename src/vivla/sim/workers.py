"""Run simulator jobs in worker processes, one MuJoCo environment cache per process.

MuJoCo and its EGL context are not shareable across processes, and one
simulator keeps one core busy, so parallelism is processes. Workers are started
with ``spawn`` (a forked EGL context is unusable) and each keeps the
environments it built, keyed by ``EnvSpec``, across the jobs it receives.
A worker exits when the stage's process dies: an orphan would go on with its
job (a whole task of demos, minutes) beside the resumed stage. A worker that dies
(a segfault, the OOM killer) takes its pool down; the jobs it was running rerun
in a new pool (``cluster.lost_worker_retries``), as they do on Ray.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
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


class LostWorkerError(RuntimeError):
    """A job's worker died more often than ``cluster.lost_worker_retries`` allows."""


class JobTimeout(Exception):
    """A step of a job ran past its time limit (``time_limit``)."""


def require_main_thread(what: str) -> None:
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError(f"{what} needs the main thread (its time limit uses SIGALRM)")


@contextmanager
def time_limit(seconds: float | None, what: str) -> Iterator[None]:
    """Raise ``JobTimeout`` in this process's main thread if the block runs past ``seconds``
    (None: no limit). A simulator returns to Python at every step, so a hung planner or a
    slowed-down simulation is stopped; a deadlock inside one C call is not. An outer
    SIGALRM timer (pytest-timeout's, another limit) keeps its deadline and its handler."""
    if seconds is None:
        yield
        return
    require_main_thread(what)
    start = time.monotonic()
    outer_handler = signal.getsignal(signal.SIGALRM)
    outer_left = signal.getitimer(signal.ITIMER_REAL)[0]   # 0: none armed
    outer_pending = outer_left > 0
    outer_first = outer_pending and outer_left < seconds

    def left(total: float) -> float:
        return max(total - (time.monotonic() - start), 1e-3)

    def expire(signum, frame):
        nonlocal outer_first, outer_pending
        if outer_first:   # the outer deadline came first: its handler, then ours re-armed
            outer_first = outer_pending = False
            signal.setitimer(signal.ITIMER_REAL, left(seconds))
            if callable(outer_handler):
                outer_handler(signum, frame)
            return
        raise JobTimeout(f"{what} timed out after {seconds:g} s")

    signal.signal(signal.SIGALRM, expire)
    try:
        signal.setitimer(signal.ITIMER_REAL, outer_left if outer_first else seconds)
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, outer_handler)
        if outer_pending:
            signal.setitimer(signal.ITIMER_REAL, left(outer_left))


def run_jobs(fn: Callable[[J], R], jobs: Iterable[J], workers: int,
             cluster: ClusterParams | None = None) -> Iterator[tuple[J, R]]:
    """Yield ``(job, fn(job))`` as jobs finish; ``workers == 1`` runs in this process, and
    ``cluster.backend == "ray"`` on Ray (``vivla.cluster``).

    An exception in a job propagates (once the other running jobs have finished),
    so a failing stage stops instead of silently losing work. A job whose worker
    process died reruns ``cluster.lost_worker_retries`` times, then raises
    ``LostWorkerError``; the job's own resume records decide what it redoes.
    """
    cluster = cluster if cluster is not None else ClusterParams()
    if cluster.backend == "ray":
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
    yield from _run_in_pools(fn, jobs, min(workers, max(len(jobs), 1)),
                             cluster.lost_worker_retries)


def _run_in_pools(fn: Callable[[J], R], jobs: list[J], workers: int,
                  retries: int) -> Iterator[tuple[J, R]]:
    """At most ``workers`` jobs at once, so every submitted job is running. A worker that dies
    breaks the pool, which stops its other workers too: each running job counts a loss
    (unlike Ray, where only the dead worker's job does) and reruns in a new pool."""
    ctx = mp.get_context("spawn")
    todo = list(range(len(jobs)))
    losses = [0] * len(jobs)
    while todo:
        lost: list[int] = []
        broken = False
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                 initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
            running: dict[Any, int] = {}
            while todo or running:
                while todo and len(running) < workers and not broken:
                    i = todo.pop(0)
                    try:
                        running[pool.submit(fn, jobs[i])] = i
                    except BrokenProcessPool:   # broken while the caller held a result
                        todo.insert(0, i)
                        broken = True
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = running.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        lost.append(i)
                        broken = True
                        continue
                    yield jobs[i], result
        for i in lost:
            losses[i] += 1
        over = [i for i in lost if losses[i] > retries]
        if over:
            raise LostWorkerError(
                f"jobs {[jobs[i] for i in over]!r} were running in a pool whose worker process "
                f"died, {max(losses[i] for i in over)} time(s) each (cluster.lost_worker_retries: "
                f"{retries})")
        todo = sorted(lost) + todo
