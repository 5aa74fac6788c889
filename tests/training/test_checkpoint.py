import json

import pytest
import torch

import vivla.training.checkpoint as ckpt_mod
from vivla.training.checkpoint import CheckpointError, load_training_state, save_training_state


def make(seed=0):
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    opts = {"main": torch.optim.AdamW(model[0].parameters(), lr=1e-2),
            "head": torch.optim.Adam(model[2].parameters(), lr=3e-3)}
    return model, opts


def train(model, opts, steps, seed):
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        x = torch.randn(16, 4, generator=g)
        loss = (model(x) - x[:, :2]).pow(2).mean()
        for o in opts.values():
            o.zero_grad()
        loss.backward()
        for o in opts.values():
            o.step()


def test_resumed_training_continues_exactly_where_it_stopped(tmp_path):
    model, opts = make()
    train(model, opts, 5, seed=1)
    buffer = torch.arange(6.0).reshape(2, 3)
    save_training_state(tmp_path / "ck", model, opts, 5, "fp", extra={"buffer": buffer},
                        meta={"rng": [1, 2]})
    train(model, opts, 5, seed=2)
    fresh, fresh_opts = make(seed=99)  # other initial weights: all of it must come back
    step, extra, meta = load_training_state(tmp_path / "ck", fresh, fresh_opts, "fp")
    assert step == 5 and meta == {"rng": [1, 2]} and torch.equal(extra["buffer"], buffer)
    train(fresh, fresh_opts, 5, seed=2)
    for a, b in zip(model.state_dict().values(), fresh.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert not list(tmp_path.glob("*.pickle")) and not list((tmp_path / "ck").glob("*.pt"))


def test_a_checkpoint_of_another_configuration_or_incomplete_is_refused(tmp_path):
    model, opts = make()
    save_training_state(tmp_path / "ck", model, opts, 3, "fp-a")
    with pytest.raises(CheckpointError, match=r"another configuration \(fingerprint 'fp-a', "
                                              r"this run 'fp-b'\)"):
        load_training_state(tmp_path / "ck", model, opts, "fp-b")
    with pytest.raises(CheckpointError, match="no state for optimizer 'extra_opt'"):
        load_training_state(tmp_path / "ck", model,
                            {**opts, "extra_opt": torch.optim.SGD(model.parameters(), lr=1)},
                            "fp-a")
    with pytest.raises(CheckpointError, match="state.json: missing"):
        load_training_state(tmp_path / "nothing", model, opts, "fp-a")


def test_an_interrupted_save_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    model, opts = make()
    save_training_state(tmp_path / "ck", model, opts, 3, "fp")
    calls = []
    real = ckpt_mod.save_file

    def dying(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # between the model and the optimizer files
        return real(*a, **k)

    monkeypatch.setattr(ckpt_mod, "save_file", dying)
    train(model, opts, 2, seed=3)
    with pytest.raises(KeyboardInterrupt):
        save_training_state(tmp_path / "ck", model, opts, 5, "fp")
    assert json.loads((tmp_path / "ck/state.json").read_text())["step"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]
