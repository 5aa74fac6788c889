"""Scene edits of the robustness conditions on a live LIBERO scene (libero_object task 1)."""

from types import SimpleNamespace

import numpy as np
import pytest

from vivla.config import RobustnessConditionParams
from vivla.sim.env import EnvSpec, LiberoEnv
from vivla.sim.variations import PARKING_Z, SceneEdit, VariationError, distractors, shuffle_objects

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    with LiberoEnv(EnvSpec("libero_object", 1, cameras=("agentview",), image_size=64)) as e:
        yield e


def frame(env, condition=None, side="expert", init=0, seed=0):
    edit = None if condition is None else SceneEdit(RobustnessConditionParams(**condition),
                                                    side, seed)
    return env.reset(init_state_index=init, seed=seed, settle_steps=1,
                     edit=edit)["images"]["agentview"].astype(float)


def body_positions(env, names):
    return {n: env.sim.data.body_xpos[env.sim.model.body_name2id(
        env.robosuite_env.objects_dict[n].root_body)].copy() for n in names}


def test_expert_side_edits_change_the_picture_and_not_the_next_episode(env):
    default = frame(env)
    moved = frame(env, {"camera": {"orbit_deg": 20}})
    assert np.abs(moved - default).mean() > 10
    dim = frame(env, {"lighting": {"scale": 0.4}})
    assert dim.mean() < 0.8 * default.mean()
    bright = frame(env, {"lighting": {"scale": 1.3, "offset": 0.15}})
    assert bright.mean() > default.mean() + 5
    # another floor texture: the render context's own copy of mat_texid is edited too
    floor = frame(env, {"textures": {"floorplane": "tex-wall"}})
    assert np.abs(floor - default)[40:].mean() > 5  # the floor fills the lower image
    tinted = frame(env, {"material_rgba": {"floorplane": [0.2, 0.2, 0.8, 1.0]}})
    assert (tinted[40:, :, 2] - tinted[40:, :, 0]).mean() > 10  # bluish floor
    # the next reset rebuilds the model: no edit outlives its episode
    np.testing.assert_array_equal(frame(env), default)


def test_lighting_noise_is_seeded(env):
    noisy = {"lighting": {"noise": 0.3}}
    a, b = frame(env, noisy, seed=1), frame(env, noisy, seed=1)
    np.testing.assert_array_equal(a, b)
    assert np.abs(frame(env, noisy, seed=2) - a).mean() > 0.5


def test_fewer_objects_removes_distractors_only_and_keeps_the_physics_sane(env):
    pool = distractors(env.robosuite_env, env.task.language)
    assert "cream_cheese_1" not in pool and "basket_1" not in pool  # the goal's objects
    assert len(pool) == 5
    goal = ["cream_cheese_1", "basket_1"]

    def settled(condition=None):
        picture = frame(env, condition, side="agent", seed=4)
        for _ in range(100):  # 5 s
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        return picture, body_positions(env, pool), body_positions(env, goal)

    default, _, goal_default = settled()
    fewer, parked, goal_fewer = settled({"layout": {"remove_distractors": 3}})
    assert np.abs(fewer - default).mean() > 1
    gone = [n for n, p in parked.items() if p[2] > PARKING_Z - 0.01]
    assert len(gone) == 3  # parked far above and held there against gravity
    for name in goal:      # the goal's objects settle as they do in the default scene
        assert np.abs(goal_fewer[name] - goal_default[name]).max() < 0.005
    assert env.check_success() is False
    with pytest.raises(VariationError, match="has 5 distractor"):
        frame(env, {"layout": {"remove_distractors": 6}}, side="agent")


def test_a_resampled_layout_depends_on_the_seed(env):
    objects = list(env.robosuite_env.objects_dict)

    def layout(seed):
        env.reset(init_state_index=None, seed=seed)
        return np.stack(list(body_positions(env, objects).values()))

    a, b = layout(3), layout(3)
    np.testing.assert_allclose(a, b, atol=1e-9)
    # LIBERO's placement regions of libero_object are small: objects move by 1-2 cm
    assert np.abs(layout(4) - a).max() > 0.005
    env.reset(init_state_index=0)
    assert np.abs(np.stack(list(body_positions(env, objects).values())) - a).max() > 0.005


def test_a_shuffled_layout_permutes_the_objects_places(env):
    objects = list(env.robosuite_env.objects_dict)
    frame(env)
    before = body_positions(env, objects)
    frame(env, {"layout": {"shuffle": True}}, side="agent", seed=5)
    after = body_positions(env, objects)
    places = np.stack([p[:2] for p in before.values()])
    gaps = np.linalg.norm(np.stack([p[:2] for p in after.values()])[:, None] - places, axis=2)
    assert (gaps.min(axis=1) < 0.005).all()            # each object stands on an old place
    assert sorted(gaps.argmin(axis=1)) == list(range(len(objects)))  # one object per place
    for name in objects:   # every object moved, and kept its height
        assert np.linalg.norm(after[name][:2] - before[name][:2]) > 0.02
        assert abs(after[name][2] - before[name][2]) < 0.01


def test_unknown_names_are_refused_with_what_the_scene_has(env):
    with pytest.raises(VariationError, match=r"material 'marble_top' is not in the scene; "
                                             r"it has: .*floorplane"):
        frame(env, {"textures": {"marble_top": "tex-wall"}})
    with pytest.raises(VariationError, match="texture 'marble' is not in the scene"):
        frame(env, {"textures": {"floorplane": "marble"}})
    with pytest.raises(VariationError, match="attached to a moving body"):
        frame(env, {"camera": {"camera": "robot0_eye_in_hand", "orbit_deg": 5}})


def test_the_instruction_names_objects_too_and_shuffling_needs_one_floor():
    scene = SimpleNamespace(  # libero_spatial: "between the plate and the ramekin"
        parsed_problem={"goal_state": [["on", "akita_black_bowl_1", "plate_1"]]},
        obj_of_interest=["akita_black_bowl_1", "plate_1"],
        objects_dict=dict.fromkeys(["akita_black_bowl_1", "akita_black_bowl_2", "cookies_1",
                                    "glazed_rim_porcelain_ramekin_1", "plate_1"]))
    text = "pick up the black bowl between the plate and the ramekin and place it on the plate"
    assert distractors(scene, text) == ["cookies_1"]
    assert distractors(scene, "put the bowl next to the cookie box on the plate") == [
        "glazed_rim_porcelain_ramekin_1"]
    with pytest.raises(VariationError, match="layout.shuffle: libero_spatial is not supported"):
        shuffle_objects(scene, "libero_spatial", np.random.default_rng(0))
