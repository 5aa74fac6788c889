"""Into a container through its front opening (libero_10/9's microwave; the LIBERO simulator)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def test_finds_the_microwaves_opening_and_no_drawers(microwave_env, goal_env):
    """The microwave opens towards world -y (its door, open, is not a wall); its floor and
    roof are its own geoms. A drawer's region, under the cabinet's top with walls round it, is
    no front opening: its floor moves with the drawer."""
    from vivla.sim.scripted.primitives.insert import front_opening
    from vivla.sim.scripted.scene import Scene

    microwave_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(microwave_env)
    region = scene.region_box("microwave_1_heating_region")
    opening = front_opening(scene, "microwave_1_heating_region")
    assert opening is not None
    np.testing.assert_allclose(opening.inward, [0.0, 1.0, 0.0], atol=1e-9)
    assert region.lo[2] < opening.floor < region.center[2] < opening.roof < region.hi[2]
    assert opening.roof - opening.floor > scene.world_box("white_yellow_mug_1").size[2]
    assert region.lo[1] - 0.03 < opening.front < region.lo[1]     # the roof's front edge
    assert region.lo[0] < opening.middle[0] < region.center[0]    # the control panel is at +x

    goal_env.reset(init_state_index=0, seed=0, settle_steps=10)
    for drawer in ("wooden_cabinet_1_top_region", "wooden_cabinet_1_middle_region"):
        assert front_opening(Scene(goal_env), drawer) is None


def test_the_mug_goes_into_the_microwave_under_its_roof_and_the_door_shuts(microwave_env):
    """libero_10/9, the demos stage's attempt 0 for the Panda. Carried above the microwave and
    lowered from above, the mug stopped on the roof (0/10 for each robot in the coverage run);
    held by its handle it goes in level, the hand outside, and stays upright once let go."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.scene import Scene

    seed = attempt_seed(0, "libero_10", 9, 0, "Panda")
    demo = ScriptedDemonstrator(microwave_env, DemoNoiseParams(), np.random.default_rng(seed))
    result = run_demo(microwave_env, demo, init_state_index=0, seed=seed, max_steps=700,
                      post_success_steps=30)
    assert result.success
    names = [name for name, _, _ in demo.phase_log]
    assert "go_in" in names and names.index("go_in") < names.index("sweep")
    scene = Scene(microwave_env)
    assert scene.body_pose("white_yellow_mug_1")[1][2, 2] > np.cos(np.radians(10))   # upright
    states = microwave_env.robosuite_env.object_states_dict
    assert states["microwave_1"].is_close()
