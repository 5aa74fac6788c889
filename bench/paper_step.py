"""One step of each ViVLA stage at the paper's shapes (random weights): seconds, memory, tokens.

    .venv/bin/python bench/paper_step.py --piece {inference,posttrain,pretrain,tokenizer}
        [--device cpu|cuda] [--dtype fp32|bf16] [--micro-batch N] [--steps N]
        [--text-layers N] [--vision-layers N] [--set KEY=VALUE] [--dry-run]

The policy is ViVLA on Qwen2.5-VL-3B's published architecture (QWEN25_VL_3B; random
weights, built once, on the device, in --dtype) with params.paper.yaml's sequence
composition (32 expert frames at 224 px, the observation, 16 + 1 latent blocks, 8 action
queries). The steps are the stages' own code: ``PolicyTrainer.train_step`` on synthetic
samples of those shapes (posttrain: LoRA through ``lora_config``, gradient checkpointing
as params.paper.yaml sets it), and ``encode_prefix`` + ``parallel_decode`` for inference,
as the evaluation calls them; the tokenizer step is bench/lat_train_step.py's.

--text-layers / --vision-layers cut the depth (this CPU cannot hold the 3B model in
float32 next to its optimizer, nor run it in minutes): the FLOPs of the cut step are
counted per module (torch's FlopCounterMode), so the JSON gives the full-depth FLOPs
exactly and the full-depth seconds as an extrapolation at the rate measured here
(``extrapolated``: true). Parameter memory is counted on the full model built on the meta
device. --dry-run: params.yaml's tiny shapes on the CPU, the same code path (the tests).
One JSON line per run on stdout.
"""

from __future__ import annotations

import argparse
import copy
import json
import re
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/lat_train_step.py
from lat_train_step import bench_scale

from vivla.config import load_params
from vivla.models.vivla import PolicySample, SequenceBuilder, build_policy
from vivla.models.vivla.decoding import encode_prefix, parallel_decode
from vivla.models.vivla.vocabulary import build_tiny_tokenizer, policy_tokens
from vivla.policy.data import SampleMix
from vivla.policy.train import PolicyTrainer, lora_config, policy_config

# Qwen/Qwen2.5-VL-3B-Instruct's config.json (architecture fields; weights never downloaded).
QWEN25_VL_3B = {
    "text_config": {"hidden_size": 2048, "intermediate_size": 11008, "num_hidden_layers": 36,
                    "num_attention_heads": 16, "num_key_value_heads": 2, "rms_norm_eps": 1e-6,
                    "max_position_embeddings": 128000, "vocab_size": 151936,
                    "rope_parameters": {"rope_type": "default", "rope_theta": 1000000.0,
                                        "mrope_section": [16, 24, 24]},
                    "tie_word_embeddings": True},
    "vision_config": {"depth": 32, "hidden_size": 1280, "intermediate_size": 3420, "num_heads": 16,
                      "out_hidden_size": 2048, "patch_size": 14, "spatial_merge_size": 2,
                      "temporal_patch_size": 2, "window_size": 112,
                      "fullatt_block_indexes": [7, 15, 23, 31], "tokens_per_second": 2},
    "tie_word_embeddings": True,
}
QWEN_VOCAB = 151936          # the 3B model's embedding rows
QWEN_TOKENS = 151665         # its tokenizer's length (ViVLA's tokens come after these)
INSTRUCTION = "put both the alphabet soup and the tomato sauce in the basket"
# Module names of one repeated layer (FLOPs per layer scale the cut step to full depth): by
# attribute path under the model's forward, by class name where inference calls the part.
TEXT_LAYER = re.compile(r"(language_model|Qwen2_5_VLTextModel)\.layers\.\d+$")
VISION_BLOCK = re.compile(r"(visual|Qwen2_5_VisionTransformerPretrainedModel)\.blocks\.\d+$")


def cut_backbone(backbone: dict, text_layers: int | None, vision_layers: int | None) -> dict:
    """The backbone with fewer layers; the vision tower keeps one full-attention block in
    every eight, as the 3B model has."""
    cfg = copy.deepcopy(backbone)
    if text_layers:
        cfg["text_config"]["num_hidden_layers"] = text_layers
    if vision_layers:
        cfg["vision_config"]["depth"] = vision_layers
        vision = backbone["vision_config"]
        every = vision["depth"] // len(vision["fullatt_block_indexes"])
        cfg["vision_config"]["fullatt_block_indexes"] = (
            list(range(every - 1, vision_layers, every)) or [vision_layers - 1])
    return cfg


class SyntheticPairs:
    """Random samples of the paper's shapes, drawn like PairDataset.sample draws real ones."""

    def __init__(self, config, frame_px: int):
        self.config, self.px = config, frame_px

    def sample(self, rng, mix: SampleMix, action_mean, action_std) -> PolicySample:
        c, kind = self.config, mix.draw(rng)
        frames = c.video_frames
        video = None if kind == "no_video" else rng.integers(0, 255, (frames, self.px, self.px, 3),
                                                              dtype=np.uint8)
        views = (2,) if c.wrist_view else ()
        return PolicySample(
            observation=rng.integers(0, 255, (*views, self.px, self.px, 3), dtype=np.uint8),
            instruction=INSTRUCTION, video=video,
            video_times=None if video is None else np.arange(frames) / 2.0, kind=kind,
            expert_codes=rng.integers(0, c.codebook_size, (c.video_latents, c.num_latent_tokens)),
            agent_codes=rng.integers(0, c.codebook_size, (c.agent_latents, c.num_latent_tokens)),
            actions=rng.normal(size=(c.action_chunk, c.action_dim)).astype(np.float32),
            action_mask=np.ones(c.action_chunk, np.float32),
            insert_group=frames // 4 if kind == "localisation" else None,
            state=rng.normal(size=c.state_dim).astype(np.float32) if c.state_dim else None)


def parameter_memory(model: torch.nn.Module, bytes_per: int) -> dict[str, float]:
    """GB of parameters per part of the model."""
    parts = {"vision_tower": 0, "language_model": 0, "embeddings_and_head": 0, "action_decoder": 0}
    seen = set()
    for name, p in model.named_parameters(remove_duplicate=False):
        if id(p) in seen:
            continue
        seen.add(id(p))
        part = ("vision_tower" if ".visual." in name else
                "embeddings_and_head" if "embed_tokens" in name or "lm_head" in name else
                "action_decoder" if name.startswith("action_decoder") else "language_model")
        parts[part] += p.numel()
    return {f"{k}_gb": v * bytes_per / 1e9 for k, v in parts.items()} | {
        "parameters_B": sum(parts.values()) / 1e9}


def qwen_rows(config) -> int:
    """Embedding rows with Qwen's tokenizer: its tokens, ViVLA's, padded as build_policy pads."""
    added = len(policy_tokens(config.codebook_size, config.max_parallel_tokens,
                              config.max_video_groups))
    return max(QWEN_VOCAB, (QWEN_TOKENS + added + 63) // 64 * 64)


def full_model_memory(cfg, tokenizer, dtype: torch.dtype, rows: int | None) -> dict[str, float]:
    """Parameter memory of the full-depth model, counted on the meta device (no allocation)."""
    with torch.device("meta"):
        model = build_policy(cfg, copy.deepcopy(tokenizer))
        if rows:
            model.backbone.resize_token_embeddings(rows, mean_resizing=False)
    return parameter_memory(model, torch.finfo(dtype).bits // 8)


def flops_by_part(counter: FlopCounterMode) -> dict[str, int]:
    counts = {name: sum(ops.values()) for name, ops in counter.get_flop_counts().items()}
    text = sum(v for k, v in counts.items() if TEXT_LAYER.search(k))
    vision = sum(v for k, v in counts.items() if VISION_BLOCK.search(k))
    total = counter.get_total_flops()
    return {"total": total, "text_layers": text, "vision_blocks": vision,
            "rest": total - text - vision}


def full_depth_flops(parts: dict[str, int], cut: dict, full: dict) -> int:
    t = full["text_config"]["num_hidden_layers"] / cut["text_config"]["num_hidden_layers"]
    v = full["vision_config"]["depth"] / cut["vision_config"]["depth"]
    return int(parts["rest"] + t * parts["text_layers"] + v * parts["vision_blocks"])


def peak_memory_gb(device: str) -> float:
    if device == "cuda":
        return torch.cuda.max_memory_allocated() / 1e9
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9  # KiB on Linux


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def build(args, params, full_backbone):
    labels = {"codebook_size": params.lat.model.codebook_size,
              "num_latent_tokens": params.lat.model.num_latent_tokens}
    cfg = policy_config(params.policy, labels)
    cut = cut_backbone(full_backbone, args.text_layers, args.vision_layers)
    tok = build_tiny_tokenizer([INSTRUCTION], 300)
    dtype = {"fp32": torch.float32, "bf16": torch.bfloat16}[args.dtype]
    full_cfg = copy.deepcopy(cfg)
    full_cfg.backbone = full_backbone
    rows = None if args.dry_run else qwen_rows(cfg)   # Qwen's vocabulary: embedding, head rows
    memory = full_model_memory(full_cfg, tok, dtype, rows)
    cfg.backbone = cut
    torch.manual_seed(0)
    with torch.device(args.device):     # built once, where it runs
        model = build_policy(cfg, tok, dtype=dtype)
        if rows:
            model.backbone.resize_token_embeddings(rows, mean_resizing=False)
    return model, tok, cut, memory


def run_policy(args) -> dict:
    params = load_params("params.yaml" if args.dry_run else "params.paper.yaml", args.set)
    full_backbone = (policy_config(params.policy, {"codebook_size": 8, "num_latent_tokens": 1})
                     .backbone if args.dry_run else QWEN25_VL_3B)
    model, tok, cut, memory = build(args, params, full_backbone)
    builder = SequenceBuilder(model.config, tok)
    data = SyntheticPairs(model.config, params.sim.image_size)
    rng = np.random.default_rng(0)
    mix = SampleMix(**params.policy.mix.model_dump())
    full = data.sample(rng, SampleMix(0, 0, 0), None, None)
    tokens = len(builder.encode(full, None))
    result = {"piece": args.piece, "device": args.device, "dtype": args.dtype,
              "text_layers": cut["text_config"]["num_hidden_layers"],
              "vision_layers": cut["vision_config"]["depth"],
              "full_text_layers": full_backbone["text_config"]["num_hidden_layers"],
              "full_vision_layers": full_backbone["vision_config"]["depth"],
              "tokens_per_full_sample_unmasked": tokens,
              "video_tokens_unmasked": int((builder.encode(full, None).input_ids
                                            == model.token_ids.video_pad).sum())} | {
        f"full_model_{k}": v for k, v in memory.items()}
    if args.piece == "inference":
        model.eval().requires_grad_(False)   # FlopCounterMode hooks grads of trainable inputs
        with torch.no_grad():
            def step():
                prefix = encode_prefix(model, builder, full.video, full.video_times)
                sync(args.device)
                t = time.perf_counter()
                out = parallel_decode(model, builder, [prefix], [full.observation], [INSTRUCTION],
                                      [full.state])
                sync(args.device)
                return prefix, out, time.perf_counter() - t
            with FlopCounterMode(display=False) as counter:
                step()
            times, prefix_times = [], []
            for _ in range(args.steps):
                t0 = time.perf_counter()
                prefix, out, decode_s = step()
                prefix_times.append(time.perf_counter() - t0 - decode_s)
                times.append(decode_s)
        result.update(prefix_seconds=float(np.median(prefix_times)),
                      decode_seconds=float(np.median(times)), decode_forwards=out.forwards,
                      prefix_tokens=prefix.length)
        seconds = result["prefix_seconds"] + result["decode_seconds"]
    else:
        stage = params.policy.pretrain if args.piece == "pretrain" else params.policy.posttrain
        train = stage.model_copy(update={
            "steps": 2, "batch_size": args.micro_batch,
            "micro_batch_size": args.micro_batch, "data_workers": 0, "warmup_steps": 0,
            "mixed_precision": "bf16" if args.device == "cuda" and args.dtype == "fp32" else "no"})
        net = model
        if args.piece == "posttrain":
            from peft import get_peft_model
            net = get_peft_model(model, lora_config(params.policy))
        trainer = PolicyTrainer(net, builder, data, mix, train, params.policy.seed, "bench")
        with FlopCounterMode(display=False) as counter:
            trainer.train_step()                  # batch 0, its FLOPs counted
        times, data_times = [], []
        for _ in range(args.steps):
            trainer.step = 0                      # batch 0 again: the step timed is the one counted
            sync(args.device)
            t = time.perf_counter()
            logged = trainer.train_step()
            sync(args.device)
            # building the batch (data_workers 0 here) is not the model's step
            data_times.append(logged["data_wait_seconds"])
            times.append(time.perf_counter() - t - data_times[-1])
        seconds = float(np.median(times))
        trainable = sum(p.numel() for p in net.parameters() if p.requires_grad)
        result.update(step_seconds=seconds, batch_building_seconds=float(np.median(data_times)),
                      micro_batch=args.micro_batch,
                      samples_per_second=args.micro_batch / seconds,
                      gradient_checkpointing=train.gradient_checkpointing,
                      trainable_parameters_M=trainable / 1e6)
    parts = flops_by_part(counter)
    flops = full_depth_flops(parts, cut, full_backbone)
    cut_model = cut != full_backbone
    result.update(step_tflops=parts["total"] / 1e12, achieved_tflops_per_second=parts["total"] / 1e12
                  / seconds, full_depth_step_tflops=flops / 1e12, extrapolated=cut_model,
                  full_depth_seconds=seconds * flops / parts["total"],
                  peak_memory_gb=peak_memory_gb(args.device), torch_threads=torch.get_num_threads())
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--piece", required=True, choices=["inference", "posttrain", "pretrain",
                                                       "tokenizer"])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--dtype", default="fp32", choices=["fp32", "bf16"],
                    help="weights (training: fp32 weights under bf16 autocast on cuda)")
    ap.add_argument("--micro-batch", type=int, default=8, help="samples per forward (paper: 8)")
    ap.add_argument("--steps", type=int, default=2, help="timed steps after one counted step")
    ap.add_argument("--text-layers", type=int, default=None, help="cut the language model")
    ap.add_argument("--vision-layers", type=int, default=None, help="cut the vision tower")
    ap.add_argument("--dry-run", action="store_true", help="params.yaml's tiny shapes, CPU")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a params override, as `vivla -s` takes it (repeatable)")
    args = ap.parse_args()
    if args.dry_run:
        args.device = "cpu"
    if args.device == "cuda" and not torch.cuda.is_available():
        sys.exit("--device cuda: no GPU visible to torch")
    if args.piece == "tokenizer":
        sync(args.device)
        result = {"piece": "tokenizer", "device": args.device} | bench_scale(
            "params.yaml" if args.dry_run else "params.paper.yaml", args.micro_batch, args.steps)
        result["peak_memory_gb"] = peak_memory_gb(args.device)
    else:
        result = run_policy(args)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
