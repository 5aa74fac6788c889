"""Policy training throughput and the share of a step spent waiting for data.

    .venv/bin/python bench/policy_train_throughput.py --root <project with data/pairs,
        data/lat_labels, data/demos> [--params params.yaml] [--steps 30] [--workers 0 1]
        [--store-cache all 4] [--mixed-precision no bf16]

For each DataLoader worker count and each number of data files a store keeps read
(``all``, the training default, or N) and each mixed precision (``no``, ``bf16`` autocast), in
one run on the same data and model: samples
per second of ``pretrain`` steps, the mean fraction of a step spent in ``next(batch)``
(data loading the training process waited for) and the mean training loss (the same
batches in every setting, so a precision that hurts the fit shows). The first 3 steps
(start-up, first batches) are left out. Prints one line per setting and the throughput
ratios to the first.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch

from vivla.config import load_params
from vivla.models.vivla import SequenceBuilder, build_policy
from vivla.models.vivla.vocabulary import build_tiny_tokenizer
from vivla.policy.data import SampleMix
from vivla.policy.train import PolicyTrainer, dataset, label_info, policy_config


def measure(params, root: Path, steps: int, workers: int, cache: int | None,
            precision: str) -> dict[str, float]:
    from accelerate.state import AcceleratorState

    AcceleratorState._reset_state(True)   # one process measures several precisions
    p = params.policy
    train = p.pretrain.model_copy(update={"steps": steps, "data_workers": workers,
                                          "mixed_precision": precision})
    config = policy_config(p, label_info(root, p.labels))
    data = dataset(params, root, config, augment=True)
    data.store_cache_files = cache
    tok = build_tiny_tokenizer(data.instructions(), p.model.tokenizer_vocab)
    torch.manual_seed(0)
    model = build_policy(config, tok)
    model.set_action_stats(*data.action_stats())
    if config.state_dim:
        model.set_state_stats(*data.state_stats())
    trainer = PolicyTrainer(model, SequenceBuilder(model.config, tok), data,
                            SampleMix(**p.mix.model_dump()), train, p.seed, "bench")
    logs = [trainer.train_step() for _ in range(steps)][3:]
    step_s = statistics.mean(m["step_seconds"] for m in logs)
    wait = statistics.mean(m["data_wait_seconds"] / m["step_seconds"] for m in logs)
    return {"workers": workers, "cache": "all" if cache is None else cache, "precision": precision,
            "loss": statistics.mean(m["loss"] for m in logs),
            "samples_per_second": train.batch_size / step_s,
            "seconds_per_step": step_s, "data_wait_share": wait}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--store-cache", nargs="+", default=["all"],
                    help="data files a store keeps read: all, or a number (EpisodeStore's default: 4)")
    ap.add_argument("--mixed-precision", nargs="+", default=["no"], choices=["no", "bf16"])
    a = ap.parse_args()
    params = load_params(a.params)
    torch.set_num_threads(params.torch_threads)
    caches = [None if c == "all" else int(c) for c in a.store_cache]
    rows = [measure(params, Path(a.root), a.steps, w, c, m)
            for m in a.mixed_precision for c in caches for w in a.workers]
    for r in rows:
        print(f"data_workers {r['workers']}, store cache {r['cache']}, precision {r['precision']}: "
              f"{r['samples_per_second']:.1f} samples/s, "
              f"{r['seconds_per_step']:.3f} s/step, waiting for data {100 * r['data_wait_share']:.1f}% "
              f"of a step, mean loss {r['loss']:.4f}; throughput ratio to the first setting: "
              f"{r['samples_per_second'] / rows[0]['samples_per_second']:.2f}")


if __name__ == "__main__":
    main()
