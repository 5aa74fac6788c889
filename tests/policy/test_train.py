"""pretrain / posttrain / policy_eval on a synthetic project; resume; the inference policy."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.policy.project import policy_params
from vivla.policy.train import LORA_DIR, MERGED_DIR, run_posttrain, run_pretrain


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src / "data", dst / "data")
    return dst


def test_pretrain_posttrain_eval_and_act(policy_project, tmp_path):
    from vivla.policy.evaluate import OTHER_TASK_CONDITIONS, run_policy_eval
    from vivla.policy.inference import load_policy
    from vivla.policy.interface import BatchPolicy

    root = _copy(policy_project, tmp_path)
    params = policy_params(holdout_init_states=[1], model={"state_dim": 8,
                           "action_decoder_context": "act_and_observation"}, random_shift_px=2)
    pre = run_pretrain(params, root)
    assert pre["train_pairs"] > 0 and pre["agent_embodiments"] == ["Panda"]
    assert pre["train_agent_episodes"] == 6 and "outside init states [1]" in pre["train_data"]
    assert (root / "models/pretrain/model.safetensors").exists()
    assert (root / "models/pretrain/tokenizer.json").exists()
    assert not (root / "models/.pretrain.checkpoint").exists()
    post = run_posttrain(params, root)
    assert 0 < post["trainable_parameters"] < post["parameters"]
    for sub in (LORA_DIR, MERGED_DIR):
        assert (root / "models/posttrain" / sub / "tokenizer.json").exists()
    assert (root / "models/posttrain" / LORA_DIR / "adapter_model.safetensors").exists()
    metrics = run_policy_eval(params, root)
    for name in ("pretrain", "posttrain"):
        for split in ("seen_heldout", "unseen"):
            m = metrics["models"][name][split]
            assert m["samples"] == 4
            gains = {"no_video_l1_ratio", "shuffled_observation_l1_ratio"}
            if split == "seen_heldout":          # 3 seen tasks; the unseen split has one
                gains |= {f"{c}_l1_ratio" for c in OTHER_TASK_CONDITIONS}
            else:
                assert all("one task" in m[c]["skipped"] for c in OTHER_TASK_CONDITIONS)
            assert set(m["gains"]) == gains
            full = m["full"]
            assert 0 <= full["agent_code_accuracy"] <= 1 and 0 <= full["gripper_agreement"] <= 1
            assert full["action_l1_ratio"] == pytest.approx(
                full["action_l1_normalised"] / full["median_l1_normalised"])
            assert "expert_code_accuracy" in full and "expert_code_accuracy" not in m["no_video"]
        assert metrics["models"][name]["seen_heldout"]["agent_episodes"] == 3   # init 1 only
        assert metrics["models"][name]["unseen"]["agent_episodes"] == 3
    assert isinstance(metrics["learned"], bool) and isinstance(metrics["follows_state"], bool)
    json.dumps(metrics)

    policy = load_policy(root / "models/posttrain")
    assert isinstance(policy, BatchPolicy)
    rng = np.random.default_rng(0)
    video = rng.integers(0, 255, (16, 32, 32, 3), dtype=np.uint8)
    policy.reset(0, video, "move the square left")
    policy.reset(1, None, "move the square left")
    policy.reset(2, video, None)
    obs = {s: {"images": {"agentview": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)},
               "state": np.zeros(8)} for s in range(3)}
    actions = policy.act(obs)
    assert set(actions) == {0, 1, 2}
    for a in actions.values():
        assert a.shape == (2, 7) and np.isfinite(a).all()
    with pytest.raises(KeyError, match="never reset"):
        policy.act({7: obs[0]})


def test_pretrain_resumes_with_the_same_next_loss(policy_project, tmp_path, monkeypatch):
    """Interrupt after step 4 (last checkpoint: step 3), rerun: the losses of a straight run."""
    from safetensors.torch import load_file

    from vivla.policy import train as T

    straight = _copy(policy_project, tmp_path / "a")
    resumed = _copy(policy_project, tmp_path / "b")
    params = policy_params()
    losses: dict[str, list] = {"a": [], "b": []}
    run = {"name": "a", "interrupt_at": None}
    original = T.PolicyTrainer.train_step

    def step(self):
        if self.step == run["interrupt_at"]:
            raise KeyboardInterrupt
        m = original(self)
        losses[run["name"]].append((self.step, m["loss"]))
        return m

    monkeypatch.setattr(T.PolicyTrainer, "train_step", step)
    run_pretrain(params, straight)
    run.update(name="b", interrupt_at=4)
    with pytest.raises(KeyboardInterrupt):
        run_pretrain(params, resumed)
    assert (resumed / "models/.pretrain.checkpoint").exists()
    assert not (resumed / "models/pretrain").exists()
    run["interrupt_at"] = None
    summary = run_pretrain(params, resumed)
    assert summary["resumed_from_step"] == 3
    a = dict(losses["a"])
    assert [s for s, _ in losses["b"]] == [1, 2, 3, 4, 4, 5, 6]   # step 4 redone after resume
    for s, loss in losses["b"][4:]:
        assert loss == pytest.approx(a[s], rel=1e-6, abs=1e-7)
    wa = load_file(straight / "models/pretrain/model.safetensors")
    wb = load_file(resumed / "models/pretrain/model.safetensors")
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-6)


def test_micro_batches_accumulate_the_whole_batch_gradient(policy_project, tmp_path, monkeypatch):
    """batch 4 in micro-batches of 1 gives the gradient and loss of batch 4 at once."""
    from vivla.policy import train as T

    original = T.PolicyTrainer.train_step
    seen: dict = {}

    def step(self):
        m = original(self)
        seen[self.train.micro_batch_size] = (m, {n: p.grad.clone() for n, p in
                                                 self.model.named_parameters()
                                                 if p.grad is not None})
        return m

    monkeypatch.setattr(T.PolicyTrainer, "train_step", step)
    for micro in (None, 1):
        root = _copy(policy_project, tmp_path / str(micro))
        run_pretrain(policy_params(pretrain={"steps": 1, "micro_batch_size": micro}), root)
    (whole, g_whole), (micro, g_micro) = seen[None], seen[1]
    for k in ("loss", "code_loss", "structure_loss", "action_l1", "code_accuracy"):
        assert micro[k] == pytest.approx(whole[k], rel=1e-5, abs=1e-6), k
    assert g_whole.keys() == g_micro.keys() and len(g_whole) > 10
    for name, g in g_whole.items():
        torch.testing.assert_close(g_micro[name], g, rtol=1e-4, atol=1e-6, msg=name)


def test_missing_inputs_are_named(policy_project, tmp_path):
    shutil.copytree(policy_project / "data/pairs", tmp_path / "data/pairs")
    with pytest.raises(FileNotFoundError, match="labels.json"):
        run_pretrain(policy_params(), tmp_path)
    with pytest.raises(FileNotFoundError, match="run `pretrain` first"):
        run_posttrain(policy_params(), tmp_path)


def free_port() -> int:
    """A port no process listens on now (torchrun's rendezvous; a fixed one collides)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_process_pretrain(project: Path, tmp_path: Path, name: str, nodes: int = 1,
                          **pretrain) -> Path:
    import yaml

    root = _copy(project, tmp_path / name)
    params_file = root / "params.yaml"
    # a checkpoint after every step: the sharded save is a collective of both processes
    params_file.write_text(yaml.safe_dump(policy_params(pretrain={"steps": 2, "checkpoint_every": 1,
                                                                  **pretrain})
                                          .model_dump(mode="json")))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).parents[2] / "src")}
    # torchrun starts the two processes; Accelerator sees RANK / WORLD_SIZE and runs over
    # gloo (`accelerate launch --cpu` would need mpirun for several CPU processes).
    # nodes=2: the README's multi-node launch, two "nodes" of one process each on this
    # machine, meeting at node 0's address (another machine's in a real cluster)
    port = str(free_port())
    launches = [[sys.executable, "-m", "torch.distributed.run", "--nnodes", str(nodes),
                 "--node_rank", str(k), "--nproc_per_node", str(2 // nodes),
                 "--master_addr", "127.0.0.1", "--master_port", port, "-m", "vivla.cli",
                 "-p", str(params_file), "pretrain"] for k in range(nodes)]
    logs = [tmp_path / f"{name}-node{k}.log" for k in range(nodes)]  # files: no pipe fills up
    procs = [subprocess.Popen(cmd, cwd=root, env=env, stdout=log.open("w"),
                              stderr=subprocess.STDOUT) for cmd, log in zip(launches, logs, strict=True)]
    try:
        for proc in procs:
            proc.wait(timeout=900)
    finally:
        for proc in procs:
            proc.kill()
    for proc, log in zip(procs, logs, strict=True):
        assert proc.returncode == 0, log.read_text()[-3000:]
    log = logs[0].read_text()  # the first launch's: rank 0 logs there
    assert json.loads((root / "metrics/pretrain.json").read_text())["processes"] == 2
    assert ("model sharded over 2 processes" in log) == (pretrain.get("sharding") == "fsdp")
    return root / "models/pretrain"


@pytest.mark.slow
@pytest.mark.skipif(os.cpu_count() < 2, reason="needs two cores")
def test_two_process_pretrain_sharded_or_not_trains_the_same_model(policy_project, tmp_path):
    from safetensors.torch import load_file

    from vivla.models.vivla import ViVLAForActionPrediction

    # micro-batches of one: gradients accumulate, and are reduced on the last one only
    replicated = _two_process_pretrain(policy_project, tmp_path, "ddp", micro_batch_size=1)
    sharded = _two_process_pretrain(policy_project, tmp_path, "fsdp", sharding="fsdp",
                                    micro_batch_size=1)
    a, b = load_file(replicated / "model.safetensors"), load_file(sharded / "model.safetensors")
    assert a.keys() == b.keys()
    for name in a:
        assert torch.allclose(a[name], b[name], atol=1e-5), name
    # the saved model is an ordinary folder, loadable without any process group
    model = ViVLAForActionPrediction.from_pretrained(sharded)
    assert model.action_decoder.query.shape[-1] == model.config.action_decoder_hidden


@pytest.mark.slow
@pytest.mark.skipif(os.cpu_count() < 2, reason="needs two cores")
def test_a_two_node_launch_trains_the_model_of_one_node(policy_project, tmp_path):
    from safetensors.torch import load_file

    one = load_file(_two_process_pretrain(policy_project, tmp_path, "one-node", micro_batch_size=1)
                    / "model.safetensors")
    two = load_file(_two_process_pretrain(policy_project, tmp_path, "two-nodes", nodes=2,
                                          micro_batch_size=1) / "model.safetensors")
    assert one.keys() == two.keys()
    for name in one:
        assert torch.equal(one[name], two[name]), name


def test_learning_rate_warms_up_then_decays_to_its_floor():
    from vivla.config import PolicyTrainParams
    from vivla.policy.train import learning_rate

    p = PolicyTrainParams(steps=110, lr=1e-3, warmup_steps=10, lr_schedule="cosine", min_lr_ratio=0.1)
    lrs = [learning_rate(p, s) for s in range(110)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:], strict=False))
    assert lrs[-1] == pytest.approx(1e-4)
    assert learning_rate(PolicyTrainParams(lr=2e-4), 50) == 2e-4


def test_action_decoder_has_its_own_learning_rate():
    from tests.models.vivla.tiny_policy import make_policy
    from vivla.config import PolicyTrainParams
    from vivla.policy.train import parameter_groups

    model, _, _ = make_policy()
    rest, decoder = parameter_groups(model, PolicyTrainParams(lr=1e-4, action_decoder_lr=1e-3))
    assert decoder["lr"] == pytest.approx(1e-3) and rest["lr"] == 1e-4
    n = sum(p.numel() for p in model.action_decoder.parameters())
    assert sum(p.numel() for p in decoder["params"]) == n
    assert sum(p.numel() for p in rest["params"]) == sum(p.numel() for p in model.parameters()) - n


def test_policy_executes_part_of_each_chunk_with_a_binary_gripper():
    from tests.models.vivla.tiny_policy import make_policy
    from vivla.policy.inference import ViVLAPolicy

    model, tok, _ = make_policy(action_chunk=4)
    policy = ViVLAPolicy(model, tok, actions_per_call=2)
    chunk = np.array([[0.1] * 6 + [0.3], [0.2] * 6 + [-0.01], [0.3] * 6 + [1.0], [0.4] * 6 + [1.0]])
    out = policy._execute(chunk)
    assert out.shape == (2, 7) and out[:, -1].tolist() == [1.0, -1.0]
    assert np.allclose(out[:, 0], [0.1, 0.2])
    with pytest.raises(ValueError, match="actions_per_call must be in \\[1, 4\\]"):
        ViVLAPolicy(model, tok, actions_per_call=5)


def test_a_wrist_view_policy_reads_both_cameras():
    from tests.models.vivla.tiny_policy import make_policy
    from vivla.policy.inference import ViVLAPolicy

    model, tok, _ = make_policy(wrist_view=True, action_decoder_context="act_and_observation")
    policy = ViVLAPolicy(model, tok)
    assert policy.cameras == ("agentview", "robot0_eye_in_hand")
    static, wrist = np.zeros((32, 32, 3), np.uint8), np.ones((32, 32, 3), np.uint8)
    frame = policy._frame({"images": {"robot0_eye_in_hand": wrist, "agentview": static}})
    assert frame.shape == (2, 32, 32, 3) and frame[1].min() == 1 and frame[0].max() == 0
    with pytest.raises(KeyError, match="no camera 'robot0_eye_in_hand'"):
        policy._frame({"images": {"agentview": static}})


def test_data_loader_workers_give_the_same_training(policy_project, tmp_path):
    """Batches built in a worker process are those built in the trainer: same weights."""
    from safetensors.torch import load_file

    weights = []
    for workers in (0, 1):
        root = _copy(policy_project, tmp_path / str(workers))
        m = run_pretrain(policy_params(pretrain={"steps": 3, "data_workers": workers}), root)
        assert "data_wait_seconds" in m["final_window_mean"]
        weights.append(load_file(root / "models/pretrain/model.safetensors"))
    for k in weights[0]:
        torch.testing.assert_close(weights[0][k], weights[1][k], rtol=0, atol=0)
