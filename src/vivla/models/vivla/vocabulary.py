"""ViVLA's extended vocabulary and the tiny scale's locally trained tokenizer.

Added to the backbone's vocabulary (embeddings resized):
``<|lact_k|>`` (k = 0..K-1, the tokenizer's codes), the query tokens ``<|lact|>``
and ``<|act|>``, ``<|start_lact_n|>`` / ``<|start_act_n|>`` (n = 1..MAX_N: a block
of n queries follows) and ``<|pos_j|>`` (temporal localisation answers).
At the tiny scale the text vocabulary is a byte-level BPE trained on the seen
instructions (no download); at the paper scale it is Qwen's own tokenizer from
a path. Both get Qwen2.5-VL's chat and vision special tokens.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from transformers import PreTrainedTokenizerBase, PreTrainedTokenizerFast

# Qwen2.5-VL's own special tokens (the backbone's config refers to them by id).
QWEN_SPECIAL = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>",
                "<|vision_end|>", "<|image_pad|>", "<|video_pad|>"]
LACT_QUERY = "<|lact|>"
ACT_QUERY = "<|act|>"


def code_token(k: int) -> str:
    return f"<|lact_{k}|>"


def start_lact_token(n: int) -> str:
    return f"<|start_lact_{n}|>"


def start_act_token(n: int) -> str:
    return f"<|start_act_{n}|>"


def position_token(j: int) -> str:
    return f"<|pos_{j}|>"


def policy_tokens(codebook_size: int, max_parallel: int, max_groups: int) -> list[str]:
    """Every token ViVLA adds, in a fixed order."""
    return ([code_token(k) for k in range(codebook_size)] + [LACT_QUERY, ACT_QUERY]
            + [start_lact_token(n) for n in range(1, max_parallel + 1)]
            + [start_act_token(n) for n in range(1, max_parallel + 1)]
            + [position_token(j) for j in range(max_groups + 1)])


def build_tiny_tokenizer(texts: Iterable[str], vocab_size: int = 512) -> PreTrainedTokenizerFast:
    """A byte-level BPE trained on ``texts`` (instructions), with Qwen's special tokens."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=QWEN_SPECIAL,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
                                  show_progress=False)
    corpus = list(texts) + ["user\n", "assistant\n"]
    tok.train_from_iterator(corpus, trainer=trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|im_end|>",
                                   pad_token="<|endoftext|>",
                                   additional_special_tokens=QWEN_SPECIAL[1:])


def add_policy_tokens(tokenizer: PreTrainedTokenizerBase, codebook_size: int, max_parallel: int,
                      max_groups: int) -> int:
    """Add ViVLA's tokens (idempotent); returns the number newly added."""
    missing = [t for t in policy_tokens(codebook_size, max_parallel, max_groups)
               if t not in tokenizer.get_vocab()]
    return tokenizer.add_tokens(missing, special_tokens=True) if missing else 0


@dataclass(frozen=True)
class TokenIds:
    """Ids of every token the sequence builder and the decoders use."""

    pad: int
    im_start: int
    im_end: int
    vision_start: int
    vision_end: int
    image_pad: int
    video_pad: int
    lact_query: int
    act_query: int
    codes: tuple[int, ...]
    start_lact: tuple[int, ...]   # index n - 1 -> START_LACT_n
    start_act: tuple[int, ...]
    positions: tuple[int, ...]

    @classmethod
    def from_tokenizer(cls, tokenizer: PreTrainedTokenizerBase, codebook_size: int,
                       max_parallel: int, max_groups: int) -> TokenIds:
        vocab = tokenizer.get_vocab()

        def tid(token: str) -> int:
            if token not in vocab:
                raise KeyError(f"tokenizer has no token {token!r}; call add_policy_tokens first")
            return vocab[token]

        return cls(pad=tid("<|endoftext|>"), im_start=tid("<|im_start|>"), im_end=tid("<|im_end|>"),
                   vision_start=tid("<|vision_start|>"), vision_end=tid("<|vision_end|>"),
                   image_pad=tid("<|image_pad|>"), video_pad=tid("<|video_pad|>"),
                   lact_query=tid(LACT_QUERY), act_query=tid(ACT_QUERY),
                   codes=tuple(tid(code_token(k)) for k in range(codebook_size)),
                   start_lact=tuple(tid(start_lact_token(n)) for n in range(1, max_parallel + 1)),
                   start_act=tuple(tid(start_act_token(n)) for n in range(1, max_parallel + 1)),
                   positions=tuple(tid(position_token(j)) for j in range(max_groups + 1)))

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict) -> TokenIds:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
