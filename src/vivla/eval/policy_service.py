"""The evaluation's policy as one Ray actor that serves every simulator (``cluster.backend:
ray``).

The actor builds the policy once (``make_policy``, so it loads the model once, on a GPU
where ``cluster.policy_gpus`` asks for one) and answers the runner's batched calls: each
control step, the runner sends the observations of every simulator that is ready in one
``act`` call, so the batch grows with the number of simulators. ``RemotePolicy`` is the
``BatchPolicy`` the runner sees. An in-worker policy (the scripted demonstrator, which
reads the live simulator) is not served: it runs inside each simulator actor.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from vivla.config import EvalPolicyParams
from vivla.eval.policies import PolicyLoadError, make_policy
from vivla.policy.interface import BatchPolicy


class PolicyServer:
    """The Ray actor's class: one policy, its calls timed."""

    def __init__(self, p: EvalPolicyParams, root: str, seed: int, threads: int | None = None):
        import torch

        # Ray sets OMP_NUM_THREADS=1 in an actor that reserves no CPU: a CPU policy would run
        # on one core while the simulators wait for it.
        torch.set_num_threads(threads or len(os.sched_getaffinity(0)))
        self.policy = make_policy(p, Path(root), seed)
        self.batch_sizes: list[int] = []
        self.act_seconds: list[float] = []

    def describe(self) -> dict[str, Any]:
        import torch

        return {"batch": isinstance(self.policy, BatchPolicy),
                "cameras": list(getattr(self.policy, "cameras", ())),
                "threads": torch.get_num_threads()}

    def in_worker_policy(self) -> Any:
        return self.policy

    def seed_episode(self, slot: int, seed: int) -> None:
        seed_episode = getattr(self.policy, "seed_episode", None)
        if seed_episode is not None:
            seed_episode(slot, seed)

    def reset(self, slot: int, expert_video: np.ndarray | None, instruction: str | None) -> None:
        self.policy.reset(slot, expert_video, instruction)

    def act(self, observations: dict[int, Any]) -> dict[int, np.ndarray]:
        t0 = time.perf_counter()
        out = self.policy.act(observations)
        self.act_seconds.append(time.perf_counter() - t0)
        self.batch_sizes.append(len(observations))
        return out

    def stats(self) -> dict[str, Any]:
        n = len(self.batch_sizes)
        return {"calls": n, "mean_batch": float(np.mean(self.batch_sizes)) if n else 0.0,
                "mean_act_seconds": float(np.mean(self.act_seconds)) if n else 0.0}


class RemotePolicy:
    """A ``BatchPolicy`` whose calls go to a ``PolicyServer`` actor."""

    def __init__(self, actor: Any, cameras: list[str]):
        import ray

        self._ray = ray
        self.actor = actor
        self.cameras = tuple(cameras)

    def seed_episode(self, slot: int, seed: int) -> None:
        self._ray.get(self.actor.seed_episode.remote(slot, seed))

    def reset(self, slot: int, expert_video: np.ndarray | None, instruction: str | None) -> None:
        self._ray.get(self.actor.reset.remote(slot, expert_video, instruction))

    def act(self, observations: dict[int, Any]) -> dict[int, np.ndarray]:
        return self._ray.get(self.actor.act.remote(observations))

    def stats(self) -> dict[str, Any]:
        return self._ray.get(self.actor.stats.remote())


def serve_policy(p: EvalPolicyParams, root: Path, seed: int, gpus: float = 0.0,
                 threads: int | None = None):
    """The policy of ``eval.policy`` built in a Ray actor: a ``RemotePolicy``, or for an
    in-worker policy the policy itself (the caller holds a ``ray_session``)."""
    import ray
    from ray.exceptions import RayActorError

    have = ray.cluster_resources().get("GPU", 0.0)
    if gpus > have:  # the actor would wait for them forever
        raise PolicyLoadError(f"cluster.policy_gpus {gpus:g}: the Ray cluster has {have:g} GPU(s)")
    # No CPU reserved: the runner calls the policy only while no simulator steps.
    actor = ray.remote(num_cpus=0, num_gpus=gpus)(PolicyServer).remote(p, str(root), seed, threads)
    try:
        info = ray.get(actor.describe.remote())
    except RayActorError as err:  # make_policy raised in the actor: its message is in err
        raise PolicyLoadError(f"eval.policy: the policy service could not build the policy: "
                              f"{err}") from None
    if info["batch"]:
        return RemotePolicy(actor, info["cameras"])
    policy = ray.get(actor.in_worker_policy.remote())
    ray.kill(actor)
    return policy
