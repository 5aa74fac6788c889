"""Inference: cache the expert-video prefix once, then decode each control step.

``parallel_decode`` lays out the whole answer at once (every block opened with
the START_*_n the config expects, slots holding query tokens) and runs ONE
forward; the model's own START predictions then verify the guess. A block whose
predicted size differs is re-laid with the predicted n and the step re-run from
the cached prefix, so the result is exactly what block-by-block decoding gives
(the blocks before it are unaffected: attention is causal). ``token_by_token``
feeds one token per forward (the autoregressive variant's decoding; on a
parallel model it gives the same outputs, which the tests check).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from transformers import DynamicCache

from vivla.models.vivla.modeling_vivla import ViVLAForActionPrediction
from vivla.models.vivla.processing_vivla import SequenceBuilder, VisionItem, _Layout


@dataclass
class Prefix:
    """Key/value states of one episode's constant prefix (header + expert video)."""

    keys: list[torch.Tensor]       # per layer (1, kv_heads, P, head_dim)
    values: list[torch.Tensor]
    length: int
    next_position: int
    with_video: bool


@dataclass
class StepOutput:
    expert_codes: np.ndarray | None  # (B, n) or None without video
    agent_codes: np.ndarray          # (B, m)
    actions: np.ndarray              # (B, chunk, action_dim), robot units
    forwards: int                    # language-model forward passes of the step
    sizes: list[list[int]]           # per episode: the size of every block, as decoded


@torch.no_grad()
def encode_prefix(model: ViVLAForActionPrediction, builder: SequenceBuilder,
                  video: np.ndarray | None, times: np.ndarray | None) -> Prefix:
    lay, vision = builder.prefix(video, times, rng=None)
    ids = torch.tensor(lay.ids)[None]
    pos = torch.from_numpy(np.concatenate(lay.pos, axis=1).astype(np.int64))[:, None]
    _, cache = model.hidden_states(ids, pos, None, vision, cache=DynamicCache(), use_cache=True)
    layers = cache.layers
    return Prefix([ly.keys for ly in layers], [ly.values for ly in layers], len(lay),
                  lay.cursor, video is not None)


def _batched_cache(prefixes: list[Prefix]) -> DynamicCache:
    cache = DynamicCache()
    for i in range(len(prefixes[0].keys)):
        cache.update(torch.cat([p.keys[i] for p in prefixes]),
                     torch.cat([p.values[i] for p in prefixes]), i)
    return cache


def _step_layout(builder: SequenceBuilder, prefix: Prefix, observation: np.ndarray,
                 instruction: str | None, sizes: list[int]) -> tuple[_Layout, list[VisionItem], list]:
    """Observation, instruction and an answer skeleton with blocks of the given sizes."""
    lay, vision = _Layout(prefix.next_position), []
    builder.prompt_rest(lay, vision, observation, instruction)
    blocks: list[tuple[str, int, int]] = []
    plan = builder.answer_plan(prefix.with_video)
    for (kind, _), n in zip(plan, sizes, strict=True):
        builder._block(lay, kind, None, n, blocks)
    return lay, vision, blocks


def _forward_steps(model, prefixes: list[Prefix], layouts: list[_Layout],
                   visions: list[list[VisionItem]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Hidden states (B, L, D) of the step parts, right-padded, on top of the cached prefixes,
    and their token ids (B, L)."""
    n = max(len(ly) for ly in layouts)
    b = len(layouts)
    pad = model.token_ids.pad
    ids = torch.full((b, n), pad, dtype=torch.long)
    pos = torch.zeros((3, b, n), dtype=torch.long)
    mask = torch.zeros((b, prefixes[0].length + n), dtype=torch.long)
    mask[:, : prefixes[0].length] = 1
    for i, ly in enumerate(layouts):
        ids[i, : len(ly)] = torch.tensor(ly.ids)
        pos[:, i, : len(ly)] = torch.from_numpy(np.concatenate(ly.pos, axis=1).astype(np.int64))
        mask[i, prefixes[0].length: prefixes[0].length + len(ly)] = 1
    vision = [v for vs in visions for v in vs]
    hidden, _ = model.hidden_states(ids, pos, mask, vision, cache=_batched_cache(prefixes),
                                    use_cache=True)
    return hidden, ids


def _state_row(states: list[np.ndarray | None] | None, i: int) -> torch.Tensor | None:
    if states is None or states[i] is None:
        return None
    return torch.as_tensor(np.asarray(states[i], dtype=np.float32))[None]


def _start_choice(model, hidden: torch.Tensor, kind: str) -> int:
    ids = model.token_ids
    starts = list(ids.start_lact if kind == "lact" else ids.start_act)
    return int(model.token_logits(hidden, starts).argmax(-1)) + 1


@torch.no_grad()
def parallel_decode(model: ViVLAForActionPrediction, builder: SequenceBuilder,
                    prefixes: list[Prefix], observations: list[np.ndarray],
                    instructions: list[str | None],
                    states: list[np.ndarray | None] | None = None) -> StepOutput:
    """One control step for a batch of episodes whose prefixes have equal length
    (``states``: each episode's proprioceptive state, for a model that reads one)."""
    if len({p.length for p in prefixes}) != 1 or len({p.with_video for p in prefixes}) != 1:
        raise ValueError("a batch must share the prefix layout (group episodes by condition)")
    plan = builder.answer_plan(prefixes[0].with_video)
    sizes = [[n for _, n in plan] for _ in prefixes]
    done = [False] * len(prefixes)
    results: list[dict] = [{} for _ in prefixes]
    forwards = 0
    while not all(done):
        todo = [i for i, d in enumerate(done) if not d]
        built = [_step_layout(builder, prefixes[i], observations[i], instructions[i], sizes[i])
                 for i in todo]
        hidden, ids = _forward_steps(model, [prefixes[i] for i in todo], [b[0] for b in built],
                                     [b[1] for b in built])
        forwards += 1
        for row, i in enumerate(todo):
            _, _, blocks = built[row]
            h = hidden[row]
            codes = []
            for b, (kind, start, n) in enumerate(blocks):
                predicted = _start_choice(model, h[start - 1], kind)
                if predicted != n:            # the guess was wrong: re-lay this block
                    sizes[i] = sizes[i][:b] + [predicted] + sizes[i][b + 1:]
                    break
                if kind == "lact":
                    codes.append(model.code_logits(h[start: start + n]).argmax(-1))
                else:
                    act = h[start + 1: start + 1 + n][None]
                    obs = model.observation_states(h[None], ids[row][None])
                    results[i]["actions"] = model.decode_actions(act, None, obs,
                                                                 _state_row(states, i))[0]
            else:
                results[i]["codes"] = codes
                results[i]["sizes"] = [n for _, _, n in blocks]
                done[i] = True
    return _collect(results, prefixes[0].with_video, forwards)


def _collect(results: list[dict], with_video: bool, forwards: int) -> StepOutput:
    def stack(idx: int) -> np.ndarray:
        rows = [r["codes"][idx].cpu().numpy() for r in results]
        width = max(len(r) for r in rows)
        out = np.full((len(rows), width), -1, dtype=np.int64)
        for k, r in enumerate(rows):
            out[k, : len(r)] = r
        return out

    return StepOutput(expert_codes=stack(0) if with_video else None,
                      agent_codes=stack(1 if with_video else 0),
                      actions=torch.stack([r["actions"] for r in results]).float().cpu().numpy(),
                      forwards=forwards, sizes=[r["sizes"] for r in results])


@torch.no_grad()
def token_by_token(model: ViVLAForActionPrediction, builder: SequenceBuilder, prefix: Prefix,
                   observation: np.ndarray, instruction: str | None,
                   state: np.ndarray | None = None) -> StepOutput:
    """Decode one episode's step one token per forward (KV cache in between)."""
    ids = model.token_ids
    cache = _batched_cache([prefix])
    lay, vision = _Layout(prefix.next_position), []
    builder.prompt_rest(lay, vision, observation, instruction)
    length = prefix.length

    def run(token_ids: list[int], positions: np.ndarray, items: list[VisionItem]) -> torch.Tensor:
        nonlocal length
        n = len(token_ids)
        mask = torch.ones((1, length + n), dtype=torch.long)
        hidden, _ = model.hidden_states(torch.tensor(token_ids)[None],
                                        torch.from_numpy(positions.astype(np.int64))[:, None],
                                        mask, items, cache=cache, use_cache=True)
        length += n
        return hidden[0]

    forwards = 1
    prompt_hidden = run(lay.ids, np.concatenate(lay.pos, axis=1), vision)
    h = prompt_hidden[-1]
    cursor = lay.cursor
    result: dict = {"codes": [], "sizes": []}
    autoregressive = model.config.decoding == "autoregressive"
    for kind, _ in builder.answer_plan(prefix.with_video):
        n = _start_choice(model, h, kind)
        result["sizes"].append(n)
        start = (ids.start_lact if kind == "lact" else ids.start_act)[n - 1]
        h = run([start], np.full((3, 1), cursor), [])[-1]
        cursor += 1
        forwards += 1
        codes, acts = [], []
        for _ in range(n):
            if kind == "lact":
                code = int(model.code_logits(h).argmax(-1))
                codes.append(code)
                token = ids.codes[code] if autoregressive else ids.lact_query
            else:
                token = ids.act_query
            h = run([token], np.full((3, 1), cursor), [])[-1]
            cursor += 1
            forwards += 1
            if kind == "act":
                acts.append(h)
        if kind == "lact":
            result["codes"].append(torch.tensor(codes))
        else:
            obs = model.observation_states(prompt_hidden[None], torch.tensor(lay.ids)[None])
            result["actions"] = model.decode_actions(torch.stack(acts)[None], None, obs,
                                                     _state_row([state], 0))[0]
    return _collect([result], prefix.with_video, forwards)
