"""policy_eval's diagnostics: the metrics, the input ablations, the 'learned' verdict."""

import logging

import numpy as np
import pytest

from tests.models.vivla.tiny_policy import make_policy, make_sample
from vivla.policy.evaluate import action_metrics, condition_samples, other_indices


def test_action_metrics_of_a_perfect_and_of_the_median_prediction():
    rng = np.random.default_rng(0)
    target = rng.normal(size=(20, 4, 7)).astype(np.float32)
    target[..., 6] = np.sign(target[..., 6])
    mask = np.ones((20, 4))
    mask[0, 2:] = 0
    std, mean = np.full(7, 2.0), np.zeros(7)
    median = np.median(target[mask > 0], 0)
    perfect = action_metrics(target, target, mask, median, std, mean)
    assert perfect["action_l1"] == 0 and perfect["action_l1_ratio"] == 0
    assert perfect["gripper_agreement"] == 1 and perfect["arm_r2"] == pytest.approx(1)
    blind = action_metrics(np.broadcast_to(median, target.shape), target, mask, median, std, mean)
    assert blind["action_l1_ratio"] == pytest.approx(1)
    assert blind["arm_r2"] < 0.05
    assert blind["action_l1"] == pytest.approx(2 * blind["action_l1_normalised"])


def test_other_indices_pick_another_sample_of_another_task():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(8), 8)            # 64 samples of 8 tasks (a permutation
    other = other_indices(64, rng, groups)         # drawn at random would almost never do)
    assert (groups[other] != groups).all()
    assert (other_indices(64, rng) != np.arange(64)).all()
    videos = np.where(groups == 0, 1, groups)      # donors' videos: task 0's samples show task 1
    other = other_indices(64, rng, groups, videos)
    assert (videos[other] != groups).all()
    with pytest.raises(ValueError, match="another task"):
        other_indices(3, rng, np.array([1, 1, 1]))


def test_condition_samples_replace_exactly_one_input():
    model, _, _ = make_policy()
    samples = [make_sample(model.config, "full", seed=k) for k in range(4)]
    for k, s in enumerate(samples):
        s.state = np.random.default_rng(k).normal(size=8)
        s.instruction = f"sample {k}"
    tasks = np.array([0, 0, 1, 1])
    conds = condition_samples(samples, tasks, seed=0)
    for s, o, n, sh, i, im, st in zip(samples, conds["other_task_video"], conds["no_video"],
                                      conds["shuffled_observation"], conds["other_task_instruction"],
                                      conds["other_task_image"], conds["other_task_state"],
                                      strict=True):
        assert o.observation is s.observation and o.video is not s.video
        assert i.video is s.video and i.observation is s.observation
        assert im.observation is not s.observation and im.state is s.state
        assert st.state is not s.state and st.observation is s.observation
        assert n.video is None and n.kind == "no_video" and n.observation is s.observation
        assert sh.video is s.video and sh.observation is not s.observation
        assert not np.array_equal(sh.state, s.state)
        assert np.array_equal(sh.actions, s.actions) and np.array_equal(o.actions, s.actions)
    moved = [next(j for j, t in enumerate(samples) if t.video is o.video)
             for o in conds["other_task_video"]]
    assert (tasks[moved] != tasks).all()
    told = [next(j for j, t in enumerate(samples) if t.instruction == i.instruction)
            for i in conds["other_task_instruction"]]
    assert (tasks[told] != tasks).all()
    donors = [next(j for j, t in enumerate(samples) if t.observation is im.observation)
              for im in conds["other_task_image"]]
    assert (tasks[donors] != tasks).all()
    assert all(st.state is samples[j].state for st, j in zip(conds["other_task_state"], donors, strict=True))
    for s in samples:
        s.state = None                                # a model without proprioception
    assert "other_task_state" not in condition_samples(samples, tasks, seed=0)


def test_policy_eval_says_when_the_model_did_not_learn(policy_project, tmp_path, caplog):
    import shutil

    from tests.policy.project import policy_params
    from vivla.policy.evaluate import run_policy_eval
    from vivla.policy.train import run_posttrain, run_pretrain

    shutil.copytree(policy_project / "data", tmp_path / "data")
    params = policy_params(holdout_init_states=[1], eval={"learned_ratio": 0.01})
    run_pretrain(params, tmp_path)
    run_posttrain(params, tmp_path)
    with caplog.at_level(logging.WARNING):
        metrics = run_policy_eval(params, tmp_path)
    assert metrics["learned"] is False
    assert "did NOT learn" in caplog.text
