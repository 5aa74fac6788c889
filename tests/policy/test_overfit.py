"""The whole loop on one demonstration (fast version of bench/overfit_one_demo.py): record a
scripted LIBERO demo, train a small ViVLA on it alone, replay it from the same initial state."""

import pytest

from tests.models.vivla.conftest import TEST_BACKBONE

pytestmark = pytest.mark.sim


def test_a_policy_fitted_to_one_demo_replays_it_in_libero(tmp_path):
    from vivla.config import parse_params
    from vivla.policy.overfit import run_overfit_check

    params = parse_params({
        "sim": {"cameras": ["agentview"], "image_size": 64},
        "tracking": {"enabled": False},
        "lat": {"horizon": 10},
        "policy": {"model": {"backbone": TEST_BACKBONE, "image_size": 56, "video_frames": 4,
                             "max_video_groups": 4, "video_latents": 2, "action_chunk": 8,
                             "num_action_queries": 4, "action_decoder_hidden": 64,
                             "action_decoder_context": "act_and_observation", "state_dim": 8},
                   "pretrain": {"steps": 300, "batch_size": 8, "lr": 3e-4,
                                "action_decoder_lr": 1e-3, "warmup_steps": 20,
                                "lr_schedule": "cosine", "log_every": 50}},
        "eval": {"policy": {"actions_per_call": 4}, "cameras": ["agentview"]},
    })
    out = run_overfit_check(params, tmp_path, "libero_object", task=0, init_state=0, steps=300)
    assert out["fit"]["action_l1_ratio"] < 0.4, out["fit"]
    assert out["replay"]["success"], out
