import numpy as np
import pytest

from vivla.config import SUITES
from vivla.sim.env import NOOP_ACTION, EnvSpec, LiberoEnv, state_vector, task_info


def _object_positions(env):
    """World positions of the movable objects (bodies with a free joint)."""
    import mujoco

    m, d = env.sim.model, env.sim.data
    bodies = {int(m.jnt_bodyid[j]) for j in range(m.njnt)
              if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE}
    return {m.body_id2name(b): d.body_xpos[b].copy() for b in bodies}


@pytest.mark.sim
@pytest.mark.parametrize("suite", SUITES)
def test_every_suite_makes_resets_and_steps(suite):
    with LiberoEnv(EnvSpec(suite, 1, image_size=64)) as env:
        assert env.task.language and env.init_states.shape[0] == 50
        obs = env.reset(init_state_index=2, settle_steps=2)
        assert set(obs["images"]) == {"agentview", "robot0_eye_in_hand"}
        for img in obs["images"].values():
            assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and img.std() > 1
        assert obs["state"].shape == (8,) and obs["state"].dtype == np.float32
        before = obs["state"].copy()
        for _ in range(5):
            obs, success = env.step(np.array([0.5, 0, 0, 0, 0, 0, -1.0]))
        assert not success  # five steps of +x do not solve a LIBERO task
        assert obs["state"][0] > before[0] + 1e-3  # the arm moved along +x
        # Images are the simulator's render flipped upright.
        raw = env.last_raw_obs["agentview_image"]
        np.testing.assert_array_equal(obs["images"]["agentview"], raw[::-1, ::-1])


@pytest.mark.sim
def test_init_state_is_applied_exactly_for_panda():
    with LiberoEnv(EnvSpec("libero_object", 0, cameras=("agentview",), image_size=32)) as env:
        env.reset(init_state_index=5)
        np.testing.assert_allclose(env.sim.get_state().flatten(), env.init_states[5], atol=1e-9)
        assert env.check_success() is False


@pytest.mark.sim
@pytest.mark.parametrize("robot", ["Panda", "UR5e"])
def test_an_episode_does_not_depend_on_the_one_before(robot):
    """robosuite keeps the integrated gripper command across soft resets; reset clears it."""
    def episode(env):
        env.reset(init_state_index=1, seed=1)
        return np.array([env.step(np.array([0.3, 0.1, -0.2, 0, 0, 0, a]))[0]["state"]
                         for a in [-1.0] * 5 + [1.0] * 10])

    with LiberoEnv(EnvSpec("libero_object", 0, robot=robot, cameras=("agentview",),
                           image_size=32)) as env:
        first, after_a_closed_grip = episode(env), episode(env)
    np.testing.assert_array_equal(after_a_closed_grip, first)


@pytest.mark.sim
def test_ur5e_gets_the_panda_scene_objects_and_steps():
    spec = dict(suite="libero_spatial", task_index=0, cameras=("agentview",), image_size=32)
    with LiberoEnv(EnvSpec(robot="Panda", **spec)) as panda:
        panda.reset(init_state_index=3)
        want = _object_positions(panda)
    with LiberoEnv(EnvSpec(robot="UR5e", **spec)) as ur5e:
        ur5e.reset(init_state_index=3)
        got = _object_positions(ur5e)
        assert set(got) == set(want) and len(want) >= 3
        for name in want:
            np.testing.assert_allclose(got[name], want[name], atol=1e-6, err_msg=name)
        assert ur5e.robosuite_env.robots[0].name == "MountedUR5e"
        obs, success = ur5e.step(NOOP_ACTION)
        assert obs["state"].shape == (8,) and not success


def test_bad_spec_names_the_field():
    with pytest.raises(ValueError, match="unknown suite 'libero_90'"):
        EnvSpec("libero_90", 0)
    with pytest.raises(ValueError, match="task_index must be in 0..9"):
        EnvSpec("libero_goal", 10)


def test_task_info_without_a_simulator():
    info = task_info("libero_object", 0)
    assert info.language == "pick up the alphabet soup and place it in the basket"
    assert info.bddl_file.endswith(".bddl")


def test_robotiq_state_keeps_the_two_actuated_knuckles():
    raw = {"robot0_eef_pos": np.zeros(3), "robot0_eef_quat": np.array([0.0, 0.0, 0.0, 1.0]),
           # Robotiq 85 joint order: finger_joint, left inner finger, left inner knuckle,
           # right outer knuckle, right inner finger, right inner knuckle
           "robot0_gripper_qpos": np.array([0.52, -0.03, 0.26, 0.49, -0.15, 0.23])}
    np.testing.assert_allclose(state_vector(raw)[6:], [0.52, 0.49], rtol=1e-6)
