"""What an evaluation harness needs from a policy: slots, episodes, batched actions.

A harness runs several environments at once (one per worker process) and asks
the policy for all of their actions in one call, so a neural policy can batch
them. Each environment owns a *slot*; an episode starts with ``reset(slot, ...)``
(the expert video and instruction are fixed for the whole episode, so a policy
may encode them once there) and every control step calls ``act`` with the
observations of the slots that are still running.

Observations are what ``vivla.sim.env.LiberoEnv`` returns:
``{"images": {camera: uint8 (H, W, 3)}, "state": float (8,)}``. ``act`` returns,
per slot, an action chunk ``float (n, 7)`` (n >= 1) that the harness executes
open loop before asking again.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

Observation = dict[str, Any]


@runtime_checkable
class BatchPolicy(Protocol):
    def reset(self, slot: int, expert_video: np.ndarray | None, instruction: str | None) -> None:
        """Start an episode in ``slot``: expert video uint8 (T, H, W, 3) or None, instruction or None."""

    def act(self, observations: dict[int, Observation]) -> dict[int, np.ndarray]:
        """Action chunks float (n, 7) for the given slots (one batched call)."""
