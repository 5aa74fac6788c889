"""Stage ``policy_eval``: did the policy learn, and does the expert video help? (offline)

Held-out samples are scored on two splits: ``seen_heldout`` (seen tasks, agent episodes
from ``policy.holdout_init_states``: scenes no training episode used) and ``unseen``
(tasks the training never saw). Each sample is scored under input ablations that
each ignore one input, so a model that does not read an input scores no better
with it (DESIGN "How we know a model learned"):

- ``full``: the right expert video;
- ``no_video``: the video removed;
- ``other_task_video``: the expert video of another task's sample;
- ``other_task_instruction``: the instruction of another task's sample (the right video);
- ``other_task_image`` / ``other_task_state``: the image(s) / the proprioceptive state of
  another task's sample (the same donor), the rest the sample's own: which of the two the
  actions follow (a policy that copies its state's trajectory, not what it sees, fails
  closed loop);
- ``shuffled_observation``: the observation (image and state) of another sample.

Reported per split and condition: action L1 (normalised and robot units), its ratio to
the per-dimension median action of the training data (the baseline that ignores every
input), gripper open/close agreement, R^2 of the six arm dimensions, and the latent-code
accuracies. ``learned`` is true when the full condition's L1 ratio is below
``policy.eval.learned_ratio`` on every scored split of the post-trained model; a model that
did not learn says so in the log and in ``metrics/policy.json``. ``follows_state`` is true
when another task's state raises the L1 ratio more than another task's image does (on
``seen_heldout``, else ``unseen``; None without a state or with one task), and is warned of.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vivla.config import Params
from vivla.models.vivla import SequenceBuilder, ViVLAForActionPrediction, collate, load_tokenizer
from vivla.models.vivla.processing_vivla import PolicySample
from vivla.policy.data import PairDataset, SampleMix, step_rng
from vivla.policy.train import MERGED_DIR, dataset

log = logging.getLogger(__name__)
CONDITIONS = ("full", "no_video", "other_task_video", "other_task_instruction", "other_task_image",
              "other_task_state", "shuffled_observation")
OTHER_TASK_CONDITIONS = ("other_task_video", "other_task_instruction", "other_task_image",
                         "other_task_state")
ONE_TASK_SKIPPED = "the split has one task: no other task's sample to take an input from"
ARM = slice(0, 6)
GRIPPER = 6


@torch.no_grad()
def predict(model: ViVLAForActionPrediction, builder: SequenceBuilder, samples: list[PolicySample],
            batch_size: int = 8) -> dict[str, Any]:
    """Normalised action chunks (N, chunk, 7) of full-layout samples, and code hits."""
    agent_hits, expert_hits, preds = [], [], []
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
        act = torch.gather(hidden, 1, batch["act_positions"].unsqueeze(-1).expand(-1, -1, hidden.shape[-1]))
        obs = model.observation_states(hidden, batch["input_ids"])
        preds.append(model.decode_actions(act, batch["act_valid"], obs, batch["state"],
                                          normalised=True).float().numpy())
    return {"actions": np.concatenate(preds), "agent_hits": agent_hits, "expert_hits": expert_hits}


def action_metrics(pred: np.ndarray, target: np.ndarray, mask: np.ndarray, median: np.ndarray,
                   std: np.ndarray, mean: np.ndarray) -> dict[str, float]:
    """L1 (normalised, robot units), its ratio to the median action's, gripper agreement, arm R^2.

    ``pred``, ``target`` (N, chunk, 7) normalised; ``mask`` (N, chunk) valid steps; ``median``
    (7,) the training data's per-dimension median (normalised).
    """
    m = mask > 0
    p, t = pred[m], target[m]                                     # (steps, 7)
    l1 = float(np.abs(p - t).mean())
    base = float(np.abs(median[None] - t).mean())
    raw_p, raw_t = p * std + mean, t * std + mean
    sst = ((t[:, ARM] - t[:, ARM].mean(0)) ** 2).sum(0)
    sse = ((t[:, ARM] - p[:, ARM]) ** 2).sum(0)
    r2 = 1.0 - sse / np.maximum(sst, 1e-12)
    return {"action_l1_normalised": l1, "median_l1_normalised": base,
            "action_l1_ratio": l1 / max(base, 1e-12),
            "action_l1": float(np.abs(raw_p - raw_t).mean()),
            "gripper_agreement": float((np.sign(raw_p[:, GRIPPER]) == np.sign(raw_t[:, GRIPPER])).mean()),
            "arm_r2": float(r2.mean()), "arm_r2_per_dim": r2.round(4).tolist()}


def other_indices(n: int, rng: np.random.Generator, groups: np.ndarray | None = None,
                  donor_groups: np.ndarray | None = None) -> np.ndarray:
    """For each of ``n`` samples, a random other sample; with ``groups``, one whose
    ``donor_groups`` (default: ``groups``) differs from the sample's group."""
    donor = groups if donor_groups is None else donor_groups
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        allowed = np.flatnonzero(np.arange(n) != i if groups is None else donor != groups[i])
        if not len(allowed):
            raise ValueError(f"sample {i} has no other sample" + ("" if groups is None else
                             " of another task (the split has one task)"))
        out[i] = rng.choice(allowed)
    return out


def condition_samples(samples: list[PolicySample], tasks: np.ndarray, seed: int,
                      video_tasks: np.ndarray | None = None) -> dict[str, list[PolicySample]]:
    """The full samples and their input ablations (same targets, one input replaced);
    ``other_task_video`` (a video whose task, ``video_tasks``, is not the sample's) and the
    other ``other_task_*`` (an input of another task's sample) only when the samples span two
    tasks or more; ``other_task_state`` only for samples with a state."""
    rng = np.random.default_rng(seed)
    shuffled = other_indices(len(samples), rng)
    out = {
        "full": samples,
        "no_video": [replace(s, kind="no_video", video=None, video_times=None, expert_codes=None)
                     for s in samples],
        "shuffled_observation": [replace(s, observation=samples[j].observation, state=samples[j].state)
                                 for s, j in zip(samples, shuffled, strict=True)],
    }
    if len(set(tasks.tolist())) > 1:
        other = other_indices(len(samples), rng, tasks, video_tasks)
        out["other_task_video"] = [replace(s, video=samples[j].video, video_times=samples[j].video_times,
                                           expert_codes=samples[j].expert_codes)
                                   for s, j in zip(samples, other, strict=True)]
        told = other_indices(len(samples), rng, tasks)
        out["other_task_instruction"] = [replace(s, instruction=samples[j].instruction)
                                         for s, j in zip(samples, told, strict=True)]
        donor = other_indices(len(samples), rng, tasks)
        out["other_task_image"] = [replace(s, observation=samples[j].observation)
                                   for s, j in zip(samples, donor, strict=True)]
        if all(s.state is not None for s in samples):
            out["other_task_state"] = [replace(s, state=samples[j].state)
                                       for s, j in zip(samples, donor, strict=True)]
    return out


def held_out_samples(data: PairDataset, model: ViVLAForActionPrediction, count: int, seed: int
                     ) -> tuple[list[PolicySample], np.ndarray, np.ndarray]:
    """``count`` full samples spread evenly over the pairs of ``data``, each one's task id and the
    task id of its expert video."""
    stats = (model.action_mean.numpy(), model.action_std.numpy())
    mix = SampleMix(0.0, 0.0, 0.0)
    n = len(data)
    # evenly over the pair table (grouped by agent episode, so over episodes and tasks)
    rows = np.arange(count) * n // count if count <= n else np.arange(count) % n
    samples = [data.sample(step_rng(seed, 0, j), mix, *stats, kind="full", pair=int(r))
               for j, r in enumerate(rows)]
    return (samples, data.pairs.agent_instruction_id.to_numpy()[rows],
            data.pairs.expert_instruction_id.to_numpy()[rows])


def training_median(data: PairDataset, model: ViVLAForActionPrediction) -> np.ndarray:
    """Per-dimension median of the training agents' actions, normalised by the model's stats."""
    from vivla.data import schema

    acts = np.concatenate([data.store(s).read_vectors(e, schema.ACTION_KEY)
                           for s, e in data.agent_episodes()])
    return (np.median(acts, 0) - model.action_mean.numpy()) / model.action_std.numpy()


def score_split(model: ViVLAForActionPrediction, builder: SequenceBuilder, data: PairDataset,
                median: np.ndarray, count: int, seed: int) -> dict[str, Any]:
    samples, tasks, video_tasks = held_out_samples(data, model, count, seed)
    target = np.stack([s.actions for s in samples])
    mask = np.stack([s.action_mask for s in samples])
    std, mean = model.action_std.numpy(), model.action_mean.numpy()
    out: dict[str, Any] = {"data": data.description, "samples": len(samples),
                           "agent_episodes": len(data.agent_episodes())}
    for name, cond in condition_samples(samples, tasks, seed, video_tasks).items():
        p = predict(model, builder, cond)
        res = action_metrics(p["actions"], target, mask, median, std, mean)
        res["agent_code_accuracy"] = float(np.mean(p["agent_hits"]))
        if p["expert_hits"]:
            res["expert_code_accuracy"] = float(np.mean(p["expert_hits"]))
        out[name] = res
    full = out["full"]
    out["gains"] = {f"{c}_l1_ratio": out[c]["action_l1_ratio"] - full["action_l1_ratio"]
                    for c in CONDITIONS[1:] if c in out}
    why = ONE_TASK_SKIPPED if "other_task_image" not in out else "the samples carry no state"
    for name in OTHER_TASK_CONDITIONS:
        out.setdefault(name, {"skipped": why})
    return out


def run_policy_eval(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    policy = params.policy
    ev = policy.eval
    robot = [policy.posttrain.robot]
    folders = {"pretrain": root / policy.pretrain.output,
               "posttrain": root / policy.posttrain.output / MERGED_DIR}
    results: dict[str, Any] = {"robot": policy.posttrain.robot, "learned_ratio": ev.learned_ratio,
                               "models": {}}
    for name, folder in folders.items():
        if not (folder / "config.json").exists():
            raise FileNotFoundError(f"{folder}: no model; run `{name}` first")
        model = ViVLAForActionPrediction.from_pretrained(folder).eval()
        builder = SequenceBuilder(model.config, load_tokenizer(folder))
        median = training_median(dataset(params, root, model.config, agent_embodiments=robot), model)
        splits: dict[str, Any] = {}
        if policy.holdout_init_states:
            splits["seen_heldout"] = score_split(
                model, builder, dataset(params, root, model.config, agent_embodiments=robot,
                                        holdout=True), median, ev.samples, ev.seed)
        splits["unseen"] = score_split(model, builder,
                                       dataset(params, root, model.config, split="unseen",
                                               agent_embodiments=robot), median, ev.samples, ev.seed)
        results["models"][name] = splits
    final = results["models"]["posttrain"]
    ratios = {split: r["full"]["action_l1_ratio"] for split, r in final.items()}
    results["learned"] = bool(all(v < ev.learned_ratio for v in ratios.values()))
    # the right video beats no video and, where the split has two tasks, another task's video
    results["video_helps"] = bool(final["unseen"]["gains"]["no_video_l1_ratio"] > 0
                                  and final["unseen"]["gains"].get("other_task_video_l1_ratio", 1) > 0)
    # Another task's state hurts more than its image: the actions copy the state's trajectory.
    gains = final.get("seen_heldout", final["unseen"])["gains"]
    results["follows_state"] = (None if "other_task_state_l1_ratio" not in gains else
                                bool(gains["other_task_state_l1_ratio"] > gains["other_task_image_l1_ratio"]))
    if results["follows_state"]:
        log.warning("policy_eval: the actions follow the proprioceptive state more than the image: "
                    "another task's state raises the L1 ratio by %.3f, its image by %.3f",
                    gains["other_task_state_l1_ratio"], gains["other_task_image_l1_ratio"])
    if not results["learned"]:
        log.warning("policy_eval: the post-trained policy did NOT learn: held-out action L1 / "
                    "median-action L1 = %s (needs < %.2f on every split)",
                    {k: round(v, 3) for k, v in ratios.items()}, ev.learned_ratio)
    else:
        log.info("policy_eval: learned; held-out action L1 / median-action L1 = %s",
                 {k: round(v, 3) for k, v in ratios.items()})
    return results
