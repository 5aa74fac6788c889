"""PyTorch datasets over an episode store: frame windows at given offsets.

``FrameWindowDataset(store, offsets=(0, H))`` yields the tokenizer's
``(I_t, I_{t+H})`` pairs; ``offsets=range(0, T, s)`` with ``stride`` large
yields an expert clip. Only anchors whose whole window lies inside the episode
are indexed, so no window is padded.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from vivla.data import schema
from vivla.data.store import EpisodeStore


class FrameWindowDataset(Dataset):
    """Windows ``frames[t + offsets]`` of chosen image and vector features.

    Each item is a dict: every image key maps to a ``(len(offsets), H, W, 3)``
    uint8 tensor, every vector key to ``(len(offsets), D)``, plus
    ``episode_index`` and ``frame_index`` (the anchor t).
    """

    def __init__(self, store: EpisodeStore, offsets: Sequence[int] = (0, 1),
                 image_keys: Sequence[str] | None = None,
                 vector_keys: Sequence[str] = (schema.STATE_KEY, schema.ACTION_KEY),
                 episodes: Sequence[int] | None = None, stride: int = 1):
        if not offsets:
            raise ValueError("offsets must not be empty")
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        self.store = store
        self.offsets = np.asarray(offsets, dtype=np.int64)
        self.image_keys = list(store.image_keys if image_keys is None else image_keys)
        self.vector_keys = list(vector_keys)
        for key in [*self.image_keys, *self.vector_keys]:
            if key not in store.features:
                raise KeyError(f"{store.root}: no feature '{key}'; features: "
                               f"{', '.join(store.features)}")
        episodes = range(len(store)) if episodes is None else episodes
        lo, hi = int(self.offsets.min()), int(self.offsets.max())
        index = []
        for e in episodes:
            length = store.episodes[e]["length"]
            anchors = np.arange(max(0, -lo), length - max(hi, 0), stride)
            index.append(np.stack([np.full_like(anchors, e), anchors], axis=1))
        self._index = np.concatenate(index) if index else np.zeros((0, 2), dtype=np.int64)

    def __len__(self) -> int:
        return len(self._index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        e, t = (int(v) for v in self._index[i])
        frames = t + self.offsets
        item: dict[str, torch.Tensor] = {
            "episode_index": torch.tensor(e), "frame_index": torch.tensor(t)}
        for key in self.image_keys:
            item[key] = torch.from_numpy(self.store.read_frames(e, key, frames))
        for key in self.vector_keys:
            item[key] = torch.from_numpy(np.ascontiguousarray(
                self.store.read_vectors(e, key, frames)))
        return item
