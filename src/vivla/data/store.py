"""The episode store: write (atomic, resumable) and read (validated) LeRobot v3 folders.

Writing goes through ``EpisodeStoreWriter``: each finished episode is written
at once as its own shard under ``<root>.partial/`` (so an interrupted job
resumes with the episodes it already has), and ``finalize()`` consolidates the
shards into the LeRobot v3 layout inside a temporary folder that is renamed
onto ``<root>``. A crash therefore leaves the previous store (or none) plus a
partial folder to resume from, never half a store.

Reading goes through ``EpisodeStore``, which checks ``info.json``, the task and
episode tables and the schema of every data file before returning anything,
and names the file and field that is wrong.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import shutil
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from vivla.atomic import atomic_directory, write_bytes_atomic, write_json_atomic, write_text_atomic
from vivla.data import lerobot_meta, schema
from vivla.data.episode import Episode

log = logging.getLogger(__name__)


class StoreError(ValueError):
    """A store (or a file in it) that does not match the schema; names file and field."""


# --------------------------------------------------------------------------------------------
# encoding helpers


def encode_png(frame: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))


def _vector_array(values: np.ndarray, dtype: pa.DataType) -> pa.Array:
    """(T, D) values as a column: fixed-size lists, scalars where D == 1 and empty lists where
    D == 0 (as ``schema.feature_arrow_type`` declares those shapes)."""
    values = np.ascontiguousarray(values)
    if values.shape[1] == 0:
        return pa.array([[]] * len(values), type=pa.list_(dtype))
    flat = pa.array(values.reshape(-1), type=dtype)
    return flat if values.shape[1] == 1 else pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def _flat_values(col: pa.Array) -> np.ndarray:
    """The values of a vector column (lists or scalars) as one flat array."""
    nested = pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type)
    return (col.flatten() if nested else col).to_numpy(zero_copy_only=False)


def _image_array(frames: np.ndarray) -> pa.Array:
    blobs = [encode_png(f) for f in frames]
    return pa.StructArray.from_arrays(
        [pa.array(blobs, type=pa.binary()), pa.array([None] * len(blobs), type=pa.string())],
        fields=list(schema.IMAGE_ARROW_TYPE),
    )


def episode_features(ep: Episode) -> dict[str, dict[str, Any]]:
    """The ``info.json`` feature declarations of an episode's columns."""
    feats: dict[str, dict[str, Any]] = {}
    for key, arr in ep.frames.items():
        feats[key] = {"dtype": "image", "shape": list(arr.shape[1:]),
                      "names": ["height", "width", "channels"]}
    s, a = ep.state.shape[1], ep.action.shape[1]
    feats[schema.STATE_KEY] = {"dtype": "float32", "shape": [s],
                               "names": schema.STATE_NAMES if s == len(schema.STATE_NAMES) else None}
    feats[schema.ACTION_KEY] = {"dtype": "float32", "shape": [a],
                                "names": schema.ACTION_NAMES if a == len(schema.ACTION_NAMES) else None}
    for key, arr in ep.extra.items():
        dtype = "int64" if np.issubdtype(arr.dtype, np.integer) else "float32"
        feats[key] = {"dtype": dtype, "shape": [int(arr.shape[1])], "names": None}
    for key, arrow_type in schema.INDEX_COLUMNS.items():
        dtype = "float32" if arrow_type == pa.float32() else "int64"
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _numeric_stats(values: np.ndarray) -> dict[str, Any]:
    v = values.astype(np.float64)
    return {"min": v.min(0), "max": v.max(0), "sum": v.sum(0), "sumsq": (v * v).sum(0),
            "count": len(v)}


def _image_stats(frames: np.ndarray) -> dict[str, Any]:
    # Per-channel statistics in [0, 1], LeRobot's convention (shape (3, 1, 1)).
    v = frames.reshape(-1, 3).astype(np.float64) / 255.0
    out = _numeric_stats(v)
    out["count"] = len(frames)
    out["pixels"] = len(v)
    return out


def _merge_stats(a: dict[str, Any] | None, b: dict[str, Any]) -> dict[str, Any]:
    if a is None:
        return dict(b)
    out = {"min": np.minimum(a["min"], b["min"]), "max": np.maximum(a["max"], b["max"]),
           "sum": a["sum"] + b["sum"], "sumsq": a["sumsq"] + b["sumsq"],
           "count": a["count"] + b["count"]}
    if "pixels" in a:
        out["pixels"] = a["pixels"] + b["pixels"]
    return out


def _final_stats(acc: dict[str, Any], image: bool) -> dict[str, Any]:
    n = acc["pixels"] if image else acc["count"]
    mean = acc["sum"] / n
    std = np.sqrt(np.maximum(acc["sumsq"] / n - mean * mean, 0.0))
    shape = (3, 1, 1) if image else (-1,)
    return {"min": acc["min"].reshape(shape).tolist(), "max": acc["max"].reshape(shape).tolist(),
            "mean": mean.reshape(shape).tolist(), "std": std.reshape(shape).tolist(),
            "count": [int(acc["count"])]}


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(type(obj))


# --------------------------------------------------------------------------------------------
# writer


class EpisodeStoreWriter:
    """Collect episodes into ``<root>.partial/`` and consolidate them atomically.

    ``add(episode, key)`` persists one episode under a caller-chosen unique key
    (so a resumed job can skip work: ``has(key)``). ``finalize()`` orders the
    episodes by key, writes the LeRobot v3 layout and swaps it onto ``root``.

    ``fingerprint`` names what the episodes are made from (inputs, params, code):
    a partial folder left by a job with another fingerprint, or with none, is
    discarded with a warning instead of being merged into this store. Writers
    that only add shards for a job that stamped the folder (worker processes)
    pass none.
    """

    FINGERPRINT_FILE = "fingerprint"

    def __init__(self, root: str | Path, fps: float, robot_type: str | None = None,
                 resume: bool = True, fingerprint: str | None = None):
        self.root = Path(root)
        self.fps = float(fps)
        self.robot_type = robot_type
        self.partial = self.root.parent / f"{self.root.name}.partial"
        self._shards = self.partial / "shards"
        stamp = self.partial / self.FINGERPRINT_FILE
        if self.partial.exists() and resume and fingerprint is not None:
            found = stamp.read_text().strip() if stamp.exists() else None
            if found != fingerprint:
                log.warning("%s: left by a run of other inputs or params (fingerprint %s, this "
                            "run %s): starting over instead of resuming from its %d episode(s)",
                            self.partial, found or "none", fingerprint,
                            len(list(self._shards.glob("*.parquet"))))
                resume = False
        if not resume and self.partial.exists():
            shutil.rmtree(self.partial)
        self._shards.mkdir(parents=True, exist_ok=True)
        if fingerprint is not None:
            write_text_atomic(stamp, fingerprint)
        self._features_file = self.partial / "features.json"
        self.features = (json.loads(self._features_file.read_text())
                         if self._features_file.exists() else None)

    def keys(self) -> list[str]:
        return sorted(p.stem for p in self._shards.glob("*.parquet"))

    def has(self, key: str) -> bool:
        return (self._shards / f"{key}.parquet").exists()

    def add(self, ep: Episode, key: str) -> None:
        if not key or "/" in key or key.startswith("."):
            raise ValueError(f"invalid episode key {key!r}")
        ep.validate(f"episode {key!r}")
        feats = episode_features(ep)
        if self.features is None:
            self.features = feats
            write_json_atomic(self._features_file, feats)
        elif feats != self.features:
            diff = sorted(k for k in set(feats) | set(self.features)
                          if feats.get(k) != self.features.get(k))
            raise StoreError(f"episode {key!r}: features differ from the store's: "
                             + ", ".join(f"'{k}': {feats.get(k)} vs {self.features.get(k)}"
                                         for k in diff))
        table, stats = self._encode(ep)
        meta = {"task": ep.task, "meta": ep.meta(), "stats": stats}
        table = table.replace_schema_metadata(
            {b"vivla_episode": json.dumps(meta, default=_json_default).encode()})
        buf = io.BytesIO()
        pq.write_table(table, buf, compression="zstd")
        write_bytes_atomic(self._shards / f"{key}.parquet", buf.getvalue())

    def _encode(self, ep: Episode) -> tuple[pa.Table, dict[str, Any]]:
        cols: dict[str, pa.Array] = {}
        stats: dict[str, Any] = {}
        for key, frames in ep.frames.items():
            cols[key] = _image_array(frames)
            stats[key] = _image_stats(frames)
        cols[schema.STATE_KEY] = _vector_array(ep.state, pa.float32())
        stats[schema.STATE_KEY] = _numeric_stats(ep.state)
        if ep.action.shape[1]:
            stats[schema.ACTION_KEY] = _numeric_stats(ep.action)
        cols[schema.ACTION_KEY] = _vector_array(ep.action, pa.float32())
        for key, arr in ep.extra.items():
            integer = np.issubdtype(arr.dtype, np.integer)
            cols[key] = _vector_array(arr.astype(np.int64 if integer else np.float32),
                                      pa.int64() if integer else pa.float32())
            stats[key] = _numeric_stats(arr)
        t = ep.length
        cols["timestamp"] = pa.array(np.arange(t, dtype=np.float32) / np.float32(self.fps))
        cols["frame_index"] = pa.array(np.arange(t, dtype=np.int64))
        return pa.table(cols), stats

    def discard(self) -> None:
        shutil.rmtree(self.partial, ignore_errors=True)

    def finalize(self) -> EpisodeStore:
        keys = self.keys()
        if not keys:
            raise StoreError(f"{self.root}: no episodes were added; nothing to write")
        if self.features is None:  # shards were added by other writers (worker processes)
            self.features = json.loads(self._features_file.read_text())
        with atomic_directory(self.root) as tmp:
            self._consolidate(keys, tmp)
        self.discard()
        return EpisodeStore(self.root)

    def _consolidate(self, keys: list[str], out: Path) -> None:
        tasks: dict[str, int] = {}
        episodes: list[dict[str, Any]] = []
        stats_acc: dict[str, Any] = {}
        writer: pq.ParquetWriter | None = None
        chunk = file = 0
        file_bytes = 0
        index = 0
        limit = schema.DATA_FILES_SIZE_IN_MB * 1024 * 1024
        try:
            for ep_index, key in enumerate(keys):
                table = pq.read_table(self._shards / f"{key}.parquet")
                meta = json.loads(table.schema.metadata[b"vivla_episode"])
                table = table.replace_schema_metadata(None)
                task_index = tasks.setdefault(meta["task"], len(tasks))
                n = table.num_rows
                table = table.append_column("episode_index", pa.array(np.full(n, ep_index)))
                table = table.append_column("index", pa.array(np.arange(index, index + n)))
                table = table.append_column("task_index", pa.array(np.full(n, task_index)))
                if writer is not None and file_bytes + table.nbytes > limit:
                    writer.close()
                    writer, file_bytes = None, 0
                    file += 1
                    if file >= schema.CHUNKS_SIZE:
                        chunk, file = chunk + 1, 0
                if writer is None:
                    path = out / schema.DATA_PATH.format(chunk_index=chunk, file_index=file)
                    path.parent.mkdir(parents=True, exist_ok=True)
                    writer = pq.ParquetWriter(path, table.schema, compression="zstd")
                writer.write_table(table)
                file_bytes += table.nbytes
                for feat, st in meta["stats"].items():
                    st = {k: np.asarray(v) if isinstance(v, list) else v for k, v in st.items()}
                    stats_acc[feat] = _merge_stats(stats_acc.get(feat), st)
                row = {"episode_index": ep_index, "tasks": [meta["task"]], "length": n,
                       "data/chunk_index": chunk, "data/file_index": file,
                       "dataset_from_index": index, "dataset_to_index": index + n,
                       "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
                row.update({f"vivla/{k}": v for k, v in meta["meta"].items()})
                for name in schema.LATER_EPISODE_COLUMNS:   # a shard written before it existed
                    row.setdefault(name, schema.VIVLA_EPISODE_DEFAULTS[name])
                row["vivla/key"] = key
                episodes.append(row)
                index += n
        finally:
            if writer is not None:
                writer.close()

        ep_schema = pa.schema([*schema.EPISODE_COLUMNS.items(),
                               *schema.VIVLA_EPISODE_COLUMNS.items(), ("vivla/key", pa.string())])
        ep_path = out / schema.EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episodes, schema=ep_schema), ep_path)
        tasks_df = pd.DataFrame({"task_index": list(tasks.values())},
                                index=pd.Index(list(tasks), name="task"))
        tasks_df.to_parquet(out / schema.TASKS_PATH)
        image_keys = {k for k, f in self.features.items() if f["dtype"] == "image"}
        stats = {k: _final_stats(v, k in image_keys) for k, v in stats_acc.items()}
        write_json_atomic(out / schema.STATS_PATH, stats)
        info = {
            "codebase_version": schema.CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": len(episodes),
            "total_frames": index,
            "total_tasks": len(tasks),
            "chunks_size": schema.CHUNKS_SIZE,
            "data_files_size_in_mb": schema.DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": schema.VIDEO_FILES_SIZE_IN_MB,
            "fps": self.fps,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": schema.DATA_PATH,
            "video_path": None,
            "features": self.features,
        }
        write_json_atomic(out / schema.INFO_PATH, info)
        write_json_atomic(out / schema.CHECKSUMS_PATH, file_checksums(out))


def file_checksums(root: Path) -> dict[str, str]:
    """sha256 of every file of a store but the checksums file, by path relative to ``root``."""
    out = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        if rel != schema.CHECKSUMS_PATH:
            digest = hashlib.sha256()
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    digest.update(block)
            out[rel] = digest.hexdigest()
    return out


# --------------------------------------------------------------------------------------------
# reader

_INFO_REQUIRED = ("codebase_version", "fps", "features", "data_path", "total_episodes",
                  "total_frames", "total_tasks", "chunks_size")


class EpisodeStore:
    """A validated, read-only view of an episode store."""

    def __init__(self, root: str | Path, cache_files: int | None = 4):
        self.root = Path(root)
        if cache_files is not None and cache_files < 1:
            raise ValueError(f"cache_files must be at least 1 or None (all), got {cache_files}")
        if not self.root.is_dir():
            raise StoreError(f"{self.root}: episode store not found")
        self.info = self._read_info()
        self.features: dict[str, dict[str, Any]] = self.info["features"]
        self.fps = float(self.info["fps"])
        self.tasks = self._read_tasks()
        self.episodes = self._read_episodes()
        self._file_start: dict[tuple[int, int], int] = {}
        for ep in self.episodes:
            k = (ep["data/chunk_index"], ep["data/file_index"])
            self._file_start[k] = min(self._file_start.get(k, ep["dataset_from_index"]),
                                      ep["dataset_from_index"])
        self._check_data_files()
        self._cache: OrderedDict[tuple[int, int], pa.Table] = OrderedDict()
        self._cache_files = cache_files

    # -- validation ------------------------------------------------------------------------
    def _read_info(self) -> dict[str, Any]:
        info = lerobot_meta.read_info(self.root, StoreError, _INFO_REQUIRED, "an episode store")
        for name, f in info["features"].items():
            try:
                schema.feature_arrow_type(f)
            except (KeyError, ValueError) as err:
                raise StoreError(f"{self.root / schema.INFO_PATH}: field 'features.{name}': "
                                 f"{err}") from None
        return info

    def _read_tasks(self) -> list[str]:
        return lerobot_meta.read_tasks(self.root, StoreError)

    def _read_episodes(self) -> list[dict[str, Any]]:
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise StoreError(f"{self.root / 'meta/episodes'}: no episode tables")
        want = {**schema.EPISODE_COLUMNS, **schema.VIVLA_EPISODE_COLUMNS}
        rows: list[dict[str, Any]] = []
        for path in files:
            table = lerobot_meta.read_parquet(path, StoreError)
            for name in schema.LATER_EPISODE_COLUMNS:
                if name not in table.column_names:
                    table = table.append_column(pa.field(name, want[name]), pa.array(
                        [schema.VIVLA_EPISODE_DEFAULTS[name]] * len(table), type=want[name]))
            for name, typ in want.items():
                if name not in table.column_names:
                    raise StoreError(f"{path}: field '{name}' is missing")
                if table.schema.field(name).type != typ:
                    raise StoreError(f"{path}: field '{name}' has type "
                                     f"{table.schema.field(name).type}, expected {typ}")
            rows.extend(table.to_pylist())
        rows.sort(key=lambda r: r["episode_index"])
        ep_file = files[0]
        expected_from = 0
        for i, r in enumerate(rows):
            if r["episode_index"] != i:
                raise StoreError(f"{ep_file}: field 'episode_index' is not 0..N-1 (found "
                                 f"{r['episode_index']} at position {i})")
            if r["dataset_from_index"] != expected_from or \
                    r["dataset_to_index"] - r["dataset_from_index"] != r["length"]:
                raise StoreError(f"{ep_file}: episode {i}: fields 'dataset_from_index', "
                                 "'dataset_to_index' and 'length' disagree")
            if not r["tasks"] or any(t not in self.tasks for t in r["tasks"]):
                raise StoreError(f"{ep_file}: episode {i}: field 'tasks' names a task missing "
                                 f"from {schema.TASKS_PATH}: {r['tasks']}")
            expected_from = r["dataset_to_index"]
        if len(rows) != self.info["total_episodes"]:
            raise StoreError(f"{self.root / schema.INFO_PATH}: field 'total_episodes' is "
                             f"{self.info['total_episodes']} but the episode tables hold {len(rows)}")
        if expected_from != self.info["total_frames"]:
            raise StoreError(f"{self.root / schema.INFO_PATH}: field 'total_frames' is "
                             f"{self.info['total_frames']} but the episodes hold {expected_from}")
        return rows

    def data_file(self, chunk: int, file: int) -> Path:
        return self.root / self.info["data_path"].format(chunk_index=chunk, file_index=file)

    def _check_data_files(self) -> None:
        rows_per_file: dict[Path, int] = {}
        for ep in self.episodes:
            path = self.data_file(ep["data/chunk_index"], ep["data/file_index"])
            rows_per_file[path] = rows_per_file.get(path, 0) + ep["length"]
        expected = {name: schema.feature_arrow_type(f) for name, f in self.features.items()}
        lerobot_meta.check_data_files(rows_per_file, expected, StoreError, exact_rows=True)

    # -- access -----------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def image_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f["dtype"] in ("image", "video")]

    def _table(self, chunk: int, file: int) -> pa.Table:
        k = (chunk, file)
        if k not in self._cache:
            path = self.data_file(chunk, file)
            self._cache[k] = pq.read_table(path, memory_map=True)  # errors: see _column
            while self._cache_files is not None and len(self._cache) > self._cache_files:
                self._cache.popitem(last=False)
        self._cache.move_to_end(k)
        return self._cache[k]

    def _rows(self, episode_index: int) -> pa.Table:
        ep = self.episodes[episode_index]
        k = (ep["data/chunk_index"], ep["data/file_index"])
        start = ep["dataset_from_index"] - self._file_start[k]
        return self._table(*k).slice(start, ep["length"])

    def _where(self, episode_index: int, key: str) -> str:
        ep = self.episodes[episode_index]
        path = self.data_file(ep["data/chunk_index"], ep["data/file_index"])
        return f"{path}: episode {episode_index}, field '{key}'"

    def _column(self, episode_index: int, key: str) -> pa.Array:
        if key not in self.features:
            raise KeyError(f"{self.root}: no feature '{key}'; features: {', '.join(self.features)}")
        try:
            return self._rows(episode_index).column(key).combine_chunks()
        except Exception as err:  # pyarrow raises several types for corrupt data
            raise StoreError(f"{self._where(episode_index, key)}: unreadable ({err})") from None

    def read_vectors(self, episode_index: int, key: str,
                     frames: np.ndarray | list[int] | None = None) -> np.ndarray:
        """A (T, D) array of a vector feature (all frames, or the given indices)."""
        col = self._column(episode_index, key)
        dim = self.features[key]["shape"][0]
        values = _flat_values(col).reshape(len(col), dim)
        return values if frames is None else values[np.asarray(frames)]

    def read_frames(self, episode_index: int, key: str,
                    frames: np.ndarray | list[int] | None = None) -> np.ndarray:
        """(N, H, W, 3) uint8 frames of an image feature (all frames or the given indices)."""
        col = self._column(episode_index, key).field("bytes")
        idx = range(len(col)) if frames is None else frames
        out = []
        for i in idx:
            try:
                out.append(decode_png(col[int(i)].as_py()))
            except Exception as err:  # PIL raises OSError, ValueError, SyntaxError, ...
                raise StoreError(f"{self._where(episode_index, key)}, frame {int(i)}: the image "
                                 f"does not decode ({type(err).__name__}: {err})") from None
        return np.stack(out)

    def episode_meta(self, episode_index: int) -> dict[str, Any]:
        return self.episodes[episode_index]

    def load_episode(self, episode_index: int) -> Episode:
        ep = self.episodes[episode_index]
        meta = {k.split("/", 1)[1]: ep[k] for k in schema.VIVLA_EPISODE_COLUMNS}
        base = set(self.image_keys) | {schema.STATE_KEY, schema.ACTION_KEY} | set(schema.INDEX_COLUMNS)
        extra = {k: self.read_vectors(episode_index, k) for k in self.features if k not in base}
        return Episode(
            task=ep["tasks"][0],
            frames={k: self.read_frames(episode_index, k) for k in self.image_keys},
            state=self.read_vectors(episode_index, schema.STATE_KEY),
            action=self.read_vectors(episode_index, schema.ACTION_KEY),
            extra=extra,
            **meta,
        )

    def verify(self, max_problems: int = 50) -> dict[str, Any]:
        """Check the files against the checksums recorded at finalize, then read every row of
        every field (images decoded, numbers finite). Returns a report; ``ok`` is false when
        any problem was found (the first ``max_problems`` are listed, each naming its file)."""
        problems: list[str] = []
        recorded_file = self.root / schema.CHECKSUMS_PATH
        try:
            recorded = json.loads(recorded_file.read_text()) if recorded_file.exists() else None
        except (OSError, ValueError) as err:
            problems.append(f"{recorded_file}: unreadable ({err})")
            recorded = {}
        if recorded is not None:
            found = file_checksums(self.root)
            for rel in sorted(set(recorded) | set(found)):
                if rel not in found:
                    problems.append(f"{self.root / rel}: missing (recorded at finalize)")
                elif rel not in recorded:
                    problems.append(f"{self.root / rel}: not part of the store as finalized")
                elif found[rel] != recorded[rel]:
                    problems.append(f"{self.root / rel}: content differs from the checksum "
                                    "recorded at finalize")
            checksums = f"{len(recorded)} files checked"
        else:
            checksums = "none recorded (written before checksums, or by another tool)"
        frames = 0
        bad_files: set[Path] = set()
        for i in range(len(self)):
            ep = self.episodes[i]
            data_file = self.data_file(ep["data/chunk_index"], ep["data/file_index"])
            if data_file in bad_files:
                continue  # its file did not read: one problem, not one per episode and field
            for key, feat in self.features.items():
                try:
                    if feat["dtype"] in ("image", "video"):
                        frames += len(self.read_frames(i, key))
                    elif feat["dtype"].startswith("float"):
                        values = self._column(i, key)
                        if values.null_count:
                            raise StoreError(f"{self._where(i, key)}: {values.null_count} "
                                             "missing values")
                        arr = _flat_values(values)
                        if not np.isfinite(arr).all():
                            raise StoreError(f"{self._where(i, key)}: non-finite values")
                    else:
                        self._column(i, key)
                except StoreError as err:
                    problems.append(str(err))
                    try:
                        self._table(ep["data/chunk_index"], ep["data/file_index"])
                    except Exception:
                        bad_files.add(data_file)
                        break
        return {"store": str(self.root), "episodes": len(self),
                "frames": self.info["total_frames"], "frames_decoded": frames,
                "checksums": checksums, "problems": problems[:max_problems],
                "problem_count": len(problems), "ok": not problems}

    def summary(self) -> dict[str, Any]:
        """Counts of episodes, frames, tasks, embodiments and splits."""
        def count(field: str) -> dict[str, int]:
            out: dict[str, int] = {}
            for ep in self.episodes:
                out[str(ep[field])] = out.get(str(ep[field]), 0) + 1
            return dict(sorted(out.items()))

        size = sum(p.stat().st_size for p in self.root.rglob("*") if p.is_file())
        tasks_by_embodiment: dict[str, set[str]] = {}
        for ep in self.episodes:
            tasks_by_embodiment.setdefault(ep["vivla/embodiment"], set()).add(ep["tasks"][0])
        return {"episodes": len(self), "frames": self.info["total_frames"],
                "tasks": len(self.tasks), "embodiments": count("vivla/embodiment"),
                "tasks_by_embodiment": {k: len(v) for k, v in sorted(tasks_by_embodiment.items())},
                "roles": count("vivla/role"), "splits": count("vivla/split"),
                "suites": count("vivla/suite"),
                "bytes": size, "bytes_per_episode": size / max(len(self), 1)}
