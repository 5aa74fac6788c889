"""Success rate of the scripted demonstrator per task (one env per task, init states 0..N-1).

    .venv/bin/python bench/demonstrator_success.py --suite libero_object --tasks 0-9 --trials 10

Prints one line per task (success rate, mean steps and seconds per episode; seconds
include the reset and rendering) and a summary. ``--jobs`` runs tasks in parallel processes (each builds its own env).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context


def parse_tasks(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def run_task(suite: str, task: int, trials: int, robot: str, seed: int, max_steps: int | None,
             no_noise: bool, image_size: int, init_start: int = 0) -> dict:
    import numpy as np

    from vivla.config import DemoNoiseParams
    from vivla.sim.env import SUITE_MAX_STEPS, EnvSpec, LiberoEnv
    from vivla.sim.scripted import ScriptedDemonstrator, UnsupportedTaskError, run_demo

    env = LiberoEnv(EnvSpec(suite, task, robot=robot, image_size=image_size))
    noise = (DemoNoiseParams(approach_offset_m=0.0, grasp_offset_m=0.0, speed_scale=0.0)
             if no_noise else DemoNoiseParams())
    demo = ScriptedDemonstrator(env, noise, np.random.default_rng([seed, task]))
    limit = max_steps or SUITE_MAX_STEPS[suite]
    episodes = []
    try:
        for i in range(init_start, init_start + trials):
            try:
                r = run_demo(env, demo, init_state_index=i, seed=seed + i, max_steps=limit)
            except UnsupportedTaskError as e:  # counts as a failed task, the others still run
                print(f"  task {task} init {i}: unsupported: {e}", flush=True)
                episodes.append({"init": i, "success": False, "steps": 0, "seconds": 0.0,
                                 "phases": [], "failures": [f"unsupported: {e}"]})
                continue
            episodes.append({"init": i, "success": r.success, "steps": r.steps,
                             "seconds": r.seconds, "phases": demo.phase_log,
                             "failures": list(demo.ctx.failures)})
            print(f"  task {task} init {i}: success={r.success} steps={r.steps} "
                  f"{r.seconds:.1f}s phases={demo.phase_log} {demo.ctx.failures}", flush=True)
    finally:
        env.close()
    return {"task": task, "name": env.task.name, "episodes": episodes}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--tasks", default="0-9", help="e.g. 0-9 or 0,3,5")
    ap.add_argument("--trials", type=int, default=10, help="init states start..start+trials-1")
    ap.add_argument("--init-start", type=int, default=0, help="first LIBERO init state")
    ap.add_argument("--robot", default="Panda")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=None, help="default: LIBERO's suite limit")
    ap.add_argument("--no-noise", action="store_true", help="deterministic demonstrator")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--jobs", type=int, default=1, help="parallel task processes")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")

    tasks = parse_tasks(args.tasks)
    job_args = [(args.suite, t, args.trials, args.robot, args.seed, args.max_steps,
                 args.no_noise, args.image_size, args.init_start) for t in tasks]
    t0 = time.perf_counter()
    results = []
    if args.jobs <= 1:
        results = [run_task(*a) for a in job_args]
    else:
        with ProcessPoolExecutor(args.jobs, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(run_task, *a) for a in job_args]
            results = [f.result() for f in as_completed(futures)]
    results.sort(key=lambda r: r["task"])

    print(f"\n{args.suite} robot={args.robot} trials={args.trials} init_start={args.init_start} "
          f"noise={'off' if args.no_noise else 'default'}")
    print(f"{'task':>4}  {'success':>7}  {'steps':>6}  {'max':>4}  {'sec/ep':>6}  {'regrasp':>7}  name")
    all_eps = []
    for r in results:
        eps = r["episodes"]
        all_eps += eps
        rate = sum(e["success"] for e in eps) / len(eps)
        steps = sum(e["steps"] for e in eps) / len(eps)
        secs = sum(e["seconds"] for e in eps) / len(eps)
        longest = max(e["steps"] for e in eps)
        regrasp = sum(any("missed" in f for f in e["failures"]) for e in eps)
        flag = "" if rate >= 0.9 else "  <-- below 0.9"
        print(f"{r['task']:>4}  {rate:>7.2f}  {steps:>6.1f}  {longest:>4}  {secs:>6.1f}  "
              f"{regrasp:>7}  {r['name']}{flag}")
    n = len(all_eps)
    print(f" all  {sum(e['success'] for e in all_eps) / n:>7.2f}  "
          f"{sum(e['steps'] for e in all_eps) / n:>6.1f}  {max(e['steps'] for e in all_eps):>4}  "
          f"{sum(e['seconds'] for e in all_eps) / n:>6.1f}  ({n} episodes, "
          f"{time.perf_counter() - t0:.0f}s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
