"""Pick and place in the LIBERO simulator: rim grasps and the wrist's joint limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def test_a_grasp_on_the_robots_left_turns_the_hand_the_way_its_wrist_reaches(spatial_env):
    """The bowl on the Panda's left: closing along the rim grasp's yaw as chosen would take
    joint 7 to its limit (where the OSC neither turns the hand nor tracks the position, and
    every attempt ran out of steps above the bowl); half a turn round it stays inside."""
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.grasps import RIM_GRIP_DEPTH, choose_rim_grasp
    from vivla.sim.scripted.scene import WRIST_MARGIN, Scene

    env = spatial_env
    env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(env)
    box = scene.world_box("akita_black_bowl_1")
    grasp, point = choose_rim_grasp(scene, "akita_black_bowl_1", box.hi[2] - RIM_GRIP_DEPTH)
    assert scene.wrist_margin(grasp.yaw, point) < WRIST_MARGIN
    turned = scene.reachable_close_yaw(grasp.yaw, [point])
    assert turned == pytest.approx(grasp.yaw + math.pi)
    assert scene.wrist_margin(turned, point) >= WRIST_MARGIN

    demo = ScriptedDemonstrator(env, rng=np.random.default_rng(0))
    result = run_demo(env, demo, init_state_index=0, seed=0, max_steps=300)
    assert result.success and not demo.ctx.failures


def test_a_grasp_the_wrist_reaches_either_way_keeps_its_yaw(object_env):
    from vivla.sim.scripted.scene import WRIST_MARGIN, Scene

    object_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(object_env)
    here = scene.eef_pos()
    closing = scene.eef_mat()[:, 0]
    yaw = math.atan2(closing[1], closing[0])   # no turn, no swing: the joint stays where it is
    assert scene.wrist_margin(yaw, here) >= WRIST_MARGIN
    assert scene.reachable_close_yaw(yaw, [here]) == yaw
