import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import killed_once_job
from vivla.config import ClusterParams
from vivla.sim.env import EnvSpec
from vivla.sim.workers import JobTimeout, LostWorkerError, cached_env, run_jobs, time_limit


def _square(x):
    return x * x, os.getpid()


def _fail(x):
    if x == 2:
        raise RuntimeError("job 2 broke")
    return x


def test_jobs_run_in_worker_processes():
    results = dict(run_jobs(_square, range(6), workers=2))
    assert {k: v[0] for k, v in results.items()} == {i: i * i for i in range(6)}
    assert os.getpid() not in {pid for _, pid in results.values()}


def test_one_worker_runs_in_process():
    results = dict(run_jobs(_square, [3], workers=1))
    assert results[3] == (9, os.getpid())


def test_a_failing_job_stops_the_run():
    with pytest.raises(RuntimeError, match="job 2 broke"):
        list(run_jobs(_fail, range(4), workers=2))


def test_a_killed_worker_reruns_its_job_and_each_result_comes_once(tmp_path, kill_on_signal):
    jobs = [(str(tmp_path), x) for x in range(3)]
    results = list(run_jobs(killed_once_job, jobs, workers=2))
    assert kill_on_signal, "the worker never told its pid"
    assert sorted(r for _, r in results) == [0, 10, 20]   # every job once
    assert (tmp_path / "runs-1").read_text() == "xx"      # the killed one ran again
    assert (tmp_path / "runs-2").read_text() in ("x", "xx")   # in the broken pool, or after it


def test_a_worker_that_dies_past_its_retries_stops_the_run_naming_its_job(tmp_path, kill_on_signal):
    jobs = [(str(tmp_path), x) for x in range(2)]
    with pytest.raises(LostWorkerError, match=r"jobs \[.*, 1\)\] were running in a pool whose worker"):
        list(run_jobs(killed_once_job, jobs, workers=2, cluster=ClusterParams(lost_worker_retries=0)))


def test_time_limit_stops_a_block_that_runs_past_it_and_leaves_no_alarm():
    t0 = time.perf_counter()
    with pytest.raises(JobTimeout, match="the nap timed out after 0.2 s"):
        with time_limit(0.2, "the nap"):
            time.sleep(10)
    assert time.perf_counter() - t0 < 5
    with time_limit(0.5, "a short step"):
        pass
    time.sleep(0.7)   # the finished block's alarm was cancelled: nothing fires here
    with time_limit(None, "no limit"):
        time.sleep(0.01)


def test_time_limit_keeps_an_outer_timer_and_its_handler():
    fired = []
    previous = signal.signal(signal.SIGALRM, lambda *_: fired.append("outer"))
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.6)
        with time_limit(5.0, "a short step"):
            time.sleep(0.1)
        assert 0 < signal.getitimer(signal.ITIMER_REAL)[0] <= 0.5   # re-armed, not cancelled
        time.sleep(0.8)
        assert fired == ["outer"]
        signal.setitimer(signal.ITIMER_REAL, 0.2)   # an outer deadline before the limit's
        with pytest.raises(JobTimeout):
            with time_limit(0.5, "a long step"):
                time.sleep(3)
        assert fired == ["outer", "outer"]
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_time_limit_refuses_a_thread_it_cannot_interrupt():
    import threading

    errors = []

    def limited():
        try:
            with time_limit(1.0, "a thread's step"):
                pass
        except RuntimeError as err:
            errors.append(str(err))

    thread = threading.Thread(target=limited)
    thread.start()
    thread.join()
    assert errors and "needs the main thread" in errors[0]


def _sleep_and_tell(folder):
    Path(folder, str(os.getpid())).touch()
    time.sleep(120)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()  # a zombie is dead
    except (ProcessLookupError, FileNotFoundError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux's")
def test_workers_exit_when_the_stage_process_dies(tmp_path):
    """Killing a stage must not leave its workers running their jobs (and writing its store)."""
    code = ("from tests.sim.test_workers import _sleep_and_tell\n"
            "from vivla.sim.workers import run_jobs\n"
            f"list(run_jobs(_sleep_and_tell, [{str(tmp_path)!r}] * 2, workers=2))")
    root = Path(__file__).resolve().parents[2]
    stage = subprocess.Popen([sys.executable, "-c", code], cwd=root)
    deadline = time.monotonic() + 60
    while len(list(tmp_path.iterdir())) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    pids = [int(p.name) for p in tmp_path.iterdir()]
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    stage.send_signal(signal.SIGKILL)   # no cleanup at all: the pool cannot stop its workers
    stage.wait()
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(p) for p in pids), "workers outlived the stage process"


def _step_env(task_index):
    env = cached_env(EnvSpec("libero_object", task_index, cameras=("agentview",), image_size=32))
    env.reset(init_state_index=0)
    obs, _ = env.step(np.array([0, 0, 0.5, 0, 0, 0, -1.0]))
    return obs["state"], os.getpid(), id(env) == id(cached_env(env.spec))


@pytest.mark.sim
def test_environments_live_in_workers():
    out = dict(run_jobs(_step_env, [0, 1], workers=2))
    assert all(state.shape == (8,) and cached for state, _, cached in out.values())
