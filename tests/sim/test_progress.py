"""The graded measure: a scripted pick and place approaches, closes on and lifts its object; a
still arm does none of it."""

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def test_progress_separates_a_pick_from_a_still_arm():
    from vivla.sim.env import NOOP_ACTION, EnvSpec, LiberoEnv
    from vivla.sim.progress import TaskProgress
    from vivla.sim.scripted import ScriptedDemonstrator

    with LiberoEnv(EnvSpec("libero_object", 0, cameras=("agentview",), image_size=64)) as env:
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        still = TaskProgress(env)
        assert still.objects                     # "pick up the X and place it in the basket"
        for _ in range(20):
            env.step(NOOP_ACTION)
            still.update(NOOP_ACTION)             # its gripper stays open (-1)
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        demo = ScriptedDemonstrator(env, rng=np.random.default_rng(0))
        demo.reset()
        moving = TaskProgress(env)
        for _ in range(120):
            action = demo.act()
            env.step(action)
            moving.update(action)
    s, m = still.summary(), moving.summary()
    assert s["lifted"] is False and m["lifted"] is True
    assert m["closest_approach_m"] < 0.05 < s["closest_approach_m"]
    assert s["first_close_offset_m"] is None          # the still arm never closed
    assert np.linalg.norm(m["first_close_offset_m"]) < 0.05   # the pick closed at its object
