"""Goal planning of the scripted demonstrator: predicate order and unsupported goals (need the
LIBERO simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from vivla.config import DemoNoiseParams

pytestmark = pytest.mark.sim


def test_goals_are_chained_open_first_close_last(goal_env, monkeypatch):
    """Listed close-first, the plan still opens the drawer, fills it, then closes it."""
    from vivla.sim.scripted import EpisodeParams, PlanContext, Scene, plan_goal

    env = goal_env
    region = "wooden_cabinet_1_top_region"
    env.reset(init_state_index=0, seed=0)
    ctx = PlanContext(Scene(env), EpisodeParams(1.0, np.random.default_rng(3), DemoNoiseParams()))
    plan = plan_goal(ctx, [["close", region], ["in", "akita_black_bowl_1", region]])
    # A primitive reads the scene when it starts, after the one before it: probed now, the
    # closing would find the drawer already shut, so it is probed with the drawer pulled out.
    first_phases = [next(iter(make())).name for make in plan[:-1]]
    # (The bowl may first be moved out of the open drawer's way: one more pick in front.)
    assert first_phases[-2] == "to_handle"
    assert first_phases[-1] in ("approach", "rise_clear", "over")
    sim = env.sim
    sim.data.qpos[sim.model.get_joint_qpos_addr("wooden_cabinet_1_top_level")] = -0.15
    sim.forward()
    assert next(iter(plan[-1]())).name == "above_handle"


def test_unsupported_goal_names_the_predicate(object_env, monkeypatch):
    from vivla.sim.scripted import ScriptedDemonstrator, UnsupportedTaskError

    env = object_env
    env.reset(init_state_index=0, seed=0)
    problem = dict(env.robosuite_env.parsed_problem, goal_state=[["turnoff", "basket_1"]])
    monkeypatch.setattr(env.robosuite_env, "parsed_problem", problem)
    with pytest.raises(UnsupportedTaskError, match="'turnoff'"):
        ScriptedDemonstrator(env).reset()
