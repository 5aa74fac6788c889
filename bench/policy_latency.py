"""ViVLA inference and training-step ratios, measured side by side in one run.

    .venv/bin/python bench/policy_latency.py [--params params.yaml] [--repeats 5]
        [--video-frames 32] [--image-size 112] [--batch 4] [--threads N]

Same model, same inputs for each pair of measurements (interleaved, median of
``--repeats``), so the ratios hold on a noisy machine:

- decoding: token-by-token (one forward per answer token, KV cache; the
  autoregressive variant's decoding) / parallel (one forward for the whole
  answer, verified by the model's START predictions), next to the number of
  tokens decoded and the forward passes each needed;
- prefix reuse: per control step with the cached expert-video prefix / recomputing
  the whole sequence every step (``--video-frames`` makes the video dominate);
- masking: training step (forward + backward) with temporal and spatial ratios
  fixed at 0.5 / 0.5 over one without masking.

The model is params.yaml's policy model (random weights: latency does not depend
on them) with the video composition overridden by the flags.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from vivla.config import load_params
from vivla.models.vivla import PolicySample, SequenceBuilder, build_policy, collate
from vivla.models.vivla.decoding import encode_prefix, parallel_decode, token_by_token
from vivla.models.vivla.vocabulary import build_tiny_tokenizer
from vivla.policy.train import policy_config


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def interleaved(a, b, repeats: int) -> tuple[float, float]:
    a(), b()                                          # warm-up
    ta, tb = [], []
    for _ in range(repeats):
        ta += timed(a, 1)
        tb += timed(b, 1)
    return statistics.median(ta), statistics.median(tb)


def learn_layout(model, builder, sample, max_steps: int = 200) -> int:
    """Train the random model on the sample until it opens every block with the expected size.

    A random model picks arbitrary START_*_n, which makes the parallel decoder re-lay
    blocks (more forwards); a trained one does not. Latency does not depend on the weights.
    """
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    batch = collate([builder.encode(sample, None)], model.token_ids.pad)
    for step in range(max_steps):
        with torch.no_grad():
            model.eval()
            p = encode_prefix(model, builder, sample.video, sample.video_times)
            if parallel_decode(model, builder, [p], [sample.observation],
                               [sample.instruction]).forwards == 1:
                return step
        model.train()
        out = model(**batch)
        opt.zero_grad()
        out["structure_loss"].backward()
        opt.step()
    raise RuntimeError(f"the model did not learn the block sizes in {max_steps} steps")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--video-frames", type=int, default=32)
    ap.add_argument("--image-size", type=int, default=112)
    ap.add_argument("--batch", type=int, default=4, help="training batch for the masking ratio")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch threads (default: params.torch_threads, 0 = torch's default)")
    args = ap.parse_args()

    params = load_params(args.params, [f"policy.model.video_frames={args.video_frames}",
                                       f"policy.model.max_video_groups={args.video_frames // 2}",
                                       f"policy.model.image_size={args.image_size}"])
    threads = params.torch_threads if args.threads is None else args.threads
    if threads:
        torch.set_num_threads(threads)
    cfg = policy_config(params.policy, {"codebook_size": params.lat.model.codebook_size,
                                        "num_latent_tokens": params.lat.model.num_latent_tokens})
    tok = build_tiny_tokenizer(["put the black bowl on the plate"], 300)
    torch.manual_seed(0)
    model = build_policy(cfg, tok).eval()
    builder = SequenceBuilder(model.config, tok)
    c = model.config
    rng = np.random.default_rng(0)
    f = c.video_frames
    sample = PolicySample(
        observation=rng.integers(0, 255, (128, 128, 3), dtype=np.uint8),
        instruction="put the black bowl on the plate",
        video=rng.integers(0, 255, (f, 128, 128, 3), dtype=np.uint8),
        video_times=np.arange(f) * 0.5,
        expert_codes=rng.integers(0, c.codebook_size, (c.video_latents, c.num_latent_tokens)),
        agent_codes=rng.integers(0, c.codebook_size, (c.agent_latents, c.num_latent_tokens)),
        actions=rng.normal(size=(c.action_chunk, c.action_dim)).astype(np.float32))
    learn_layout(model, builder, sample)
    model.eval()
    e = builder.encode(sample, None)
    video_tokens = int((e.input_ids == model.token_ids.video_pad).sum())
    torch.set_grad_enabled(False)
    prefix = encode_prefix(model, builder, sample.video, sample.video_times)
    par = parallel_decode(model, builder, [prefix], [sample.observation], [sample.instruction])
    seq = token_by_token(model, builder, prefix, sample.observation, sample.instruction)
    decoded = sum(par.sizes[0]) + len(par.sizes[0])          # slots + START tokens
    t_seq, t_par = interleaved(
        lambda: token_by_token(model, builder, prefix, sample.observation, sample.instruction),
        lambda: parallel_decode(model, builder, [prefix], [sample.observation],
                                [sample.instruction]), args.repeats)

    def prompt_only():
        """The observation and instruction on the cached prefix: work both decoders share."""
        from vivla.models.vivla.decoding import _forward_steps
        from vivla.models.vivla.processing_vivla import _Layout

        lay, vision = _Layout(prefix.next_position), []
        builder.prompt_rest(lay, vision, sample.observation, sample.instruction)
        _forward_steps(model, [prefix], [lay], [vision])

    t_prompt = statistics.median(timed(prompt_only, args.repeats))

    def uncached():
        p = encode_prefix(model, builder, sample.video, sample.video_times)
        parallel_decode(model, builder, [p], [sample.observation], [sample.instruction])

    t_cached, t_full = interleaved(
        lambda: parallel_decode(model, builder, [prefix], [sample.observation],
                                [sample.instruction]), uncached, args.repeats)
    torch.set_grad_enabled(True)
    model.train()

    def train_step(ratios):
        def run():
            builder.fixed_mask_ratios = ratios
            enc = [builder.encode(sample, np.random.default_rng(k) if ratios else None)
                   for k in range(args.batch)]
            out = model(**collate(enc, model.token_ids.pad))
            model.zero_grad(set_to_none=True)
            out["loss"].backward()
        return run

    t_masked, t_unmasked = interleaved(train_step((0.5, 0.5)), train_step(None), args.repeats)
    builder.fixed_mask_ratios = (0.5, 0.5)
    masked_video = int((builder.encode(sample, np.random.default_rng(0)).input_ids
                        == model.token_ids.video_pad).sum())
    print(f"model: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters; "
          f"sequence {len(e)} tokens, video {video_tokens} ({f} frames at {c.image_size} px), "
          f"torch threads {torch.get_num_threads()}")
    print(f"decoding   token-by-token {t_seq * 1e3:8.1f} ms ({seq.forwards} forwards) | parallel "
          f"{t_par * 1e3:8.1f} ms ({par.forwards} forward) | ratio {t_seq / t_par:5.1f} "
          f"for {decoded} tokens decoded (ratio / tokens = {t_seq / t_par / decoded:.2f}; target >= 0.7)")
    print(f"           without the shared prompt forward ({t_prompt * 1e3:.1f} ms): "
          f"{(t_seq - t_prompt) * 1e3:.1f} / {(t_par - t_prompt) * 1e3:.1f} ms = "
          f"{(t_seq - t_prompt) / (t_par - t_prompt):.1f}")
    print(f"prefix     cached {t_cached * 1e3:8.1f} ms | recomputed {t_full * 1e3:8.1f} ms per step "
          f"| ratio {t_cached / t_full:.3f} (target < 0.3)")
    print(f"masking    0.5/0.5 {t_masked * 1e3:8.1f} ms | none {t_unmasked * 1e3:8.1f} ms per "
          f"training step (batch {args.batch}; video tokens {masked_video} vs {video_tokens}) "
          f"| ratio {t_masked / t_unmasked:.3f} (target < 0.5)")


if __name__ == "__main__":
    main()
