"""The pipeline's stages: name -> plain function ``(params, root, tracker) -> metrics``.

The CLI, ``dvc.yaml`` and the Prefect flow all go through this table; a stage
function knows nothing about any of them and is called directly by tests.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vivla.config import Params


@dataclass(frozen=True)
class Stage:
    name: str
    help: str
    section: str  # the params.yaml section the stage reads
    run: Callable[[Params, Path, Any], dict[str, Any]]


def _demos(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.data.sources.scripted_demos import run_demos

    return run_demos(params, root, tracker)


def _pairs(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.data.pairs import run_pairs

    return run_pairs(params, root, tracker)


STAGES: dict[str, Stage] = {
    "demos": Stage("demos", "record scripted LIBERO demonstrations into an episode store",
                   "demos", _demos),
    "pairs": Stage("pairs", "pair expert videos with agent episodes of similar instructions",
                   "pairs", _pairs),
}
