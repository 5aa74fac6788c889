"""Small synthetic episodes with two cameras, and a store written from them."""

import numpy as np

from vivla.data.episode import Episode
from vivla.data.store import EpisodeStoreWriter

AGENT = "observation.images.agentview"
WRIST = "observation.images.wrist"


def make_episode(rng, length, task, **meta):
    return Episode(
        task=task,
        frames={AGENT: rng.integers(0, 256, (length, 12, 16, 3), dtype=np.uint8),
                WRIST: rng.integers(0, 256, (length, 12, 16, 3), dtype=np.uint8)},
        state=rng.normal(size=(length, 8)).astype(np.float32),
        action=rng.uniform(-1, 1, size=(length, 7)).astype(np.float32),
        extra={"latent_codes": rng.integers(0, 16, (length, 4))},
        **meta,
    )


def write(root, episodes, **kw):
    w = EpisodeStoreWriter(root, fps=20, robot_type="Panda", **kw)
    for i, ep in enumerate(episodes):
        w.add(ep, f"ep-{i:03d}")
    return w.finalize()
