"""Stage lat_train: resume equals an uninterrupted run; variants train on seen episodes only."""

import json
import shutil

import numpy as np
import pytest
import torch

from vivla.config import parse_params
from vivla.latent.data import FramePairs, episode_table, split_tables, step_batch
from vivla.latent.train import TokenizerTrainer, run_lat_train, variant_config, warmup_scale
from vivla.models.latent_action import LatentActionTokenizer

TINY_MODEL = {"image_size": 32, "dinov2": {"hidden_size": 32, "num_hidden_layers": 1,
                                           "num_attention_heads": 2, "patch_size": 8},
              "hidden_size": 32, "num_layers": 1, "num_heads": 2, "num_latent_tokens": 2,
              "codebook_size": 8, "code_dim": 16, "decoder_hidden_size": 32, "decoder_layers": 1,
              "discriminator_hidden_size": 32, "discriminator_layers": 1}


def lat_params(**kw):
    lat = {"model": TINY_MODEL, "horizon": 4, "stride": 2, "batch_size": 6, "steps": 6,
           "checkpoint_every": 3, "log_every": 2, "restart_dead_codes_every": 2, **kw}
    return parse_params({"lat": lat, "tracking": {"enabled": False}})


def test_seen_episodes_only_and_batches_by_step(square_project):
    seen, unseen = split_tables(episode_table(square_project, "data/pairs"))
    assert set(unseen.instruction) == {"move the square down"}
    data = FramePairs.from_table(square_project, seen, "observation.images.agentview", 4, 2, 32)
    assert data.embodiments == ["Panda", "UR5e"]
    b = data.batch(step_batch(len(data), 5, seed=0, step=7))
    assert b["frame_t"].shape == (5, 3, 32, 32) and 0 <= b["frame_t"].min() <= b["frame_t"].max() <= 1
    assert set(b["embodiment"].tolist()) <= {0, 1}
    eps = seen.set_index("episode_index")
    assert all(eps.loc[int(e)].split == "seen" for e in b["episode_index"])
    np.testing.assert_array_equal(step_batch(100, 4, 0, 7), step_batch(100, 4, 0, 7))


def test_cached_frames_equal_the_decoded_ones(square_project):
    seen, _ = split_tables(episode_table(square_project, "data/pairs"))
    args = (square_project, seen, "observation.images.agentview", 4, 2, 16)
    cached, uncached = FramePairs.from_table(*args), FramePairs.from_table(*args)
    uncached.cache_mb = 0                                        # over budget: decode per pair
    idx = step_batch(len(cached), 7, seed=0, step=3)
    a, b = cached.batch(idx), uncached.batch(idx)
    assert cached._cached_bytes > 0 and uncached._cached_bytes == 0
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_warmup_scale_is_off_then_ramps():
    assert [warmup_scale(s, 2, 4) for s in range(7)] == [0, 0, 0.25, 0.5, 0.75, 1, 1]
    assert warmup_scale(0, 0, 0) == 1 and warmup_scale(5, 5, 0) == 1


def test_resume_gives_the_same_next_losses_as_an_uninterrupted_run(square_project, tmp_path):
    # the warm-ups change phase across the resume point (step 3)
    params = lat_params(vq_warmup_steps=2, vq_ramp_steps=2, a3c_start_step=3, a3c_ramp_steps=2)
    lat = params.lat
    seen, _ = split_tables(episode_table(square_project, "data/pairs"))
    data = FramePairs.from_table(square_project, seen, lat.image_key, 4, 2, 32)
    cfg = variant_config(lat, "a3c")

    def run(trainer, steps):
        return [trainer.train_step(data.batch(step_batch(len(data), 6, 0, trainer.step)))
                for _ in range(steps)]

    straight = run(TokenizerTrainer(cfg, lat), 6)
    first = TokenizerTrainer(cfg, lat)
    run(first, 3)
    first.save(tmp_path / "ckpt")
    resumed = TokenizerTrainer(cfg, lat)
    resumed.load(tmp_path / "ckpt")
    assert resumed.step == 3 and len(resumed.buffer) == 3
    after = run(resumed, 3)
    for a, b in zip(straight[3:], after, strict=True):
        assert a["loss/generator"] == pytest.approx(b["loss/generator"], rel=1e-6, abs=1e-7)
        assert a["loss/discriminator"] == pytest.approx(b["loss/discriminator"], rel=1e-6)


def test_checkpoint_of_another_config_is_refused(square_project, tmp_path):
    from vivla.training.checkpoint import CheckpointError

    lat = lat_params().lat
    trainer = TokenizerTrainer(variant_config(lat, "a3c"), lat)
    trainer.save(tmp_path / "ckpt")
    other = TokenizerTrainer(variant_config(lat, "genie"), lat)
    with pytest.raises(CheckpointError, match="another configuration"):
        other.load(tmp_path / "ckpt")


def test_lat_train_stage_trains_every_variant(square_project):
    params = lat_params()
    metrics = run_lat_train(params, square_project)
    assert set(metrics["variants"]) == {"a3c", "genie"}
    assert metrics["train_episodes_by_embodiment"] == {"Panda": 6, "UR5e": 6}
    a3c = metrics["variants"]["a3c"]["final_window_mean"]
    assert "loss/cycle" in a3c and "loss/discriminator" in a3c
    assert "loss/cycle" not in metrics["variants"]["genie"]["final_window_mean"]
    for name in ("a3c", "genie"):
        folder = square_project / "models/lat" / name
        model = LatentActionTokenizer.from_pretrained(folder)
        assert model.config.cycle == (name == "a3c")
        assert json.loads((folder / "training.json").read_text())["steps"] == 6
        assert not (square_project / "models" / f".lat.{name}.checkpoint").exists()


def test_interrupted_stage_resumes_from_its_last_checkpoint(square_project, monkeypatch):
    params = lat_params(variants={"a3c": {}}, output="models/lat_resume")
    real_step = TokenizerTrainer.train_step

    def dies_at_step_4(self, batch):
        if self.step == 4:
            raise KeyboardInterrupt("killed")
        return real_step(self, batch)

    monkeypatch.setattr(TokenizerTrainer, "train_step", dies_at_step_4)
    with pytest.raises(KeyboardInterrupt):
        run_lat_train(params, square_project)
    assert (square_project / "models/.lat_resume.a3c.checkpoint/state.json").exists()
    assert not (square_project / "models/lat_resume/a3c").exists()
    # DVC deletes a stage's outputs before it reruns it: the checkpoint must survive that
    shutil.rmtree(square_project / "models/lat_resume", ignore_errors=True)
    monkeypatch.setattr(TokenizerTrainer, "train_step", real_step)
    metrics = run_lat_train(params, square_project)
    assert metrics["variants"]["a3c"]["resumed_from_step"] == 3
