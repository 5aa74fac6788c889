"""Latent action tokenizer networks: shapes, VQ, discriminator modes, save/load."""

import pytest
import torch
from torch import nn

from vivla.models.latent_action import LatentActionConfig, LatentActionTokenizer
from vivla.models.latent_action.modeling_latent_action import VectorQuantizer


def small_config(**kw):
    base = dict(image_size=32, dinov2={"hidden_size": 32, "num_hidden_layers": 1,
                                       "num_attention_heads": 2, "mlp_ratio": 2, "patch_size": 8},
                hidden_size=32, num_layers=1, num_heads=2, num_latent_tokens=3, codebook_size=8,
                code_dim=16, decoder_hidden_size=32, decoder_layers=1, decoder_patch_size=8,
                discriminator_hidden_size=32, discriminator_layers=1)
    return LatentActionConfig(**{**base, **kw})


def frames(n=4, size=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, size, size, generator=g), torch.rand(n, 3, size, size, generator=g)


def test_shapes_and_code_range():
    torch.manual_seed(0)
    model = LatentActionTokenizer(small_config()).eval()
    x, y = frames()
    out = model(x, y)
    assert out.z_e.shape == out.z_q.shape == (4, 3, 16)
    assert out.indices.shape == (4, 3) and out.indices.dtype == torch.long
    assert out.reconstruction.shape == x.shape
    codes = model.tokenize(x, y)
    assert torch.equal(codes, out.indices) and codes.min() >= 0 and codes.max() < 8
    # The decoder starts as the identity (zero pixel head): it predicts I_t.
    torch.testing.assert_close(out.reconstruction, x)
    assert model.code_logits(out.z_e).shape == (4, 3, 8)


def test_straight_through_gradient_reaches_the_encoder_output_unchanged():
    vq = VectorQuantizer(8, 4, commitment=0.25, decay=0.9)
    z_e = torch.randn(5, 3, 4, requires_grad=True)
    q = vq(z_e)
    torch.testing.assert_close(q.z_q, vq.lookup(q.indices))  # forward value = the code
    weight = torch.randn_like(q.z_q)
    (q.z_q * weight).sum().backward()
    torch.testing.assert_close(z_e.grad, weight)               # backward = identity


def test_vq_warm_up_passes_the_continuous_latent_and_still_fits_the_codebook():
    vq = VectorQuantizer(8, 4, commitment=0.25, decay=0.9)
    z_e = torch.randn(5, 3, 4, requires_grad=True)
    off, half = vq(z_e, strength=0.0), vq(z_e, strength=0.5)
    torch.testing.assert_close(off.z_q, z_e)                    # the decoder sees z_e itself
    torch.testing.assert_close(half.z_q, 0.5 * (z_e + vq.lookup(half.indices)))
    torch.testing.assert_close(off.indices, vq(z_e).indices)    # codes are still assigned
    off.loss.backward()                                         # no commitment pull on z_e ...
    assert z_e.grad is None or torch.all(z_e.grad == 0)
    assert vq.codebook.weight.grad.abs().sum() > 0              # ... but the codebook is fitted


def test_decoder_codes_reach_every_patch_when_asked():
    x, _ = frames(2)
    for flag in (False, True):
        torch.manual_seed(0)
        model = LatentActionTokenizer(small_config(decoder_code_to_patches=flag))
        nn.init.normal_(model.decoder.to_pixels.weight, std=0.02)
        z = torch.zeros(2, 3, 16, requires_grad=True)
        model.decode(x, z).sum().backward()
        assert z.grad.abs().sum() > 0
        assert (model.decoder.code_to_patches is not None) == flag


def test_vq_usage_and_dead_code_restart():
    torch.manual_seed(0)
    vq = VectorQuantizer(4, 2, commitment=0.25, decay=0.0)  # usage = this batch's share
    vq.codebook.weight.data = torch.tensor([[0.0, 0.0], [10.0, 10.0], [-10, 10], [10, -10]])
    z = torch.randn(64, 1, 2) * 0.1                         # everything maps to code 0
    q = vq(z)
    assert torch.all(q.indices == 0) and q.perplexity.item() == pytest.approx(1.0)
    assert vq.restart_dead_codes(z, threshold=0.5) == 3
    assert torch.all(vq.codebook.weight[1:].abs() < 1.0)    # moved next to the encoder outputs
    assert vq(z).perplexity.item() > 1.0


@pytest.mark.parametrize("mode, has_global", [("local", False), ("local_global", True)])
def test_discriminator_modes(mode, has_global):
    model = LatentActionTokenizer(small_config(discriminator=mode))
    local, glob = model.discriminator(frames()[0])
    assert local.shape == (4, 16)                             # (32 / 8) ** 2 patches
    assert (glob is not None) == has_global and (glob is None or glob.shape == (4,))
    assert LatentActionTokenizer(small_config(discriminator="none")).discriminator is None


def test_config_errors_name_the_value():
    with pytest.raises(ValueError, match="discriminator must be one of.*'global'"):
        small_config(discriminator="global")
    with pytest.raises(ValueError, match="image_size 30 is not a multiple"):
        small_config(image_size=30)


def test_frozen_dinov2_gets_no_gradient():
    model = LatentActionTokenizer(small_config(freeze_dinov2=True))
    x, y = frames()
    model(x, y).z_e.sum().backward()
    assert all(p.grad is None for p in model.encoder.dinov2.parameters())
    assert model.encoder.proj.weight.grad is not None
    names = {id(p) for p in model.generator_parameters()}
    assert not any(id(p) in names for p in model.encoder.dinov2.parameters())


def test_save_load_round_trip_is_exact(tmp_path):
    torch.manual_seed(0)
    model = LatentActionTokenizer(small_config())
    with torch.no_grad():  # make the decoder non-trivial before saving
        model.decoder.to_pixels.weight.normal_(std=0.05)
    model.quantizer.usage[:] = torch.linspace(0.01, 0.2, 8)
    model.save_pretrained(tmp_path)
    assert (tmp_path / "model.safetensors").exists()
    loaded = LatentActionTokenizer.from_pretrained(tmp_path)
    model.eval(), loaded.eval()
    x, y = frames()
    a, b = model(x, y), loaded(x, y)
    assert torch.equal(a.indices, b.indices)
    assert torch.equal(a.reconstruction, b.reconstruction)
    assert torch.equal(loaded.quantizer.usage, model.quantizer.usage)
    assert loaded.config.codebook_size == 8 and loaded.config.num_latent_tokens == 3


def saved_dinov2(folder, image_mean=(0.1, 0.2, 0.3)):
    """A small random DINOv2 with its image processor, as `save_pretrained` lays them out."""
    from transformers import BitImageProcessor, Dinov2Config, Dinov2Model

    torch.manual_seed(1)
    dino = Dinov2Model(Dinov2Config(image_size=48, hidden_size=24, num_hidden_layers=2,
                                    num_attention_heads=2, patch_size=8, layerscale_value=0.5))
    dino.save_pretrained(folder)
    BitImageProcessor(image_mean=list(image_mean), image_std=[0.5, 0.5, 0.5]).save_pretrained(folder)
    return dino


def test_a_pretrained_dinov2_folder_is_loaded_and_used(tmp_path):
    import shutil

    dino = saved_dinov2(tmp_path / "dinov2")
    config = small_config(dinov2_path=str(tmp_path / "dinov2"))
    model = LatentActionTokenizer.from_config(config)
    # the folder's weights and architecture, not the config's small random DINOv2
    for name, p in dino.state_dict().items():
        assert torch.equal(model.encoder.dinov2.state_dict()[name], p), name
    assert model.encoder.dinov2.config.hidden_size == 24
    assert model.encoder.dinov2.config.layerscale_value == 0.5
    # the folder's normalisation
    assert model.encoder.mean.flatten().tolist() == pytest.approx([0.1, 0.2, 0.3])
    assert model.encoder.std.flatten().tolist() == pytest.approx([0.5, 0.5, 0.5])
    x, y = frames()                     # 32 px frames: DINOv2 interpolates its 48 px positions
    model.eval()
    out = model(x, y)
    # a trained tokenizer reloads without the DINOv2 folder
    model.save_pretrained(tmp_path / "lat")
    shutil.rmtree(tmp_path / "dinov2")
    again = LatentActionTokenizer.from_pretrained(tmp_path / "lat").eval()
    assert torch.equal(again(x, y).indices, out.indices)
    assert torch.allclose(again.encoder.mean, model.encoder.mean)


def test_a_dinov2_folder_without_its_processor_is_named(tmp_path):
    saved_dinov2(tmp_path / "dinov2")
    (tmp_path / "dinov2" / "preprocessor_config.json").unlink()
    with pytest.raises(FileNotFoundError, match="dinov2/preprocessor_config.json"):
        LatentActionTokenizer.from_config(small_config(dinov2_path=str(tmp_path / "dinov2")))
