"""Pick and place in the LIBERO simulator: rim grasps (the wrist's joint limit, the pinch's
depth), placing on a plate, into a basket and on top of a fixture."""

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


def test_a_rim_pinch_holds_the_bowl_as_it_lifts():
    """libero_spatial task 8, the demos stage's attempt 0 (its seed, init state 0): pinched
    1.5 cm below the rim (about 1 cm after the descent's tolerance) the bowl's wall slid out
    of the pads at each of the three lifts; 2 cm below, the first grasp holds."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    seed = attempt_seed(0, "libero_spatial", 8, 0)
    with LiberoEnv(EnvSpec("libero_spatial", 8, cameras=("agentview",), image_size=64)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=0, seed=seed, max_steps=400,
                          post_success_steps=30)
        assert result.success and env.check_success()
        assert not any("missed" in f for f in demo.ctx.failures), demo.ctx.failures


def test_a_mug_held_by_its_rim_counts_as_lifted_though_it_tilts():
    """libero_10 task 4 with the UR5e, the demos stage's attempt 0: the Robotiq pinches the
    white and yellow mug's rim and the mug tilts about 20 deg as it lifts, its bottom rising
    half as far as the hand; judged by its bottom, each of three grasps "missed" (700 steps)."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    seed = attempt_seed(0, "libero_10", 4, 0, "UR5e")
    with LiberoEnv(EnvSpec("libero_10", 4, robot="UR5e", cameras=("agentview",),
                           image_size=64)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=0, seed=seed, max_steps=500,
                          post_success_steps=30, steps_per_extra_primitive=100)
        assert result.success and env.check_success()
        assert not any("missed" in f for f in demo.ctx.failures), demo.ctx.failures


def test_the_robotiq_opens_above_a_basket_it_is_wider_than():
    """libero_10 task 1 with the UR5e, the demos stage's attempt 2 (init state 2): opened 4 cm
    below the rim, the Robotiq's fingers (13.8 cm across when open) pressed both walls of the
    basket (12 cm inside) and the retreat carried the basket, the cream cheese in it, 18 cm up
    and over onto the butter; LIBERO's success fired there and did not hold (260 steps)."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.scene import Scene

    seed = attempt_seed(0, "libero_10", 1, 2, "UR5e")
    with LiberoEnv(EnvSpec("libero_10", 1, robot="UR5e", cameras=(), image_size=32)) as env:
        heights = []
        step = env.step

        def step_and_measure(action):
            out = step(action)
            heights.append(Scene(env).body_pose("basket_1")[0][2])
            return out

        env.step = step_and_measure
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=2, seed=seed, max_steps=600,
                          post_success_steps=30, steps_per_extra_primitive=100)
        assert max(heights) - heights[0] < 0.01   # before: 0.178 m
        assert result.success and env.check_success()


def test_the_fingers_let_go_of_a_bottle_before_the_hand_retreats():
    """libero_object task 2 (the salad dressing into the basket), the demos stage's attempt 3
    (init state 3): after the 6 steps the release used to have, the bottle's neck still lay on
    a finger pad and rose with the retreating hand; LIBERO's success fired and did not hold."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.phases import RELEASE_MAX_STEPS, RELEASE_MIN_STEPS
    from vivla.sim.scripted.scene import Scene

    seed = attempt_seed(0, "libero_object", 2, 3, "Panda")
    with LiberoEnv(EnvSpec("libero_object", 2, cameras=(), image_size=32)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        touching = {}
        step = env.step

        def step_and_feel(action):
            phase = demo.phase
            out = step(action)
            touching.setdefault(phase, []).append(Scene(env).gripper_touches("salad_dressing_1"))
            return out

        env.step = step_and_feel
        result = run_demo(env, demo, init_state_index=3, seed=seed, max_steps=400,
                          post_success_steps=30)
        assert result.success and env.check_success()
        release = [steps for name, steps, _ in demo.phase_log if name == "release"]
        assert release and RELEASE_MIN_STEPS < release[0] < RELEASE_MAX_STEPS   # on contact, not time
        assert all(touching["carry_up"]) and not any(touching["retreat"])


def test_a_release_on_the_table_moves_and_turns_off_the_neighbour():
    """libero_10 task 6 with the UR5e (the mug onto the plate, the pudding to the plate's
    right), the demos stage's attempt 0: released at its region's centre, the pudding's hand,
    its long side towards the mug, knocked the mug 3.3 cm, off the plate."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.scene import Scene

    seed = attempt_seed(0, "libero_10", 6, 0, "UR5e")
    with LiberoEnv(EnvSpec("libero_10", 6, robot="UR5e", cameras=(), image_size=32)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=0, seed=seed, max_steps=600,
                          post_success_steps=30, steps_per_extra_primitive=100)
        assert result.success and env.check_success()
        assert "turn" in [name for name, _, _ in demo.phase_log]
        scene = Scene(env)
        centre = scene.region_box("living_room_table_plate_right_region").center[:2]
        pudding = scene.body_pose("chocolate_pudding_1")[0][:2]
        mug = scene.body_pose("porcelain_mug_1")[0][:2]
        assert np.linalg.norm(pudding - mug) > np.linalg.norm(centre - mug) + 0.01


def test_a_long_way_down_gets_the_steps_it_needs():
    """libero_spatial task 7 with the UR5e (the bowl on the ramekin onto the plate), the demos
    stage's attempt 8 (init state 8): carried 28 cm above the release, the `lower` ran out of its
    50 steps 7.9 cm above it, and the bowl was dropped from there off the plate."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    seed = attempt_seed(0, "libero_spatial", 7, 8, "UR5e")
    with LiberoEnv(EnvSpec("libero_spatial", 7, robot="UR5e", cameras=(), image_size=32)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=8, seed=seed, max_steps=400,
                          post_success_steps=30)
        assert result.success and env.check_success()
        lower = [(steps, err) for name, steps, err in demo.phase_log if name == "lower"]
        assert lower and lower[0][0] > 50 and lower[0][1] < 0.01


def test_a_room_narrower_than_its_margins_keeps_the_planned_release(object_env):
    from vivla.sim.scripted.primitives.pick_place import freest_release
    from vivla.sim.scripted.scene import Box, Scene

    object_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(object_env)
    obj = scene.object_names()[0]
    point = scene.body_pose(obj)[0] + np.array([0.0, 0.0, 0.1])
    room = Box(point - np.array([0.005, 0.005, 0.0]), point + np.array([0.005, 0.005, 0.01]))
    shift, turn = freest_release(scene, obj, point, 0.0, room, math.pi / 2)
    assert np.allclose(shift, 0.0) and turn in (0.0, math.pi / 2)


def test_width_across_a_box():
    from vivla.sim.scripted.primitives.pick_place import width_across
    from vivla.sim.scripted.scene import Box

    box = Box(np.zeros(3), np.array([0.12, 0.10, 0.1]))
    assert width_across(box, np.array([1.0, 0.0, 0.0])) == pytest.approx(0.12)
    assert width_across(box, np.array([0.0, -2.0, 0.0])) == pytest.approx(0.10)
    assert width_across(box, np.array([1.0, 1.0, 0.0])) == pytest.approx(0.10 * math.sqrt(2))


def test_a_bowl_is_released_just_above_the_plates_floor():
    """libero_spatial task 7 with the UR5e, the demos stage's attempt 0: released 1.5 cm above
    the plate's rim (2.6 cm above its floor) the bowl landed tilted 7 deg on the rim, half off
    the plate, and LIBERO's success did not hold; released above the floor it sits flat."""
    from vivla.config import DemoNoiseParams
    from vivla.data.sources.scripted_demos import attempt_seed
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.scene import Scene

    seed = attempt_seed(0, "libero_spatial", 7, 0, "UR5e")
    with LiberoEnv(EnvSpec("libero_spatial", 7, robot="UR5e", cameras=("agentview",),
                           image_size=64)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=0, seed=seed, max_steps=400,
                          post_success_steps=30)
        assert result.success and env.check_success()
        _, mat = Scene(env).body_pose("akita_black_bowl_1")
        assert math.degrees(math.acos(min(1.0, mat[2, 2]))) < 4.5   # measured 3.0 (before 6.8)


def test_a_grasp_the_wrist_reaches_either_way_keeps_its_yaw(object_env):
    from vivla.sim.scripted.scene import WRIST_MARGIN, Scene

    object_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(object_env)
    here = scene.eef_pos()
    closing = scene.eef_mat()[:, 0]
    yaw = math.atan2(closing[1], closing[0])   # no turn, no swing: the joint stays where it is
    assert scene.wrist_margin(yaw, here) >= WRIST_MARGIN
    assert scene.reachable_close_yaw(yaw, [here]) == yaw


def test_puts_the_bowl_on_top_of_the_cabinet(goal_env, monkeypatch):
    """libero_goal task 4's goal in the shared libero_goal scene: the bowl lifted over the
    cabinet and set down on its top."""
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    problem = dict(goal_env.robosuite_env.parsed_problem,
                   goal_state=[["on", "akita_black_bowl_1", "wooden_cabinet_1_top_side"]])
    monkeypatch.setattr(goal_env.robosuite_env, "parsed_problem", problem)
    demo = ScriptedDemonstrator(goal_env, rng=np.random.default_rng(4))
    result = run_demo(goal_env, demo, init_state_index=0, seed=0, max_steps=400,
                      post_success_steps=30)
    assert result.success and goal_env.check_success(), demo.ctx.failures


def test_an_upright_bottle_stands_on_the_racks_sloped_shelf(goal_env, monkeypatch):
    """libero_goal/9's goal: the region's centre lies over the lip of the wine rack's shelf,
    which slopes 31 deg. The release goes 0.5 cm uphill of it, the bottle's bottom bridges
    shelf and lip, and the bottle still stands when the scene is at rest (at the centre it
    tipped over onto the table)."""
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.primitives.pick_place import on_top, uphill_shift
    from vivla.sim.scripted.scene import Scene

    problem = dict(goal_env.robosuite_env.parsed_problem,
                   goal_state=[["on", "wine_bottle_1", "wine_rack_1_top_region"]])
    monkeypatch.setattr(goal_env.robosuite_env, "parsed_problem", problem)
    goal_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(goal_env)
    # the shift: uphill (the shelf rises toward -y), and none on the flat cabinet top
    box = scene.region_box("wine_rack_1_top_region")
    np.testing.assert_allclose(uphill_shift(scene, box.center[:2], box.hi[2] + 0.05),
                               [0.0, -0.005], atol=1e-3)
    flat, top = on_top(scene, "wooden_cabinet_1_top_side")
    assert not uphill_shift(scene, flat.center[:2], top + 0.05).any()
    demo = ScriptedDemonstrator(goal_env, rng=np.random.default_rng(0))
    result = run_demo(goal_env, demo, init_state_index=0, seed=0, max_steps=400,
                      post_success_steps=30)
    scene = demo.ctx.scene
    assert result.success and goal_env.check_success(), demo.ctx.failures
    assert scene.objects_at_rest()
    axis = scene.body_pose("wine_bottle_1")[1][:, 2]
    assert axis[2] > math.cos(math.radians(20))          # upright


@pytest.mark.parametrize(("task", "contain"), [(8, False), (1, True)])
def test_objects_sharing_a_region_get_spots_their_footprints_apart(task, contain):
    """libero_10 task 8 puts two moka pots on a 15 cm stove: spread evenly over it they stood
    6.8 cm apart, less than a pot's width, and the second landed on the first. Their spots are
    now a pot's width and a gap apart, each centre on the stove. Task 1's basket, a container,
    keeps both footprints (cream cheese and butter) inside its region."""
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted.geometry import footprint
    from vivla.sim.scripted.primitives.pick_place import SPOT_GAP, spot_in
    from vivla.sim.scripted.scene import Scene

    with LiberoEnv(EnvSpec("libero_10", task, cameras=("agentview",), image_size=64)) as env:
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        scene = Scene(env)
        goal = env.robosuite_env.parsed_problem["goal_state"]
        region = str(goal[0][2])
        objs = [str(p[1]) for p in goal if len(p) == 3 and str(p[2]) == region]
        box = scene.region_box(region)
        centre = np.array([box.center[0], box.center[1], 0.0])
        spots = [spot_in(scene, region, lambda hang: centre, objs, k, contain=contain)(0.0)
                 for k in range(len(objs))]
        # Each object's outline, moved from where it stands to its spot.
        outlines = [footprint(scene, o) - scene.body_pose(o)[0][:2] + s[:2]
                    for o, s in zip(objs, spots, strict=True)]
    axis = np.abs(spots[1] - spots[0])[:2].argmax()
    gap = outlines[1][:, axis].min() - outlines[0][:, axis].max()
    if contain:
        for outline in outlines:
            assert (outline >= box.lo[:2] - 1e-6).all() and (outline <= box.hi[:2] + 1e-6).all()
        assert gap > -0.005   # the row fits without the objects overlapping by more than 5 mm
    else:
        assert gap >= SPOT_GAP - 1e-6
        for s in spots:
            assert (s[:2] > box.lo[:2]).all() and (s[:2] < box.hi[:2]).all()


def test_the_hand_comes_down_past_tall_neighbours_not_through_them():
    """libero_10 task 1, init 0: approaching 6 cm above the grasp of the 2 cm cream cheese box,
    the fingers toppled the 13 cm milk carton beside it. The hand now waits above the carton's
    top; and a way that would sweep the fingers through a basket's rim (libero_10/7, from the
    basket just filled to the next object) first rises over it."""
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted.geometry import APPROACH_CLEAR, approach_height, over_height
    from vivla.sim.scripted.grasps import body_grasp_height
    from vivla.sim.scripted.scene import Scene

    with LiberoEnv(EnvSpec("libero_10", 1, cameras=("agentview",), image_size=64)) as env:
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        scene = Scene(env)
        tip = scene.gripper.fingertip_below_site
        cheese = scene.world_box("cream_cheese_1")
        grasp = np.array([*cheese.center[:2], body_grasp_height(scene, "cream_cheese_1")])
        milk_top = scene.world_box("milk_1").hi[2]
        wait = grasp[2] + approach_height(scene, "cream_cheese_1", grasp)
        assert wait - tip >= milk_top + APPROACH_CLEAR - 1e-9
        assert wait - grasp[2] > 0.06   # higher than the approach that toppled the carton

        basket = scene.world_box("basket_1")
        in_basket = np.array([*basket.center[:2], basket.hi[2] - 0.05])
        above = grasp + np.array([0.0, 0.0, 0.06])
        rise = over_height(scene, "cream_cheese_1", in_basket, above)
        assert rise is not None and rise - tip >= basket.hi[2] + APPROACH_CLEAR - 1e-9
        high = np.array([0.0, 0.0, 0.9])   # high above everything: the straight way is clear
        assert over_height(scene, "cream_cheese_1", in_basket + high, above + high) is None
