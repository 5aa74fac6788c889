"""Import a LeRobot v3.0 dataset folder into the episode store.

Read from the folder (LeRobot's v3.0 layout):

    meta/info.json                   codebase_version "v3.0", fps, features, data_path, video_path
    meta/tasks.parquet               task string (index or 'task' column) -> task_index
    meta/episodes/*/*.parquet        episode_index, length, data/chunk_index, data/file_index,
                                     videos/<key>/{chunk_index,file_index,from_timestamp}
    data/chunk-XXX/file-YYY.parquet  one row per frame
    videos/<key>/chunk-XXX/file-YYY.mp4   for features of dtype "video"

Image features stored in Parquet (``{bytes, path}`` structs of PNG/JPEG, what
the store itself writes) are decoded with Pillow; video features with PyAV,
frame by frame at ``from_timestamp + timestamp``. Cameras are renamed by a
mapping ``{"observation.images.front": "agentview", ...}`` (the target is a
simulator camera name of ``schema.CAMERA_FEATURES`` or a store feature key).
ViVLA's own ``vivla/*`` episode columns are kept when the folder has them (a
store exported by ``lerobot_export``), unless overridden.
"""

from __future__ import annotations

import functools
import io
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from PIL import Image

from vivla.data import lerobot_meta, schema
from vivla.data.episode import Episode
from vivla.data.io.common import InputError, check_output, input_fingerprint, write_episodes
from vivla.data.store import EpisodeStore

log = logging.getLogger(__name__)

SOURCE = "lerobot"
DEFAULT_TOLERANCE_S = 1e-3
_FLOAT_DTYPES = ("float32", "float64")
_NUMERIC_DTYPES = ("float32", "float64", "int32", "int64", "bool")


def parse_camera_mapping(items: Sequence[str]) -> dict[str, str]:
    """``["observation.images.front=agentview", ...]`` -> ``{src: dst}``."""
    out: dict[str, str] = {}
    for item in items:
        src, sep, dst = item.partition("=")
        if not sep or not src or not dst:
            raise InputError(f"camera mapping '{item}': expected SRC=DST")
        if src in out:
            raise InputError(f"camera mapping '{item}': '{src}' is mapped twice")
        out[src] = dst
    return out


def _store_camera_key(dst: str) -> str | None:
    if dst in schema.CAMERA_FEATURES:
        return schema.CAMERA_FEATURES[dst]
    return dst if dst in schema.CAMERA_FEATURES.values() else None


class LeRobotFolder:
    """A checked, read-only view of a LeRobot v3.0 dataset folder."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: LeRobot dataset folder not found")
        self.info_path = self.root / "meta" / "info.json"
        self.info = self._read_info()
        self.features: dict[str, dict[str, Any]] = self.info["features"]
        self.fps = float(self.info["fps"])
        self.tasks = self._read_tasks()
        self.episodes = self._read_episodes()
        self._table_cache: tuple[Path, pa.Table] | None = None

    # -- metadata ---------------------------------------------------------------------------
    def _read_info(self) -> dict[str, Any]:
        info = lerobot_meta.read_info(self.root, InputError)
        if any(f["dtype"] == "video" for f in info["features"].values()) and not info.get("video_path"):
            raise InputError(f"{self.info_path}: field 'video_path' is missing but video "
                             "features exist")
        return info

    def _read_parquet(self, path: Path, columns: list[str] | None = None) -> pa.Table:
        return lerobot_meta.read_parquet(path, InputError, columns)

    def _read_tasks(self) -> list[str]:
        return lerobot_meta.read_tasks(self.root, InputError)

    def _read_episodes(self) -> list[dict[str, Any]]:
        files = sorted((self.root / "meta" / "episodes").glob("*/*.parquet"))
        if not files:
            raise InputError(f"{self.root / 'meta' / 'episodes'}: no episode tables")
        rows: list[dict[str, Any]] = []
        for path in files:
            table = self._read_parquet(path)
            table = table.select([c for c in table.column_names if not c.startswith("stats/")])
            for key in ("episode_index", "length", "data/chunk_index", "data/file_index"):
                if key not in table.column_names:
                    raise InputError(f"{path}: field '{key}' is missing")
            for key, f in self.features.items():
                if f["dtype"] == "video":
                    for col in ("chunk_index", "file_index", "from_timestamp"):
                        if f"videos/{key}/{col}" not in table.column_names:
                            raise InputError(f"{path}: field 'videos/{key}/{col}' is missing "
                                             f"(feature '{key}' is a video)")
            for r in table.to_pylist():
                span = (r.get("dataset_to_index"), r.get("dataset_from_index"))
                if None not in span and span[0] - span[1] != r["length"]:
                    raise InputError(f"{path}: episode {r['episode_index']}: field 'length' is "
                                     f"{r['length']} but dataset_to_index - dataset_from_index "
                                     f"is {span[0] - span[1]}")
                rows.append(r)
        rows.sort(key=lambda r: r["episode_index"])
        seen = [r["episode_index"] for r in rows]
        if len(set(seen)) != len(seen):
            raise InputError(f"{files[0]}: field 'episode_index' has duplicates")
        total = self.info.get("total_episodes")
        if total is not None and total != len(rows):
            raise InputError(f"{self.info_path}: field 'total_episodes' is {total} but the episode "
                             f"tables hold {len(rows)}")
        return rows

    def data_file(self, ep: Mapping[str, Any]) -> Path:
        return self.root / self.info["data_path"].format(
            chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])

    def video_file(self, ep: Mapping[str, Any], key: str) -> Path:
        return self.root / self.info["video_path"].format(
            video_key=key, chunk_index=ep[f"videos/{key}/chunk_index"],
            file_index=ep[f"videos/{key}/file_index"])

    # -- checks -----------------------------------------------------------------------------
    def check_vector_feature(self, key: str, role: str, dtypes: tuple[str, ...]) -> int:
        """Width of a 1-D numeric feature; an error names info.json and the key otherwise."""
        f = self.features.get(key)
        if f is None:
            raise InputError(f"{self.info_path}: {role} feature '{key}' is missing; features: "
                             f"{', '.join(self.features)}")
        shape = tuple(f["shape"])
        if f["dtype"] not in dtypes or len(shape) != 1:
            raise InputError(f"{self.info_path}: {role} feature '{key}' must be 1-D "
                             f"{'/'.join(dtypes)}, got dtype {f['dtype']!r} shape {list(shape)}")
        return int(shape[0])

    def check_data_files(self, columns: dict[str, str]) -> None:
        """Every referenced data file has the columns (``name -> info dtype``) and enough rows."""
        rows: dict[Path, int] = {}
        for ep in self.episodes:
            rows[self.data_file(ep)] = rows.get(self.data_file(ep), 0) + int(ep["length"])
        lerobot_meta.check_data_files(rows, dict.fromkeys(columns), InputError, exact_rows=False)

    # -- data -------------------------------------------------------------------------------
    def episode_rows(self, ep: Mapping[str, Any], columns: list[str]) -> pa.Table:
        path = self.data_file(ep)
        if self._table_cache is None or self._table_cache[0] != path:
            self._table_cache = (path, self._read_parquet(path, columns))
        table = self._table_cache[1]
        rows = table.filter(pc.equal(table.column("episode_index"), ep["episode_index"]))
        if rows.num_rows != ep["length"]:
            raise InputError(f"{path}: field 'episode_index' has {rows.num_rows} rows of episode "
                             f"{ep['episode_index']}, meta/episodes says length {ep['length']}")
        order = np.argsort(rows.column("frame_index").to_numpy(), kind="stable")
        return rows.take(pa.array(order))


def _vectors(col: pa.ChunkedArray, width: int, path: Path, key: str) -> np.ndarray:
    arr = col.combine_chunks()
    n = len(arr)
    if arr.null_count:
        raise InputError(f"{path}: field '{key}' has {arr.null_count} null values")
    if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or \
            pa.types.is_large_list(arr.type):
        if not pa.types.is_fixed_size_list(arr.type):
            lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False)
            if np.any(lengths != width):
                raise InputError(f"{path}: field '{key}' has rows of length "
                                 f"{sorted(set(lengths.tolist()))}, info.json says {width}")
        elif arr.type.list_size != width:
            raise InputError(f"{path}: field '{key}' has width {arr.type.list_size}, info.json "
                             f"says {width}")
        values = arr.flatten()
    elif width == 1:
        values = arr
    else:
        raise InputError(f"{path}: field '{key}' has type {arr.type}, expected a list of {width}")
    if not (pa.types.is_floating(values.type) or pa.types.is_integer(values.type)
            or pa.types.is_boolean(values.type)):
        raise InputError(f"{path}: field '{key}' has values of type {values.type}, expected numbers")
    return values.to_numpy(zero_copy_only=False).reshape(n, width)


def _expected_hw(feature: dict[str, Any]) -> tuple[int, int] | None:
    shape = [int(s) for s in feature["shape"]]
    names = feature.get("names") or []
    if len(shape) != 3:
        return None
    if list(names)[:1] == ["channels"] or (shape[0] == 3 and shape[2] != 3):
        return shape[1], shape[2]
    return shape[0], shape[1]


def _decode_image(value: dict[str, Any] | None, root: Path, path: Path, key: str,
                  row: int) -> np.ndarray:
    if value is None:
        raise InputError(f"{path}: field '{key}' row {row} is null")
    data = value.get("bytes")
    try:
        if data is None:
            if not value.get("path"):
                raise InputError(f"{path}: field '{key}' row {row} has neither bytes nor path")
            src = Path(value["path"])
            data = (src if src.is_absolute() else root / src).read_bytes()
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"))
    except InputError:
        raise
    except Exception as err:
        why = str(err).split(" <")[0]  # Pillow appends the BytesIO's repr
        raise InputError(f"{path}: field '{key}' row {row} is not a readable image ({why})") from None


def _decode_video(path: Path, key: str, times: np.ndarray, tol: float) -> np.ndarray:
    """Frames of the MP4 at ``path`` nearest to ``times`` (seconds), each within ``tol``."""
    try:
        import av
    except ImportError:
        raise InputError(f"{path}: feature '{key}' is an MP4 video and PyAV (the 'av' package) "
                         "is not installed; pip install av") from None
    if not path.exists():
        raise InputError(f"{path}: missing (video of feature '{key}')")
    lo, hi = float(times.min()) - tol, float(times.max()) + tol
    got_t: list[float] = []
    got: list[np.ndarray] = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if lo > 0 and stream.time_base:
                container.seek(int(lo / stream.time_base), stream=stream, backward=True,
                               any_frame=False)
            for frame in container.decode(stream):
                if frame.time is None:
                    raise InputError(f"{path}: feature '{key}': a frame has no timestamp")
                if frame.time > hi:
                    break
                if frame.time >= lo:
                    got_t.append(float(frame.time))
                    got.append(frame.to_ndarray(format="rgb24"))
    except InputError:
        raise
    except Exception as err:  # PyAV's FFmpeg errors
        raise InputError(f"{path}: feature '{key}': cannot decode the video ({err})") from None
    if not got:
        raise InputError(f"{path}: feature '{key}': no frames between {lo:.4f}s and {hi:.4f}s")
    ts = np.asarray(got_t)
    idx = np.abs(ts[None, :] - times[:, None]).argmin(1)
    err = np.abs(ts[idx] - times)
    if np.any(err > tol):
        bad = int(np.argmax(err))
        raise InputError(f"{path}: feature '{key}': no frame within {tol}s of timestamp "
                         f"{times[bad]:.4f}s (nearest {ts[idx[bad]]:.4f}s)")
    return np.stack([got[i] for i in idx])


def load_episode(folder: LeRobotFolder, ep: Mapping[str, Any], cameras: dict[str, str],
                 state_key: str, action_key: str, extra_keys: Sequence[str], widths: dict[str, int],
                 tolerance_s: float, meta: dict[str, Any]) -> Episode:
    """One LeRobot episode as an ``Episode`` (frames renamed by ``cameras``)."""
    image_cols = [k for k in cameras if folder.features[k]["dtype"] == "image"]
    columns = ["episode_index", "frame_index", "timestamp", "task_index", state_key, action_key,
               *image_cols, *extra_keys]
    rows = folder.episode_rows(ep, list(dict.fromkeys(columns)))
    path = folder.data_file(ep)
    n = rows.num_rows
    if n == 0:
        raise InputError(f"{path}: episode {ep['episode_index']} has no frames")
    frame_index = rows.column("frame_index").to_numpy()
    if not np.array_equal(frame_index, np.arange(n)):
        raise InputError(f"{path}: field 'frame_index' of episode {ep['episode_index']} is not "
                         f"0..{n - 1}")
    ts = rows.column("timestamp").to_numpy().astype(np.float64)
    drift = np.abs((ts - ts[0]) - np.arange(n) / folder.fps)
    if np.any(drift > tolerance_s):
        bad = int(np.argmax(drift))
        raise InputError(f"{path}: field 'timestamp' of episode {ep['episode_index']} frame {bad} "
                         f"is {ts[bad]:.4f}s, not frame_index / fps ({folder.fps} fps)")
    task_idx = np.unique(rows.column("task_index").to_numpy())
    if len(task_idx) != 1 or not 0 <= int(task_idx[0]) < len(folder.tasks):
        raise InputError(f"{path}: field 'task_index' of episode {ep['episode_index']} must be one "
                         f"task of meta/tasks.parquet, got {task_idx.tolist()}")
    state = _vectors(rows.column(state_key), widths[state_key], path, state_key)
    action = _vectors(rows.column(action_key), widths[action_key], path, action_key)
    for key, arr in ((state_key, state), (action_key, action)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{path}: field '{key}' of episode {ep['episode_index']} holds NaN or "
                             "infinite values")
    frames: dict[str, np.ndarray] = {}
    for src, dst in cameras.items():
        feat = folder.features[src]
        if feat["dtype"] == "image":
            col = rows.column(src).combine_chunks()
            if not pa.types.is_struct(col.type) or col.type.get_field_index("bytes") < 0:
                raise InputError(f"{path}: field '{src}' has type {col.type}, expected an image "
                                 "struct {bytes, path}")
            arr = np.stack([_decode_image(v, folder.root, path, src, i)
                            for i, v in enumerate(col.to_pylist())])
            where = path
        else:
            where = folder.video_file(ep, src)
            arr = _decode_video(where, src, float(ep[f"videos/{src}/from_timestamp"]) + ts,
                                tolerance_s)
        hw = _expected_hw(feat)
        if hw is not None and arr.shape[1:3] != hw:
            raise InputError(f"{where}: field '{src}' frames are {arr.shape[1]}x{arr.shape[2]}, "
                             f"info.json says {hw[0]}x{hw[1]}")
        frames[_store_camera_key(dst)] = arr
    extra = {k: _vectors(rows.column(k), widths[k], path, k) for k in extra_keys}
    extra = {k: v.astype(np.int64 if np.issubdtype(v.dtype, np.integer) or v.dtype == bool
                         else np.float32) for k, v in extra.items()}
    fields = {name: ep[f"vivla/{name}"] for name in Episode.META_FIELDS
              if f"vivla/{name}" in ep and ep[f"vivla/{name}"] is not None}
    fields.update({k: v for k, v in meta.items() if v is not None})
    if schema.PERTURBED_KEY in extra:   # the count follows the per-frame flags
        fields["perturbed_steps"] = int(extra[schema.PERTURBED_KEY].sum())
    fields["source"] = SOURCE
    return Episode(task=folder.tasks[int(task_idx[0])], frames=frames,
                   state=state.astype(np.float32), action=action.astype(np.float32),
                   extra=extra, **fields)


def resolve_cameras(folder: LeRobotFolder, cameras: Mapping[str, str] | None) -> dict[str, str]:
    """Check a camera mapping against the folder's features (default: same-named features)."""
    visual = [k for k, f in folder.features.items() if f["dtype"] in ("image", "video")]
    if cameras is None:
        cameras = {k: k for k in visual if k in schema.CAMERA_FEATURES.values()}
        if visual and not cameras:
            raise InputError(f"{folder.info_path}: no camera mapping given and no feature is named "
                             f"like the store's ({', '.join(schema.CAMERA_FEATURES.values())}); "
                             f"map some of {', '.join(visual)} with --camera SRC=DST")
    out: dict[str, str] = {}
    targets: dict[str, str] = {}
    for src, dst in cameras.items():
        if src not in folder.features or src not in visual:
            raise InputError(f"{folder.info_path}: camera mapping '{src}={dst}': field '{src}' is "
                             f"not an image/video feature of the dataset; those are: "
                             f"{', '.join(visual) or 'none'}")
        key = _store_camera_key(dst)
        if key is None:
            raise InputError(f"{folder.info_path}: camera mapping '{src}={dst}': unknown camera "
                             f"'{dst}'; known: {', '.join(schema.CAMERA_FEATURES)}")
        if key in targets:
            raise InputError(f"{folder.info_path}: camera mapping: '{targets[key]}' and '{src}' "
                             f"both map to '{dst}'")
        targets[key] = src
        shape = [int(s) for s in folder.features[src]["shape"]]
        if len(shape) != 3 or 3 not in (shape[0], shape[2]):
            raise InputError(f"{folder.info_path}: field 'features.{src}.shape' is {shape}, "
                             "expected an RGB image (H, W, 3)")
        out[src] = dst
    return out


def import_lerobot(folder: str | Path, out: str | Path, *, cameras: Mapping[str, str] | None = None,
                   state_key: str = schema.STATE_KEY, action_key: str = schema.ACTION_KEY,
                   extra_keys: Sequence[str] = (), embodiment: str | None = None,
                   role: str | None = None, suite: str | None = None, split: str | None = None,
                   tolerance_s: float = DEFAULT_TOLERANCE_S, overwrite: bool = False,
                   resume: bool = True) -> EpisodeStore:
    """Import a LeRobot v3.0 dataset folder into the store at ``out``; returns the store.

    ``embodiment`` defaults to the episodes' ``vivla/embodiment``, else info.json's
    ``robot_type``, else "unknown"; ``suite`` to ``vivla/suite``, else the folder name.
    """
    out = Path(out)
    src = LeRobotFolder(folder)
    check_output(out, overwrite, [src.root])
    cams = resolve_cameras(src, cameras)
    widths = {state_key: src.check_vector_feature(state_key, "state", _FLOAT_DTYPES),
              action_key: src.check_vector_feature(action_key, "action", _FLOAT_DTYPES)}
    if schema.PERTURBED_KEY in src.features and schema.PERTURBED_KEY not in extra_keys:
        # which stored actions were not the ones sent: training needs it to read the actions
        extra_keys = [*extra_keys, schema.PERTURBED_KEY]
    for key in extra_keys:
        widths[key] = src.check_vector_feature(key, "extra", _NUMERIC_DTYPES)
    needed = {"episode_index": "int64", "frame_index": "int64", "timestamp": "float32",
              "task_index": "int64", **{k: "" for k in widths},
              **{k: "" for k in cams if src.features[k]["dtype"] == "image"}}
    src.check_data_files(needed)
    meta = {"embodiment": embodiment, "role": role, "suite": suite, "split": split}
    defaults = {"embodiment": src.info.get("robot_type") or "unknown", "role": "agent",
                "suite": src.root.resolve().name}
    jobs = []
    for ep in src.episodes:
        ep_meta = dict(meta)
        for k, v in defaults.items():
            if ep_meta[k] is None and not ep.get(f"vivla/{k}"):
                ep_meta[k] = v
        jobs.append((f"ep{int(ep['episode_index']):06d}",
                     functools.partial(load_episode, src, ep, cams, state_key, action_key,
                                       list(extra_keys), widths, tolerance_s, ep_meta)))
    options = {"cameras": cams, "state_key": state_key, "action_key": action_key,
               "extra_keys": list(extra_keys), "meta": meta, "tolerance_s": tolerance_s}
    store = write_episodes(jobs, out, fps=src.fps, robot_type=src.info.get("robot_type"),
                           fingerprint=input_fingerprint([src.root], options), resume=resume)
    log.info("%s: imported %d episodes from %s", out, len(jobs), src.root)
    return store
