"""Import LIBERO's official HDF5 demonstrations (robomimic layout) into the episode store.

The layout LIBERO's ``scripts/create_dataset.py`` writes, and what is read of it:

    data                                attrs: problem_info (JSON, language_instruction),
                                               env_args (JSON, env_kwargs.control_freq),
                                               bddl_file_name
    data/demo_<i>/actions               (T, 7) float       -> action
    data/demo_<i>/obs/agentview_rgb     (T, H, W, 3) uint8 -> observation.images.agentview
    data/demo_<i>/obs/eye_in_hand_rgb   (T, H, W, 3) uint8 -> observation.images.wrist
    data/demo_<i>/obs/ee_pos            (T, 3)             -> state[0:3]
    data/demo_<i>/obs/ee_ori            (T, 3) axis-angle  -> state[3:6] (a (T, 4) xyzw
                                                              quaternion is converted)
    data/demo_<i>/obs/gripper_states    (T, 2)             -> state[6:8]

``states``, ``robot_states``, ``joint_states``, rewards and dones are not needed
by the store and are not read. The state is the 8-D vector of
``vivla.sim.env.state_vector`` (eef position, eef axis-angle, finger qpos).
LIBERO renders its images upside down; they are flipped like ``LiberoEnv``
does (``[::-1, ::-1]``) unless ``flip=False``.

Every file is checked (keys, shapes, dtypes, lengths) before anything is
written, and an error names the file and the key.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vivla.data import schema
from vivla.data.episode import Episode
from vivla.data.io.common import InputError, check_output, input_fingerprint, write_episodes
from vivla.data.store import EpisodeStore

log = logging.getLogger(__name__)

SOURCE = "libero_hdf5"
DEFAULT_FPS = 20.0  # LIBERO's control frequency
# LIBERO obs key -> simulator camera name (a key of schema.CAMERA_FEATURES).
DEFAULT_CAMERAS = {"agentview_rgb": "agentview", "eye_in_hand_rgb": "robot0_eye_in_hand"}
LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")
ACTION_DIM = 7


@dataclass
class LiberoFile:
    """What the header of one HDF5 file says, checked."""

    path: Path
    task: str
    suite: str
    bddl_file: str
    fps: float | None
    demos: list[str]


# --------------------------------------------------------------------------------------------
# reading helpers


def _open(path: Path):
    import h5py

    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise InputError(f"{path}: not a readable HDF5 file (truncated or corrupt?): {err}") from None


def _node(f, path: Path, key: str):
    try:
        return f[key]
    except KeyError:
        raise InputError(f"{path}: key '{key}' is missing") from None
    except OSError as err:  # a truncated file can fail while walking the tree
        raise InputError(f"{path}: key '{key}' is unreadable ({err})") from None


def _read(f, path: Path, key: str) -> np.ndarray:
    ds = _node(f, path, key)
    try:
        return ds[()]
    except (OSError, TypeError, ValueError) as err:
        raise InputError(f"{path}: key '{key}' is unreadable ({err})") from None


def _json_attr(group, path: Path, name: str) -> dict[str, Any] | None:
    if name not in group.attrs:
        return None
    raw = group.attrs[name]
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8")
    try:
        value = json.loads(raw)
    except (TypeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: key 'data' attribute '{name}' is not valid JSON ({err})") from None
    if not isinstance(value, dict):
        raise InputError(f"{path}: key 'data' attribute '{name}' must be a JSON object")
    return value


def _suite_from(*names: str) -> str:
    """The LIBERO suite named by a folder in any of the paths (``libero_object``, ...)."""
    for name in names:
        for part in reversed(Path(name).parts[:-1]):
            for suite in LIBERO_SUITES:
                if part == suite or part.startswith(f"{suite}_"):  # libero_10_no_noops
                    return suite
    return ""


@functools.lru_cache(maxsize=8)
def _suite_bddl_files(suite: str) -> tuple[str, ...]:
    from vivla.sim.env import _benchmark

    with contextlib.redirect_stdout(sys.stderr):  # LIBERO prints; keep stdout for results
        bench = _benchmark().get_benchmark_dict()[suite]()
    return tuple(bench.get_task(i).bddl_file for i in range(bench.n_tasks))


def suite_task_index(suite: str, bddl_file: str) -> int:
    """Index of the task with this BDDL file in LIBERO's suite, or -1 when unknown."""
    if suite not in LIBERO_SUITES or not bddl_file:
        return -1
    try:
        files = _suite_bddl_files(suite)
    except Exception as err:  # LIBERO missing or misconfigured: the index is optional
        log.warning("LIBERO benchmark unavailable (%s); suite_task_index left at -1", err)
        return -1
    name = Path(bddl_file).name
    return files.index(name) if name in files else -1


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw quaternions -> (N, 3) axis-angle, as robosuite's ``quat2axisangle``."""
    q = np.asarray(quat, dtype=np.float64)
    w = np.clip(q[:, 3], -1.0, 1.0)
    den = np.sqrt(1.0 - w * w)
    scale = np.where(np.isclose(den, 0.0), 0.0, 2.0 * np.arccos(w) / np.where(den == 0, 1, den))
    return q[:, :3] * scale[:, None]


def read_header(path: str | Path, fps: float | None = None) -> LiberoFile:
    """Open one file, check its ``data`` group and attributes, and list its demos in order."""
    path = Path(path)
    with _open(path) as f:
        data = _node(f, path, "data")
        info = _json_attr(data, path, "problem_info")
        if info is None:
            raise InputError(f"{path}: key 'data' attribute 'problem_info' is missing")
        lang = info.get("language_instruction")
        if isinstance(lang, list):
            lang = " ".join(str(w) for w in lang)
        task = str(lang or "").strip().strip('"').strip()
        if not task:
            raise InputError(f"{path}: key 'data' attribute 'problem_info.language_instruction' "
                             "is missing or empty")
        bddl = data.attrs.get("bddl_file_name", "")
        bddl = bddl.decode() if isinstance(bddl, bytes) else str(bddl)
        env_args = _json_attr(data, path, "env_args") or {}
        if fps is None:
            freq = (env_args.get("env_kwargs") or {}).get("control_freq")
            fps = float(freq) if isinstance(freq, (int, float)) and freq > 0 else None
        demos = [k for k in data if re.fullmatch(r"demo_\d+", k)]
        if not demos:
            raise InputError(f"{path}: key 'data' holds no 'demo_<i>' groups")
        demos.sort(key=lambda k: int(k[5:]))
    return LiberoFile(path=path, task=task, suite=_suite_from(bddl, str(path.resolve())),
                      bddl_file=bddl, fps=fps, demos=demos)


def _check_demo(f, path: Path, demo: str, cameras: dict[str, str]) -> None:
    """Shapes, dtypes and lengths of one demo, from the HDF5 metadata (no data read)."""
    base = f"data/{demo}"
    act = _node(f, path, f"{base}/actions")
    if act.ndim != 2 or act.shape[1] != ACTION_DIM or not np.issubdtype(act.dtype, np.floating):
        raise InputError(f"{path}: key '{base}/actions' must be (T, {ACTION_DIM}) float, got "
                         f"{act.shape} {act.dtype}")
    t = act.shape[0]
    if t == 0:
        raise InputError(f"{path}: key '{base}/actions' has no rows")

    def check(key: str, ndim: int, widths: tuple[int, ...] | None, dtype: str) -> None:
        ds = _node(f, path, key)
        kind_ok = ds.dtype == np.uint8 if dtype == "uint8" else np.issubdtype(ds.dtype, np.floating)
        shape_ok = ds.ndim == ndim and (widths is None or ds.shape[-1] in widths) and \
            (dtype != "uint8" or ds.shape[-1] == 3)
        if not (kind_ok and shape_ok):
            want = "(T, H, W, 3) uint8" if dtype == "uint8" else \
                f"(T, {'|'.join(map(str, widths or ()))}) float"
            raise InputError(f"{path}: key '{key}' must be {want}, got {ds.shape} {ds.dtype}")
        if ds.shape[0] != t:
            raise InputError(f"{path}: key '{key}' has {ds.shape[0]} frames but "
                             f"'{base}/actions' has {t}")

    for src in cameras:
        check(f"{base}/obs/{src}", 4, None, "uint8")
    obs = _node(f, path, f"{base}/obs")
    if "ee_pos" not in obs and "ee_states" in obs:
        check(f"{base}/obs/ee_states", 2, (6,), "float")
    else:
        check(f"{base}/obs/ee_pos", 2, (3,), "float")
        check(f"{base}/obs/ee_ori", 2, (3, 4), "float")
    gs = _node(f, path, f"{base}/obs/gripper_states")
    if gs.ndim != 2 or gs.shape[1] < 2:
        raise InputError(f"{path}: key '{base}/obs/gripper_states' must be (T, 2) float, got "
                         f"{gs.shape} {gs.dtype}")
    check(f"{base}/obs/gripper_states", 2, None, "float")


def load_demo(header: LiberoFile, demo: str, cameras: dict[str, str] | None = None,
              flip: bool = True, **meta: Any) -> Episode:
    """One demo as an ``Episode`` (``meta``: embodiment, role, suite, ... overrides)."""
    cameras = DEFAULT_CAMERAS if cameras is None else cameras
    path, base = header.path, f"data/{demo}"
    with _open(path) as f:
        _check_demo(f, path, demo, cameras)
        action = _read(f, path, f"{base}/actions").astype(np.float32)
        frames = {}
        for src, cam in cameras.items():
            arr = _read(f, path, f"{base}/obs/{src}")
            frames[schema.CAMERA_FEATURES[cam]] = np.ascontiguousarray(
                arr[:, ::-1, ::-1] if flip else arr)
        obs = _node(f, path, f"{base}/obs")
        if "ee_pos" not in obs and "ee_states" in obs:
            ee = _read(f, path, f"{base}/obs/ee_states")
            pos, ori = ee[:, :3], ee[:, 3:6]
        else:
            pos = _read(f, path, f"{base}/obs/ee_pos")
            ori = _read(f, path, f"{base}/obs/ee_ori")
            if ori.shape[1] == 4:
                ori = quat_to_axis_angle(ori)
        grip = _read(f, path, f"{base}/obs/gripper_states")
        if grip.shape[1] != 2:  # grippers with more joints: the two outer ones, as state_vector
            grip = grip[:, [0, -1]]
    for name, arr in (("ee_pos", pos), ("ee_ori", ori), ("gripper_states", grip),
                      ("actions", action)):
        if not np.all(np.isfinite(arr)):
            key = f"{base}/actions" if name == "actions" else f"{base}/obs/{name}"
            raise InputError(f"{path}: key '{key}' holds NaN or infinite values")
    state = np.concatenate([pos, ori, grip], axis=1).astype(np.float32)
    fields = {"suite": header.suite, "source": SOURCE,
              "suite_task_index": suite_task_index(meta.get("suite") or header.suite,
                                                   header.bddl_file)}
    fields.update({k: v for k, v in meta.items() if v is not None})
    return Episode(task=header.task, frames=frames, state=state, action=action, **fields)


def episode_key(header: LiberoFile, demo: str) -> str:
    return f"{header.path.stem}--{demo[:5]}{int(demo[5:]):06d}"


def import_libero_hdf5(files: Sequence[str | Path], out: str | Path, *,
                       embodiment: str = "Panda", role: str = "agent", suite: str | None = None,
                       split: str = "train", cameras: dict[str, str] | None = None,
                       flip: bool = True, fps: float | None = None, overwrite: bool = False,
                       resume: bool = True) -> EpisodeStore:
    """Import LIBERO HDF5 demo files into the store at ``out``; returns the finished store.

    All files are checked first, then every demo is written through
    ``EpisodeStoreWriter`` (resumable from ``<out>.partial/``; atomic swap).
    ``suite`` defaults to the LIBERO suite named in the BDDL path or the file's folder.
    """
    out = Path(out)
    paths = [Path(p) for p in files]
    if not paths:
        raise InputError("no input files given")
    check_output(out, overwrite, paths)
    cameras = DEFAULT_CAMERAS if cameras is None else dict(cameras)
    for src, cam in cameras.items():
        if cam not in schema.CAMERA_FEATURES:
            raise InputError(f"camera mapping '{src}={cam}': unknown camera '{cam}'; "
                             f"known: {', '.join(schema.CAMERA_FEATURES)}")
    headers = [read_header(p, fps) for p in paths]
    stems: dict[str, Path] = {}
    for h in headers:
        if h.path.stem in stems:
            raise InputError(f"{h.path}: same file name as {stems[h.path.stem]}; episode keys "
                             "would collide")
        stems[h.path.stem] = h.path
    rates = {h.fps for h in headers if h.fps is not None}
    if len(rates) > 1:
        raise InputError(f"{', '.join(str(h.path) for h in headers)}: key 'data' attribute "
                         f"'env_args.env_kwargs.control_freq' differs between files: {sorted(rates)}")
    rate = fps or (rates.pop() if rates else DEFAULT_FPS)
    for h in headers:
        with _open(h.path) as f:
            for demo in h.demos:
                _check_demo(f, h.path, demo, cameras)
    meta = {"embodiment": embodiment, "role": role, "suite": suite, "split": split}
    jobs = [(episode_key(h, d), functools.partial(load_demo, h, d, cameras, flip, **meta))
            for h in headers for d in h.demos]
    options = {"cameras": cameras, "flip": flip, "fps": rate, "meta": meta}
    store = write_episodes(jobs, out, fps=rate, robot_type=embodiment,
                           fingerprint=input_fingerprint(paths, options), resume=resume)
    log.info("%s: imported %d demos from %d LIBERO files", out, len(jobs), len(headers))
    return store
