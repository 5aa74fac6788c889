"""Stages ``pretrain`` and ``posttrain``: ViVLA on expert-agent pairs, then LoRA on the target robot.

``pretrain`` trains the whole model on every seen pair (every agent embodiment);
``posttrain`` loads it, wraps the language model with LoRA (peft) and trains the
adapters and the action decoder (fully) on the target robot's seen pairs. Both
run through ``accelerate`` (multi-process capable: each process takes its share
of every batch, accumulated over micro-batches when ``micro_batch_size`` is set,
and DDP averages the gradients, or FSDP2 shards the model with ``sharding: fsdp``),
draw batch k as a pure function of (seed, k), checkpoint every ``checkpoint_every``
steps (safetensors: model, optimizer, step) and resume from the last checkpoint with
the same next loss.
Outputs are ``save_pretrained`` folders with the tokenizer beside the weights;
post-training writes both the adapter (``adapter/``) and the merged model
(``merged/``).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch

from vivla.atomic import atomic_directory
from vivla.config import Params, PolicyParams, PolicyTrainParams, params_hash
from vivla.models.vivla import (
    SequenceBuilder,
    ViVLAConfig,
    ViVLAForActionPrediction,
    build_policy,
    collate,
    load_tokenizer,
)
from vivla.models.vivla.modeling_vivla import loss_target_counts
from vivla.models.vivla.vocabulary import build_tiny_tokenizer
from vivla.policy.data import PairDataset, SampleMix, step_rng
from vivla.training.checkpoint import (
    checkpoint_folder,
    load_training_state,
    read_training_state,
    save_training_state,
)
from vivla.training.loop import run_steps
from vivla.training.sharding import full_model_state, full_optimizer_state, load_full_state, shard

log = logging.getLogger(__name__)

LORA_DIR = "adapter"
MERGED_DIR = "merged"


def label_info(root: Path, labels_dir: str) -> dict[str, Any]:
    """What the latent labels were made with (codebook size, l_z, horizon H)."""
    path = root / labels_dir / "labels.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: missing; run `lat_label` first")
    info = json.loads(path.read_text())
    for key in ("codebook_size", "num_latent_tokens", "horizon"):
        if key not in info:
            raise KeyError(f"{path}: no field {key!r}")
    return info


def policy_config(policy: PolicyParams, labels: dict[str, Any]) -> ViVLAConfig:
    kwargs = policy.model.model_dump(exclude={"backbone_path", "tokenizer_path", "tokenizer_vocab"})
    if kwargs["backbone"] is None:
        kwargs.pop("backbone")
    return ViVLAConfig(codebook_size=labels["codebook_size"],
                       num_latent_tokens=labels["num_latent_tokens"], **kwargs)


def dataset(params: Params, root: Path, config: ViVLAConfig, split: str = "seen",
            agent_embodiments: list[str] | None = None, holdout: bool = False,
            augment: bool = False) -> PairDataset:
    """Pairs of a split; seen pairs whose agent starts from ``policy.holdout_init_states`` are
    left out (training) or the only ones (``holdout``: held-out scenes of seen tasks)."""
    p = params.policy
    if holdout and (split != "seen" or not p.holdout_init_states):
        raise ValueError("held-out scenes need split 'seen' and policy.holdout_init_states "
                         f"(got split {split!r}, holdout_init_states {p.holdout_init_states})")
    horizon = label_info(root, p.labels)["horizon"]
    held = p.holdout_init_states if split == "seen" else None
    return PairDataset(root, p.pairs, p.labels, config, p.image_key, horizon, p.fps,
                       split=split, agent_embodiments=agent_embodiments,
                       holdout_init_states=held, holdout=holdout,
                       state_key=p.state_key, random_shift_px=p.random_shift_px if augment else 0,
                       store_cache_files=p.store_cache_files, wrist_image_key=p.wrist_image_key)


def learning_rate(train: PolicyTrainParams, step: int) -> float:
    """The learning rate of optimizer step ``step`` (0-based): warm-up, then the schedule."""
    if step < train.warmup_steps:
        return train.lr * (step + 1) / train.warmup_steps
    if train.lr_schedule == "constant":
        return train.lr
    span = max(train.steps - train.warmup_steps - 1, 1)
    progress = min((step - train.warmup_steps) / span, 1.0)
    cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
    return train.lr * (train.min_lr_ratio + (1.0 - train.min_lr_ratio) * cosine)


def parameter_groups(model: torch.nn.Module, train: PolicyTrainParams) -> list[dict[str, Any]]:
    """Trainable parameters: the action decoder's (at ``action_decoder_lr``) and the rest."""
    decoder, rest = [], []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (decoder if "action_decoder." in name else rest).append(p)
    scale = (train.action_decoder_lr or train.lr) / train.lr
    return [{"params": rest, "lr": train.lr, "lr_scale": 1.0},
            {"params": decoder, "lr": train.lr * scale, "lr_scale": scale}]


class StepBatches(torch.utils.data.Dataset):
    """Item ``step`` = this process's micro-batches of batch ``step``, a pure function of
    (seed, step, item index): worker processes build them ahead and a resumed run gets
    exactly the batches an uninterrupted one would."""

    def __init__(self, builder: SequenceBuilder, data: PairDataset, mix: SampleMix,
                 train: PolicyTrainParams, seed: int, stats: tuple, pad_id: int,
                 process_index: int = 0, num_processes: int = 1):
        self.builder, self.data, self.mix, self.train, self.seed = builder, data, mix, train, seed
        self.stats, self.pad_id = stats, pad_id
        self.process_index, self.num_processes = process_index, num_processes

    def __len__(self) -> int:
        return self.train.steps

    def __getitem__(self, step: int) -> tuple[int, list[dict[str, Any]]]:
        encoded = []
        for j in range(self.process_index, self.train.batch_size, self.num_processes):
            rng = step_rng(self.seed, step, j)
            sample = self.data.sample(rng, self.mix, *self.stats)
            encoded.append(self.builder.encode(sample, rng))
        size = self.train.micro_batch_size or len(encoded)
        return step, [collate(encoded[i:i + size], self.pad_id) for i in range(0, len(encoded), size)]


def _one_thread(_: int) -> None:
    torch.set_num_threads(1)   # a data worker shares the cores with the training process


class PolicyTrainer:
    """Model, optimizer, step; ``train_step`` does one update on this process's share."""

    def __init__(self, model: torch.nn.Module, builder: SequenceBuilder, data: PairDataset,
                 mix: SampleMix, train: PolicyTrainParams, seed: int, fingerprint: str):
        from accelerate import Accelerator, DistributedDataParallelKwargs

        # A process's share of a batch may hold no action block (reasoning-only samples):
        # the action decoder then has no gradient there, which DDP must be told about.
        ddp = DistributedDataParallelKwargs(find_unused_parameters=True)
        self.accelerator = Accelerator(cpu=not torch.cuda.is_available(),
                                       mixed_precision=train.mixed_precision,
                                       kwargs_handlers=[ddp])
        if train.gradient_checkpointing:
            # not reentrant: LoRA leaves the inputs of a checkpointed layer without grad
            core_model = model.base_model.model if hasattr(model, "peft_config") else model
            core_model.activation_checkpointing_enable({"use_reentrant": False})
        # one process has nothing to shard over
        self.sharded = train.sharding == "fsdp" and self.accelerator.num_processes > 1
        if self.sharded:
            n = self.accelerator.num_processes
            if train.batch_size % n:
                # FSDP gathers and reduces at every micro-batch: each process must run as many
                raise ValueError(f"sharding: batch_size {train.batch_size} must be a multiple of "
                                 f"the {n} processes")
            groups = shard(model)         # before the optimizer: it holds the shards
            log.info("model sharded over %d processes (FSDP2): %d block groups and the root",
                     self.accelerator.num_processes, groups)
            opt = torch.optim.AdamW(parameter_groups(model, train), weight_decay=train.weight_decay)
            self.ddp, self.opt = model, self.accelerator.prepare(opt)
        else:
            opt = torch.optim.AdamW(parameter_groups(model, train), weight_decay=train.weight_decay)
            self.ddp, self.opt = self.accelerator.prepare(model, opt)
        self.model = self.accelerator.unwrap_model(self.ddp)
        self.builder, self.data, self.mix, self.train, self.seed = builder, data, mix, train, seed
        self.fingerprint = fingerprint
        self.step = 0
        self._loader, self._loader_step = None, -1
        core = self.model.base_model.model if hasattr(self.model, "peft_config") else self.model
        self.core: ViVLAForActionPrediction = core
        self.stats = (core.action_mean.float().cpu().numpy(), core.action_std.float().cpu().numpy())

    def batches(self) -> StepBatches:
        """This process's items of every batch (item j goes to process j mod world size)."""
        acc = self.accelerator
        return StepBatches(self.builder, self.data, self.mix, self.train, self.seed, self.stats,
                           self.core.token_ids.pad, acc.process_index, acc.num_processes)

    def _next_batch(self) -> list[dict[str, Any]]:
        """Batch ``self.step`` from the DataLoader (started at the current step, so after a
        resume it continues from there)."""
        if self._loader is None or self._loader_step != self.step:
            w = self.train.data_workers
            loader = torch.utils.data.DataLoader(
                self.batches(), batch_size=None, sampler=range(self.step, self.train.steps),
                num_workers=w, worker_init_fn=_one_thread if w else None,
                prefetch_factor=2 if w else None)
            self._loader, self._loader_step = iter(loader), self.step
        step, chunks = next(self._loader)
        if step != self.step:
            raise RuntimeError(f"data loader gave batch {step} for step {self.step}")
        self._loader_step += 1
        return chunks

    def train_step(self) -> dict[str, float]:
        """One optimizer step; each loss term is the mean over all of this process's targets."""
        t0 = time.perf_counter()
        chunks = self._next_batch()
        waited = time.perf_counter() - t0
        counts = [loss_target_counts(c) for c in chunks]
        totals = {k: sum(c[k] for c in counts) for k in counts[0]}
        weights = {"code_loss": self.core.config.code_loss_weight,
                   "structure_loss": self.core.config.structure_loss_weight,
                   "action_l1": self.core.config.action_loss_weight}
        accuracy_of = {"code_accuracy": "code_loss", "structure_accuracy": "structure_loss"}
        self.ddp.train()
        lr = learning_rate(self.train, self.step)
        for group in self.opt.param_groups:
            group["lr"] = lr * group["lr_scale"]
        self.opt.zero_grad(set_to_none=True)
        logged: dict[str, float] = {}
        for i, (chunk, count) in enumerate(zip(chunks, counts, strict=True)):
            # DDP all-reduces (FSDP reduce-scatters) on the last micro-batch's backward only.
            last = i == len(chunks) - 1
            if self.sharded:
                self.ddp.set_requires_gradient_sync(last)
                sync = nullcontext()
            else:
                sync = nullcontext() if last else self.accelerator.no_sync(self.ddp)
            with sync:
                with self.accelerator.autocast():
                    out = self.ddp(**chunk)
                share = {k: count[k] / totals[k] if totals[k] else 0.0 for k in weights}
                loss = sum(weights[k] * share[k] * out[k] for k in weights)
                self.accelerator.backward(loss)
            for k in weights:
                logged[k] = logged.get(k, 0.0) + share[k] * float(out[k].detach())
            for k, term in accuracy_of.items():
                if k in out:
                    logged[k] = logged.get(k, 0.0) + share[term] * float(out[k].detach())
        logged["loss"] = sum(weights[k] * logged[k] for k in weights)
        logged["lr"] = lr
        if self.accelerator.sync_gradients:
            self.accelerator.clip_grad_norm_(self.ddp.parameters(), self.train.grad_clip)
        self.opt.step()
        self.step += 1
        logged["data_wait_seconds"] = waited
        logged["step_seconds"] = time.perf_counter() - t0
        return logged

    def model_state(self) -> dict[str, torch.Tensor] | None:
        """A sharded model's whole state (every process must call it); None unsharded."""
        return full_model_state(self.ddp) if self.sharded else None

    def save(self, folder: Path) -> None:
        model_state = self.model_state()
        optim = {"adamw": full_optimizer_state(self.ddp, self.opt.optimizer)} if self.sharded else None
        if self.accelerator.is_main_process:
            save_training_state(folder, self.model, {"adamw": self.opt}, self.step, self.fingerprint,
                                model_state=model_state, optimizer_states=optim)
        self.accelerator.wait_for_everyone()

    def load(self, folder: Path) -> None:
        if not self.sharded:
            self.step, _, _ = load_training_state(folder, self.model, {"adamw": self.opt},
                                                  self.fingerprint)
            return
        self.step, model_state, optim, _, _ = read_training_state(folder, ["adamw"],
                                                                  self.fingerprint)
        load_full_state(self.ddp, self.opt.optimizer, model_state, optim["adamw"])


def train_loop(name: str, trainer: PolicyTrainer, ckpt: Path, tracker=None) -> dict[str, Any]:
    tp = trainer.train
    run = run_steps(name, trainer, trainer.train_step, tp.steps, tp.log_every, tp.checkpoint_every,
                    ckpt, lambda m: f"loss {m['loss']:.3f} code {m['code_loss']:.3f} "
                                    f"L1 {m['action_l1']:.3f}",
                    tracker, main_process=trainer.accelerator.is_main_process)
    run.update(steps=tp.steps, processes=trainer.accelerator.num_processes,
               seconds_per_step=run["seconds"] / max(tp.steps - run["resumed_from_step"], 1))
    return run


def _fingerprint(stage: str, config: ViVLAConfig, policy: PolicyParams, train: PolicyTrainParams,
                 extra: dict | None = None) -> str:
    data = policy.model_dump(include={"pairs", "labels", "image_key", "fps", "holdout_init_states",
                                      "random_shift_px", "state_key", "wrist_image_key"})
    # data_workers changes how batches are built, not which: a resume may change it
    return params_hash({"stage": stage, "config": config.to_dict(),
                        "train": train.model_dump(exclude={"data_workers"}), "data": data,
                        "mix": policy.mix.model_dump(), "seed": policy.seed, **(extra or {})})


def _write_info(folder: Path, info: dict[str, Any]) -> None:
    (folder / "training.json").write_text(json.dumps(info, indent=2, default=str))


def run_pretrain(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    policy = params.policy
    base = policy_config(policy, label_info(root, policy.labels))
    data = dataset(params, root, base, augment=True)
    tokenizer = (load_tokenizer(policy.model.tokenizer_path) if policy.model.tokenizer_path
                 else build_tiny_tokenizer(data.instructions(), policy.model.tokenizer_vocab))
    torch.manual_seed(policy.seed)
    model = build_policy(base, tokenizer, policy.model.backbone_path)
    model.set_action_stats(*data.action_stats())
    if base.state_dim:
        model.set_state_stats(*data.state_stats())
    builder = SequenceBuilder(model.config, tokenizer)
    out = root / policy.pretrain.output
    mix = SampleMix(**policy.mix.model_dump())
    fp = _fingerprint("pretrain", model.config, policy, policy.pretrain)
    trainer = PolicyTrainer(model, builder, data, mix, policy.pretrain, policy.seed, fp)
    summary = train_loop("pretrain", trainer, checkpoint_folder(out), tracker)
    summary.update({"train_pairs": len(data), "train_data": data.description,
                    "train_agent_episodes": len(data.agent_episodes()), "parameters": sum(p.numel() for p in model.parameters()),
                    "agent_embodiments": sorted(data.pairs.agent_embodiment.unique()),
                    "expert_embodiments": sorted(data.pairs.expert_embodiment.unique())})
    state = trainer.model_state()
    if trainer.accelerator.is_main_process:
        with atomic_directory(out) as tmp:
            trainer.model.save_pretrained(tmp, state_dict=state)
            tokenizer.save_pretrained(tmp)
            _write_info(tmp, summary)
        ckpt = checkpoint_folder(out)
        if ckpt.exists():
            shutil.rmtree(ckpt)
    return summary


def lora_config(policy: PolicyParams):
    from peft import LoraConfig

    lora = policy.posttrain.lora
    # Only the language model's projections get adapters (the vision tower's are named differently).
    pattern = r".*language_model.*\.(" + "|".join(lora.target_modules) + ")$"
    return LoraConfig(r=lora.r, lora_alpha=lora.alpha, lora_dropout=lora.dropout,
                      target_modules=pattern, modules_to_save=["action_decoder"])


def run_posttrain(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    from peft import get_peft_model

    policy, post = params.policy, params.policy.posttrain
    source = root / policy.pretrain.output
    if not (source / "config.json").exists():
        raise FileNotFoundError(f"{source}: no pretrained policy; run `pretrain` first")
    model = ViVLAForActionPrediction.from_pretrained(source)
    tokenizer = load_tokenizer(source)
    data = dataset(params, root, model.config, agent_embodiments=[post.robot], augment=True)
    model.set_action_stats(*data.action_stats())
    if model.config.state_dim:
        model.set_state_stats(*data.state_stats())
    torch.manual_seed(policy.seed)
    peft_model = get_peft_model(model, lora_config(policy))
    builder = SequenceBuilder(model.config, tokenizer)
    out = root / post.output
    mix = SampleMix(**policy.mix.model_dump())
    # the pretrain run's own record identifies its weights (a re-run pretrain voids the checkpoint)
    made_by = (source / "training.json").read_text() if (source / "training.json").exists() else ""
    fp = _fingerprint("posttrain", model.config, policy, post,
                      {"source": str(source), "source_run": made_by})
    trainer = PolicyTrainer(peft_model, builder, data, mix, post, policy.seed + 1, fp)
    summary = train_loop("posttrain", trainer, checkpoint_folder(out), tracker)
    trainable = sum(p.numel() for p in peft_model.parameters() if p.requires_grad)
    summary.update({"train_pairs": len(data), "train_data": data.description,
                    "train_agent_episodes": len(data.agent_episodes()), "robot": post.robot, "trainable_parameters": trainable,
                    "parameters": sum(p.numel() for p in peft_model.parameters())})
    if trainer.accelerator.is_main_process:
        with atomic_directory(out) as tmp:
            trainer.model.save_pretrained(tmp / LORA_DIR)
            merged = trainer.model.merge_and_unload()
            merged.save_pretrained(tmp / MERGED_DIR)
            for sub in (LORA_DIR, MERGED_DIR):
                tokenizer.save_pretrained(tmp / sub)
            _write_info(tmp, summary)
        ckpt = checkpoint_folder(out)
        if ckpt.exists():
            shutil.rmtree(ckpt)
    return summary
