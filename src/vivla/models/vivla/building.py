"""Build a ViVLA model and its tokenizer: tiny (random, local BPE) or from a pretrained Qwen2.5-VL."""

from __future__ import annotations

import copy
from pathlib import Path

import torch
from transformers import AutoTokenizer, PreTrainedTokenizerBase, Qwen2_5_VLForConditionalGeneration

from vivla.models.pretrained import image_processor_settings
from vivla.models.vivla.configuration_vivla import ViVLAConfig
from vivla.models.vivla.modeling_vivla import ViVLAForActionPrediction
from vivla.models.vivla.vocabulary import TokenIds, add_policy_tokens


def _pad_vocab(n: int, multiple: int = 64) -> int:
    return (n + multiple - 1) // multiple * multiple


def build_policy(config: ViVLAConfig, tokenizer: PreTrainedTokenizerBase,
                 backbone_path: str | Path | None = None,
                 dtype: torch.dtype | None = None) -> ViVLAForActionPrediction:
    """A fresh policy: ViVLA's tokens added to ``tokenizer``, embeddings sized to it.

    With ``backbone_path`` the Qwen2.5-VL weights come from that folder (never a
    download; in ``dtype``, float32 by default) and ``config.backbone`` and the
    image normalisation are replaced by the folder's; otherwise the backbone is a random
    model of ``config.backbone`` (the tiny scale).
    """
    add_policy_tokens(tokenizer, config.codebook_size, config.max_parallel_tokens,
                      config.max_video_groups)
    ids = TokenIds.from_tokenizer(tokenizer, config.codebook_size, config.max_parallel_tokens,
                                  config.max_video_groups)
    config = copy.deepcopy(config)
    config.token_ids = ids.to_dict()
    vocab = _pad_vocab(len(tokenizer))
    special = {"image_token_id": ids.image_pad, "video_token_id": ids.video_pad,
               "vision_start_token_id": ids.vision_start, "vision_end_token_id": ids.vision_end}
    if backbone_path is not None:
        # float32 unless asked: training keeps float32 weights (a Hub copy is saved in bf16)
        backbone = Qwen2_5_VLForConditionalGeneration.from_pretrained(
            backbone_path, local_files_only=True, dtype=dtype or torch.float32)
        _check_pretrained(Path(backbone_path), backbone.config, special)
        # Grow only: the pretrained rows (and a checkpoint's padding) stay where they are.
        if vocab > backbone.get_input_embeddings().num_embeddings:
            backbone.resize_token_embeddings(vocab, mean_resizing=True)
        settings = image_processor_settings(backbone_path)
        config.image_mean, config.image_std = settings["image_mean"], settings["image_std"]
        config.backbone = backbone.config.to_dict()
        return _cast(ViVLAForActionPrediction(config, backbone), dtype)
    backbone_cfg = copy.deepcopy(config.backbone)
    text = backbone_cfg.setdefault("text_config", {})
    text.update(vocab_size=vocab, bos_token_id=ids.pad, eos_token_id=ids.im_end, pad_token_id=ids.pad)
    backbone_cfg.update(special)
    config.backbone = backbone_cfg
    return _cast(ViVLAForActionPrediction(config), dtype)


def _cast(model: ViVLAForActionPrediction, dtype: torch.dtype | None) -> ViVLAForActionPrediction:
    """Weights in ``dtype``; the normalisation statistics stay float32 (actions are
    de-normalised with them, and numpy has no bfloat16)."""
    if dtype is None:
        return model
    model.to(dtype)
    for name in ("action_mean", "action_std", "state_mean", "state_std"):
        setattr(model, name, getattr(model, name).float())
    return model


def _check_pretrained(folder: Path, backbone_config, special: dict[str, int]) -> None:
    """The folder's config must refer to the tokenizer's vision tokens, and its image
    processor must cut the patches its vision tower was built for."""
    for field, token_id in special.items():
        if getattr(backbone_config, field, None) != token_id:
            raise ValueError(f"{folder / 'config.json'}: {field} is "
                             f"{getattr(backbone_config, field, None)} but the tokenizer gives "
                             f"{token_id}: the backbone and tokenizer folders do not match")
    settings = image_processor_settings(folder)
    vision = backbone_config.vision_config
    for field, ours in (("patch_size", vision.patch_size), ("merge_size", vision.spatial_merge_size),
                        ("temporal_patch_size", vision.temporal_patch_size)):
        if field in settings and settings[field] != ours:
            raise ValueError(f"{folder / 'preprocessor_config.json'}: {field} is "
                             f"{settings[field]} but the vision tower's is {ours}")


def load_tokenizer(path: str | Path) -> PreTrainedTokenizerBase:
    return AutoTokenizer.from_pretrained(str(path), local_files_only=True)
