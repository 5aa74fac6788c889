"""Articulation skills of the scripted demonstrator: drawers, knobs, doors (need the LIBERO
simulator).

Every test runs one short episode, its goal swapped for the predicate under test: in the
shared libero_goal scene, or libero_10's scenes (the microwave, the bottom drawer).
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim


@pytest.fixture
def env(goal_env):
    return goal_env


def _with_goal(env, monkeypatch, goal):
    problem = dict(env.robosuite_env.parsed_problem, goal_state=goal)
    monkeypatch.setattr(env.robosuite_env, "parsed_problem", problem)


def _run(env, demo, max_steps, prepare=None) -> int | None:
    """Reset to init state 0, optionally change the scene, run until LIBERO reports success."""
    env.reset(init_state_index=0, seed=0, settle_steps=10)
    if prepare is not None:
        prepare(env)
    demo.reset()
    for t in range(max_steps):
        _, success = env.step(demo.act())
        if success:
            return t + 1
    return None


def test_opens_the_middle_drawer(env):
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    r = run_demo(env, ScriptedDemonstrator(env, rng=np.random.default_rng(0)),
                 init_state_index=0, seed=0, max_steps=300)
    assert r.success
    assert env.robosuite_env.object_states_dict["wooden_cabinet_1_middle_region"].is_open()


def test_the_ur5e_grasps_a_handle_below_level_with_its_fingers_narrowed():
    """libero_goal task 0 with the UR5e, the demos stage's attempt 3 (init state 3). Level, the
    hand's reach stopped 2.8 cm short of the bar with the forearm on the Robotiq's knuckle (the
    wrist's singular pose; 0/10 in the coverage run); tilted with the fingers open, the upper
    fingertip met the drawer above; at the level grasp's depth only that fingertip held the
    bar's top and slid off (attempts 3 and 8)."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    seed = attempt_seed(0, "libero_goal", 0, 3, "UR5e")
    with LiberoEnv(EnvSpec("libero_goal", 0, robot="UR5e", cameras=(), image_size=32)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=3, seed=seed, max_steps=400,
                          post_success_steps=30)
        assert result.success and env.check_success() and not demo.ctx.failures
        assert "narrow_grip" in [name for name, _, _ in demo.phase_log]


def test_turns_on_the_stove(env, monkeypatch):
    from vivla.sim.scripted import ScriptedDemonstrator

    _with_goal(env, monkeypatch, [["turnon", "flat_stove_1"]])
    steps = _run(env, ScriptedDemonstrator(env, rng=np.random.default_rng(1)), 200)
    assert steps is not None and env.robosuite_env.object_states_dict["flat_stove_1"].turn_on()


def test_leaves_a_stove_that_is_already_on_alone(env, monkeypatch):
    """Some of libero_10/8's initial states have the knob at 1.14 rad, inside LIBERO's turn-on
    range [0.5, 2.1]: aiming just past the range's near end twisted it down to 0.39, off."""
    from vivla.sim.scripted import ScriptedDemonstrator
    from vivla.sim.scripted.primitives.articulation import articulation, turn_knob
    from vivla.sim.scripted.scene import Scene

    _with_goal(env, monkeypatch, [["turnon", "flat_stove_1"]])
    env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(env)
    knob = articulation(scene, "flat_stove_1")
    scene.data.qpos[scene.model.jnt_qposadr[knob.joint]] = 1.138
    env.sim.forward()
    assert env.robosuite_env.object_states_dict["flat_stove_1"].turn_on()
    demo = ScriptedDemonstrator(env, rng=np.random.default_rng(1))
    demo.reset()
    assert list(turn_knob(demo.ctx, knob)) == []


def test_closes_an_open_drawer(env, monkeypatch):
    from vivla.sim.scripted import ScriptedDemonstrator

    def pull_out_top_drawer(e):
        sim = e.sim
        sim.data.qpos[sim.model.get_joint_qpos_addr("wooden_cabinet_1_top_level")] = -0.15
        sim.forward()

    region = "wooden_cabinet_1_top_region"
    _with_goal(env, monkeypatch, [["close", region]])
    steps = _run(env, ScriptedDemonstrator(env, rng=np.random.default_rng(2)), 200,
                 prepare=pull_out_top_drawer)
    assert steps is not None and env.robosuite_env.object_states_dict[region].is_close()


def test_swings_the_microwave_door_shut(monkeypatch):
    """libero_10 task 9 starts with the microwave open; its goal cut to the door alone."""
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator

    with LiberoEnv(EnvSpec("libero_10", 9, cameras=("agentview",), image_size=64)) as env:
        microwave = env.robosuite_env.object_states_dict["microwave_1"]
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        assert microwave.is_open()
        _with_goal(env, monkeypatch, [["close", "microwave_1"]])
        steps = _run(env, ScriptedDemonstrator(env, rng=np.random.default_rng(3)), 250)
        assert steps is not None and microwave.is_close()


def test_closes_the_bottom_drawer_without_the_forearm_meeting_the_cabinet(monkeypatch):
    """libero_10 task 3 starts with the bottom drawer open; its goal cut to closing it. With
    the hand pointing straight down the Panda's forearm met the cabinet's front with the
    drawer 4.5 cm short of shut; leaning into the push, the fingers leading, it closes."""
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator

    region = "white_cabinet_1_bottom_region"
    with LiberoEnv(EnvSpec("libero_10", 3, cameras=("agentview",), image_size=64)) as env:
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        assert not env.robosuite_env.object_states_dict[region].is_close()
        _with_goal(env, monkeypatch, [["close", region]])
        steps = _run(env, ScriptedDemonstrator(env, rng=np.random.default_rng(5)), 250)
        assert steps is not None and env.robosuite_env.object_states_dict[region].is_close()
