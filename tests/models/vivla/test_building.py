"""Building a policy from a pretrained Qwen2.5-VL folder: its weights, processor and template."""

import numpy as np
import pytest
import torch
from transformers import Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration, Qwen2VLImageProcessor

from tests.models.vivla.tiny_policy import INSTRUCTIONS, TEST_BACKBONE, make_sample, tiny_config
from vivla.models.vivla import SequenceBuilder, build_policy, collate, load_tokenizer
from vivla.models.vivla.vocabulary import build_tiny_tokenizer

# Qwen2.5-VL's template for a text-only user turn (its default system prompt first).
CHAT_TEMPLATE = (
    "{% for m in messages %}{% if loop.first and m['role'] != 'system' %}<|im_start|>system\n"
    "You are a helpful assistant.<|im_end|>\n{% endif %}<|im_start|>{{ m['role'] }}\n"
    "{{ m['content'] }}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}")
IMAGE_MEAN = [0.5, 0.25, 0.125]
IMAGE_STD = [0.2, 0.3, 0.4]


def save_pretrained_qwen(folder, **config_changes):
    """A small random Qwen2.5-VL saved as a Hub copy is: weights, config, tokenizer, processor."""
    tokenizer = build_tiny_tokenizer(INSTRUCTIONS + ["You are a helpful assistant."], 300)
    tokenizer.chat_template = CHAT_TEMPLATE
    ids = {f"{name}_token_id": tokenizer.convert_tokens_to_ids(f"<|{name}|>")
           for name in ("image_pad", "video_pad", "vision_start", "vision_end")}
    special = {"image_token_id": ids["image_pad_token_id"], "video_token_id": ids["video_pad_token_id"],
               "vision_start_token_id": ids["vision_start_token_id"],
               "vision_end_token_id": ids["vision_end_token_id"]}
    text = {**TEST_BACKBONE["text_config"], "vocab_size": len(tokenizer)}
    config = Qwen2_5_VLConfig(**{**TEST_BACKBONE, "text_config": text, **special, **config_changes})
    torch.manual_seed(7)
    backbone = Qwen2_5_VLForConditionalGeneration(config)
    backbone.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    Qwen2VLImageProcessor(image_mean=IMAGE_MEAN, image_std=IMAGE_STD).save_pretrained(folder)
    return backbone, len(tokenizer)


def test_a_pretrained_folder_gives_its_weights_processor_and_chat_template(tmp_path, monkeypatch):
    pretrained, original_vocab = save_pretrained_qwen(tmp_path / "qwen")
    built = []
    init = Qwen2_5_VLForConditionalGeneration.__init__
    monkeypatch.setattr(Qwen2_5_VLForConditionalGeneration, "__init__",
                        lambda self, *a, **k: (built.append(1), init(self, *a, **k))[1])
    tokenizer = load_tokenizer(tmp_path / "qwen")
    pretrained.to(torch.bfloat16).save_pretrained(tmp_path / "qwen")   # as a Hub copy is saved
    pretrained.float()
    model = build_policy(tiny_config(backbone=None), tokenizer, tmp_path / "qwen").eval()
    assert len(built) == 1                        # loaded once, never a random one first
    assert {p.dtype for p in model.parameters()} == {torch.float32}   # training's weights

    theirs, ours = pretrained.state_dict(), model.backbone.state_dict()
    assert theirs.keys() == ours.keys()
    grown = {"model.language_model.embed_tokens.weight", "lm_head.weight"}
    for name, p in theirs.items():
        if name in grown:                         # ViVLA's tokens appended, Qwen's rows kept
            assert ours[name].shape[0] > original_vocab
            assert torch.equal(ours[name][:original_vocab], p), name
        else:
            assert torch.equal(ours[name], p), name
    assert model.config.backbone["text_config"]["hidden_size"] == 64   # the folder's config

    builder = SequenceBuilder(model.config, tokenizer)
    white = builder.pixels(np.full((1, 56, 56, 3), 255, np.uint8))
    expected = (1 - torch.tensor(IMAGE_MEAN)) / torch.tensor(IMAGE_STD)
    assert torch.allclose(white[0, :, 0, 0], expected)
    assert tokenizer.decode(builder.header) == (
        "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n<|im_start|>user\n")
    assert tokenizer.decode(builder.footer) == "<|im_end|>\n<|im_start|>assistant\n"
    out = model(**collate([builder.encode(make_sample(model.config, "full"))], model.token_ids.pad))
    assert torch.isfinite(out["loss"])

    # the trained policy reloads without the backbone folder, with the same normalisation
    model.save_pretrained(tmp_path / "policy")
    again = type(model).from_pretrained(tmp_path / "policy")
    assert again.config.image_mean == pytest.approx(IMAGE_MEAN)


def test_bf16_backbone_runs_the_forward_pass(tmp_path):
    save_pretrained_qwen(tmp_path / "qwen")
    tokenizer = load_tokenizer(tmp_path / "qwen")
    model = build_policy(tiny_config(backbone=None), tokenizer, tmp_path / "qwen",
                         dtype=torch.bfloat16).eval()
    assert {p.dtype for p in model.parameters()} == {torch.bfloat16}
    assert model.action_mean.dtype == model.state_std.dtype == torch.float32
    builder = SequenceBuilder(model.config, tokenizer)
    out = model(**collate([builder.encode(make_sample(model.config, "full"))], model.token_ids.pad))
    assert torch.isfinite(out["loss"]) and out["action_l1"] > 0


def test_a_backbone_that_does_not_match_its_tokenizer_is_named(tmp_path):
    save_pretrained_qwen(tmp_path / "qwen", image_token_id=3)
    with pytest.raises(ValueError, match=r"qwen/config.json: image_token_id is 3 but the tokenizer"):
        build_policy(tiny_config(backbone=None), load_tokenizer(tmp_path / "qwen"), tmp_path / "qwen")


def test_a_processor_with_other_patches_is_named(tmp_path):
    save_pretrained_qwen(tmp_path / "qwen")
    Qwen2VLImageProcessor(patch_size=16).save_pretrained(tmp_path / "qwen")
    with pytest.raises(ValueError, match=r"preprocessor_config.json: patch_size is 16 but the vision"):
        build_policy(tiny_config(backbone=None), load_tokenizer(tmp_path / "qwen"), tmp_path / "qwen")
