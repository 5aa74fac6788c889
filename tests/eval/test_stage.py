"""The eval_libero stage's checks that need no simulator: what a record's fingerprint
covers, and a policy that reads a camera the evaluation does not render."""

import pytest

from tests.eval.project import eval_params, make_expert_project
from vivla.data.pairs import EPISODES_FILE
from vivla.eval.policies import RandomPolicy
from vivla.eval.stage import EvalError, eval_fingerprint, run_eval_libero


def test_records_of_a_subset_of_trials_serve_a_larger_evaluation(tmp_path):
    root = make_expert_project(tmp_path, [{"robot": "Panda", "init": 9}])
    experts = root / "data/pairs" / EPISODES_FILE
    base = eval_fingerprint(eval_params(), root, experts)
    # which trials are planned: the same trials keep their records
    for planned in ({"tasks": {"libero_object": [0, 4]}}, {"trials_per_task": 10},
                    {"conditions": ["full"], "seen_conditions": ["full", "no_video"]},
                    {"workers": 1}):
        assert eval_fingerprint(eval_params(**planned), root, experts) == base, planned
    # what decides a trial's outcome: records are not reused
    for changed in ({"max_steps": 30}, {"seed": 1}, {"robot": "UR5e"},
                    {"policy": {"kind": "random", "chunk_size": 2}}):
        assert eval_fingerprint(eval_params(**changed), root, experts) != base, changed


def test_the_stage_refuses_a_policy_reading_a_camera_it_does_not_render(tmp_path):
    class WristPolicy(RandomPolicy):
        cameras = ("agentview", "robot0_eye_in_hand")

    root = make_expert_project(tmp_path, [{"robot": "Panda", "init": 9}])
    with pytest.raises(EvalError, match=r"eval.cameras: .* add \['robot0_eye_in_hand'\]"):
        run_eval_libero(eval_params(), root, policy_factory=lambda p, r, s: WristPolicy())
