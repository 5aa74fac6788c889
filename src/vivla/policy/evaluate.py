"""Stage ``policy_eval``: does the expert video help on UNSEEN tasks? (offline, no simulator)

For held-out samples of unseen tasks (agent episodes and expert videos the
training stages never saw), the same (pair, time step) is scored twice: with
the expert video and with it removed. Reported: the agent's latent-code accuracy
(parallel decoding's prediction, no ground truth as input), the action L1
(robot units and normalised), and the expert-video reasoning accuracy. The
samples are a pure function of the seed, so both conditions and all models see
the same inputs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from vivla.config import Params
from vivla.models.vivla import SequenceBuilder, ViVLAForActionPrediction, collate, load_tokenizer
from vivla.policy.data import SampleMix, step_rng
from vivla.policy.train import MERGED_DIR, dataset


@torch.no_grad()
def score(model: ViVLAForActionPrediction, builder: SequenceBuilder, samples: list,
          batch_size: int = 8) -> dict[str, float]:
    """Accuracy of the agent block and the expert block, action L1 of full-layout samples."""
    agent_hits, expert_hits, l1, l1_norm = [], [], [], []
    std, mean = model.action_std.numpy(), model.action_mean.numpy()
    for a in range(0, len(samples), batch_size):
        enc = [builder.encode(s, None) for s in samples[a: a + batch_size]]
        batch = collate(enc, model.token_ids.pad)
        hidden, _ = model.hidden_states(batch["input_ids"], batch["position_ids"],
                                        batch["attention_mask"], batch["vision"])
        for i, e in enumerate(enc):
            lacts = [(s, n) for kind, s, n in e.blocks if kind == "lact"]
            for k, (s, n) in enumerate(lacts):
                pred = model.code_logits(hidden[i, s: s + n]).argmax(-1)
                hit = (pred == e.code_targets[s: s + n]).float().tolist()
                (agent_hits if k == len(lacts) - 1 else expert_hits).extend(hit)
            act = hidden[i, e.act_positions][None]
            obs = model.observation_states(hidden[i][None], batch["input_ids"][i][None])
            pred = model.decode_actions(act, None, obs, e.state[None], normalised=True)[0].numpy()
            m = e.action_mask.numpy() > 0
            err = np.abs(pred - e.actions.numpy())[m]
            l1_norm.append(err.mean())
            l1.append((err * std).mean())
    out = {"agent_code_accuracy": float(np.mean(agent_hits)), "action_l1": float(np.mean(l1)),
           "action_l1_normalised": float(np.mean(l1_norm)), "samples": len(samples)}
    if expert_hits:
        out["expert_code_accuracy"] = float(np.mean(expert_hits))
    del mean
    return out


def held_out_samples(params: Params, root: Path, model: ViVLAForActionPrediction) -> tuple[list, list]:
    """(with video, without video) samples of the same unseen pairs and time steps."""
    ev = params.policy.eval
    data = dataset(params, root, model.config, split="unseen",
                   agent_embodiments=[params.policy.posttrain.robot])
    stats = (model.action_mean.numpy(), model.action_std.numpy())
    mix = SampleMix(0.0, 0.0, 0.0)
    with_video, without = [], []
    for j in range(ev.samples):
        pair = j % len(data)
        with_video.append(data.sample(step_rng(ev.seed, 0, j), mix, *stats, kind="full", pair=pair))
        without.append(data.sample(step_rng(ev.seed, 0, j), mix, *stats, kind="no_video", pair=pair))
    return with_video, without


def run_policy_eval(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    policy = params.policy
    folders = {"pretrain": root / policy.pretrain.output,
               "posttrain": root / policy.posttrain.output / MERGED_DIR}
    results: dict[str, Any] = {"split": "unseen", "robot": policy.posttrain.robot, "models": {}}
    for name, folder in folders.items():
        if not (folder / "config.json").exists():
            raise FileNotFoundError(f"{folder}: no model; run `{name}` first")
        model = ViVLAForActionPrediction.from_pretrained(folder).eval()
        builder = SequenceBuilder(model.config, load_tokenizer(folder))
        with_video, without = held_out_samples(params, root, model)
        full, blind = score(model, builder, with_video), score(model, builder, without)
        results["models"][name] = {
            "with_video": full, "without_video": blind,
            "video_gain": {"agent_code_accuracy": full["agent_code_accuracy"] - blind["agent_code_accuracy"],
                           "action_l1": blind["action_l1"] - full["action_l1"]}}
    results["video_helps"] = bool(results["models"]["posttrain"]["video_gain"]["agent_code_accuracy"] > 0
                                  and results["models"]["posttrain"]["video_gain"]["action_l1"] > 0)
    return results
