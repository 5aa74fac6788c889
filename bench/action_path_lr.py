"""Why the tiny policy's actions ignored its inputs: the backbone's learning rate (issue 12).

    .venv/bin/python bench/action_path_lr.py [--steps 300]

A task only the observation can solve: each of 16 images holds a red square whose
position IS the action (x, y). The test-sized ViVLA (random Qwen2.5-VL of 2 layers) is
trained on the action L1 alone, for each (decoder context, backbone lr, decoder lr),
and the final L1 is printed as a ratio to the per-dimension median action's (1.0: the
actions ignore the image). One run, same data and seed for every setting.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test helpers build the model
from tests.models.vivla.conftest import make_policy
from tests.models.vivla.test_modeling import _square_samples
from vivla.models.vivla import collate

SETTINGS = [  # (decoder context, backbone lr, decoder lr)
    ("act", 1e-3, 1e-3), ("act_and_observation", 1e-3, 1e-3),       # the old tiny recipe
    ("act_and_observation", 0.0, 1e-3),                              # frozen random backbone
    ("act_and_observation", 1e-4, 1e-3), ("act", 1e-4, 1e-3),
    ("act_and_observation", 3e-4, 1e-3), ("act", 3e-4, 1e-3),
]


def run(context: str, backbone_lr: float, decoder_lr: float, steps: int) -> float:
    torch.manual_seed(0)
    model, _, builder = make_policy(seed=0, action_decoder_context=context)
    model.train()
    batch = collate([builder.encode(s) for s in _square_samples(model.config)], model.token_ids.pad)
    median = (batch["actions"] - batch["actions"].median(0).values).abs().mean().item()
    dec = list(model.action_decoder.parameters())
    ids = {id(p) for p in dec}
    rest = [p for p in model.parameters() if id(p) not in ids]
    opt = torch.optim.AdamW([{"params": dec, "lr": decoder_lr}, {"params": rest, "lr": backbone_lr}],
                            weight_decay=0.0)
    last = []
    for k in range(steps):
        out = model(**batch)
        opt.zero_grad()
        out["action_l1"].backward()
        opt.step()
        if k >= steps - 10:
            last.append(out["action_l1"].item())
    return float(np.mean(last)) / median


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(1)
    print(f"| decoder context | backbone lr | decoder lr | L1 / median L1 after {a.steps} steps |")
    print("|---|---:|---:|---:|")
    for ctx, blr, dlr in SETTINGS:
        print(f"| {ctx} | {blr:g} | {dlr:g} | {run(ctx, blr, dlr, a.steps):.3f} |", flush=True)


if __name__ == "__main__":
    main()
