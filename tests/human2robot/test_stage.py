"""Stages human_demos and human2robot end to end on one synthetic demonstration: the stores,
the report and the picture; a bad input stops the stage naming it; an interrupted run goes on
where it stopped."""

import json
import shutil

import numpy as np
import pytest

from vivla.cli import run_stage
from vivla.data.store import EpisodeStore

PARAMS = """sim:
  image_size: 64
  cameras: [agentview]
human2robot:
  synthetic: {tasks: [0], init_states: [10], workers: 1}
  robots: [Panda]
  augmentations:
    light_dim: {lighting: {scale: 0.5, offset: 0.05}}
tracking:
  tracking_uri: sqlite:///mlruns.db
"""


def _project(path):
    path.mkdir(parents=True, exist_ok=True)
    (path / "params.yaml").write_text(PARAMS)
    return path


@pytest.fixture(scope="module")
def demos_project(tmp_path_factory):
    root = _project(tmp_path_factory.mktemp("h2r"))
    metrics = run_stage("human_demos", str(root / "params.yaml"), [], root)
    return root, metrics


@pytest.mark.sim
def test_human_demos_writes_one_folder_per_demonstration(demos_project):
    root, metrics = demos_project
    assert metrics["demos"] == 1 and metrics["failed"] == []
    assert [p.name for p in (root / "data/human_demos").iterdir()] == ["libero_object-t00-i10"]
    assert not (root / "data/human_demos.partial").exists()


@pytest.mark.sim
def test_human2robot_stores_the_video_and_the_robot_episodes_and_resumes(demos_project, tmp_path,
                                                                         monkeypatch):
    from vivla.data.io.lerobot_export import export_lerobot
    from vivla.data.store import EpisodeStoreWriter
    from vivla.human2robot import stage

    src, _ = demos_project
    root = _project(tmp_path / "p")
    shutil.copytree(src / "data/human_demos", root / "data/human_demos")

    # interrupted once the conversion is recorded: the rerun converts nothing again
    def interrupted(self):
        raise KeyboardInterrupt("killed after the conversions")

    monkeypatch.setattr(EpisodeStoreWriter, "finalize", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_stage("human2robot", str(root / "params.yaml"), [], root)
    partial = root / "data/human2robot/robot.partial"
    records = list((partial / "conversions").glob("*.json"))
    assert [r.name for r in records] == ["libero_object-t00-i10-Panda.json"]
    from vivla.human2robot import convert as convert_module

    calls = []
    real_convert = convert_module.convert

    def counted(*args, **kwargs):
        calls.append(1)
        return real_convert(*args, **kwargs)

    monkeypatch.setattr(convert_module, "convert", counted)
    with pytest.raises(KeyboardInterrupt):   # resumed: nothing converted again
        run_stage("human2robot", str(root / "params.yaml"), [], root)
    assert calls == []
    # a recorded success whose episode is gone is converted again
    (partial / "shards" / "libero_object-t00-i10-Panda-light_dim.parquet").unlink()
    monkeypatch.undo()
    monkeypatch.setattr(convert_module, "convert", counted)
    metrics = run_stage("human2robot", str(root / "params.yaml"), [], root)
    monkeypatch.undo()
    assert calls == [1]

    assert metrics["success_rate"] == 1.0 and metrics["robots"]["Panda"]["successes"] == 1
    assert metrics["contact_within_3_frames"] == 1.0 and metrics["gripper_position_error_m"] < 0.005
    assert metrics["episodes"] == {"human": 1, "robot": 2}
    human = EpisodeStore(root / "data/human2robot/human")
    robot = EpisodeStore(root / "data/human2robot/robot")
    h = human.load_episode(0)
    assert (h.embodiment, h.role, h.action.shape[1], h.init_state_index) == ("human", "expert", 0, 10)
    demo_video = stage.read_human_demo(root / "data/human_demos/libero_object-t00-i10").frames
    np.testing.assert_array_equal(h.frames["observation.images.agentview"], demo_video[:, :, ::-1])
    sources = sorted(e["vivla/source"] for e in robot.episodes)
    assert sources == ["human2robot", "human2robot/light_dim"]
    plain, dim = (robot.load_episode(i) for i in np.argsort([e["vivla/source"] for e in robot.episodes]))
    np.testing.assert_array_equal(plain.action, dim.action)          # the same execution ...
    assert dim.frames["observation.images.agentview"].mean() < \
        plain.frames["observation.images.agentview"].mean() - 5       # ... in dimmer light
    assert plain.role == "agent" and plain.embodiment == "Panda" and plain.success
    assert export_lerobot(robot, tmp_path / "lerobot").exists()       # like any other store
    assert "| libero_object-t00-i10 | Panda | yes |" in (root / "reports/human2robot.md").read_text()
    assert (root / "reports/human2robot_grid.png").stat().st_size > 0
    assert not partial.exists()
    assert json.loads((root / "metrics/human2robot.json").read_text())["successes"] == 1
    # the pairs stage pairs the human video with the robot episodes (the same scene: the
    # paper's Human2Robot pairs, which the LIBERO default excludes)
    pairs = run_stage("pairs", str(root / "params.yaml"),
                      ["pairs.stores=[data/human2robot/human, data/human2robot/robot]",
                       "pairs.exclude_same_init=false"], root)
    assert pairs["pairs_by_embodiment"]["human_to_Panda"] == 2   # both robot episodes


def test_a_bad_demonstration_stops_the_stage_before_anything_runs(tmp_path):
    from vivla.human2robot.demo_format import DemoFormatError
    from vivla.human2robot.stage import Human2RobotError

    root = _project(tmp_path)
    with pytest.raises(Human2RobotError, match="data/human_demos: no such folder"):
        run_stage("human2robot", str(root / "params.yaml"), [], root)
    bad = root / "data/human_demos/broken"
    bad.mkdir(parents=True)
    (bad / "demo.json").write_text(json.dumps({"format": "vivla-human-demo/1"}))
    with pytest.raises(DemoFormatError, match=r"broken/demo.json: field 'instruction': Field required"):
        run_stage("human2robot", str(root / "params.yaml"), [], root)
    assert not (root / "data/human2robot").exists()
