"""Articulation skills and goal chaining of the scripted demonstrator (need the LIBERO simulator).

One libero_goal scene serves every test: its goal is swapped for the predicate
under test (LIBERO's success check reads the same goal), and each test runs one
short episode with 64 px images.
"""

from __future__ import annotations

import numpy as np
import pytest

from vivla.config import DemoNoiseParams

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    from vivla.sim.env import EnvSpec, LiberoEnv

    e = LiberoEnv(EnvSpec("libero_goal", 0, image_size=64))   # open the middle drawer
    yield e
    e.close()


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
    from vivla.sim.demonstrator import ScriptedDemonstrator, run_demo

    r = run_demo(env, ScriptedDemonstrator(env, rng=np.random.default_rng(0)),
                 init_state_index=0, seed=0, max_steps=300)
    assert r.success
    assert env.robosuite_env.object_states_dict["wooden_cabinet_1_middle_region"].is_open()


def test_turns_on_the_stove(env, monkeypatch):
    from vivla.sim.demonstrator import ScriptedDemonstrator

    _with_goal(env, monkeypatch, [["turnon", "flat_stove_1"]])
    steps = _run(env, ScriptedDemonstrator(env, rng=np.random.default_rng(1)), 200)
    assert steps is not None and env.robosuite_env.object_states_dict["flat_stove_1"].turn_on()


def test_closes_an_open_drawer(env, monkeypatch):
    from vivla.sim.demonstrator import ScriptedDemonstrator

    def pull_out_top_drawer(e):
        sim = e.sim
        sim.data.qpos[sim.model.get_joint_qpos_addr("wooden_cabinet_1_top_level")] = -0.15
        sim.forward()

    region = "wooden_cabinet_1_top_region"
    _with_goal(env, monkeypatch, [["close", region]])
    steps = _run(env, ScriptedDemonstrator(env, rng=np.random.default_rng(2)), 200,
                 prepare=pull_out_top_drawer)
    assert steps is not None and env.robosuite_env.object_states_dict[region].is_close()


def test_goals_are_chained_open_first_close_last(env, monkeypatch):
    """Listed close-first, the plan still opens the drawer, fills it, then closes it."""
    from vivla.sim.demonstrator import EpisodeParams, PlanContext, Scene, plan_goal

    region = "wooden_cabinet_1_top_region"
    env.reset(init_state_index=0, seed=0)
    ctx = PlanContext(Scene(env), EpisodeParams(1.0, np.random.default_rng(3), DemoNoiseParams()))
    plan = plan_goal(ctx, [["close", region], ["in", "akita_black_bowl_1", region]])
    first_phases = [next(iter(make())).name for make in plan]
    # (The bowl may first be moved out of the open drawer's way: one more pick in front.)
    assert first_phases[-3:] == ["to_handle", "approach", "above_handle"]
