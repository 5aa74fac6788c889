"""The sweep table: the paper's numbers beside ours, a failed variant shown, one condition each."""

import pytest

from vivla.eval.ablation_report import (
    PAPER_SUITE_RATES,
    markdown_table,
    variant_condition,
    variant_rates,
)

RATE = {"success_rate": 0.5, "successes": 2, "trials": 4, "wilson95": [0.15, 0.85]}
EVAL = {"results": {"libero_goal": {"seen": {"full": {"UR5e": RATE}},
                                    "unseen": {"no_video": {"none": RATE}}}}}


def test_a_variant_is_judged_by_one_condition():
    assert variant_condition(["no_video"]) == "no_video"
    assert variant_condition(["no_video", "full"]) == "full"
    with pytest.raises(ValueError, match="none is 'full'"):
        variant_condition(["no_video", "no_language"])


def test_rates_of_one_condition_and_expert_embodiment():
    rates = variant_rates(EVAL, "full", "UR5e")
    assert rates == {"libero_goal": {"seen": RATE, "unseen": None}}
    assert variant_rates(EVAL, "full", "Panda") == {"libero_goal": {"seen": None, "unseen": None}}
    # a no_video trial shows no expert video: its runs are filed under "none"
    assert variant_rates(EVAL, "no_video", "UR5e") == {"libero_goal": {"seen": None,
                                                                       "unseen": RATE}}


def test_the_table_puts_the_papers_numbers_beside_ours_and_shows_a_failure():
    rows = {"temporal_spatial": {"overrides": [], "experiment": "masking-temporal-spatial",
                                 "condition": "full", "rates": variant_rates(EVAL, "full", "UR5e")},
            "none": {"overrides": ["policy.model.temporal_mask_max=0"], "experiment": "masking-none",
                     "condition": "–", "rates": {}, "error": "RuntimeError: stage failed"}}
    table = markdown_table("masking", rows, "UR5e")
    paper = PAPER_SUITE_RATES["masking"]["none"]["libero_goal"]
    assert (paper["seen"], paper["unseen"]) == (0.94, 0.54)  # Table 4 (c), W/o masking, Goal
    assert "| temporal_spatial | (reference) | 0.50 (2/4) [0.15, 0.85] | – | 0.95 | 0.58 |" in table
    assert "| none | `policy.model.temporal_mask_max=0`<br>**failed**: RuntimeError: stage failed" \
           " | – | – | 0.94 | 0.54 |" in table
