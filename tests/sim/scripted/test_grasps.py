"""Grasp choices that need a scene (the LIBERO simulator)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def test_a_mugs_handle_is_pinched_across_and_a_bowl_has_none(microwave_env, goal_env):
    """libero_10/9's yellow and white mug stands with its handle towards the robot's right
    (world -y); the fingers close across the handle, along world x. A bowl's rim is a ring of
    geoms equally far out: no handle."""
    from vivla.sim.scripted.grasps import HANDLE_GRIP_DOWN, handle_grasp
    from vivla.sim.scripted.scene import Scene

    microwave_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(microwave_env)
    grasp, point, outward = handle_grasp(scene, "white_yellow_mug_1")
    assert outward @ np.array([0.0, -1.0, 0.0]) > 0.99
    assert abs(np.cos(grasp.yaw)) > 0.99                  # closing along world x
    mug = scene.world_box("white_yellow_mug_1")
    origin = scene.body_pose("white_yellow_mug_1")[0]
    assert point[1] < origin[1] - 0.05                    # out on the handle, not at the cup
    assert mug.hi[2] - 0.02 - HANDLE_GRIP_DOWN < point[2] < mug.hi[2]
    assert grasp.width < 0.03

    goal_env.reset(init_state_index=0, seed=0, settle_steps=10)
    assert handle_grasp(Scene(goal_env), "akita_black_bowl_1") is None
