import numpy as np
import pytest


@pytest.fixture(scope="session")
def soup_demo(tmp_path_factory):
    """A synthetic human demonstration of libero_object task 0 from init state 10, written
    to a demo folder: (folder, the demo in memory, whether its scripted run succeeded)."""
    from vivla.config import SyntheticHumanParams
    from vivla.human2robot.demo_format import write_human_demo
    from vivla.human2robot.synthetic import record_human_demo
    from vivla.sim.env import EnvSpec, LiberoEnv

    with LiberoEnv(EnvSpec("libero_object", 0, image_size=64, cameras=("agentview",))) as env:
        demo, ok = record_human_demo(env, 10, 1, SyntheticHumanParams(), np.random.default_rng(0))
    folder = write_human_demo(tmp_path_factory.mktemp("human") / "soup", demo)
    return folder, demo, ok
