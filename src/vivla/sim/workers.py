"""Run simulator jobs in worker processes, one MuJoCo environment cache per process.

MuJoCo and its EGL context are not shareable across processes, and one
simulator keeps one core busy, so parallelism is processes. Workers are started
with ``spawn`` (a forked EGL context is unusable) and each keeps the
environments it built, keyed by ``EnvSpec``, across the jobs it receives.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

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


def run_jobs(fn: Callable[[J], R], jobs: Iterable[J], workers: int) -> Iterator[tuple[J, R]]:
    """Yield ``(job, fn(job))`` as jobs finish; ``workers == 1`` runs in this process.

    An exception in a job propagates (after the other running jobs are
    cancelled), so a failing stage stops instead of silently losing work.
    """
    jobs = list(jobs)
    if workers <= 1:
        try:
            for job in jobs:
                yield job, fn(job)
        finally:
            close_cached_envs()
        return
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, max(len(jobs), 1)), mp_context=ctx) as pool:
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


# --------------------------------------------------------------------------------------------
# Step-synchronous pool: one environment per process, a batch of actions per step
# (evaluation: the policy runs batched in the parent, simulators in parallel).


def _env_worker(conn, spec: EnvSpec) -> None:
    env = None
    try:
        env = LiberoEnv(spec)
        conn.send(("ready", None))
        while True:
            cmd, arg = conn.recv()
            try:
                if cmd == "reset":
                    conn.send(("ok", env.reset(**arg)))
                elif cmd == "step":
                    conn.send(("ok", env.step(arg)))
                elif cmd == "call":
                    name, args = arg
                    conn.send(("ok", getattr(env, name)(*args)))
                elif cmd == "close":
                    conn.send(("ok", None))
                    return
            except Exception as err:  # reported to the parent, the worker stays usable
                conn.send(("error", f"{type(err).__name__}: {err}"))
    except Exception as err:
        conn.send(("error", f"{type(err).__name__}: {err}"))
    finally:
        if env is not None:
            env.close()
        conn.close()


class EnvWorkerError(RuntimeError):
    """An environment in a worker process raised; the message names the worker and spec."""


class EnvPool:
    """``len(specs)`` LIBERO environments, each in its own process, stepped together.

    ``reset`` and ``step`` send one command to every worker first and then
    collect the answers, so the simulators run in parallel while the parent
    waits (or computes the next batch of actions).
    """

    def __init__(self, specs: list[EnvSpec]):
        ctx = mp.get_context("spawn")
        self.specs = list(specs)
        self._conns, self._procs = [], []
        for spec in self.specs:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_env_worker, args=(child, spec), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        for i in range(len(self.specs)):
            self._receive(i)

    def __len__(self) -> int:
        return len(self.specs)

    def _receive(self, i: int) -> Any:
        try:
            status, value = self._conns[i].recv()
        except EOFError:
            raise EnvWorkerError(f"worker {i} ({self.specs[i]}) died") from None
        if status == "error":
            raise EnvWorkerError(f"worker {i} ({self.specs[i]}): {value}")
        return value

    def _broadcast(self, cmd: str, args: list[Any], only: list[int] | None = None) -> list[Any]:
        ids = range(len(self)) if only is None else only
        for i, arg in zip(ids, args, strict=True):
            self._conns[i].send((cmd, arg))
        # Collect every answer before raising, so no reply is left in a pipe.
        results, first_error = [], None
        for i in ids:
            try:
                results.append(self._receive(i))
            except EnvWorkerError as err:
                results.append(None)
                first_error = first_error or err
        if first_error is not None:
            raise first_error
        return results

    def reset(self, init_state_indices: list[int | None], seeds: list[int] | None = None,
              settle_steps: int = 0, only: list[int] | None = None) -> list[dict[str, Any]]:
        seeds = seeds or [0] * len(init_state_indices)
        args = [{"init_state_index": i, "seed": s, "settle_steps": settle_steps}
                for i, s in zip(init_state_indices, seeds, strict=True)]
        return self._broadcast("reset", args, only)

    def step(self, actions: list[Any], only: list[int] | None = None) -> list[tuple[dict, bool]]:
        return self._broadcast("step", list(actions), only)

    def call(self, name: str, *args: Any) -> list[Any]:
        """Call a method of every worker's environment (e.g. ``check_success``)."""
        return self._broadcast("call", [(name, args)] * len(self))

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
                conn.recv()
            except (OSError, EOFError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
        self._conns, self._procs = [], []

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
