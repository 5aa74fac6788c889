"""The eval_libero harness in the real simulator: harness checks, resume, simulator errors."""

import json
import multiprocessing as mp
import shutil

import imageio.v3 as iio
import pytest
import yaml

from tests.eval.project import eval_params, make_expert_project
from vivla.cli import run_stage
from vivla.eval.policies import RandomPolicy
from vivla.eval.protocol import Trial
from vivla.eval.runner import TrialRunner
from vivla.eval.stage import run_eval_libero
from vivla.sim.env import EnvSpec

pytestmark = pytest.mark.sim


def test_scripted_demonstrator_through_the_harness_solves_libero_object(tmp_path):
    """Harness check: the privileged demonstrator keeps its ~100% on libero_object task 0."""
    root = make_expert_project(tmp_path / "project", [
        {"robot": "Panda", "init": 3}, {"robot": "UR5e", "init": 5}, {"robot": "UR5e", "init": 0}])
    params = {"sim": {"cameras": ["agentview"], "image_size": 32},
              "eval": {"policy": {"kind": "scripted"}, "suites": ["libero_object"],
                       "tasks": {"libero_object": [0]}, "trials_per_task": 1, "workers": 2,
                       "expert_embodiments": ["Panda", "UR5e"], "videos_per_task": 1},
              "tracking": {"tracking_uri": "sqlite:///mlruns.db"}}
    path = root / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    metrics = run_stage("eval_libero", str(path), [], root)
    assert metrics["errors"] == 0, metrics["failures"]  # e.g. a worker killed for memory
    run = metrics["results"]["libero_object"]["seen"]["full"]
    assert run["Panda"]["success_rate"] == 1.0 and run["Panda"]["trials"] == 1
    assert run["UR5e"]["success_rate"] == 1.0 and run["UR5e"]["trials"] == 1
    assert metrics["skipped"] == 0
    records = {p.stem: json.loads(p.read_text())
               for p in (root / "data/eval_libero/trials").glob("*.json")}
    assert sorted(records) == ["libero_object-t00-full-Panda-i00", "libero_object-t00-full-UR5e-i00"]
    assert records["libero_object-t00-full-UR5e-i00"]["expert_init_state_index"] == 5  # never 0
    assert all(0 < r["steps"] < 280 and r["status"] == "success" for r in records.values())
    on_disk = json.loads((root / "metrics/eval_libero.json").read_text())
    assert on_disk["success_rate"] == 1.0 and on_disk["throughput"]["env_steps"] > 0
    assert "| scripted | full | Panda | 1.00 (1/1) [0.21, 1.00], lifted 1.00 | – |" in (
        root / "reports/eval_libero/table.md").read_text()
    assert (root / "reports/eval_libero/success.png").stat().st_size > 0
    videos = metrics["videos"]
    assert len(videos) == 2  # one per run (Panda, UR5e expert) of the task
    frames = iio.imread(root / videos[0], plugin="pyav")
    rec = records[videos[0].rsplit("/", 1)[1][:-4]]
    assert frames.shape[1:] == (32, 64, 3)  # expert (resized) beside the agent
    assert len(frames) >= rec["steps"] + 1
    assert any((root / "mlartifacts").rglob("table.md"))
    assert len(list((root / "mlartifacts").rglob("*.mp4"))) == 2


class InterruptingPolicy(RandomPolicy):
    """Stops the evaluation (like Ctrl-C) when the ``stop_at``-th episode starts."""

    def __init__(self, stop_at: int, **kw):
        super().__init__(**kw)
        self.stop_at, self.episodes = stop_at, 0

    def reset(self, slot, expert_video, instruction):
        self.episodes += 1
        if self.episodes == self.stop_at:
            raise KeyboardInterrupt("interrupted by the test")
        super().reset(slot, expert_video, instruction)


STABLE = ("results", "averages", "tasks", "success_rate", "trials", "trials_run", "successes",
          "errors", "skipped", "failures", "videos")


def test_interrupted_evaluation_resumes_and_gives_the_same_table(tmp_path):
    experts = [{"robot": "Panda", "init": 9}, {"robot": "Panda", "init": 8}]
    params = eval_params(trials_per_task=3, max_steps=30, videos_per_task=1)
    full_root = make_expert_project(tmp_path / "full", experts)
    # One worker here, two below: the outcome must not depend on the scheduling either.
    full = run_eval_libero(params.model_copy(update={"eval": params.eval.model_copy(
        update={"workers": 1})}), full_root)
    assert full["errors"] == 0, full["failures"]
    # A random policy solves nothing (30 steps here; about zero at any horizon).
    assert full["success_rate"] == 0.0 and full["trials_run"] == 3
    assert {f["reason"] for f in full["failures"]} == {"no success within 30 steps"}

    root = make_expert_project(tmp_path / "resumed", experts)
    with pytest.raises(KeyboardInterrupt):
        run_eval_libero(params, root, policy_factory=lambda p, r, s: InterruptingPolicy(
            stop_at=3, chunk_size=p.chunk_size, seed=s))
    assert not mp.active_children()  # no worker left behind
    done = sorted(p.stem for p in (root / "data/eval_libero.records/trials").glob("*.json"))
    assert 1 <= len(done) < 3
    assert not (root / "data/eval_libero").exists()  # the output: only a finished evaluation
    shutil.rmtree(root / "reports/eval_libero/videos", ignore_errors=True)  # as DVC would
    resumed = run_eval_libero(params, root)
    assert resumed["trials_resumed"] == len(done) and resumed["trials_this_run"] == 3 - len(done)
    assert {k: resumed[k] for k in STABLE} == {k: full[k] for k in STABLE}
    for name in ("full", "resumed"):
        assert (tmp_path / name / "reports/eval_libero/videos").exists()
    # the videos of the trials run before the interruption are back in the output
    assert resumed["videos"] == full["videos"] and resumed["videos"]
    assert all((root / v).stat().st_size > 0 for v in resumed["videos"])

    def outcomes(r):
        return sorted((json.loads(p.read_text()) | {"seconds": 0}
                       for p in (r / "data/eval_libero/trials").glob("*.json")),
                      key=lambda d: d["key"])

    # Same trials, same steps, same final robot state: the resumed trials are the same episodes.
    assert outcomes(root) == outcomes(full_root)
    assert (root / "reports/eval_libero/table.md").read_text() == (
        full_root / "reports/eval_libero/table.md").read_text()


def test_the_ray_backend_gives_the_records_of_local_workers(tmp_path):
    """cluster.backend ray: a local Ray of 2 CPUs and simulator actors (a model policy would
    be served from one actor: tests/eval/test_runner.py)."""
    experts = [{"robot": "Panda", "init": 9}, {"robot": "Panda", "init": 8}]
    params = eval_params(trials_per_task=3, max_steps=20)
    on_ray = params.model_copy(update={"cluster": params.cluster.model_copy(
        update={"backend": "ray", "num_cpus": 2})})
    runs = {}
    for name, p in (("local", params), ("ray", on_ray)):
        root = make_expert_project(tmp_path / name, experts)
        runs[name] = (root, run_eval_libero(p, root))
    (local_root, local), (ray_root, remote) = runs["local"], runs["ray"]
    assert remote["trials_run"] == 3 and remote["errors"] == 0, remote["failures"]
    assert {k: remote[k] for k in STABLE} == {k: local[k] for k in STABLE}

    def records(root):
        return sorted((json.loads(p.read_text()) | {"seconds": 0}
                       for p in (root / "data/eval_libero/trials").glob("*.json")),
                      key=lambda d: d["key"])

    assert records(ray_root) == records(local_root)
    assert remote["throughput"]["backend"] == "ray"
    # only a model is served from an actor; the random check runs on the driver
    assert "policy_service" not in remote["throughput"]


def test_a_simulator_error_fails_one_trial_and_the_run_goes_on(caplog):
    def trial(i):
        return Trial("libero_object", 0, "seen", i, "no_video", "none", seed=i, max_steps=5)

    results = []
    runner = TrialRunner(RandomPolicy(), lambda t: EnvSpec("libero_object", 0,
                                                           cameras=("agentview",), image_size=32),
                         workers=1, settle_steps=2, expert_video=lambda t: None)
    # init_states has 50 entries: trial 99 fails in the worker's reset; trial 1 then runs
    # in a rebuilt environment.
    with caplog.at_level("ERROR", logger="vivla.eval.runner"):
        stats = runner.run([trial(99), trial(1)], results.append)
    assert [r.trial.trial for r in results] == [99, 1]
    assert results[0].status == "error" and "IndexError" in results[0].reason
    # The worker's whole traceback reaches the log, down to the simulator's own frame.
    assert "Traceback (most recent call last)" in caplog.text and "env.py" in caplog.text
    assert results[1].status == "failure" and results[1].steps == 5
    assert stats.env_steps == 5 and stats.policy_calls == 5


class DyingController:
    """In-worker policy whose worker process dies (like a simulator segfault) in trial seed 7."""

    chunk_size = 1

    def controller(self, env, seed):
        import os

        import numpy as np

        def act(obs):
            if seed == 7:
                os._exit(3)
            return np.zeros(7, np.float32)

        return act


def test_a_worker_that_dies_again_in_the_rerun_fails_its_trial_and_is_replaced():
    results = []
    runner = TrialRunner(DyingController(), lambda t: EnvSpec("libero_object", 0,
                                                              cameras=("agentview",),
                                                              image_size=32),
                         workers=1, settle_steps=0, expert_video=lambda t: None)
    runner.run([Trial("libero_object", 0, "seen", i, "no_video", "none", seed=s, max_steps=3)
                for i, s in ((0, 7), (1, 1))], results.append)
    assert results[0].status == "error"
    # it reran once (cluster.lost_worker_retries) in a fresh worker, which died the same way
    assert results[0].reason == "worker process died (exit code 3) during step (2 attempts)"
    assert results[1].status == "failure" and results[1].steps == 3
    assert not mp.active_children()


class HangingController:
    """In-worker policy whose simulator stops answering (a deadlock) in trial seed 7."""

    chunk_size = 1

    def controller(self, env, seed):
        import time

        import numpy as np

        def act(obs):
            if seed == 7:
                time.sleep(3600)
            return np.zeros(7, np.float32)

        return act


def test_a_hung_worker_is_killed_and_its_trial_fails():
    results = []
    runner = TrialRunner(HangingController(), lambda t: EnvSpec("libero_object", 0,
                                                                cameras=("agentview",),
                                                                image_size=32),
                         workers=1, settle_steps=0, expert_video=lambda t: None,
                         worker_timeout_s=60.0)  # spawn, imports and env build: 10-30 s here
    runner.run([Trial("libero_object", 0, "seen", i, "no_video", "none", seed=s, max_steps=3)
                for i, s in ((0, 7), (1, 1))], results.append)
    assert results[0].status == "error"
    assert results[0].reason == "simulator hung: no answer to 'step' within 60 s (worker killed)"
    assert results[1].status == "failure" and results[1].steps == 3
    assert not mp.active_children()


def _tiny_vivla_folder(folder):
    """A randomly initialised ViVLA of the tests' small shapes, saved as a model folder."""
    from tests.policy.project import policy_params
    from vivla.models.vivla.building import build_policy
    from vivla.models.vivla.vocabulary import build_tiny_tokenizer
    from vivla.policy.train import policy_config

    policy = policy_params().policy
    tok = build_tiny_tokenizer([TASK0_TEXT, "pick up the ketchup"], policy.model.tokenizer_vocab)
    model = build_policy(policy_config(policy, {"codebook_size": 8, "num_latent_tokens": 2}), tok)
    model.save_pretrained(folder)
    tok.save_pretrained(folder)
    return model.config.action_chunk


TASK0_TEXT = "pick up the alphabet soup and place it in the basket"


def test_the_vivla_policy_runs_through_the_harness_under_every_condition(tmp_path):
    """Contract with vivla.policy.load_policy: real observations in, (n, 7) chunks out."""
    root = make_expert_project(tmp_path / "p", [{"robot": "Panda", "init": 4}])
    chunk = _tiny_vivla_folder(root / "models/posttrain")
    params = eval_params(policy={"kind": "vivla", "model": "models/posttrain"},
                         trials_per_task=1, conditions=["full", "no_video", "no_language"],
                         max_steps=2 * chunk + 1)
    metrics = run_eval_libero(params, root)
    assert metrics["trials_run"] == 3 and metrics["errors"] == 0
    assert {f["steps"] for f in metrics["failures"]} == {2 * chunk + 1}
    assert metrics["throughput"]["policy_calls"] >= 3  # batched: <= 3 chunks per trial
    assert metrics["throughput"]["env_steps"] == 3 * (2 * chunk + 1)

