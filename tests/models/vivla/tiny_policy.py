"""A tiny ViVLA (random Qwen2.5-VL of a few layers) with a BPE trained on a few instructions,
and policy samples that fit it."""

import numpy as np

from vivla.models.vivla import PolicySample, SequenceBuilder, ViVLAConfig, build_policy
from vivla.models.vivla.vocabulary import build_tiny_tokenizer

INSTRUCTIONS = ["put the bowl on the plate", "open the top drawer", "pick up the ketchup"]

TEST_BACKBONE = {
    "text_config": {"hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2,
                    "num_attention_heads": 4, "num_key_value_heads": 2,
                    "rope_parameters": {"rope_type": "default", "rope_theta": 10000.0,
                                        "mrope_section": [2, 3, 3]},
                    "tie_word_embeddings": False},
    "vision_config": {"depth": 1, "hidden_size": 32, "intermediate_size": 64, "num_heads": 2,
                      "out_hidden_size": 64, "patch_size": 14, "spatial_merge_size": 2,
                      "temporal_patch_size": 2, "window_size": 112, "fullatt_block_indexes": [0],
                      "tokens_per_second": 2},
    "tie_word_embeddings": False,
}


def tiny_config(**kw) -> ViVLAConfig:
    base = dict(backbone=TEST_BACKBONE, codebook_size=8, num_latent_tokens=2,
                max_parallel_tokens=8, max_video_groups=4, video_frames=4, image_size=56,
                video_latents=2, agent_latents=1, num_action_queries=3, action_chunk=2,
                action_decoder_hidden=32, action_decoder_heads=2)
    return ViVLAConfig(**{**base, **kw})


def make_policy(seed: int = 0, **kw):
    import torch

    torch.manual_seed(seed)
    tokenizer = build_tiny_tokenizer(INSTRUCTIONS, 300)
    model = build_policy(tiny_config(**kw), tokenizer).eval()
    return model, tokenizer, SequenceBuilder(model.config, tokenizer)


def make_sample(config: ViVLAConfig, kind: str = "full", seed: int = 0) -> PolicySample:
    rng = np.random.default_rng(seed)
    f = config.video_frames
    return PolicySample(
        observation=rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
        instruction=INSTRUCTIONS[seed % len(INSTRUCTIONS)],
        video=rng.integers(0, 255, (f, 64, 64, 3), dtype=np.uint8), video_times=np.arange(f) / 2.0,
        kind=kind, expert_codes=rng.integers(0, config.codebook_size, (config.video_latents,
                                                                         config.num_latent_tokens)),
        agent_codes=rng.integers(0, config.codebook_size, (config.agent_latents,
                                                           config.num_latent_tokens)),
        actions=rng.normal(size=(config.action_chunk, config.action_dim)).astype(np.float32),
        insert_group=1)
