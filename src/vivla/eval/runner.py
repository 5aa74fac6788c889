"""Batched rollouts: one simulator per worker process, one policy call per control step.

Each worker process keeps one ``LiberoEnv`` and runs the trials it is given,
rebuilding the environment only when the task changes (3-8 s). Trials are handed
out with task affinity: a worker stays on its task while that task has trials
left, then joins the task with the most trials left.

The parent loop: every slot (worker) whose trial is running reports an
observation; the policy gets all of them in ONE ``act`` call; each chunk goes
back to its worker, which executes it open loop (stopping at success or at the
step limit) while the other workers do the same, in parallel. A worker that is
building an environment does not hold up the others: its trial joins the batch
when it is ready.

A simulator error (or a dead worker, or one that has not answered within
``worker_timeout_s``: it is killed) fails that trial with its reason, and the
worker's whole traceback goes to the log; the worker's environment is rebuilt
for the next trial. An error in the policy
itself (a bad chunk, an exception) stops the run: it is a bug, not a trial
outcome, and the records written so far let the rerun resume.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import wait as wait_connections
from typing import Any, Protocol, runtime_checkable

import numpy as np

from vivla.eval.protocol import Trial, policy_inputs, process_action_chunk
from vivla.policy.interface import BatchPolicy
from vivla.sim.env import EnvSpec
from vivla.sim.variations import SceneEdit

log = logging.getLogger(__name__)

@runtime_checkable
class InWorkerPolicy(Protocol):
    """A policy that needs the live simulator (privileged), so it runs inside each worker.

    ``controller(env, seed)`` is called in the worker right after the trial's reset
    and returns ``act(observation) -> action (7,)``. The object must be picklable.
    """

    chunk_size: int

    def controller(self, env: Any, seed: int) -> Callable[[dict[str, Any]], np.ndarray]: ...


@dataclass
class TrialResult:
    trial: Trial
    status: str                 # success | failure | error
    steps: int
    seconds: float
    reason: str = ""
    instruction: str = ""
    final_state: list[float] = field(default_factory=list)
    frames: np.ndarray | None = None   # agent rollout (T, H, W, 3) when trial.record_video
    progress: dict[str, Any] = field(default_factory=dict)  # vivla.sim.progress summary

    @property
    def success(self) -> bool:
        return self.status == "success"


@dataclass
class RunStats:
    env_steps: int = 0
    wall_seconds: float = 0.0
    policy_seconds: float = 0.0
    stepping_seconds: float = 0.0  # wall time with steps in flight (no env builds / resets only)
    policy_calls: int = 0
    batched_slots: int = 0
    env_builds: int = 0

    def as_dict(self) -> dict[str, float]:
        return {"env_steps": self.env_steps, "wall_seconds": self.wall_seconds,
                "env_steps_per_second": self.env_steps / max(self.wall_seconds, 1e-9),
                "stepping_seconds": self.stepping_seconds,
                "stepping_env_steps_per_second":
                    self.env_steps / max(self.stepping_seconds, 1e-9),
                "policy_seconds": self.policy_seconds,
                "policy_share": self.policy_seconds / max(self.wall_seconds, 1e-9),
                "policy_calls": self.policy_calls,
                "mean_batch": self.batched_slots / max(self.policy_calls, 1),
                "env_builds": self.env_builds}


# --------------------------------------------------------------------------------------------
# Worker process


def _worker_main(conn, in_worker: InWorkerPolicy | None) -> None:
    from vivla.sim.env import LiberoEnv
    from vivla.sim.progress import TaskProgress

    sys.stdout = sys.stderr  # LIBERO prints while building; the parent's stdout is for results

    env = controller = obs = progress = None
    try:
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            try:
                if cmd == "start":
                    built = 0.0
                    if env is None or env.spec != arg["spec"]:
                        if env is not None:
                            env.close()
                        env = None
                        env = LiberoEnv(arg["spec"])
                        built = env.make_seconds
                    obs = env.reset(init_state_index=arg["init_state_index"], seed=arg["seed"],
                                    settle_steps=arg["settle_steps"], edit=arg["edit"])
                    controller = (in_worker.controller(env, arg["seed"])
                                  if in_worker is not None else None)
                    progress = TaskProgress(env)
                    progress.update()
                    conn.send(("ok", {"obs": obs, "instruction": env.task.language,
                                      "built_seconds": built}))
                elif cmd == "step":
                    actions, n, camera = arg
                    frames, success, steps = [], False, 0
                    for k in range(n):
                        action = actions[k] if actions is not None else controller(obs)
                        obs, success = env.step(action)
                        progress.update()
                        steps += 1
                        if camera is not None:
                            frames.append(obs["images"][camera])
                        if success:
                            break
                    conn.send(("ok", {"obs": obs, "success": success, "steps": steps,
                                      "frames": frames, "progress": progress.summary()}))
                else:
                    raise ValueError(f"unknown worker command {cmd!r}")
            except Exception:  # the trial fails; the environment is rebuilt next time
                conn.send(("error", traceback.format_exc()))
                if env is not None:
                    try:
                        env.close()
                    except Exception:
                        pass
                env = controller = None
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        if env is not None:
            env.close()
        conn.close()


class _Worker:
    def __init__(self, ctx, in_worker: InWorkerPolicy | None):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, in_worker), daemon=True)
        self.proc.start()
        child.close()
        self.spec: EnvSpec | None = None

    def close(self, timeout: float = 10.0) -> None:
        try:
            self.conn.send(("close", None))
        except (OSError, EOFError, BrokenPipeError):
            pass
        self.proc.join(timeout=timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=timeout)
        self.conn.close()


# --------------------------------------------------------------------------------------------
# Scheduling


class TaskQueue:
    """Trials grouped by task; a worker keeps its task while it has trials left."""

    def __init__(self, trials: list[Trial]):
        self._groups: dict[tuple[str, int], list[Trial]] = {}
        for t in trials:
            self._groups.setdefault(t.task, []).append(t)

    def __len__(self) -> int:
        return sum(len(g) for g in self._groups.values())

    def next_for(self, task: tuple[str, int] | None) -> Trial | None:
        if task in self._groups and self._groups[task]:
            group = task
        else:
            left = [(len(g), -i, k) for i, (k, g) in enumerate(self._groups.items()) if g]
            if not left:
                return None
            group = max(left)[2]
        return self._groups[group].pop(0)


# --------------------------------------------------------------------------------------------
# The loop


@dataclass
class _Slot:
    trial: Trial
    t0: float
    pending: str                  # "start" | "step" | "" (waiting for the policy)
    deadline: float = 0.0         # when the pending command counts as hung
    steps: int = 0
    obs: dict[str, Any] | None = None
    instruction: str = ""
    frames: list[np.ndarray] = field(default_factory=list)
    progress: dict[str, Any] = field(default_factory=dict)


class TrialRunner:
    """Runs trials with ``workers`` simulator processes and one (batched) policy."""

    def __init__(self, policy: BatchPolicy | InWorkerPolicy, spec_for: Callable[[Trial], EnvSpec],
                 workers: int, settle_steps: int,
                 expert_video: Callable[[Trial], np.ndarray | None],
                 record_camera: str = "agentview", worker_timeout_s: float = 300.0):
        if not isinstance(policy, (BatchPolicy, InWorkerPolicy)):
            raise TypeError(f"policy {type(policy).__name__} is neither a BatchPolicy "
                            "(reset/act) nor an InWorkerPolicy (controller/chunk_size)")
        self.policy = policy
        self.in_worker = policy if isinstance(policy, InWorkerPolicy) else None
        self.spec_for = spec_for
        self.workers = workers
        self.settle_steps = settle_steps
        self.expert_video = expert_video
        self.record_camera = record_camera
        self.worker_timeout_s = worker_timeout_s

    def run(self, trials: list[Trial], on_result: Callable[[TrialResult], None]) -> RunStats:
        """Run every trial; ``on_result`` is called as each one finishes (in finishing order)."""
        stats = RunStats()
        if not trials:
            return stats
        t_start = time.perf_counter()
        ctx = mp.get_context("spawn")  # a forked EGL/MuJoCo context is unusable
        queue = TaskQueue(trials)
        n = min(self.workers, len(trials))
        workers = [_Worker(ctx, self.in_worker) for _ in range(n)]
        slots: dict[int, _Slot] = {}
        try:
            while len(queue) or slots:
                for i, w in enumerate(workers):
                    if i not in slots and len(queue):
                        self._start(i, w, queue.next_for(w.spec and (w.spec.suite,
                                                                     w.spec.task_index)), slots)
                t0 = time.perf_counter()
                stepping = any(s.pending == "step" for s in slots.values())
                self._collect(workers, slots, stats, on_result)
                if stepping:
                    stats.stepping_seconds += time.perf_counter() - t0
                ready = {i: s for i, s in slots.items() if not s.pending}
                if ready and not any(s.pending == "step" for s in slots.values()):
                    t0 = time.perf_counter()
                    self._act(workers, ready, stats)
                    stats.stepping_seconds += time.perf_counter() - t0
        finally:
            for w in workers:
                w.close()
            stats.wall_seconds = time.perf_counter() - t_start
        return stats

    # -- steps of the loop --------------------------------------------------------------------
    def _start(self, i: int, w: _Worker, trial: Trial, slots: dict[int, _Slot]) -> None:
        spec = self.spec_for(trial)
        r = trial.robustness
        edit = SceneEdit(r, "agent", trial.seed) if r is not None and r.changes_agent else None
        w.conn.send(("start", {"spec": spec, "init_state_index": (
            None if trial.resamples_layout else trial.init_state_index), "seed": trial.seed,
            "settle_steps": self.settle_steps, "edit": edit}))
        w.spec = spec
        now = time.perf_counter()
        slots[i] = _Slot(trial, now, "start", deadline=now + self.worker_timeout_s)

    def _collect(self, workers: list[_Worker], slots: dict[int, _Slot], stats: RunStats,
                 on_result: Callable[[TrialResult], None]) -> None:
        """Wait for answers: all outstanding steps (a batch), or at least one start."""
        first = True
        while True:
            waiting = {workers[i].conn: i for i, s in slots.items() if s.pending}
            steps_left = any(s.pending == "step" for s in slots.values())
            if not waiting or (not first and not steps_left):
                return
            block = first or steps_left
            deadline = min(slots[i].deadline for i in waiting.values())
            conns = wait_connections(list(waiting), timeout=max(deadline - time.perf_counter(), 0)
                                     if block else 0)
            first = False
            for conn in conns:
                i = waiting[conn]
                self._answer(i, workers, slots, stats, on_result)
            now = time.perf_counter()
            for conn, i in waiting.items():
                if i in slots and slots[i].pending and conn not in conns \
                        and now >= slots[i].deadline and not conn.poll(0):
                    self._replace_worker(i, workers)
                    self._finish(i, slots, "error", on_result,
                                 f"simulator hung: no answer to '{slots[i].pending}' within "
                                 f"{self.worker_timeout_s:g} s (worker killed)")

    def _answer(self, i: int, workers: list[_Worker], slots: dict[int, _Slot], stats: RunStats,
                on_result: Callable[[TrialResult], None]) -> None:
        slot, w = slots[i], workers[i]
        try:
            status, value = w.conn.recv()
        except (EOFError, OSError):
            w.proc.join(timeout=5.0)  # reap it, so its exit code is known
            code = w.proc.exitcode
            self._replace_worker(i, workers)
            self._finish(i, slots, "error", on_result,
                         f"worker process died (exit code {code}) during {slot.pending}")
            return
        if status == "error":
            w.spec = None  # the worker dropped its environment
            log.error("trial %s: simulator error in worker %d:\n%s", slot.trial.key, i,
                      value.rstrip())
            last = value.strip().splitlines()[-1] if value.strip() else "unknown error"
            self._finish(i, slots, "error", on_result, f"simulator error: {last}")
            return
        if slot.pending == "start":
            stats.env_builds += value["built_seconds"] > 0
            slot.instruction = value["instruction"]
            slot.obs = value["obs"]
            if slot.trial.record_video:
                slot.frames.append(slot.obs["images"][self.record_camera])
            if self.in_worker is None:
                self._reset_policy(i, slot, stats)
            slot.pending = ""
            return
        slot.steps += value["steps"]
        stats.env_steps += value["steps"]
        slot.obs = value["obs"]
        slot.frames.extend(value["frames"])
        slot.progress = value["progress"]
        slot.pending = ""
        if value["success"]:
            self._finish(i, slots, "success", on_result)
        elif slot.steps >= slot.trial.max_steps:
            self._finish(i, slots, "failure", on_result,
                         f"no success within {slot.trial.max_steps} steps")

    def _replace_worker(self, i: int, workers: list[_Worker]) -> None:
        """Kill worker ``i`` (dead or hung) and start a fresh one in its place."""
        workers[i].close(timeout=1.0)
        workers[i] = _Worker(mp.get_context("spawn"), self.in_worker)

    def _reset_policy(self, i: int, slot: _Slot, stats: RunStats) -> None:
        t0 = time.perf_counter()
        video, instruction = policy_inputs(slot.trial.condition, self.expert_video(slot.trial),
                                           slot.instruction, slot.trial.robustness)
        seed_episode = getattr(self.policy, "seed_episode", None)
        if seed_episode is not None:  # optional: per-trial seeds, whatever the scheduling
            seed_episode(i, slot.trial.seed)
        self.policy.reset(i, video, instruction)
        stats.policy_seconds += time.perf_counter() - t0

    def _act(self, workers: list[_Worker], ready: dict[int, _Slot], stats: RunStats) -> None:
        camera = {i: (self.record_camera if s.trial.record_video else None)
                  for i, s in ready.items()}
        if self.in_worker is not None:
            for i, s in ready.items():
                n = min(self.in_worker.chunk_size, s.trial.max_steps - s.steps)
                workers[i].conn.send(("step", (None, n, camera[i])))
                s.pending, s.deadline = "step", time.perf_counter() + self.worker_timeout_s
            return
        t0 = time.perf_counter()
        chunks = self.policy.act({i: s.obs for i, s in ready.items()})
        stats.policy_seconds += time.perf_counter() - t0
        stats.policy_calls += 1
        stats.batched_slots += len(ready)
        missing = sorted(set(ready) - set(chunks))
        if missing:
            raise RuntimeError(f"policy {type(self.policy).__name__}.act returned no chunk for "
                               f"slot(s) {missing}")
        for i, s in ready.items():
            chunk = process_action_chunk(chunks[i], i)[: s.trial.max_steps - s.steps]
            workers[i].conn.send(("step", (chunk, len(chunk), camera[i])))
            s.pending, s.deadline = "step", time.perf_counter() + self.worker_timeout_s

    def _finish(self, i: int, slots: dict[int, _Slot], status: str,
                on_result: Callable[[TrialResult], None], reason: str = "") -> None:
        s = slots.pop(i)
        state = [] if s.obs is None else [round(float(v), 5) for v in s.obs["state"]]
        frames = np.stack(s.frames) if s.trial.record_video and s.frames else None
        on_result(TrialResult(s.trial, status, s.steps, time.perf_counter() - s.t0, reason,
                              s.instruction, state, frames, s.progress))
