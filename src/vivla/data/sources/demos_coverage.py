"""The scripted demonstrator's coverage: the ``demos`` stage's attempts, outcomes only.

Every (robot, suite, task) of ``params.demos`` gets all ``max_attempts_per_task`` attempts
(the stage stops a task at ``episodes_per_task`` successes), each with the stage's own seed,
init state and noise (``run_attempt``), in an environment without cameras: the demonstrator
reads the simulator, and rendering was 90% of an attempt's time (libero_object/0 attempt 0:
3.3 s against 31.2 s with the tiny scale's two cameras, the same 139 actions). Nothing is
stored but the attempt records, one JSON line each, appended to a file a rerun resumes from;
the table and the failed attempts are rewritten beside it after every task.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from vivla.atomic import write_json_atomic, write_text_atomic
from vivla.config import Params, params_hash
from vivla.data.sources.scripted_demos import (
    AttemptRecord,
    TaskJob,
    attempt_key,
    demo_code_fingerprint,
    demo_jobs,
    run_attempt,
    success_table,
    summarize,
)

log = logging.getLogger(__name__)
NO_STORE = {"episodes": 0, "frames": 0, "bytes_per_episode": 0}


class CoverageError(ValueError):
    """The records file cannot be resumed (torn, or written by other code or params)."""


@dataclass(frozen=True)
class CoverageJob:
    task: TaskJob
    attempts: tuple[int, ...]   # the attempts not yet in the records


def job_fingerprint(job: TaskJob, code: str) -> str:
    """What decides a task's attempts: the demonstrator's code and the job's settings
    (cameras, store and the stage's stopping rule do not)."""
    fields = asdict(replace(job, spec=replace(job.spec, cameras=()), store="", episodes=0,
                            max_attempts=0))
    fields["noise"] = job.noise.model_dump(mode="json")   # a pydantic model inside
    return params_hash({"job": fields, "code": code})


def load_records(path: Path) -> dict[str, dict[str, Any]]:
    """Attempt key -> its line. Only the last line may be torn (an interrupted append): it is
    dropped from the file (rewritten atomically with the others), and that attempt reruns."""
    if not path.exists():
        return {}
    lines = path.read_text().splitlines()
    out: dict[str, dict[str, Any]] = {}
    for n, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            if n < len(lines):
                raise CoverageError(f"{path}: line {n} is not JSON ({err})") from err
            log.warning("%s: line %d is torn (an interrupted append), its attempt reruns", path, n)
            write_text_atomic(path, "".join(line + "\n" for line in lines[:-1]))
            break
        if not isinstance(row, dict) or "key" not in row or "fingerprint" not in row:
            raise CoverageError(f"{path}: line {n} is not an attempt record (no key or fingerprint)")
        out[row["key"]] = row
    return out


def coverage_jobs(params: Params, root: Path, done: dict[str, dict[str, Any]],
                  records: Path) -> list[CoverageJob]:
    code = demo_code_fingerprint()
    jobs = []
    for job in demo_jobs(params, root):
        job = replace(job, spec=replace(job.spec, cameras=()))
        fp = job_fingerprint(job, code)
        todo = []
        for k in range(job.max_attempts):
            key = attempt_key(job.spec.robot, job.spec.suite, job.spec.task_index, k)
            row = done.get(key)
            if row is None:
                todo.append(k)
            elif row["fingerprint"] != fp:
                raise CoverageError(
                    f"{records}: attempt {key} was recorded by other demonstrator code or "
                    f"params (fingerprint {row['fingerprint']}, now {fp}); write a new file")
        if todo:
            jobs.append(CoverageJob(job, tuple(todo)))
    return jobs


def cover_task(job: CoverageJob) -> list[dict[str, Any]]:
    """Worker entry point: the job's attempts, as record lines."""
    from vivla.sim.env import LiberoEnv

    fp = job_fingerprint(job.task, demo_code_fingerprint())
    env, rows = None, []
    try:
        for k in job.attempts:
            if env is None or env.closed:
                env = LiberoEnv(job.task.spec)
            rec, _ = run_attempt(job.task, env, k)
            rows.append({"fingerprint": fp, **asdict(rec)})
    finally:
        if env is not None:
            env.close()
    return rows


def _append(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("a") as f:
        f.write("".join(json.dumps(r) + "\n" for r in rows))
        f.flush()
        os.fsync(f.fileno())


def write_summary(path: Path, rows: dict[str, dict[str, Any]], workers: int) -> dict[str, Any]:
    """``<records>.md`` (the success table) and ``<records>.json`` (the stage's summary,
    failed attempts included), from every record so far (over several sittings: no wall time)."""
    records = [AttemptRecord(**{k: v for k, v in r.items() if k != "fingerprint"})
               for r in rows.values()]
    metrics = summarize(records, workers, 0.0, NO_STORE)
    write_text_atomic(path.with_suffix(".md"), success_table(metrics))
    write_json_atomic(path.with_suffix(".json"), metrics)
    return metrics


def run_coverage(params: Params, root: Path, records: Path) -> dict[str, Any]:
    """Run the attempts ``records`` lacks (``demos.workers`` processes), appending each
    task's lines as it finishes; returns the summary of all of them."""
    from vivla.sim.workers import run_jobs

    if records.suffix != ".jsonl":
        raise CoverageError(f"{records}: the records file must end in .jsonl")
    records.parent.mkdir(parents=True, exist_ok=True)
    done = load_records(records)
    jobs = coverage_jobs(params, root, done, records)
    total = sum(len(j.attempts) for j in jobs)
    log.info("coverage: %d attempts recorded in %s, %d to run in %d tasks", len(done), records,
             total, len(jobs))
    t0, ran = time.perf_counter(), 0
    for job, rows in run_jobs(cover_task, jobs, params.demos.workers, params.cluster):
        _append(records, rows)
        done.update((r["key"], r) for r in rows)
        ran += len(rows)
        spec = job.task.spec
        log.info("coverage: %s %s/%d %d/%d; %d of %d attempts, %.0f s", spec.robot, spec.suite,
                 spec.task_index, sum(r["success"] for r in rows), len(rows), ran, total,
                 time.perf_counter() - t0)
        write_summary(records, done, params.demos.workers)
    return write_summary(records, done, params.demos.workers)
