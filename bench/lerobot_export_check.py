"""Does LeRobot's own loader accept `vivla data export-lerobot` output? Offline, frame by frame.

    bash bench/lerobot_venv.sh                       # once: throwaway venv with lerobot 0.4.4
    PYTHONPATH=src /tmp/lerobot-venv/bin/python bench/lerobot_export_check.py [STORE] [--out DIR]
        [--stride K]

Without STORE a tiny store is made here (a LIBERO-layout HDF5 file with 2 demos
imported by ``import_libero_hdf5``). The store is exported with
``export_lerobot``, then loaded with ``lerobot.datasets.lerobot_dataset``'s
``LeRobotDatasetMetadata`` and ``LeRobotDataset`` (``root=``, ``HF_HUB_OFFLINE=1``:
nothing is fetched), and every frame LeRobot returns is compared with the
store: images (CHW float in [0, 1] -> uint8), state, action, timestamp, frame
and episode index, task string; plus episode boundaries, fps and totals, and a
``delta_timestamps`` query across an episode boundary (padding). Prints JSON;
exit status 1 on any mismatch.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")


def tiny_store(tmp: Path) -> Path:
    import h5py
    import numpy as np

    from vivla.data.io.libero_hdf5 import import_libero_hdf5

    rng = np.random.default_rng(0)
    path = tmp / "libero_object" / "pick_up_the_alphabet_soup_and_place_it_in_the_basket_demo.hdf5"
    path.parent.mkdir(parents=True)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["problem_info"] = json.dumps({"language_instruction": "pick up the soup"})
        data.attrs["env_args"] = json.dumps({"env_kwargs": {"control_freq": 20}})
        data.attrs["bddl_file_name"] = "bddl_files/libero_object/x.bddl"
        for i, t in enumerate((6, 4)):
            g = data.create_group(f"demo_{i}")
            g["actions"] = rng.uniform(-1, 1, (t, 7))
            for cam in ("agentview_rgb", "eye_in_hand_rgb"):
                g[f"obs/{cam}"] = rng.integers(0, 256, (t, 16, 16, 3), dtype=np.uint8)
            g["obs/ee_pos"], g["obs/ee_ori"] = rng.normal(size=(t, 3)), rng.normal(size=(t, 3))
            g["obs/gripper_states"] = rng.uniform(-0.04, 0.04, (t, 2))
    import_libero_hdf5([path], tmp / "store")
    return tmp / "store"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("store", nargs="?", help="episode store (default: a tiny one made here)")
    ap.add_argument("--out", help="export folder (default: a temporary folder)")
    ap.add_argument("--stride", type=int, default=1,
                    help="compare every STRIDE-th frame of an episode, plus its first and last "
                         "(LeRobot takes ~0.2-0.8 s per item on a big store on 2 cores)")
    args = ap.parse_args()
    try:
        import lerobot
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    except ImportError as err:
        print(f"error: LeRobot is not importable here ({err}); run bench/lerobot_venv.sh and use "
              "/tmp/lerobot-venv/bin/python", file=sys.stderr)
        return 2
    import numpy as np

    from vivla.data.io.lerobot_export import export_lerobot
    from vivla.data.store import EpisodeStore

    tmp = Path(tempfile.mkdtemp(prefix="vivla-lerobot-check-"))
    store_path = Path(args.store) if args.store else tiny_store(tmp)
    store = EpisodeStore(store_path)
    out = Path(args.out) if args.out else tmp / "export"
    export_lerobot(store, out, overwrite=True)

    problems: list[str] = []
    t0 = time.perf_counter()
    meta = LeRobotDatasetMetadata("local/vivla-export", root=out)
    if (meta.total_episodes, meta.total_frames, meta.total_tasks) != \
            (len(store), store.info["total_frames"], len(store.tasks)):
        problems.append(f"totals {meta.total_episodes, meta.total_frames, meta.total_tasks}")
    if meta.fps != store.fps:
        problems.append(f"fps {meta.fps} != {store.fps}")
    dt = 1.0 / store.fps
    ds = LeRobotDataset("local/vivla-export", root=out,
                        delta_timestamps={"action": [-dt, 0.0, dt]})
    if len(ds) != store.info["total_frames"]:
        problems.append(f"len {len(ds)} != {store.info['total_frames']}")
    cams = store.image_keys
    checked = 0
    for e, ep_meta in enumerate(store.episodes):
        lo, hi = ep_meta["dataset_from_index"], ep_meta["dataset_to_index"]
        lr_ep = meta.episodes[e]
        if (lr_ep["dataset_from_index"], lr_ep["dataset_to_index"]) != (lo, hi):
            problems.append(f"episode {e} boundaries")
        ep = store.load_episode(e)
        for f in sorted({*range(0, ep.length, max(args.stride, 1)), ep.length - 1}):
            item = ds[lo + f]
            if item["task"] != ep.task:
                problems.append(f"frame {lo + f}: task {item['task']!r}")
            if int(item["episode_index"]) != e or int(item["frame_index"]) != f:
                problems.append(f"frame {lo + f}: indices")
            if abs(float(item["timestamp"]) - f / store.fps) > 1e-5:
                problems.append(f"frame {lo + f}: timestamp {float(item['timestamp'])}")
            if not np.array_equal(item["observation.state"].numpy(), ep.state[f]):
                problems.append(f"frame {lo + f}: state")
            want = ep.action[np.clip([f - 1, f, f + 1], 0, ep.length - 1)]
            if not np.array_equal(item["action"].numpy(), want):
                problems.append(f"frame {lo + f}: action window")
            pad = [f == 0, False, f == ep.length - 1]
            if item["action_is_pad"].tolist() != pad:
                problems.append(f"frame {lo + f}: action_is_pad {item['action_is_pad'].tolist()}")
            for cam in cams:
                img = item[cam]
                if tuple(img.shape) != (3, *ep.frames[cam].shape[1:3]):
                    problems.append(f"frame {lo + f}: {cam} shape {tuple(img.shape)}")
                    continue
                back = np.round(img.permute(1, 2, 0).numpy() * 255).astype(np.uint8)
                if not np.array_equal(back, ep.frames[cam][f]):
                    problems.append(f"frame {lo + f}: {cam} pixels")
            checked += 1
    result = {"lerobot": lerobot.__version__ if hasattr(lerobot, "__version__") else "?",
              "export": str(out), "episodes": meta.total_episodes, "frames": len(ds),
              "frames_checked": checked, "cameras": cams, "fps": meta.fps,
              "load_and_check_s": round(time.perf_counter() - t0, 2),
              "ok": not problems, "problems": problems[:20]}
    print(json.dumps(result, indent=2))
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
