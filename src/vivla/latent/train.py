"""Stage ``lat_train``: train every tokenizer variant with the same data and budget.

Each variant (``lat.variants``: A3C, the Genie-style baseline, ablations) is the
same ``LatentActionTokenizer`` with a few config fields changed. Training runs
through ``accelerate`` (device placement), draws batch k as a pure function of
(seed, k), checkpoints every ``checkpoint_every`` steps (safetensors; model,
both optimizers, the latent action buffer) and resumes from the last
checkpoint, so an interrupted run continues with exactly the losses an
uninterrupted one would have had. The final model of variant ``v`` is saved with
``save_pretrained`` into ``lat.output/v``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import torch

from vivla.atomic import atomic_directory, write_json_atomic
from vivla.config import LatParams, Params, params_hash
from vivla.latent.data import FramePairs, episode_table, split_tables, step_batch
from vivla.models.latent_action import LatentActionConfig, LatentActionTokenizer
from vivla.models.latent_action.buffer import LatentActionBuffer
from vivla.models.latent_action.objective import codebook_usage, discriminator_loss, generator_step
from vivla.training.checkpoint import checkpoint_folder, load_training_state, save_training_state
from vivla.training.loop import run_steps


def variant_config(lat: LatParams, name: str) -> LatentActionConfig:
    overrides = {k: v for k, v in lat.variants[name].model_dump().items() if v is not None}
    return LatentActionConfig(**{**lat.model.model_dump(), **overrides})


def warmup_scale(step: int, start: int, ramp: int) -> float:
    """0 before ``start``, then linear to 1 over ``ramp`` steps (the quantization and the
    cycle / GAN warm-ups)."""
    if step < start:
        return 0.0
    return 1.0 if ramp == 0 else min(1.0, (step - start + 1) / ramp)


class TokenizerTrainer:
    """One variant's model, optimizers, buffer and step; ``train_step`` does one update."""

    def __init__(self, config: LatentActionConfig, lat: LatParams, accelerator=None):
        from accelerate import Accelerator

        torch.manual_seed(lat.seed)
        self.lat = lat
        self.accelerator = accelerator or Accelerator(cpu=not torch.cuda.is_available())
        model = LatentActionTokenizer.from_config(config)
        self.opt_g = torch.optim.AdamW(model.generator_parameters(), lr=lat.lr,
                                       weight_decay=lat.weight_decay)
        self.opt_d = (torch.optim.AdamW(model.discriminator.parameters(),
                                        lr=lat.discriminator_lr, weight_decay=lat.weight_decay)
                      if model.discriminator is not None else None)
        prepared = self.accelerator.prepare(model, self.opt_g,
                                            *([self.opt_d] if self.opt_d else []))
        self.model = self.accelerator.unwrap_model(prepared[0])
        self.opt_g = prepared[1]
        self.opt_d = prepared[2] if self.opt_d else None
        self.buffer = LatentActionBuffer(config.buffer_batches)
        self.step = 0
        self.fingerprint = params_hash({"config": config.to_dict(), "seed": lat.seed,
                                        "lr": lat.lr, "d_lr": lat.discriminator_lr,
                                        "wd": lat.weight_decay, "batch": lat.batch_size,
                                        "horizon": lat.horizon, "stride": lat.stride,
                                        "warmup": [lat.vq_warmup_steps, lat.vq_ramp_steps,
                                                   lat.a3c_start_step, lat.a3c_ramp_steps]})

    @property
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"generator": self.opt_g, **({"discriminator": self.opt_d} if self.opt_d else {})}

    def train_step(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        dev = self.accelerator.device
        x, y = batch["frame_t"].to(dev), batch["frame_th"].to(dev)
        gen = torch.Generator().manual_seed(int(1_000_003 * self.lat.seed + self.step))
        self.model.train()
        lat = self.lat
        scale = warmup_scale(self.step, lat.a3c_start_step, lat.a3c_ramp_steps)
        quantize = warmup_scale(self.step, lat.vq_warmup_steps, lat.vq_ramp_steps)
        out = generator_step(self.model, x, y, self.buffer, gen, a3c_scale=scale,
                             quantize=quantize)
        self.opt_g.zero_grad(set_to_none=True)
        self.accelerator.backward(out.loss)
        self.opt_g.step()
        metrics = dict(out.metrics)
        metrics["a3c_scale"] = scale
        metrics["quantize"] = quantize
        if self.opt_d is not None and scale > 0:   # no GAN term yet: nothing to train it for
            d_loss = discriminator_loss(self.model, y, out.fakes)
            self.opt_d.zero_grad(set_to_none=True)
            self.accelerator.backward(d_loss)
            self.opt_d.step()
            metrics["loss/discriminator"] = d_loss.item()
        metrics["codebook/usage"] = codebook_usage(out.indices, self.model.config.codebook_size)
        every = self.lat.restart_dead_codes_every
        if every and (self.step + 1) % every == 0:
            metrics["codebook/restarted"] = self.model.quantizer.restart_dead_codes(
                out.z_e, self.model.config.dead_code_threshold, gen)
        self.buffer.push(out.indices, batch["embodiment"])
        self.step += 1
        return metrics

    def save(self, folder: Path) -> None:
        save_training_state(folder, self.model, self.optimizers, self.step, self.fingerprint,
                            extra=self.buffer.state_dict())

    def load(self, folder: Path) -> None:
        self.step, extra, _ = load_training_state(folder, self.model, self.optimizers,
                                                  self.fingerprint)
        self.buffer.load_state_dict(extra)


def train_variant(name: str, config: LatentActionConfig, lat: LatParams, data: FramePairs,
                  output: Path, tracker=None) -> dict[str, Any]:
    """Train variant ``name`` into ``output / name``; ``output`` is the stage's DVC output."""
    out_dir = output / name
    ckpt = checkpoint_folder(output, name)
    trainer = TokenizerTrainer(config, lat)
    run = run_steps(
        f"lat_train[{name}]", trainer,
        lambda: trainer.train_step(data.batch(step_batch(len(data), lat.batch_size, lat.seed,
                                                         trainer.step))),
        lat.steps, lat.log_every, lat.checkpoint_every, ckpt,
        lambda m: f"rec {m['loss/reconstruction']:.4f} ppl {m['codebook/perplexity']:.1f}", tracker)
    seconds, resumed_from = run["seconds"], run["resumed_from_step"]
    with atomic_directory(out_dir) as tmp:
        trainer.model.save_pretrained(tmp)
        (tmp / "training.json").write_text(json.dumps(
            {"variant": name, "steps": lat.steps, "resumed_from_step": resumed_from,
             "seconds": seconds, "train_pairs": len(data), "embodiments": data.embodiments},
            indent=2))
    if ckpt.exists():
        shutil.rmtree(ckpt)
    return {"final_window_mean": run["final_window_mean"], "seconds": seconds,
            "resumed_from_step": resumed_from,
            "steps_per_second": (lat.steps - resumed_from) / max(seconds, 1e-9)}


def run_lat_train(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    lat = params.lat
    seen, _ = split_tables(episode_table(root, lat.pairs))
    if seen.empty:
        raise ValueError(f"{root / lat.pairs}: no seen episodes to train the tokenizer on")
    data = FramePairs.from_table(root, seen, lat.image_key, lat.horizon, lat.stride,
                                 lat.model.image_size)
    results = {"train_pairs": len(data), "train_episodes": len(seen),
               "train_episodes_by_embodiment": seen.embodiment.value_counts().sort_index()
               .to_dict(), "variants": {}}
    for name in lat.variants:
        results["variants"][name] = train_variant(name, variant_config(lat, name), lat, data,
                                                  root / lat.output, tracker)
    write_json_atomic(root / lat.output / "train_summary.json", results)
    return results
