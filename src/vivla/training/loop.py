"""The step loop both trainers share: resume, progress bar, MLflow logging, checkpoints."""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from vivla.training.checkpoint import CheckpointError

log = logging.getLogger(__name__)


class Resumable(Protocol):
    step: int

    def save(self, folder: Path) -> None: ...

    def load(self, folder: Path) -> None: ...


def run_steps(name: str, trainer: Resumable, step: Callable[[], dict[str, float]], steps: int,
              log_every: int, checkpoint_every: int, ckpt: Path,
              postfix: Callable[[dict[str, float]], str], tracker=None,
              main_process: bool = True) -> dict[str, Any]:
    """Resume from ``ckpt`` if it is this configuration's, then step until ``steps``.

    Returns the mean of the last 20 steps' metrics, the seconds spent and the step
    resumed from. The checkpoint is left for the caller to delete after the final save.
    """
    resumed_from = 0
    if ckpt.exists():
        try:
            trainer.load(ckpt)
            resumed_from = trainer.step
        except CheckpointError:
            if main_process:
                shutil.rmtree(ckpt)  # another configuration's state: start over
    t0 = time.perf_counter()
    history: list[dict[str, float]] = []
    bar = tqdm(total=steps, initial=trainer.step, desc=name, unit="step", disable=not main_process)
    while trainer.step < steps:
        m = step()
        history.append(m)
        bar.update()
        if trainer.step % log_every == 0 or trainer.step == steps:
            bar.set_postfix_str(postfix(m))
            if main_process:   # timestamped, for logs of long runs (tqdm only redraws a line)
                log.info("%s step %d/%d: %s", name, trainer.step, steps, postfix(m))
            if tracker is not None:
                tracker.log_metrics({f"{name}/{k}": v for k, v in m.items()}, step=trainer.step)
        if trainer.step % checkpoint_every == 0 and trainer.step < steps:
            trainer.save(ckpt)
    bar.close()
    last = history[-min(len(history), 20):]
    keys = sorted({k for h in last for k in h})
    return {"final_window_mean": {k: float(np.mean([h[k] for h in last if k in h])) for k in keys},
            "seconds": time.perf_counter() - t0, "resumed_from_step": resumed_from}
