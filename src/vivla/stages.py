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
    metrics: str = ""  # metrics/<metrics>.json; the stage name when empty

    @property
    def metrics_file(self) -> str:
        return f"{self.metrics or self.name}.json"


def _demos(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.data.sources.scripted_demos import run_demos

    return run_demos(params, root, tracker)


def _pairs(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.data.pairs import run_pairs

    return run_pairs(params, root, tracker)


def _lat_train(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.latent.train import run_lat_train

    return run_lat_train(params, root, tracker)


def _lat_eval(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.latent.evaluate import run_lat_eval

    return run_lat_eval(params, root, tracker)


def _lat_label(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.latent.label import run_lat_label

    return run_lat_label(params, root, tracker)


def _pretrain(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.policy.train import run_pretrain

    return run_pretrain(params, root, tracker)


def _posttrain(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.policy.train import run_posttrain

    return run_posttrain(params, root, tracker)


def _policy_eval(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.policy.evaluate import run_policy_eval

    return run_policy_eval(params, root, tracker)


def _eval_libero(params: Params, root: Path, tracker: Any) -> dict[str, Any]:
    from vivla.eval.stage import run_eval_libero

    return run_eval_libero(params, root, tracker)


STAGES: dict[str, Stage] = {
    "demos": Stage("demos", "record scripted LIBERO demonstrations into an episode store",
                   "demos", _demos),
    "pairs": Stage("pairs", "pair expert videos with agent episodes of similar instructions",
                   "pairs", _pairs),
    "lat_train": Stage("lat_train", "train the latent action tokenizer variants (A3C, baselines)",
                       "lat", _lat_train),
    "lat_eval": Stage("lat_eval", "evaluate the tokenizer variants on held-out episodes",
                      "lat", _lat_eval, metrics="lat"),
    "lat_label": Stage("lat_label", "label every episode's frame pairs with latent action codes",
                       "lat", _lat_label),
    "pretrain": Stage("pretrain", "pretrain ViVLA on every seen expert-agent pair",
                      "policy", _pretrain),
    "posttrain": Stage("posttrain", "post-train ViVLA on the target robot with LoRA",
                       "policy", _posttrain),
    "policy_eval": Stage("policy_eval", "offline learning diagnostics: held-out seen scenes and unseen tasks, input ablations",
                         "policy", _policy_eval, metrics="policy"),
    "eval_libero": Stage("eval_libero", "evaluate a policy on LIBERO (seen / unseen tasks, "
                         "conditions, expert embodiment)", "eval", _eval_libero),
}
