"""One tokenizer training step at the tiny and at the paper's shapes, against the matmul peak.

    .venv/bin/python bench/lat_train_step.py [--steps 3] [--paper-batch 2] [--skip-paper]

For each scale: the model from params.yaml / params.paper.yaml (A3C variant:
cycle + local-global discriminator), random frames, one full step (generator
and discriminator updates, as `lat_train` does). FLOPs of a step are counted
with torch's FlopCounterMode (matmuls and convolutions, forward and backward);
the float32 matmul peak (2048^3, median of 5) is measured in the same run, so
the printed ratio is this machine's, not a datasheet's.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from vivla.config import load_params
from vivla.latent.train import TokenizerTrainer, variant_config


def matmul_peak_gflops(n: int = 2048, repeats: int = 5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * n ** 3 / statistics.median(times) / 1e9


def bench_scale(params_file: str, batch: int, steps: int) -> dict:
    # every term on from the first step (no warm-ups): the step lat_train makes after them
    params = load_params(params_file, [f"lat.batch_size={batch}", "lat.restart_dead_codes_every=0",
                                       "lat.vq_warmup_steps=0", "lat.vq_ramp_steps=0",
                                       "lat.a3c_start_step=0", "lat.a3c_ramp_steps=0"])
    cfg = variant_config(params.lat, next(iter(params.lat.variants)))
    trainer = TokenizerTrainer(cfg, params.lat)
    s = cfg.image_size
    g = torch.Generator().manual_seed(0)
    batch_data = {"frame_t": torch.rand(batch, 3, s, s, generator=g),
                  "frame_th": torch.rand(batch, 3, s, s, generator=g),
                  "embodiment": torch.randint(0, 2, (batch,), generator=g)}
    trainer.train_step(batch_data)  # warm-up; fills the buffer once
    with FlopCounterMode(display=False) as counter:
        trainer.train_step(batch_data)
    flops = counter.get_total_flops()
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        trainer.train_step(batch_data)
        times.append(time.perf_counter() - t)
    sec = statistics.median(times)
    params_m = sum(p.numel() for p in trainer.model.parameters()) / 1e6
    return {"params_M": params_m, "image": s, "batch": batch, "step_s": sec,
            "samples_per_s": batch / sec, "gflop_per_step": flops / 1e9,
            "gflops": flops / sec / 1e9}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--tiny-batch", type=int, default=16)
    ap.add_argument("--paper-batch", type=int, default=2)
    ap.add_argument("--skip-paper", action="store_true")
    args = ap.parse_args()
    torch.manual_seed(0)
    rows = [("tiny", bench_scale("params.yaml", args.tiny_batch, args.steps))]
    if not args.skip_paper:
        rows.append(("paper", bench_scale("params.paper.yaml", args.paper_batch, args.steps)))
    peak = matmul_peak_gflops()
    print(f"float32 matmul peak (2048^3, median): {peak:.0f} GFLOP/s, "
          f"{torch.get_num_threads()} threads")
    print(f"{'scale':<6} {'params':>8} {'image':>5} {'batch':>5} {'step_s':>8} {'samples/s':>9} "
          f"{'GFLOP/step':>10} {'GFLOP/s':>8} {'of peak':>7}")
    for name, r in rows:
        print(f"{name:<6} {r['params_M']:>7.1f}M {r['image']:>5} {r['batch']:>5} "
              f"{r['step_s']:>8.3f} {r['samples_per_s']:>9.2f} {r['gflop_per_step']:>10.1f} "
              f"{r['gflops']:>8.1f} {r['gflops'] / peak:>7.2f}")


if __name__ == "__main__":
    main()
