"""Stage ``lat_label``: latent action codes for every frame of every episode.

The labelling tokenizer variant (``lat.label_variant``, A3C by default) encodes each
(t, t+H) pair of every episode of every store listed by ``pairs`` (seen and
unseen: the expert videos of unseen tasks need codes at evaluation; training
stages still read only seen episodes). Written atomically to
``lat.labels/labels.parquet``: store, episode_index, frame_index (t), codes
(l_z code indices), with the tokenizer's folder and config in ``labels.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from tqdm import tqdm

from vivla.atomic import atomic_directory
from vivla.config import Params
from vivla.data.store import EpisodeStore
from vivla.latent.data import episode_table, to_model_frames
from vivla.models.latent_action import LatentActionTokenizer

LABELS_FILE = "labels.parquet"


@torch.no_grad()
def episode_codes(model: LatentActionTokenizer, frames: np.ndarray, horizon: int,
                  batch: int = 64) -> np.ndarray:
    """Codes (T - H, l_z) of the pairs (t, t+H), t = 0 .. T-H-1, of uint8 frames (T, H, W, 3)."""
    x = to_model_frames(torch.from_numpy(frames), model.config.image_size)
    out = []
    for a in range(0, len(x) - horizon, batch):
        t = torch.arange(a, min(a + batch, len(x) - horizon))
        out.append(model.tokenize(x[t], x[t + horizon]).numpy())
    lz = model.config.num_latent_tokens
    return np.concatenate(out) if out else np.zeros((0, lz), np.int64)


def read_labels(path: str | Path) -> dict[tuple[str, int], np.ndarray]:
    """(store, episode_index) -> codes (T - H, l_z) int16."""
    table = pq.read_table(Path(path) / LABELS_FILE).to_pandas()
    out = {}
    for (store, ep), rows in table.groupby(["store", "episode_index"], sort=False):
        rows = rows.sort_values("frame_index")
        out[(store, int(ep))] = np.stack(rows.codes.to_numpy()).astype(np.int16)
    return out


def run_lat_label(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    lat = params.lat
    variant = lat.labelling_variant
    model_dir = root / lat.output / variant
    model = LatentActionTokenizer.from_pretrained(model_dir).eval()
    table = episode_table(root, lat.pairs)
    stores = {name: EpisodeStore(root / name) for name in table.store.unique()}
    cols: dict[str, list] = {"store": [], "episode_index": [], "frame_index": [], "codes": []}
    usage = np.zeros(model.config.codebook_size, np.int64)
    for r in tqdm(table.itertuples(), total=len(table), desc="lat_label", unit="episode"):
        frames = stores[r.store].read_frames(int(r.episode_index), lat.image_key)
        codes = episode_codes(model, frames, lat.horizon).astype(np.int16)
        usage += np.bincount(codes.flatten(), minlength=len(usage))
        cols["store"] += [r.store] * len(codes)
        cols["episode_index"] += [int(r.episode_index)] * len(codes)
        cols["frame_index"] += list(range(len(codes)))
        cols["codes"] += list(codes)
    table_out = pa.table({
        "store": pa.array(cols["store"], pa.string()),
        "episode_index": pa.array(cols["episode_index"], pa.int64()),
        "frame_index": pa.array(cols["frame_index"], pa.int64()),
        "codes": pa.array([c.tolist() for c in cols["codes"]],
                          pa.list_(pa.int16(), model.config.num_latent_tokens)),
    })
    with atomic_directory(root / lat.labels) as tmp:
        pq.write_table(table_out, tmp / LABELS_FILE)
        (tmp / "labels.json").write_text(json.dumps(
            {"tokenizer": str(model_dir.relative_to(root)), "variant": variant,
             "horizon": lat.horizon, "image_key": lat.image_key,
             "codebook_size": model.config.codebook_size,
             "num_latent_tokens": model.config.num_latent_tokens}, indent=2))
    share = usage / max(usage.sum(), 1)
    nz = share[share > 0]
    return {"episodes": len(table), "labelled_pairs": len(table_out), "variant": variant,
            "code_perplexity": float(np.exp(-(nz * np.log(nz)).sum())) if len(nz) else 0.0,
            "codes_used": int((usage > 0).sum())}
