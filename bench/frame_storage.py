"""Frames as PNG image columns vs MP4 video: bytes per frame and random-access read time.

    .venv/bin/python bench/frame_storage.py data/demos --episodes 3

Takes real episodes from a store and, side by side in one run, measures for each
camera: PNG bytes per frame (as stored) and decode time of one frame at a random
index; H.264 MP4 (PyAV, yuv420p, crf 18 and 28) bytes per frame and the time to
read one frame at a random index (seek to the previous key frame and decode on).
"""

from __future__ import annotations

import argparse
import io
import time

import av
import numpy as np

from vivla.data.store import EpisodeStore, decode_png


def encode_mp4(frames: np.ndarray, fps: int, crf: int, gop: int) -> bytes:
    buf = io.BytesIO()
    with av.open(buf, mode="w", format="mp4") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": str(crf), "g": str(gop)}
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return buf.getvalue()


def read_mp4_frame(data: bytes, index: int, fps: int) -> np.ndarray:
    with av.open(io.BytesIO(data)) as inp:
        stream = inp.streams.video[0]
        target = index / fps
        inp.seek(int(target / stream.time_base), stream=stream, backward=True, any_frame=False)
        for frame in inp.decode(stream):
            if frame.time is not None and frame.time >= target - 1e-6:
                return frame.to_ndarray(format="rgb24")
    raise IndexError(index)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--reads", type=int, default=30)
    args = ap.parse_args()
    store = EpisodeStore(args.store)
    fps = int(store.fps)
    rng = np.random.default_rng(0)
    rows: dict[str, list[float]] = {}
    for e in range(min(args.episodes, len(store))):
        for key in store.image_keys:
            col = store._column(e, key).field("bytes")
            pngs = [col[i].as_py() for i in range(len(col))]
            frames = np.stack([decode_png(b) for b in pngs])
            idx = rng.integers(0, len(frames), args.reads)
            t0 = time.perf_counter()
            for i in idx:
                decode_png(pngs[i])
            rows.setdefault("png", []).append(
                [sum(map(len, pngs)) / len(pngs), (time.perf_counter() - t0) / args.reads * 1e3, 0.0])
            for crf in (18, 28):
                data = encode_mp4(frames, fps, crf, gop=fps)
                t0 = time.perf_counter()
                err = 0.0
                for i in idx:
                    err = max(err, float(np.abs(read_mp4_frame(data, int(i), fps).astype(int)
                                                - frames[i]).mean()))
                rows.setdefault(f"mp4 crf{crf}", []).append(
                    [len(data) / len(frames), (time.perf_counter() - t0) / args.reads * 1e3, err])
    base = np.mean(rows["png"], axis=0)
    print(f"{'format':<10} {'bytes/frame':>11} {'size ratio':>10} {'read ms/frame':>13} "
          f"{'read ratio':>10} {'mean abs err':>12}")
    for name, vals in rows.items():
        v = np.mean(vals, axis=0)
        print(f"{name:<10} {v[0]:>11.0f} {v[0] / base[0]:>10.3f} {v[1]:>13.2f} "
              f"{v[1] / base[1]:>10.1f} {v[2]:>12.2f}")


if __name__ == "__main__":
    main()
