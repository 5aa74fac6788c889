"""Evaluation throughput: env steps per second with 1 and 2 worker processes, side by side.

    .venv/bin/python bench/eval_throughput.py --steps 150 --repeats 2

The same trials (libero_object tasks 0 and 1, ``--trials`` each, ``--steps`` steps
without success) run through ``TrialRunner`` with 1 worker, then 2, alternating
``--repeats`` times so drift in the machine's load hits both alike. Reported per
worker count: stepping rate (env steps / wall time with steps in flight, i.e.
without environment builds and resets), end-to-end rate (whole run), and the
policy's share of the wall time. The ratio 2 vs 1 workers is the median over repeats.
Default rendering is the project's: two cameras at 128 px. ``--policy vivla
--model DIR`` measures a trained ViVLA instead of the random policy.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from pathlib import Path

from vivla.config import EvalPolicyParams, SimParams
from vivla.eval.policies import make_policy
from vivla.eval.protocol import Trial
from vivla.eval.runner import TrialRunner
from vivla.sim.env import EnvSpec


def trials(tasks: list[int], per_task: int, steps: int) -> list[Trial]:
    return [Trial("libero_object", t, "seen", i, "no_video", "none", seed=i, max_steps=steps)
            for t in tasks for i in range(per_task)]


def add_trial_args(ap: argparse.ArgumentParser, steps: int) -> None:
    """The trials and rendering both evaluation benches run (bench/ray_backend.py too)."""
    ap.add_argument("--steps", type=int, default=steps, help="steps per trial")
    ap.add_argument("--trials", type=int, default=2, help="trials per task")
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=1, help="actions per policy call")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--cameras", nargs="+", default=["agentview", "robot0_eye_in_hand"])


def measure(workers: int, args, sim: SimParams) -> dict:
    policy = make_policy(EvalPolicyParams(kind=args.policy, model=args.model,
                                          chunk_size=args.chunk), Path.cwd())
    runner = TrialRunner(policy, lambda t: EnvSpec.from_params(sim, t.suite, t.task_index,
                                                               "Panda"),
                         workers, sim.settle_steps, expert_video=lambda t: None)
    results = []
    stats = runner.run(trials(args.tasks, args.trials, args.steps), results.append)
    bad = [r for r in results if r.status == "error"]
    if bad:
        raise SystemExit(f"simulator errors: {[r.reason for r in bad]}")
    return {"workers": workers, **stats.as_dict()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_trial_args(ap, steps=150)
    ap.add_argument("--no-hard-reset", action="store_true",
                    help="keep the model across resets (eval default: rebuild it per trial)")
    ap.add_argument("--policy", default="random", choices=["random", "scripted", "vivla"])
    ap.add_argument("--model", default=None, help="model folder for --policy vivla")
    ap.add_argument("--out", default=None, help="also write the results as JSON here")
    args = ap.parse_args()
    sim = SimParams(cameras=args.cameras, image_size=args.image_size,
                    hard_reset=not args.no_hard_reset)
    runs = []
    for r in range(args.repeats):
        for w in (1, 2):
            m = measure(w, args, sim)
            runs.append({"repeat": r, **m})
            print(f"repeat {r} workers {w}: {m['stepping_env_steps_per_second']:.2f} steps/s "
                  f"stepping, {m['env_steps_per_second']:.2f} end to end, policy share "
                  f"{m['policy_share']:.3f}, mean batch {m['mean_batch']:.2f}", flush=True)

    def med(w: int, key: str) -> float:
        return statistics.median(x[key] for x in runs if x["workers"] == w)

    summary = {
        "cpu_count": os.cpu_count(), "load_average_at_end": os.getloadavg(),
        "config": {"steps": args.steps, "trials_per_task": args.trials, "tasks": args.tasks,
                   "chunk": args.chunk, "image_size": args.image_size, "cameras": args.cameras,
                   "policy": args.policy, "hard_reset": not args.no_hard_reset},
        "steps_per_second": {w: med(w, "stepping_env_steps_per_second") for w in (1, 2)},
        "end_to_end_steps_per_second": {w: med(w, "env_steps_per_second") for w in (1, 2)},
        "policy_share": {w: med(w, "policy_share") for w in (1, 2)},
        "runs": runs,
    }
    summary["ratio_2_vs_1"] = summary["steps_per_second"][2] / summary["steps_per_second"][1]
    summary["end_to_end_ratio_2_vs_1"] = (summary["end_to_end_steps_per_second"][2]
                                          / summary["end_to_end_steps_per_second"][1])
    print(f"ratio 2 vs 1 workers: {summary['ratio_2_vs_1']:.2f}x stepping, "
          f"{summary['end_to_end_ratio_2_vs_1']:.2f}x end to end (target >= 1.7x); "
          f"load average at end {summary['load_average_at_end'][0]:.2f}")
    if args.out:
        Path(args.out).write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
