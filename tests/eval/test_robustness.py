"""Robustness conditions of eval_libero: expert videos re-rendered by replay, agent scenes
changed, LIBERO's success check deciding, and records reused per condition definition."""

import json

import imageio.v3 as iio
import numpy as np
import pytest

from vivla.config import DemoNoiseParams, SplitParams, parse_params
from vivla.data.episode import Episode
from vivla.data.pairs import EPISODES_FILE, episode_table
from vivla.data.split import TaskSplit
from vivla.data.store import EpisodeStore, EpisodeStoreWriter
from vivla.eval.robustness import ReplayError, replay
from vivla.eval.stage import run_eval_libero
from vivla.sim.env import EnvSpec, LiberoEnv
from vivla.sim.scripted import ScriptedDemonstrator, run_demo
from vivla.sim.variations import SceneEdit

pytestmark = pytest.mark.sim

SPEC = EnvSpec("libero_object", 0, cameras=("agentview",), image_size=32)
CAMERA = {"camera": {"orbit_deg": 20}, "lighting": {"scale": 0.5}}
LAYOUT = {"layout": {"shuffle": True, "remove_distractors": 2}}


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A project whose only expert video is a real scripted Panda demo (init state 5)."""
    root = tmp_path_factory.mktemp("project")
    writer = EpisodeStoreWriter(root / "data/demos", fps=20, robot_type="Panda")
    with LiberoEnv(SPEC) as env:
        demo = run_demo(env, ScriptedDemonstrator(env, DemoNoiseParams(),
                                                  np.random.default_rng(1)),
                        init_state_index=5, seed=11, max_steps=280, settle_steps=10)
        assert demo.success
        writer.add(Episode(task=env.task.language,
                           frames={"observation.images.agentview": demo.frames["agentview"]},
                           state=demo.states, action=demo.actions, embodiment="Panda",
                           role="agent", suite="libero_object", suite_task_index=0,
                           init_state_index=5, source="scripted", seed=11), "ep000")
    writer.finalize()
    table = episode_table({"data/demos": EpisodeStore(root / "data/demos")},
                          TaskSplit(SplitParams(), unseen=[]))
    (root / "data/pairs").mkdir(parents=True)
    table.to_parquet(root / "data/pairs" / EPISODES_FILE, index=False)
    return root


def test_a_replay_reproduces_the_stored_video_and_a_drift_is_an_error(project, monkeypatch):
    store = EpisodeStore(project / "data/demos")
    stored = store.read_frames(0, "observation.images.agentview")
    with LiberoEnv(SPEC) as env:
        np.testing.assert_array_equal(replay(env, store, 0, "agentview", 10), stored)
        edit = SceneEdit(parse_params({"eval": {"robustness": {"c": CAMERA}}}).eval
                         .robustness["c"], "expert", 0)
        moved = replay(env, store, 0, "agentview", 10, edit)
        assert moved.shape == stored.shape and np.abs(moved.astype(float) - stored).mean() > 5
        actions = store.read_vectors(0, "action")
        monkeypatch.setattr(store, "read_vectors", lambda i, key: (
            actions + 0.3 if key == "action" else EpisodeStore.read_vectors(store, i, key)))
        with pytest.raises(ReplayError, match=r"data/demos, episode 0: the replay drifts"):
            replay(env, store, 0, "agentview", 10)


def params(camera=CAMERA):
    return parse_params({
        "sim": {"cameras": ["agentview"], "image_size": 32},
        "eval": {"policy": {"kind": "scripted"}, "suites": ["libero_object"],
                 "tasks": {"libero_object": [0]}, "trials_per_task": 1, "workers": 2,
                 "conditions": ["full", "other_view", "other_layout"], "videos_per_task": 1,
                 "robustness": {"other_view": camera, "other_layout": LAYOUT}},
        "tracking": {"enabled": False}})


def test_robustness_conditions_run_resume_and_rerun_when_redefined(project, monkeypatch):
    metrics = run_eval_libero(params(), project)
    assert metrics["errors"] == 0, metrics["failures"]
    rates = metrics["results"]["libero_object"]["seen"]
    # the privileged demonstrator solves the task in the changed scene too: LIBERO decides
    assert {c: rates[c]["Panda"]["success_rate"] for c in rates} == {
        "full": 1.0, "other_view": 1.0, "other_layout": 1.0}
    trials = project / "data/eval_libero/trials"
    records = {p.stem.split("-")[2]: json.loads(p.read_text()) for p in trials.glob("*.json")}
    assert records["full"]["condition_params"] == {}
    assert records["other_view"]["condition_params"]["camera"]["orbit_deg"] == 20
    assert records["other_layout"]["init_state_index"] == 0  # shuffled from init 0
    # the rollout video shows the re-rendered expert video on its left
    videos = {v.rsplit("-", 3)[1]: iio.imread(project / v, plugin="pyav")
              for v in metrics["videos"]}
    full_expert, view_expert = videos["full"][0, :, :32], videos["other_view"][0, :, :32]
    assert np.abs(view_expert.astype(float) - full_expert).mean() > 5
    # the layout changes the agent's scene only: the same expert video (up to H.264 noise)
    assert np.abs(videos["other_layout"][0, :, :32].astype(float) - full_expert).mean() < 2
    picture = project / metrics["conditions_picture"]
    assert iio.imread(picture).shape[0] >= 3 * 160  # a row per condition
    cache = sorted((project / "data/eval_libero.records/experts").rglob("*.npz"))
    assert len(cache) == 1
    stamp = cache[0].stat().st_mtime_ns

    again = run_eval_libero(params(), project)
    assert again["trials_this_run"] == 0 and cache[0].stat().st_mtime_ns == stamp
    assert again["results"] == metrics["results"]

    redefined = run_eval_libero(params({"camera": {"orbit_deg": -20}}), project)
    assert redefined["trials_this_run"] == 1 and redefined["trials_resumed"] == 2
    assert len(list((project / "data/eval_libero.records/experts").rglob("*.npz"))) == 2

    # a replay that drifts skips its trials with the reason; the other conditions stand
    def drifting(*args, **kw):
        raise ReplayError("data/demos, episode 0: the replay drifts (test)")

    monkeypatch.setattr("vivla.eval.robustness.replay", drifting)
    skipped = run_eval_libero(params({"camera": {"orbit_deg": 30}}), project)
    assert skipped["trials_this_run"] == 0 and skipped["skipped"] == 1
    assert skipped["results"]["libero_object"]["seen"]["full"] == metrics["results"][
        "libero_object"]["seen"]["full"]
    record = json.loads((trials / "libero_object-t00-other_view-Panda-i00.json").read_text())
    assert record["status"] == "skipped"
    assert record["reason"] == ("condition other_view: data/demos, episode 0: the replay "
                                "drifts (test)")
