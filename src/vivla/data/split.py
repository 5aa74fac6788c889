"""The seen / unseen task split (params.yaml ``split``), applied to episodes.

The store keeps raw data; the split is applied downstream (the ``pairs`` stage
writes it next to every episode), so changing it never re-records demos. An
episode is *unseen* when its (suite, task index) is listed in ``split.unseen``
or when its instruction is one of those tasks' instructions: an imported
episode without LIBERO metadata cannot slip into training by accident.
"""

from __future__ import annotations

from dataclasses import dataclass

from vivla.config import SplitParams

SEEN, UNSEEN = "seen", "unseen"


def normalize_instruction(text: str) -> str:
    """Case- and whitespace-insensitive form used to compare instructions."""
    return " ".join(str(text).lower().split())


@dataclass(frozen=True)
class UnseenTask:
    suite: str
    task_index: int
    instruction: str


def unseen_tasks(split: SplitParams) -> list[UnseenTask]:
    """The unseen tasks with their LIBERO instructions (read from LIBERO's task table)."""
    from vivla.sim.env import task_info

    return [UnseenTask(suite, t, task_info(suite, t).language)
            for suite, tasks in sorted(split.unseen.items()) for t in sorted(tasks)]


class TaskSplit:
    """Classifies episodes as seen or unseen."""

    def __init__(self, split: SplitParams, unseen: list[UnseenTask] | None = None):
        self.params = split
        self.unseen = unseen_tasks(split) if unseen is None else unseen
        self._texts = {normalize_instruction(t.instruction) for t in self.unseen}

    def of(self, suite: str | None, task_index: int | None, instruction: str) -> str:
        if self.params.is_unseen(suite, task_index):
            return UNSEEN
        return UNSEEN if normalize_instruction(instruction) in self._texts else SEEN

    def record(self) -> dict:
        """What was split, to store with every result."""
        return {"unseen": {s: list(v) for s, v in sorted(self.params.unseen.items())},
                "unseen_tasks": [vars(t) for t in self.unseen],
                "rule": "unseen if (suite, task index) is listed or the instruction matches "
                        "an unseen task's; every other episode is seen"}
