"""Pushing a plate too wide to grasp (libero_goal task 5: to the front of the stove)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def test_a_plate_at_the_far_side_beside_the_cabinet_moves_toward_its_region():
    """Behind the plate (the table's far side) a hand pointing straight down stretched the
    Panda's elbow to its limit and the plate never moved; beside it the cabinet left no
    room for the palm across the push. Leaning away and turning the palm, it moves: 9 mm in
    200 steps here (30 mm with a full 30 deg lean whatever the palm's height), far too slow for
    the task's step limit; the old push moved it 0.000 m."""
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator
    from vivla.sim.scripted.scene import Scene

    env = LiberoEnv(EnvSpec("libero_goal", 5, image_size=32))
    try:
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        scene = Scene(env)
        goal = scene.region_box("main_table_stove_front_region").center[:2]

        def gap() -> float:
            return float(np.linalg.norm(scene.body_pose("plate_1")[0][:2] - goal))

        before = gap()
        demo = ScriptedDemonstrator(env, rng=np.random.default_rng(0))
        demo.reset()
        for _ in range(200):
            env.step(demo.act())
        assert before - gap() > 0.005, f"the plate moved {before - gap():.3f} m toward the region"
    finally:
        env.close()
