"""Contact sheet: a PNG with a few frames per task and embodiment of a store, to look at."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from vivla.atomic import write_bytes_atomic
from vivla.data.store import EpisodeStore


def contact_sheet(store: EpisodeStore, out: str | Path, frames_per_episode: int = 5,
                  image_key: str | None = None, thumb: int = 64, max_rows: int = 60) -> Path:
    """One row per task, one block of evenly spaced frames per embodiment (first episode).

    Embodiments sit side by side, so a Panda demo and the UR5e expert video of the
    same task can be compared at a glance; an empty block means no episode.
    """
    key = image_key or store.image_keys[0]
    firsts: dict[tuple[str, str], int] = {}
    for ep in store.episodes:
        firsts.setdefault((ep["tasks"][0], ep["vivla/embodiment"]), ep["episode_index"])
    if not firsts:
        raise ValueError(f"{store.root}: no episodes to show")
    tasks = sorted({t for t, _ in firsts})[:max_rows]
    embodiments = sorted({e for _, e in firsts})
    h, w = store.features[key]["shape"][:2]
    tw, th = thumb, max(1, round(thumb * h / w))
    label_h, gap = 14, 6
    block_w = tw * frames_per_episode + gap
    sheet = Image.new("RGB", (block_w * len(embodiments), label_h + (th + label_h) * len(tasks)),
                      "white")
    draw = ImageDraw.Draw(sheet)
    for b, emb in enumerate(embodiments):
        draw.text((b * block_w + 2, 1), emb, fill="black")
    for r, task in enumerate(tasks):
        y = label_h + r * (th + label_h)
        draw.text((2, y + 1), task, fill="black")
        for b, emb in enumerate(embodiments):
            e = firsts.get((task, emb))
            if e is None:
                continue
            length = store.episodes[e]["length"]
            idx = np.linspace(0, length - 1, frames_per_episode).round().astype(int)
            for c, frame in enumerate(store.read_frames(e, key, idx)):
                img = Image.fromarray(frame).resize((tw, th), Image.BILINEAR)
                sheet.paste(img, (b * block_w + c * tw, y + label_h))
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    return write_bytes_atomic(out, buf.getvalue())
