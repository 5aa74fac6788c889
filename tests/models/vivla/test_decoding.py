"""Parallel decoding = the queries one forward at a time (no cache); the prefix cache is exact."""

import numpy as np
import pytest
import torch

from tests.models.vivla.tiny_policy import make_policy, make_sample
from vivla.models.vivla.decoding import encode_prefix, parallel_decode, token_by_token

# the paper's decoder (ACT states), the one that also pools the observation and a state,
# and that one with the wrist camera's frame as a second observation image
DECODERS = pytest.mark.parametrize("decoder", [
    {}, {"action_decoder_context": "act_and_observation", "state_dim": 8},
    {"action_decoder_context": "act_and_observation", "state_dim": 8, "wrist_view": True}],
    ids=["act", "obs+state", "obs+wrist+state"])


def _with_state(model, sample):
    if model.config.state_dim:
        sample.state = np.linspace(-1, 1, model.config.state_dim).astype(np.float32)
    if model.config.wrist_view:
        sample.observation = np.stack([sample.observation, 255 - sample.observation[::-1]])
    return sample


def _reference(model, builder, sample):
    """Every answer token decoded by its own forward over the whole sequence so far, no cache."""
    e = builder.encode(sample, None)
    ids, pos = e.input_ids, e.position_ids
    codes, acts = [], None
    full, _ = model.hidden_states(ids[None], pos[:, None], None, e.vision)
    obs = model.observation_states(full, ids[None])
    for kind, start, n in e.blocks:
        if kind == "lact":
            block = []
            for i in range(n):
                end = start + i + 1                     # the position that predicts slot i
                h, _ = model.hidden_states(ids[None, :end], pos[:, None, :end], None, e.vision)
                block.append(int(model.code_logits(h[0, -1]).argmax()))
            codes.append(block)
        else:
            states = []
            for i in range(n):
                end = start + i + 2
                h, _ = model.hidden_states(ids[None, :end], pos[:, None, :end], None, e.vision)
                states.append(h[0, -1])
            state = None if sample.state is None else torch.as_tensor(sample.state)[None]
            acts = model.decode_actions(torch.stack(states)[None], None, obs, state)[0]
    return codes, acts




@DECODERS
@torch.no_grad()
def test_parallel_decode_equals_one_query_per_forward_without_cache(decoder):
    model, _, builder = make_policy(seed=1, **decoder)
    s = _with_state(model, make_sample(model.config, "full", seed=2))
    prefix = encode_prefix(model, builder, s.video, s.video_times)
    out = parallel_decode(model, builder, [prefix], [s.observation], [s.instruction], [s.state])
    # lay the reference out with the sizes the model itself chose
    sizes = out.sizes[0]
    c = model.config
    saved = (c.video_latents, c.num_latent_tokens, c.agent_latents, c.num_action_queries)
    s.expert_codes = np.zeros(sizes[0], np.int64)
    s.agent_codes = np.zeros(sizes[1], np.int64)
    c.video_latents, c.num_latent_tokens, c.agent_latents, c.num_action_queries = (
        sizes[0], 1, sizes[1], sizes[2])
    try:
        codes, acts = _reference(model, builder, s)
    finally:
        c.video_latents, c.num_latent_tokens, c.agent_latents, c.num_action_queries = saved
    assert codes[0] == out.expert_codes[0][: sizes[0]].tolist()
    assert codes[1] == out.agent_codes[0][: sizes[1]].tolist()
    torch.testing.assert_close(torch.from_numpy(out.actions[0]), acts, rtol=1e-4, atol=1e-5)


@DECODERS
@torch.no_grad()
def test_token_by_token_with_cache_gives_the_parallel_outputs(decoder):
    model, _, builder = make_policy(seed=3, **decoder)
    s = _with_state(model, make_sample(model.config, "full", seed=4))
    prefix = encode_prefix(model, builder, s.video, s.video_times)
    par = parallel_decode(model, builder, [prefix], [s.observation], [s.instruction], [s.state])
    seq = token_by_token(model, builder, prefix, s.observation, s.instruction, s.state)
    assert np.array_equal(par.expert_codes, seq.expert_codes)
    assert np.array_equal(par.agent_codes, seq.agent_codes)
    np.testing.assert_allclose(par.actions, seq.actions, rtol=1e-4, atol=1e-5)
    assert seq.forwards > par.forwards


@DECODERS
@torch.no_grad()
def test_batched_step_equals_single_steps_and_is_deterministic(decoder):
    model, _, builder = make_policy(seed=5, **decoder)
    samples = [_with_state(model, make_sample(model.config, "full", seed=k)) for k in range(3)]
    prefixes = [encode_prefix(model, builder, s.video, s.video_times) for s in samples]
    batched = parallel_decode(model, builder, prefixes, [s.observation for s in samples],
                              [s.instruction for s in samples], [s.state for s in samples])
    for k, (s, p) in enumerate(zip(samples, prefixes, strict=True)):
        one = parallel_decode(model, builder, [p], [s.observation], [s.instruction], [s.state])
        width = one.agent_codes.shape[1]
        assert np.array_equal(batched.agent_codes[k, :width], one.agent_codes[0])
        np.testing.assert_allclose(batched.actions[k], one.actions[0], rtol=1e-4, atol=1e-5)


@torch.no_grad()
def test_cached_prefix_equals_recomputing_the_whole_sequence():
    model, _, builder = make_policy(seed=6)
    s = make_sample(model.config, "full", seed=7)
    e = builder.encode(s, None)
    full, _ = model.hidden_states(e.input_ids[None], e.position_ids[:, None], None, e.vision)
    prefix = encode_prefix(model, builder, s.video, s.video_times)
    from vivla.models.vivla.decoding import _forward_steps, _step_layout

    c = model.config
    lay, vision, _ = _step_layout(builder, prefix, s.observation, s.instruction,
                                  [c.video_latents * c.num_latent_tokens, c.num_latent_tokens,
                                   c.num_action_queries])
    step, _ = _forward_steps(model, [prefix], [lay], [vision])
    # the parallel layout's step part is the encoded sequence after the prefix, minus the end token
    torch.testing.assert_close(step[0], full[0, prefix.length: len(e) - 1], rtol=1e-4, atol=1e-5)
    assert lay.ids == e.input_ids[prefix.length: len(e) - 1].tolist()


@torch.no_grad()
def test_the_wrist_view_reaches_the_actions():
    model, _, builder = make_policy(seed=8, action_decoder_context="act_and_observation",
                                    wrist_view=True)
    s = _with_state(model, make_sample(model.config, "full", seed=9))
    prefix = encode_prefix(model, builder, s.video, s.video_times)
    other_wrist = np.stack([s.observation[0], np.zeros_like(s.observation[1])])
    a, b = (parallel_decode(model, builder, [prefix], [obs], [s.instruction]).actions
            for obs in (s.observation, other_wrist))
    assert np.abs(a - b).max() > 1e-4
    with pytest.raises(ValueError, match="wrist_view=True"):
        parallel_decode(model, builder, [prefix], [s.observation[0]], [s.instruction])
