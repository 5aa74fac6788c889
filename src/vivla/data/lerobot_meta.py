"""Checked reads of a LeRobot v3.0 folder's metadata and data-file schemas.

One reader for both folders the project opens: its own episode store (a LeRobot
v3.0 dataset, ``data/store.py``) and a foreign LeRobot dataset being imported
(``data/io/lerobot_import.py``). Every error names the file and the field and
is raised as the caller's error class; each caller adds the checks only its
kind of folder needs.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from vivla.data import schema

INFO_REQUIRED = ("codebase_version", "fps", "features", "data_path")


def read_info(root: Path, error: type[Exception], required: Iterable[str] = INFO_REQUIRED,
              what: str = "a LeRobot v3.0 dataset") -> dict[str, Any]:
    """``meta/info.json``: valid JSON, the required fields, version v3.0, a positive fps,
    and features that each have a dtype and a shape."""
    path = root / schema.INFO_PATH
    if not path.exists():
        raise error(f"{path}: missing (not {what})")
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise error(f"{path}: not valid JSON ({err})") from None
    for key in required:
        if key not in info:
            raise error(f"{path}: field '{key}' is missing")
    if info["codebase_version"] != schema.CODEBASE_VERSION:
        raise error(f"{path}: field 'codebase_version' is {info['codebase_version']!r}; only "
                    f"{schema.CODEBASE_VERSION!r} is supported (LeRobot converts older datasets "
                    "with convert_dataset_v21_to_v30)")
    if not isinstance(info["fps"], (int, float)) or info["fps"] <= 0:
        raise error(f"{path}: field 'fps' must be a positive number, got {info['fps']!r}")
    feats = info["features"]
    if not isinstance(feats, dict):
        raise error(f"{path}: field 'features' must be a mapping")
    for name, f in feats.items():
        if not isinstance(f, dict) or "dtype" not in f or "shape" not in f:
            raise error(f"{path}: field 'features.{name}' needs 'dtype' and 'shape'")
    return info


def read_parquet(path: Path, error: type[Exception], columns: list[str] | None = None) -> pa.Table:
    try:
        return pq.read_table(path, columns=columns)
    except FileNotFoundError:
        raise error(f"{path}: missing") from None
    except Exception as err:  # pyarrow raises several types for corrupt files
        raise error(f"{path}: unreadable parquet ({err})") from None


def read_tasks(root: Path, error: type[Exception]) -> list[str]:
    """``meta/tasks.parquet``: the task strings (its index or a 'task' column) by task_index."""
    path = root / schema.TASKS_PATH
    df = read_parquet(path, error).to_pandas()
    if "task_index" not in df.columns:
        raise error(f"{path}: field 'task_index' is missing")
    names = df["task"] if "task" in df.columns else df.index
    tasks = [""] * len(df)
    for task, idx in zip(names, df["task_index"], strict=True):
        if not 0 <= int(idx) < len(df):
            raise error(f"{path}: field 'task_index' has {idx} out of range 0..{len(df) - 1}")
        tasks[int(idx)] = str(task)
    return tasks


def check_data_files(rows_per_file: Mapping[Path, int], columns: Mapping[str, pa.DataType | None],
                     error: type[Exception], exact_rows: bool) -> None:
    """Each data file exists, has the columns (of the given type, where one is given) and
    the rows its episodes in meta/episodes add up to (at least those, unless ``exact_rows``)."""
    for path, nrows in rows_per_file.items():
        if not path.exists():
            raise error(f"{path}: missing (referenced by meta/episodes)")
        try:
            meta = pq.read_metadata(path)
        except Exception as err:
            raise error(f"{path}: unreadable parquet ({err})") from None
        arrow_schema = meta.schema.to_arrow_schema()
        for name, typ in columns.items():
            if name not in arrow_schema.names:
                raise error(f"{path}: field '{name}' is missing")
            got = arrow_schema.field(name).type
            if typ is not None and got != typ:
                raise error(f"{path}: field '{name}' has type {got}, expected {typ}")
        if meta.num_rows < nrows or (exact_rows and meta.num_rows != nrows):
            raise error(f"{path}: holds {meta.num_rows} rows but the field 'length' of its "
                        f"episodes in meta/episodes sums to {nrows}")
