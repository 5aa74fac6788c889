"""The episode store's format, as constants in one place.

The layout is LeRobot's v3.0 dataset layout, so a store is also a LeRobot
dataset folder:

    meta/info.json                                   schema, fps, path templates
    meta/stats.json                                  per-feature statistics
    meta/tasks.parquet                               task string (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode
    data/chunk-000/file-000.parquet                  one row per frame

Frames are stored as image columns (PNG bytes in an Arrow struct
``{bytes, path}``, the Hugging Face ``datasets.Image`` encoding), not as MP4.
Measured on the tiny demos (``bench/frame_storage.py``, 128 px): PNG takes
22.6 kB and 0.52 ms to read one frame at a random index, bit-exact; H.264
(crf 18) takes 0.86 kB but 3.4 ms per random read (seek to the key frame and
decode on) and is lossy (mean abs error 2.5 levels). Random frame pairs are
what the tokenizer reads, and its reconstruction targets should be exact, so
PNG wins at this size; at the paper scale video would cut storage ~26x. The extra columns
ViVLA needs (embodiment, suite, LIBERO task index, split, ...) live in the
episodes table, prefixed ``vivla/``.
"""

from __future__ import annotations

import pyarrow as pa

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 500

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
# vivla's own: sha256 of every other file, recorded at finalize (`vivla data verify`)
CHECKSUMS_PATH = "meta/checksums.json"

# Simulator camera name -> feature key in the store.
CAMERA_FEATURES = {
    "agentview": "observation.images.agentview",
    "robot0_eye_in_hand": "observation.images.wrist",
}
STATE_KEY = "observation.state"
ACTION_KEY = "action"
# Per frame, 1 where the demonstrator's stored action was not the one sent (a recovery push,
# ``demos.noise.perturb_*``): the next state did not follow from the stored action.
PERTURBED_KEY = "action.perturbed"
# End-effector position (3), axis-angle orientation (3), gripper finger qpos (2).
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_ax", "eef_ay", "eef_az", "gripper_l", "gripper_r"]
ACTION_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]

# Columns every LeRobot frame row carries besides the features.
INDEX_COLUMNS = {
    "timestamp": pa.float32(),
    "frame_index": pa.int64(),
    "episode_index": pa.int64(),
    "index": pa.int64(),
    "task_index": pa.int64(),
}
IMAGE_ARROW_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])

# Per-episode columns of LeRobot v3 (meta/episodes/*.parquet).
EPISODE_COLUMNS = {
    "episode_index": pa.int64(),
    "tasks": pa.list_(pa.string()),
    "length": pa.int64(),
    "data/chunk_index": pa.int64(),
    "data/file_index": pa.int64(),
    "dataset_from_index": pa.int64(),
    "dataset_to_index": pa.int64(),
    "meta/episodes/chunk_index": pa.int64(),
    "meta/episodes/file_index": pa.int64(),
}
# ViVLA's own per-episode columns.
VIVLA_EPISODE_COLUMNS = {
    "vivla/embodiment": pa.string(),  # robot or "human" (Panda, UR5e, ...)
    "vivla/role": pa.string(),  # "agent" (actions used) or "expert" (video used)
    "vivla/suite": pa.string(),  # LIBERO suite, or the source dataset name
    "vivla/suite_task_index": pa.int64(),  # task index within the suite (-1 if none)
    "vivla/split": pa.string(),  # "train", "seen", "unseen", ...
    "vivla/success": pa.bool_(),
    "vivla/init_state_index": pa.int64(),  # LIBERO init state the episode started from
    "vivla/source": pa.string(),  # "scripted", "libero_hdf5", "lerobot", ...
    "vivla/seed": pa.int64(),
    "vivla/perturbed_steps": pa.int64(),  # steps whose sent action was a perturbation
}
VIVLA_EPISODE_DEFAULTS = {
    "vivla/embodiment": "Panda",
    "vivla/role": "agent",
    "vivla/suite": "",
    "vivla/suite_task_index": -1,
    "vivla/split": "train",
    "vivla/success": True,
    "vivla/init_state_index": -1,
    "vivla/source": "",
    "vivla/seed": -1,
    "vivla/perturbed_steps": 0,
}
# Columns added after stores were first written: a store without one reads its default.
LATER_EPISODE_COLUMNS = ("vivla/perturbed_steps",)


def feature_arrow_type(feature: dict) -> pa.DataType:
    """Arrow type of a feature as declared in ``info.json``."""
    dtype, shape = feature["dtype"], tuple(feature["shape"])
    if dtype in ("image", "video"):
        return IMAGE_ARROW_TYPE
    scalar = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(),
              "int32": pa.int32(), "bool": pa.bool_(), "string": pa.string()}[dtype]
    if shape in ((), (1,)):
        return scalar
    if shape == (0,):   # no values (an expert video's actions): Arrow has no 0-size fixed list
        return pa.list_(scalar)
    if len(shape) == 1:
        return pa.list_(scalar, shape[0])
    raise ValueError(f"unsupported feature shape {shape} for dtype {dtype}")
