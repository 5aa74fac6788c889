"""A synthetic project for the policy stages (a two-embodiment store, pairs, latent labels),
and the params of a tiny policy to train on it."""

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from tests.latent.squares import MOVES, square_episode
from tests.models.vivla.tiny_policy import TEST_BACKBONE
from vivla.config import parse_params
from vivla.data import schema
from vivla.data.pairs import EPISODES_FILE, PAIRS_FILE
from vivla.data.store import EpisodeStoreWriter

HORIZON = 4
UNSEEN_TASK = "move the square down"
PUSHED_FRAMES = [3, 4]


def policy_params(**policy_overrides):
    policy = {
        "model": {"backbone": TEST_BACKBONE, "image_size": 56, "video_frames": 4,
                  "max_video_groups": 4, "video_latents": 2, "max_parallel_tokens": 8,
                  "num_action_queries": 3, "action_chunk": 2, "action_decoder_hidden": 32,
                  "action_decoder_heads": 2, "tokenizer_vocab": 300},
        "pretrain": {"steps": 6, "batch_size": 4, "checkpoint_every": 3, "log_every": 2,
                     "lr": 1e-3},
        "posttrain": {"steps": 4, "batch_size": 4, "checkpoint_every": 2, "log_every": 2,
                      "lr": 1e-3, "lora": {"r": 4, "alpha": 8}},
        "eval": {"samples": 4},
    }
    for key, value in policy_overrides.items():
        policy[key] = {**policy.get(key, {}), **value} if isinstance(value, dict) else value
    return parse_params({"tracking": {"enabled": False}, "policy": policy})


def write_project(root):
    writer = EpisodeStoreWriter(root / "data/demos", fps=20)
    rows = []
    k = 0
    for t, task in enumerate(MOVES):
        for robot in ("Panda", "UR5e"):
            for init in range(3):   # three scenes: one can be held out of training entirely
                ep = square_episode(task, robot, init)
                # a wrist camera that differs from the static one (wrist_view tests)
                ep.frames["observation.images.wrist"] = 255 - ep.frames["observation.images.agentview"]
                ep.action = np.tile(np.r_[np.eye(7)[t] * 0.5, [1.0 if init else -1.0]][:7],
                                    (len(ep.action), 1)).astype(np.float32)
                # the Panda's third scene was pushed at frames 3 and 4 (recovery data)
                pushed = np.zeros((len(ep.action), 1), np.int64)
                pushed[PUSHED_FRAMES] = robot == "Panda" and init == 2
                ep.extra[schema.PERTURBED_KEY] = pushed
                ep.perturbed_steps = int(pushed.sum())
                writer.add(ep, f"e{k}")
                rows.append({"store": "data/demos", "episode_index": k, "instruction": task,
                             "embodiment": robot, "role": ep.role, "suite": "synthetic",
                             "suite_task_index": t, "init_state_index": init,
                             "length": len(ep.action), "perturbed_steps": ep.perturbed_steps,
                             "split": "unseen" if task == UNSEEN_TASK else "seen",
                             "instruction_id": t})
                k += 1
    writer.finalize()
    table = pd.DataFrame(rows)
    (root / "data/pairs").mkdir(parents=True)
    table.to_parquet(root / "data/pairs" / EPISODES_FILE)
    pairs = []
    for a in table[table.embodiment == "Panda"].itertuples():
        for e in table[(table.instruction == a.instruction) & (table.episode_index != a.episode_index)
                       & (table.init_state_index != a.init_state_index)
                       & (table.perturbed_steps == 0)].itertuples():   # as the pairs stage does
            pairs.append({"expert_store": e.store, "expert_episode": e.episode_index,
                          "agent_store": a.store, "agent_episode": a.episode_index,
                          "expert_row": e.Index, "agent_row": a.Index, "similarity": 1.0,
                          "expert_embodiment": e.embodiment, "agent_embodiment": a.embodiment,
                          "suite": "synthetic", "split": a.split,
                          "expert_instruction_id": e.instruction_id,
                          "agent_instruction_id": a.instruction_id})
    pd.DataFrame(pairs).to_parquet(root / "data/pairs" / PAIRS_FILE)
    # latent labels: the move's index, so the codes are learnable from the video
    store, ep_idx, frame, codes = [], [], [], []
    for r in table.itertuples():
        n = r.length - HORIZON
        store += [r.store] * n
        ep_idx += [r.episode_index] * n
        frame += list(range(n))
        codes += [[r.suite_task_index, (r.suite_task_index + 1) % 8]] * n
    (root / "data/lat_labels").mkdir(parents=True)
    pq.write_table(pa.table({"store": store, "episode_index": pa.array(ep_idx, pa.int64()),
                             "frame_index": pa.array(frame, pa.int64()),
                             "codes": pa.array(codes, pa.list_(pa.int16(), 2))}),
                   root / "data/lat_labels/labels.parquet")
    (root / "data/lat_labels/labels.json").write_text(json.dumps(
        {"codebook_size": 8, "num_latent_tokens": 2, "horizon": HORIZON}))
    return root
