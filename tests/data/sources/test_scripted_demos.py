"""The `demos` stage end to end on one task, and its resume after an interruption."""

import json

import pytest

from vivla.cli import run_stage
from vivla.data.sources import scripted_demos
from vivla.data.store import EpisodeStore, EpisodeStoreWriter

pytestmark = pytest.mark.sim


def _params_file(tmp_path, **demos):
    cfg = {"tasks": [0], "episodes_per_task": 1, "max_attempts_per_task": 2, "workers": 1,
           "output": "data/demos", **demos}
    lines = ["sim:", "  image_size: 32", "demos:"]
    lines += [f"  {k}: {json.dumps(v)}" for k, v in cfg.items()]
    lines += ["tracking:", "  tracking_uri: sqlite:///mlruns.db"]
    path = tmp_path / "params.yaml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_demos_stage_writes_a_store_of_successful_episodes_and_metrics(tmp_path):
    metrics = run_stage("demos", _params_file(tmp_path), [], tmp_path)
    store = EpisodeStore(tmp_path / "data/demos")
    assert len(store) == 1 and store.tasks == [
        "pick up the alphabet soup and place it in the basket"]
    ep = store.load_episode(0)
    assert ep.success and ep.embodiment == "Panda" and ep.suite == "libero_object"
    assert ep.suite_task_index == 0 and ep.source == "scripted" and ep.init_state_index >= 0
    assert set(ep.frames) == {"observation.images.agentview", "observation.images.wrist"}
    assert ep.frames["observation.images.agentview"].shape[1:] == (32, 32, 3)
    assert ep.action.shape == (ep.length, 7) and ep.state.shape == (ep.length, 8)
    on_disk = json.loads((tmp_path / "metrics/demos.json").read_text())
    assert on_disk["tasks"]["libero_object/0"]["successes"] == 1
    assert on_disk == json.loads(json.dumps(metrics))
    assert 0 < metrics["success_rate"] <= 1 and metrics["seconds_per_episode"] > 0
    assert len(metrics["failed_attempts"]) == metrics["attempts"] - metrics["episodes_kept"]
    assert (tmp_path / "mlruns.db").exists()
    assert (tmp_path / "reports/demos_contact_sheet.png").stat().st_size > 0


def test_interrupted_demos_resume_without_redoing_attempts(tmp_path, monkeypatch):
    params = _params_file(tmp_path, episodes_per_task=2, max_attempts_per_task=3)

    def crash(self):
        raise KeyboardInterrupt("killed before the store was written")

    real_finalize = EpisodeStoreWriter.finalize
    monkeypatch.setattr(EpisodeStoreWriter, "finalize", crash)
    with pytest.raises(KeyboardInterrupt):
        run_stage("demos", params, [], tmp_path)
    assert not (tmp_path / "data/demos").exists()
    attempts = sorted((tmp_path / "data/demos.partial/attempts").glob("*.json"))
    assert attempts

    monkeypatch.setattr(EpisodeStoreWriter, "finalize", real_finalize)
    calls = []
    real_run_demo = scripted_demos_run_demo()
    monkeypatch.setattr("vivla.sim.demonstrator.run_demo",
                        lambda *a, **k: calls.append(1) or real_run_demo(*a, **k))
    metrics = run_stage("demos", params, [], tmp_path)
    assert calls == []  # every attempt came from the partial folder
    assert metrics["attempts"] == len(attempts)
    assert len(EpisodeStore(tmp_path / "data/demos")) == metrics["episodes_kept"]
    assert not (tmp_path / "data/demos.partial").exists()


def scripted_demos_run_demo():
    from vivla.sim.demonstrator import run_demo

    return run_demo


def test_attempt_seeds_differ_per_task_and_attempt():
    seeds = {scripted_demos.attempt_seed(0, "libero_object", t, k) for t in range(10) for k in range(5)}
    assert len(seeds) == 50
