"""A synthetic human demonstration converted and executed by a Panda in its LIBERO scene."""

import numpy as np
import pytest

from vivla.config import Human2RobotParams
from vivla.human2robot.convert import convert
from vivla.human2robot.demo_format import read_human_demo

pytestmark = pytest.mark.sim


def test_the_panda_does_the_task_the_hand_showed(soup_demo):
    from vivla.sim.env import EnvSpec, LiberoEnv

    folder, _, _ = soup_demo
    demo = read_human_demo(folder)
    with LiberoEnv(EnvSpec("libero_object", 0, image_size=64, cameras=("agentview",))) as env:
        conv = convert(demo, env, Human2RobotParams(), np.random.default_rng(0), seed=1)
    report = conv.report(demo)
    assert report["success"], report
    assert report["grasped_object_correct"] and report["target_object"] == "basket_1"
    assert abs(report["contact_start_error"]) <= 3 and abs(report["contact_end_error"]) <= 3
    assert report["gripper_position_error_m"] < 0.005 and report["gripper_rotation_error_deg"] < 6
    assert conv.execution.frames["agentview"].shape[1:] == (64, 64, 3)
    assert len(conv.execution.actions) == len(conv.execution.states) >= demo.length


def test_a_demo_of_another_scene_is_refused(soup_demo):
    from vivla.sim.env import EnvSpec, LiberoEnv

    _, demo, _ = soup_demo
    with LiberoEnv(EnvSpec("libero_object", 1, image_size=64, cameras=("agentview",))) as env, \
            pytest.raises(ValueError, match="recorded in libero_object task 0, the environment "
                                            "is libero_object task 1"):
        convert(demo, env, Human2RobotParams(), np.random.default_rng(0), seed=1)
