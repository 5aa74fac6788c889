"""Stage ``demos``: record successful scripted demonstrations into an episode store.

One job per (robot, suite, task) runs in a worker process with one environment; it
makes attempts from LIBERO's init states (attempt k starts from init state
(first_init_state + k) mod 50, with its own seed for the demonstrator's noise) until it has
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
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from vivla.atomic import write_json_atomic, write_text_atomic
from vivla.config import DemoNoiseParams, Params, params_hash, sources_hash
from vivla.data import schema
from vivla.data.contact_sheet import contact_sheet
from vivla.data.episode import Episode
from vivla.data.store import EpisodeStoreWriter
from vivla.sim.env import EnvSpec, LiberoEnv

if TYPE_CHECKING:
    from vivla.sim.scripted import DemoResult

N_INIT_STATES = 50


class DemosError(RuntimeError):
    """The stage could not record any episode."""


@dataclass(frozen=True)
class TaskJob:
    spec: EnvSpec
    role: str
    episodes: int
    max_attempts: int
    first_init_state: int
    max_steps: int
    steps_per_extra_primitive: int
    settle_steps: int
    seed: int
    noise: DemoNoiseParams
    post_success_steps: int
    store: str
    fps: float
    attempt_timeout_s: float | None = None


@dataclass
class AttemptRecord:
    key: str
    robot: str
    suite: str
    task_index: int
    attempt: int
    init_state_index: int
    seed: int
    success: bool
    steps: int
    seconds: float
    error: str = ""
    perturbed_steps: int = 0   # steps that sent a perturbation (``demos.noise.perturb_*``)


def attempt_seed(base: int, suite: str, task: int, attempt: int, robot: str = "Panda") -> int:
    # The Panda keeps the seeds it had before other robots existed (same demos on rerun).
    tag = "" if robot == "Panda" else f"/{robot}"
    return zlib.crc32(f"{base}/{suite}/{task}/{attempt}{tag}".encode())


def attempt_key(robot: str, suite: str, task: int, attempt: int) -> str:
    return f"{robot}-{suite}-t{task:02d}-a{attempt:03d}"


def record_task(job: TaskJob) -> list[AttemptRecord]:
    """Worker entry point: attempts for one task until enough successes."""
    from vivla.sim.workers import require_main_thread

    if job.attempt_timeout_s is not None:   # before the attempts: inside one it would be recorded
        require_main_thread("demos.attempt_timeout_s")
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
        if env is None or env.closed:  # built lazily: a fully resumed task needs no simulator
            env = LiberoEnv(job.spec)
        rec, result = run_attempt(job, env, k)
        if result is not None and result.success:
            episode = Episode(
                task=env.task.language,
                frames={schema.CAMERA_FEATURES[c]: result.frames[c] for c in job.spec.cameras},
                state=np.asarray(result.states, dtype=np.float32),
                action=np.asarray(result.actions, dtype=np.float32),
                embodiment=job.spec.robot, role=job.role, suite=suite, suite_task_index=task,
                split="train", success=True, init_state_index=rec.init_state_index, source="scripted",
                seed=rec.seed, perturbed_steps=rec.perturbed_steps,
                extra={schema.PERTURBED_KEY: result.perturbed[:, None].astype(np.int64)})
            writer.add(episode, key)
            successes += 1
        write_json_atomic(rec_path, asdict(rec))
        records.append(rec)
    if env is not None:  # one task per job: do not keep 40 simulators alive in a worker
        env.close()
    return records


def run_attempt(job: TaskJob, env: LiberoEnv, k: int) -> tuple[AttemptRecord, DemoResult | None]:
    """Attempt ``k`` of ``job`` in ``env`` (an env of ``job.spec``): its record and
    its ``DemoResult``, or ``None`` if it raised. Then the record names the error, and after
    any error but an unsupported task ``env`` is closed (a simulator error or a timeout may
    have left it broken)."""
    from vivla.sim.scripted import ScriptedDemonstrator, UnsupportedTaskError, run_demo
    from vivla.sim.workers import time_limit

    suite, task, robot = job.spec.suite, job.spec.task_index, job.spec.robot
    key = attempt_key(robot, suite, task, k)
    seed = attempt_seed(job.seed, suite, task, k, robot)
    init_index = (job.first_init_state + k) % N_INIT_STATES
    demo = ScriptedDemonstrator(env, attempt_noise(job.noise, job.role, k),
                                np.random.default_rng(seed))
    try:
        with time_limit(job.attempt_timeout_s, f"attempt {key}"):
            result = run_demo(env, demo, init_state_index=init_index, seed=seed,
                              max_steps=job.max_steps, settle_steps=job.settle_steps,
                              post_success_steps=job.post_success_steps,
                              steps_per_extra_primitive=job.steps_per_extra_primitive)
    except UnsupportedTaskError as err:
        # Planning failed before the first step: cheap, and it can depend on the initial
        # state (e.g. which side of a moka pot is free), so the next attempt still runs.
        return AttemptRecord(key, robot, suite, task, k, init_index, seed, False, 0, 0.0,
                             error=f"unsupported task: {err}"), None
    except Exception as err:  # a simulator error or a timeout fails this attempt only
        env.close()
        return AttemptRecord(key, robot, suite, task, k, init_index, seed, False, 0, 0.0,
                             error=f"{type(err).__name__}: {err}"), None
    return AttemptRecord(key, robot, suite, task, k, init_index, seed, bool(result.success),
                         int(result.steps), float(result.seconds),
                         perturbed_steps=int(result.perturbed.sum())), result


def task_job(params: Params, root: Path, suite: str, task: int, robot: str, role: str,
             episodes: int, max_attempts: int, first_init_state: int) -> TaskJob:
    """The job of one (robot, suite, task) with the rest of its settings from ``params``."""
    d = params.demos
    return TaskJob(spec=EnvSpec.from_params(params.sim, suite, task, robot), role=role,
                   episodes=episodes, max_attempts=max_attempts,
                   first_init_state=first_init_state, max_steps=d.max_steps_for(suite),
                   steps_per_extra_primitive=d.steps_per_extra_primitive,
                   settle_steps=params.sim.settle_steps, seed=d.seed, noise=d.noise,
                   post_success_steps=d.post_success_steps, store=str(root / d.output),
                   fps=float(params.sim.control_freq), attempt_timeout_s=d.attempt_timeout_s)


def demo_jobs(params: Params, root: Path) -> list[TaskJob]:
    d = params.demos
    tasks = d.tasks if d.tasks is not None else list(range(10))
    jobs = [task_job(params, root, suite, t, r.robot, r.role, r.episodes_per_task,
                     d.max_attempts_per_task, r.first_init_state)
            for r in d.robots for suite in d.suites for t in tasks]
    # Longest first (libero_10 chains several skills) so no worker idles at the end.
    return sorted(jobs, key=lambda j: j.spec.suite != "libero_10")


def attempt_noise(noise: DemoNoiseParams, role: str, attempt: int) -> DemoNoiseParams:
    """The noise of one attempt. Perturbations only in agent episodes past the first
    ``unperturbed_attempts``: an expert video is replayed from its stored actions (the
    robustness conditions re-render it), and a perturbed episode's were not the ones sent."""
    if role == "agent" and attempt >= noise.unperturbed_attempts:
        return noise
    return noise.model_copy(update={"perturb_every_steps": 0.0})


def demo_code_fingerprint() -> str:
    """Hash of the sources that decide what a demo looks like (vivla.sim with its subpackages,
    and this module)."""
    import vivla.sim

    return sources_hash(sorted(Path(vivla.sim.__file__).parent.rglob("*.py")) + [Path(__file__)])


def store_robot_type(params: Params) -> str:
    return "+".join(r.robot for r in params.demos.robots)


def _rates(records: list[AttemptRecord]) -> dict[str, Any]:
    n = len(records)
    ok = sum(r.success for r in records)
    return {"attempts": n, "successes": ok, "success_rate": ok / max(n, 1),
            "mean_steps": float(np.mean([r.steps for r in records])) if n else 0.0,
            "seconds_per_episode": float(np.mean([r.seconds for r in records])) if n else 0.0}


def _group(records: list[AttemptRecord], key) -> dict[str, list[AttemptRecord]]:
    out: dict[str, list[AttemptRecord]] = {}
    for r in sorted(records, key=lambda r: (r.robot, r.suite, r.task_index, r.attempt)):
        out.setdefault(key(r), []).append(r)
    return out


def summarize(records: list[AttemptRecord], workers: int, wall_seconds: float,
              store_summary: dict[str, Any]) -> dict[str, Any]:
    """Success per robot and task (attempts until enough successes) and per suite."""
    by_robot = _group(records, lambda r: r.robot)
    tasks = {robot: {k: _rates(v) for k, v in _group(recs, lambda r: f"{r.suite}/{r.task_index}").items()}
             for robot, recs in by_robot.items()}
    suites = {robot: {k: _rates(v) for k, v in _group(recs, lambda r: r.suite).items()}
              for robot, recs in by_robot.items()}
    rates = [t["success_rate"] for per in tasks.values() for t in per.values()]
    n = len(records)
    return {
        "tasks": tasks,
        "suites": suites,
        "success_rate": sum(r.success for r in records) / max(n, 1),
        "min_task_success_rate": min(rates, default=0.0),
        "tasks_below_0.9": sorted(f"{robot}/{k}" for robot, per in tasks.items()
                                  for k, t in per.items() if t["success_rate"] < 0.9),
        "attempts": n,
        "episodes_kept": store_summary["episodes"],
        "frames": store_summary["frames"],
        # share of the kept episodes' steps whose sent action was a perturbation
        "perturbed_step_share": sum(r.perturbed_steps for r in records if r.success)
        / max(sum(r.steps for r in records if r.success), 1),
        "seconds_per_episode": float(np.mean([r.seconds for r in records])) if n else 0.0,
        "wall_seconds": wall_seconds,
        "wall_seconds_per_attempt": wall_seconds / max(n, 1),
        "workers": workers,
        "store_bytes_per_episode": store_summary["bytes_per_episode"],
        # Which attempts failed, to reproduce them (same key -> same seed and init state).
        "failed_attempts": [{"key": r.key, "init_state_index": r.init_state_index,
                             "seed": r.seed, "steps": r.steps, "error": r.error}
                            for r in sorted(records, key=lambda r: r.key) if not r.success],
    }


def success_table(metrics: dict[str, Any]) -> str:
    """Markdown: successes / attempts of every task, one column per robot, by suite.

    A robot-task job stops at its ``episodes_per_task`` successes, so 2/2 and 2/3 are both
    "enough demos"; the rate column of ``metrics/demos.json`` is successes / attempts.
    """
    robots = sorted(metrics["tasks"])
    keys = sorted({k for per in metrics["tasks"].values() for k in per},
                  key=lambda k: (k.split("/")[0], int(k.split("/")[1])))
    lines = ["| suite | task | " + " | ".join(robots) + " |",
             "| --- | ---: | " + " | ".join("---:" for _ in robots) + " |"]
    for key in keys:
        suite, task = key.split("/")
        cells = []
        for robot in robots:
            t = metrics["tasks"][robot].get(key)
            cells.append("-" if t is None else
                         f"{t['successes']}/{t['attempts']}" + (" **<0.9**" if t["success_rate"] < 0.9
                                                                else ""))
        lines.append(f"| {suite} | {task} | " + " | ".join(cells) + " |")
    lines += ["", "| suite | " + " | ".join(robots) + " |",
              "| --- | " + " | ".join("---:" for _ in robots) + " |"]
    for suite in sorted({s for per in metrics["suites"].values() for s in per}):
        cells = []
        for robot in robots:
            t = metrics["suites"][robot].get(suite)
            cells.append("-" if t is None else f"{t['successes']}/{t['attempts']} "
                         f"({t['success_rate']:.2f}), {t['seconds_per_episode']:.0f} s/attempt")
        lines.append(f"| {suite} | " + " | ".join(cells) + " |")
    below = metrics.get("tasks_below_0.9", [])
    lines += ["", f"Tasks below 0.9 (successes / attempts): {', '.join(below) if below else 'none'}."]
    return "\n".join(lines) + "\n"


def run_demos(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    """The ``demos`` stage: returns its metrics (written by the caller)."""
    from vivla.sim.workers import run_jobs

    d = params.demos
    jobs = demo_jobs(params, root)
    # Shards of an interrupted run are reused only if the same params and the same
    # simulator / demonstrator code made them.
    fingerprint = params_hash({"demos": d.model_dump(mode="json"),
                               "sim": params.sim.model_dump(mode="json"),
                               "code": demo_code_fingerprint()})
    writer = EpisodeStoreWriter(root / d.output, fps=params.sim.control_freq,
                                robot_type=store_robot_type(params), fingerprint=fingerprint)
    t0 = time.perf_counter()
    records: list[AttemptRecord] = []
    bar = tqdm(total=len(jobs), desc="demos (tasks)", unit="task")
    for job, recs in run_jobs(record_task, jobs, d.workers, params.cluster):
        records.extend(recs)
        ok = sum(r.success for r in recs)
        bar.set_postfix_str(f"{job.spec.robot} {job.spec.suite}/{job.spec.task_index}: "
                            f"{ok}/{len(recs)}")
        bar.update()
        if tracker is not None:
            tracker.log_metrics({"tasks_done": bar.n, "attempts": len(records)}, step=bar.n)
    bar.close()
    wall = time.perf_counter() - t0
    if not any(r.success for r in records):
        reasons = sorted({r.error or "task not solved" for r in records})
        raise DemosError(f"demos: none of {len(records)} attempts succeeded, no store written "
                         f"(attempt records in {writer.partial / 'attempts'}): {'; '.join(reasons)}")
    store = writer.finalize()
    sheet = contact_sheet(store, root / d.contact_sheet)
    metrics = summarize(records, d.workers, wall, store.summary())
    table = root / d.success_table
    write_text_atomic(table, success_table(metrics))
    if tracker is not None:
        tracker.log_artifact(sheet)
        tracker.log_artifact(table)
    return metrics
