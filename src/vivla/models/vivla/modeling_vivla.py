"""ViVLA: Qwen2.5-VL with latent-action and robot-action prediction.

``ViVLAForActionPrediction`` wraps ``Qwen2_5_VLForConditionalGeneration`` (the
same class at both scales: a small random config at the tiny scale, pretrained
weights from a path at the paper scale) and adds the attention-pooling action
decoder. Training is end to end: cross-entropy on the latent codes (over the K
code tokens), cross-entropy on the structure tokens (START_*_n, positions, end)
and L1 on the normalised action chunk.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from transformers import PreTrainedModel, Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration

from vivla.models.vivla.configuration_vivla import ViVLAConfig
from vivla.models.vivla.processing_vivla import IGNORE, VisionItem
from vivla.models.vivla.vocabulary import TokenIds


class AttentionPoolingActionDecoder(nn.Module):
    """Context states -> one pooled embedding (learned query attention) -> MLP -> action chunk.

    The context is the ACT hidden states (the paper), optionally with the agent observation's
    final visual states and a projected proprioceptive state. Every context token is
    projected, layer-normed (a backbone's states and a projected state differ in scale) and
    tagged with a learned embedding of its slot (ACT slot i, image patch j, state), so the
    pooling can tell them apart.
    """

    def __init__(self, hidden_size: int, decoder_hidden: int, heads: int, chunk: int,
                 action_dim: int, max_act_tokens: int, observation_tokens: int = 0,
                 state_dim: int = 0):
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        self.proj = nn.Linear(hidden_size, decoder_hidden)
        self.input_norm = nn.LayerNorm(decoder_hidden)
        self.act_slots = nn.Parameter(torch.randn(1, max_act_tokens, decoder_hidden) * 0.02)
        self.observation_slots = (nn.Parameter(torch.randn(1, observation_tokens, decoder_hidden) * 0.02)
                                  if observation_tokens else None)
        self.state_proj = nn.Linear(state_dim, decoder_hidden) if state_dim else None
        self.state_slot = nn.Parameter(torch.randn(1, 1, decoder_hidden) * 0.02) if state_dim else None
        self.query = nn.Parameter(torch.randn(1, 1, decoder_hidden) * 0.02)
        self.attn = nn.MultiheadAttention(decoder_hidden, heads, batch_first=True)
        self.norm = nn.LayerNorm(decoder_hidden)
        self.mlp = nn.Sequential(nn.Linear(decoder_hidden, decoder_hidden * 2), nn.GELU(),
                                 nn.Linear(decoder_hidden * 2, chunk * action_dim))

    def forward(self, act: torch.Tensor, valid: torch.Tensor | None = None,
                observation: torch.Tensor | None = None, state: torch.Tensor | None = None
                ) -> torch.Tensor:
        """ACT states (B, k, D) (``valid`` (B, k) bool), observation states (B, m, D), state
        (B, S) normalised -> (B, chunk, action_dim)."""
        b, k = act.shape[:2]
        parts = [self.input_norm(self.proj(act)) + self.act_slots[:, :k]]
        masks = [torch.ones(b, k, dtype=torch.bool, device=act.device) if valid is None else valid]
        if self.observation_slots is not None:
            if observation is None:
                raise ValueError("this action decoder pools the observation's states; none given")
            parts.append(self.input_norm(self.proj(observation)) + self.observation_slots)
            masks.append(masks[0].new_ones(b, observation.shape[1]))
        if self.state_proj is not None:
            if state is None:
                raise ValueError("this action decoder takes a proprioceptive state (state_dim > 0)")
            parts.append(self.input_norm(self.state_proj(state.to(act.dtype)))[:, None] + self.state_slot)
            masks.append(masks[0].new_ones(b, 1))
        x = torch.cat(parts, 1)
        q = self.query.expand(b, -1, -1)
        pooled, _ = self.attn(q, x, x, key_padding_mask=~torch.cat(masks, 1), need_weights=False)
        return self.mlp(self.norm(pooled[:, 0])).view(-1, self.chunk, self.action_dim)


def action_rows(act_valid: torch.Tensor, action_mask: torch.Tensor) -> torch.Tensor:
    """Samples of a batch whose action chunk is trained on (an ACT block and a valid target)."""
    return act_valid.any(-1) & (action_mask.sum(-1) > 0)


def loss_target_counts(batch: dict[str, Any]) -> dict[str, int]:
    """How many targets each loss term of ``forward`` averages over in ``batch``.

    A batch split into micro-batches weighs each micro-batch's mean by its share of these
    counts, so the accumulated gradient equals the whole batch's.
    """
    rows = action_rows(batch["act_valid"], batch["action_mask"])
    return {"code_loss": int((batch["code_targets"] != IGNORE).sum()),
            "structure_loss": int((batch["struct_targets"] != IGNORE).sum()),
            "action_l1": int(batch["action_mask"][rows].sum())}


class ViVLAForActionPrediction(PreTrainedModel):
    config_class = ViVLAConfig
    base_model_prefix = "vivla"
    main_input_name = "input_ids"
    supports_gradient_checkpointing = True
    _no_split_modules = ["Qwen2_5_VLDecoderLayer", "Qwen2_5_VLVisionBlock"]

    def __init__(self, config: ViVLAConfig,
                 backbone: Qwen2_5_VLForConditionalGeneration | None = None):
        super().__init__(config)
        # `backbone`: pretrained weights, used as they are (a random one is never built first)
        if backbone is None:
            backbone = Qwen2_5_VLForConditionalGeneration(Qwen2_5_VLConfig(**config.backbone))
        self.backbone = backbone
        text = self.backbone.config.text_config
        observation = (config.observation_tokens
                       if config.action_decoder_context == "act_and_observation" else 0)
        self.action_decoder = AttentionPoolingActionDecoder(
            text.hidden_size, config.action_decoder_hidden, config.action_decoder_heads,
            config.action_chunk, config.action_dim, config.max_parallel_tokens, observation,
            config.state_dim)
        self.register_buffer("action_mean", torch.tensor(config.action_mean, dtype=torch.float32))
        self.register_buffer("action_std", torch.tensor(config.action_std, dtype=torch.float32))
        self.register_buffer("state_mean", torch.tensor(config.state_mean, dtype=torch.float32))
        self.register_buffer("state_std", torch.tensor(config.state_std, dtype=torch.float32))
        self.post_init()

    def _init_weights(self, module: nn.Module) -> None:
        # The backbone initialises itself (or comes pretrained); the decoder keeps torch's init.
        return

    @property
    def token_ids(self) -> TokenIds:
        if not hasattr(self, "_token_ids"):
            self._token_ids = TokenIds.from_dict(self.config.token_ids)
        return self._token_ids

    @property
    def language_model(self) -> nn.Module:
        return self.backbone.model.language_model

    def get_input_embeddings(self) -> nn.Module:
        return self.backbone.get_input_embeddings()

    def set_input_embeddings(self, value: nn.Module) -> None:
        self.backbone.set_input_embeddings(value)

    def set_action_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.action_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.action_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6))
        self.config.action_mean = self.action_mean.tolist()
        self.config.action_std = self.action_std.tolist()

    def set_state_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.state_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.state_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6))
        self.config.state_mean = self.state_mean.tolist()
        self.config.state_std = self.state_std.tolist()

    # -- embedding --------------------------------------------------------------------------
    def vision_features(self, items: list[VisionItem]) -> torch.Tensor:
        """Merged visual tokens of every item, masked ones dropped, concatenated in order."""
        if not items:
            return torch.zeros(0, self.language_model.config.hidden_size, device=self.device)
        visual = self.backbone.model.visual
        pixels = torch.cat([v.pixels for v in items]).to(self.device, visual.dtype)
        grid = torch.tensor([v.grid_thw for v in items], device=self.device)
        merged = visual(pixels, grid_thw=grid).pooler_output
        sizes = (grid.prod(-1) // visual.spatial_merge_size ** 2).tolist()
        parts = torch.split(merged, sizes)
        kept = [p if v.keep is None else p[v.keep.to(self.device)] for p, v in zip(parts, items, strict=True)]
        return torch.cat(kept)

    def embed(self, input_ids: torch.Tensor, vision: list[VisionItem]) -> torch.Tensor:
        """Token embeddings with the visual features scattered into the pad positions."""
        embeds = self.get_input_embeddings()(input_ids)
        ids = self.token_ids
        mask = (input_ids == ids.image_pad) | (input_ids == ids.video_pad)
        feats = self.vision_features(vision)
        if int(mask.sum()) != len(feats):
            raise ValueError(f"{int(mask.sum())} visual placeholder tokens but {len(feats)} "
                             "visual features (sequence and vision items disagree)")
        return embeds.masked_scatter(mask.unsqueeze(-1), feats.to(embeds.dtype))

    def hidden_states(self, input_ids: torch.Tensor, position_ids: torch.Tensor,
                      attention_mask: torch.Tensor | None, vision: list[VisionItem],
                      cache: Any = None, use_cache: bool = False) -> tuple[torch.Tensor, Any]:
        embeds = self.embed(input_ids.to(self.device), vision)
        out = self.language_model(inputs_embeds=embeds, position_ids=position_ids.to(self.device),
                                  attention_mask=None if attention_mask is None
                                  else attention_mask.to(self.device),
                                  cache=cache, use_cache=use_cache)
        return out.last_hidden_state, out.cache

    # -- heads ------------------------------------------------------------------------------
    def code_logits(self, hidden: torch.Tensor) -> torch.Tensor:
        """(..., D) -> (..., K) logits over the latent action code tokens."""
        w = self.backbone.lm_head.weight[list(self.token_ids.codes)]
        return hidden @ w.T

    def token_logits(self, hidden: torch.Tensor, token_ids: list[int] | None = None) -> torch.Tensor:
        w = self.backbone.lm_head.weight
        return hidden @ (w if token_ids is None else w[token_ids]).T

    def observation_states(self, hidden: torch.Tensor, input_ids: torch.Tensor) -> torch.Tensor | None:
        """Final states (B, m, D) of the agent observation's visual tokens (its images are the
        only images of a sequence) when the action decoder pools them, else None."""
        if self.config.action_decoder_context == "act":
            return None
        is_obs = input_ids.to(hidden.device) == self.token_ids.image_pad
        m = self.config.observation_tokens
        counts = is_obs.sum(-1)
        if bool((counts != m).any()):
            raise ValueError(f"every sequence needs one agent observation of {m} visual tokens, "
                             f"got {counts.tolist()}")
        return hidden[is_obs].view(len(hidden), m, hidden.shape[-1])

    def decode_actions(self, act_hidden: torch.Tensor, valid: torch.Tensor | None = None,
                       observation: torch.Tensor | None = None, state: torch.Tensor | None = None,
                       normalised: bool = False) -> torch.Tensor:
        """Action chunks from the ACT states, the observation states (``observation_states``)
        and the proprioceptive ``state`` (B, S) in robot units."""
        if self.config.state_dim:
            if state is None:
                raise ValueError(f"this policy reads the proprioceptive state (state_dim="
                                 f"{self.config.state_dim}); none was given")
            state = (state.to(self.state_mean.device, torch.float32) - self.state_mean) / self.state_std
        a = self.action_decoder(act_hidden, valid, observation, state)
        return a if normalised else a * self.action_std + self.action_mean

    # -- training forward -------------------------------------------------------------------
    def forward(self, input_ids: torch.Tensor, position_ids: torch.Tensor,
                attention_mask: torch.Tensor, vision: list[VisionItem],
                code_targets: torch.Tensor, struct_targets: torch.Tensor,
                act_positions: torch.Tensor, act_valid: torch.Tensor, actions: torch.Tensor,
                action_mask: torch.Tensor, state: torch.Tensor | None = None,
                **_: Any) -> dict[str, torch.Tensor]:
        """Losses and accuracies of a collated batch (``processing_vivla.collate``)."""
        c = self.config
        hidden, _ = self.hidden_states(input_ids, position_ids, attention_mask, vision)
        dev = hidden.device
        code_targets, struct_targets = code_targets.to(dev), struct_targets.to(dev)
        zero = hidden.sum() * 0.0
        out: dict[str, torch.Tensor] = {}

        sel = code_targets != IGNORE
        if sel.any():
            logits = self.code_logits(hidden[sel])
            out["code_loss"] = F.cross_entropy(logits, code_targets[sel])
            out["code_accuracy"] = (logits.argmax(-1) == code_targets[sel]).float().mean()
        else:
            out["code_loss"] = zero
        sel = struct_targets != IGNORE
        if sel.any():
            logits = self.token_logits(hidden[sel])
            out["structure_loss"] = F.cross_entropy(logits, struct_targets[sel])
            out["structure_accuracy"] = (logits.argmax(-1) == struct_targets[sel]).float().mean()
        else:
            out["structure_loss"] = zero
        act_valid, action_mask = act_valid.to(dev), action_mask.to(dev)
        rows = action_rows(act_valid, action_mask)
        if rows.any():
            act_hidden = torch.gather(hidden, 1, act_positions.to(dev).unsqueeze(-1).expand(
                -1, -1, hidden.shape[-1]))
            observation = self.observation_states(hidden[rows], input_ids.to(dev)[rows])
            pred = self.decode_actions(act_hidden[rows], act_valid[rows], observation,
                                       None if state is None else state.to(dev)[rows],
                                       normalised=True)
            err = (pred - actions.to(dev)[rows]).abs().mean(-1)          # (b, chunk)
            m = action_mask[rows]
            out["action_l1"] = (err * m).sum() / m.sum()
        else:
            # No action target here: the decoder still takes part, with a zero gradient, so
            # every process of a sharded job reduces the same parameters (FSDP needs it).
            out["action_l1"] = zero + 0.0 * sum(p.sum() for p in self.action_decoder.parameters())
        out["loss"] = (c.code_loss_weight * out["code_loss"]
                       + c.structure_loss_weight * out["structure_loss"]
                       + c.action_loss_weight * out["action_l1"])
        return out
