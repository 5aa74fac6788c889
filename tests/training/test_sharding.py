"""Sharded training (torch FSDP2 over gloo, two CPU processes): a checkpoint resumes exactly."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(os.cpu_count() < 2, reason="needs two cores")
def test_a_sharded_checkpoint_resumes_with_the_same_losses(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'src'}"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
           str(_free_port()), str(ROOT / "tests/training/sharded_resume.py"), str(tmp_path / "ckpt")]
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    for rank in (0, 1):
        losses = json.loads((tmp_path / f"losses-{rank}.json").read_text())
        # the second loss follows an update from the restored optimizer moments
        assert losses["resumed"] == pytest.approx(losses["uninterrupted"], abs=1e-5)
    # the checkpoint holds whole tensors, as an unsharded run writes them
    from safetensors.torch import load_file

    from tests.models.vivla.tiny_policy import make_policy

    state = load_file(tmp_path / "ckpt" / "model.safetensors")
    plain = make_policy()[0].state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == {k: tuple(v.shape) for k, v in plain.items()}
