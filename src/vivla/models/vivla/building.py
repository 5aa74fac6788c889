"""Build a ViVLA model and its tokenizer: tiny (random, local BPE) or from a pretrained Qwen2.5-VL."""

from __future__ import annotations

import copy
from pathlib import Path

from transformers import AutoTokenizer, PreTrainedTokenizerBase, Qwen2_5_VLForConditionalGeneration

from vivla.models.vivla.configuration_vivla import ViVLAConfig
from vivla.models.vivla.modeling_vivla import ViVLAForActionPrediction
from vivla.models.vivla.vocabulary import TokenIds, add_policy_tokens


def _pad_vocab(n: int, multiple: int = 64) -> int:
    return (n + multiple - 1) // multiple * multiple


def build_policy(config: ViVLAConfig, tokenizer: PreTrainedTokenizerBase,
                 backbone_path: str | Path | None = None) -> ViVLAForActionPrediction:
    """A fresh policy: ViVLA's tokens added to ``tokenizer``, embeddings sized to it.

    With ``backbone_path`` the Qwen2.5-VL weights come from that folder (never a
    download) and ``config.backbone`` is replaced by its config; otherwise the
    backbone is a random model of ``config.backbone`` (the tiny scale).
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
        backbone = Qwen2_5_VLForConditionalGeneration.from_pretrained(
            backbone_path, local_files_only=True)
        backbone.resize_token_embeddings(vocab)
        config.backbone = backbone.config.to_dict()
        model = ViVLAForActionPrediction(config)
        model.backbone = backbone
        return model
    backbone_cfg = copy.deepcopy(config.backbone)
    text = backbone_cfg.setdefault("text_config", {})
    text.update(vocab_size=vocab, bos_token_id=ids.pad, eos_token_id=ids.im_end, pad_token_id=ids.pad)
    backbone_cfg.update(special)
    config.backbone = backbone_cfg
    return ViVLAForActionPrediction(config)


def load_tokenizer(path: str | Path) -> PreTrainedTokenizerBase:
    return AutoTokenizer.from_pretrained(str(path), local_files_only=True)
