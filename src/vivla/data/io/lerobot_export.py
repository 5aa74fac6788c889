"""Export an episode store as a LeRobot v3.0 dataset folder that LeRobot's loader reads.

The store already uses LeRobot's v3.0 layout, so the export is a checked
copy with the metadata written the way LeRobot writes it
(``lerobot.datasets.utils.create_empty_dataset_info`` and ``write_info``):

    meta/info.json      codebase_version "v3.0", robot_type, total_episodes/frames/tasks,
                        chunks_size, data_files_size_in_mb, video_files_size_in_mb,
                        fps (an int when whole, as LeRobot's recorder writes it), splits,
                        data_path, video_path (null: frames are Parquet image columns),
                        features {dtype, shape, names} including the five index columns
    meta/stats.json     per feature min/max/mean/std/count (images per channel, (3, 1, 1)),
                        plus the index columns LeRobot also has statistics for
    meta/tasks.parquet  index "task" (the string), column task_index, in task_index order
                        (LeRobot looks tasks up with ``tasks.iloc[task_index]``)
    meta/episodes/chunk-000/file-000.parquet
                        episode_index, tasks, length, data/chunk_index, data/file_index,
                        dataset_from_index, dataset_to_index, meta/episodes/chunk_index,
                        meta/episodes/file_index, and the vivla/* columns
    data/chunk-XXX/file-YYY.parquet   the frames, copied unchanged

Per-episode ``stats/*`` columns (used by LeRobot's dataset editing tools, not by
its loader) are not written. The folder is built under a temporary name, read
back with ``EpisodeStore`` and only then renamed onto ``out``.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from vivla.atomic import atomic_directory, write_json_atomic
from vivla.data import schema
from vivla.data.io.common import check_output
from vivla.data.store import EpisodeStore, StoreError, file_checksums

log = logging.getLogger(__name__)


def _index_stats(store: EpisodeStore) -> dict[str, dict[str, list]]:
    acc: dict[str, list[np.ndarray]] = {k: [] for k in schema.INDEX_COLUMNS}
    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in store.episodes})
    for chunk, file in files:
        table = pq.read_table(store.data_file(chunk, file), columns=list(schema.INDEX_COLUMNS))
        for k in acc:
            acc[k].append(table.column(k).to_numpy().astype(np.float64))
    out = {}
    for k, parts in acc.items():
        v = np.concatenate(parts)
        out[k] = {"min": [float(v.min())], "max": [float(v.max())], "mean": [float(v.mean())],
                  "std": [float(v.std())], "count": [int(len(v))]}
    return out


def lerobot_info(store: EpisodeStore) -> dict[str, Any]:
    """``info.json`` for the export, from the store's (validated) info."""
    info = store.info
    fps = float(info["fps"])
    features = {}
    for key, f in info["features"].items():
        feat = {"dtype": f["dtype"], "shape": [int(s) for s in f["shape"]],
                "names": f.get("names")}
        if f["dtype"] == "image" and not feat["names"]:
            feat["names"] = ["height", "width", "channels"]
        features[key] = feat
    robot_type = info.get("robot_type")
    if robot_type is None:
        kinds = {e["vivla/embodiment"] for e in store.episodes}
        robot_type = kinds.pop() if len(kinds) == 1 else None
    return {
        "codebase_version": schema.CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(store),
        "total_frames": int(info["total_frames"]),
        "total_tasks": len(store.tasks),
        "chunks_size": int(info.get("chunks_size", schema.CHUNKS_SIZE)),
        "data_files_size_in_mb": int(info.get("data_files_size_in_mb",
                                              schema.DATA_FILES_SIZE_IN_MB)),
        "video_files_size_in_mb": int(info.get("video_files_size_in_mb",
                                               schema.VIDEO_FILES_SIZE_IN_MB)),
        "fps": int(fps) if fps.is_integer() else fps,
        "splits": {"train": f"0:{len(store)}"},
        "data_path": schema.DATA_PATH,
        "video_path": None,
        "features": features,
    }


def export_lerobot(store: str | Path | EpisodeStore, out: str | Path, *,
                   overwrite: bool = False) -> Path:
    """Write the store as a LeRobot v3.0 dataset at ``out`` (atomically); returns ``out``."""
    st = store if isinstance(store, EpisodeStore) else EpisodeStore(store)
    out = Path(out)
    check_output(out, overwrite, [st.root])
    report = st.verify()  # never copy damaged bytes into a dataset other tools will trust
    if not report["ok"]:
        raise StoreError(f"{st.root}: does not verify, nothing exported ({report['problem_count']} "
                         f"problem(s); `vivla data verify {st.root}` lists them): "
                         + "; ".join(report["problems"][:3]))
    if st.info["data_path"] != schema.DATA_PATH:
        raise ValueError(f"{st.root / schema.INFO_PATH}: field 'data_path' is "
                         f"{st.info['data_path']!r}, expected {schema.DATA_PATH!r}")
    with atomic_directory(out) as tmp:
        files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in st.episodes})
        for chunk, file in files:
            dst = tmp / schema.DATA_PATH.format(chunk_index=chunk, file_index=file)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(st.data_file(chunk, file), dst)
        tasks = pd.DataFrame({"task_index": np.arange(len(st.tasks), dtype=np.int64)},
                             index=pd.Index(st.tasks, name="task"))
        (tmp / schema.TASKS_PATH).parent.mkdir(parents=True, exist_ok=True)
        tasks.to_parquet(tmp / schema.TASKS_PATH)
        extra_cols = [c for c in st.episodes[0] if c.startswith("vivla/")
                      and c not in schema.VIVLA_EPISODE_COLUMNS]
        ep_schema = pa.schema([*schema.EPISODE_COLUMNS.items(),
                               *schema.VIVLA_EPISODE_COLUMNS.items(),
                               *((c, pa.string()) for c in extra_cols)])
        rows = [{k: e.get(k) for k in ep_schema.names} for e in st.episodes]
        for r in rows:
            r["meta/episodes/chunk_index"], r["meta/episodes/file_index"] = 0, 0
        ep_path = tmp / schema.EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(rows, schema=ep_schema), ep_path)
        stats = json.loads((st.root / schema.STATS_PATH).read_text())
        stats.update(_index_stats(st))
        write_json_atomic(tmp / schema.STATS_PATH, stats)
        write_json_atomic(tmp / schema.INFO_PATH, lerobot_info(st))
        write_json_atomic(tmp / schema.CHECKSUMS_PATH, file_checksums(tmp))
        back = EpisodeStore(tmp)  # the export must read back as a valid store
        if len(back) != len(st) or back.info["total_frames"] != st.info["total_frames"]:
            raise ValueError(f"{out}: export read back {len(back)} episodes, expected {len(st)}")
    log.info("%s: exported %d episodes (%d frames) as LeRobot v3.0", out, len(st),
             st.info["total_frames"])
    return out
