"""The `demos` stage end to end on one task, and its resume after an interruption (the tests
marked `sim` run the simulator; the rest are pure Python)."""

import json
from pathlib import Path

import pytest

from vivla.cli import run_stage
from vivla.data.sources import scripted_demos
from vivla.data.store import EpisodeStore, EpisodeStoreWriter


def _params_file(tmp_path, episodes=1, **demos):
    cfg = {"tasks": [0], "robots": [{"robot": "Panda", "episodes_per_task": episodes}],
           "max_attempts_per_task": 2, "workers": 1, "output": "data/demos", **demos}
    lines = ["sim:", "  image_size: 32", "demos:"]
    lines += [f"  {k}: {json.dumps(v)}" for k, v in cfg.items()]
    lines += ["tracking:", "  tracking_uri: sqlite:///mlruns.db"]
    path = tmp_path / "params.yaml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@pytest.mark.sim
def test_demos_stage_writes_a_store_of_successful_episodes_and_metrics(tmp_path):
    metrics = run_stage("demos", _params_file(tmp_path), [], tmp_path)
    store = EpisodeStore(tmp_path / "data/demos")
    assert len(store) == 1 and store.tasks == [
        "pick up the alphabet soup and place it in the basket"]
    ep = store.load_episode(0)
    assert ep.success and ep.embodiment == "Panda" and ep.suite == "libero_object"
    assert ep.suite_task_index == 0 and ep.source == "scripted" and ep.init_state_index >= 0
    assert set(ep.frames) == {"observation.images.agentview", "observation.images.wrist"}
    assert ep.frames["observation.images.agentview"].shape[1:] == (32, 32, 3)
    assert ep.action.shape == (ep.length, 7) and ep.state.shape == (ep.length, 8)
    on_disk = json.loads((tmp_path / "metrics/demos.json").read_text())
    assert on_disk["tasks"]["Panda"]["libero_object/0"]["successes"] == 1
    assert on_disk["suites"]["Panda"]["libero_object"]["successes"] == 1
    assert on_disk == json.loads(json.dumps(metrics))
    assert 0 < metrics["success_rate"] <= 1 and metrics["seconds_per_episode"] > 0
    assert len(metrics["failed_attempts"]) == metrics["attempts"] - metrics["episodes_kept"]
    assert (tmp_path / "mlruns.db").exists()
    assert (tmp_path / "reports/demos_contact_sheet.png").stat().st_size > 0
    t = metrics["tasks"]["Panda"]["libero_object/0"]
    table = (tmp_path / "reports/demos_success.md").read_text()
    assert f"| libero_object | 0 | {t['successes']}/{t['attempts']}" in table


@pytest.mark.sim
def test_perturbed_episodes_record_their_pushed_frames_and_the_first_attempts_stay_clean(tmp_path):
    from vivla.data import schema

    params = _params_file(tmp_path, episodes=2, max_attempts_per_task=3,
                          noise={"perturb_every_steps": 15, "unperturbed_attempts": 1})
    metrics = run_stage("demos", params, [], tmp_path)
    store = EpisodeStore(tmp_path / "data/demos")
    assert len(store) == 2 and metrics["perturbed_step_share"] > 0
    first_init = 0   # DemoRobotParams default: attempt k starts from init k
    episodes = sorted((store.load_episode(i) for i in range(2)), key=lambda e: e.init_state_index)
    first, later = episodes
    assert first.init_state_index == first_init   # attempt 0 succeeded: it is the clean one
    assert first.perturbed_steps == 0 and not first.extra[schema.PERTURBED_KEY].any()
    assert later.perturbed_steps == int(later.extra[schema.PERTURBED_KEY].sum()) >= 1


@pytest.mark.sim
def test_interrupted_demos_resume_without_redoing_attempts(tmp_path, monkeypatch):
    params = _params_file(tmp_path, episodes=2, max_attempts_per_task=3)

    def crash(self):
        raise KeyboardInterrupt("killed before the store was written")

    real_finalize = EpisodeStoreWriter.finalize
    monkeypatch.setattr(EpisodeStoreWriter, "finalize", crash)
    with pytest.raises(KeyboardInterrupt):
        run_stage("demos", params, [], tmp_path)
    assert not (tmp_path / "data/demos").exists()
    attempts = sorted((tmp_path / "data/demos.partial/attempts").glob("*.json"))
    assert attempts

    monkeypatch.setattr(EpisodeStoreWriter, "finalize", real_finalize)
    calls = []
    real_run_demo = scripted_demos_run_demo()
    monkeypatch.setattr("vivla.sim.scripted.run_demo",
                        lambda *a, **k: calls.append(1) or real_run_demo(*a, **k))
    metrics = run_stage("demos", params, [], tmp_path)
    assert calls == []  # every attempt came from the partial folder
    assert metrics["attempts"] == len(attempts)
    assert len(EpisodeStore(tmp_path / "data/demos")) == metrics["episodes_kept"]
    assert not (tmp_path / "data/demos.partial").exists()


def scripted_demos_run_demo():
    from vivla.sim.scripted import run_demo

    return run_demo


@pytest.mark.sim
def test_demos_on_ray_record_the_store_of_local_workers(tmp_path):
    robots = [{"robot": "Panda", "episodes_per_task": 1},
              {"robot": "UR5e", "role": "expert", "episodes_per_task": 1}]
    stores = {}
    for backend in ("local", "ray"):
        root = tmp_path / backend
        root.mkdir()
        path = _params_file(root, robots=robots, workers=2, max_attempts_per_task=1)
        if backend == "ray":  # a local Ray of 2 CPUs, started and stopped by the stage
            Path(path).write_text(Path(path).read_text()
                                  + "cluster:\n  backend: ray\n  num_cpus: 2\n")
        metrics = run_stage("demos", path, [], root)
        assert metrics["attempts"] == 2, metrics["failed_attempts"]
        store = EpisodeStore(root / "data/demos")
        stores[backend] = {(e.embodiment, e.role): e for e in map(store.load_episode,
                                                                  range(len(store)))}
    assert stores["ray"].keys() == stores["local"].keys()
    for key, ep in stores["ray"].items():
        assert (ep.action == stores["local"][key].action).all(), key
        assert (ep.state == stores["local"][key].state).all(), key


def test_attempt_seeds_differ_per_task_and_attempt():
    seeds = {scripted_demos.attempt_seed(0, "libero_object", t, k) for t in range(10) for k in range(5)}
    assert len(seeds) == 50


@pytest.mark.sim
def test_a_simulator_error_fails_one_attempt_not_the_stage(tmp_path, monkeypatch):
    from vivla.sim import scripted

    real_run_demo = scripted.run_demo
    calls = []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("mujoco: simulation unstable")
        return real_run_demo(*args, **kwargs)

    monkeypatch.setattr("vivla.sim.scripted.run_demo", flaky)
    metrics = run_stage("demos", _params_file(tmp_path, max_attempts_per_task=3), [], tmp_path)
    assert metrics["attempts"] >= 2 and metrics["episodes_kept"] == 1
    failed = metrics["failed_attempts"][0]
    assert failed["key"].endswith("a000")
    assert failed["error"] == "RuntimeError: mujoco: simulation unstable"


def test_a_hung_attempt_is_stopped_and_recorded_with_its_reason_and_the_next_one_runs(
        tmp_path, monkeypatch):
    import time
    from types import SimpleNamespace

    import numpy as np

    from vivla.config import load_params
    from vivla.sim import env, scripted

    calls = []

    def hangs_once(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            time.sleep(600)   # a planner that never returns
        return SimpleNamespace(success=False, steps=3, seconds=0.1, perturbed=np.zeros(3))

    class NoSimulator:
        def __init__(self, spec):
            self.spec = spec

        def close(self):
            pass

    monkeypatch.setattr(scripted, "run_demo", hangs_once)
    monkeypatch.setattr(scripted, "ScriptedDemonstrator", lambda *args: None)
    monkeypatch.setattr(env, "LiberoEnv", NoSimulator)
    params = load_params(_params_file(tmp_path, max_attempts_per_task=2, attempt_timeout_s=0.5))
    job, = scripted_demos.demo_jobs(params, tmp_path)
    t0 = time.perf_counter()
    hung, failed = scripted_demos.record_task(job)
    assert time.perf_counter() - t0 < 60
    assert hung.error == "JobTimeout: attempt Panda-libero_object-t00-a000 timed out after 0.5 s"
    assert not hung.success and failed.error == "" and failed.steps == 3
    on_disk = json.loads((tmp_path / "data/demos.partial/attempts" / f"{hung.key}.json").read_text())
    assert on_disk["error"] == hung.error   # recorded: a resumed run does not retry it


@pytest.mark.sim
def test_an_unsupported_plan_fails_each_attempt_with_the_reason(tmp_path, monkeypatch):
    from vivla.sim.scripted import UnsupportedTaskError

    def unsupported(*args, **kwargs):
        raise UnsupportedTaskError("'moka_pot_1' has no knob to grip")

    monkeypatch.setattr("vivla.sim.scripted.run_demo", unsupported)
    with pytest.raises(scripted_demos.DemosError, match="none of 3 attempts.*no knob to grip"):
        run_stage("demos", _params_file(tmp_path, max_attempts_per_task=3), [], tmp_path)
    records = sorted((tmp_path / "data/demos.partial/attempts").glob("*.json"))
    # Planning can depend on the initial state, so every attempt is made (each costs no step).
    assert len(records) == 3
    assert all("no knob" in json.loads(r.read_text())["error"] for r in records)
    assert not (tmp_path / "data/demos").exists()
    summary = scripted_demos.summarize(
        [scripted_demos.AttemptRecord(**json.loads(r.read_text())) for r in records], 1, 1.0,
        {"episodes": 0, "frames": 0, "bytes_per_episode": 0})
    assert summary["tasks_below_0.9"] == ["Panda/libero_object/0"]


@pytest.mark.sim
def test_a_robot_starts_its_attempts_from_its_first_init_state(tmp_path, monkeypatch):
    from vivla.sim.scripted import UnsupportedTaskError

    seen = []

    def unsupported(*args, init_state_index, **kwargs):
        seen.append(init_state_index)
        raise UnsupportedTaskError("no plan")

    monkeypatch.setattr("vivla.sim.scripted.run_demo", unsupported)
    robots = [{"robot": "Panda", "episodes_per_task": 1, "first_init_state": 48}]
    with pytest.raises(scripted_demos.DemosError):
        run_stage("demos", _params_file(tmp_path, max_attempts_per_task=3, robots=robots), [],
                  tmp_path)
    assert seen == [48, 49, 0]  # wraps around LIBERO's 50 init states
    records = [json.loads(r.read_text())
               for r in sorted((tmp_path / "data/demos.partial/attempts").glob("*.json"))]
    assert [r["init_state_index"] for r in records] == [48, 49, 0]


def test_jobs_cover_every_robot_and_task_longest_suite_first():
    from vivla.config import parse_params

    params = parse_params({"demos": {"suites": ["libero_object", "libero_10"], "tasks": [0, 1],
                                     "robots": [{"robot": "Panda"},
                                                {"robot": "UR5e", "role": "expert"}]}})
    jobs = scripted_demos.demo_jobs(params, Path("/tmp/x"))
    assert len(jobs) == 8
    assert {(j.spec.robot, j.role) for j in jobs} == {("Panda", "agent"), ("UR5e", "expert")}
    assert [j.spec.suite for j in jobs[:4]] == ["libero_10"] * 4
    assert {j.max_steps for j in jobs if j.spec.suite == "libero_10"} == {600}
    assert {j.max_steps for j in jobs if j.spec.suite == "libero_object"} == {400}


def test_only_agent_episodes_past_the_unperturbed_attempts_are_perturbed():
    from vivla.config import DemoNoiseParams

    # an expert's video is re-rendered by replaying its stored actions, which a push breaks;
    # the agent's first attempts stay clean so its robot has expert videos too
    noise = DemoNoiseParams(perturb_every_steps=30, unperturbed_attempts=2)
    rates = {(role, k): scripted_demos.attempt_noise(noise, role, k).perturb_every_steps
             for role in ("agent", "expert") for k in range(4)}
    assert rates == {("agent", 0): 0, ("agent", 1): 0, ("agent", 2): 30, ("agent", 3): 30,
                     ("expert", 0): 0, ("expert", 1): 0, ("expert", 2): 0, ("expert", 3): 0}
    assert scripted_demos.attempt_noise(noise, "expert", 3).approach_offset_m == \
        noise.approach_offset_m


@pytest.mark.sim
def test_changed_demonstrator_code_discards_the_partial_attempts(tmp_path, monkeypatch):
    from vivla.sim.scripted import UnsupportedTaskError

    calls = []

    def unsupported(*args, **kwargs):
        calls.append(1)
        raise UnsupportedTaskError("goal predicate 'fold' is not supported")

    monkeypatch.setattr("vivla.sim.scripted.run_demo", unsupported)
    params = _params_file(tmp_path, max_attempts_per_task=1)
    for code, expected_calls in [("v1", 1), ("v1", 1), ("v2", 2)]:
        monkeypatch.setattr(scripted_demos, "demo_code_fingerprint", lambda code=code: code)
        with pytest.raises(scripted_demos.DemosError):
            run_stage("demos", params, [], tmp_path)
        # Same code: the recorded attempt is reused; new code: it is made again.
        assert len(calls) == expected_calls


def test_code_fingerprint_covers_the_simulator_package(monkeypatch):
    assert scripted_demos.demo_code_fingerprint() == scripted_demos.demo_code_fingerprint()
    assert len(scripted_demos.demo_code_fingerprint()) == 16
    import vivla.sim

    hashed: list[Path] = []
    monkeypatch.setattr(scripted_demos, "sources_hash", lambda files: hashed.extend(files) or "")
    scripted_demos.demo_code_fingerprint()
    sim = Path(vivla.sim.__file__).parent
    # The subpackages too: the demonstrator lives in sim/scripted/ and sim/scripted/primitives/.
    assert {sim / "env.py", sim / "scripted" / "controller.py",
            sim / "scripted" / "primitives" / "articulation.py"} <= set(hashed)
    assert set(sim.rglob("*.py")) <= set(hashed)


def test_success_table_marks_the_tasks_below_0_9():
    def rates(ok, n):
        return {"successes": ok, "attempts": n, "success_rate": ok / n, "seconds_per_episode": 30.0}

    metrics = {"tasks": {"Panda": {"libero_10/1": rates(0, 3), "libero_10/0": rates(2, 2)},
                         "UR5e": {"libero_10/0": rates(1, 1)}},
               "suites": {"Panda": {"libero_10": rates(2, 5)}, "UR5e": {"libero_10": rates(1, 1)}},
               "tasks_below_0.9": ["Panda/libero_10/1"]}
    table = scripted_demos.success_table(metrics).splitlines()
    assert table[0] == "| suite | task | Panda | UR5e |"
    assert table[2] == "| libero_10 | 0 | 2/2 | 1/1 |"
    assert table[3] == "| libero_10 | 1 | 0/3 **<0.9** | - |"   # UR5e never ran task 1
    assert "| libero_10 | 2/5 (0.40), 30 s/attempt | 1/1 (1.00), 30 s/attempt |" in table
    assert table[-1] == "Tasks below 0.9 (successes / attempts): Panda/libero_10/1."
