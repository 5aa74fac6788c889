"""Contact sheet: a PNG with a few frames per (task, embodiment) of a store, to look at."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from vivla.atomic import write_bytes_atomic
from vivla.data.store import EpisodeStore


def contact_sheet(store: EpisodeStore, out: str | Path, frames_per_row: int = 6,
                  image_key: str | None = None, max_rows: int = 40) -> Path:
    """One row per (task, embodiment): evenly spaced frames of its first episode."""
    key = image_key or store.image_keys[0]
    firsts: dict[tuple[str, str], int] = {}
    for ep in store.episodes:
        firsts.setdefault((ep["tasks"][0], ep["vivla/embodiment"]), ep["episode_index"])
    rows = sorted(firsts.items())[:max_rows]
    if not rows:
        raise ValueError(f"{store.root}: no episodes to show")
    h, w = store.features[key]["shape"][:2]
    label_h = 14
    sheet = Image.new("RGB", (w * frames_per_row, (h + label_h) * len(rows)), "white")
    draw = ImageDraw.Draw(sheet)
    for r, ((task, embodiment), e) in enumerate(rows):
        length = store.episodes[e]["length"]
        idx = np.linspace(0, length - 1, frames_per_row).round().astype(int)
        for c, frame in enumerate(store.read_frames(e, key, idx)):
            sheet.paste(Image.fromarray(frame), (c * w, r * (h + label_h) + label_h))
        draw.text((2, r * (h + label_h) + 1), f"[{embodiment}] {task} (ep {e}, {length} frames)",
                  fill="black")
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    return write_bytes_atomic(out, buf.getvalue())
