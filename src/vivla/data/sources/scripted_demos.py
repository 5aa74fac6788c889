"""Stage ``demos``: record successful scripted demonstrations into an episode store.

One job per (suite, task) runs in a worker process with one environment; it
makes attempts from LIBERO's init states (attempt k starts from init state
k mod 50, with its own seed for the demonstrator's noise) until it has
``episodes_per_task`` successes or ``max_attempts_per_task`` attempts. Every
attempt leaves a record and every success a shard in the store's partial
folder, so a rerun after an interruption continues where it stopped. Only
episodes that LIBERO's ``check_success()`` accepted are kept.
"""

from __future__ import annotations

import json
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from vivla.atomic import write_json_atomic, write_text_atomic
from vivla.config import DemoNoiseParams, Params, params_hash
from vivla.data import schema
from vivla.data.contact_sheet import contact_sheet
from vivla.data.episode import Episode
from vivla.data.store import EpisodeStoreWriter
from vivla.sim.env import EnvSpec

N_INIT_STATES = 50


@dataclass(frozen=True)
class TaskJob:
    spec: EnvSpec
    episodes: int
    max_attempts: int
    max_steps: int
    settle_steps: int
    seed: int
    noise: DemoNoiseParams
    post_success_steps: int
    store: str
    fps: float


@dataclass
class AttemptRecord:
    key: str
    suite: str
    task_index: int
    attempt: int
    init_state_index: int
    seed: int
    success: bool
    steps: int
    seconds: float
    error: str = ""


def attempt_seed(base: int, suite: str, task: int, attempt: int) -> int:
    return zlib.crc32(f"{base}/{suite}/{task}/{attempt}".encode())


def attempt_key(robot: str, suite: str, task: int, attempt: int) -> str:
    return f"{robot}-{suite}-t{task:02d}-a{attempt:03d}"


def record_task(job: TaskJob) -> list[AttemptRecord]:
    """Worker entry point: attempts for one task until enough successes."""
    from vivla.sim.demonstrator import ScriptedDemonstrator, run_demo
    from vivla.sim.workers import cached_env

    writer = EpisodeStoreWriter(job.store, fps=job.fps, robot_type=job.spec.robot)
    records_dir = writer.partial / "attempts"
    records: list[AttemptRecord] = []
    successes = 0
    env = None
    for k in range(job.max_attempts):
        if successes >= job.episodes:
            break
        suite, task = job.spec.suite, job.spec.task_index
        key = attempt_key(job.spec.robot, suite, task, k)
        rec_path = records_dir / f"{key}.json"
        if rec_path.exists():  # resumed: this attempt already ran
            rec = AttemptRecord(**json.loads(rec_path.read_text()))
            if not rec.success or writer.has(key):
                records.append(rec)
                successes += rec.success
                continue
        if env is None:
            env = cached_env(job.spec)
        seed = attempt_seed(job.seed, suite, task, k)
        init_index = k % N_INIT_STATES
        demo = ScriptedDemonstrator(env, job.noise, np.random.default_rng(seed))
        result = run_demo(env, demo, init_state_index=init_index, seed=seed,
                          max_steps=job.max_steps, settle_steps=job.settle_steps,
                          post_success_steps=job.post_success_steps)
        rec = AttemptRecord(key, suite, task, k, init_index, seed, bool(result.success),
                            int(result.steps), float(result.seconds))
        if result.success:
            episode = Episode(
                task=env.task.language,
                frames={schema.CAMERA_FEATURES[c]: result.frames[c] for c in job.spec.cameras},
                state=np.asarray(result.states, dtype=np.float32),
                action=np.asarray(result.actions, dtype=np.float32),
                embodiment=job.spec.robot, role="agent", suite=suite, suite_task_index=task,
                split="train", success=True, init_state_index=init_index, source="scripted",
                seed=seed)
            writer.add(episode, key)
            successes += 1
        write_json_atomic(rec_path, asdict(rec))
        records.append(rec)
    return records


def demo_jobs(params: Params, root: Path) -> list[TaskJob]:
    d = params.demos
    tasks = d.tasks if d.tasks is not None else list(range(10))
    return [
        TaskJob(spec=EnvSpec.from_params(params.sim, suite, t, d.robot), episodes=d.episodes_per_task,
                max_attempts=d.max_attempts_per_task, max_steps=d.max_steps,
                settle_steps=params.sim.settle_steps, seed=d.seed,
                noise=d.noise, post_success_steps=d.post_success_steps,
                store=str(root / d.output),
                fps=float(params.sim.control_freq))
        for suite in d.suites for t in tasks
    ]


def summarize(records: list[AttemptRecord], workers: int, wall_seconds: float,
              store_summary: dict[str, Any]) -> dict[str, Any]:
    per_task: dict[str, dict[str, Any]] = {}
    for r in sorted(records, key=lambda r: (r.suite, r.task_index, r.attempt)):
        t = per_task.setdefault(f"{r.suite}/{r.task_index}", {"attempts": 0, "successes": 0,
                                                                "steps": [], "seconds": []})
        t["attempts"] += 1
        t["successes"] += int(r.success)
        t["steps"].append(r.steps)
        t["seconds"].append(r.seconds)
    tasks = {}
    for name, t in per_task.items():
        tasks[name] = {"attempts": t["attempts"], "successes": t["successes"],
                       "success_rate": t["successes"] / t["attempts"],
                       "mean_steps": float(np.mean(t["steps"])),
                       "seconds_per_episode": float(np.mean(t["seconds"]))}
    n = len(records)
    return {
        "tasks": tasks,
        "success_rate": sum(r.success for r in records) / max(n, 1),
        "min_task_success_rate": min((t["success_rate"] for t in tasks.values()), default=0.0),
        "attempts": n,
        "episodes_kept": store_summary["episodes"],
        "frames": store_summary["frames"],
        "seconds_per_episode": float(np.mean([r.seconds for r in records])) if n else 0.0,
        "wall_seconds": wall_seconds,
        "wall_seconds_per_attempt": wall_seconds / max(n, 1),
        "workers": workers,
        "store_bytes_per_episode": store_summary["bytes_per_episode"],
        # Which attempts failed, to reproduce them (same key -> same seed and init state).
        "failed_attempts": [{"key": r.key, "init_state_index": r.init_state_index,
                             "seed": r.seed, "steps": r.steps}
                            for r in sorted(records, key=lambda r: r.key) if not r.success],
    }


def run_demos(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    """The ``demos`` stage: returns its metrics (written by the caller)."""
    from vivla.sim.workers import run_jobs

    d = params.demos
    jobs = demo_jobs(params, root)
    # Shards of an interrupted run are reused only if they came from the same params.
    fingerprint = params_hash({"demos": d.model_dump(mode="json"),
                               "sim": params.sim.model_dump(mode="json")})
    writer = EpisodeStoreWriter(root / d.output, fps=params.sim.control_freq, robot_type=d.robot)
    stamp = writer.partial / "params_hash"
    if stamp.exists() and stamp.read_text() != fingerprint:
        writer.discard()
        writer = EpisodeStoreWriter(root / d.output, fps=params.sim.control_freq,
                                    robot_type=d.robot)
    write_text_atomic(stamp, fingerprint)
    t0 = time.perf_counter()
    records: list[AttemptRecord] = []
    bar = tqdm(total=len(jobs), desc="demos (tasks)", unit="task")
    for job, recs in run_jobs(record_task, jobs, d.workers):
        records.extend(recs)
        ok = sum(r.success for r in recs)
        bar.set_postfix_str(f"{job.spec.suite}/{job.spec.task_index}: {ok}/{len(recs)}")
        bar.update()
        if tracker is not None:
            tracker.log_metrics({"tasks_done": bar.n, "attempts": len(records)}, step=bar.n)
    bar.close()
    wall = time.perf_counter() - t0
    store = writer.finalize()
    sheet = contact_sheet(store, root / d.contact_sheet)
    if tracker is not None:
        tracker.log_artifact(sheet)
    return summarize(records, d.workers, wall, store.summary())
