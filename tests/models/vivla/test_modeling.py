"""Losses, save/load round trip, LoRA (base untouched, adapter and merged model both loadable)."""

import numpy as np
import pytest
import torch

from tests.models.vivla.tiny_policy import make_policy, make_sample
from vivla.models.vivla import ViVLAConfig, ViVLAForActionPrediction, collate


def _batch(model, builder, kinds=("full", "reasoning", "no_video", "localisation"), masked=False):
    enc = [builder.encode(make_sample(model.config, k, seed=i),
                          np.random.default_rng(i) if masked else None)
           for i, k in enumerate(kinds)]
    return collate(enc, model.token_ids.pad)


def test_losses_are_finite_and_decrease_on_a_fixed_batch(tiny_policy):
    model, _, builder = tiny_policy
    model.train()
    batch = _batch(model, builder, masked=True)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(15):
        out = model(**batch)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["loss"].item())
    assert all(np.isfinite(losses))
    assert losses[-1] < 0.7 * losses[0]
    for key in ("code_loss", "structure_loss", "action_l1"):
        assert key in out


def test_action_decoder_gets_gradients_from_the_l1_only_through_act_states(tiny_policy):
    model, _, builder = tiny_policy
    out = model(**_batch(model, builder, kinds=("full",)))
    out["action_l1"].backward()
    assert model.action_decoder.query.grad.abs().sum() > 0
    emb = model.get_input_embeddings().weight.grad
    act = model.token_ids.act_query
    assert emb[act].abs().sum() > 0           # the ACT query embedding is learned


def test_save_load_round_trip_is_exact(tiny_policy, tmp_path):
    model, tok, builder = tiny_policy
    model.set_action_stats(torch.arange(7.0), torch.full((7,), 2.0))
    batch = _batch(model, builder)
    with torch.no_grad():
        ref = model(**batch)
    model.save_pretrained(tmp_path)
    tok.save_pretrained(tmp_path)
    assert (tmp_path / "model.safetensors").exists()
    loaded = ViVLAForActionPrediction.from_pretrained(tmp_path).eval()
    with torch.no_grad():
        out = loaded(**batch)
    for k in ref:
        assert torch.equal(ref[k], out[k]), k
    assert torch.equal(loaded.action_mean, torch.arange(7.0))
    assert loaded.config.token_ids == model.config.token_ids


@pytest.mark.parametrize("lora", [False, True])
def test_gradient_checkpointing_gives_the_same_gradients(lora):
    from peft import get_peft_model

    from vivla.config import PolicyParams
    from vivla.policy.train import lora_config

    model, _, builder = make_policy()
    model.config.backbone["text_config"]["attention_dropout"] = 0.0
    no_dropout = PolicyParams(posttrain={"lora": {"dropout": 0.0}})
    net = get_peft_model(model, lora_config(no_dropout)) if lora else model
    net.train()
    batch = _batch(model, builder)

    def gradients():
        net.zero_grad(set_to_none=True)
        net(**batch)["loss"].backward()
        return {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}

    plain = gradients()
    model.activation_checkpointing_enable({"use_reentrant": False})
    assert model.backbone.model.language_model.gradient_checkpointing
    checkpointed = gradients()
    assert plain.keys() == checkpointed.keys() and any("layers" in n for n in plain)
    for name, g in plain.items():
        assert torch.allclose(g, checkpointed[name], atol=1e-6), name


def test_lora_leaves_the_base_weights_unchanged_and_merges(tiny_policy, tmp_path):
    from peft import PeftModel, get_peft_model

    from vivla.config import PolicyParams
    from vivla.policy.train import lora_config

    model, tok, builder = tiny_policy
    before = {k: v.clone() for k, v in model.state_dict().items()}
    peft_model = get_peft_model(model, lora_config(PolicyParams()))
    trainable = [n for n, p in peft_model.named_parameters() if p.requires_grad]
    assert trainable and all(("lora_" in n) or ("action_decoder" in n) for n in trainable)
    assert not any("visual" in n for n in trainable)
    peft_model.train()
    opt = torch.optim.AdamW([p for p in peft_model.parameters() if p.requires_grad], lr=1e-2)
    batch = _batch(model, builder)
    for _ in range(3):
        out = peft_model(**batch)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    base = peft_model.base_model.model
    for name, value in base.state_dict().items():
        key = name.replace(".base_layer", "")
        if "lora_" in name or "modules_to_save" in name or key not in before:
            continue
        if "original_module" in name:
            key = key.replace(".original_module", "")
        assert torch.equal(value, before[key]), name
    peft_model.eval()
    with torch.no_grad():
        adapted = peft_model(**batch)
    peft_model.save_pretrained(tmp_path / "adapter")
    # the adapter reloads onto a fresh copy of the base
    fresh, _, _ = make_policy()
    reloaded = PeftModel.from_pretrained(fresh, tmp_path / "adapter").eval()
    with torch.no_grad():
        again = reloaded(**batch)
    torch.testing.assert_close(again["loss"], adapted["loss"])
    merged = peft_model.merge_and_unload()
    merged.save_pretrained(tmp_path / "merged")
    m2 = ViVLAForActionPrediction.from_pretrained(tmp_path / "merged").eval()
    with torch.no_grad():
        out = m2(**batch)
    torch.testing.assert_close(out["loss"], adapted["loss"], rtol=1e-4, atol=1e-5)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="decoding"):
        ViVLAConfig(decoding="beam")
    with pytest.raises(ValueError, match="multiple of 28"):
        ViVLAConfig(image_size=100)
    with pytest.raises(ValueError, match="max_parallel_tokens"):
        ViVLAConfig(video_latents=40, num_latent_tokens=4, max_parallel_tokens=64)


def _square_samples(config, n=16, seed=0, state=False):
    """Observations with a red square whose position IS the action: only the image says it."""
    from vivla.models.vivla import PolicySample

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = np.full((64, 64, 3), 40, np.uint8)
        y, x = rng.integers(0, 48, 2)
        img[y:y + 16, x:x + 16] = (230, 60, 60)
        a = np.zeros((config.action_chunk, 7), np.float32)
        a[:, 0], a[:, 1] = (x / 48 - 0.5) * 3, (y / 48 - 0.5) * 3
        out.append(PolicySample(observation=img, instruction="pick up the ketchup", kind="no_video",
                                agent_codes=np.zeros((1, config.num_latent_tokens), np.int64),
                                actions=a, state=rng.normal(size=8).astype(np.float32) if state else None))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("context", ["act_and_observation", "act"])
def test_action_path_fits_actions_only_the_observation_determines(context):
    """The collapse of issue 12: at a uniform lr of 1e-3 the random backbone's states stopped
    varying with the image and the decoder predicted the median (L1 ratio ~1.0 for both
    contexts, 200-300 steps). With the backbone at 1e-4 and the decoder at 1e-3 both fit."""
    from vivla.config import PolicyTrainParams
    from vivla.policy.train import parameter_groups

    torch.manual_seed(0)
    model, _, builder = make_policy(seed=0, action_decoder_context=context, state_dim=8)
    model.train()
    batch = collate([builder.encode(s) for s in _square_samples(model.config, state=True)],
                    model.token_ids.pad)
    median = (batch["actions"] - batch["actions"].median(0).values).abs().mean().item()
    opt = torch.optim.AdamW(parameter_groups(model, PolicyTrainParams(lr=1e-4, action_decoder_lr=1e-3)),
                            weight_decay=0.0)          # the pipeline's
    steps = 200 if context == "act_and_observation" else 400
    for _ in range(steps):
        out = model(**batch)
        opt.zero_grad()
        out["action_l1"].backward()
        opt.step()
    assert out["action_l1"].item() < 0.6 * median


def test_decoder_needs_the_state_it_was_built_for():
    model, _, builder = make_policy(seed=0, state_dim=8)
    sample = make_sample(model.config, "full")
    with pytest.raises(ValueError, match="state_dim=8"):
        builder.encode(sample)
    sample.state = np.zeros(5, np.float32)
    with pytest.raises(ValueError, match="state has shape"):
        builder.encode(sample)
