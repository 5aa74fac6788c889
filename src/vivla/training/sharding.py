"""A model's parameters, gradients and optimizer state sharded over processes (torch FSDP2).

Each repeated block (the classes a model names in ``_no_split_modules``: Qwen2.5-VL's
decoder layers and vision blocks) becomes one shard group, the rest of the model the
root group: a process holds 1/N of every tensor and gathers one block at a time. Works on
GPUs (NCCL) and CPUs (gloo), so the same code path is tested with two CPU processes.
Checkpoints hold full tensors in the unsharded layout (any process count can resume, and
the saved model is an ordinary ``save_pretrained`` folder).
"""

from __future__ import annotations

from typing import Any

import torch
from torch.distributed.checkpoint.state_dict import (
    StateDictOptions,
    get_model_state_dict,
    get_optimizer_state_dict,
    set_model_state_dict,
    set_optimizer_state_dict,
)
from torch.distributed.fsdp import fully_shard

# Gathered on the CPU of process 0 (the others get {}: only process 0 writes checkpoints).
_FULL = StateDictOptions(full_state_dict=True, cpu_offload=True)
# Every process passes the whole state it read and keeps its shard of it.
_FROM_FULL = StateDictOptions(full_state_dict=True)


def shard(model: torch.nn.Module) -> int:
    """Shard ``model`` in place; returns the number of block groups."""
    blocks = set(getattr(model, "_no_split_modules", None) or [])
    groups = [m for m in model.modules() if type(m).__name__ in blocks]
    for module in groups:
        fully_shard(module)
    fully_shard(model)
    return len(groups)


def full_model_state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The whole model's state on process 0's CPU ({} elsewhere); every process must call it."""
    return get_model_state_dict(model, options=_FULL)


def full_optimizer_state(model: torch.nn.Module, opt: torch.optim.Optimizer) -> dict[str, Any]:
    """The optimizer's whole state in ``opt.state_dict()``'s layout (parameters by index,
    in parameter-group order) on process 0 ({} elsewhere); every process must call it."""
    named = get_optimizer_state_dict(model, opt, options=_FULL)
    if not named:
        return {}
    index = _parameter_index(named)
    groups = [{**g, "params": [index[name] for name in g["params"]]} for g in named["param_groups"]]
    return {"state": {index[name]: s for name, s in named["state"].items()}, "param_groups": groups}


def load_full_state(model: torch.nn.Module, opt: torch.optim.Optimizer,
                    model_state: dict[str, torch.Tensor], optimizer_state: dict[str, Any]) -> None:
    """Restore a sharded model and its optimizer from full states (each process its shard)."""
    set_model_state_dict(model, model_state, options=_FROM_FULL)
    # the parameter names in group order (a sharded state dict names them on every process)
    names = [name for g in get_optimizer_state_dict(model, opt)["param_groups"]
             for name in g["params"]]
    if len(names) != sum(len(g["params"]) for g in optimizer_state["param_groups"]):
        raise ValueError("the optimizer state is for another set of parameters")
    groups, start = [], 0
    for group in optimizer_state["param_groups"]:
        groups.append({**group, "params": names[start:start + len(group["params"])]})
        start += len(group["params"])
    state = {names[int(i)]: s for i, s in optimizer_state["state"].items()}
    set_optimizer_state_dict(model, opt, {"state": state, "param_groups": groups},
                             options=_FROM_FULL)


def _parameter_index(named: dict[str, Any]) -> dict[str, int]:
    names = [name for g in named["param_groups"] for name in g["params"]]
    return {name: i for i, name in enumerate(names)}
