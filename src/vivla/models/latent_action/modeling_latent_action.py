"""Latent action tokenizer of ViVLA: DINOv2 + spatial-temporal transformer + VQ, a
spatial-transformer frame decoder and a local-global discriminator.

``LatentActionTokenizer.encode(I_t, I_{t+H})`` gives l_z discrete codes of the
motion between two frames; ``decode(I_t, z_q)`` renders the frame the motion
leads to. The training objective (reconstruction, VQ, action-centric cycle
consistency, adversarial losses) lives in ``objective.py``; this module only
defines the networks. Frames are float tensors in [0, 1], shape (B, 3, H, W).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from transformers import Dinov2Config, Dinov2Model, PreTrainedModel

from vivla.models.latent_action.configuration_latent_action import LatentActionConfig
from vivla.models.pretrained import image_processor_settings

# Fields of a saved config that say where it came from, not what the network is.
_CONFIG_BOOKKEEPING = ("architectures", "transformers_version", "model_type", "dtype", "torch_dtype",
                       "_name_or_path")


class MLP(nn.Sequential):
    def __init__(self, dim: int, hidden: int, out: int | None = None):
        super().__init__(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, out or dim))


class AttentionBlock(nn.Module):
    """Pre-norm self-attention + MLP over the second axis of (batch, tokens, dim)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = MLP(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.norm1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.norm2(x))


class SpatialTemporalBlock(nn.Module):
    """Spatial attention within each frame, then temporal attention across frames per token."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.spatial = AttentionBlock(dim, heads, mlp_ratio)
        self.temporal = AttentionBlock(dim, heads, mlp_ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, S, D)
        b, t, s, d = x.shape
        x = self.spatial(x.reshape(b * t, s, d)).reshape(b, t, s, d)
        x = x.transpose(1, 2).reshape(b * s, t, d)
        return self.temporal(x).reshape(b, s, t, d).transpose(1, 2)


class SpatialTransformer(nn.Module):
    def __init__(self, dim: int, layers: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.blocks = nn.ModuleList(AttentionBlock(dim, heads, mlp_ratio) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            x = block(x)
        return self.norm(x)


class PatchEmbed(nn.Module):
    """Pixels -> (B, N, D) patch tokens with learned positions."""

    def __init__(self, image_size: int, patch: int, dim: int):
        super().__init__()
        self.grid = image_size // patch
        self.proj = nn.Conv2d(3, dim, patch, stride=patch)
        self.pos = nn.Parameter(torch.zeros(1, self.grid * self.grid, dim))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.proj(frames * 2 - 1).flatten(2).transpose(1, 2) + self.pos


@dataclass
class Quantized:
    z_q: torch.Tensor        # straight-through quantized latents (B, l_z, c)
    indices: torch.Tensor    # (B, l_z) code indices
    loss: torch.Tensor       # VQ-VAE codebook + commitment loss
    perplexity: torch.Tensor  # exp(entropy) of this batch's code usage


class VectorQuantizer(nn.Module):
    """VQ-VAE quantizer with a usage moving average and dead-code restarts."""

    def __init__(self, size: int, dim: int, commitment: float, decay: float):
        super().__init__()
        self.codebook = nn.Embedding(size, dim)
        nn.init.normal_(self.codebook.weight, std=1.0 / dim ** 0.5)
        self.commitment = commitment
        self.decay = decay
        self.register_buffer("usage", torch.full((size,), 1.0 / size))

    @property
    def size(self) -> int:
        return self.codebook.num_embeddings

    def distances(self, z: torch.Tensor) -> torch.Tensor:
        """Squared L2 distance of every latent to every code: (..., K)."""
        e = self.codebook.weight
        return (z.pow(2).sum(-1, keepdim=True) - 2 * z @ e.t() + e.pow(2).sum(-1))

    def lookup(self, indices: torch.Tensor) -> torch.Tensor:
        return self.codebook(indices)

    def forward(self, z_e: torch.Tensor, strength: float = 1.0) -> Quantized:
        """Quantize ``z_e``; ``strength`` < 1 (a warm-up) passes ``z_e + strength * (e - z_e)``,
        0 the continuous latent, with the commitment loss scaled alike; the codebook is
        fitted to the latents whatever the strength (online k-means with the restarts)."""
        indices = self.distances(z_e).argmin(-1)
        e = self.codebook(indices)
        loss = F.mse_loss(e, z_e.detach()) + strength * self.commitment * F.mse_loss(
            z_e, e.detach())
        z_q = z_e + strength * (e - z_e).detach()  # straight-through estimator at strength 1
        counts = torch.bincount(indices.flatten(), minlength=self.size).float()
        share = counts / counts.sum()
        if self.training:
            with torch.no_grad():
                self.usage.mul_(self.decay).add_(share, alpha=1 - self.decay)
        entropy = -(share * torch.log(share.clamp_min(1e-12))).sum()
        return Quantized(z_q, indices, loss, entropy.exp())

    @torch.no_grad()
    def restart_dead_codes(self, z_e: torch.Tensor, threshold: float,
                           generator: torch.Generator | None = None) -> int:
        """Move codes used less than ``threshold / K`` onto random recent encoder outputs."""
        dead = torch.nonzero(self.usage < threshold / self.size).flatten()
        if not len(dead):
            return 0
        flat = z_e.detach().reshape(-1, z_e.shape[-1])
        pick = torch.randint(len(flat), (len(dead),), generator=generator).to(flat.device)
        noise = 0.01 * flat.std() * torch.randn(len(dead), flat.shape[-1],
                                                generator=generator).to(flat.device)
        self.codebook.weight[dead] = flat[pick] + noise
        self.usage[dead] = 1.0 / self.size
        return len(dead)


class LatentActionEncoder(nn.Module):
    """(I_t, I_{t+H}) -> l_z continuous latent actions (before quantization)."""

    def __init__(self, config: LatentActionConfig, dinov2: Dinov2Model | None = None):
        super().__init__()
        # `dinov2`: pretrained weights, used as they are (a random one is never built first)
        if dinov2 is None:
            dinov2 = Dinov2Model(Dinov2Config(**{"image_size": config.image_size, **config.dinov2}))
        self.dinov2 = dinov2
        dino = self.dinov2.config
        if config.image_size % dino.patch_size:
            raise ValueError(f"image_size {config.image_size} is not a multiple of the DINOv2 "
                             f"patch size {dino.patch_size}")
        self.freeze_dinov2 = config.freeze_dinov2
        self.dinov2.requires_grad_(not config.freeze_dinov2)
        # Persistent: from_pretrained builds the model on the meta device and restores buffers
        # from the checkpoint only (a non-persistent buffer would come back uninitialised).
        self.register_buffer("mean", torch.tensor(config.image_mean).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(config.image_std).view(1, 3, 1, 1))
        n = (config.image_size // dino.patch_size) ** 2
        d, lz = config.hidden_size, config.num_latent_tokens
        self.num_latent_tokens = lz
        self.proj = nn.Linear(dino.hidden_size, d)
        self.latent_tokens = nn.Parameter(torch.randn(1, 1, lz, d) * 0.02)
        self.spatial_pos = nn.Parameter(torch.zeros(1, 1, n + lz, d))
        self.temporal_pos = nn.Parameter(torch.zeros(1, 2, 1, d))
        self.blocks = nn.ModuleList(SpatialTemporalBlock(d, config.num_heads, config.mlp_ratio)
                                    for _ in range(config.num_layers))
        self.norm = nn.LayerNorm(d)
        self.to_code = nn.Linear(d, config.code_dim)

    def features(self, frames: torch.Tensor) -> torch.Tensor:
        """DINOv2 patch tokens (B, N, C), without the CLS token."""
        # A frozen DINOv2 has requires_grad=False weights, but gradients still pass through
        # it to generated frames: the cycle loss trains the decoder through the encoder.
        # (Real frames need no grad, so no graph is built for them.)
        x = (frames - self.mean) / self.std
        return self.dinov2(pixel_values=x).last_hidden_state[:, 1:]

    def forward(self, frame_t: torch.Tensor, frame_th: torch.Tensor) -> torch.Tensor:
        b = frame_t.shape[0]
        f = self.proj(self.features(torch.cat([frame_t, frame_th])))       # (2B, N, D)
        f = f.view(2, b, *f.shape[1:]).transpose(0, 1)                      # (B, 2, N, D)
        z = self.latent_tokens.expand(b, 2, -1, -1)
        x = torch.cat([f, z], dim=2) + self.spatial_pos + self.temporal_pos
        for block in self.blocks:
            x = block(x)
        # The latent action is read at the future frame's latent token positions.
        return self.to_code(self.norm(x[:, 1, -self.num_latent_tokens:]))


class FrameDecoder(nn.Module):
    """(I_t, z_q) -> predicted I_{t+H}: a spatial transformer predicting a pixel residual."""

    def __init__(self, config: LatentActionConfig):
        super().__init__()
        d, p = config.decoder_hidden_size, config.decoder_patch_size
        self.patch = p
        self.embed = PatchEmbed(config.image_size, p, d)
        self.code_proj = nn.Linear(config.code_dim, d)
        self.code_pos = nn.Parameter(torch.zeros(1, config.num_latent_tokens, d))
        # Optionally the whole latent action is also added to every patch token, so the
        # codes reach each patch from the first step instead of through attention alone.
        self.code_to_patches = (nn.Linear(config.num_latent_tokens * config.code_dim, d)
                                if config.decoder_code_to_patches else None)
        self.transformer = SpatialTransformer(d, config.decoder_layers, config.num_heads,
                                              config.mlp_ratio)
        self.to_pixels = nn.Linear(d, p * p * 3)
        nn.init.zeros_(self.to_pixels.weight)  # start as the identity: predict I_t
        nn.init.zeros_(self.to_pixels.bias)

    def forward(self, frame_t: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
        b, _, h, w = frame_t.shape
        tokens = self.embed(frame_t)
        if self.code_to_patches is not None:
            tokens = tokens + self.code_to_patches(z_q.flatten(1)).unsqueeze(1)
        n = tokens.shape[1]
        x = torch.cat([tokens, self.code_proj(z_q) + self.code_pos], dim=1)
        x = self.to_pixels(self.transformer(x)[:, :n])                     # (B, N, p*p*3)
        g, p = self.embed.grid, self.patch
        delta = x.view(b, g, g, p, p, 3).permute(0, 5, 1, 3, 2, 4).reshape(b, 3, h, w)
        return frame_t + delta


class LocalGlobalDiscriminator(nn.Module):
    """Real vs generated frames: a logit per patch and (local_global) one per frame."""

    def __init__(self, config: LatentActionConfig):
        super().__init__()
        d = config.discriminator_hidden_size
        self.embed = PatchEmbed(config.image_size, config.decoder_patch_size, d)
        self.transformer = SpatialTransformer(d, config.discriminator_layers, config.num_heads,
                                              config.mlp_ratio)
        self.local_head = MLP(d, d, 1)
        self.use_global = config.discriminator == "local_global"
        if self.use_global:
            self.conv = nn.Sequential(nn.Conv2d(d, d, 3, padding=1), nn.GELU())
            self.global_head = MLP(d, d, 1)

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        feats = self.transformer(self.embed(frames))                        # (B, N, D)
        local = self.local_head(feats).squeeze(-1)                          # (B, N)
        if not self.use_global:
            return local, None
        b, n, d = feats.shape
        g = self.embed.grid
        grid = feats.transpose(1, 2).reshape(b, d, g, g)
        pooled = self.conv(grid).mean(dim=(2, 3))                           # global pooling
        return local, self.global_head(pooled).squeeze(-1)


@dataclass
class LatentActionOutput:
    z_e: torch.Tensor
    z_q: torch.Tensor
    indices: torch.Tensor
    vq_loss: torch.Tensor
    perplexity: torch.Tensor
    reconstruction: torch.Tensor


class LatentActionTokenizer(PreTrainedModel):
    """Encodes frame pairs to discrete latent actions and decodes them onto frames."""

    config_class = LatentActionConfig
    base_model_prefix = "latent_action"
    main_input_name = "frame_t"

    def __init__(self, config: LatentActionConfig, dinov2: Dinov2Model | None = None):
        super().__init__(config)
        self.encoder = LatentActionEncoder(config, dinov2)
        self.quantizer = VectorQuantizer(config.codebook_size, config.code_dim,
                                         config.commitment_cost, config.usage_decay)
        self.decoder = FrameDecoder(config)
        self.discriminator = (LocalGlobalDiscriminator(config)
                              if config.discriminator != "none" else None)
        self.post_init()

    def _init_weights(self, module: nn.Module) -> None:
        # Every submodule sets its own initialisation at construction (torch defaults,
        # DINOv2's own, the zero pixel head); nothing to redo here.
        return

    @classmethod
    def from_config(cls, config: LatentActionConfig) -> LatentActionTokenizer:
        """A fresh tokenizer; with ``config.dinov2_path`` the encoder is that folder's DINOv2.

        The saved config then holds the folder's DINOv2 config (its own image size: the
        position embeddings keep their shape and are interpolated to ``image_size``) and its
        image normalisation, so a trained tokenizer reloads without the folder.
        """
        if not config.dinov2_path:
            return cls(config)
        pretrained = Dinov2Model.from_pretrained(config.dinov2_path, local_files_only=True)
        settings = image_processor_settings(config.dinov2_path)
        config = copy.deepcopy(config)
        config.dinov2 = {k: v for k, v in pretrained.config.to_diff_dict().items()
                         if k not in _CONFIG_BOOKKEEPING}
        config.dinov2["image_size"] = pretrained.config.image_size
        config.image_mean, config.image_std = settings["image_mean"], settings["image_std"]
        return cls(config, pretrained)

    def generator_parameters(self) -> list[nn.Parameter]:
        """Encoder, quantizer and decoder parameters (everything but the discriminator)."""
        return [p for name, p in self.named_parameters()
                if not name.startswith("discriminator.") and p.requires_grad]

    def encode(self, frame_t: torch.Tensor, frame_th: torch.Tensor, quantize: float = 1.0
               ) -> tuple[torch.Tensor, Quantized]:
        z_e = self.encoder(frame_t, frame_th)
        return z_e, self.quantizer(z_e, quantize)

    def decode(self, frame_t: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
        return self.decoder(frame_t, z_q)

    def decode_codes(self, frame_t: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
        return self.decoder(frame_t, self.quantizer.lookup(indices))

    def code_logits(self, z_e: torch.Tensor, codebook_grad: bool = True) -> torch.Tensor:
        """Negative distances to the codebook over the temperature: (B, l_z, K).

        With ``codebook_grad=False`` the codes are constants here: a cross-entropy over
        distances can otherwise fall by spreading the codebook apart, whatever the encoder does.
        """
        e = self.quantizer.codebook.weight
        if not codebook_grad:
            e = e.detach()
        d = z_e.pow(2).sum(-1, keepdim=True) - 2 * z_e @ e.t() + e.pow(2).sum(-1)
        return -d / self.config.cycle_temperature

    @torch.no_grad()
    def tokenize(self, frame_t: torch.Tensor, frame_th: torch.Tensor) -> torch.Tensor:
        """Code indices (B, l_z) of the motion from ``frame_t`` to ``frame_th``."""
        z_e = self.encoder(frame_t, frame_th)
        return self.quantizer.distances(z_e).argmin(-1)

    def forward(self, frame_t: torch.Tensor, frame_th: torch.Tensor,
                quantize: float = 1.0) -> LatentActionOutput:
        """``quantize`` < 1 only in the training warm-up (see ``VectorQuantizer.forward``)."""
        z_e, q = self.encode(frame_t, frame_th, quantize)
        return LatentActionOutput(z_e, q.z_q, q.indices, q.loss, q.perplexity,
                                  self.decode(frame_t, q.z_q))
