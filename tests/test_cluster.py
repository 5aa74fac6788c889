"""vivla.cluster: jobs as Ray tasks on a local Ray of 2 CPUs, as run_jobs runs them."""

import time

import pytest

from tests.conftest import killed_once_job
from vivla.cluster import ClusterError, ray_session, run_jobs_on_ray
from vivla.config import ClusterParams
from vivla.sim.workers import run_jobs

RAY = ClusterParams(backend="ray", num_cpus=2)


@pytest.fixture(scope="module")
def local_ray():
    with ray_session(RAY) as ray:
        yield ray


def _square(x):
    return x * x


def _fail(x):
    if x == 2:
        raise RuntimeError("job 2 broke")
    return x


def test_jobs_on_ray_give_what_local_workers_give(local_ray):
    ray_results = dict(run_jobs(_square, range(6), workers=2, cluster=RAY))
    assert ray_results == dict(run_jobs(_square, range(6), workers=1))


def test_a_failing_job_stops_the_run_with_its_own_error(local_ray):
    with pytest.raises(RuntimeError, match="job 2 broke"):
        list(run_jobs_on_ray(_fail, range(4), 2, RAY))


def test_a_killed_worker_reruns_its_job_and_each_result_comes_once(local_ray, tmp_path, kill_on_signal):
    results = list(run_jobs_on_ray(killed_once_job, [(str(tmp_path), x) for x in range(3)], 2, RAY))
    assert kill_on_signal, "the worker never told its pid"
    assert sorted(r for _, r in results) == [0, 10, 20]   # every job once
    assert (tmp_path / "runs-1").read_text() == "xx"      # the killed one ran again
    assert (tmp_path / "runs-0").read_text() == "x"


def test_a_local_ray_size_beside_an_address_is_refused():
    with pytest.raises(ClusterError, match="cluster.num_cpus sizes a local Ray"):
        with ray_session(ClusterParams(backend="ray", address="auto", num_cpus=2)):
            pass


def _sleep_past(seconds):
    from vivla.sim.workers import JobTimeout, time_limit

    try:
        with time_limit(seconds, "the nap"):
            time.sleep(30)
    except JobTimeout as err:
        return str(err)
    return "not stopped"


def test_a_job_on_ray_can_limit_its_steps_in_time(local_ray):
    """Ray runs a task in its worker's main thread, where SIGALRM reaches it."""
    assert dict(run_jobs_on_ray(_sleep_past, [0.5], 1, RAY)) == {0.5: "the nap timed out after 0.5 s"}
