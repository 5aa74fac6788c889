"""Configuration of the ViVLA policy (Qwen2.5-VL backbone + latent/robot action heads)."""

from __future__ import annotations

from typing import Any

from transformers import PretrainedConfig

from vivla.config import LatModelParams, PolicyModelParams

# The defaults are written once, in the params models (the tiny scale).
_DEFAULTS = PolicyModelParams()
_LAT_DEFAULTS = LatModelParams()   # the code book comes from the latent action tokenizer

DECODING_MODES = ("parallel", "autoregressive")
DECODER_CONTEXTS = ("act", "act_and_observation")

# OpenAI CLIP normalisation, Qwen2-VL's image processor default.
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

# A small random Qwen2.5-VL: the tiny scale (2-core CPU). Same class as the paper's 3B/7B.
TINY_BACKBONE: dict[str, Any] = {
    "text_config": {
        "hidden_size": 128, "intermediate_size": 256, "num_hidden_layers": 3,
        "num_attention_heads": 4, "num_key_value_heads": 2, "max_position_embeddings": 4096,
        "rope_parameters": {"rope_type": "default", "rope_theta": 10000.0,
                            "mrope_section": [4, 6, 6]},
        "tie_word_embeddings": False,
    },
    "vision_config": {
        "depth": 2, "hidden_size": 64, "intermediate_size": 128, "num_heads": 4,
        "out_hidden_size": 128, "patch_size": 14, "spatial_merge_size": 2,
        "temporal_patch_size": 2, "window_size": 112, "fullatt_block_indexes": [1],
        "tokens_per_second": 2,
    },
    "tie_word_embeddings": False,
}


class ViVLAConfig(PretrainedConfig):
    r"""Configuration of [`ViVLAForActionPrediction`]; the paper's values in brackets.

    The defaults are `vivla.config.PolicyModelParams`'s (the tiny scale; the code book's
    size and tokens, `LatModelParams`').

    Args:
        backbone (`dict`): kwargs of a `Qwen2_5_VLConfig` (text_config, vision_config,
            special token ids). Filled from the pretrained model when one is loaded.
        codebook_size (`int`): latent action codes K of the tokenizer [16].
        num_latent_tokens (`int`): tokens l_z of one latent action (the tokenizer's).
        max_parallel_tokens (`int`): MAX_N, the largest block one START_*_n opens.
        max_video_groups (`int`): temporal groups a video may have (localisation targets).
        video_frames (`int`): frames sampled uniformly from an expert video (even).
        image_size (`int`): square size of video frames and observations (multiple of 28).
        video_latents (`int`): expert latent actions predicted (fine-grained reasoning),
            evenly spaced over the video [the paper: floor(T / H), one every H frames].
        agent_latents (`int`): the agent's next latent actions z_{o,t}, z_{o,t+H}, ...
        num_action_queries (`int`): ACT query tokens pooled by the action decoder.
        action_chunk (`int`): robot actions predicted per step; action_dim (`int`, 7).
        action_decoder_hidden (`int`), action_decoder_heads (`int`): the
            attention-pooling decoder.
        action_decoder_context (`str`): what the action decoder pools: the ACT hidden
            states only ["act", the paper], or those and the final hidden states of the agent
            observation's visual tokens ("act_and_observation"; a small random backbone's
            ACT states barely vary with the input, see README "cpu scale").
        state_dim (`int`): size of the proprioceptive state given to the action decoder
            as one more pooled token (0: none [the paper]; LIBERO's is 8).
        wrist_view (`bool`): the agent observation is two images, the static camera's
            and then the wrist camera's [False: the static camera only; the paper's
            limitations name a wrist camera as the direct remedy for imprecise grasps].
        action_mean, action_std (`list[float]`): normalisation of actions (from the data);
            state_mean, state_std: the same for the state.
        decoding (`str`): "parallel" (query tokens, one forward per block) or
            "autoregressive" (teacher forcing in training, token by token at inference).
        temporal_mask_max, spatial_mask_max (`float`): masking ratios are drawn
            from [0, max] per training sample [0.5, 0.5]; off at inference.
        code_loss_weight, structure_loss_weight, action_loss_weight (`float`): loss weights.
        token_ids (`dict`): ids of the special tokens, set by `vivla.models.vivla.vocabulary`.
        image_mean, image_std (`list[float]`): the pixel normalisation the backbone's vision
            tower sees [OpenAI CLIP's, Qwen2-VL's default; with a pretrained backbone,
            its folder's image processor's].
    """

    model_type = "vivla"

    def __init__(
        self,
        backbone: dict[str, Any] | None = None,
        codebook_size: int = _LAT_DEFAULTS.codebook_size,
        num_latent_tokens: int = _LAT_DEFAULTS.num_latent_tokens,
        max_parallel_tokens: int = _DEFAULTS.max_parallel_tokens,
        max_video_groups: int = _DEFAULTS.max_video_groups,
        video_frames: int = _DEFAULTS.video_frames,
        image_size: int = _DEFAULTS.image_size,
        video_latents: int = _DEFAULTS.video_latents,
        agent_latents: int = _DEFAULTS.agent_latents,
        num_action_queries: int = _DEFAULTS.num_action_queries,
        action_chunk: int = _DEFAULTS.action_chunk,
        action_dim: int = 7,
        action_decoder_hidden: int = _DEFAULTS.action_decoder_hidden,
        action_decoder_heads: int = _DEFAULTS.action_decoder_heads,
        action_decoder_context: str = _DEFAULTS.action_decoder_context,
        state_dim: int = _DEFAULTS.state_dim,
        wrist_view: bool = _DEFAULTS.wrist_view,
        action_mean: list[float] | None = None,
        action_std: list[float] | None = None,
        state_mean: list[float] | None = None,
        state_std: list[float] | None = None,
        decoding: str = _DEFAULTS.decoding,
        temporal_mask_max: float = _DEFAULTS.temporal_mask_max,
        spatial_mask_max: float = _DEFAULTS.spatial_mask_max,
        code_loss_weight: float = _DEFAULTS.code_loss_weight,
        structure_loss_weight: float = _DEFAULTS.structure_loss_weight,
        action_loss_weight: float = _DEFAULTS.action_loss_weight,
        token_ids: dict[str, Any] | None = None,
        image_mean: list[float] | None = None,
        image_std: list[float] | None = None,
        **kwargs: Any,
    ):
        if decoding not in DECODING_MODES:
            raise ValueError(f"decoding must be one of {DECODING_MODES}, got {decoding!r}")
        if action_decoder_context not in DECODER_CONTEXTS:
            raise ValueError(f"action_decoder_context must be one of {DECODER_CONTEXTS}, "
                             f"got {action_decoder_context!r}")
        if state_dim < 0:
            raise ValueError(f"state_dim must be >= 0, got {state_dim}")
        if video_frames % 2 or video_frames < 2:
            raise ValueError(f"video_frames must be even (temporal patches of 2), got {video_frames}")
        if image_size % 28:
            raise ValueError(f"image_size must be a multiple of 28 (patch 14 x merge 2), got {image_size}")
        if video_frames // 2 > max_video_groups:
            raise ValueError(f"video_frames={video_frames} gives {video_frames // 2} groups "
                             f"> max_video_groups={max_video_groups}")
        longest = max(video_latents, agent_latents) * num_latent_tokens
        if max(longest, num_action_queries) > max_parallel_tokens:
            raise ValueError(f"a block of {max(longest, num_action_queries)} tokens exceeds "
                             f"max_parallel_tokens={max_parallel_tokens}")
        for name, v in (("temporal_mask_max", temporal_mask_max), ("spatial_mask_max", spatial_mask_max)):
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {v}")
        self.backbone = dict(backbone) if backbone is not None else dict(TINY_BACKBONE)
        self.codebook_size = codebook_size
        self.num_latent_tokens = num_latent_tokens
        self.max_parallel_tokens = max_parallel_tokens
        self.max_video_groups = max_video_groups
        self.video_frames = video_frames
        self.image_size = image_size
        self.video_latents = video_latents
        self.agent_latents = agent_latents
        self.num_action_queries = num_action_queries
        self.action_chunk = action_chunk
        self.action_dim = action_dim
        self.action_decoder_hidden = action_decoder_hidden
        self.action_decoder_heads = action_decoder_heads
        self.action_decoder_context = action_decoder_context
        self.state_dim = state_dim
        self.wrist_view = bool(wrist_view)
        self.action_mean = list(action_mean) if action_mean is not None else [0.0] * action_dim
        self.action_std = list(action_std) if action_std is not None else [1.0] * action_dim
        self.state_mean = list(state_mean) if state_mean is not None else [0.0] * state_dim
        self.state_std = list(state_std) if state_std is not None else [1.0] * state_dim
        self.decoding = decoding
        self.temporal_mask_max = temporal_mask_max
        self.spatial_mask_max = spatial_mask_max
        self.code_loss_weight = code_loss_weight
        self.structure_loss_weight = structure_loss_weight
        self.action_loss_weight = action_loss_weight
        self.token_ids = dict(token_ids or {})
        self.image_mean = list(image_mean or CLIP_MEAN)
        self.image_std = list(image_std or CLIP_STD)
        super().__init__(**kwargs)

    @property
    def observation_views(self) -> int:
        """Images of one agent observation: the static camera's, and the wrist's if read."""
        return 2 if self.wrist_view else 1

    @property
    def observation_tokens(self) -> int:
        """Merged visual tokens of one agent observation (its images of image_size px)."""
        vision = self.backbone.get("vision_config", {})
        side = self.image_size // (vision.get("patch_size", 14) * vision.get("spatial_merge_size", 2))
        return side * side * self.observation_views
