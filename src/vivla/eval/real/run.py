"""``vivla robot run`` / ``vivla robot report``: a session from its file, with MLflow.

Builds the policy (``vivla.eval.policies.make_policy``: a trained model folder, or
the ``scripted`` / ``random`` harness checks), the backend's robot and its operator
(the simulator for ``sim``, the console otherwise), runs the session inside an MLflow
run (``vivla.tracking.stage_run``, as the pipeline stages do) and writes the report.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from vivla.config import EvalPolicyParams, Params
from vivla.eval.policies import make_policy, policy_fingerprint
from vivla.eval.real.config import RealRobotParams, load_session
from vivla.eval.real.operator import ConsoleOperator, SimOperator
from vivla.eval.real.report import write_report
from vivla.eval.real.robot import SimRobot, make_robot
from vivla.eval.real.session import SESSION_FILE, Session, SessionError, load_records

STAGE = "real_robot"


class SimScriptedPolicy:
    """The privileged scripted demonstrator as a ``BatchPolicy`` on ``SimRobot``'s simulator:
    a harness check (it solves libero_object) that needs no trained model."""

    def __init__(self, scripted, robot: SimRobot):
        self.scripted, self.robot = scripted, robot
        self._seed, self._act = 0, None

    def seed_episode(self, slot: int, seed: int) -> None:
        self._seed = seed

    def reset(self, slot, expert_video, instruction) -> None:
        self._act = self.scripted.controller(self.robot.env, self._seed)  # plans from the reset

    def act(self, observations):
        return {slot: self._act(obs)[None] for slot, obs in observations.items()}


def policy_params(kind: str, model: str | None) -> EvalPolicyParams:
    if kind == "vivla" and not model:
        raise SessionError("--model: a trained model folder is needed for the vivla policy")
    return EvalPolicyParams(kind=kind, model=model)


def policy_label(p: EvalPolicyParams) -> str:
    return f"ViVLA ({p.model})" if p.kind == "vivla" else p.kind


def run_session_file(config: str | Path, root: str | Path, kind: str, model: str | None = None,
                     robot=None, operator=None, clock=None) -> dict[str, Any]:
    """Run (or resume) the session of ``config``; returns its metrics (also in report/)."""
    from vivla.tracking import stage_run

    cfg = load_session(config)
    root = Path(root)
    p = policy_params(kind, model)
    robot = robot if robot is not None else make_robot(cfg)
    if kind == "scripted" and not isinstance(robot, SimRobot):
        raise SessionError("--policy scripted reads the simulator's state: it needs backend 'sim'")
    if operator is None:
        operator = SimOperator(robot) if isinstance(robot, SimRobot) else ConsoleOperator()
    policy = make_policy(p, root, cfg.seed)
    if kind == "scripted":
        policy = SimScriptedPolicy(policy, robot)
    params = Params(tracking=cfg.tracking, sim=cfg.sim.sim)  # what stage_run reads
    label, notes = policy_label(p), session_notes(cfg, str(config))
    out = root / cfg.output
    meta = {"policy": label, "notes": notes, "config": str(config),
            "tasks": [t.name for t in cfg.tasks]}
    with stage_run(STAGE, params, cfg, root) as tracker:
        session = Session(cfg, root, policy, robot, operator, clock=clock, tracker=tracker,
                          policy_id=policy_fingerprint(p, root), meta=meta)
        records = session.run()
        metrics = write_report(records.values(), out / "report", label, notes)
        tracker.log_metrics(metrics)
        for name in ("metrics.json", "table.md", "success.png"):
            tracker.log_artifact(out / "report" / name)
    return metrics


def session_notes(cfg: RealRobotParams, config: str) -> list[str]:
    return [f"session file {config}; backend {cfg.backend}; {cfg.trials_per_task} trial(s) per "
            f"task; {cfg.control_hz:g} Hz, at most {cfg.max_steps} steps per trial",
            f"rollouts: episode store {cfg.output}/rollouts"]


def report_folder(folder: str | Path) -> dict[str, Any]:
    """Rewrite the report of a session folder from its trial records."""
    folder = Path(folder)
    records = load_records(folder)
    if not records:
        raise SessionError(f"{folder}/trials: no trial records")
    meta_file = folder / SESSION_FILE
    meta = json.loads(meta_file.read_text()) if meta_file.exists() else {}
    order = {name: i for i, name in enumerate(meta.get("tasks", []))}  # the session's order
    recs = sorted(records.values(), key=lambda r: (order.get(r.task, len(order)), r.key))
    return write_report(recs, folder / "report", meta.get("policy", "unknown policy"),
                        meta.get("notes", []))
