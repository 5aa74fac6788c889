"""bench/gpu_check.sh and bench/paper_step.py: the prepared GPU check, run dry on the CPU."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def paper_step(*args: str) -> dict:
    out = subprocess.run([sys.executable, "bench/paper_step.py", "--dry-run", "--steps", "1",
                          *args], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_the_gpu_check_runs_every_piece_dry():
    env = {**os.environ, "PYTHON": sys.executable}
    out = subprocess.run(["bash", "bench/gpu_check.sh", "--dry-run"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=1500)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [line["piece"] for line in lines] == ["tokenizer", "inference", "posttrain", "pretrain"]
    assert all("error" not in line and line["peak_memory_gb"] > 0 for line in lines)
    inference, posttrain, pretrain = lines[1:]
    assert inference["decode_seconds"] > 0 and inference["prefix_tokens"] > 0
    # LoRA trains a small part of what pretraining trains
    assert 0 < posttrain["trainable_parameters_M"] < pretrain["trainable_parameters_M"] / 2


def test_a_failing_piece_is_reported_as_json_and_fails_the_check():
    env = {**os.environ, "PYTHON": "false"}
    out = subprocess.run(["bash", "bench/gpu_check.sh", "--dry-run"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(lines) == 4 and all(line["error"].startswith("exit 1") for line in lines)


def test_the_full_depth_flops_of_a_cut_model_match_the_full_model():
    # a training step (the same seeded samples at both depths; a random model's parallel
    # decoding may take another number of forwards at another depth)
    full = paper_step("--piece", "pretrain", "--micro-batch", "2")
    cut = paper_step("--piece", "pretrain", "--micro-batch", "2", "--text-layers", "1",
                     "--vision-layers", "1")
    assert not full["extrapolated"] and cut["extrapolated"]
    assert cut["step_tflops"] < 0.8 * full["step_tflops"]
    assert cut["full_depth_step_tflops"] == pytest.approx(full["step_tflops"], rel=0.02)
    # inference calls the towers directly: their layers are found by class name there
    inference = paper_step("--piece", "inference", "--text-layers", "1", "--vision-layers", "1")
    assert inference["full_depth_step_tflops"] > 1.2 * inference["step_tflops"]
