"""One episode in memory: frames, proprioception, actions, language and ViVLA metadata."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vivla.data import schema


@dataclass
class Episode:
    """An episode as produced by a source (simulator, importer) or read from a store.

    ``frames`` maps a store feature key (``observation.images.agentview``) to a
    ``(T, H, W, 3)`` uint8 array; ``state`` is ``(T, S)`` and ``action``
    ``(T, A)`` float32 (an expert video without actions has ``A == 0``).
    ``extra`` holds further per-frame float32/int64 vectors (latent codes, ...).
    """

    task: str
    frames: dict[str, np.ndarray]
    state: np.ndarray
    action: np.ndarray
    embodiment: str = "Panda"
    role: str = "agent"
    suite: str = ""
    suite_task_index: int = -1
    split: str = "train"
    success: bool = True
    init_state_index: int = -1
    source: str = ""
    seed: int = -1
    perturbed_steps: int = 0   # frames whose sent action was a perturbation (schema.PERTURBED_KEY)
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    META_FIELDS = ("embodiment", "role", "suite", "suite_task_index", "split", "success",
                   "init_state_index", "source", "seed", "perturbed_steps")

    @property
    def length(self) -> int:
        return int(self.state.shape[0])

    def meta(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.META_FIELDS}

    def validate(self, where: str = "episode") -> None:
        """Raise ValueError naming the field whose length or dtype is wrong."""
        if not self.task:
            raise ValueError(f"{where}: field 'task' is empty")
        t = self.length
        if self.state.ndim != 2 or self.state.dtype != np.float32:
            raise ValueError(f"{where}: field 'state' must be (T, S) float32, got "
                             f"{self.state.shape} {self.state.dtype}")
        if self.action.ndim != 2 or self.action.dtype != np.float32 or len(self.action) != t:
            raise ValueError(f"{where}: field 'action' must be ({t}, A) float32, got "
                             f"{self.action.shape} {self.action.dtype}")
        for key, arr in self.frames.items():
            if arr.ndim != 4 or arr.shape[0] != t or arr.shape[-1] != 3 or arr.dtype != np.uint8:
                raise ValueError(f"{where}: frames '{key}' must be ({t}, H, W, 3) uint8, got "
                                 f"{arr.shape} {arr.dtype}")
        for key, arr in self.extra.items():
            if arr.ndim != 2 or arr.shape[0] != t:
                raise ValueError(f"{where}: extra '{key}' must be ({t}, D), got {arr.shape}")
        pushed = self.extra.get(schema.PERTURBED_KEY)
        if pushed is not None and int(pushed.sum()) != self.perturbed_steps:
            raise ValueError(f"{where}: field 'perturbed_steps' is {self.perturbed_steps} but "
                             f"extra '{schema.PERTURBED_KEY}' marks {int(pushed.sum())} frames")
