"""The Ray backend's overhead against local worker processes, and the policy service's
batches with 1, 2 and 4 simulators.

    .venv/bin/python bench/ray_backend.py --steps 100 --repeats 2

Part 1: the same trials (libero_object tasks 0 and 1, ``--trials`` each, ``--steps``
steps, random policy) through ``TrialRunner`` with 2 local worker processes, then with 2
Ray simulator actors and the policy in a Ray actor, alternating ``--repeats`` times so
drift in the machine's load hits both alike; the ratio Ray / local of the stepping rate
(env steps per second with steps in flight) is the median over repeats.

Part 2: the policy service alone with 1, 2 and 4 simulators on the same local Ray: mean
batch per call, the driver's round trip per call (``act`` through Ray) and the time inside
the actor. ``--policy vivla --model DIR`` serves a trained ViVLA instead of the random
policy (its batches then cost what the model costs).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from pathlib import Path

from eval_throughput import add_trial_args, trials  # this script's folder

from vivla.cluster import ray_session
from vivla.config import ClusterParams, EvalPolicyParams, SimParams
from vivla.eval.policies import make_policy
from vivla.eval.policy_service import serve_policy
from vivla.eval.runner import TrialRunner
from vivla.sim.env import EnvSpec


def measure(backend: str, workers: int, args, sim: SimParams) -> dict:
    p = EvalPolicyParams(kind=args.policy, model=args.model, chunk_size=args.chunk)
    policy = (serve_policy(p, Path.cwd(), 0) if backend == "ray"
              else make_policy(p, Path.cwd(), 0))
    runner = TrialRunner(policy, lambda t: EnvSpec.from_params(sim, t.suite, t.task_index,
                                                               "Panda"),
                         workers, sim.settle_steps, expert_video=lambda t: None,
                         backend=backend)
    results = []
    stats = runner.run(trials(args.tasks, args.trials, args.steps), results.append)
    bad = [r for r in results if r.status == "error"]
    if bad:
        raise SystemExit(f"simulator errors: {[r.reason for r in bad]}")
    out = {"backend": backend, "workers": workers, **stats.as_dict(),
           "round_trip_seconds_per_call": stats.policy_seconds / max(stats.policy_calls, 1)}
    if backend == "ray":
        out["service"] = policy.stats()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_trial_args(ap, steps=100)
    ap.add_argument("--policy", default="random", choices=["random", "vivla"])
    ap.add_argument("--model", default=None, help="model folder for --policy vivla")
    ap.add_argument("--out", default=None, help="also write the results as JSON here")
    args = ap.parse_args()
    sim = SimParams(cameras=args.cameras, image_size=args.image_size)
    # 4 logical CPUs so that part 2 can place 4 simulator actors on this 2-core machine
    with ray_session(ClusterParams(backend="ray", num_cpus=4)):
        runs = []
        for r in range(args.repeats):
            for backend in ("local", "ray"):
                m = measure(backend, 2, args, sim)
                runs.append({"repeat": r, **m})
                print(f"repeat {r} {backend:5s} 2 workers: "
                      f"{m['stepping_env_steps_per_second']:.2f} steps/s stepping, "
                      f"{m['env_steps_per_second']:.2f} end to end", flush=True)
        service = {}
        for n in (1, 2, 4):
            # one trial per simulator, all on task 0, so that all n run at once
            m = measure("ray", n, argparse.Namespace(**{**vars(args), "trials": n,
                                                        "tasks": [0]}), sim)
            service[n] = {"mean_batch": m["mean_batch"],
                          "round_trip_ms": 1000 * m["round_trip_seconds_per_call"],
                          "in_actor_ms": 1000 * m["service"]["mean_act_seconds"],
                          "steps_per_second": m["stepping_env_steps_per_second"]}
            print(f"policy service, {n} simulator(s): mean batch {m['mean_batch']:.2f}, "
                  f"round trip {service[n]['round_trip_ms']:.1f} ms/call, in the actor "
                  f"{service[n]['in_actor_ms']:.2f} ms/call", flush=True)

    def med(backend: str) -> float:
        return statistics.median(x["stepping_env_steps_per_second"] for x in runs
                                 if x["backend"] == backend)

    summary = {"cpu_count": os.cpu_count(), "load_average_at_end": os.getloadavg(),
               "config": {"steps": args.steps, "trials_per_task": args.trials,
                          "tasks": args.tasks, "chunk": args.chunk,
                          "image_size": args.image_size, "cameras": args.cameras,
                          "policy": args.policy},
               "steps_per_second": {"local": med("local"), "ray": med("ray")},
               "policy_service": service, "runs": runs}
    summary["ratio_ray_vs_local"] = med("ray") / med("local")
    print(f"ratio Ray / local (2 simulators, stepping): {summary['ratio_ray_vs_local']:.2f}x; "
          f"load average at end {summary['load_average_at_end'][0]:.2f}")
    if args.out:
        Path(args.out).write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
