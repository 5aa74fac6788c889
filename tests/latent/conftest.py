"""A synthetic two-embodiment store with real motion, and its episode table (split)."""

import pytest

from tests.latent.squares import LOOKS, MOVES, square_episode
from vivla.config import SplitParams
from vivla.data.pairs import EPISODES_FILE, distinct_instructions, episode_table
from vivla.data.split import TaskSplit, UnseenTask
from vivla.data.store import EpisodeStore, EpisodeStoreWriter


@pytest.fixture(scope="session")
def square_project(tmp_path_factory):
    root = tmp_path_factory.mktemp("squares")
    writer = EpisodeStoreWriter(root / "data/demos", fps=20)
    k = 0
    for task in MOVES:
        for robot in LOOKS:
            for init in range(2):
                writer.add(square_episode(task, robot, init), f"e{k}")
                k += 1
    store = writer.finalize()
    split = TaskSplit(SplitParams(unseen={}),
                      unseen=[UnseenTask("synthetic", 3, "move the square down")])
    table = episode_table({"data/demos": EpisodeStore(store.root)}, split)
    _, table["instruction_id"] = distinct_instructions(table)
    (root / "data/pairs").mkdir(parents=True)
    table.to_parquet(root / "data/pairs" / EPISODES_FILE)
    return root
