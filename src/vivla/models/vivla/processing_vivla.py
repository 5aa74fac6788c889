"""Sequence building for ViVLA: Qwen2-VL patches, temporal-spatial masking, token layout.

One sample is laid out as (the paper's order)::

    <|im_start|>user\n [video] [agent observation: static camera (, wrist)] instruction <|im_end|>\n<|im_start|>assistant\n
    START_LACT_n  q q ... q      expert video's latent actions (fine-grained reasoning)
    START_LACT_m  q ... q        the agent's next latent actions
    START_ACT_k   a ... a        robot action queries (pooled by the action decoder)
    <|im_end|>

A block ``START_X_n`` + n slots is trained with next-token targets: the START
position predicts the first code, slot i predicts code i+1 and the last slot
predicts the next START (or the end). In ``parallel`` decoding every slot holds
the same query embedding (LACT / ACT), so no ground-truth code is ever an input;
``autoregressive`` feeds the ground-truth codes instead (teacher forcing): same
layout, same targets, one flag. The first part up to the end of the video
(``prefix``) does not change during an episode and is what the policy caches.

Positions are Qwen2.5-VL's 3-D M-RoPE ids, computed here rather than by
``get_rope_index`` because masking drops tokens: a kept video token keeps the
(time, row, column) it had in the full video, and the positions after a video
do not depend on what was dropped (absolute time is preserved).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from vivla.models.vivla.configuration_vivla import ViVLAConfig
from vivla.models.vivla.vocabulary import TokenIds

SAMPLE_KINDS = ("full", "reasoning", "no_video", "localisation")
IGNORE = -100
# The user turn's frame without a chat template (the tiny tokenizer): Qwen's, no system prompt.
DEFAULT_HEADER = "<|im_start|>user\n"
DEFAULT_FOOTER = "<|im_end|>\n<|im_start|>assistant\n"


@dataclass
class PolicySample:
    """One training or evaluation sample before tokenisation."""

    observation: np.ndarray                    # uint8 (H, W, 3) the agent's current frame, or
                                               # (2, H, W, 3) static and wrist (wrist_view)
    instruction: str
    video: np.ndarray | None = None            # uint8 (F, H, W, 3): the expert video
    video_times: np.ndarray | None = None      # (F,) seconds of each video frame
    kind: str = "full"
    expert_codes: np.ndarray | None = None     # (video_latents, l_z) code indices
    agent_codes: np.ndarray | None = None      # (agent_latents, l_z)
    actions: np.ndarray | None = None          # (chunk, action_dim), normalised
    action_mask: np.ndarray | None = None      # (chunk,) 1 = a target, 0 = past the end or after a push
    insert_group: int | None = None            # localisation: observation placed before this group
    state: np.ndarray | None = None            # (state_dim,) proprioceptive state, robot units

    def __post_init__(self) -> None:
        if self.kind not in SAMPLE_KINDS:
            raise ValueError(f"sample kind must be one of {SAMPLE_KINDS}, got {self.kind!r}")
        if self.kind != "no_video" and self.video is None:
            raise ValueError(f"a {self.kind!r} sample needs an expert video")


@dataclass
class VisionItem:
    """Patches of one image or (temporally masked) video, and the merged tokens kept."""

    pixels: torch.Tensor          # (patches, 3 * 2 * 14 * 14), Qwen2-VL patch order
    grid_thw: tuple[int, int, int]
    keep: torch.Tensor | None     # indices of the merged tokens kept (None: all)

    @property
    def num_tokens(self) -> int:
        if self.keep is not None:
            return len(self.keep)
        t, h, w = self.grid_thw
        return t * h * w // 4


@dataclass
class Encoded:
    """A laid-out sequence: ids, positions, vision inputs and every target."""

    input_ids: torch.Tensor                    # (L,)
    position_ids: torch.Tensor                 # (3, L)
    vision: list[VisionItem]
    code_targets: torch.Tensor                 # (L,) code index predicted at each position, or -100
    struct_targets: torch.Tensor               # (L,) token id predicted (START / end / position), or -100
    act_positions: torch.Tensor                # (k,) positions of the ACT queries (empty: none)
    actions: torch.Tensor                      # (chunk, action_dim)
    action_mask: torch.Tensor                  # (chunk,)
    state: torch.Tensor                        # (state_dim,) robot units (zeros: none given)
    prompt_length: int                         # tokens before the answer
    prefix_length: int                         # tokens of the cacheable prefix (through the video)
    blocks: list[tuple[str, int, int]] = field(default_factory=list)  # (kind, start index, n)

    def __len__(self) -> int:
        return len(self.input_ids)


class _Layout:
    """Accumulates tokens with their M-RoPE positions and targets."""

    def __init__(self, start: int = 0):
        self.ids: list[int] = []
        self.pos: list[np.ndarray] = []
        self.code: list[int] = []
        self.struct: list[int] = []
        self.cursor = start

    def __len__(self) -> int:
        return len(self.ids)

    def text(self, ids: list[int]) -> None:
        n = len(ids)
        self.ids += ids
        self.pos.append(np.broadcast_to(np.arange(self.cursor, self.cursor + n), (3, n)))
        self.code += [IGNORE] * n
        self.struct += [IGNORE] * n
        self.cursor += n

    def vision(self, pad_id: int, t_pos: np.ndarray, groups: np.ndarray, gh: int, gw: int,
               keep: np.ndarray | None, extent_t: int) -> None:
        """Tokens of the kept groups (and kept merged tokens) at their original positions."""
        tt, hh, ww = np.meshgrid(t_pos[groups], np.arange(gh), np.arange(gw), indexing="ij")
        p = np.stack([tt.ravel(), hh.ravel(), ww.ravel()]) + self.cursor
        if keep is not None:
            p = p[:, keep]
        n = p.shape[1]
        self.ids += [pad_id] * n
        self.pos.append(p)
        self.code += [IGNORE] * n
        self.struct += [IGNORE] * n
        self.cursor += max(extent_t, gh - 1, gw - 1) + 1

    def answer(self, token: int, target: str, value: int | None = None) -> None:
        """Append one answer token; its target sits on the previous position."""
        if target == "struct":
            self.struct[-1] = token
        elif target == "code":
            self.code[-1] = int(value)
        self.text([token])


def chat_frame(tokenizer) -> tuple[str, str]:
    """The text before and after a user message (up to the assistant's turn).

    From the tokenizer's chat template where it has one (Qwen2.5-VL's adds its default system
    prompt), so the policy is prompted the way the pretrained backbone was tuned.
    """
    if not getattr(tokenizer, "chat_template", None):
        return DEFAULT_HEADER, DEFAULT_FOOTER
    marker = "\x00VIVLA_USER_MESSAGE\x00"
    text = tokenizer.apply_chat_template([{"role": "user", "content": marker}], tokenize=False,
                                         add_generation_prompt=True)
    if text.count(marker) != 1:
        raise ValueError(f"the tokenizer's chat template does not place a user message once "
                         f"(rendered {text!r})")
    header, footer = text.split(marker)
    return header, footer


class SequenceBuilder:
    """Turns `PolicySample`s into `Encoded` sequences (and the pieces inference needs)."""

    def __init__(self, config: ViVLAConfig, tokenizer):
        if not config.token_ids:
            raise ValueError("config.token_ids is empty: build the model with vivla.models.vivla"
                             ".build_policy (it adds the tokens and records their ids)")
        self.config = config
        self.ids = TokenIds.from_dict(config.token_ids)
        self.tokenizer = tokenizer
        vision = config.backbone["vision_config"]
        self.patch = vision.get("patch_size", 14)
        self.merge = vision.get("spatial_merge_size", 2)
        self.temporal_patch = vision.get("temporal_patch_size", 2)
        self.tokens_per_second = vision.get("tokens_per_second", 2)
        self.grid = config.image_size // self.patch          # patches per side
        self.merged = self.grid // self.merge                # merged tokens per side
        header, footer = chat_frame(tokenizer)
        self.header, self.footer = self._tok(header), self._tok(footer)
        self.mean = torch.tensor(config.image_mean, dtype=torch.float32).view(1, 3, 1, 1)
        self.std = torch.tensor(config.image_std, dtype=torch.float32).view(1, 3, 1, 1)
        self._instruction_cache: dict[str, list[int]] = {}
        # (temporal, spatial) ratios used instead of drawing them (benchmarks, ablations)
        self.fixed_mask_ratios: tuple[float, float] | None = None

    def _tok(self, text: str) -> list[int]:
        return self.tokenizer(text, add_special_tokens=False)["input_ids"]

    def instruction_ids(self, text: str | None) -> list[int]:
        text = text or ""
        if text not in self._instruction_cache:
            self._instruction_cache[text] = self._tok(text) if text else []
        return self._instruction_cache[text]

    # -- pixels -----------------------------------------------------------------------------
    def pixels(self, frames: np.ndarray) -> torch.Tensor:
        """uint8 (N, H, W, 3) -> normalised float (N, 3, S, S)."""
        x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0
        s = self.config.image_size
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", antialias=True, align_corners=False)
        return (x.clamp(0, 1) - self.mean) / self.std

    def patchify(self, x: torch.Tensor) -> torch.Tensor:
        """(T, 3, S, S), T a multiple of the temporal patch -> (T/2 * gh * gw, 3*2*p*p).

        The order of Qwen2-VL's video processor: groups, merge windows row-major,
        the 2x2 patches of a window, then (channel, time, row, column) inside a patch.
        """
        tp, p, m, g = self.temporal_patch, self.patch, self.merge, self.grid
        t = x.shape[0] // tp
        x = x.reshape(t, tp, 3, g // m, m, p, g // m, m, p)
        x = x.permute(0, 3, 6, 4, 7, 2, 1, 5, 8)
        return x.reshape(t * g * g, 3 * tp * p * p)

    def image_item(self, frame: np.ndarray) -> VisionItem:
        x = self.pixels(frame[None]).repeat(self.temporal_patch, 1, 1, 1)
        return VisionItem(self.patchify(x), (1, self.grid, self.grid), None)

    def video_item(self, video: np.ndarray, groups: np.ndarray, keep: np.ndarray | None) -> VisionItem:
        x = self.pixels(video)
        tp = self.temporal_patch
        x = x.reshape(-1, tp, *x.shape[1:])[torch.from_numpy(groups)].flatten(0, 1)
        return VisionItem(self.patchify(x), (len(groups), self.grid, self.grid),
                          None if keep is None else torch.from_numpy(keep))

    def time_positions(self, times: np.ndarray) -> np.ndarray:
        """Temporal position of each group: seconds since the first frame x tokens/second."""
        start = np.asarray(times[:: self.temporal_patch], dtype=np.float64)
        return np.floor((start - start[0]) * self.tokens_per_second + 1e-6).astype(np.int64)

    # -- masking ----------------------------------------------------------------------------
    def draw_masks(self, rng: np.random.Generator | None, num_groups: int
                   ) -> tuple[np.ndarray, np.ndarray | None]:
        """(kept groups, kept merged tokens of those groups or None); no rng: keep all."""
        groups = np.arange(num_groups)
        if rng is None:
            return groups, None
        # Both ratios first, then the draws: r_t, r_s ~ U[0, max] per sample.
        if self.fixed_mask_ratios is not None:
            r_t, r_s = self.fixed_mask_ratios
        else:
            r_t = rng.uniform(0.0, self.config.temporal_mask_max)
            r_s = rng.uniform(0.0, self.config.spatial_mask_max)
        drop = min(int(r_t * num_groups), num_groups - 1)
        if drop:
            groups = np.sort(rng.choice(num_groups, num_groups - drop, replace=False))
        total = len(groups) * self.merged * self.merged
        drop_tokens = min(int(r_s * total), total - 1)
        keep = np.sort(rng.choice(total, total - drop_tokens, replace=False)) if drop_tokens else None
        return groups, keep

    # -- layout -----------------------------------------------------------------------------
    def _video(self, lay: _Layout, vision: list[VisionItem], video: np.ndarray, times: np.ndarray,
               groups: np.ndarray, keep: np.ndarray | None) -> None:
        t_pos = self.time_positions(times)
        ids = self.ids
        lay.text([ids.vision_start])
        vision.append(self.video_item(video, groups, keep))
        lay.vision(ids.video_pad, t_pos, groups, self.merged, self.merged, keep, int(t_pos[-1]))
        lay.text([ids.vision_end])

    def _image(self, lay: _Layout, vision: list[VisionItem], frame: np.ndarray) -> None:
        ids = self.ids
        lay.text([ids.vision_start])
        vision.append(self.image_item(frame))
        lay.vision(ids.image_pad, np.zeros(1, np.int64), np.zeros(1, np.int64),
                   self.merged, self.merged, None, 0)
        lay.text([ids.vision_end])

    def observation_views(self, observation: np.ndarray) -> np.ndarray:
        """The observation as (views, H, W, 3); its view count must be the model's."""
        obs = np.asarray(observation)
        views = obs[None] if obs.ndim == 3 else obs
        want = self.config.observation_views
        if views.ndim != 4 or views.shape[0] != want or views.shape[-1] != 3:
            raise ValueError(f"the agent observation has shape {obs.shape}; the model takes {want} "
                             f"image(s) (H, W, 3) (wrist_view={self.config.wrist_view})")
        return views

    def _observation(self, lay: _Layout, vision: list[VisionItem], observation: np.ndarray) -> None:
        for frame in self.observation_views(observation):
            self._image(lay, vision, frame)

    def _check_video(self, video: np.ndarray, times: np.ndarray | None) -> np.ndarray:
        f = self.config.video_frames
        if video.shape[0] != f:
            raise ValueError(f"expert video has {video.shape[0]} frames, the model takes "
                             f"video_frames={f} (sample them with sample_video_frames)")
        if times is None:
            raise ValueError("expert video needs video_times (seconds of each frame)")
        return np.asarray(times, dtype=np.float64)

    def prefix(self, video: np.ndarray | None, times: np.ndarray | None,
               rng: np.random.Generator | None = None) -> tuple[_Layout, list[VisionItem]]:
        """The cacheable part: header and (masked) video."""
        lay, vision = _Layout(), []
        lay.text(self.header)
        if video is not None:
            times = self._check_video(video, times)
            groups, keep = self.draw_masks(rng, len(video) // self.temporal_patch)
            self._video(lay, vision, video, times, groups, keep)
        return lay, vision

    def prompt_rest(self, lay: _Layout, vision: list[VisionItem], observation: np.ndarray,
                    instruction: str | None) -> None:
        self._observation(lay, vision, observation)
        lay.text(self.instruction_ids(instruction))
        lay.text(self.footer)

    def _block(self, lay: _Layout, kind: str, values: np.ndarray | None, n: int,
               blocks: list[tuple[str, int, int]]) -> None:
        ids = self.ids
        starts = ids.start_lact if kind == "lact" else ids.start_act
        lay.answer(starts[n - 1], "struct")
        blocks.append((kind, len(lay) - 1, n))
        for i in range(n):
            if kind == "act":
                lay.answer(ids.act_query, "none")
            else:
                v = None if values is None else int(values[i])
                token = (ids.codes[v] if (self.config.decoding == "autoregressive" and v is not None)
                         else ids.lact_query)
                lay.answer(token, "code" if v is not None else "none", v)

    def answer_plan(self, with_video: bool, reasoning_only: bool = False) -> list[tuple[str, int]]:
        """The blocks a sample kind answers with: (kind, tokens)."""
        c = self.config
        plan = []
        if with_video:
            plan.append(("lact", c.video_latents * c.num_latent_tokens))
        if not reasoning_only:
            plan += [("lact", c.agent_latents * c.num_latent_tokens), ("act", c.num_action_queries)]
        return plan

    def encode(self, sample: PolicySample, rng: np.random.Generator | None = None) -> Encoded:
        """Lay out a sample; ``rng`` draws the masks (None: no masking, as at inference)."""
        c = self.config
        with_video = sample.kind != "no_video"
        if sample.kind == "localisation":
            lay, vision = self._localisation_prompt(sample, rng)
            prefix_length = 0
        else:
            lay, vision = self.prefix(sample.video if with_video else None, sample.video_times, rng)
            prefix_length = len(lay)
            self.prompt_rest(lay, vision, sample.observation, sample.instruction)
        prompt_length = len(lay)
        blocks: list[tuple[str, int, int]] = []
        if sample.kind == "localisation":
            lay.answer(self.ids.positions[int(sample.insert_group)], "struct")
        else:
            for kind, n in self.answer_plan(with_video, sample.kind == "reasoning"):
                if kind == "act":
                    values = None
                elif with_video and not blocks:
                    values = _flat_codes(sample.expert_codes, n, "expert_codes")
                else:
                    values = _flat_codes(sample.agent_codes, n, "agent_codes")
                self._block(lay, kind, values, n, blocks)
        lay.answer(self.ids.im_end, "struct")
        acts = [s + 1 + i for kind, s, n in blocks if kind == "act" for i in range(n)]
        chunk = (c.action_chunk, c.action_dim)
        actions = (torch.zeros(chunk) if sample.actions is None
                   else torch.as_tensor(sample.actions, dtype=torch.float32))
        if actions.shape != chunk:
            raise ValueError(f"actions have shape {tuple(actions.shape)}, expected {chunk}")
        mask = (torch.zeros(c.action_chunk) if sample.actions is None else
                torch.ones(c.action_chunk) if sample.action_mask is None else
                torch.as_tensor(sample.action_mask, dtype=torch.float32))
        if sample.state is None:
            if c.state_dim and sample.actions is not None:
                raise ValueError(f"the model reads a proprioceptive state (state_dim={c.state_dim}) "
                                 "but the sample has none")
            state = torch.zeros(c.state_dim)
        else:
            state = torch.as_tensor(sample.state, dtype=torch.float32)
            if state.shape != (c.state_dim,):
                raise ValueError(f"state has shape {tuple(state.shape)}, the model takes "
                                 f"state_dim={c.state_dim}")
        return Encoded(
            input_ids=torch.tensor(lay.ids, dtype=torch.long),
            position_ids=torch.from_numpy(np.concatenate(lay.pos, axis=1).astype(np.int64)),
            vision=vision, code_targets=torch.tensor(lay.code, dtype=torch.long),
            struct_targets=torch.tensor(lay.struct, dtype=torch.long),
            act_positions=torch.tensor(acts, dtype=torch.long), actions=actions,
            action_mask=mask, state=state, prompt_length=prompt_length, prefix_length=prefix_length,
            blocks=blocks)

    def _localisation_prompt(self, sample: PolicySample, rng: np.random.Generator | None
                             ) -> tuple[_Layout, list[VisionItem]]:
        """Video with the agent observation inserted before group ``insert_group``."""
        video = sample.video
        times = self._check_video(video, sample.video_times)
        num_groups = len(video) // self.temporal_patch
        j = sample.insert_group
        if j is None or not 0 <= j <= num_groups:
            raise ValueError(f"insert_group must be in [0, {num_groups}], got {j}")
        lay, vision = _Layout(), []
        lay.text(self.header)
        t_pos = self.time_positions(times)
        ids = self.ids
        for part in (np.arange(0, j), None, np.arange(j, num_groups)):
            if part is None:
                self._observation(lay, vision, sample.observation)
            elif len(part):
                lay.text([ids.vision_start])
                vision.append(self.video_item(video, part, None))
                lay.vision(ids.video_pad, t_pos, part, self.merged, self.merged, None,
                           int(t_pos[part[-1]]))
                lay.text([ids.vision_end])
        lay.text(self.instruction_ids(sample.instruction))
        lay.text(self.footer)
        return lay, vision


def _flat_codes(codes: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if codes is None:
        raise ValueError(f"sample needs {name} for its latent action block")
    flat = np.asarray(codes).reshape(-1)
    if len(flat) != n:
        raise ValueError(f"{name} has {len(flat)} codes, the block takes {n}")
    return flat


def sample_video_frames(length: int, frames: int) -> np.ndarray:
    """Indices of ``frames`` frames spread uniformly over an episode of ``length``."""
    return np.linspace(0, length - 1, frames).round().astype(np.int64)


def collate(samples: list[Encoded], pad_id: int) -> dict[str, torch.Tensor | list]:
    """Right-padded batch; vision items flattened in sequence order."""
    n = max(len(s) for s in samples)
    b = len(samples)
    input_ids = torch.full((b, n), pad_id, dtype=torch.long)
    position_ids = torch.zeros((3, b, n), dtype=torch.long)
    attention = torch.zeros((b, n), dtype=torch.long)
    code = torch.full((b, n), IGNORE, dtype=torch.long)
    struct = torch.full((b, n), IGNORE, dtype=torch.long)
    for i, s in enumerate(samples):
        L = len(s)
        input_ids[i, :L] = s.input_ids
        position_ids[:, i, :L] = s.position_ids
        attention[i, :L] = 1
        code[i, :L] = s.code_targets
        struct[i, :L] = s.struct_targets
    vision = [v for s in samples for v in s.vision]
    k = max(len(s.act_positions) for s in samples)
    act = torch.zeros((b, k), dtype=torch.long)
    act_valid = torch.zeros((b, k), dtype=torch.bool)
    for i, s in enumerate(samples):
        act[i, : len(s.act_positions)] = s.act_positions
        act_valid[i, : len(s.act_positions)] = True
    return {"input_ids": input_ids, "position_ids": position_ids, "attention_mask": attention,
            "code_targets": code, "struct_targets": struct, "vision": vision,
            "act_positions": act, "act_valid": act_valid,
            "actions": torch.stack([s.actions for s in samples]),
            "action_mask": torch.stack([s.action_mask for s in samples]),
            "state": torch.stack([s.state for s in samples])}
