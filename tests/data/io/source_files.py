"""Tiny inputs in the formats the importers read: LIBERO HDF5 files and LeRobot v3.0 folders."""

import io
import json
from fractions import Fraction

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

LIBERO_TASK = "pick up the alphabet soup and place it in the basket"
LIBERO_BDDL = "chiliocosm/bddl_files/libero_object/pick_up_the_alphabet_soup_and_place_it_in_the_basket.bddl"


def libero_demo(rng, t, size=16):
    return {
        "actions": rng.uniform(-1, 1, (t, 7)),
        "states": rng.normal(size=(t, 20)),
        "robot_states": rng.normal(size=(t, 9)),
        "obs/agentview_rgb": rng.integers(0, 256, (t, size, size, 3), dtype=np.uint8),
        "obs/eye_in_hand_rgb": rng.integers(0, 256, (t, size, size, 3), dtype=np.uint8),
        "obs/ee_pos": rng.normal(size=(t, 3)),
        "obs/ee_ori": rng.normal(size=(t, 3)),
        "obs/gripper_states": rng.uniform(-0.04, 0.04, (t, 2)),
        "obs/joint_states": rng.normal(size=(t, 7)),
    }


def write_libero(path, demos, task=LIBERO_TASK, bddl=LIBERO_BDDL, control_freq=20):
    """An HDF5 file in LIBERO's layout; ``demos`` maps demo_i -> {key: array}."""
    import h5py

    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["problem_info"] = json.dumps(
            {"problem_name": "libero_tabletop_manipulation", "domain_name": "robosuite",
             "language_instruction": task})
        data.attrs["env_args"] = json.dumps(
            {"type": 1, "env_name": "Libero_Tabletop_Manipulation",
             "env_kwargs": {"control_freq": control_freq, "camera_heights": 16}})
        data.attrs["bddl_file_name"] = bddl
        data.attrs["total"] = sum(len(d["actions"]) for d in demos.values())
        for name, demo in demos.items():
            g = data.create_group(name)
            g.attrs["num_samples"] = len(demo["actions"])
            for key, arr in demo.items():
                g.create_dataset(key, data=arr)
    return path


# --------------------------------------------------------------------------------------------
# LeRobot v3.0 folder

LR_FPS = 10
LR_TASKS = ["stack the red block", "open the drawer"]
FRONT = "observation.images.front"
SIDE = "observation.images.side"


def png(frame):
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG")
    return buf.getvalue()


def lerobot_episodes(rng, lengths=(5, 4), size=16):
    eps = []
    for i, t in enumerate(lengths):
        # Side-camera frames are flat colours (one per frame) so that lossy video
        # decoding still identifies each frame.
        side = np.repeat(np.repeat(
            rng.integers(0, 256, (t, 1, 1, 3), dtype=np.uint8), size, 1), size, 2)
        eps.append({"front": rng.integers(0, 256, (t, size, size, 3), dtype=np.uint8),
                    "side": side,
                    "state": rng.normal(size=(t, 8)).astype(np.float32),
                    "action": rng.uniform(-1, 1, (t, 7)).astype(np.float32),
                    "task_index": i % len(LR_TASKS)})
    return eps


def write_mp4(path, frames, fps):
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264rgb", rate=fps)
        s.width, s.height = frames.shape[2], frames.shape[1]
        s.pix_fmt = "rgb24"
        s.options = {"crf": "0"}
        s.time_base = Fraction(1, fps)
        for i, fr in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(fr, format="rgb24")
            vf.pts = i
            for pkt in s.encode(vf):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


def write_lerobot(root, eps, video=False, robot_type="so100"):
    """A LeRobot v3.0 folder: FRONT as a Parquet image column, SIDE as image or MP4."""
    size = eps[0]["front"].shape[1:]
    vec = pa.list_(pa.float32())  # variable-length lists, as older HF datasets writes them
    img_t = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    cols = {k: [] for k in ("front", "side", "state", "action", "timestamp", "frame_index",
                            "episode_index", "index", "task_index")}
    ep_rows, index = [], 0
    for e_i, ep in enumerate(eps):
        t = len(ep["state"])
        cols["front"] += [{"bytes": png(f), "path": None} for f in ep["front"]]
        cols["side"] += [{"bytes": png(f), "path": None} for f in ep["side"]]
        cols["state"] += ep["state"].tolist()
        cols["action"] += ep["action"].tolist()
        cols["timestamp"] += (np.arange(t, dtype=np.float32) / np.float32(LR_FPS)).tolist()
        cols["frame_index"] += list(range(t))
        cols["episode_index"] += [e_i] * t
        cols["index"] += list(range(index, index + t))
        cols["task_index"] += [ep["task_index"]] * t
        row = {"episode_index": e_i, "tasks": [LR_TASKS[ep["task_index"]]], "length": t,
               "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": index,
               "dataset_to_index": index + t, "meta/episodes/chunk_index": 0,
               "meta/episodes/file_index": 0, "stats/action/mean": ep["action"].mean(0).tolist()}
        if video:
            row.update({f"videos/{SIDE}/chunk_index": 0, f"videos/{SIDE}/file_index": 0,
                        f"videos/{SIDE}/from_timestamp": index / LR_FPS,
                        f"videos/{SIDE}/to_timestamp": (index + t) / LR_FPS})
        ep_rows.append(row)
        index += t
    table = {FRONT: pa.array(cols["front"], img_t),
             "observation.state": pa.array(cols["state"], vec),
             "action": pa.array(cols["action"], vec),
             "timestamp": pa.array(cols["timestamp"], pa.float32()),
             **{k: pa.array(cols[k], pa.int64())
                for k in ("frame_index", "episode_index", "index", "task_index")}}
    img_feat = {"dtype": "image", "shape": list(size), "names": ["height", "width", "channels"]}
    features = {FRONT: img_feat,
                "observation.state": {"dtype": "float32", "shape": [8], "names": None},
                "action": {"dtype": "float32", "shape": [7], "names": None},
                "timestamp": {"dtype": "float32", "shape": [1], "names": None},
                **{k: {"dtype": "int64", "shape": [1], "names": None}
                   for k in ("frame_index", "episode_index", "index", "task_index")}}
    if video:
        features[SIDE] = dict(img_feat, dtype="video",
                              info={"video.fps": LR_FPS, "video.codec": "h264"})
        write_mp4(root / f"videos/{SIDE}/chunk-000/file-000.mp4",
                  np.concatenate([e["side"] for e in eps]), LR_FPS)
    else:
        table[SIDE] = pa.array(cols["side"], img_t)
        features[SIDE] = img_feat
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(table), root / "data/chunk-000/file-000.parquet")
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(ep_rows),
                   root / "meta/episodes/chunk-000/file-000.parquet")
    pd.DataFrame({"task_index": range(len(LR_TASKS))},
                 index=pd.Index(LR_TASKS, name="task")).to_parquet(root / "meta/tasks.parquet")
    info = {"codebase_version": "v3.0", "robot_type": robot_type, "total_episodes": len(eps),
            "total_frames": index, "total_tasks": len(LR_TASKS), "chunks_size": 1000,
            "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "fps": LR_FPS,
            "splits": {"train": f"0:{len(eps)}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
            if video else None,
            "features": features}
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return root
