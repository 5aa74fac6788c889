"""Simulator scenes shared by the scripted-demonstrator tests (built once per session: a
LIBERO scene takes a while on CPU). Small images: the tests are about control, rendering
only has to work."""

import pytest


@pytest.fixture(scope="session")
def object_env():
    from vivla.sim.env import EnvSpec, LiberoEnv

    e = LiberoEnv(EnvSpec("libero_object", 0, image_size=64))
    yield e
    e.close()


@pytest.fixture(scope="session")
def goal_env():
    """One libero_goal scene (task 0: open the middle drawer); tests swap its goal for the
    predicate under test (LIBERO's success check reads the same goal)."""
    from vivla.sim.env import EnvSpec, LiberoEnv

    e = LiberoEnv(EnvSpec("libero_goal", 0, image_size=64))
    yield e
    e.close()


@pytest.fixture(scope="session")
def spatial_env():
    """libero_spatial task 1 (the black bowl next to the ramekin, on the robot's left)."""
    from vivla.sim.env import EnvSpec, LiberoEnv

    e = LiberoEnv(EnvSpec("libero_spatial", 1, image_size=64))
    yield e
    e.close()


@pytest.fixture(scope="session")
def microwave_env():
    """libero_10 task 9: the yellow and white mug into the open microwave, then close it."""
    from vivla.sim.env import EnvSpec, LiberoEnv

    e = LiberoEnv(EnvSpec("libero_10", 9, cameras=(), image_size=32))
    yield e
    e.close()
