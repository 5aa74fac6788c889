"""Frame pairs (I_t, I_{t+H}) for the tokenizer, from the episodes the split allows.

The ``pairs`` stage's ``episodes.parquet`` lists every episode of every store
with its split; training reads only ``seen`` episodes, so no episode of an
unseen task reaches the tokenizer. Batches are drawn by step (``step_batch``):
batch k is a pure function of (seed, k), so a resumed run sees exactly the
batches an uninterrupted run would have seen. Frames are decoded and resized
once per episode and kept (up to ``cache_mb``): PNG decoding per pair cost more
than a tiny tokenizer step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F

from vivla.data import schema
from vivla.data.dataset import FrameWindowDataset
from vivla.data.pairs import EPISODES_FILE
from vivla.data.split import SEEN, UNSEEN
from vivla.data.store import EpisodeStore


def episode_table(root: Path, pairs_dir: str) -> pd.DataFrame:
    path = root / pairs_dir / EPISODES_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path}: missing; run the `pairs` stage first")
    return pd.read_parquet(path)


@dataclass
class FramePairs:
    """Frame pairs of some episodes of several stores, with an embodiment id per pair."""

    windows: list[FrameWindowDataset]
    embodiment_ids: list[np.ndarray]     # per window dataset: embodiment id per episode index
    embodiments: list[str]               # id -> name
    image_size: int
    cache_mb: float = 1024.0             # resized frames kept in memory (float32)
    _cache: dict = field(default_factory=dict, repr=False)
    _cached_bytes: int = 0

    @classmethod
    def from_table(cls, root: Path, table: pd.DataFrame, image_key: str, horizon: int,
                   stride: int, image_size: int, embodiments: list[str] | None = None
                   ) -> FramePairs:
        names = embodiments or sorted(table.embodiment.unique())
        windows, ids = [], []
        for store_name, rows in table.groupby("store", sort=True):
            store = EpisodeStore(root / store_name)
            windows.append(FrameWindowDataset(store, offsets=(0, horizon), image_keys=[image_key],
                                              vector_keys=[schema.STATE_KEY],
                                              episodes=rows.episode_index.tolist(), stride=stride))
            emb = np.full(len(store), -1, dtype=np.int64)
            emb[rows.episode_index.to_numpy()] = [names.index(e) for e in rows.embodiment]
            ids.append(emb)
        return cls(windows, ids, names, image_size)

    def __len__(self) -> int:
        return sum(len(w) for w in self.windows)

    def _locate(self, i: int) -> tuple[int, int]:
        for k, w in enumerate(self.windows):
            if i < len(w):
                return k, i
            i -= len(w)
        raise IndexError(i)

    def item(self, i: int) -> dict[str, torch.Tensor]:
        k, j = self._locate(int(i))
        w = self.windows[k]
        it = w[j]
        frames = it[w.image_keys[0]]                                  # (2, H, W, 3) uint8
        return {"frames": frames, "state": it[schema.STATE_KEY],
                "embodiment": torch.tensor(self.embodiment_ids[k][int(it["episode_index"])]),
                "episode_index": it["episode_index"], "frame_index": it["frame_index"],
                "source": torch.tensor(k)}

    def _episode(self, k: int, episode: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(model frames (T, 3, S, S), state (T, D)) of one episode, or None past the budget."""
        key = (k, episode)
        if key not in self._cache:
            store = self.windows[k].store
            nbytes = store.episodes[episode]["length"] * 3 * self.image_size ** 2 * 4
            if self._cached_bytes + nbytes > self.cache_mb * 2 ** 20:
                return None
            frames = to_model_frames(torch.from_numpy(store.read_frames(
                episode, self.windows[k].image_keys[0])), self.image_size)
            state = torch.from_numpy(np.array(store.read_vectors(episode, schema.STATE_KEY)))
            self._cache[key] = (frames, state)
            self._cached_bytes += nbytes
        return self._cache[key]

    def _pair(self, i: int) -> dict[str, torch.Tensor]:
        k, j = self._locate(int(i))
        w = self.windows[k]
        e, t = (int(v) for v in w._index[j])
        cached = self._episode(k, e)
        if cached is None:                       # over the cache budget: decode this pair
            it = self.item(i)
            frames = to_model_frames(it["frames"], self.image_size)
            return {"frames": frames, "state": it["state"], "embodiment": it["embodiment"],
                    "episode_index": it["episode_index"], "frame_index": it["frame_index"],
                    "source": it["source"]}
        at = t + w.offsets
        return {"frames": cached[0][at], "state": cached[1][at],
                "embodiment": torch.tensor(self.embodiment_ids[k][e]),
                "episode_index": torch.tensor(e), "frame_index": torch.tensor(t),
                "source": torch.tensor(k)}

    def batch(self, indices: np.ndarray) -> dict[str, torch.Tensor]:
        items = [self._pair(i) for i in indices]
        frames = torch.stack([it["frames"] for it in items])          # (B, 2, 3, S, S)
        out = {"frame_t": frames[:, 0], "frame_th": frames[:, 1]}
        for key in ("embodiment", "episode_index", "frame_index", "source"):
            out[key] = torch.stack([it[key] for it in items])
        out["state"] = torch.stack([it["state"] for it in items])
        return out


def to_model_frames(frames: torch.Tensor, size: int) -> torch.Tensor:
    """uint8 (N, H, W, 3) -> float (N, 3, size, size) in [0, 1] (antialiased resize)."""
    x = frames.permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-1] != size or x.shape[-2] != size:
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True,
                          align_corners=False)
    return x.clamp(0, 1)


def step_batch(n: int, batch_size: int, seed: int, step: int) -> np.ndarray:
    """Indices of the batch of optimisation step ``step`` (with replacement)."""
    return np.random.default_rng([seed, step]).integers(0, n, batch_size)


def split_tables(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(trainable seen episodes, held-out unseen episodes)."""
    return table[table.split == SEEN], table[table.split == UNSEEN]
