"""The pipeline's stages, one registry: name -> help, params section, entry point
(a plain function ``(params, root, tracker) -> metrics`` beside its domain code), metrics file.

The CLI, ``dvc.yaml`` and the Prefect flow all go through this table; a stage
function knows nothing about any of them and is called directly by tests.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Any

from vivla.config import Params


@dataclass(frozen=True)
class Stage:
    name: str
    help: str
    section: str  # the params.yaml section the stage reads
    entry: str    # "module:function", imported when the stage runs (the CLI starts fast)
    metrics: str = ""  # metrics/<metrics>.json; the stage name when empty

    @property
    def metrics_file(self) -> str:
        return f"{self.metrics or self.name}.json"

    @property
    def module(self) -> str:
        return self.entry.partition(":")[0]

    def run(self, params: Params, root: Path, tracker: Any) -> dict[str, Any]:
        module, _, function = self.entry.partition(":")
        fn: Callable[[Params, Path, Any], dict[str, Any]] = getattr(import_module(module), function)
        return fn(params, root, tracker)


def _stages(*stages: Stage) -> dict[str, Stage]:
    return {s.name: s for s in stages}


STAGES: dict[str, Stage] = _stages(
    Stage("demos", "record scripted LIBERO demonstrations into an episode store", "demos",
          "vivla.data.sources.scripted_demos:run_demos"),
    Stage("human_demos", "synthetic human demonstrations (a hand along scripted trajectories)",
          "human2robot", "vivla.human2robot.stage:run_human_demos"),
    Stage("human2robot", "turn human demonstrations into robot episodes (Panda, UR5e) and "
          "expert videos", "human2robot", "vivla.human2robot.stage:run_human2robot"),
    Stage("pairs", "pair expert videos with agent episodes of similar instructions", "pairs",
          "vivla.data.pairs:run_pairs"),
    Stage("lat_train", "train the latent action tokenizer variants (A3C, baselines)", "lat",
          "vivla.latent.train:run_lat_train"),
    Stage("lat_eval", "evaluate the tokenizer variants on held-out episodes", "lat",
          "vivla.latent.evaluate:run_lat_eval", metrics="lat"),
    Stage("lat_label", "label every episode's frame pairs with latent action codes", "lat",
          "vivla.latent.label:run_lat_label"),
    Stage("pretrain", "pretrain ViVLA on every seen expert-agent pair", "policy",
          "vivla.policy.train:run_pretrain"),
    Stage("posttrain", "post-train ViVLA on the target robot with LoRA", "policy",
          "vivla.policy.train:run_posttrain"),
    Stage("policy_eval", "offline learning diagnostics: held-out seen scenes and unseen "
          "tasks, input ablations", "policy", "vivla.policy.evaluate:run_policy_eval",
          metrics="policy"),
    Stage("eval_libero", "evaluate a policy on LIBERO (seen / unseen tasks, conditions, "
          "expert embodiment)", "eval", "vivla.eval.stage:run_eval_libero"),
)
