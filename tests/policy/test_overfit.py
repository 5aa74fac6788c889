"""The whole loop on one demonstration (the tiny scale's version of bench/overfit_one_demo.py):
record a scripted LIBERO demo, train the tiny policy on it alone, replay it from the same
initial state. It must succeed: data, normalisation, model, decoding and execution agree."""

from pathlib import Path

import pytest

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(1800)  # 800 training steps: past the suite's 900 s on loaded cores
def test_a_policy_fitted_to_one_demo_replays_it_in_libero(tmp_path):
    import torch

    from vivla.config import load_params
    from vivla.policy.overfit import run_overfit_check

    torch.set_num_threads(1)
    # Re-planning after every action: with the default 4 of 8 the replay reached the basket
    # with 2 of 5 training seeds and step counts (it stalled short of it), with 1 in 5 of 5.
    # Since the release above the basket's rim (238ed0f) the demo is 134 steps, not 139: at 400
    # training steps its replay failed (seed 0), at 800 it succeeds (fit L1 ratio 0.14).
    params = load_params(ROOT / "params.yaml", ["sim.cameras=[agentview]", "tracking.enabled=false",
                                                "eval.policy.actions_per_call=1"])
    out = run_overfit_check(params, tmp_path, "libero_object", task=0, init_state=0, steps=800)
    assert out["fit"]["action_l1_ratio"] < 0.4, out["fit"]
    assert out["fit"]["gripper_agreement"] > 0.9, out["fit"]
    assert out["replay"]["success"], out["replay"]
