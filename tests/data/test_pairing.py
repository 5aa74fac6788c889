"""Pairing on instructions: CSR neighbours, split groups, lazy sampling and its exclusions."""

import numpy as np
import pytest

from vivla.data.pairing import HIST_BINS, PairSampler, similar_instructions


def unit(rows):
    rows = np.asarray(rows, dtype=np.float32)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


# Instructions 0 and 1 are near-duplicates, 2 is different, 3 is a near-duplicate of 0 in
# another split group (an unseen task): it must not become 0's neighbour.
EMB = unit([[1, 0, 0], [0.99, 0.14, 0], [0, 1, 0], [1, 0.01, 0]])
GROUPS = np.array([0, 0, 0, 1])


@pytest.mark.parametrize("chunk", [1, 2, 1024])
def test_neighbours_respect_threshold_groups_and_self(chunk):
    sim = similar_instructions(EMB, 0.9, GROUPS, chunk=chunk)
    assert [sim.row(i)[0].tolist() for i in range(4)] == [[0, 1], [0, 1], [2], [3]]
    idx, s = sim.row(0)
    np.testing.assert_allclose(s, [1.0, EMB[0] @ EMB[1]], rtol=1e-6)
    # Histogram counts every unordered distinct pair once, whatever the chunking.
    assert sim.histogram.sum() == 6 and len(sim.histogram) == len(HIST_BINS) - 1


def test_sampler_draws_only_valid_distinct_experts():
    sim = similar_instructions(EMB, 0.9, GROUPS)
    # 12 episodes: instr 0 x4, instr 1 x4, instr 2 x2, instr 3 x2; scenes = (instr, init).
    instr = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 3, 3])
    init = np.array([0, 1, 2, 0, 5, 6, 7, 8, 0, 0, 0, 1])
    scene = instr * 100 + init
    sampler = PairSampler(sim, instr, np.ones(12, bool), scene, exclude_same_scene=True)
    pairs = sampler.sample(np.arange(12), k=3, rng=np.random.default_rng(0))
    for a, e in zip(pairs.agent, pairs.expert, strict=True):
        assert a != e and scene[a] != scene[e]
        assert instr[e] in sim.row(instr[a])[0]         # only similar instructions
    keys = set(zip(pairs.agent.tolist(), pairs.expert.tolist(), strict=True))
    assert len(keys) == len(pairs.agent)                # no pair twice
    # Episodes 8 and 9 (instr 2) share their scene and have no other expert: no pair.
    assert not np.isin([8, 9], pairs.agent).any()
    # Instruction 0/1 agents have 7 valid candidates: they get all k = 3.
    assert all((pairs.agent == a).sum() == 3 for a in range(8))
    assert set(instr[pairs.expert[pairs.agent == 10]]) == {3}  # unseen pairs stay unseen


def test_sampler_is_uniform_over_the_pool_and_reproducible():
    sim = similar_instructions(EMB, 0.9, GROUPS)
    instr = np.array([0] * 10 + [1] * 30)  # pool of instr 0 agents: 40 episodes
    sampler = PairSampler(sim, instr, np.ones(40, bool), exclude_same_scene=False)
    draws = sampler.sample(np.repeat(0, 1), k=1, rng=np.random.default_rng(1))
    assert len(draws.agent) == 1
    big = np.concatenate([sampler._draw(np.zeros(20000, np.int64), np.random.default_rng(s))[0]
                          for s in range(3)])
    share_instr1 = np.mean(instr[big] == 1)
    assert abs(share_instr1 - 30 / 40) < 0.02
    a = sampler.sample(np.arange(40), 2, np.random.default_rng(5))
    b = sampler.sample(np.arange(40), 2, np.random.default_rng(5))
    np.testing.assert_array_equal(a.expert, b.expert)


def test_expert_mask_limits_who_can_be_expert():
    sim = similar_instructions(EMB, 0.9, GROUPS)
    instr = np.array([0, 0, 0, 1])
    is_expert = np.array([False, False, True, True])
    pairs = PairSampler(sim, instr, is_expert).sample(np.arange(4), 5, np.random.default_rng(0))
    assert set(pairs.expert.tolist()) <= {2, 3}
    assert (pairs.agent == 0).sum() == 2 and (pairs.agent == 2).sum() == 1


def test_histogram_matches_numpy():
    from vivla.data.pairing import _histogram

    v = np.random.default_rng(0).uniform(-1.2, 1.2, 10000).astype(np.float32)
    np.testing.assert_array_equal(_histogram(v), np.histogram(np.clip(v, -1, 1), HIST_BINS)[0])
