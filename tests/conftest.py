"""Fixtures and jobs shared by the tests (flows, workers, Ray)."""

import pytest


def pytest_collection_modifyitems(config, items):
    """Tests that declare a longer timeout than the suite's default run first.

    pytest-xdist's worksteal gives each worker a contiguous share of the collection and
    steals from a share's end. Collected last, the ablation sweep (2634 s) started 1551 s
    into the suite and ran alone for its last ~29 min, the other worker idle (4195 s in all,
    b125602); first, it runs beside the rest."""
    default = config.getoption("timeout", None) or 0

    def declared_timeout(item) -> float:
        marker = item.get_closest_marker("timeout")
        if marker is None:
            return default
        return marker.kwargs.get("timeout", marker.args[0] if marker.args else default)

    items.sort(key=declared_timeout, reverse=True)   # stable: the others keep their order


@pytest.fixture(scope="module")
def prefect_server():
    """A temporary Prefect server with its own database, one per test module.

    Without it every flow test starts Prefect's ephemeral server on the same PREFECT_HOME
    database; two xdist workers doing so at once contend for the SQLite file while it
    migrates, and on loaded cores one of them timed out connecting (CI, stop 23)."""
    from prefect.testing.utilities import prefect_test_harness

    # None: wait as long as PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS (flows/ sets 120 s)
    with prefect_test_harness(server_startup_timeout=None):
        yield


def write_pid(folder) -> None:
    """Tell ``kill_on_signal`` this process's pid (atomically: it polls for the file)."""
    import os
    from pathlib import Path

    tmp = Path(folder, "pid.tmp")
    tmp.write_text(str(os.getpid()))
    os.replace(tmp, Path(folder, "pid"))


def killed_once_job(args):
    """A job for ``kill_on_signal``: job 1 tells its pid and waits to be killed, the first
    time it runs; every job counts its runs in ``runs-<x>``. Returns ``10 * x``."""
    import time
    from pathlib import Path

    folder, x = args
    runs = Path(folder, f"runs-{x}")
    runs.write_text(runs.read_text() + "x" if runs.exists() else "x")
    if x == 1 and len(runs.read_text()) == 1:
        write_pid(folder)
        time.sleep(120)
    return x * 10


@pytest.fixture
def kill_on_signal(tmp_path):
    """A thread that SIGKILLs the process whose pid a job writes to ``tmp_path / "pid"`` (a
    lost worker, as a dead node or the OOM killer leaves it). Yields a list that holds True
    once it has killed; the test joins the thread when the fixture ends."""
    import os
    import signal
    import threading
    import time

    killed: list[bool] = []

    def kill_when_told():
        deadline = time.monotonic() + 120
        while not (tmp_path / "pid").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        if (tmp_path / "pid").exists():
            os.kill(int((tmp_path / "pid").read_text()), signal.SIGKILL)
            killed.append(True)

    thread = threading.Thread(target=kill_when_told, daemon=True)
    thread.start()
    yield killed
    thread.join(timeout=1)
