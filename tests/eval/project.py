"""A tiny project root for evaluation tests: an expert store and the pairs stage's episode table."""

from pathlib import Path

import numpy as np

from vivla.config import SplitParams, parse_params
from vivla.data.episode import Episode
from vivla.data.pairs import EPISODES_FILE, episode_table
from vivla.data.split import TaskSplit
from vivla.data.store import EpisodeStore, EpisodeStoreWriter

TASK0 = "pick up the alphabet soup and place it in the basket"


def make_expert_project(root: Path, episodes: list[dict]) -> Path:
    """``data/demos`` with one short synthetic video per entry, and ``data/pairs/episodes.parquet``.

    Each entry: robot, init (init state index), task_index, length; the frames are
    random but distinct per episode (their content plays no role for the harness).
    """
    rng = np.random.default_rng(0)
    writer = EpisodeStoreWriter(root / "data/demos", fps=20, robot_type="Panda+UR5e")
    for k, e in enumerate(episodes):
        n = e.get("length", 6)
        writer.add(Episode(
            task=e.get("task", TASK0),
            frames={"observation.images.agentview":
                    rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8)},
            state=np.zeros((n, 8), np.float32), action=np.zeros((n, 7), np.float32),
            embodiment=e["robot"], role="agent" if e["robot"] == "Panda" else "expert",
            suite=e.get("suite", "libero_object"), suite_task_index=e.get("task_index", 0),
            init_state_index=e["init"], source="test"), f"ep{k:03d}")
    writer.finalize()
    table = episode_table({"data/demos": EpisodeStore(root / "data/demos")},
                          TaskSplit(SplitParams(), unseen=[]))
    (root / "data/pairs").mkdir(parents=True, exist_ok=True)
    table.to_parquet(root / "data/pairs" / EPISODES_FILE, index=False)
    return root


def eval_params(**eval_overrides):
    ev = {"policy": {"kind": "random"}, "suites": ["libero_object"],
          "tasks": {"libero_object": [0]}, "trials_per_task": 2, "workers": 2,
          "expert_embodiments": ["Panda"], "videos_per_task": 0}
    ev.update(eval_overrides)
    return parse_params({"sim": {"cameras": ["agentview"], "image_size": 32},
                         "eval": ev, "tracking": {"enabled": False}})
