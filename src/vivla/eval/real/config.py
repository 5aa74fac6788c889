"""The session file of a real-robot evaluation: ``RealRobotParams``, read from YAML.

A session is run by a person at the robot, so its settings live in their own file
(``configs/real_robot.example.yaml``), not in ``params.yaml`` / DVC. Unknown keys and
bad values stop the session before the robot moves, naming the file and the field.
"""

from __future__ import annotations

import os
from typing import Annotated, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from vivla.config import (
    Camera,
    ParamsError,
    PosInt,
    Robot,
    SimParams,
    StrictModel,
    Suite,
    TrackingParams,
    format_validation_error,
    read_yaml_mapping,
)

# The backends a session can drive; a hardware driver adds its name here and in
# ``vivla.eval.real.robot.BACKENDS``.
Backend = Literal["sim"]
TaskName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=64)]


class SimTaskParams(StrictModel):
    """The LIBERO task that stands in for the real scene on the ``sim`` backend."""

    suite: Suite
    task_index: Annotated[int, Field(ge=0, le=9)]
    first_init_state: Annotated[int, Field(ge=0, le=49)] = Field(
        default=0, description="Trial i starts from LIBERO init state (first + i) mod 50: the "
        "simulator's stand-in for the operator placing the objects anew.")


class RealTaskParams(StrictModel):
    """One task of the session: what the policy is told and shown, and whether it was trained on."""

    name: TaskName = Field(description="Short unique name; names the trial records and episodes.")
    instruction: str = Field(min_length=1, description="Language instruction given to the policy.")
    split: Literal["seen", "unseen"] = Field(
        description="seen: the task is in the training data; unseen: only the expert video shows it.")
    video: str | None = Field(
        default=None, description="Expert demonstration video file (.mp4 or .npy uint8 "
        "(T, H, W, 3)), relative to the project root. Exactly one of video / store.")
    store: str | None = Field(
        default=None, description="Episode store holding the expert video (project-relative).")
    episode: Annotated[int, Field(ge=0)] | None = Field(
        default=None, description="Episode index in `store`; or give `expert_embodiment`.")
    expert_embodiment: str | None = Field(
        default=None, description="With `store` and no `episode`: the store's first episode of "
        "this instruction recorded by this embodiment (e.g. UR5e), found by content, so the "
        "session file does not depend on episode numbering.")
    camera: Camera = Field(default="agentview", description="Camera of the store's episode used "
                           "as the video.")
    sim: SimTaskParams | None = Field(
        default=None, description="The LIBERO task the `sim` backend runs for this task.")

    @model_validator(mode="after")
    def _one_video(self) -> RealTaskParams:
        if (self.video is None) == (self.store is None):
            raise ValueError(f"task {self.name!r}: give exactly one of `video` (a file) or "
                             "`store` + `episode`")
        if self.store is not None and (self.episode is None) == (self.expert_embodiment is None):
            raise ValueError(f"task {self.name!r}: `store` needs exactly one of `episode` (an "
                             "episode index) or `expert_embodiment`")
        if self.store is None and (self.episode is not None or self.expert_embodiment is not None):
            raise ValueError(f"task {self.name!r}: `episode` / `expert_embodiment` are only used "
                             "with `store`")
        return self


class SafetyParams(StrictModel):
    """Limits every command passes through before it reaches the robot."""

    low: list[float] = Field(
        default=[-1.0] * 7, min_length=7, max_length=7,
        description="Lower bound per action component (dx dy dz droll dpitch dyaw gripper), in "
        "the policy's normalised OSC_POSE units; components below are clipped.")
    high: list[float] = Field(
        default=[1.0] * 7, min_length=7, max_length=7,
        description="Upper bound per action component; components above are clipped.")
    max_arm_delta: Annotated[float, Field(gt=0.0)] | None = Field(
        default=None, description="Largest change of each arm component (0-5) from one step's "
        "command to the next; null = no limit. Limits jerk from a jumpy policy.")
    max_gripper_delta: Annotated[float, Field(gt=0.0)] | None = Field(
        default=None, description="Largest change of the gripper command per step (2.0 lets it "
        "flip open <-> closed in one step); null = no limit.")

    @model_validator(mode="after")
    def _ordered(self) -> SafetyParams:
        bad = [i for i, (lo, hi) in enumerate(zip(self.low, self.high, strict=True)) if lo > hi]
        if bad:
            raise ValueError(f"low must be <= high per component; not so at index {bad}")
        return self


class SimBackendParams(StrictModel):
    """The ``sim`` backend: which robot LIBERO simulates, and how it renders."""

    robot: Robot = Field(default="Panda", description="Simulated arm (the paper's real arm is a "
                         "Franka Panda).")
    sim: SimParams = Field(default=SimParams(), description="LIBERO settings (cameras, image "
                           "size, settle steps); sim.control_freq should equal control_hz.")


class RealRobotParams(StrictModel):
    """A real-robot session: tasks, trials, control rate, limits, backend and outputs."""

    backend: Backend = Field(
        default="sim", description="Robot backend; `sim` (LIBERO) is the only one so far. A "
        "hardware driver registers itself in vivla.eval.real.robot.BACKENDS.")
    tasks: list[RealTaskParams] = Field(min_length=1, description="The tasks, in session order.")
    trials_per_task: Annotated[int, Field(ge=1, le=100)] = Field(
        default=10, description="Trials per task (paper: 10, objects placed anew each time).")
    control_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = Field(
        default=20.0, description="Control rate: one action per tick (the training data's "
        "rate; LIBERO: 20 Hz).")
    max_steps: PosInt = Field(default=400, description="Step limit of a trial (the operator may "
                              "end it earlier).")
    late_tolerance_s: Annotated[float, Field(ge=0.0)] = Field(
        default=0.002, description="A tick later than this past its deadline counts as an overrun.")
    safety: SafetyParams = SafetyParams()
    sim: SimBackendParams = SimBackendParams()
    embodiment: str = Field(default="Panda", min_length=1,
                            description="Embodiment recorded in the rollout episodes.")
    seed: int = Field(default=0, description="Seed of the trial seeds (random policy, sim).")
    output: str = Field(default="data/real_robot", description="Session folder (project-relative):"
                        " trials/, rollouts (episode store), report/.")
    tracking: TrackingParams = TrackingParams()

    @field_validator("tasks")
    @classmethod
    def _unique_names(cls, v: list[RealTaskParams]) -> list[RealTaskParams]:
        names = [t.name for t in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"task names must be unique; repeated: {dup}")
        return v

    @model_validator(mode="after")
    def _backend_needs(self) -> RealRobotParams:
        if self.backend == "sim":
            missing = [t.name for t in self.tasks if t.sim is None]
            if missing:
                raise ValueError(f"backend 'sim' needs `sim` (suite, task_index) on every task; "
                                 f"missing on {missing}")
        return self


def load_session(path: str | os.PathLike) -> RealRobotParams:
    """Read and validate a session file; errors name the file and every bad field."""
    data = read_yaml_mapping(path, "session file")
    try:
        return RealRobotParams.model_validate(data)
    except ValidationError as err:
        raise ParamsError(format_validation_error(err, str(path), RealRobotParams)) from None
