"""Stage ``eval_libero``: a policy on LIBERO, seen / unseen tasks, conditions, expert embodiment.

Plans the trials (``protocol``), runs the missing ones with the batched runner,
appends one record per finished trial, and writes the summary metrics, the
Markdown table in the paper's layout, a bar plot and rollout videos.
"""

from __future__ import annotations

import hashlib
import shutil
from collections import OrderedDict
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from vivla.atomic import atomic_directory, write_bytes_atomic, write_text_atomic
from vivla.cluster import ray_session
from vivla.config import EvalPolicyParams, Params, SimParams, params_hash, sources_hash
from vivla.data import schema
from vivla.data.pairs import EPISODES_FILE
from vivla.data.split import TaskSplit
from vivla.data.store import EpisodeStore, StoreError
from vivla.eval import report
from vivla.eval.policies import make_policy, policy_fingerprint
from vivla.eval.policy_service import RemotePolicy, serve_policy
from vivla.eval.protocol import Expert, Trial, load_expert_table, max_steps_for, plan_trials
from vivla.eval.records import TrialRecord, TrialRecords, condition_params, records_folder
from vivla.eval.robustness import RenderedExperts, Simulators, condition_sheet, first_frames
from vivla.eval.runner import TrialResult, TrialRunner
from vivla.sim.env import SUITE_MAX_STEPS, EnvSpec

PolicyFactory = Callable[[EvalPolicyParams, Path, int], Any]


class EvalError(RuntimeError):
    """The evaluation cannot run as configured."""


class ExpertVideos:
    """Expert videos read from their stores (a few kept decoded: trials of a task reuse them),
    or re-rendered under a robustness condition's scene changes (``rendered``)."""

    def __init__(self, root: Path, camera: str, keep: int = 8,
                 rendered: RenderedExperts | None = None):
        self.root = root
        self.key = schema.CAMERA_FEATURES[camera]
        self._stores: dict[str, EpisodeStore] = {}
        self._videos: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()
        self._keep = keep
        self.rendered = rendered

    def __call__(self, trial: Trial) -> np.ndarray | None:
        if trial.expert is None:
            return None
        if self.rendered is not None and self.rendered.needed(trial):
            return self.rendered.video(trial)
        return self.stored(trial.expert)

    def stored(self, e: Expert) -> np.ndarray:
        """The expert episode's video as its store holds it."""
        k = (e.store, e.episode_index)
        if k not in self._videos:
            store = self._stores.get(e.store)
            if store is None:
                store = self._stores[e.store] = EpisodeStore(self.root / e.store)
            if self.key not in store.features:
                raise StoreError(f"{store.root}: no feature '{self.key}' for the expert video "
                                 f"(eval.expert_camera); features: {', '.join(store.features)}")
            self._videos[k] = store.read_frames(e.episode_index, self.key)
            while len(self._videos) > self._keep:
                self._videos.popitem(last=False)
        self._videos.move_to_end(k)
        return self._videos[k]


def trial_code_fingerprint() -> str:
    """Hash of the code that decides a trial's outcome (simulator, eval protocol, and how
    the ViVLA policy turns a model's output into executed actions)."""
    import vivla.sim

    here = Path(__file__).parent
    src = here.parent
    files = sorted(Path(vivla.sim.__file__).parent.rglob("*.py")) + [
        here / "protocol.py", here / "runner.py", here / "policies.py", here / "robustness.py",
        src / "policy" / "inference.py", src / "models" / "vivla" / "decoding.py"]
    return sources_hash(files)


# How trials are run, or which of them are planned: a trial's outcome depends on neither
# (its seed and expert video are functions of its key), so a run over a subset of tasks
# or trials resumes into a larger one. A robustness condition's definition is kept in each
# of its records (``condition_params``) and decides their reuse one by one.
NOT_FINGERPRINTED = ("workers", "worker_timeout_s", "report_dir", "suites", "tasks",
                     "trials_per_task", "conditions", "seen_conditions", "robustness")


def eval_fingerprint(params: Params, root: Path, experts_file: Path) -> str:
    """What decides each trial's outcome; records under another fingerprint are not reused."""
    ev = params.eval.model_dump(mode="json")
    for k in NOT_FINGERPRINTED:
        ev.pop(k)
    return params_hash({"eval": ev, "sim": eval_sim(params).model_dump(mode="json"),
                        "split": params.split.model_dump(mode="json"),
                        "policy": policy_fingerprint(params.eval.policy, root),
                        "experts": hashlib.sha256(experts_file.read_bytes()).hexdigest()[:16],
                        "code": trial_code_fingerprint()})


def eval_sim(params: Params) -> SimParams:
    """The simulator settings of the evaluation: sim, with eval's cameras and hard reset."""
    ev = params.eval
    return params.sim.model_copy(update={"hard_reset": ev.hard_reset,
                                         "cameras": ev.cameras or params.sim.cameras})


def require_measurement(summary: dict[str, Any], records_dir: Path) -> None:
    """Fail when every trial that ran errored: such a table would measure nothing."""
    if summary["trials_run"] and summary["errors"] == summary["trials_run"]:
        reasons = sorted({f["reason"] for f in summary["failures"] if f["status"] == "error"})
        raise EvalError(f"eval: every one of {summary['trials_run']} trials failed with an error, "
                        f"so the table measures nothing (records in {records_dir}; delete them "
                        f"to rerun): {'; '.join(reasons[:5])}")


def condition_picture(trials: list[Trial], agent_spec: Callable[[Trial], EnvSpec],
                      camera: str, settle_steps: int, videos: ExpertVideos,
                      rendered: RenderedExperts, out: Path) -> Path:
    """``out``: the first frames of each condition's first trial (expert video and agent,
    default and changed), made once per set of conditions and kept beside the records."""
    firsts: dict[str, Trial] = {}
    for t in trials:
        firsts.setdefault(t.condition, t)
    key = params_hash({c: [t.key, condition_params(t)] for c, t in firsts.items()})
    cached = rendered.folder / f"conditions-{key}.png"
    if not cached.exists():
        with Simulators() as simulators:
            rows = {c: first_frames(t, agent_spec(t), camera, settle_steps,
                                    None if t.expert is None else videos.stored(t.expert)[0],
                                    rendered, simulators)
                    for c, t in firsts.items()}
        condition_sheet(rows, cached)
    return write_bytes_atomic(out, cached.read_bytes())


def run_eval_libero(params: Params, root: Path, tracker=None,
                    policy_factory: PolicyFactory | None = None) -> dict[str, Any]:
    """The ``eval_libero`` stage: returns its metrics (written by the caller)."""
    ev = params.eval
    root = Path(root)
    experts_file = root / ev.pairs / EPISODES_FILE
    plan = plan_trials(ev, params.split, load_expert_table(experts_file))
    if not plan.trials:
        raise EvalError("eval: no trials planned (check eval.suites / eval.tasks)")
    records = TrialRecords(records_folder(root / ev.output),
                           eval_fingerprint(params, root, experts_file),
                           derived=("videos", "experts"))  # experts: re-rendered videos
    work_videos = records.root / "videos"  # beside the records; copied to report_dir at the end
    planned = {t.key: t for t in plan.trials}
    # A record whose rollout video went missing (e.g. its folder was cleaned) is run again,
    # and so is one of a robustness condition whose definition changed since.
    done = {k: r for k, r in records.load().items()
            if k in planned and (not r.video or (work_videos / Path(r.video).name).exists())
            and r.condition_params == condition_params(planned[k])}
    for t in plan.skipped:
        if t.key not in done:
            done[t.key] = TrialRecord.of(t, "skipped", reason=t.skip_reason)
            records.add(done[t.key])
    todo = [t for t in plan.runnable if t.key not in done]
    resumed = len(plan.runnable) - len(todo)

    report_dir = root / ev.report_dir
    sim = eval_sim(params)
    camera = "agentview" if "agentview" in sim.cameras else sim.cameras[0]
    rendered = RenderedExperts(root, records.root / "experts", params.sim, ev.expert_camera,
                               ev.seed)
    for key, reason in rendered.prepare(todo).items():
        done[key] = TrialRecord.of(planned[key], "skipped", reason=reason)
        records.add(done[key])
    todo = [t for t in todo if t.key not in done]

    def agent_spec(t: Trial) -> EnvSpec:
        return EnvSpec.from_params(sim, t.suite, t.task_index, ev.robot)

    videos = ExpertVideos(root, ev.expert_camera, rendered=rendered)
    # Before the trials: a condition the scene cannot take fails here, not in every trial.
    conditions = condition_picture([t for t in plan.runnable if t.key not in done or done[
        t.key].ran], agent_spec, camera, params.sim.settle_steps, videos, rendered,
        report_dir / "conditions.png")
    bar = tqdm(total=len(plan.runnable), initial=len(plan.runnable) - len(todo),
               desc="eval_libero (trials)", unit="trial")

    def on_result(r: TrialResult) -> None:
        video = ""
        if r.frames is not None:  # written before the record: the record is the commit point
            report.write_mp4(work_videos / f"{r.trial.key}.mp4",
                             report.side_by_side(videos(r.trial), r.frames),
                             fps=params.sim.control_freq)
            video = str((report_dir / "videos" / f"{r.trial.key}.mp4").relative_to(root))
        rec = TrialRecord.of_result(r, video)
        records.add(rec)
        done[rec.key] = rec
        bar.set_postfix_str(f"{rec.key}: {rec.status}")
        bar.update()
        if tracker is not None:
            ran = [d for d in done.values() if d.ran]
            tracker.log_metrics({"trials_done": len(ran), "success_rate_so_far":
                                 sum(d.success for d in ran) / max(len(ran), 1)}, step=len(ran))

    stats = service = None
    cluster = params.cluster
    if todo:
        with ray_session(cluster) if cluster.backend == "ray" else nullcontext():
            # a model is served from one actor; the random and scripted checks need none
            if cluster.backend == "ray" and policy_factory is None and ev.policy.kind == "vivla":
                policy = serve_policy(ev.policy, root, ev.seed, cluster.policy_gpus,
                                      cluster.policy_threads)
            else:
                policy = (policy_factory or make_policy)(ev.policy, root, ev.seed)
            missing = [c for c in getattr(policy, "cameras", ()) if c not in sim.cameras]
            if missing:
                raise EvalError(f"eval.cameras: the policy reads cameras {list(policy.cameras)} "
                                f"but the evaluation renders {list(sim.cameras)}; add {missing}")
            runner = TrialRunner(policy, agent_spec, ev.workers, params.sim.settle_steps, videos,
                                 camera, ev.worker_timeout_s, backend=cluster.backend,
                                 lost_worker_retries=cluster.lost_worker_retries)
            stats = runner.run(todo, on_result)
            service = policy.stats() if isinstance(policy, RemotePolicy) else None
    bar.close()

    records.export([t.key for t in plan.trials], root / ev.output)
    with atomic_directory(report_dir / "videos") as tmp:
        for rec in (done[t.key] for t in plan.trials):
            if rec.video:
                shutil.copy2(work_videos / Path(rec.video).name, tmp / Path(rec.video).name)
    summary = report.summarize(done[t.key] for t in plan.trials)
    label = ev.policy.kind if ev.policy.kind != "vivla" else f"ViVLA ({ev.policy.model})"
    notes = [f"policy: {label}; agent robot {ev.robot}; {ev.trials_per_task} trial(s) per task, "
             f"trial i from init_states[i]; {params.sim.settle_steps} settle steps; max steps "
             + ", ".join(f"{s} {max_steps_for(s, ev.max_steps)}" for s in ev.suites),
             "unseen tasks: " + ", ".join(f"{s} {v}" for s, v in sorted(params.split.unseen.items())),
             f"skipped (no admissible expert video): {summary['skipped']} trial(s)"]
    table = write_text_atomic(report_dir / "table.md",
                              report.markdown_table(summary, ev.suites, label, notes))
    plot = report.bar_plot(summary, ev.suites, report_dir / "success.png",
                           f"LIBERO success, {label}")
    require_measurement(summary, records.dir)
    if tracker is not None:
        tracker.log_artifact(table)
        tracker.log_artifact(plot)
        tracker.log_artifact(conditions)
        for video in sorted(r.video for r in done.values() if r.video):
            tracker.log_artifact(root / video, artifact_path="videos")
    return {
        **summary,
        "policy": ev.policy.model_dump(mode="json"),
        "protocol": {"trials_per_task": ev.trials_per_task,
                     "settle_steps": params.sim.settle_steps,
                     "max_steps": {s: max_steps_for(s, ev.max_steps) for s in ev.suites},
                     "suite_max_steps": dict(SUITE_MAX_STEPS), "robot": ev.robot,
                     "conditions": ev.conditions, "seen_conditions": ev.conditions_of("seen"),
                     "expert_embodiments": ev.expert_embodiments},
        "split": TaskSplit(params.split).record(),
        "trials_resumed": resumed,
        "trials_this_run": len(todo),
        "throughput": ({**stats.as_dict(), "backend": cluster.backend}
                       | ({"policy_service": service} if service else {}))
        if stats is not None else {},
        "table": str(table.relative_to(root)),
        "plot": str(plot.relative_to(root)),
        "conditions_picture": str(conditions.relative_to(root)),
        "videos": sorted(str(r.video) for r in done.values() if r.video),
        "wall_seconds": stats.wall_seconds if stats is not None else 0.0,
    }
