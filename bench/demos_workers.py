"""Demo generation throughput with 1 and 2 worker processes, measured side by side.

    .venv/bin/python bench/demos_workers.py --tasks 0 1 2 3 --episodes 2

Runs the real `demos` stage function twice on the same jobs (temporary output
folders, tracking off) and prints wall seconds per attempt for each worker
count and the speed-up ratio.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from vivla.config import load_params
from vivla.data.sources.scripted_demos import run_demos


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args()
    rows = []
    for workers in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            params = load_params(args.params, [
                "demos.suites=[libero_object]", f"demos.tasks={args.tasks}",
                f"demos.robots=[{{robot: Panda, episodes_per_task: {args.episodes}}}]",
                f"demos.max_attempts_per_task={args.episodes}", f"demos.workers={workers}",
                "tracking.enabled=false"])
            m = run_demos(params, Path(tmp))
            rows.append((workers, m["attempts"], m["wall_seconds"], m["wall_seconds_per_attempt"],
                         m["seconds_per_episode"], m["store_bytes_per_episode"]))
    print(f"{'workers':>7} {'attempts':>8} {'wall_s':>8} {'wall_s/ep':>9} {'ep_s(in worker)':>15} "
          f"{'store_B/ep':>10}")
    for r in rows:
        print(f"{r[0]:>7} {r[1]:>8} {r[2]:>8.1f} {r[3]:>9.2f} {r[4]:>15.2f} {r[5]:>10.0f}")
    if len(rows) >= 2:
        print(f"speed-up {rows[-1][0]} vs {rows[0][0]} workers: {rows[0][3] / rows[-1][3]:.2f}x")


if __name__ == "__main__":
    main()
