"""Dragging a plate too wide to grasp (libero_goal task 5: to the front of the stove)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim

REGION = "main_table_stove_front_region"


@pytest.fixture(scope="module")
def plate_env():
    from vivla.sim.env import EnvSpec, LiberoEnv

    e = LiberoEnv(EnvSpec("libero_goal", 5, cameras=(), image_size=32))
    yield e
    e.close()


def test_the_plates_spot_and_way_keep_off_the_cream_cheese(plate_env):
    """The cream cheese stands just in front of the region: the plate's spot keeps DRAG_GAP
    from it, and the way there bends round it (straight, the plate would run into it)."""
    from vivla.sim.scripted.geometry import footprint, min_dist
    from vivla.sim.scripted.primitives.drag import DRAG_GAP, drag_legs, drag_spot, outline
    from vivla.sim.scripted.scene import Scene

    plate_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(plate_env)
    start = footprint(scene, "plate_1").mean(0)
    shape = outline(scene, "plate_1") - start
    cheese = outline(scene, "cream_cheese_1")
    box = scene.region_box(REGION)
    spot = drag_spot(scene, "plate_1", REGION)
    assert (spot > box.lo[:2]).all() and (spot < box.hi[:2]).all()
    assert min_dist(shape + spot, cheese) >= DRAG_GAP
    assert min(min_dist(shape + start + t * (spot - start), cheese) for t in np.linspace(0, 1, 11)) < 0.005
    legs = drag_legs(scene, "plate_1", start, spot)
    assert len(legs) == 2 and np.allclose(legs[-1], spot)
    at, swept = start, []
    for w in legs:
        swept += [min_dist(shape + at + t * (w - at), cheese) for t in np.linspace(0, 1, 11)]
        at = w
    assert min(swept) >= DRAG_GAP / 2


def test_the_pressed_fingers_drag_the_plate_into_the_region(plate_env):
    """The demos stage's attempt 2 for the Panda. Pushed from behind, the fingertips rode up
    the plate's sloped rim and over it (0/10 for each robot in the coverage run); pressed on
    its floor and leading its centre, they bear on the inside of its leading rim."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    seed = attempt_seed(0, "libero_goal", 5, 2, "Panda")
    demo = ScriptedDemonstrator(plate_env, DemoNoiseParams(), np.random.default_rng(seed))
    result = run_demo(plate_env, demo, init_state_index=2, seed=seed, max_steps=400,
                      post_success_steps=30)
    assert result.success and plate_env.check_success()
