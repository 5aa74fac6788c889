"""The A3C training objective of the latent action tokenizer, one step at a time.

Generator side (encoder, quantizer, decoder):
    L = w_rec * L_rec + w_vq * L_VQ + s * (w_c * L_C + w_gan * L_GAN^D)
where L_rec is the MSE of D(I_t, z_q) against I_{t+H}, weighted up where the two
frames differ (``motion_weights``; plain MSE when ``motion_weight`` is 0), and
s in [0, 1] is the trainer's warm-up scale of the A3C terms;
where the action-centric cycle loss L_C samples code indices z_s from the
latent action buffer (previous B batches; the current batch when B = 0),
decodes them onto frames I_c of the batch, re-encodes (I_c, I_g) and scores
the pre-quantization latents against the codebook (cross-entropy over
-distance / tau, the sampled indices as targets).

Discriminator side: non-saturating GAN losses on patch logits and (local_global)
the global logit, real I_{t+H} vs the reconstructions and cycle-generated frames.
The paper writes the adversarial terms as -log Psi(real) - log(1 - Psi(fake)) for
the discriminator and -log Psi(fake) for the decoder; binary cross-entropy on
logits is that loss in its numerically stable form.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from vivla.models.latent_action.buffer import LatentActionBuffer
from vivla.models.latent_action.modeling_latent_action import LatentActionTokenizer


@dataclass
class GeneratorStep:
    loss: torch.Tensor
    fakes: torch.Tensor              # generated frames, for the discriminator step
    indices: torch.Tensor            # this batch's code indices (pushed to the buffer after)
    z_e: torch.Tensor
    metrics: dict[str, float] = field(default_factory=dict)


def psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    mse = F.mse_loss(pred.clamp(0, 1), target, reduction="none").flatten(1).mean(1)
    return (10 * torch.log10(1.0 / mse.clamp_min(1e-10))).mean()


def motion_weights(frame_t: torch.Tensor, frame_th: torch.Tensor, weight: float,
                   threshold: float) -> torch.Tensor:
    """Per-pixel reconstruction weights (B, 1, H, W): 1 where nothing changes, up to
    ``1 + weight`` where the mean-over-channels change reaches ``threshold``."""
    change = (frame_th - frame_t).abs().mean(1, keepdim=True)
    return 1.0 + weight * (change / threshold).clamp(max=1.0)


def reconstruction_loss(pred: torch.Tensor, frame_t: torch.Tensor, frame_th: torch.Tensor,
                        weight: float, threshold: float) -> torch.Tensor:
    """Motion-weighted MSE: sum(w * err^2) / sum(w), so a uniform error e gives e^2
    whatever the weights, and ``weight = 0`` is exactly ``F.mse_loss``."""
    err = (pred - frame_th).pow(2)
    if weight == 0:
        return err.mean()
    w = motion_weights(frame_t, frame_th, weight, threshold).detach()
    return (w * err).sum() / (w.sum() * err.shape[1])


def _adversarial(logits: tuple[torch.Tensor, torch.Tensor | None], real: bool) -> torch.Tensor:
    local, glob = logits
    target = torch.ones_like if real else torch.zeros_like
    loss = F.binary_cross_entropy_with_logits(local, target(local))
    if glob is not None:
        loss = loss + F.binary_cross_entropy_with_logits(glob, target(glob))
    return loss


def cycle_targets(buffer: LatentActionBuffer, current: torch.Tensor,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """Code indices to apply: from the buffer, or a shuffle of the current batch's."""
    n = current.shape[0]
    if buffer.batches == 0 or len(buffer) == 0:
        perm = torch.randperm(n, generator=generator)
        return current.detach()[perm.to(current.device)]
    return buffer.sample(n, generator)[0].to(current.device)


def generator_step(model: LatentActionTokenizer, frame_t: torch.Tensor, frame_th: torch.Tensor,
                   buffer: LatentActionBuffer,
                   generator: torch.Generator | None = None,
                   a3c_scale: float = 1.0, quantize: float = 1.0) -> GeneratorStep:
    """One generator loss; ``a3c_scale`` (warm-up) multiplies the cycle and GAN terms,
    which are skipped at 0; ``quantize`` < 1 (warm-up) lets the decoder see the latent
    partly continuous."""
    cfg = model.config
    out = model(frame_t, frame_th, quantize)
    rec = reconstruction_loss(out.reconstruction, frame_t, frame_th, cfg.motion_weight,
                              cfg.motion_threshold)
    loss = cfg.recon_weight * rec + cfg.vq_weight * out.vq_loss
    metrics = {"loss/reconstruction": rec.item(), "loss/vq": out.vq_loss.item(),
               "psnr": psnr(out.reconstruction, frame_th).item(),
               "codebook/perplexity": out.perplexity.item()}
    fakes = [out.reconstruction]
    if cfg.cycle and a3c_scale > 0:
        targets = cycle_targets(buffer, out.indices, generator)
        perm = torch.randperm(frame_t.shape[0], generator=generator).to(frame_t.device)
        frame_c = frame_t[perm]                      # other samples: often another embodiment
        generated = model.decode_codes(frame_c, targets)
        seen = generated if cfg.cycle_through_decoder else generated.detach()
        logits = model.code_logits(model.encoder(frame_c, seen),
                                   codebook_grad=cfg.cycle_codebook_grad)
        cyc = F.cross_entropy(logits.flatten(0, 1), targets.flatten())
        loss = loss + a3c_scale * cfg.cycle_weight * cyc
        metrics["loss/cycle"] = cyc.item()
        metrics["cycle_accuracy"] = (logits.argmax(-1) == targets).float().mean().item()
        fakes.append(generated)
    fakes_t = torch.cat(fakes)
    if model.discriminator is not None and a3c_scale > 0:
        g_adv = _adversarial(model.discriminator(fakes_t), real=True)
        loss = loss + a3c_scale * cfg.gan_weight * g_adv
        metrics["loss/gan_generator"] = g_adv.item()
    metrics["loss/generator"] = loss.item()
    return GeneratorStep(loss, fakes_t, out.indices, out.z_e, metrics)


def discriminator_loss(model: LatentActionTokenizer, real: torch.Tensor,
                       fakes: torch.Tensor) -> torch.Tensor:
    assert model.discriminator is not None
    d = model.discriminator
    return _adversarial(d(real), real=True) + _adversarial(d(fakes.detach()), real=False)


def codebook_usage(indices: torch.Tensor, size: int) -> float:
    """Share of the K codes used at least once in ``indices``."""
    return torch.unique(indices).numel() / size
