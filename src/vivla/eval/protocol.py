"""The LIBERO evaluation protocol (OpenVLA / OpenVLA-OFT / LeRobot), one named function per rule.

- trial i of a task starts from LIBERO's ``init_states[i]``;
- the simulator first runs ``sim.settle_steps`` (10) no-op steps so objects settle;
- an episode ends at LIBERO's first ``check_success()`` or after the suite's step limit
  (``SUITE_MAX_STEPS``: 220 / 280 / 300 / 520, in ``vivla.sim.env``);
- each trial gets ONE expert video of the same task, never recorded from the trial's own
  initial state, of the chosen embodiment; seen / unseen comes from ``split``;
- conditions ``no_video`` / ``no_language`` hand the policy None for that input;
- a robustness condition (``eval.robustness``) hands it what ``full`` does, with the
  expert video re-rendered under the condition's scene changes (``vivla.eval.robustness``)
  and / or the agent's scene changed (``vivla.sim.variations``).

A trial whose task has no admissible expert video is not run: it is recorded as
skipped with the reason, and left out of the success rates.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from vivla.config import BUILTIN_CONDITIONS, EvalParams, RobustnessConditionParams, SplitParams
from vivla.sim.env import SUITE_MAX_STEPS

NO_EXPERT = "none"  # expert embodiment of the no_video condition (no video is shown)
EXPERT_COLUMNS = ("store", "episode_index", "embodiment", "suite", "suite_task_index",
                  "init_state_index", "perturbed_steps")


class ProtocolError(ValueError):
    """Inputs of the protocol (the episodes table, a trial) are unusable; names file and field."""


@dataclass(frozen=True)
class Expert:
    """One expert episode: its store (project-relative) and index in that store."""

    store: str
    episode_index: int
    embodiment: str
    init_state_index: int


@dataclass(frozen=True)
class Trial:
    """One evaluation episode. Picklable; ``key`` names its record."""

    suite: str
    task_index: int
    split: str
    trial: int
    condition: str
    expert_embodiment: str
    seed: int
    max_steps: int
    expert: Expert | None = None
    skip_reason: str = ""
    record_video: bool = False
    robustness: RobustnessConditionParams | None = None  # the condition's scene changes

    @property
    def resamples_layout(self) -> bool:
        r = self.robustness
        return r is not None and r.layout is not None and r.layout.resample

    @property
    def init_state_index(self) -> int:
        """LIBERO's init state the trial starts from; -1: placed by LIBERO's sampler."""
        return -1 if self.resamples_layout else self.trial

    @property
    def key(self) -> str:
        return (f"{self.suite}-t{self.task_index:02d}-{self.condition}-{self.expert_embodiment}"
                f"-i{self.trial:02d}")

    @property
    def task(self) -> tuple[str, int]:
        return self.suite, self.task_index


def max_steps_for(suite: str, override: int | None = None) -> int:
    """The community's step limit of a suite (after settling), unless overridden."""
    return override if override is not None else SUITE_MAX_STEPS[suite]


def task_split(split: SplitParams, suite: str, task_index: int) -> str:
    return "unseen" if split.is_unseen(suite, task_index) else "seen"


def trial_seed(base: int, suite: str, task_index: int, trial: int) -> int:
    """Seed of the environment and of a stochastic policy; shared by all conditions of a trial."""
    return zlib.crc32(f"{base}/{suite}/{task_index}/{trial}".encode())


def load_expert_table(path: str | Path) -> pd.DataFrame:
    """The ``pairs`` stage's ``episodes.parquet``: every episode an expert video may come from."""
    path = Path(path)
    if not path.exists():
        raise ProtocolError(f"{path}: not found (run the `pairs` stage first, or set eval.pairs)")
    table = pd.read_parquet(path)
    missing = [c for c in EXPERT_COLUMNS if c not in table.columns]
    if missing:
        raise ProtocolError(f"{path}: field(s) {', '.join(missing)} missing; "
                            f"has {', '.join(table.columns)}")
    return table


def choose_expert(table: pd.DataFrame, suite: str, task_index: int, embodiment: str,
                  init_state_index: int, rng: np.random.Generator,
                  other_task: bool = False) -> Expert | None:
    """A random unperturbed episode of the same task and embodiment not recorded from
    ``init_state_index`` (``other_task``: of any OTHER task of the suite, the wrong-video
    control). A perturbed episode (recovery pushes) is never an expert video.

    An episode whose init state is unknown (-1, e.g. imported) is admissible, as in
    the ``pairs`` stage; the record keeps the expert's init state for auditing.
    """
    same_task = table.suite_task_index == task_index
    rows = table[(table.suite == suite) & (~same_task if other_task else same_task)
                 & (table.embodiment == embodiment) & (table.init_state_index != init_state_index)
                 & (table.perturbed_steps == 0)]
    if rows.empty:
        return None
    rows = rows.sort_values(["store", "episode_index"])
    r = rows.iloc[int(rng.integers(len(rows)))]
    return Expert(str(r.store), int(r.episode_index), str(r.embodiment), int(r.init_state_index))


def expert_rng(base: int, suite: str, task_index: int, trial: int, embodiment: str):
    # Same expert for every condition of a trial, so conditions compare on the same video.
    return np.random.default_rng(zlib.crc32(f"{base}/{suite}/{task_index}/{trial}/{embodiment}"
                                            .encode()))


def condition_embodiments(condition: str, embodiments: list[str]) -> list[str]:
    """Without video the expert's embodiment plays no role: one run, labelled ``none``."""
    return [NO_EXPERT] if condition == "no_video" else list(embodiments)


@dataclass
class TrialPlan:
    trials: list[Trial] = field(default_factory=list)

    @property
    def runnable(self) -> list[Trial]:
        return [t for t in self.trials if not t.skip_reason]

    @property
    def skipped(self) -> list[Trial]:
        return [t for t in self.trials if t.skip_reason]


def plan_trials(ev: EvalParams, split: SplitParams, experts: pd.DataFrame) -> TrialPlan:
    """Every trial of the evaluation, in a fixed order (suite, task, condition, embodiment, i)."""
    plan = TrialPlan()
    for suite in ev.suites:
        for task in ev.tasks_of(suite):
            for condition in ev.conditions_of(task_split(split, suite, task)):
                robustness = ev.robustness.get(condition)
                for emb in condition_embodiments(condition, ev.expert_embodiments):
                    videos = 0
                    for i in range(ev.trials_per_task):
                        expert, reason = None, ""
                        if emb != NO_EXPERT:
                            other = condition == "other_task_video"
                            expert = choose_expert(experts, suite, task, emb, i,
                                                   expert_rng(ev.seed, suite, task, i, emb), other)
                            if expert is None:
                                reason = (f"no {emb} expert episode of {suite} "
                                          + (f"tasks other than {task}" if other else f"task {task}")
                                          + f" from an init state other than {i} in {ev.pairs}")
                            elif (robustness is not None and robustness.changes_expert
                                  and expert.init_state_index < 0):
                                reason = (f"expert episode {expert.episode_index} of "
                                          f"{expert.store} has no init state, so it cannot be "
                                          f"re-rendered for condition {condition}")
                        record = not reason and videos < ev.videos_per_task
                        videos += record
                        plan.trials.append(Trial(
                            suite, task, task_split(split, suite, task), i, condition, emb,
                            trial_seed(ev.seed, suite, task, i),
                            max_steps_for(suite, ev.max_steps), expert, reason, record,
                            robustness))
    return plan


def policy_inputs(condition: str, video: np.ndarray | None, instruction: str,
                  robustness: RobustnessConditionParams | None = None,
                  ) -> tuple[np.ndarray | None, str | None]:
    """What the policy is given under a condition (a robustness condition: as ``full``;
    its changes are in the video and the scene, not in what is handed over)."""
    if condition in ("full", "other_task_video") or robustness is not None:
        return video, instruction
    if condition == "no_video":
        return None, instruction
    if condition == "no_language":
        return video, None
    raise ProtocolError(f"unknown condition {condition!r}; allowed: "
                        f"{', '.join(BUILTIN_CONDITIONS)} or a key of eval.robustness")


class PolicyOutputError(RuntimeError):
    """A policy returned something the harness cannot execute (a bug in the policy)."""


def process_action_chunk(chunk, slot: int) -> np.ndarray:
    """A policy's chunk as float32 (n, 7), clipped to the OSC controller's range [-1, 1]."""
    arr = np.asarray(chunk, dtype=np.float32)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 7 or arr.shape[0] < 1:
        raise PolicyOutputError(f"slot {slot}: action chunk must have shape (n, 7), n >= 1; "
                                f"got {np.shape(chunk)}")
    if not np.isfinite(arr).all():
        raise PolicyOutputError(f"slot {slot}: action chunk has non-finite values")
    return np.clip(arr, -1.0, 1.0)
