"""Sequence layout of every sample kind, masking, M-RoPE positions, patch order."""

import numpy as np
import pytest
import torch

from tests.models.vivla.tiny_policy import make_sample
from vivla.models.vivla.processing_vivla import IGNORE, PolicySample


def _layout(builder, e):
    ids = builder.ids
    return e.input_ids.tolist(), ids


@pytest.mark.parametrize("kind", ["full", "reasoning", "no_video", "localisation"])
def test_token_layout_of_each_kind(tiny_policy, kind):
    model, tok, builder = tiny_policy
    c = model.config
    s = make_sample(c, kind)
    e = builder.encode(s, None)
    seq, ids = _layout(builder, e)
    n_video = seq.count(ids.video_pad)
    n_image = seq.count(ids.image_pad)
    per_group = (c.image_size // 28) ** 2
    assert n_image == per_group                                  # one observation
    assert n_video == (0 if kind == "no_video" else c.video_frames // 2 * per_group)
    assert seq[-1] == ids.im_end
    answer = seq[e.prompt_length:]
    n_e, n_a, k = c.video_latents * c.num_latent_tokens, c.num_latent_tokens, c.num_action_queries
    if kind == "full":
        expected = ([ids.start_lact[n_e - 1]] + [ids.lact_query] * n_e + [ids.start_lact[n_a - 1]]
                    + [ids.lact_query] * n_a + [ids.start_act[k - 1]] + [ids.act_query] * k
                    + [ids.im_end])
    elif kind == "reasoning":
        expected = [ids.start_lact[n_e - 1]] + [ids.lact_query] * n_e + [ids.im_end]
    elif kind == "no_video":
        expected = ([ids.start_lact[n_a - 1]] + [ids.lact_query] * n_a + [ids.start_act[k - 1]]
                    + [ids.act_query] * k + [ids.im_end])
    else:
        expected = [ids.positions[s.insert_group], ids.im_end]
        # the observation sits between video group 0 and group 1
        first_image = seq.index(ids.image_pad)
        first_video = seq.index(ids.video_pad)
        assert first_video < first_image < len(seq) - 1 - seq[::-1].index(ids.video_pad)
    assert answer == expected
    # every target sits on the position before the token it predicts
    code_pos = (e.code_targets != IGNORE).nonzero().flatten().tolist()
    if kind in ("full", "reasoning"):
        start = e.blocks[0][1]
        assert code_pos[:n_e] == list(range(start, start + n_e))
        assert e.code_targets[start: start + n_e].tolist() == s.expert_codes.reshape(-1).tolist()
    if kind in ("full", "no_video"):
        agent = [b for b in e.blocks if b[0] == "lact"][-1]
        assert e.code_targets[agent[1]: agent[1] + n_a].tolist() == s.agent_codes.reshape(-1).tolist()
        assert e.act_positions.tolist() == list(range(e.blocks[-1][1] + 1, e.blocks[-1][1] + 1 + k))
    struct = e.struct_targets
    for p in (struct != IGNORE).nonzero().flatten().tolist():
        assert struct[p].item() == seq[p + 1]
    assert struct[e.prompt_length - 1].item() == answer[0]


def test_autoregressive_layout_feeds_ground_truth_codes():
    from tests.models.vivla.tiny_policy import make_policy

    model, _, builder = make_policy(decoding="autoregressive")
    s = make_sample(model.config, "full")
    e = builder.encode(s, None)
    start, n = e.blocks[0][1], e.blocks[0][2]
    codes = [model.token_ids.codes[int(v)] for v in s.expert_codes.reshape(-1)]
    assert e.input_ids[start + 1: start + 1 + n].tolist() == codes
    # the same targets as the parallel layout
    _, _, parallel = make_policy()
    assert torch.equal(parallel.encode(s, None).code_targets, e.code_targets)


def test_positions_match_qwen_rope_index_without_masking(tiny_policy):
    model, _, builder = tiny_policy
    s = make_sample(model.config, "full")
    e = builder.encode(s, None)
    ids = model.token_ids
    mm = torch.zeros_like(e.input_ids)
    mm[e.input_ids == ids.video_pad] = 2
    mm[e.input_ids == ids.image_pad] = 1
    g = model.config.image_size // 14
    pos, _ = model.backbone.model.get_rope_index(
        e.input_ids[None], mm[None], image_grid_thw=torch.tensor([[1, g, g]]),
        video_grid_thw=torch.tensor([[model.config.video_frames // 2, g, g]]),
        second_per_grid_ts=torch.tensor([1.0]))    # frames every 0.5 s, 2 per group
    assert torch.equal(pos[:, 0], e.position_ids)


def test_masking_drops_the_drawn_fraction_and_keeps_positions():
    from tests.models.vivla.tiny_policy import make_policy

    model, _, builder = make_policy(video_frames=8, max_video_groups=4, temporal_mask_max=0.5,
                                    spatial_mask_max=0.5)
    s = make_sample(model.config, "full")
    full = builder.encode(s, None)
    vp = model.token_ids.video_pad
    full_pos = full.position_ids[:, full.input_ids == vp]
    per_group = (model.config.image_size // 28) ** 2
    groups = model.config.video_frames // 2
    seen_drop = False
    for seed in range(20):
        rng = np.random.default_rng(seed)
        # the builder draws r_t then r_s from the rng: replay the draws to know the ratios
        r_t, r_s = np.random.default_rng(seed).uniform(0, 0.5, 2)
        e = builder.encode(s, rng)
        kept_groups = groups - min(int(r_t * groups), groups - 1)
        tokens = kept_groups * per_group
        kept = tokens - min(int(r_s * tokens), tokens - 1)
        masked_pos = e.position_ids[:, e.input_ids == vp]
        assert masked_pos.shape[1] == kept
        assert e.vision[0].grid_thw[0] == kept_groups
        # every kept token has the position it had in the full video
        full_set = {tuple(c) for c in full_pos.T.tolist()}
        assert {tuple(c) for c in masked_pos.T.tolist()} <= full_set
        # and what follows the video does not move
        assert torch.equal(e.position_ids[:, -1], full.position_ids[:, -1])
        seen_drop |= kept < groups * per_group
    assert seen_drop
    # masked training samples still run through the model
    out = model(**__import__("vivla.models.vivla", fromlist=["collate"]).collate(
        [builder.encode(s, np.random.default_rng(3))], model.token_ids.pad))
    assert torch.isfinite(out["loss"])


def test_patch_order_matches_qwen_video_processor(tiny_policy):
    _, _, builder = tiny_policy
    try:
        from transformers.models.qwen2_vl.video_processing_qwen2_vl import Qwen2VLVideoProcessor
    except Exception as err:  # needs torchvision, which this project keeps out
        pytest.skip(f"Qwen2VLVideoProcessor unavailable: {err}")
    x = torch.randn(4, 3, 56, 56)
    ours = builder.patchify(x)
    theirs, t, h, w = Qwen2VLVideoProcessor.patchify(None, x[None], 14, 2, 2)
    assert (t, h, w) == (2, 4, 4)
    assert torch.equal(ours, theirs[0])


def test_patch_order_groups_merge_windows(tiny_policy):
    """Independent of transformers: patch k of merge window (i, j) is where Qwen2-VL puts it."""
    _, _, builder = tiny_policy
    x = torch.arange(2 * 3 * 56 * 56, dtype=torch.float32).view(2, 3, 56, 56)
    p = builder.patchify(x)                       # (16, 3*2*14*14)
    patch = p[5].view(3, 2, 14, 14)               # window (0, 1), position (0, 1) inside it
    # window (0,1) covers patch rows 0-1, columns 2-3; its 2nd patch is row 0, column 3
    assert torch.equal(patch[:, 0], x[0, :, 0:14, 42:56])
    assert torch.equal(patch[:, 1], x[1, :, 0:14, 42:56])


def test_bad_samples_are_named():
    with pytest.raises(ValueError, match="kind"):
        PolicySample(observation=np.zeros((8, 8, 3), np.uint8), instruction="x", kind="bogus")
    with pytest.raises(ValueError, match="expert video"):
        PolicySample(observation=np.zeros((8, 8, 3), np.uint8), instruction="x", kind="full")


def test_wrong_video_length_is_an_error(tiny_policy):
    model, _, builder = tiny_policy
    s = make_sample(model.config, "full")
    s.video = s.video[:2]
    with pytest.raises(ValueError, match="video_frames"):
        builder.encode(s, None)


def test_the_wrist_view_is_a_second_observation_image():
    from tests.models.vivla.tiny_policy import make_policy

    model, _, builder = make_policy(wrist_view=True, action_decoder_context="act_and_observation")
    c = model.config
    s = make_sample(c, "no_video")
    static, wrist = s.observation, 255 - s.observation
    s.observation = np.stack([static, wrist])
    e = builder.encode(s, None)
    per_image = (c.image_size // 28) ** 2
    assert e.input_ids.tolist().count(builder.ids.image_pad) == 2 * per_image == c.observation_tokens
    assert [v.grid_thw for v in e.vision] == [(1, c.image_size // 14, c.image_size // 14)] * 2
    torch.testing.assert_close(e.vision[0].pixels, builder.image_item(static).pixels)
    torch.testing.assert_close(e.vision[1].pixels, builder.image_item(wrist).pixels)
    for wrong in (static, np.stack([static] * 3)):
        with pytest.raises(ValueError, match="the model takes 2 image"):
            builder.encode(PolicySample(observation=wrong, instruction="x", kind="no_video"))
