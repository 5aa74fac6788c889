"""Synthetic episodes of a square moving across a plain background, one look per embodiment."""

import numpy as np

from vivla.data.episode import Episode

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
