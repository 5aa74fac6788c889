"""Stages ``human_demos`` (synthetic human demonstrations) and ``human2robot`` (human
demonstrations to robot episodes).

``human2robot`` reads every demonstration folder of ``human2robot.demos`` (all are validated
before anything runs: a bad one stops the stage naming its file and field), converts each
for every robot of ``human2robot.robots`` (``convert``), and writes two episode stores under
``human2robot.output``: ``human/`` with the human videos (role ``expert``, embodiment
``human``, the hand's gripper track as the state, no actions) and ``robot/`` with the
successful executions (role ``agent``) and their renders under every augmentation. The
``pairs`` stage pairs them when ``pairs.stores`` lists them. Each (demonstration, robot)
leaves a record, so a rerun after an interruption goes on where it stopped.
"""

from __future__ import annotations

import json
import shutil
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from vivla.atomic import atomic_directory, write_bytes_atomic, write_json_atomic, write_text_atomic
from vivla.config import Human2RobotParams, Params, SyntheticHumanParams, params_hash, sources_hash
from vivla.data import schema
from vivla.data.episode import Episode
from vivla.data.store import EpisodeStoreWriter
from vivla.human2robot.demo_format import META_FILE, DemoFormatError, HumanDemo, read_human_demo
from vivla.human2robot.gripper_pose import gripper_from_hand, rotation_vectors, transform_track
from vivla.sim.env import EnvSpec

HUMAN_STORE, ROBOT_STORE = "human", "robot"
CONTACT_FRAMES_OK = 3   # contact start / end within this many frames of the truth


class Human2RobotError(RuntimeError):
    """The stage has nothing to convert, or no conversion succeeded (names why)."""


def code_fingerprint() -> str:
    """The sources that decide what a demonstration or a conversion looks like."""
    import vivla.human2robot
    import vivla.sim

    files = [*Path(vivla.human2robot.__file__).parent.rglob("*.py"),
             *Path(vivla.sim.__file__).parent.rglob("*.py")]
    return sources_hash(sorted(files))


# --------------------------------------------------------------------------------------------
# human_demos: synthetic human demonstrations
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SyntheticJob:
    spec: EnvSpec
    params: SyntheticHumanParams
    settle_steps: int
    partial: str


def demo_name(suite: str, task: int, init: int) -> str:
    return f"{suite}-t{task:02d}-i{init:02d}"


def record_synthetic(job: SyntheticJob) -> list[dict[str, Any]]:
    """Worker entry point: one task's synthetic demonstrations, one per init state."""
    from vivla.human2robot.demo_format import write_human_demo
    from vivla.human2robot.synthetic import record_human_demo
    from vivla.sim.workers import cached_env

    partial, p = Path(job.partial), job.params
    records = []
    for init in p.init_states:
        name = demo_name(job.spec.suite, job.spec.task_index, init)
        rec_path = partial / "records" / f"{name}.json"
        if rec_path.exists():   # resumed
            records.append(json.loads(rec_path.read_text()))
            continue
        env = cached_env(job.spec)
        rng = np.random.default_rng([p.seed, job.spec.task_index, init])
        t0 = time.perf_counter()
        demo, ok = record_human_demo(env, init, p.seed + init, p, rng, job.settle_steps)
        if ok:
            write_human_demo(partial / "demos" / name, demo)
        rec = {"name": name, "task": job.spec.task_index, "init_state_index": init,
               "success": ok, "frames": demo.length, "seconds": time.perf_counter() - t0}
        write_json_atomic(rec_path, rec)
        records.append(rec)
    return records


def _partial_folder(out: Path, fingerprint: str) -> Path:
    """``<out>.partial``, emptied if another fingerprint (params, code) made what it holds."""
    partial = out.parent / f"{out.name}.partial"
    stamp = partial / "fingerprint"
    if partial.exists() and (not stamp.exists() or stamp.read_text() != fingerprint):
        shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    stamp.write_text(fingerprint)
    return partial


def run_human_demos(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    """The ``human_demos`` stage: returns its metrics (written by the caller)."""
    from vivla.sim.workers import run_jobs

    p = params.human2robot.synthetic
    out = root / p.output
    partial = _partial_folder(out, params_hash({"synthetic": p.model_dump(mode="json"),
                                                "sim": params.sim.model_dump(mode="json"),
                                                "code": code_fingerprint()}))
    jobs = [SyntheticJob(EnvSpec.from_params(params.sim, p.suite, t, "Panda"), p,
                         params.sim.settle_steps, str(partial)) for t in p.tasks]
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="human_demos (tasks)", unit="task")
    for _, recs in run_jobs(record_synthetic, jobs, p.workers, params.cluster):
        records.extend(recs)
        bar.update()
        if tracker is not None:
            tracker.log_metrics({"demos": sum(r["success"] for r in records)}, step=bar.n)
    bar.close()
    kept = sorted(r["name"] for r in records if r["success"])
    if not kept:
        raise Human2RobotError(f"human_demos: none of {len(records)} scripted runs succeeded "
                               f"(records in {partial / 'records'})")
    with atomic_directory(out) as tmp:
        for name in kept:
            shutil.copytree(partial / "demos" / name, tmp / name)
    shutil.rmtree(partial)
    return {"demos": len(kept), "attempts": len(records),
            "failed": sorted(r["name"] for r in records if not r["success"]),
            "mean_frames": float(np.mean([r["frames"] for r in records if r["success"]])),
            "seconds_per_demo": float(np.mean([r["seconds"] for r in records])),
            "wall_seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------------------------
# human2robot: conversion
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ConversionJob:
    demo: str          # the demonstration folder
    robot: str
    params: Human2RobotParams
    sim: Any           # SimParams
    store: str         # the robot store (its partial folder was stamped by the stage)
    seed: int


def conversion_key(demo: str, robot: str, augmentation: str = "") -> str:
    return f"{Path(demo).name}-{robot}" + (f"-{augmentation}" if augmentation else "")


def robot_episode(demo: HumanDemo, robot: str, frames: dict[str, np.ndarray], states: np.ndarray,
                  actions: np.ndarray, seed: int, source: str) -> Episode:
    scene = demo.meta.scene
    return Episode(task=demo.meta.instruction,
                   frames={schema.CAMERA_FEATURES[c]: f for c, f in frames.items()},
                   state=states, action=actions, embodiment=robot, role="agent",
                   suite=scene.suite, suite_task_index=scene.task_index, split="train",
                   success=True, init_state_index=scene.init_state_index, source=source, seed=seed)


def convert_demo(job: ConversionJob) -> dict[str, Any]:
    """Worker entry point: one demonstration executed by one robot, with its augmentations."""
    from vivla.human2robot.convert import convert
    from vivla.human2robot.execute import ExecutionError, replay
    from vivla.sim.variations import SceneEdit
    from vivla.sim.workers import cached_env

    key = conversion_key(job.demo, job.robot)
    writer = EpisodeStoreWriter(job.store, fps=float(job.sim.control_freq))
    rec_path = records_folder(writer) / f"{key}.json"
    if rec_path.exists():   # resumed: a success counts only with its episodes in the store
        rec = json.loads(rec_path.read_text())
        if not rec.get("success") or all(writer.has(k) for k in rec["episode_keys"]):
            return rec
    demo = read_human_demo(job.demo)
    scene = demo.meta.scene
    t0 = time.perf_counter()
    rec: dict[str, Any] = {"key": key, "demo": Path(job.demo).name, "robot": job.robot,
                           "episode_keys": []}
    try:
        env = cached_env(EnvSpec.from_params(job.sim, scene.suite, scene.task_index, job.robot))
        conv = convert(demo, env, job.params, np.random.default_rng([job.seed, zlib.crc32(key.encode())]),
                       job.seed, job.sim.settle_steps)
    except ValueError as err:
        # ContactError, GraspError, ExecutionError, HandPoseError, UnsupportedTaskError: this
        # demonstration fails, not the stage
        rec.update(success=False, error=f"{type(err).__name__}: {err}")
    else:
        rec.update(conv.report(demo))
        ex = conv.execution
        if ex.success:
            writer.add(robot_episode(demo, job.robot, ex.frames, ex.states, ex.actions, job.seed,
                                     "human2robot"), key)
            rec["episode_keys"].append(key)
            poses = demo.object_poses_world()[0]
            for name, condition in sorted(job.params.augmentations.items()):
                try:
                    frames = replay(env, ex, scene.init_state_index, job.seed, demo.object_names,
                                    poses, SceneEdit(condition, "expert", job.seed),
                                    job.sim.settle_steps, where=key)
                except ExecutionError as err:   # this augmentation is missing, not the episode
                    rec.setdefault("augmentation_errors", {})[name] = str(err)
                    continue
                aug_key = conversion_key(job.demo, job.robot, name)
                writer.add(robot_episode(demo, job.robot, frames, ex.states, ex.actions,
                                         job.seed, f"human2robot/{name}"), aug_key)
                rec["episode_keys"].append(aug_key)
    rec["seconds"] = time.perf_counter() - t0
    write_json_atomic(rec_path, rec)
    return rec


def records_folder(writer: EpisodeStoreWriter) -> Path:
    """The conversion records live beside the robot store's shards, in its partial folder:
    they are kept, and discarded, together."""
    folder = writer.partial / "conversions"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def human_episode(demo: HumanDemo) -> Episode:
    """The human video as an expert episode: LIBERO's image convention (the mirror image of the
    camera's), no actions, and as the state the hand's gripper track: grasp point, axis-angle of
    the grip-site frame (a robot episode's state has robosuite's eef body frame, turned about
    the approach axis from it) and half the tip distance twice."""
    track = transform_track(gripper_from_hand(demo.keypoints), demo.world_from_camera())
    state = np.concatenate([track.position, rotation_vectors(track.rotation),
                            np.repeat(track.opening[:, None] / 2, 2, axis=1)], axis=1)
    scene = demo.meta.scene
    return Episode(task=demo.meta.instruction,
                   frames={schema.CAMERA_FEATURES["agentview"]: np.ascontiguousarray(
                       demo.frames[:, :, ::-1])},
                   state=state.astype(np.float32), action=np.zeros((demo.length, 0), np.float32),
                   embodiment="human", role="expert",
                   suite=scene.suite if scene else "", split="train", success=True,
                   suite_task_index=scene.task_index if scene else -1,
                   init_state_index=scene.init_state_index if scene else -1, source="human2robot")


def demo_folders(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise Human2RobotError(f"{folder}: no such folder of human demonstrations (run "
                               "`human_demos`, or set human2robot.demos)")
    found = sorted(p for p in folder.iterdir() if (p / META_FILE).exists())
    if not found:
        raise Human2RobotError(f"{folder}: no human demonstration folder (none has {META_FILE})")
    return found


def run_human2robot(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    """The ``human2robot`` stage: returns its metrics (written by the caller)."""
    from vivla.sim.workers import run_jobs

    h = params.human2robot
    folders = demo_folders(root / h.demos)
    demos = {}
    for f in folders:   # every input checked before anything runs
        demo = read_human_demo(f)
        if demo.meta.scene is None:
            raise DemoFormatError(f"{f / META_FILE}: field 'scene' is missing: the robot "
                                  "executes a demonstration in its LIBERO scene")
        demos[f] = demo
    out = root / h.output
    inputs = sources_hash(sorted(p for f in folders for p in f.rglob("*") if p.is_file()))
    fingerprint = params_hash({"human2robot": h.model_dump(mode="json"), "inputs": inputs,
                               "demo_names": [f.name for f in folders],
                               "sim": params.sim.model_dump(mode="json"), "code": code_fingerprint()})
    robot_store = out / ROBOT_STORE
    # stamped here, before the workers add to it (they pass no fingerprint)
    robot_writer = EpisodeStoreWriter(robot_store, fps=float(params.sim.control_freq),
                                      robot_type="+".join(h.robots), fingerprint=fingerprint)
    records_dir = records_folder(robot_writer)
    jobs = [ConversionJob(str(f), robot, h, params.sim, str(robot_store), h.seed)
            for f in folders for robot in h.robots]
    t0 = time.perf_counter()
    records: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="human2robot (conversions)", unit="demo")
    for _, rec in run_jobs(convert_demo, jobs, h.workers, params.cluster):
        records.append(rec)
        bar.set_postfix_str(f"{rec['key']}: {'ok' if rec.get('success') else 'failed'}")
        bar.update()
        if tracker is not None:
            tracker.log_metrics({"conversions": len(records),
                                 "successes": sum(bool(r.get("success")) for r in records)},
                                step=len(records))
    bar.close()
    if not any(r.get("success") for r in records):
        raise Human2RobotError(f"human2robot: none of {len(records)} conversions succeeded "
                               f"(records in {records_dir}): "
                               + "; ".join(sorted({r.get('error', 'task not solved') for r in records})))
    rates = sorted({d.meta.fps for d in demos.values()})
    if len(rates) > 1:   # one store, one frame rate
        raise Human2RobotError(f"{root / h.demos}: demonstrations at several frame rates {rates}")
    human_writer = EpisodeStoreWriter(out / HUMAN_STORE, fps=rates[0],
                                      robot_type="human", fingerprint=fingerprint)
    for f, demo in demos.items():
        if not human_writer.has(f.name):
            human_writer.add(human_episode(demo), f.name)
    human = human_writer.finalize()
    robot = robot_writer.finalize()   # the records go with its partial folder
    metrics = summarize(records, time.perf_counter() - t0)
    metrics["episodes"] = {HUMAN_STORE: len(human), ROBOT_STORE: len(robot)}
    report = write_text_atomic(root / h.report, conversion_report(metrics, records))
    grid = picture_grid(human, robot, root / h.grid)
    if tracker is not None:
        tracker.log_artifact(report)
        tracker.log_artifact(grid)
    return metrics


def summarize(records: list[dict[str, Any]], wall_seconds: float) -> dict[str, Any]:
    """Success per robot; contact, gripper-pose and grasp statistics where truth exists."""
    def rate(recs: list[dict[str, Any]]) -> dict[str, Any]:
        ok = sum(bool(r.get("success")) for r in recs)
        return {"conversions": len(recs), "successes": ok, "success_rate": ok / max(len(recs), 1)}

    by_robot = {robot: rate([r for r in records if r["robot"] == robot])
                for robot in sorted({r["robot"] for r in records})}
    truth = [r for r in records if "contact_start_error" in r]
    # every robot converts the same demonstration: contact and hand errors once per demo
    per_demo = list({r["demo"]: r for r in truth}.values())
    out: dict[str, Any] = {**rate(records), "robots": by_robot,
                           "errors": sorted(f"{r['key']}: {r['error']}" for r in records if "error" in r),
                           "wall_seconds": wall_seconds}
    if per_demo:
        starts = np.abs([r["contact_start_error"] for r in per_demo])
        ends = np.abs([r["contact_end_error"] for r in per_demo])
        out.update({
            "demos_with_truth": len(per_demo),
            "contact_within_3_frames": float(np.mean((starts <= CONTACT_FRAMES_OK)
                                                     & (ends <= CONTACT_FRAMES_OK))),
            "contact_start_abs_error_frames": float(starts.mean()),
            "contact_end_abs_error_frames": float(ends.mean()),
            "grasped_object_correct": float(np.mean([r["grasped_object_correct"] for r in per_demo])),
            "gripper_position_error_m": float(np.mean([r["gripper_position_error_m"] for r in per_demo])),
            "gripper_rotation_error_deg": float(np.mean([r["gripper_rotation_error_deg"] for r in per_demo])),
        })
    return out


def conversion_report(metrics: dict[str, Any], records: list[dict[str, Any]]) -> str:
    lines = ["# Human2Robot conversions", "",
             "| robot | conversions | successes | rate |", "| --- | ---: | ---: | ---: |"]
    for robot, r in metrics["robots"].items():
        lines.append(f"| {robot} | {r['conversions']} | {r['successes']} | {r['success_rate']:.2f} |")
    if "demos_with_truth" in metrics:
        m = metrics
        lines += ["", f"On {m['demos_with_truth']} demonstrations with truth: contact start and "
                  f"end within {CONTACT_FRAMES_OK} frames in {m['contact_within_3_frames']:.0%} "
                  f"(mean |error| {m['contact_start_abs_error_frames']:.1f} / "
                  f"{m['contact_end_abs_error_frames']:.1f} frames), grasped object right in "
                  f"{m['grasped_object_correct']:.0%}, gripper pose from the hand "
                  f"{1000 * m['gripper_position_error_m']:.1f} mm / "
                  f"{m['gripper_rotation_error_deg']:.1f} deg from the true gripper's (mean)."]
    lines += ["", "| demonstration | robot | success | contact start / end error | grasp shift (mm) "
              "| feasible grasps | tracking (mm) | error |",
              "| --- | --- | --- | --- | ---: | ---: | ---: | --- |"]
    for r in sorted(records, key=lambda r: r["key"]):
        errs = (f"{r['contact_start_error']:+d} / {r['contact_end_error']:+d}"
                if "contact_start_error" in r else "-")
        lines.append(f"| {r['demo']} | {r['robot']} | {'yes' if r.get('success') else 'no'} | {errs} "
                     f"| {1000 * r.get('grasp_shift_m', float('nan')):.1f} "
                     f"| {r.get('grasp_feasible', '-')}/{r.get('grasp_candidates', '-')} "
                     f"| {1000 * r.get('tracking_error_m', float('nan')):.1f} | {r.get('error', '')} |")
    return "\n".join(lines) + "\n"


def picture_grid(human, robot, out: Path, rows: int = 3) -> Path:
    """One demonstration at ``rows`` moments: the human frame, then its robot episodes (each
    robot, each augmentation), resampled to the same fraction of their length."""
    import io

    from PIL import Image

    key = schema.CAMERA_FEATURES["agentview"]
    first = human.episodes[0]
    hits = [i for i, e in enumerate(robot.episodes)
            if e["tasks"] == first["tasks"] and e["vivla/init_state_index"] == first["vivla/init_state_index"]]
    columns = [human.read_frames(0, key)] + [robot.read_frames(i, key) for i in hits]
    size = columns[0].shape[1]
    tiles = []
    for frac in np.linspace(0.2, 0.9, rows):
        row = [np.asarray(Image.fromarray(c[int(frac * (len(c) - 1))]).resize((size, size)))
               for c in columns]
        tiles.append(np.concatenate(row, axis=1))
    buf = io.BytesIO()
    Image.fromarray(np.concatenate(tiles, axis=0)).save(buf, format="PNG")
    return write_bytes_atomic(out, buf.getvalue())
