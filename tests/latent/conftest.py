"""A synthetic two-embodiment store with real motion, and its episode table (split)."""

import numpy as np
import pytest

from vivla.config import SplitParams
from vivla.data.episode import Episode
from vivla.data.pairs import EPISODES_FILE, distinct_instructions, episode_table
from vivla.data.split import TaskSplit, UnseenTask
from vivla.data.store import EpisodeStore, EpisodeStoreWriter

MOVES = {"move the square left": (0, -1), "move the square right": (0, 1),
         "move the square up": (-1, 0), "move the square down": (1, 0)}
LOOKS = {"Panda": ((200, 40, 40), 90), "UR5e": ((40, 60, 220), 160)}  # square colour, background


def square_episode(task, robot, init, size=32, length=16):
    (dy, dx), (color, bg) = MOVES[task], LOOKS[robot]
    frames = np.full((length, size, size, 3), bg, np.uint8)
    y0, x0 = 8 + 4 * (init % 3), 8 + 3 * (init % 4)
    state = np.zeros((length, 8), np.float32)
    for t in range(length):
        y, x = y0 + dy * t, x0 + dx * t
        frames[t, max(y, 0):y + 6, max(x, 0):x + 6] = color
        state[t, :2] = (y, x)
    return Episode(task=task, frames={"observation.images.agentview": frames}, state=state,
                   action=np.zeros((length, 7), np.float32), embodiment=robot,
                   role="agent" if robot == "Panda" else "expert", suite="synthetic",
                   suite_task_index=list(MOVES).index(task), init_state_index=init)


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
