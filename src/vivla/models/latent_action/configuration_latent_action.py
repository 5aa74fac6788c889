"""Configuration of the latent action tokenizer (ViVLA's A3C tokenizer)."""

from __future__ import annotations

from typing import Any

from transformers import PretrainedConfig

from vivla.config import LatModelParams

# The defaults are written once, in the params model (the tiny scale).
_DEFAULTS = LatModelParams()

DISCRIMINATORS = ("none", "local", "local_global")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class LatentActionConfig(PretrainedConfig):
    r"""Configuration of [`LatentActionTokenizer`].

    The defaults are `vivla.config.LatModelParams`'s (the tiny scale: 64 px frames, a
    small random DINOv2); the paper's values are in brackets.

    Args:
        image_size (`int`): square frame size in pixels [224].
        dinov2 (`dict`): kwargs of a `Dinov2Config` for the frame encoder
            (hidden_size, num_hidden_layers, num_attention_heads, mlp_ratio,
            patch_size) [ViT-B/14: 768, 12, 12, 4, 14]. With `dinov2_path`,
            `LatentActionTokenizer.from_config` replaces it by the folder's config.
        dinov2_path (`str`, *optional*): folder of pretrained DINOv2 weights
            (`Dinov2Model.from_pretrained`); never downloaded.
        image_mean, image_std (`list[float]`): the frame normalisation DINOv2 sees
            [ImageNet's; with `dinov2_path`, the folder's image processor's].
        freeze_dinov2 (`bool`): keep the DINOv2 weights fixed [True].
        hidden_size (`int`): width of the spatial-temporal transformer [768].
        num_layers (`int`): spatial-temporal blocks L [12].
        num_heads (`int`): attention heads of every transformer here [12].
        mlp_ratio (`float`): MLP width / hidden size.
        num_latent_tokens (`int`): latent action tokens l_z per frame pair.
        codebook_size (`int`): codebook entries K [16].
        code_dim (`int`): dimension c_z of a code.
        commitment_cost (`float`): beta of the VQ-VAE commitment loss.
        dead_code_threshold (`float`): a code whose usage (moving average
            share of assignments) falls below `threshold / K` is restarted from
            a recent encoder output.
        usage_decay (`float`): decay of the usage moving average.
        decoder_hidden_size (`int`), decoder_layers (`int`): spatial
            transformer that reconstructs I_{t+H} [768, 12].
        decoder_patch_size (`int`): pixel patch size of decoder and discriminator.
        decoder_code_to_patches (`bool`): besides the l_z code tokens the decoder
            attends to [the paper's design], add a projection of the whole latent action
            to every patch token, so a code changes every patch from the first step.
        discriminator (`str`): "none", "local" (patch logits) or
            "local_global" (patch logits + conv/global-pool logit).
        discriminator_hidden_size (`int`), discriminator_layers (`int`) [768, 12].
        cycle (`bool`): action-centric cycle consistency on; off with
            `discriminator="none"` is the Genie-style baseline.
        cycle_temperature (`float`): tau of the cycle cross-entropy.
        cycle_through_decoder (`bool`): the cycle loss trains the decoder too (it
            renders z_s so that the encoder recovers it) [True]; False detaches the generated
            frame, so the decoder cannot write the code into the pixels as a hidden pattern
            (leakage the discriminator is there to stop, and a tiny one cannot).
        cycle_codebook_grad (`bool`): the cycle cross-entropy moves the codebook too;
            False keeps the codes fixed there (spreading the codebook lowers that loss
            without the encoder learning anything).
        buffer_batches (`int`): previous batches of latent actions kept in the
            buffer B [4]; 0 uses the current batch only (the ablation).
        recon_weight, vq_weight, cycle_weight, gan_weight (`float`): loss weights.
        motion_weight (`float`): extra reconstruction weight of a pixel that
            changes between I_t and I_{t+H}: w = 1 + motion_weight * min(|I_{t+H} -
            I_t| / motion_threshold, 1), the loss a w-weighted mean. 0 is the plain
            MSE [0]; at 64 px the arm is ~10% of the pixels and a decoder copying I_t
            wins most of the plain MSE without reading the codes.
        motion_threshold (`float`): mean-over-channels change (frames in
            [0, 1]) at which a pixel counts as fully moving.
    """

    model_type = "vivla_latent_action"

    def __init__(
        self,
        image_size: int = _DEFAULTS.image_size,
        dinov2: dict[str, Any] | None = None,
        dinov2_path: str | None = None,
        freeze_dinov2: bool = _DEFAULTS.freeze_dinov2,
        image_mean: list[float] | None = None,
        image_std: list[float] | None = None,
        hidden_size: int = _DEFAULTS.hidden_size,
        num_layers: int = _DEFAULTS.num_layers,
        num_heads: int = _DEFAULTS.num_heads,
        mlp_ratio: float = _DEFAULTS.mlp_ratio,
        num_latent_tokens: int = _DEFAULTS.num_latent_tokens,
        codebook_size: int = _DEFAULTS.codebook_size,
        code_dim: int = _DEFAULTS.code_dim,
        commitment_cost: float = _DEFAULTS.commitment_cost,
        dead_code_threshold: float = _DEFAULTS.dead_code_threshold,
        usage_decay: float = _DEFAULTS.usage_decay,
        decoder_hidden_size: int = _DEFAULTS.decoder_hidden_size,
        decoder_layers: int = _DEFAULTS.decoder_layers,
        decoder_patch_size: int = _DEFAULTS.decoder_patch_size,
        decoder_code_to_patches: bool = _DEFAULTS.decoder_code_to_patches,
        discriminator: str = _DEFAULTS.discriminator,
        discriminator_hidden_size: int = _DEFAULTS.discriminator_hidden_size,
        discriminator_layers: int = _DEFAULTS.discriminator_layers,
        cycle: bool = _DEFAULTS.cycle,
        cycle_temperature: float = _DEFAULTS.cycle_temperature,
        cycle_through_decoder: bool = _DEFAULTS.cycle_through_decoder,
        cycle_codebook_grad: bool = _DEFAULTS.cycle_codebook_grad,
        buffer_batches: int = _DEFAULTS.buffer_batches,
        recon_weight: float = _DEFAULTS.recon_weight,
        vq_weight: float = _DEFAULTS.vq_weight,
        cycle_weight: float = _DEFAULTS.cycle_weight,
        gan_weight: float = _DEFAULTS.gan_weight,
        motion_weight: float = _DEFAULTS.motion_weight,
        motion_threshold: float = _DEFAULTS.motion_threshold,
        **kwargs,
    ):
        if discriminator not in DISCRIMINATORS:
            raise ValueError(f"discriminator must be one of {DISCRIMINATORS}, got {discriminator!r}")
        if image_size % decoder_patch_size:
            raise ValueError(f"image_size {image_size} is not a multiple of decoder_patch_size "
                             f"{decoder_patch_size}")
        if motion_weight < 0 or motion_threshold <= 0:
            raise ValueError(f"motion_weight must be >= 0 and motion_threshold > 0, got "
                             f"{motion_weight} and {motion_threshold}")
        if buffer_batches < 0:
            raise ValueError(f"buffer_batches must be >= 0, got {buffer_batches}")
        self.image_size = image_size
        self.dinov2 = dict(dinov2 or _DEFAULTS.dinov2.model_dump())
        self.dinov2_path = dinov2_path
        self.freeze_dinov2 = freeze_dinov2
        self.image_mean = list(image_mean or IMAGENET_MEAN)
        self.image_std = list(image_std or IMAGENET_STD)
        self.hidden_size = hidden_size
        self.num_layers = num_layers
        self.num_heads = num_heads
        self.mlp_ratio = mlp_ratio
        self.num_latent_tokens = num_latent_tokens
        self.codebook_size = codebook_size
        self.code_dim = code_dim
        self.commitment_cost = commitment_cost
        self.dead_code_threshold = dead_code_threshold
        self.usage_decay = usage_decay
        self.decoder_hidden_size = decoder_hidden_size
        self.decoder_layers = decoder_layers
        self.decoder_patch_size = decoder_patch_size
        self.decoder_code_to_patches = decoder_code_to_patches
        self.discriminator = discriminator
        self.discriminator_hidden_size = discriminator_hidden_size
        self.discriminator_layers = discriminator_layers
        self.cycle = cycle
        self.cycle_temperature = cycle_temperature
        self.cycle_through_decoder = cycle_through_decoder
        self.cycle_codebook_grad = cycle_codebook_grad
        self.buffer_batches = buffer_batches
        self.recon_weight = recon_weight
        self.vq_weight = vq_weight
        self.cycle_weight = cycle_weight
        self.gan_weight = gan_weight
        self.motion_weight = motion_weight
        self.motion_threshold = motion_threshold
        super().__init__(**kwargs)
