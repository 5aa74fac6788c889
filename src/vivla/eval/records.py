"""Trial records: one JSON file per finished trial, written atomically as it finishes.

A rerun reads the records that exist and runs only the missing trials, so an
interrupted evaluation resumes where it stopped and gives the same table. The
records are reused only when the fingerprint (params, policy, expert table,
protocol code) is the one they were made with; otherwise they are discarded.

The stage keeps them in a working folder beside its DVC output (``records_folder``),
never in it: DVC deletes a stage's outputs before it reruns it, and only outputs DVC
may delete can be restored from its run-cache. The finished evaluation's records are
then copied into the output (``TrialRecords.export``).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from vivla.atomic import atomic_directory, write_json_atomic, write_text_atomic
from vivla.eval.protocol import Trial
from vivla.eval.runner import TrialResult

STATUSES = ("success", "failure", "error", "skipped")


class TrialStatus:
    """What a record's ``status`` says; shared by the LIBERO and the real-robot records."""

    status: str

    @property
    def success(self) -> bool:
        return self.status == "success"

    @property
    def ran(self) -> bool:
        return self.status != "skipped"


@dataclass
class TrialRecord(TrialStatus):
    key: str
    suite: str
    task_index: int
    split: str
    trial: int
    init_state_index: int
    condition: str
    expert_embodiment: str
    expert_store: str
    expert_episode: int
    expert_init_state_index: int
    seed: int
    max_steps: int
    status: str
    steps: int
    reason: str = ""
    seconds: float = 0.0
    instruction: str = ""
    final_state: list[float] = field(default_factory=list)
    video: str = ""
    progress: dict[str, Any] = field(default_factory=dict)   # vivla.sim.progress (graded)
    condition_params: dict[str, Any] = field(default_factory=dict)  # condition_params()

    @classmethod
    def of(cls, trial: Trial, status: str, steps: int = 0, reason: str = "",
           seconds: float = 0.0, instruction: str = "", final_state: list[float] | None = None,
           video: str = "", progress: dict[str, Any] | None = None) -> TrialRecord:
        if status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
        e = trial.expert
        return cls(trial.key, trial.suite, trial.task_index, trial.split, trial.trial,
                   trial.init_state_index, trial.condition, trial.expert_embodiment,
                   e.store if e else "", e.episode_index if e else -1,
                   e.init_state_index if e else -1, trial.seed, trial.max_steps, status, steps,
                   reason, seconds, instruction, list(final_state or []), video,
                   dict(progress or {}), condition_params(trial))

    @classmethod
    def of_result(cls, r: TrialResult, video: str = "") -> TrialRecord:
        return cls.of(r.trial, r.status, r.steps, r.reason, r.seconds, r.instruction,
                      r.final_state, video, r.progress)

    def outcome(self) -> dict[str, Any]:
        """Everything but the timing: what must be equal between a resumed and a full run."""
        d = asdict(self)
        d.pop("seconds")
        return d


def condition_params(trial: Trial) -> dict[str, Any]:
    """The definition of a trial's robustness condition ({} for the built-in ones): a record
    is reused only under the same definition."""
    return {} if trial.robustness is None else trial.robustness.model_dump(mode="json")


def records_folder(output: str | Path) -> Path:
    """The working folder of the records of the stage output ``output`` (beside it)."""
    output = Path(output)
    return output.parent / f"{output.name}.records"


class TrialRecords:
    """A folder of trial records, tied to one fingerprint."""

    def __init__(self, root: str | Path, fingerprint: str, record_type: type = TrialRecord,
                 derived: tuple[str, ...] = ("videos",)):
        self.root = Path(root)
        self.record_type = record_type  # a dataclass with a ``key`` (real-robot records too)
        self.dir = self.root / "trials"
        stamp = self.root / "fingerprint"
        if stamp.exists() and stamp.read_text().strip() != fingerprint:
            # made by other params / policy / code: the records and the folders derived
            # beside them (``derived``, e.g. rollout videos)
            for made in (self.dir, *(self.root / d for d in derived)):
                shutil.rmtree(made, ignore_errors=True)
        self.dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(stamp, fingerprint + "\n")

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def load(self) -> dict[str, TrialRecord]:
        out = {}
        for f in sorted(self.dir.glob("*.json")):
            try:
                out[f.stem] = self.record_type(**json.loads(f.read_text()))
            except (json.JSONDecodeError, TypeError) as err:
                raise ValueError(f"{f}: not a trial record ({err}); delete it to rerun the "
                                 "trial") from None
        return out

    def add(self, rec: TrialRecord) -> None:
        write_json_atomic(self.path(rec.key), asdict(rec))

    def export(self, keys: list[str], out: str | Path) -> Path:
        """The records of ``keys`` (and the fingerprint) as folder ``out``, swapped in whole."""
        with atomic_directory(out) as tmp:
            (tmp / "trials").mkdir()
            for key in keys:
                shutil.copy2(self.path(key), tmp / "trials" / self.path(key).name)
            shutil.copy2(self.root / "fingerprint", tmp / "fingerprint")
        return Path(out)
