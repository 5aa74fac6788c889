"""run_demo: its step limit (pure Python) and the scripted demonstrator on libero_object tasks
(the LIBERO simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from vivla.config import DemoNoiseParams


class _StillEnv:
    """Reset and step without a simulator: a 2x2 black frame, never a success."""

    class spec:
        image_size = 2

    def reset(self, init_state_index, seed, settle_steps):
        return self._obs()

    def step(self, action):
        return self._obs(), False

    @staticmethod
    def _obs():
        return {"images": {"agentview": np.zeros((2, 2, 3), np.uint8)},
                "state": np.zeros(8, np.float32)}


class _PlanOf:
    """A demonstrator whose plan has ``n`` primitives and that never finishes."""

    done = False

    def __init__(self, n):
        self.n = n

    def reset(self):
        self.plan_size = self.n

    def act(self):
        return np.zeros(7, np.float32)

    def executed(self, action):
        return action


class _SucceedsAt(_StillEnv):
    """LIBERO's success from the ``at``-th step on."""

    def __init__(self, at):
        self.at, self.n = at, 0

    def reset(self, init_state_index, seed, settle_steps):
        self.n = 0
        return self._obs()

    def step(self, action):
        self.n += 1
        return self._obs(), self.n >= self.at


class _HoldsFor(_PlanOf):
    """One primitive whose gripper stays closed for its first ``closed`` actions."""

    def __init__(self, closed):
        super().__init__(1)
        self.closed, self.k = closed, 0

    def act(self):
        self.k += 1
        return np.array([0, 0, 0, 0, 0, 0, 1.0 if self.k <= self.closed else -1.0], np.float32)


@pytest.mark.parametrize(("closed", "steps"), [(10, 30), (35, 45), (200, 60)])
def test_the_steps_after_success_count_from_the_release(closed, steps):
    """Success at step 20, 10 post-success steps: they start after the last closed-gripper step
    when the object is still held then (35: 45 steps, not 30); a grip held to the end stops at
    the step limit plus them (50 + 10)."""
    from vivla.sim.scripted import run_demo

    r = run_demo(_SucceedsAt(20), _HoldsFor(closed), init_state_index=0, seed=0, max_steps=50,
                 post_success_steps=10)
    assert r.success and r.steps == steps


@pytest.mark.parametrize(("primitives", "steps"), [(1, 50), (2, 60), (3, 70)])
def test_the_step_limit_grows_with_each_primitive_past_the_first(primitives, steps):
    from vivla.sim.scripted import run_demo

    r = run_demo(_StillEnv(), _PlanOf(primitives), init_state_index=0, seed=0, max_steps=50,
                 steps_per_extra_primitive=10)
    assert not r.success and r.steps == steps
    plain = run_demo(_StillEnv(), _PlanOf(primitives), init_state_index=0, seed=0, max_steps=50)
    assert plain.steps == 50


@pytest.fixture
def env(object_env):
    return object_env


@pytest.mark.sim
def test_demo_succeeds_with_expected_shapes(env):
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(0))
    r = run_demo(env, demo, init_state_index=0, seed=0, max_steps=280)

    assert r.success and env.check_success()
    assert 0 < r.steps <= 280
    assert set(r.frames) == set(env.spec.cameras)
    for frames in r.frames.values():
        assert frames.shape == (r.steps, 64, 64, 3) and frames.dtype == np.uint8
    assert r.states.shape == (r.steps, 8) and r.states.dtype == np.float32
    assert r.actions.shape == (r.steps, 7) and r.actions.dtype == np.float32
    assert np.all(np.abs(r.actions) <= 1.0)
    assert set(np.unique(r.actions[:, 6])) <= {-1.0, 1.0}
    assert r.seconds > 0


@pytest.mark.sim
def test_recording_continues_after_success_through_the_release(env):
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    first = run_demo(env, ScriptedDemonstrator(env, rng=np.random.default_rng(1)),
                     init_state_index=1, seed=1, max_steps=280)
    longer = run_demo(env, ScriptedDemonstrator(env, rng=np.random.default_rng(1)),
                      init_state_index=1, seed=1, max_steps=280, post_success_steps=30)
    assert first.success and longer.success and env.check_success()
    # Same trajectory up to the first success (deterministic), then up to 30 more steps after
    # the later of the success and the last closed-gripper step.
    last_closed = int(np.nonzero(longer.actions[:, 6] == 1.0)[0].max()) + 1
    assert first.steps < longer.steps <= max(first.steps, last_closed) + 30
    np.testing.assert_array_equal(longer.actions[:first.steps], first.actions)
    assert longer.actions[-1, 6] == -1.0  # the gripper was opened: the object was released


@pytest.mark.sim
def test_perturbed_demo_stores_the_corrections_and_still_succeeds(env, monkeypatch):
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo

    plain = run_demo(env, ScriptedDemonstrator(env, rng=np.random.default_rng(3)),
                     init_state_index=2, seed=3, max_steps=280)
    sent = []
    step = env.step
    monkeypatch.setattr(env, "step", lambda a: sent.append(a.copy()) or step(a))
    noise = DemoNoiseParams(perturb_every_steps=15, perturb_steps=8, perturb_magnitude=0.5)
    pushed = run_demo(env, ScriptedDemonstrator(env, noise, np.random.default_rng(3)),
                      init_state_index=2, seed=3, max_steps=280)
    sent = np.stack(sent)
    assert not plain.perturbed.any()
    assert pushed.success and env.check_success()
    assert 8 <= pushed.perturbed.sum() < pushed.steps / 2
    # the stored actions are the demonstrator's, sent except during a push
    np.testing.assert_array_equal(sent[~pushed.perturbed], pushed.actions[~pushed.perturbed])
    p = pushed.perturbed
    assert np.abs(sent[p, :3] - pushed.actions[p, :3]).max(axis=1).min() > 0
    np.testing.assert_array_equal(sent[p, 3:], pushed.actions[p, 3:])  # rotation, gripper
    i = int(np.argmax(p))  # the first push moved the arm
    assert p[i:i + 8].all()
    assert np.linalg.norm(pushed.states[i + 8, :3] - pushed.states[i, :3]) > 0.02
    assert pushed.steps > plain.steps  # recovering costs steps
    closed = int(np.argmax(pushed.actions[:, 6] > 0))  # the first grasp
    assert closed > 0 and not p[closed:].any()  # never pushed while holding or after


@pytest.mark.sim
def test_ur5e_demo_succeeds_and_releases():
    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted import ROBOTIQ_85, ScriptedDemonstrator, run_demo

    with LiberoEnv(EnvSpec("libero_object", 0, robot="UR5e", cameras=("agentview",),
                           image_size=64)) as env:
        demo = ScriptedDemonstrator(env, DemoNoiseParams(), np.random.default_rng(0))
        r = run_demo(env, demo, init_state_index=0, seed=0, max_steps=280, post_success_steps=30)
        assert demo.ctx.scene.gripper is ROBOTIQ_85
        assert r.success and env.check_success()
        assert r.actions[-1, 6] == -1.0   # released, and the object stayed in the basket


class _DoneAt(_PlanOf):
    """One primitive that is done after ``at`` actions; its scene at rest from step ``rest``."""

    def __init__(self, at, rest):
        super().__init__(1)
        self.at, self.rest, self.k = at, rest, 0
        outer = self

        class scene:
            @staticmethod
            def objects_at_rest():
                return outer.k >= outer.rest

        self.ctx = type("ctx", (), {"scene": scene})

    @property
    def done(self):
        return self.k >= self.at

    def act(self):
        self.k += 1
        return super().act()


@pytest.mark.parametrize(("rest", "steps"), [(0, 30), (36, 36), (90, 40)])
def test_a_finished_plan_waits_for_the_scene_to_come_to_rest(rest, steps):
    """Success at step 20, the plan done at 30, 10 post-success steps: the episode ends at the
    plan's end when nothing moves, when the last object comes to rest, and at most 10 steps
    after the plan's end (an object that never stops)."""
    from vivla.sim.scripted import run_demo

    r = run_demo(_SucceedsAt(20), _DoneAt(30, rest), init_state_index=0, seed=0, max_steps=50,
                 post_success_steps=10)
    assert r.success and r.steps == steps


@pytest.mark.sim
def test_the_outcome_is_the_one_at_rest(goal_env, monkeypatch):
    """libero_goal/9's bottle, let go upright at the centre of the rack's region (over the
    lip of its sloped shelf: ``uphill_shift`` off), tips over and falls to the table. The
    episode used to end with the hand's retreat, the bottle in mid-air, and LIBERO's check of
    that instant could call it a success: the outcome must be the scene's at rest, which
    holding still does not change."""
    from vivla.sim.scripted import ScriptedDemonstrator, run_demo
    from vivla.sim.scripted.primitives import pick_place

    monkeypatch.setattr(pick_place, "UPHILL_SHIFT", 0.0)
    problem = dict(goal_env.robosuite_env.parsed_problem,
                   goal_state=[["on", "wine_bottle_1", "wine_rack_1_top_region"]])
    monkeypatch.setattr(goal_env.robosuite_env, "parsed_problem", problem)
    demo = ScriptedDemonstrator(goal_env, rng=np.random.default_rng(0))
    r = run_demo(goal_env, demo, init_state_index=0, seed=0, max_steps=400, post_success_steps=30)
    scene = demo.ctx.scene
    objects = scene.object_names()
    before = np.stack([scene.body_pose(o)[0] for o in objects])
    for _ in range(20):
        _, success = goal_env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    moved = np.linalg.norm(np.stack([scene.body_pose(o)[0] for o in objects]) - before, axis=1)
    assert moved.max() < 0.005, dict(zip(objects, moved.round(3), strict=True))
    assert success == r.success
