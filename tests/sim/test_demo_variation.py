"""Two demos of one task from one initial state differ (seeded noise), and both succeed."""

import numpy as np
import pytest

from vivla.config import DemoNoiseParams

pytestmark = pytest.mark.sim


def test_seeds_give_different_successful_trajectories():
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    env = LiberoEnv(EnvSpec("libero_object", 3, image_size=32))
    try:
        runs = [run_demo(env, ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(s)),
                         init_state_index=0, seed=s, max_steps=280) for s in (1, 2)]
    finally:
        env.close()
    assert all(r.success for r in runs)
    n = min(r.steps for r in runs)
    # Same scene, same planner: only the seeded approach / grasp / speed noise differs.
    assert np.abs(runs[0].actions[:n, :3] - runs[1].actions[:n, :3]).max() > 0.05
    assert np.abs(runs[0].states[n - 1, :3] - runs[1].states[n - 1, :3]).max() > 1e-3 \
        or runs[0].steps != runs[1].steps
