"""Batched rollouts: one simulator per worker, one policy call per control step.

A worker is a process of this machine or, with ``cluster.backend: ray``, a Ray actor
anywhere on a cluster; the loop below is the same for both. Each worker keeps one
``LiberoEnv`` and runs the trials it is given,
rebuilding the environment only when the task changes (3-8 s). Trials are handed
out with task affinity: a worker stays on its task while that task has trials
left, then joins the task with the most trials left.

The parent loop: every slot (worker) whose trial is running reports an
observation; the policy gets all of them in ONE ``act`` call; each chunk goes
back to its worker, which executes it open loop (stopping at success or at the
step limit) while the other workers do the same, in parallel. A worker that is
building an environment does not hold up the others: its trial joins the batch
when it is ready.

A simulator error (or a worker that has not answered within ``worker_timeout_s``:
it is killed) fails that trial with its reason, and the worker's whole traceback
goes to the log; the worker's environment is rebuilt for the next trial. A worker
that died (a lost node, a segfault) is replaced and its trial reruns from its
reset, ``lost_worker_retries`` times; it reaches ``on_result`` once. An error in the policy
itself (a bad chunk, an exception) stops the run: it is a bug, not a trial
outcome, and the records written so far let the rerun resume.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import pickle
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
# Workers: one simulator each, as a process here or as a Ray actor


class Simulator:
    """One environment and the trial running in it: the commands a worker serves.

    ``handle`` never raises: a simulator error comes back as ``("error", traceback)`` and
    the environment is rebuilt at the next start."""

    def __init__(self, in_worker: InWorkerPolicy | None):
        self.in_worker = in_worker
        self.env = self.controller = self.obs = self.progress = None

    def handle(self, cmd: str, arg: Any) -> tuple[str, Any]:
        try:
            if cmd == "start":
                return "ok", self._start(arg)
            if cmd == "step":
                return "ok", self._step(*arg)
            raise ValueError(f"unknown worker command {cmd!r}")
        except Exception:
            self.close()
            return "error", traceback.format_exc()

    def _start(self, arg: dict[str, Any]) -> dict[str, Any]:
        from vivla.sim.env import LiberoEnv
        from vivla.sim.progress import TaskProgress

        built = 0.0
        if self.env is None or self.env.spec != arg["spec"]:
            self.close()
            self.env = LiberoEnv(arg["spec"])
            built = self.env.make_seconds
        self.obs = self.env.reset(init_state_index=arg["init_state_index"], seed=arg["seed"],
                                  settle_steps=arg["settle_steps"], edit=arg["edit"])
        self.controller = (self.in_worker.controller(self.env, arg["seed"])
                           if self.in_worker is not None else None)
        self.progress = TaskProgress(self.env)
        self.progress.update()
        return {"obs": self.obs, "instruction": self.env.task.language, "built_seconds": built}

    def _step(self, actions: np.ndarray | None, n: int, camera: str | None) -> dict[str, Any]:
        frames, success, steps = [], False, 0
        for k in range(n):
            action = actions[k] if actions is not None else self.controller(self.obs)
            self.obs, success = self.env.step(action)
            self.progress.update(action)
            steps += 1
            if camera is not None:
                frames.append(self.obs["images"][camera])
            if success:
                break
        return {"obs": self.obs, "success": success, "steps": steps, "frames": frames,
                "progress": self.progress.summary()}

    def close(self) -> None:
        env, self.env, self.controller = self.env, None, None
        if env is not None:
            try:
                env.close()
            except Exception:
                pass


def _worker_main(conn, in_worker: InWorkerPolicy | None) -> None:
    sys.stdout = sys.stderr  # LIBERO prints while building; the parent's stdout is for results
    sim = Simulator(in_worker)
    try:
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            reply = sim.handle(cmd, arg)
            try:
                conn.send(reply)
            except (pickle.PicklingError, TypeError, AttributeError):  # pickled before sent
                conn.send(("error", traceback.format_exc()))
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        sim.close()
        conn.close()


class WorkerLost(RuntimeError):
    """The worker died while it had a command (its process exited, its Ray actor died)."""


class ProcessWorker:
    """A simulator in a spawned process of this machine, spoken to through a pipe."""

    def __init__(self, in_worker: InWorkerPolicy | None):
        ctx = mp.get_context("spawn")  # a forked EGL/MuJoCo context is unusable
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, in_worker), daemon=True)
        self.proc.start()
        child.close()
        self.spec: EnvSpec | None = None

    def send(self, cmd: str, arg: Any) -> None:
        self.conn.send((cmd, arg))

    def ready(self) -> bool:
        return self.conn.poll(0)

    def recv(self) -> tuple[str, Any]:
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self.proc.join(timeout=5.0)  # reap it, so its exit code is known
            raise WorkerLost(f"worker process died (exit code {self.proc.exitcode})") from None

    @staticmethod
    def wait(workers: list[ProcessWorker], timeout: float) -> list[ProcessWorker]:
        by_conn = {w.conn: w for w in workers}
        return [by_conn[c] for c in wait_connections(list(by_conn), timeout=timeout)]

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


class RayWorker:
    """A simulator in a Ray actor (one CPU) somewhere on the cluster; the caller holds a
    ``vivla.cluster.ray_session``."""

    def __init__(self, in_worker: InWorkerPolicy | None):
        import ray

        self._ray = ray
        self.actor = ray.remote(num_cpus=1, max_restarts=0)(Simulator).remote(in_worker)
        self.ref = None
        self.spec: EnvSpec | None = None

    def send(self, cmd: str, arg: Any) -> None:
        self.ref = self.actor.handle.remote(cmd, arg)

    def ready(self) -> bool:
        return self.ref is not None and bool(self._ray.wait([self.ref], timeout=0)[0])

    def recv(self) -> tuple[str, Any]:
        from ray.exceptions import RayError, RayTaskError

        ref, self.ref = self.ref, None
        try:
            return self._ray.get(ref)
        except RayTaskError:  # not raised by Simulator.handle, which returns its errors
            raise
        except RayError as err:  # the actor died, its node was lost, its result was lost
            first = str(err).strip().splitlines()[:3]
            raise WorkerLost(f"Ray simulator actor lost ({type(err).__name__}: "
                             f"{' '.join(first)})") from None

    @staticmethod
    def wait(workers: list[RayWorker], timeout: float) -> list[RayWorker]:
        import ray

        by_ref = {w.ref: w for w in workers}
        first, rest = ray.wait(list(by_ref), num_returns=1, timeout=timeout)
        more = ray.wait(rest, num_returns=len(rest), timeout=0)[0] if first and rest else []
        return [by_ref[r] for r in first + more]

    def close(self, timeout: float = 10.0) -> None:
        self._ray.kill(self.actor)


WORKERS = {"local": ProcessWorker, "ray": RayWorker}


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

    def put_back(self, trial: Trial) -> None:
        """A trial to run again (its worker died), before the rest of its task."""
        self._groups.setdefault(trial.task, []).insert(0, trial)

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
    """Runs trials with ``workers`` simulators and one (batched) policy.

    ``backend`` "local": worker processes here; "ray": Ray actors (the caller holds a
    ``vivla.cluster.ray_session``). A trial whose worker died reruns
    ``lost_worker_retries`` times in a fresh worker, then fails as an error."""

    def __init__(self, policy: BatchPolicy | InWorkerPolicy, spec_for: Callable[[Trial], EnvSpec],
                 workers: int, settle_steps: int,
                 expert_video: Callable[[Trial], np.ndarray | None],
                 record_camera: str = "agentview", worker_timeout_s: float = 300.0,
                 backend: str = "local", lost_worker_retries: int = 1):
        if backend not in WORKERS:
            raise ValueError(f"backend {backend!r}: expected one of {sorted(WORKERS)}")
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
        self.worker_type = WORKERS[backend]
        self.lost_worker_retries = lost_worker_retries
        self._losses: dict[str, int] = {}

    def run(self, trials: list[Trial], on_result: Callable[[TrialResult], None]) -> RunStats:
        """Run every trial; ``on_result`` is called as each one finishes (in finishing order)."""
        stats = RunStats()
        if not trials:
            return stats
        t_start = time.perf_counter()
        self._queue = queue = TaskQueue(trials)
        self._losses = {}
        n = min(self.workers, len(trials))
        workers = [self.worker_type(self.in_worker) for _ in range(n)]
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
    def _start(self, i: int, w: ProcessWorker | RayWorker, trial: Trial,
               slots: dict[int, _Slot]) -> None:
        spec = self.spec_for(trial)
        r = trial.robustness
        edit = SceneEdit(r, "agent", trial.seed) if r is not None and r.changes_agent else None
        w.send("start", {"spec": spec, "init_state_index": (
            None if trial.resamples_layout else trial.init_state_index), "seed": trial.seed,
            "settle_steps": self.settle_steps, "edit": edit})
        w.spec = spec
        now = time.perf_counter()
        slots[i] = _Slot(trial, now, "start", deadline=now + self.worker_timeout_s)

    def _collect(self, workers: list, slots: dict[int, _Slot], stats: RunStats,
                 on_result: Callable[[TrialResult], None]) -> None:
        """Wait for answers: all outstanding steps (a batch), or at least one start."""
        first = True
        while True:
            waiting = {id(workers[i]): i for i, s in slots.items() if s.pending}
            steps_left = any(s.pending == "step" for s in slots.values())
            if not waiting or (not first and not steps_left):
                return
            block = first or steps_left
            deadline = min(slots[i].deadline for i in waiting.values())
            answered = self.worker_type.wait(
                [workers[i] for i in waiting.values()],
                timeout=max(deadline - time.perf_counter(), 0) if block else 0)
            first = False
            for w in answered:
                self._answer(waiting[id(w)], workers, slots, stats, on_result)
            now = time.perf_counter()
            answered_ids = {id(w) for w in answered}
            for key, i in waiting.items():
                if i in slots and slots[i].pending and key not in answered_ids \
                        and now >= slots[i].deadline and not workers[i].ready():
                    self._replace_worker(i, workers)
                    self._finish(i, slots, "error", on_result,
                                 f"simulator hung: no answer to '{slots[i].pending}' within "
                                 f"{self.worker_timeout_s:g} s (worker killed)")

    def _answer(self, i: int, workers: list, slots: dict[int, _Slot], stats: RunStats,
                on_result: Callable[[TrialResult], None]) -> None:
        slot, w = slots[i], workers[i]
        try:
            status, value = w.recv()
        except WorkerLost as lost:
            self._replace_worker(i, workers)
            key = slot.trial.key
            self._losses[key] = self._losses.get(key, 0) + 1
            if self._losses[key] <= self.lost_worker_retries:
                log.warning("trial %s: %s during %s; rerunning it in a fresh worker", key,
                            lost, slot.pending)
                del slots[i]
                self._queue.put_back(slot.trial)
                return
            attempts = self._losses[key]
            self._finish(i, slots, "error", on_result, f"{lost} during {slot.pending}"
                         + (f" ({attempts} attempts)" if attempts > 1 else ""))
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

    def _replace_worker(self, i: int, workers: list) -> None:
        """Kill worker ``i`` (dead or hung) and start a fresh one in its place."""
        workers[i].close(timeout=1.0)
        workers[i] = self.worker_type(self.in_worker)

    def _reset_policy(self, i: int, slot: _Slot, stats: RunStats) -> None:
        t0 = time.perf_counter()
        video, instruction = policy_inputs(slot.trial.condition, self.expert_video(slot.trial),
                                           slot.instruction, slot.trial.robustness)
        seed_episode = getattr(self.policy, "seed_episode", None)
        if seed_episode is not None:  # optional: per-trial seeds, whatever the scheduling
            seed_episode(i, slot.trial.seed)
        self.policy.reset(i, video, instruction)
        stats.policy_seconds += time.perf_counter() - t0

    def _act(self, workers: list, ready: dict[int, _Slot], stats: RunStats) -> None:
        camera = {i: (self.record_camera if s.trial.record_video else None)
                  for i, s in ready.items()}
        if self.in_worker is not None:
            for i, s in ready.items():
                n = min(self.in_worker.chunk_size, s.trial.max_steps - s.steps)
                workers[i].send("step", (None, n, camera[i]))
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
            workers[i].send("step", (chunk, len(chunk), camera[i]))
            s.pending, s.deadline = "step", time.perf_counter() + self.worker_timeout_s

    def _finish(self, i: int, slots: dict[int, _Slot], status: str,
                on_result: Callable[[TrialResult], None], reason: str = "") -> None:
        s = slots.pop(i)
        state = [] if s.obs is None else [round(float(v), 5) for v in s.obs["state"]]
        frames = np.stack(s.frames) if s.trial.record_video and s.frames else None
        on_result(TrialResult(s.trial, status, s.steps, time.perf_counter() - s.t0, reason,
                              s.instruction, state, frames, s.progress))
