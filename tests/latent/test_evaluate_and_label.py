"""lat_eval (metrics, pictures, DTW alignment) and lat_label (codes per frame pair)."""

import json

import numpy as np
import pytest

from vivla.cli import run_stage
from vivla.latent.evaluate import dtw_path
from vivla.latent.label import read_labels

from .test_train import TINY_MODEL


def test_dtw_aligns_the_same_path_at_two_speeds():
    slow = np.linspace(0, 1, 20)[:, None] * np.array([[1.0, 2.0, 0.0]])
    fast = np.linspace(0, 1, 10)[:, None] * np.array([[1.0, 2.0, 0.0]])
    path = dtw_path(slow, fast)
    assert path[0] == (0, 0) and path[-1] == (19, 9)
    assert all(abs(i / 19 - j / 9) < 0.1 for i, j in path)
    assert all(b[0] >= a[0] and b[1] >= a[1] for a, b in zip(path, path[1:], strict=False))


@pytest.fixture(scope="module")
def trained(square_project):
    params = square_project / "params_lat.yaml"
    params.write_text(json.dumps({
        "lat": {"model": TINY_MODEL, "horizon": 4, "stride": 2, "batch_size": 8, "steps": 8,
                "eval_pairs": 32, "output": "models/lat_eval", "labels": "data/lat_labels",
                "report_dir": "reports/lat"},
        "tracking": {"tracking_uri": "sqlite:///mlruns.db"}}))
    run_stage("lat_train", str(params), [], square_project)
    return square_project, str(params)


def test_lat_eval_reports_every_metric_per_variant_and_pictures(trained):
    root, params = trained
    metrics = run_stage("lat_eval", params, [], root)
    assert set(metrics["variants"]) == {"a3c", "genie"}
    for m in metrics["variants"].values():
        assert m["eval_pairs"] == min(32, metrics["held_out_pairs"]) == 24
        assert 0 <= m["usage"] <= 1 and m["perplexity"] >= 1
        assert 0 <= m["cycle_accuracy"] <= 1 and 0 <= m["transfer_consistency"] <= 1
        assert m["cross_embodiment_pairs"] == 2            # (task down, init 0 and 1)
        assert 0 <= m["cross_embodiment_agreement"] <= 1 and 0 <= m["agreement_chance"] <= 1
        assert np.isfinite(m["psnr"]) and np.isfinite(m["psnr_copy"])
        assert all(np.isfinite(m[f"aligned_psnr_{k}"])
                   for k in ("transfer", "own_code", "shuffled_code"))
        assert m["agreement_above_chance"] == pytest.approx(
            m["cross_embodiment_agreement"] - m["agreement_chance"])
        assert m["code_use_psnr_gain"] == pytest.approx(
            m["aligned_psnr_own_code"] - m["aligned_psnr_shuffled_code"])
    assert "a3c_vs_genie" in metrics["comparison"]
    for name in ("reconstructions.png", "transfer.png", "latent_space.png"):
        assert (root / "reports/lat" / name).stat().st_size > 1000
    assert json.loads((root / "metrics/lat.json").read_text())["held_out_episodes"] == 4


def test_lat_label_codes_every_pair_of_every_episode(trained):
    root, params = trained
    metrics = run_stage("lat_label", params, [], root)
    labels = read_labels(root / "data/lat_labels")
    assert len(labels) == metrics["episodes"] == 16        # seen and unseen episodes
    codes = labels[("data/demos", 0)]
    assert codes.shape == (16 - 4, 2) and codes.dtype == np.int16
    assert codes.min() >= 0 and codes.max() < 8
    info = json.loads((root / "data/lat_labels/labels.json").read_text())
    assert info["variant"] == "a3c" and info["horizon"] == 4
