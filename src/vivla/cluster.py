"""The Ray backend of the simulation stages: joining a cluster, and jobs as Ray tasks.

With ``cluster.backend: ray`` a stage's simulators are Ray workers instead of this
machine's processes: ``demos`` submits its jobs (one task of demos each) as Ray tasks,
``eval_libero`` keeps one simulator actor per worker (``vivla.eval.runner``) and serves
its policy from one actor (``vivla.eval.policy_service``). Results still land where the
local backend puts them, through the same atomic writes: a job writes its shards into the
store's partial folder, so every node must see the project folder (a shared file system).

A worker that dies (a lost node, a segfault, out of memory) reruns its job
``cluster.lost_worker_retries`` times; the job's own resume records decide what was
already done, so nothing is lost or counted twice.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

from vivla.config import ClusterParams

J = TypeVar("J")
R = TypeVar("R")


class ClusterError(RuntimeError):
    """Ray is missing or the cluster cannot be reached; the message names the param."""


def _ray():
    try:
        import ray
    except ImportError as err:  # pragma: no cover - ray is a dependency of the project
        raise ClusterError(f"cluster.backend 'ray' needs the ray package ({err})") from err
    return ray


@contextmanager
def ray_session(cluster: ClusterParams) -> Iterator[Any]:
    """Ray, connected for the ``with`` block: to ``cluster.address``, or a local Ray started
    here (and stopped at the end). An already connected driver is used as it is."""
    if cluster.address is not None and cluster.num_cpus is not None:
        raise ClusterError("cluster.num_cpus sizes a local Ray; with cluster.address "
                           f"{cluster.address!r} the cluster's nodes decide")
    ray = _ray()
    if ray.is_initialized():
        yield ray
        return
    # Workers start as fresh interpreters: they must import what this process imported from
    # its sys.path (the project checkout and its tests), not only the installed packages.
    env = {"PYTHONPATH": os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH"))
                                         if p)}
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "runtime_env": {"env_vars": env}}
    if cluster.address is None:
        kwargs["num_cpus"] = cluster.num_cpus
    try:
        # "local": Ray would otherwise join a cluster named by RAY_ADDRESS or one that
        # `ray start` left running on this machine
        ray.init(address=cluster.address or "local", **kwargs)
    except Exception as err:
        raise ClusterError(f"cluster.address {cluster.address!r}: cannot connect to Ray "
                           f"({type(err).__name__}: {err})") from err
    try:
        yield ray
    finally:
        ray.shutdown()


def run_jobs_on_ray(fn: Callable[[J], R], jobs: Iterable[J], workers: int,
                    cluster: ClusterParams) -> Iterator[tuple[J, R]]:
    """``vivla.sim.workers.run_jobs`` on Ray: at most ``workers`` jobs at once, one CPU each,
    yielded as they finish. A job whose worker died reruns (``lost_worker_retries``); an
    exception raised by the job itself propagates, as it does locally."""
    jobs = list(jobs)
    with ray_session(cluster) as ray:
        from ray.exceptions import RayTaskError

        remote = ray.remote(num_cpus=1, max_retries=cluster.lost_worker_retries,
                            retry_exceptions=False)(fn)
        todo = list(range(len(jobs)))
        running: dict[Any, int] = {}
        try:
            while todo or running:
                while todo and len(running) < max(workers, 1):
                    i = todo.pop(0)
                    running[remote.remote(jobs[i])] = i
                done, _ = ray.wait(list(running), num_returns=1)
                for ref in done:
                    i = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except RayTaskError as err:  # the job's own exception, with its traceback
                        raise err.as_instanceof_cause() from None
                    yield jobs[i], result
        finally:
            for ref in running:
                ray.cancel(ref, force=True)
