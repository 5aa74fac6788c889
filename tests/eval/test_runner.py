"""The trial runner on its Ray backend (simulator actors, the policy served by one actor):
the same trials as local workers, and a killed simulator's trial reruns once."""

import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import write_pid
from vivla.cluster import ray_session
from vivla.config import ClusterParams, EvalPolicyParams
from vivla.eval.policies import RandomPolicy
from vivla.eval.policy_service import RemotePolicy, serve_policy
from vivla.eval.protocol import Trial
from vivla.eval.runner import TrialRunner
from vivla.sim.env import EnvSpec

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def local_ray():
    with ray_session(ClusterParams(backend="ray", num_cpus=2)) as ray:
        yield ray


def spec(trial):
    return EnvSpec("libero_object", 0, cameras=("agentview",), image_size=32)


def trials(seeds, max_steps=5):
    return [Trial("libero_object", 0, "seen", i, "no_video", "none", seed=s, max_steps=max_steps)
            for i, s in enumerate(seeds)]


def outcome(results):
    return sorted((r.trial.key, r.status, r.steps, r.final_state) for r in results)


def test_trials_on_ray_are_the_trials_of_local_workers(local_ray):
    local, remote = [], []
    TrialRunner(RandomPolicy(seed=3), spec, workers=2, settle_steps=2,
                expert_video=lambda t: None).run(trials([0, 1, 2]), local.append)
    policy = serve_policy(EvalPolicyParams(kind="random"), Path("."), seed=3)
    assert isinstance(policy, RemotePolicy)
    stats = TrialRunner(policy, spec, workers=2, settle_steps=2, expert_video=lambda t: None,
                        backend="ray").run(trials([0, 1, 2]), remote.append)
    assert outcome(remote) == outcome(local)
    assert {r.status for r in remote} == {"failure"} and stats.env_steps == 15
    served = policy.stats()   # every call of the runner went to the service, whole batches
    assert served["calls"] == stats.policy_calls
    assert served["mean_batch"] * served["calls"] == pytest.approx(stats.batched_slots)


def test_the_policy_service_runs_on_the_threads_it_is_given(local_ray):
    """Ray gives an actor that reserves no CPU one thread (OMP_NUM_THREADS=1)."""
    import os

    for threads, want in ((None, len(os.sched_getaffinity(0))), (1, 1)):
        policy = serve_policy(EvalPolicyParams(kind="random"), Path("."), seed=3, threads=threads)
        assert local_ray.get(policy.actor.describe.remote())["threads"] == want
        local_ray.kill(policy.actor)


class KilledOnce:
    """In-worker policy whose simulator (trial seed 7, the first time) tells its pid and
    waits to be killed."""

    chunk_size = 1

    def __init__(self, folder):
        self.folder = folder

    def controller(self, env, seed):
        marker = Path(self.folder, "ran-7")

        def act(obs):
            if seed == 7 and not marker.exists():
                marker.touch()
                write_pid(self.folder)
                time.sleep(120)
            return np.zeros(7, np.float32)

        return act


def test_a_killed_simulator_actor_reruns_its_trial_which_is_recorded_once(local_ray, tmp_path, kill_on_signal):
    results = []
    TrialRunner(KilledOnce(str(tmp_path)), spec, workers=2, settle_steps=0,
                expert_video=lambda t: None, backend="ray", worker_timeout_s=100.0).run(
        trials([7, 1, 2], max_steps=3), results.append)
    assert kill_on_signal, "the worker never told its pid"
    assert sorted(r.trial.seed for r in results) == [1, 2, 7]   # every trial once
    assert {(r.status, r.steps) for r in results} == {("failure", 3)}  # 7 too, in its rerun


def test_a_policy_that_cannot_be_built_names_the_field(local_ray, tmp_path):
    from vivla.eval.policies import PolicyLoadError

    with pytest.raises(PolicyLoadError, match="eval.policy.model"):
        serve_policy(EvalPolicyParams(kind="vivla", model="missing"), tmp_path, seed=0)
