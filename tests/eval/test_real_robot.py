"""The real-robot harness on a fake robot (milliseconds) and, once, on the LIBERO simulator."""

import json
from pathlib import Path

import numpy as np
import pytest

from vivla.cli import main
from vivla.config import ParamsError
from vivla.data.store import EpisodeStore
from vivla.eval.policies import RandomPolicy
from vivla.eval.real.config import RealRobotParams, load_session
from vivla.eval.real.operator import ConsoleOperator, ScriptedOperator
from vivla.eval.real.safety import RateLoop, SafeRobot, UnsafeActionError
from vivla.eval.real.session import Session, SessionError

EXAMPLE = Path(__file__).parents[2] / "configs" / "real_robot.example.yaml"


class FakeClock:
    def __init__(self):
        self.t, self.sleeps = 0.0, []

    def now(self):
        return self.t

    def sleep(self, s):
        self.sleeps.append(s)
        self.t += s


class FakeRobot:
    """Records every call in ``log``; each apply takes ``step_s`` on the fake clock."""

    def __init__(self, log=None, clock=None, step_s=0.01, interrupt_at=None):
        self.log = log if log is not None else []
        self.clock, self.step_s, self.interrupt_at = clock, step_s, interrupt_at
        self.applied, self.t = [], 0

    def connect(self):
        self.log.append("connect")

    def observe(self):
        return {"images": {"agentview": np.full((8, 8, 3), self.t % 256, np.uint8)},
                "state": np.full(8, self.t, np.float32)}

    def apply(self, action):
        if self.interrupt_at is not None and len(self.applied) == self.interrupt_at:
            raise KeyboardInterrupt  # Ctrl-C arriving while the command is sent
        self.log.append("apply")
        self.applied.append(np.array(action))
        self.t += 1
        if self.clock is not None:
            self.clock.t += self.step_s

    def home(self):
        self.log.append("home")

    def stop(self):
        self.log.append("stop")

    def close(self):
        self.log.append("close")


class ConstPolicy:
    def __init__(self, action, chunk=2):
        self.action, self.chunk, self.resets = np.asarray(action, np.float32), chunk, []

    def reset(self, slot, video, instruction):
        self.resets.append((slot, video.shape, instruction))

    def act(self, observations):
        return {s: np.repeat(self.action[None], self.chunk, 0) for s in observations}


class LoggingOperator(ScriptedOperator):
    def __init__(self, log, **kw):
        super().__init__(**kw)
        self.events = log

    def prepare(self, trial):
        self.events.append(f"prepare {trial.key}")
        return super().prepare(trial)

    def judge(self, trial):
        self.events.append(f"judge {trial.key}")
        return super().judge(trial)


def _cfg(tmp_path, trials=2, max_steps=4, tasks=None, **kw):
    video = tmp_path / "human.npy"
    tmp_path.mkdir(parents=True, exist_ok=True)
    if not video.exists():
        np.save(video, np.zeros((3, 8, 8, 3), np.uint8))
    tasks = tasks or [{"name": "flip", "instruction": "flip the block", "split": "seen",
                       "video": "human.npy"},
                      {"name": "stack", "instruction": "stack the blocks", "split": "unseen",
                       "video": "human.npy"}]
    # The sim backend needs a LIBERO task per task; the fake robot never reads it.
    tasks = [{**t, "sim": {"suite": "libero_object", "task_index": 0}} for t in tasks]
    return RealRobotParams.model_validate({"backend": "sim", "tasks": tasks,
                                           "trials_per_task": trials, "max_steps": max_steps,
                                           "output": "session", **kw})


def _run(tmp_path, cfg, policy=None, operator=None, robot=None, clock=None):
    clock = clock or FakeClock()
    robot = robot or FakeRobot(clock=clock)
    policy = policy or ConstPolicy([0.1] * 6 + [1.0])
    operator = operator or ScriptedOperator(verdicts=[True, False])
    return Session(cfg, tmp_path, policy, robot, operator, clock=clock).run(), robot


# -- safety layer and control rate -------------------------------------------------------------


def test_safety_layer_clips_to_the_bounds_and_limits_the_change():
    robot = FakeRobot()
    safe = SafeRobot(robot, low=[-0.5] * 6 + [-1], high=[0.5] * 6 + [1], max_arm_delta=0.3)
    safe.apply([1, -1, 0.2, 0, 0, 0, 1])
    safe.apply([-1, 1, 0.2, 0, 0, 0, -1])
    np.testing.assert_allclose(robot.applied[0], [0.5, -0.5, 0.2, 0, 0, 0, 1])
    # arm components move at most 0.3 per step; the gripper is not limited
    np.testing.assert_allclose(robot.applied[1], [0.2, -0.2, 0.2, 0, 0, 0, -1])
    assert (safe.clipped_steps, safe.limited_steps) == (2, 1)
    grip = SafeRobot(robot, low=[-1] * 7, high=[1] * 7, max_gripper_delta=0.5)
    grip.apply([0, 0, 0, 0, 0, 0, 1])
    grip.apply([1, 0, 0, 0, 0, 0, -1])  # the arm is not limited; the gripper moves 0.5
    np.testing.assert_allclose(robot.applied[3], [1, 0, 0, 0, 0, 0, 0.5])
    grip.home()  # after homing the next command is not limited by the one before
    grip.apply([0, 0, 0, 0, 0, 0, -1])
    assert robot.applied[4][6] == -1


def test_safety_layer_rejects_a_non_finite_action_and_stops_the_robot():
    robot = FakeRobot()
    safe = SafeRobot(robot, low=[-1] * 7, high=[1] * 7)
    with pytest.raises(UnsafeActionError, match=r"non-finite action component\(s\) \[2\]"):
        safe.apply([0, 0, np.nan, 0, 0, 0, 1])
    assert robot.log == ["stop"] and robot.applied == []


def test_rate_loop_sleeps_to_the_deadline_and_counts_overruns():
    clock = FakeClock()
    loop = RateLoop(10.0, clock, tolerance_s=0.002)
    loop.start()
    for work in (0.04, 0.25, 0.04, 0.11, 0.101):  # 2nd, 4th: > 100 ms; 5th: within 2 ms
        clock.t += work
        loop.wait()
    assert loop.stats.ticks == 5 and loop.stats.overruns == 2
    assert loop.stats.max_late_s == pytest.approx(0.15)
    # on time: sleep to the deadline; after an overrun the schedule restarts from then
    assert clock.sleeps == pytest.approx([0.06, 0.06])


# -- sessions on a fake robot ------------------------------------------------------------------


def test_session_writes_records_rollouts_and_follows_the_trial_protocol(tmp_path):
    log = []
    clock = FakeClock()
    robot = FakeRobot(log, clock, step_s=0.08)  # slower than 20 Hz: every tick is late
    operator = LoggingOperator(log, verdicts=[True, False])
    policy = ConstPolicy([2.0] * 6 + [1.0])    # out of bounds: clipped
    records, _ = _run(tmp_path, _cfg(tmp_path), policy, operator, robot, clock)
    assert [r.status for r in records.values()] == ["success", "failure", "success", "failure"]
    r = records["flip-i00"]
    assert (r.steps, r.split, r.clipped_steps, r.overruns) == (4, "seen", 4, 4)
    assert policy.resets[0] == (0, (3, 8, 8, 3), "flip the block")
    # per trial: prepare, the steps, then stop and home before the verdict
    first = log[log.index("prepare flip-i00"):log.index("prepare flip-i01")]
    assert first == ["prepare flip-i00", "apply", "apply", "apply", "apply", "stop", "home",
                     "judge flip-i00"]
    assert log[-2:] == ["stop", "close"]
    on_disk = json.loads((tmp_path / "session/trials/stack-i01.json").read_text())
    assert on_disk["status"] == "failure" and "step limit 4" in on_disk["reason"]
    store = EpisodeStore(tmp_path / "session/rollouts")
    assert len(store) == 4 and store.tasks == ["flip the block", "stack the blocks"]
    ep = store.load_episode(0)
    np.testing.assert_allclose(ep.action, [[1.0] * 7] * 4)  # what the robot executed
    assert ep.state[:, 0].tolist() == [0, 1, 2, 3] and ep.success and ep.split == "seen"


def test_report_places_each_task_in_its_split_column(tmp_path):
    from vivla.eval.real.report import write_report

    records, _ = _run(tmp_path, _cfg(tmp_path))
    metrics = write_report(records.values(), tmp_path / "report", "const")
    assert metrics["averages"]["seen"]["success_rate"] == 0.5
    assert metrics["tasks"]["stack"]["successes"] == 1
    table = (tmp_path / "report/table.md").read_text()
    assert "| flip | flip the block | 0.50 (1/2) [0.09, 0.91] |  |" in table
    assert "| stack | stack the blocks |  | 0.50 (1/2) [0.09, 0.91] |" in table
    assert "| **Average** | | 0.50 (1/2) [0.09, 0.91] | 0.50 (1/2) [0.09, 0.91] |" in table
    assert (tmp_path / "report/success.png").read_bytes()[:4] == b"\x89PNG"


def test_nan_action_ends_the_trial_as_an_error_and_the_session_goes_on(tmp_path):
    class NanOnce(ConstPolicy):
        def act(self, observations):
            out = super().act(observations)
            if len(self.resets) == 1:
                out[0][1, 3] = np.nan  # second action of the first trial
            return out

    log = []
    robot = FakeRobot(log)
    records, _ = _run(tmp_path, _cfg(tmp_path, trials=2), NanOnce([0.0] * 7), robot=robot)
    r = records["flip-i00"]
    assert r.status == "error" and r.steps == 1 and "non-finite" in r.reason and "[3]" in r.reason
    assert log[:4] == ["connect", "apply", "stop", "stop"]  # the safety layer stopped it first
    assert records["flip-i01"].status == "success"  # the next trial ran


def test_operator_skips_and_ends_trials(tmp_path):
    operator = ScriptedOperator(verdicts=[True, None], prepared=[False, True], end_after=2)
    records, _ = _run(tmp_path, _cfg(tmp_path, trials=2), operator=operator)
    assert records["flip-i00"].status == "skipped" and records["flip-i00"].steps == 0
    assert (records["flip-i01"].status, records["flip-i01"].steps) == ("success", 2)
    assert records["stack-i01"].status == "skipped"
    assert "no verdict (ended by the operator at step 2)" in records["stack-i01"].reason


def test_interrupted_session_resumes_at_the_first_missing_trial(tmp_path):
    full, _ = _run(tmp_path / "a", _cfg(tmp_path / "a", trials=2),
                   RandomPolicy(chunk_size=3, seed=1))

    class Interrupt(ScriptedOperator):
        def prepare(self, trial):
            if trial.key == "stack-i00":
                raise KeyboardInterrupt
            return super().prepare(trial)

    b = tmp_path / "b"
    cfg = _cfg(b, trials=2)
    with pytest.raises(KeyboardInterrupt):
        _run(b, cfg, RandomPolicy(chunk_size=3, seed=1), Interrupt(verdicts=[True, False]))
    assert sorted(p.stem for p in (b / "session/trials").glob("*.json")) == ["flip-i00",
                                                                             "flip-i01"]
    operator = ScriptedOperator(verdicts=[True, False])
    resumed, _ = _run(b, cfg, RandomPolicy(chunk_size=3, seed=1), operator)
    assert [k for w, k in operator.log if w == "prepare"] == ["stack-i00", "stack-i01"]
    assert {k: r.outcome() for k, r in resumed.items()} == {k: r.outcome()
                                                           for k, r in full.items()}
    ours, theirs = EpisodeStore(b / "session/rollouts"), EpisodeStore(tmp_path / "a/session/rollouts")
    for i in range(4):
        np.testing.assert_array_equal(ours.load_episode(i).action, theirs.load_episode(i).action)


def test_ctrl_c_in_a_trial_stops_the_robot_before_anything_else(tmp_path):
    log = []
    robot = FakeRobot(log, interrupt_at=6)  # during trial 2 (4 steps each)
    operator = LoggingOperator(log)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, _cfg(tmp_path), operator=operator, robot=robot)
    after = log[log.index("prepare flip-i01"):]
    assert after == ["prepare flip-i01", "apply", "apply", "stop", "stop", "close"]  # no home
    assert [p.stem for p in (tmp_path / "session/trials").glob("*.json")] == ["flip-i00"]


def test_a_changed_session_refuses_the_folder_of_the_old_one(tmp_path):
    _run(tmp_path, _cfg(tmp_path, trials=1))
    with pytest.raises(SessionError, match="holds trials of another session"):
        _run(tmp_path, _cfg(tmp_path, trials=1, max_steps=9))
    records, _ = _run(tmp_path, _cfg(tmp_path, trials=2))  # more trials extend it
    assert len(records) == 4 and len(EpisodeStore(tmp_path / "session/rollouts")) == 4


def test_missing_video_is_named_before_the_robot_moves(tmp_path):
    cfg = _cfg(tmp_path, tasks=[{"name": "x", "instruction": "do x", "split": "seen",
                                 "video": "nope.mp4"}])
    robot = FakeRobot()
    with pytest.raises(SessionError, match=r"tasks\[x\]\.video: .*nope.mp4 does not exist"):
        _run(tmp_path, cfg, robot=robot)
    assert robot.log == []


def test_expert_video_from_a_store_by_embodiment(tmp_path):
    from tests.latent.squares import square_episode
    from vivla.data.store import EpisodeStoreWriter
    from vivla.eval.real.config import RealTaskParams
    from vivla.eval.real.session import load_video

    writer = EpisodeStoreWriter(tmp_path / "demos", fps=20)
    for robot in ("Panda", "UR5e"):
        writer.add(square_episode("move the square left", robot, 0), f"e-{robot}")
    writer.finalize()
    store = EpisodeStore(tmp_path / "demos")

    def task(**kw):
        return RealTaskParams(name="left", instruction="move the square left", split="unseen",
                              store="demos", **kw)

    video = load_video(task(expert_embodiment="UR5e"), tmp_path)
    ur5e = [i for i, ep in enumerate(store.episodes) if ep["vivla/embodiment"] == "UR5e"][0]
    np.testing.assert_array_equal(
        video, store.read_frames(ur5e, "observation.images.agentview"))
    with pytest.raises(SessionError, match=r"tasks\[left\]\.expert_embodiment: .*no Human"):
        load_video(task(expert_embodiment="Human"), tmp_path)
    with pytest.raises(ValueError, match="exactly one of `episode`"):
        task(episode=0, expert_embodiment="UR5e")


def test_console_operator_prompts(tmp_path):
    answers = iter(["", "s", "maybe", "y", "n", "u"])
    op = ConsoleOperator(input_fn=lambda _: next(answers), print_fn=lambda *a: None)

    trial = type("Trial", (), {"key": "t-i00", "trial": 0, "task": _cfg(tmp_path).tasks[0]})
    assert op.prepare(trial) is True and op.prepare(trial) is False
    assert [op.judge(trial), op.judge(trial), op.judge(trial)] == [True, False, None]


# -- the session file and the command line -----------------------------------------------------


def test_bad_session_file_names_the_file_and_field(tmp_path, capsys):
    path = tmp_path / "s.yaml"
    path.write_text("tasks:\n  - {name: a, instruction: do a, split: seen, video: a.mp4}\n"
                    "trials_per_task: 0\ncontrol_hz_: 20\n")
    with pytest.raises(ParamsError) as err:
        load_session(path)
    msg = str(err.value)
    assert str(path) in msg and "'trials_per_task'" in msg
    assert "unknown key 'control_hz_' (did you mean 'control_hz'?)" in msg
    assert main(["robot", "run", str(path), "--policy", "random"]) == 2
    assert "trials_per_task" in capsys.readouterr().err
    path.write_text("tasks:\n  - {name: a, instruction: do a, split: seen, video: a.mp4}\n")
    with pytest.raises(ParamsError, match=r"backend 'sim' needs `sim`.*\['a'\]"):
        load_session(path)


def test_example_session_file_validates():
    cfg = load_session(EXAMPLE)
    assert cfg.backend == "sim" and cfg.trials_per_task == 10
    assert {t.split for t in cfg.tasks} == {"seen", "unseen"}
    assert all(t.sim.suite == "libero_object" for t in cfg.tasks)


def test_session_file_run_and_report_keep_the_policy_and_task_order(tmp_path):
    from vivla.eval.real.run import report_folder, run_session_file

    np.save(tmp_path / "v.npy", np.zeros((2, 8, 8, 3), np.uint8))
    path = tmp_path / "s.yaml"
    path.write_text("max_steps: 3\ntrials_per_task: 1\noutput: out\ntracking: {enabled: false}\n"
                    "tasks:\n" + "".join(
                        f"  - {{name: {n}, instruction: do {n}, split: {s}, video: v.npy, "
                        "sim: {suite: libero_object, task_index: 0}}\n"
                        for n, s in (("zeta", "seen"), ("alpha", "unseen"))))
    metrics = run_session_file(path, tmp_path, "random", robot=FakeRobot(),
                               operator=ScriptedOperator(verdicts=[True]), clock=FakeClock())
    assert metrics["policy"] == "random" and list(metrics["tasks"]) == ["zeta", "alpha"]
    again = report_folder(tmp_path / "out")  # records are read in file-name order
    assert again["policy"] == "random" and list(again["tasks"]) == ["zeta", "alpha"]
    assert again["averages"] == metrics["averages"]


@pytest.mark.sim
def test_cli_session_on_the_simulator_with_mlflow(tmp_path, capsys):
    import mlflow

    np.save(tmp_path / "video.npy", np.zeros((2, 16, 16, 3), np.uint8))
    cfg = tmp_path / "session.yaml"
    cfg.write_text(
        "control_hz: 1000\nmax_steps: 6\ntrials_per_task: 2\noutput: out\n"
        "sim: {sim: {image_size: 32, cameras: [agentview], settle_steps: 1}}\n"
        "tracking: {tracking_uri: 'sqlite:///mlruns.db'}\n"
        "tasks:\n  - {name: soup, instruction: pick up the alphabet soup and place it in the "
        "basket, split: unseen, video: video.npy, sim: {suite: libero_object, task_index: 0}}\n")
    assert main(["--root", str(tmp_path), "robot", "run", str(cfg), "--policy", "random"]) == 0
    records = sorted((tmp_path / "out/trials").glob("*.json"))
    recs = [json.loads(p.read_text()) for p in records]
    assert [r["status"] for r in recs] == ["failure", "failure"]  # random: LIBERO says no
    assert [r["init_state_index"] for r in recs] == [0, 1] and recs[0]["steps"] == 6
    store = EpisodeStore(tmp_path / "out/rollouts")
    ep = store.load_episode(1)
    assert ep.frames["observation.images.agentview"].shape == (6, 32, 32, 3)
    assert ep.suite == "libero_object" and ep.init_state_index == 1 and ep.split == "unseen"
    metrics = json.loads((tmp_path / "out/report/metrics.json").read_text())
    assert metrics["averages"]["unseen"]["trials"] == 2 and metrics["policy"] == "random"
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlruns.db")
    run = client.search_runs([client.get_experiment_by_name("vivla").experiment_id])[0]
    assert run.data.tags["vivla.stage"] == "real_robot"
    assert run.data.metrics["tasks.soup.success_rate"] == 0.0
    assert run.data.params["max_steps"] == "6"
    capsys.readouterr()
    (tmp_path / "out/report/table.md").unlink()
    assert main(["robot", "report", str(tmp_path / "out")]) == 0
    assert "| soup |" in (tmp_path / "out/report/table.md").read_text()
