"""The person at the robot: resets the scene before a trial, may end it, judges success.

- ``ConsoleOperator``: prompts on the terminal (``input()``); Enter during a trial
  ends it early (read without blocking the control loop).
- ``ScriptedOperator``: fixed answers, for tests.
- ``SimOperator``: with ``SimRobot``, resets the LIBERO scene to the trial's init state
  and judges with LIBERO's ``check_success()``; a success ends the trial, as in the
  LIBERO protocol.
"""

from __future__ import annotations

import select
import sys
from collections.abc import Callable, Iterable
from typing import Protocol, runtime_checkable


@runtime_checkable
class Operator(Protocol):
    def prepare(self, trial) -> bool:
        """Reset the scene for ``trial`` (a ``RealTrial``); False skips the trial."""

    def end_requested(self, trial, steps: int) -> bool:
        """Polled after every control step: True ends the trial now."""

    def judge(self, trial) -> bool | None:
        """Success as the operator judges it; None: no verdict (recorded as skipped)."""


class ConsoleOperator:
    """Terminal prompts. ``input_fn`` / ``print_fn`` are injectable for tests."""

    def __init__(self, input_fn: Callable[[str], str] = input, print_fn: Callable = print,
                 stdin=None):
        self.input = input_fn
        self.print = print_fn
        self.stdin = stdin if stdin is not None else sys.stdin

    def prepare(self, trial) -> bool:
        self.print(f"\n[{trial.key}] task {trial.task.name!r} ({trial.task.split}), trial "
                   f"{trial.trial + 1}: {trial.task.instruction}")
        while True:
            answer = self.input("Place the objects anew, then Enter to start (s = skip): ")
            answer = answer.strip().lower()
            if answer in ("", "s"):
                if answer == "":
                    self.print("Running. Press Enter to end the trial; Ctrl-C stops the robot.")
                return answer == ""
            self.print(f"  unrecognised answer {answer!r}")

    def end_requested(self, trial, steps: int) -> bool:
        try:
            ready, _, _ = select.select([self.stdin], [], [], 0)
        except (OSError, ValueError, TypeError):
            return False  # not a selectable terminal (e.g. a pipe under Windows): no early end
        if ready:
            self.stdin.readline()
            return True
        return False

    def judge(self, trial) -> bool | None:
        while True:
            answer = self.input(f"[{trial.key}] success? [y]es / [n]o / [u]nsure: ").strip().lower()
            if answer in ("y", "yes"):
                return True
            if answer in ("n", "no"):
                return False
            if answer in ("u", "unsure"):
                return None
            self.print(f"  unrecognised answer {answer!r}")


class ScriptedOperator:
    """Answers from lists (cycled per trial); ``end_after`` steps ends every trial early."""

    def __init__(self, verdicts: Iterable[bool | None] = (False,),
                 prepared: Iterable[bool] = (True,), end_after: int | None = None):
        self.verdicts = list(verdicts)
        self.prepared = list(prepared)
        self.end_after = end_after
        self.log: list[tuple[str, str]] = []

    def prepare(self, trial) -> bool:
        answer = self.prepared[self._count("prepare") % len(self.prepared)]
        self.log.append(("prepare", trial.key))
        return answer

    def end_requested(self, trial, steps: int) -> bool:
        return self.end_after is not None and steps >= self.end_after

    def judge(self, trial) -> bool | None:
        answer = self.verdicts[self._count("judge") % len(self.verdicts)]
        self.log.append(("judge", trial.key))
        return answer

    def _count(self, what: str) -> int:
        return sum(1 for w, _ in self.log if w == what)


class SimOperator:
    """The simulator as the operator: resets the LIBERO scene, judges by ``check_success``."""

    def __init__(self, robot):
        self.robot = robot  # a SimRobot

    def prepare(self, trial) -> bool:
        sim = trial.task.sim
        if sim is None:
            raise ValueError(f"task {trial.task.name!r}: SimOperator needs the task's `sim`")
        self.robot.reset_scene(sim.suite, sim.task_index, trial.init_state_index, trial.seed)
        return True

    def end_requested(self, trial, steps: int) -> bool:
        return self.robot.check_success()

    def judge(self, trial) -> bool | None:
        return self.robot.check_success()
