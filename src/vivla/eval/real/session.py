"""A real-robot session: every trial of every task, the control loop, records and rollouts.

Per trial: the operator prepares the scene (or skips), the policy is reset with the
task's expert video and instruction, then one action per control tick goes through
the safety layer to the robot until the step limit or the operator ends the trial;
the robot stops and goes home, and the operator judges. The trial's record (one JSON
file, atomic) is written as soon as it is known, after its rollout episode (frames,
states, actions) went into the session's episode store: the record is the commit
point, so an interrupted session reruns exactly the trials without one.

Ctrl-C (or any exception) inside a trial calls ``robot.stop()`` first; that trial
gets no record and the session ends (a person pressed Ctrl-C: the robot is not sent
home on its own). A rejected command (non-finite) or a ``RobotError`` ends only its
trial, recorded as ``error`` with the reason.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vivla.atomic import write_json_atomic
from vivla.config import params_hash
from vivla.data import schema
from vivla.data.episode import Episode
from vivla.data.store import EpisodeStore, EpisodeStoreWriter, StoreError
from vivla.eval.protocol import trial_seed
from vivla.eval.real.config import RealRobotParams, RealTaskParams
from vivla.eval.real.robot import RobotError
from vivla.eval.real.safety import Clock, RateLoop, SafeRobot, UnsafeActionError, WallClock
from vivla.eval.records import STATUSES, TrialRecords, TrialStatus

ROLLOUTS = "rollouts"   # the session's episode store, inside its output folder
SLOT = 0                # one robot: one policy slot
SESSION_FILE = "session.json"  # the policy's label, notes, task order: for `vivla robot report`


class SessionError(RuntimeError):
    """The session cannot run as configured; the message names the file / field / value."""


@dataclass(frozen=True)
class RealTrial:
    task: RealTaskParams
    trial: int
    seed: int
    max_steps: int

    @property
    def key(self) -> str:
        return f"{self.task.name}-i{self.trial:02d}"

    @property
    def init_state_index(self) -> int:
        """The sim backend's scene (LIBERO init state); -1 on hardware (the operator places)."""
        return -1 if self.task.sim is None else (self.task.sim.first_init_state + self.trial) % 50


@dataclass
class RealTrialRecord(TrialStatus):
    key: str
    task: str
    split: str
    trial: int
    instruction: str
    expert: str
    seed: int
    max_steps: int
    init_state_index: int
    status: str
    steps: int = 0
    reason: str = ""
    seconds: float = 0.0
    overruns: int = 0        # control ticks later than late_tolerance_s
    max_late_s: float = 0.0
    clipped_steps: int = 0   # commands the safety bounds clipped
    limited_steps: int = 0   # commands whose per-step change was limited
    episode: str = ""        # key of the rollout in the session's episode store

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    def outcome(self) -> dict[str, Any]:
        """Everything but wall-clock timing: what a resumed and a full session must agree on."""
        d = asdict(self)
        for k in ("seconds", "overruns", "max_late_s"):
            d.pop(k)
        return d


def expert_label(task: RealTaskParams) -> str:
    if task.video:
        return task.video
    which = task.episode if task.episode is not None else task.expert_embodiment
    return f"{task.store}#{which}/{task.camera}"


def plan_trials(cfg: RealRobotParams) -> list[RealTrial]:
    # Seeded by the task's name, not its position: reordering tasks keeps every trial's seed.
    return [RealTrial(t, i, trial_seed(cfg.seed, f"real/{t.name}", 0, i), cfg.max_steps)
            for t in cfg.tasks for i in range(cfg.trials_per_task)]


def load_video(task: RealTaskParams, root: Path) -> np.ndarray:
    """The task's expert video as uint8 (T, H, W, 3); errors name the task and field."""
    where = f"tasks[{task.name}]"
    if task.video is not None:
        path = root / task.video
        if not path.exists():
            raise SessionError(f"{where}.video: {path} does not exist")
        try:
            if path.suffix == ".npy":
                video = np.load(path, allow_pickle=False)
            else:
                import imageio.v3 as iio

                video = iio.imread(path, plugin="pyav")
        except Exception as err:  # decoders raise many types
            raise SessionError(f"{where}.video: cannot read {path} ({type(err).__name__}: "
                               f"{err})") from None
        source = str(path)
    else:
        try:
            store = EpisodeStore(root / task.store)
            episode = task.episode
            if episode is None:
                found = [i for i, ep in enumerate(store.episodes)   # never a pushed episode
                         if ep["tasks"][0] == task.instruction
                         and ep["vivla/embodiment"] == task.expert_embodiment
                         and not ep["vivla/perturbed_steps"]]
                if not found:
                    raise SessionError(f"{where}.expert_embodiment: {store.root} has no "
                                       f"{task.expert_embodiment} episode of {task.instruction!r}")
                episode = found[0]
            if episode >= len(store):
                raise SessionError(f"{where}.episode: {episode} out of range; {store.root} "
                                   f"holds {len(store)} episodes")
            video = store.read_frames(episode, schema.CAMERA_FEATURES[task.camera])
        except (StoreError, KeyError) as err:
            raise SessionError(f"{where}.store: {err}") from None
        source = f"{task.store} episode {episode}"
    if video.ndim != 4 or video.shape[-1] != 3 or video.dtype != np.uint8 or not len(video):
        raise SessionError(f"{where}: the video from {source} must be uint8 (T, H, W, 3) with "
                           f"T >= 1, got {video.dtype} {video.shape}")
    return video


def session_fingerprint(cfg: RealRobotParams, root: Path, policy_id: str) -> str:
    """What the records depend on: the session (less trial count and where things go), the
    policy, the expert video files."""
    data = cfg.model_dump(mode="json")
    for k in ("trials_per_task", "output", "tracking"):  # more trials extend a session
        data.pop(k)
    files = {}
    for t in cfg.tasks:
        if t.video is not None and (root / t.video).is_file():
            files[t.name] = hashlib.sha256((root / t.video).read_bytes()).hexdigest()[:16]
    return params_hash({"session": data, "policy": policy_id, "videos": files})


def frame_key(camera: str) -> str:
    return schema.CAMERA_FEATURES.get(camera, f"observation.images.{camera}")


def open_rollouts(root: Path, fps: float) -> EpisodeStoreWriter:
    """The writer of the session's rollouts; a finished store's episodes are carried over,
    so extending a completed session keeps them."""
    writer = EpisodeStoreWriter(root, fps=fps)
    if (root / schema.INFO_PATH).exists():
        store = EpisodeStore(root)
        for i, ep in enumerate(store.episodes):
            if not writer.has(ep["vivla/key"]):
                writer.add(store.load_episode(i), ep["vivla/key"])
    return writer


class Session:
    """Runs the missing trials of a session; ``run()`` returns every planned trial's record."""

    def __init__(self, cfg: RealRobotParams, root: str | Path, policy, robot, operator,
                 clock: Clock | None = None, tracker=None, policy_id: str = "",
                 meta: dict[str, Any] | None = None):
        self.cfg = cfg
        self.root = Path(root)
        self.out = self.root / cfg.output
        self.policy = policy
        self.robot = SafeRobot.from_params(robot, cfg.safety)
        self.operator = operator
        self.clock = clock or WallClock()
        self.tracker = tracker
        self.policy_id = policy_id
        self.meta = meta
        self.trials = plan_trials(cfg)

    def _records(self) -> TrialRecords:
        fp = session_fingerprint(self.cfg, self.root, self.policy_id)
        stamp = self.out / "fingerprint"
        if stamp.exists() and stamp.read_text().strip() != fp:
            # Real trials cost a person's time: never discard them, ask for a new folder.
            raise SessionError(f"output: {self.out} holds trials of another session (other "
                               "tasks, limits, backend or policy); set `output` to a new folder "
                               "or restore the session file they were made with")
        return TrialRecords(self.out, fp, RealTrialRecord)

    def run(self) -> dict[str, RealTrialRecord]:
        videos = {t.name: load_video(t, self.root) for t in self.cfg.tasks}  # before moving
        records = self._records()
        if self.meta is not None:  # only once the folder is known to be this session's
            write_json_atomic(self.out / SESSION_FILE, self.meta)
        planned = {t.key for t in self.trials}
        done = {k: r for k, r in records.load().items() if k in planned}
        todo = [t for t in self.trials if t.key not in done]
        store = self.out / ROLLOUTS
        partial = store.parent / f"{store.name}.partial"
        writer = open_rollouts(store, self.cfg.control_hz) if todo or partial.exists() else None
        if todo:
            self.robot.connect()
            try:
                for t in todo:
                    rec = self.run_trial(t, videos[t.task.name], writer)
                    records.add(rec)
                    done[rec.key] = rec
                    self._progress(done)
            finally:
                self.robot.stop()
                self.robot.close()
        if writer is not None and writer.keys():
            writer.finalize()  # every planned trial has its record now
        return {t.key: done[t.key] for t in self.trials}

    def _progress(self, done: dict[str, RealTrialRecord]) -> None:
        if self.tracker is None:
            return
        ran = [d for d in done.values() if d.ran]
        self.tracker.log_metrics({"trials_done": len(ran), "success_rate_so_far":
                                  sum(d.success for d in ran) / max(len(ran), 1)}, step=len(ran))

    def _record(self, t: RealTrial, status: str, **kw) -> RealTrialRecord:
        return RealTrialRecord(t.key, t.task.name, t.task.split, t.trial, t.task.instruction,
                               expert_label(t.task), t.seed, t.max_steps, t.init_state_index,
                               status, **kw)

    def run_trial(self, t: RealTrial, video: np.ndarray,
                  writer: EpisodeStoreWriter | None) -> RealTrialRecord:
        if not self.operator.prepare(t):
            return self._record(t, "skipped", reason="operator skipped the trial")
        robot, loop = self.robot, RateLoop(self.cfg.control_hz, self.clock,
                                           self.cfg.late_tolerance_s)
        robot.start_trial()
        seed_episode = getattr(self.policy, "seed_episode", None)
        if seed_episode is not None:  # a stochastic policy draws from the trial's own seed
            seed_episode(SLOT, t.seed)
        self.policy.reset(SLOT, video, t.task.instruction)
        obs_log: list[dict[str, Any]] = []
        actions: list[np.ndarray] = []
        status, reason, ended = "", "", f"step limit {t.max_steps}"
        queue: list[np.ndarray] = []
        t0 = self.clock.now()
        loop.start()
        try:
            while len(actions) < t.max_steps:
                obs = robot.observe()
                if not queue:
                    queue = list(_chunk(self.policy.act({SLOT: obs}), self.policy))
                executed = robot.apply(queue.pop(0))
                obs_log.append(obs)
                actions.append(executed)
                if self.operator.end_requested(t, len(actions)):
                    ended = f"ended by the operator at step {len(actions)}"
                    break
                loop.wait()
        except UnsafeActionError as err:  # the safety layer stopped the robot already
            status, reason = "error", f"safety: {err}"
        except RobotError as err:
            robot.stop()
            status, reason = "error", f"robot: {err}"
        except BaseException:
            robot.stop()  # Ctrl-C or a bug: brake before anything else happens
            raise
        seconds = self.clock.now() - t0
        robot.stop()
        if not reason.startswith("robot:"):  # after a driver fault the operator recovers the arm
            robot.home()
        if not status:
            verdict = self.operator.judge(t)
            status = {True: "success", False: "failure", None: "skipped"}[verdict]
            reason = {"success": "", "failure": f"judged a failure ({ended})",
                      "skipped": f"operator gave no verdict ({ended})"}[status]
        episode = ""
        if writer is not None and actions:
            episode = t.key
            writer.add(self._episode(t, obs_log, actions, status), episode)
        s = loop.stats
        return self._record(t, status, steps=len(actions), reason=reason, seconds=seconds,
                            overruns=s.overruns, max_late_s=round(s.max_late_s, 6),
                            clipped_steps=robot.clipped_steps, limited_steps=robot.limited_steps,
                            episode=episode)

    def _episode(self, t: RealTrial, obs_log: list[dict[str, Any]], actions: list[np.ndarray],
                 status: str) -> Episode:
        cams = list(obs_log[0]["images"])
        sim = t.task.sim
        return Episode(
            task=t.task.instruction,
            frames={frame_key(c): np.stack([o["images"][c] for o in obs_log]) for c in cams},
            state=np.stack([np.asarray(o["state"], np.float32) for o in obs_log]),
            action=np.stack(actions).astype(np.float32),
            embodiment=self.cfg.embodiment, role="agent", suite=sim.suite if sim else "",
            suite_task_index=sim.task_index if sim else -1, split=t.task.split,
            success=status == "success", init_state_index=t.init_state_index,
            source=f"real_robot/{self.cfg.backend}", seed=t.seed)


class PolicyOutputError(RuntimeError):
    """The policy returned no (n, 7) chunk: a bug in the policy, so the session stops."""


def _chunk(chunks: dict[int, Any], policy) -> np.ndarray:
    if SLOT not in chunks:
        raise PolicyOutputError(f"policy {type(policy).__name__}.act returned no chunk for slot "
                                f"{SLOT}")
    arr = np.asarray(chunks[SLOT], dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 7 or not len(arr):
        raise PolicyOutputError(f"policy {type(policy).__name__}: chunk must have shape (n, 7), "
                                f"n >= 1; got {arr.shape}")
    return arr  # values are the safety layer's business (it rejects non-finite ones)


def load_records(out: str | Path) -> dict[str, RealTrialRecord]:
    """The records of a session folder (for ``vivla robot report``), without a fingerprint."""
    folder = Path(out) / "trials"
    if not folder.is_dir():
        raise SessionError(f"{out}: no trials/ folder (not a real-robot session folder)")
    out_recs = {}
    for f in sorted(folder.glob("*.json")):
        try:
            out_recs[f.stem] = RealTrialRecord(**json.loads(f.read_text()))
        except (json.JSONDecodeError, TypeError, ValueError) as err:
            raise SessionError(f"{f}: not a real-robot trial record ({err})") from None
    return out_recs
