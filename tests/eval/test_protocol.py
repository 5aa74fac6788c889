import numpy as np
import pandas as pd
import pytest

from vivla.config import EvalParams, ParamsError, SplitParams, parse_params
from vivla.eval.protocol import (
    NO_EXPERT,
    PolicyOutputError,
    choose_expert,
    max_steps_for,
    plan_trials,
    policy_inputs,
    process_action_chunk,
)
from vivla.eval.runner import TaskQueue


def _table(rows):
    return pd.DataFrame([{"store": "data/demos", "episode_index": i, "embodiment": emb,
                          "suite": suite, "suite_task_index": task, "init_state_index": init,
                          "perturbed_steps": pushed}
                         for i, (emb, suite, task, init, pushed) in enumerate(rows)])


EXPERTS = _table([("Panda", "libero_object", 4, 0, 0), ("Panda", "libero_object", 4, 1, 0),
                  ("Panda", "libero_object", 4, 2, 0), ("UR5e", "libero_object", 4, 0, 0),
                  ("Panda", "libero_object", 3, 5, 0), ("Panda", "libero_goal", 4, 7, 0),
                  ("Panda", "libero_object", 4, 3, 12), ("Panda", "libero_object", 3, 6, 9)])


def _ev(**kw):
    base = {"policy": {"kind": "random"}, "suites": ["libero_object"],
            "tasks": {"libero_object": [4]}, "trials_per_task": 3}
    return EvalParams.model_validate({**base, **kw})


def test_step_limits_are_the_community_table_unless_overridden():
    assert [max_steps_for(s) for s in ("libero_spatial", "libero_object", "libero_goal",
                                       "libero_10")] == [220, 280, 300, 520]
    assert max_steps_for("libero_10", 15) == 15


def test_experts_come_from_the_same_task_and_embodiment_never_the_trials_init_state():
    for init in range(3):
        for seed in range(20):
            e = choose_expert(EXPERTS, "libero_object", 4, "Panda", init,
                              np.random.default_rng(seed))
            assert e.init_state_index != init and e.embodiment == "Panda"
            # not task 3's nor libero_goal's episode, nor the perturbed episode 6
            assert e.episode_index in (0, 1, 2)
    assert choose_expert(EXPERTS, "libero_object", 4, "UR5e", 0, np.random.default_rng(0)) is None


def test_other_task_video_comes_from_another_task_of_the_suite():
    for seed in range(20):
        e = choose_expert(EXPERTS, "libero_object", 4, "Panda", 0, np.random.default_rng(seed),
                          other_task=True)
        assert e.episode_index == 4   # task 3's unperturbed; never task 4's nor libero_goal's
    plan = plan_trials(_ev(conditions=["full", "other_task_video"]), SplitParams(), EXPERTS)
    other = [t for t in plan.trials if t.condition == "other_task_video"]
    assert [t.expert.episode_index for t in other] == [4, 4, 4]
    assert policy_inputs("other_task_video", np.zeros(1), "go")[1] == "go"


def test_seen_tasks_may_run_fewer_conditions():
    ev = _ev(tasks={"libero_object": [3, 4]}, conditions=["full", "no_video"], seen_conditions=["full"])
    plan = plan_trials(ev, SplitParams(unseen={"libero_object": [4]}), EXPERTS)
    by_task = {t: sorted({x.condition for x in plan.trials if x.task_index == t}) for t in (3, 4)}
    assert by_task == {3: ["full"], 4: ["full", "no_video"]}


def test_plan_covers_conditions_and_embodiments_and_labels_the_split():
    plan = plan_trials(_ev(conditions=["full", "no_video", "no_language"],
                           expert_embodiments=["Panda", "UR5e"]),
                       SplitParams(unseen={"libero_object": [4]}), EXPERTS)
    runs = sorted({(t.condition, t.expert_embodiment) for t in plan.trials})
    assert runs == [("full", "Panda"), ("full", "UR5e"), ("no_language", "Panda"),
                    ("no_language", "UR5e"), ("no_video", NO_EXPERT)]
    assert len(plan.trials) == 5 * 3 and len({t.key for t in plan.trials}) == 15
    assert {t.split for t in plan.trials} == {"unseen"}
    assert [t.init_state_index for t in plan.trials[:3]] == [0, 1, 2]
    assert all(t.max_steps == 280 for t in plan.trials)
    # No video: no expert needed. UR5e has only an init-0 episode: trial 0 is skipped, 1-2 run.
    assert all(t.expert is None and not t.skip_reason for t in plan.trials
               if t.condition == "no_video")
    ur5e = [t for t in plan.trials if t.expert_embodiment == "UR5e" and t.condition == "full"]
    assert ["UR5e" in t.skip_reason for t in ur5e] == [True, False, False]
    assert "init state other than 0" in ur5e[0].skip_reason
    # The same trial sees the same expert video and seed under every condition.
    by = {(t.condition, t.expert_embodiment, t.trial): t for t in plan.trials}
    for i in range(3):
        assert by["full", "Panda", i].expert == by["no_language", "Panda", i].expert
        assert by["full", "Panda", i].seed == by["no_video", NO_EXPERT, i].seed


def test_plan_is_deterministic_and_videos_go_to_the_first_runnable_trials():
    ev = _ev(expert_embodiments=["UR5e"], videos_per_task=1)
    a, b = (plan_trials(ev, SplitParams(), EXPERTS) for _ in range(2))
    assert a.trials == b.trials
    assert [t.record_video for t in a.trials] == [False, True, False]  # trial 0 is skipped


def test_conditions_hide_one_input():
    video = np.zeros((2, 4, 4, 3), np.uint8)
    assert policy_inputs("full", video, "go")[0] is video
    assert policy_inputs("no_video", video, "go") == (None, "go")
    v, text = policy_inputs("no_language", video, "go")
    assert v is video and text is None


def test_action_chunks_are_checked_and_clipped():
    out = process_action_chunk(np.full(7, 3.0), slot=0)
    assert out.shape == (1, 7) and out.max() == 1.0
    with pytest.raises(PolicyOutputError, match=r"slot 2: .*\(n, 7\).*\(4, 6\)"):
        process_action_chunk(np.zeros((4, 6)), slot=2)
    with pytest.raises(PolicyOutputError, match="non-finite"):
        process_action_chunk(np.full((2, 7), np.nan), slot=1)


def test_eval_params_are_validated():
    with pytest.raises(ParamsError, match="missing: \\['libero_goal'\\]"):
        parse_params({"eval": {"policy": {"kind": "random"}, "suites": ["libero_object", "libero_goal"],
                               "tasks": {"libero_object": [0]}}})
    with pytest.raises(ParamsError, match="needs policy.model"):
        parse_params({"eval": {"policy": {"kind": "vivla", "model": None}}})
    with pytest.raises(ParamsError, match="unique"):
        parse_params({"eval": {"conditions": ["full", "full"]}})
    with pytest.raises(ParamsError, match="trials_per_task"):
        parse_params({"eval": {"trials_per_task": 51}})
    with pytest.raises(ParamsError, match="unknown key 'eval.trails_per_task'"):
        parse_params({"eval": {"trails_per_task": 2}})


def test_task_queue_keeps_a_worker_on_its_task():
    plan = plan_trials(_ev(tasks={"libero_object": [3, 4]}, trials_per_task=3), SplitParams(),
                       EXPERTS)
    q = TaskQueue(plan.runnable)
    first = q.next_for(None)
    second = q.next_for(None)  # the other worker takes the other task (more trials left)
    assert first.task != second.task
    assert q.next_for(first.task).task == first.task
    assert q.next_for(first.task).task == first.task
    # first's task is done: the worker joins the task with trials left
    assert q.next_for(first.task).task == second.task
    assert len(q) == 1


def test_eval_renders_its_own_cameras_and_hard_resets():
    from vivla.eval.stage import eval_sim

    params = parse_params({"sim": {"cameras": ["agentview", "robot0_eye_in_hand"],
                                   "hard_reset": False},
                           "eval": {"policy": {"kind": "random"}, "cameras": ["agentview"]}})
    sim = eval_sim(params)
    assert sim.cameras == ["agentview"] and sim.hard_reset is True
    assert params.sim.cameras == ["agentview", "robot0_eye_in_hand"]  # demos keep theirs
    default = eval_sim(parse_params({"eval": {"policy": {"kind": "random"}}}))
    assert default.cameras == ["agentview", "robot0_eye_in_hand"]


ROBUST = {"view": {"camera": {"orbit_deg": 15}}, "layout": {"layout": {"resample": True}}}


def test_robustness_conditions_are_planned_with_their_changes_and_the_full_inputs():
    experts = pd.concat([EXPERTS, _table([("UR5e", "libero_object", 4, -1, 0)])],
                        ignore_index=True)
    plan = plan_trials(_ev(conditions=["full", "view", "layout"], robustness=ROBUST,
                           expert_embodiments=["Panda", "UR5e"]), SplitParams(), experts)
    by = {(t.condition, t.expert_embodiment, t.trial): t for t in plan.trials}
    view, layout = by["view", "Panda", 0], by["layout", "Panda", 0]
    assert view.robustness.camera.orbit_deg == 15 and by["full", "Panda", 0].robustness is None
    assert view.expert == by["full", "Panda", 0].expert  # the same video, re-rendered
    assert view.init_state_index == 0 and layout.init_state_index == -1  # LIBERO's sampler
    # an expert episode without an init state cannot be replayed under another view
    skipped = [t for t in plan.skipped if t.condition == "view"]
    assert skipped and all("has no init state, so it cannot be re-rendered for condition view"
                           in t.skip_reason for t in skipped)
    assert not [t for t in plan.skipped if t.condition == "layout"]  # agent side only
    video = np.zeros(1)
    assert policy_inputs("view", video, "go", view.robustness) == (video, "go")


def test_robustness_conditions_are_validated():
    with pytest.raises(ValueError, match=r"conditions: unknown condition\(s\) \['view'\]"):
        _ev(conditions=["full", "view"])
    with pytest.raises(ValueError, match="built-in condition names"):
        _ev(robustness={"full": ROBUST["view"]})
    with pytest.raises(ValueError, match="must change the expert video"):
        _ev(robustness={"nothing": {"layout": {}}})
    with pytest.raises(ValueError, match="noise"):
        _ev(robustness={"x": {"lighting": {"noise": -1}}})
    with pytest.raises(ValueError, match="must change the expert video"):  # all defaults
        _ev(robustness={"x": {"camera": {}, "lighting": {"scale": 1.0}}})
    with pytest.raises(ValueError, match=r"robustness.a/b: .* letters, digits"):
        _ev(robustness={"a/b": ROBUST["view"]})
    with pytest.raises(ValueError, match=r"robustness.view.camera.camera is 'agentview', but "
                                         r"the expert video is seen from 'robot0_eye_in_hand'"):
        _ev(robustness=ROBUST, expert_camera="robot0_eye_in_hand")
    with pytest.raises(ParamsError, match=r"needs sim.settle_steps >= 1"):
        parse_params({"sim": {"settle_steps": 0}, "eval": {"robustness": ROBUST}})
    parse_params({"sim": {"settle_steps": 0}, "eval": {"robustness": {  # agent side only
        "layout": ROBUST["layout"]}}})
