"""A3C objective: buffer eviction, cycle loss gradients, one optimisation on a fixed batch."""

import pytest
import torch
import torch.nn.functional as F

from vivla.models.latent_action import LatentActionTokenizer
from vivla.models.latent_action.buffer import LatentActionBuffer
from vivla.models.latent_action.objective import (
    cycle_targets,
    discriminator_loss,
    generator_step,
    motion_weights,
    reconstruction_loss,
)

from .test_modeling_latent_action import frames, small_config


def test_buffer_keeps_the_last_b_batches():
    buf = LatentActionBuffer(2)
    for k in range(3):
        buf.push(torch.full((4, 3), k), torch.full((4,), k))
    assert len(buf) == 2 and buf.size == 8
    idx, emb = buf.sample(100, torch.Generator().manual_seed(0))
    assert set(idx.flatten().tolist()) == {1, 2}  # batch 0 was evicted
    assert torch.equal(idx[:, 0], emb)
    restored = LatentActionBuffer(2)
    restored.load_state_dict(buf.state_dict())
    assert torch.equal(restored.sample(5, torch.Generator().manual_seed(1))[0],
                       buf.sample(5, torch.Generator().manual_seed(1))[0])
    with pytest.raises(ValueError, match="indices must be"):
        buf.push(torch.zeros(4), torch.zeros(4))


def test_buffer_off_uses_the_current_batch():
    buf = LatentActionBuffer(0)
    buf.push(torch.zeros(4, 3, dtype=torch.long), torch.zeros(4, dtype=torch.long))
    assert len(buf) == 0
    current = torch.arange(12).view(4, 3)
    t = cycle_targets(buf, current, torch.Generator().manual_seed(0))
    assert sorted(t[:, 0].tolist()) == [0, 3, 6, 9]  # rows of the current batch, shuffled
    with pytest.raises(ValueError, match="empty"):
        buf.sample(1)


def test_cycle_loss_reaches_the_encoder_and_decreases_on_a_fixed_batch():
    torch.manual_seed(0)
    cfg = small_config(recon_weight=0.0, vq_weight=0.0, gan_weight=0.0, cycle_weight=1.0,
                       discriminator="none", buffer_batches=1)
    model = LatentActionTokenizer(cfg)
    x, y = frames(8)
    buf = LatentActionBuffer(1)
    buf.push(torch.randint(0, 8, (8, 3), generator=torch.Generator().manual_seed(3)),
             torch.zeros(8, dtype=torch.long))
    opt = torch.optim.Adam(model.generator_parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        step = generator_step(model, x, y, buf, torch.Generator().manual_seed(0))
        opt.zero_grad()
        step.loss.backward()
        if not losses:  # the cycle loss alone reaches encoder and decoder
            assert model.encoder.to_code.weight.grad.abs().sum() > 0
            assert model.encoder.dinov2.embeddings.patch_embeddings.projection.weight.grad \
                .abs().sum() > 0
            # (the pixel head starts at zero, so the decoder's gradient arrives there first)
            assert model.decoder.to_pixels.weight.grad.abs().sum() > 0
        opt.step()
        losses.append(step.metrics["loss/cycle"])
    assert losses[-1] < 0.5 * losses[0]
    assert step.metrics["cycle_accuracy"] > 0.5


def test_genie_baseline_has_no_cycle_or_gan_terms():
    model = LatentActionTokenizer(small_config(cycle=False, discriminator="none"))
    x, y = frames()
    step = generator_step(model, x, y, LatentActionBuffer(4))
    assert "loss/cycle" not in step.metrics and "loss/gan_generator" not in step.metrics
    assert step.fakes.shape[0] == 4                      # reconstructions only


def test_discriminator_step_gets_real_and_fake_gradients():
    model = LatentActionTokenizer(small_config())
    x, y = frames()
    step = generator_step(model, x, y, LatentActionBuffer(4))
    assert step.fakes.shape[0] == 8                      # reconstructions + cycle frames
    d_loss = discriminator_loss(model, y, step.fakes)
    model.zero_grad()
    d_loss.backward()
    assert model.discriminator.global_head[0].weight.grad.abs().sum() > 0
    assert model.decoder.code_proj.weight.grad is None   # fakes are detached for D


@pytest.mark.parametrize("overrides", [{"discriminator": "none"}, {"discriminator": "local"},
                                       {"discriminator": "local_global"}, {"buffer_batches": 0}])
def test_every_ablation_trains_through_the_same_code_path(overrides):
    torch.manual_seed(0)
    model = LatentActionTokenizer(small_config(**overrides))
    x, y = frames()
    buf = LatentActionBuffer(model.config.buffer_batches)
    for _ in range(2):
        step = generator_step(model, x, y, buf)
        step.loss.backward()
        buf.push(step.indices, torch.zeros(4, dtype=torch.long))
    assert ("loss/gan_generator" in step.metrics) == (overrides.get("discriminator") != "none")
    assert len(buf) == min(2, model.config.buffer_batches)
    assert torch.isfinite(step.loss)


def test_motion_weights_are_one_where_nothing_changes_and_capped_where_it_does():
    x = torch.full((2, 3, 8, 8), 0.5)
    y = x.clone()
    y[0, :, :2, :2] += 0.02                        # below the threshold: partial weight
    y[1, :, 4:, 4:] -= 0.3                         # far above it: capped at 1 + weight
    w = motion_weights(x, y, weight=9.0, threshold=0.05)
    assert w.shape == (2, 1, 8, 8)
    assert torch.all(w[0, 0, 2:, :] == 1) and torch.all(w[1, 0, :4, :] == 1)
    torch.testing.assert_close(w[0, 0, :2, :2], torch.full((2, 2), 1 + 9 * 0.4))
    torch.testing.assert_close(w[1, 0, 4:, 4:], torch.full((4, 4), 10.0))


def test_motion_weighted_loss_is_a_normalised_weighted_mean():
    torch.manual_seed(0)
    x, y = torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8)
    pred = torch.rand(2, 3, 8, 8)
    # weight 0 is the plain MSE; identical frames weigh every pixel 1: the plain MSE again
    torch.testing.assert_close(reconstruction_loss(pred, x, y, 0.0, 0.05), F.mse_loss(pred, y))
    torch.testing.assert_close(reconstruction_loss(pred, y, y, 9.0, 0.05), F.mse_loss(pred, y))
    # a uniform error costs the same whatever the weights (the loss is normalised)
    torch.testing.assert_close(reconstruction_loss(y + 0.1, x, y, 9.0, 0.05),
                               torch.tensor(0.01))


def test_motion_weighting_makes_copying_the_first_frame_cost_more():
    # A decoder that copies I_t is wrong only where the frames differ; the weighted
    # loss must charge that more than the plain MSE, and a 'prediction' wrong only
    # where nothing moves less.
    x = torch.zeros(1, 3, 16, 16)
    y = x.clone()
    y[..., :4, :4] = 1.0                           # 1/16 of the pixels move
    plain, weighted = (reconstruction_loss(x, x, y, w, 0.05) for w in (0.0, 9.0))
    assert weighted > 5 * plain
    static_error = y.clone()
    static_error[..., 8:12, 8:12] = 1.0
    assert reconstruction_loss(static_error, x, y, 9.0, 0.05) < \
        reconstruction_loss(static_error, x, y, 0.0, 0.05)


def test_a3c_terms_are_off_until_their_warm_up_scale_is_positive():
    model = LatentActionTokenizer(small_config())
    x, y = frames()
    buf = LatentActionBuffer(4)
    off = generator_step(model, x, y, buf, torch.Generator().manual_seed(0), a3c_scale=0.0)
    assert "loss/cycle" not in off.metrics and "loss/gan_generator" not in off.metrics
    torch.testing.assert_close(off.loss, torch.tensor(off.metrics["loss/reconstruction"]
                                                      + off.metrics["loss/vq"]))
    on = generator_step(model, x, y, buf, torch.Generator().manual_seed(0), a3c_scale=0.5)
    full = generator_step(model, x, y, buf, torch.Generator().manual_seed(0), a3c_scale=1.0)
    assert "loss/cycle" in on.metrics and "loss/gan_generator" in on.metrics
    base = off.loss.item()
    torch.testing.assert_close(torch.tensor(on.loss.item() - base),
                               torch.tensor(0.5 * (full.loss.item() - base)), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("through_decoder, codebook_grad, frozen", [
    (False, False, False), (True, False, False), (False, True, False),
    (True, False, True)])  # a frozen DINOv2 still passes the gradient to the generated frame
def test_cycle_gradient_to_decoder_and_codebook_can_be_cut(through_decoder, codebook_grad, frozen):
    torch.manual_seed(0)
    cfg = small_config(recon_weight=0.0, vq_weight=0.0, gan_weight=0.0, cycle_weight=1.0,
                       discriminator="none", cycle_through_decoder=through_decoder,
                       cycle_codebook_grad=codebook_grad, freeze_dinov2=frozen)
    model = LatentActionTokenizer(cfg)
    torch.nn.init.normal_(model.decoder.to_pixels.weight, std=0.02)   # a decoder that renders
    x, y = frames(8)
    buf = LatentActionBuffer(1)
    buf.push(torch.randint(0, 8, (8, 3), generator=torch.Generator().manual_seed(3)),
             torch.zeros(8, dtype=torch.long))
    step = generator_step(model, x, y, buf, torch.Generator().manual_seed(0))
    step.loss.backward()
    grad = lambda p: 0.0 if p.grad is None else p.grad.abs().sum().item()  # noqa: E731
    assert grad(model.encoder.to_code.weight) > 0                      # the encoder always learns
    assert (grad(model.decoder.transformer.blocks[0].mlp[0].weight) > 0) == through_decoder
    assert (grad(model.quantizer.codebook.weight) > 0) == (codebook_grad or through_decoder)
