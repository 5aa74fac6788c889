"""The safety layer between the policy and any robot, and the fixed-rate control clock.

``SafeRobot`` wraps a ``RobotInterface``: every command is checked (shape, finite)
and clipped to the session's bounds, and its change from the previous command can
be limited, before the robot sees it. A non-finite command stops the robot and raises
``UnsafeActionError``; the session records the trial as an error with the reason.

``RateLoop`` paces the control loop at a fixed rate on an injectable ``Clock`` (tests
use a fake one and never sleep). A tick that comes later than the tolerance past its
deadline is an overrun: counted, and the schedule restarts from now instead of
rushing to catch up (catching up would send commands faster than the policy was
trained on).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from vivla.policy.interface import Observation


class UnsafeActionError(RuntimeError):
    """A command the safety layer refused; the robot was stopped before this was raised."""


class SafeRobot:
    """Any ``RobotInterface`` behind the session's action limits (``SafetyParams``)."""

    def __init__(self, robot, low, high, max_arm_delta: float | None = None,
                 max_gripper_delta: float | None = None):
        self.robot = robot
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.max_delta = None
        if max_arm_delta is not None or max_gripper_delta is not None:
            self.max_delta = np.array([max_arm_delta or np.inf] * 6 + [max_gripper_delta or np.inf])
        self._last: np.ndarray | None = None
        self.clipped_steps = 0   # commands with a component outside the bounds
        self.limited_steps = 0   # commands whose change was limited

    @classmethod
    def from_params(cls, robot, p) -> SafeRobot:
        return cls(robot, p.low, p.high, p.max_arm_delta, p.max_gripper_delta)

    def start_trial(self) -> None:
        """Forget the previous command (the robot was homed) and zero the counters."""
        self._last = None
        self.clipped_steps = self.limited_steps = 0

    def filter(self, action) -> np.ndarray:
        """The command the robot may execute; stops the robot and raises if there is none."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (7,):
            self.robot.stop()
            raise UnsafeActionError(f"action must have shape (7,), got {a.shape}")
        if not np.isfinite(a).all():
            self.robot.stop()
            bad = [i for i in range(7) if not np.isfinite(a[i])]
            raise UnsafeActionError(f"non-finite action component(s) {bad}: {a.tolist()}")
        out = np.clip(a, self.low, self.high)
        self.clipped_steps += bool((out != a).any())
        if self.max_delta is not None and self._last is not None:
            limited = np.clip(out, self._last - self.max_delta, self._last + self.max_delta)
            self.limited_steps += bool((limited != out).any())
            out = limited
        self._last = out
        return out

    def apply(self, action) -> np.ndarray:
        safe = self.filter(action)
        self.robot.apply(safe)
        return safe

    # The rest is the wrapped robot's.
    def connect(self) -> None:
        self.robot.connect()

    def observe(self) -> Observation:
        return self.robot.observe()

    def home(self) -> None:
        self._last = None  # the command after homing starts from scratch
        self.robot.home()

    def stop(self) -> None:
        self.robot.stop()

    def close(self) -> None:
        self.robot.close()


class Clock(Protocol):
    def now(self) -> float:
        """Seconds, monotonic."""

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


@dataclass
class RateStats:
    ticks: int = 0
    overruns: int = 0
    max_late_s: float = 0.0


class RateLoop:
    """Paces a loop at ``hz``: ``start()`` once, then ``wait()`` at the end of every step."""

    def __init__(self, hz: float, clock: Clock | None = None, tolerance_s: float = 0.002):
        self.period = 1.0 / hz
        self.clock = clock or WallClock()
        self.tolerance_s = tolerance_s
        self.stats = RateStats()
        self._deadline = 0.0

    def start(self) -> None:
        self.stats = RateStats()
        self._deadline = self.clock.now() + self.period

    def wait(self) -> None:
        now = self.clock.now()
        late = now - self._deadline
        self.stats.ticks += 1
        if late > self.tolerance_s:
            self.stats.overruns += 1
            self.stats.max_late_s = max(self.stats.max_late_s, late)
            self._deadline = now + self.period  # restart the schedule; no burst to catch up
            return
        if late < 0:
            self.clock.sleep(-late)
        self._deadline += self.period
