"""Resumable training state in safetensors + JSON (no pickle anywhere).

A checkpoint folder holds ``model.safetensors`` (the model's state dict),
``optim.safetensors`` (every optimizer's tensor state), ``extra.safetensors``
(any other tensors, e.g. the latent action buffer) and ``state.json`` (step,
optimizer hyper-parameters and scalar state, a fingerprint of the run's
config). It is written to a temporary folder and swapped in, so an
interruption during a save leaves the previous checkpoint intact.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from vivla.atomic import atomic_directory

STATE_FILE = "state.json"


def checkpoint_folder(output: str | Path, part: str = "") -> Path:
    """Where the training state of the stage output ``output`` (or of its ``part``) lives.

    Beside the output, never inside it: DVC deletes a stage's outputs before it reruns the
    stage, and a checkpoint inside one would be lost with the run it should resume.
    """
    output = Path(output)
    return output.parent / f".{output.name}{'.' + part if part else ''}.checkpoint"


class CheckpointError(ValueError):
    """A checkpoint that does not belong to this run or is incomplete."""


def _optimizer_tensors(name: str, sd: dict[str, Any]) -> tuple[dict, dict]:
    tensors, scalars = {}, {}
    for pid, state in sd["state"].items():
        for key, value in state.items():
            if torch.is_tensor(value):
                tensors[f"{name}.{pid}.{key}"] = value.detach().cpu().contiguous()
            else:
                scalars[f"{pid}.{key}"] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def save_training_state(folder: str | Path, model: torch.nn.Module,
                        optimizers: dict[str, torch.optim.Optimizer], step: int,
                        fingerprint: str, extra: dict[str, torch.Tensor] | None = None,
                        meta: dict[str, Any] | None = None,
                        model_state: dict[str, torch.Tensor] | None = None,
                        optimizer_states: dict[str, dict[str, Any]] | None = None) -> Path:
    """``model_state`` / ``optimizer_states``: states gathered beforehand (a sharded model's,
    `vivla.training.sharding`); by default the model's and optimizers' own."""
    folder = Path(folder)
    if model_state is None:
        model_state = model.state_dict()
    state = {k: v.detach().cpu().contiguous() for k, v in model_state.items()}
    optimizer_states = optimizer_states or {name: opt.state_dict() for name, opt in optimizers.items()}
    optim_tensors, optim_meta = {}, {}
    for name, sd in optimizer_states.items():
        t, m = _optimizer_tensors(name, sd)
        optim_tensors.update(t)
        optim_meta[name] = m
    with atomic_directory(folder) as tmp:
        save_file(state, tmp / "model.safetensors")
        save_file(optim_tensors, tmp / "optim.safetensors")
        save_file({k: v.detach().cpu().contiguous() for k, v in (extra or {}).items()},
                  tmp / "extra.safetensors")
        (tmp / STATE_FILE).write_text(json.dumps(
            {"step": step, "fingerprint": fingerprint, "optimizers": optim_meta,
             "meta": meta or {}}, indent=1))
    return folder


def read_training_state(folder: str | Path, optimizer_names: list[str], fingerprint: str
                        ) -> tuple[int, dict[str, torch.Tensor], dict[str, dict[str, Any]],
                                   dict[str, torch.Tensor], dict[str, Any]]:
    """(step, model state, optimizer states in ``state_dict()`` layout, extra tensors, meta)."""
    folder = Path(folder)
    path = folder / STATE_FILE
    try:
        state = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing; not a training checkpoint") from None
    if state.get("fingerprint") != fingerprint:
        raise CheckpointError(f"{folder}: made by another configuration (fingerprint "
                              f"{state.get('fingerprint')!r}, this run {fingerprint!r})")
    tensors = load_file(folder / "optim.safetensors")
    optimizers = {}
    for name in optimizer_names:
        if name not in state["optimizers"]:
            raise CheckpointError(f"{path}: no state for optimizer '{name}'")
        m = state["optimizers"][name]
        per_param: dict[int, dict[str, Any]] = {}
        for key, value in tensors.items():
            owner, pid, field = key.split(".", 2)
            if owner == name:
                per_param.setdefault(int(pid), {})[field] = value
        for key, value in m["scalars"].items():
            pid, field = key.split(".", 1)
            per_param.setdefault(int(pid), {})[field] = value
        optimizers[name] = {"state": per_param, "param_groups": m["param_groups"]}
    return (int(state["step"]), load_file(folder / "model.safetensors"), optimizers,
            load_file(folder / "extra.safetensors"), state.get("meta", {}))


def load_training_state(folder: str | Path, model: torch.nn.Module,
                        optimizers: dict[str, torch.optim.Optimizer],
                        fingerprint: str) -> tuple[int, dict[str, torch.Tensor], dict[str, Any]]:
    """Restore model and optimizers in place; returns (step, extra tensors, meta)."""
    step, model_state, optimizer_states, extra, meta = read_training_state(
        folder, list(optimizers), fingerprint)
    model.load_state_dict(model_state)
    for name, opt in optimizers.items():
        opt.load_state_dict(optimizer_states[name])
    return step, extra, meta
