"""Fixtures shared by the flow tests."""

import pytest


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
