"""Run by tests/training/test_sharding.py under torchrun (two processes): train a sharded
tiny policy one step, save a checkpoint, go on two steps; then a fresh sharded model (another
init) loads the checkpoint and takes the same two steps. Each process writes both runs'
losses to losses-<rank>.json beside the checkpoint (two processes share one stdout)."""

import json
import sys
from pathlib import Path

import torch
from accelerate import Accelerator

from tests.models.vivla.tiny_policy import make_policy, make_sample
from vivla.models.vivla import collate
from vivla.training.checkpoint import read_training_state, save_training_state
from vivla.training.sharding import full_model_state, full_optimizer_state, load_full_state, shard

acc = Accelerator(cpu=True)


def fresh(seed: int):
    model, _, builder = make_policy(seed=seed)
    model.train()
    shard(model)
    return model, torch.optim.AdamW(model.parameters(), lr=1e-2), builder


def step(model, opt, builder, k: int) -> float:
    sample = make_sample(model.config, "full", seed=2 * k + acc.process_index)
    loss = model(**collate([builder.encode(sample)], model.token_ids.pad))["loss"]
    loss.backward()
    opt.step()
    opt.zero_grad()
    return float(loss)


model, opt, builder = fresh(seed=0)
step(model, opt, builder, 0)
model_state, optim_state = full_model_state(model), full_optimizer_state(model, opt)
if acc.is_main_process:
    save_training_state(sys.argv[1], model, {"adamw": opt}, 1, "test", model_state=model_state,
                        optimizer_states={"adamw": optim_state})
acc.wait_for_everyone()
uninterrupted = [step(model, opt, builder, k) for k in (1, 2)]

model, opt, builder = fresh(seed=1)
_, model_state, optim_states, _, _ = read_training_state(sys.argv[1], ["adamw"], "test")
load_full_state(model, opt, model_state, optim_states["adamw"])
resumed = [step(model, opt, builder, k) for k in (1, 2)]
out = Path(sys.argv[1]).parent / f"losses-{acc.process_index}.json"
out.write_text(json.dumps({"uninterrupted": uninterrupted, "resumed": resumed}))
