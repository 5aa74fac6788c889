"""Pairing at scale: 1,000,000 synthetic episodes over 10,000 distinct instructions.

    .venv/bin/python bench/pairing_scale.py [--episodes 1000000] [--instructions 10000]

Runs the `pairs` stage's own functions (distinct instructions, Sentence-BERT
embedding with the bundled all-MiniLM-L6-v2, CSR neighbours, lazy sampling,
Parquet output) on a synthetic episode table and prints the time of each step
and the peak resident memory of the process (target on the 2-core machine:
under 2 minutes and under 2 GiB in all).
"""

from __future__ import annotations

import argparse
import itertools
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from vivla.config import PairsParams
from vivla.data.embedding import InstructionEmbedder
from vivla.data.pairs import build_pairs, distinct_instructions, write_pairs

VERBS = ["pick up", "grab", "lift", "take", "move", "slide", "carry", "fetch"]
COLORS = ["red", "blue", "black", "white", "yellow", "green", "orange", "purple", "wooden",
          "metal", "small", "large"]
OBJECTS = ["bowl", "mug", "plate", "cup", "box", "book", "bottle", "can", "pot", "jar", "sponge",
           "spoon", "ketchup", "soup", "butter", "cheese", "pudding", "sauce", "milk", "banana"]
PLACES = ["in the basket", "on the plate", "in the top drawer", "on the stove", "in the tray",
          "on the shelf", "in the microwave", "next to the sink", "behind the box",
          "to the left of the pan", "to the right of the mug", "on top of the cabinet"]


def synthetic_instructions(n: int, rng: np.random.Generator) -> list[str]:
    combos = list(itertools.product(VERBS, COLORS, OBJECTS, PLACES))
    if n > len(combos):
        raise SystemExit(f"at most {len(combos)} distinct synthetic instructions")
    pick = rng.choice(len(combos), size=n, replace=False)
    return [f"{v} the {c} {o} and place it {p}" for v, c, o, p in (combos[i] for i in pick)]


def synthetic_episodes(n: int, instructions: list[str], rng: np.random.Generator) -> pd.DataFrame:
    instr = rng.integers(0, len(instructions), n)
    unseen_instr = rng.random(len(instructions)) < 0.2
    return pd.DataFrame({
        "store": "synthetic", "episode_index": np.arange(n),
        "instruction": np.asarray(instructions, dtype=object)[instr],
        "embodiment": np.where(rng.random(n) < 0.5, "Panda", "UR5e"),
        "role": np.where(rng.random(n) < 0.6, "agent", "expert"),
        "suite": "synthetic", "suite_task_index": instr, "init_state_index": rng.integers(0, 50, n),
        "length": 100, "perturbed_steps": 0,
        "split": np.where(unseen_instr[instr], "unseen", "seen"),
    })


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # Linux: KiB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1_000_000)
    ap.add_argument("--instructions", type=int, default=10_000)
    ap.add_argument("--experts-per-agent", type=int, default=4)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    times: dict[str, float] = {}

    t0 = time.perf_counter()
    texts = synthetic_instructions(args.instructions, rng)
    episodes = synthetic_episodes(args.episodes, texts, rng)
    times["synthesize"] = time.perf_counter() - t0

    t = time.perf_counter()
    instructions, episodes["instruction_id"] = distinct_instructions(episodes)
    times["distinct instructions"] = time.perf_counter() - t

    t = time.perf_counter()
    params = PairsParams(experts_per_agent_episode=args.experts_per_agent)
    embedder = InstructionEmbedder(params.model)
    times["load model"] = time.perf_counter() - t
    t = time.perf_counter()
    emb = embedder.embed(instructions["instruction"].tolist(), batch_size=params.batch_size)
    times["embed"] = time.perf_counter() - t

    t = time.perf_counter()
    pairs, task_pairs, agents, similar = build_pairs(episodes, instructions, emb, params)
    times["neighbours + sampling"] = time.perf_counter() - t

    t = time.perf_counter()
    instructions["embedding"] = list(emb)
    with tempfile.TemporaryDirectory() as tmp:
        out = write_pairs(Path(tmp) / "pairs", episodes, instructions, task_pairs, pairs, {})
        size = sum(f.stat().st_size for f in out.iterdir())
    times["write parquet"] = time.perf_counter() - t
    total = time.perf_counter() - t0

    print(f"episodes {len(episodes):,}  distinct instructions {len(instructions):,}  "
          f"agent episodes {len(agents):,}")
    print(f"instruction pairs above {params.threshold}: {len(task_pairs) - len(instructions):,} "
          f"(plus self)  episode pairs {len(pairs):,}  output {size / 2**20:.1f} MiB")
    for name, seconds in times.items():
        print(f"  {name:<24} {seconds:8.2f} s")
    print(f"total {total:.1f} s (target < 120)   peak RSS {peak_rss_gib():.2f} GiB (target < 2)")


if __name__ == "__main__":
    main()
