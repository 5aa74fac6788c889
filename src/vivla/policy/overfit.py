"""The whole loop checked on ONE demonstration: record it, train on it, replay it in LIBERO.

A policy trained on a single scripted demonstration until its action L1 is small must
succeed when run in LIBERO from that demonstration's initial state. That proves the
pieces agree: the episode store, the action / state normalisation, the model, parallel
decoding and the execution of chunks (receding horizon, binarised gripper). The same
classes as the pipeline run; only the data is one episode (its own expert video, latent
codes all 0, since they play no part in execution).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from vivla.config import Params, parse_params
from vivla.data.pairs import EPISODES_FILE, PAIRS_FILE

log = logging.getLogger(__name__)
STORE = "data/demos"
NUM_LATENT_TOKENS = 4


def record_demo(params: Params, root: Path, suite: str, task: int, init_state: int) -> dict[str, Any]:
    """One successful Panda demonstration of ``task`` from ``init_state`` into ``root/data/demos``."""
    from vivla.data.sources.scripted_demos import record_task, task_job
    from vivla.data.store import EpisodeStore

    job = replace(task_job(params, root, suite, task, "Panda", "agent", episodes=1,
                           max_attempts=1, first_init_state=init_state), store=str(root / STORE))
    records = record_task(job)
    if not records[-1].success:
        raise RuntimeError(f"the scripted demonstrator failed {suite} task {task} from init state "
                           f"{init_state} ({records[-1].error or 'no success'}); pick another")
    from vivla.data.store import EpisodeStoreWriter

    EpisodeStoreWriter(root / STORE, fps=float(params.sim.control_freq)).finalize()
    store = EpisodeStore(root / STORE)
    meta = store.episode_meta(0)
    return {"suite": suite, "task": task, "init_state": init_state, "seed": records[-1].seed,
            "length": int(meta["length"]), "instruction": meta["tasks"][0]}


def write_single_pair_project(root: Path, demo: dict[str, Any], horizon: int) -> None:
    """Pairs, episode table and latent labels of the one episode (its own expert)."""
    row = {"store": STORE, "episode_index": 0, "instruction": demo["instruction"],
           "embodiment": "Panda", "role": "agent", "suite": demo["suite"],
           "suite_task_index": demo["task"], "init_state_index": demo["init_state"],
           "length": demo["length"], "split": "seen", "instruction_id": 0}
    (root / "data/pairs").mkdir(parents=True, exist_ok=True)
    pd.DataFrame([row]).to_parquet(root / "data/pairs" / EPISODES_FILE)
    pd.DataFrame([{"expert_store": STORE, "expert_episode": 0, "agent_store": STORE,
                   "agent_episode": 0, "expert_row": 0, "agent_row": 0, "similarity": 1.0,
                   "expert_embodiment": "Panda", "agent_embodiment": "Panda",
                   "suite": demo["suite"], "split": "seen", "expert_instruction_id": 0,
                   "agent_instruction_id": 0}]).to_parquet(root / "data/pairs" / PAIRS_FILE)
    n = demo["length"] - horizon
    labels = root / "data/lat_labels"
    labels.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table({"store": [STORE] * n, "episode_index": pa.array([0] * n, pa.int64()),
                             "frame_index": pa.array(range(n), pa.int64()),
                             "codes": pa.array([[0] * NUM_LATENT_TOKENS] * n,
                                               pa.list_(pa.int16(), NUM_LATENT_TOKENS))}),
                   labels / "labels.parquet")
    (labels / "labels.json").write_text(json.dumps(
        {"codebook_size": 16, "num_latent_tokens": NUM_LATENT_TOKENS, "horizon": horizon}))


def overfit_params(params: Params, steps: int) -> Params:
    """``params`` with every training sample a full one from the one episode, no masking,
    no augmentation, no hold-out, no tracking, and ``steps`` pretraining steps."""
    raw = params.model_dump(mode="json")
    p = raw["policy"]
    p["mix"] = {"reasoning": 0.0, "no_video": 0.0, "localisation": 0.0}
    p["model"].update(temporal_mask_max=0.0, spatial_mask_max=0.0)
    p["holdout_init_states"], p["random_shift_px"] = [], 0
    p["pretrain"].update(steps=steps, checkpoint_every=max(steps, 1))
    p["pretrain"]["warmup_steps"] = min(p["pretrain"]["warmup_steps"], steps // 10)
    raw["tracking"]["enabled"] = False
    return parse_params(raw)


def replay(params: Params, root: Path, model_folder: Path, demo: dict[str, Any]) -> dict[str, Any]:
    """Run the trained policy in LIBERO from the demonstration's initial state (its own
    video as the expert video), for at most the demonstration's length + 100 steps."""
    from vivla.data.store import EpisodeStore
    from vivla.policy.inference import ViVLAPolicy
    from vivla.sim.env import EnvSpec, LiberoEnv

    ev = params.eval
    policy = ViVLAPolicy.from_pretrained(model_folder, actions_per_call=ev.policy.actions_per_call,
                                         binarize_gripper=ev.policy.binarize_gripper)
    video = EpisodeStore(root / STORE).read_frames(0, params.policy.image_key)
    cameras = tuple(ev.cameras or params.sim.cameras)
    spec = EnvSpec(demo["suite"], demo["task"], "Panda", cameras=cameras,
                   image_size=params.sim.image_size, control_freq=params.sim.control_freq,
                   render_backend=params.sim.render_backend)
    max_steps = demo["length"] + 100
    t0 = time.perf_counter()
    with LiberoEnv(spec) as env:
        obs = env.reset(init_state_index=demo["init_state"], seed=demo["seed"],
                        settle_steps=params.sim.settle_steps)
        policy.reset(0, video, demo["instruction"])
        steps, success = 0, False
        while steps < max_steps and not success:
            for action in policy.act({0: obs})[0]:
                obs, success = env.step(np.clip(action, -1.0, 1.0))
                steps += 1
                if success or steps >= max_steps:
                    break
    return {"success": bool(success), "steps": steps, "max_steps": max_steps,
            "seconds": time.perf_counter() - t0}


def run_overfit_check(params: Params, root: Path, suite: str = "libero_object", task: int = 0,
                      init_state: int = 0, steps: int = 1000) -> dict[str, Any]:
    """Record, train (``steps``), score the fit on the episode's own frames, replay."""
    from vivla.models.vivla import SequenceBuilder, ViVLAForActionPrediction, load_tokenizer
    from vivla.policy.data import SampleMix, step_rng
    from vivla.policy.evaluate import action_metrics, predict, training_median
    from vivla.policy.train import dataset, run_pretrain

    params = overfit_params(params, steps)
    root.mkdir(parents=True, exist_ok=True)
    demo_file = root / "demo.json"
    if demo_file.exists():
        demo = json.loads(demo_file.read_text())
    else:
        demo = record_demo(params, root, suite, task, init_state)
        demo_file.write_text(json.dumps(demo))
    horizon = params.lat.horizon
    write_single_pair_project(root, demo, horizon)
    train = run_pretrain(params, root)
    folder = root / params.policy.pretrain.output
    model = ViVLAForActionPrediction.from_pretrained(folder).eval()
    builder = SequenceBuilder(model.config, load_tokenizer(folder))
    data = dataset(params, root, model.config)
    stats = (model.action_mean.numpy(), model.action_std.numpy())
    samples = [data.sample(step_rng(0, 0, j), SampleMix(0.0, 0.0, 0.0), *stats, kind="full")
               for j in range(64)]
    fit = action_metrics(predict(model, builder, samples)["actions"],
                         np.stack([s.actions for s in samples]),
                         np.stack([s.action_mask for s in samples]),
                         training_median(data, model), *reversed(stats))
    rollout = replay(params, root, folder, demo)
    log.info("overfit check: action L1 / median %.3f, replay %s in %d steps",
             fit["action_l1_ratio"], "SUCCEEDED" if rollout["success"] else "FAILED",
             rollout["steps"])
    return {"demo": demo, "train_seconds": train["seconds"], "steps": steps,
            "final_window_mean": train["final_window_mean"], "fit": fit, "replay": rollout}
