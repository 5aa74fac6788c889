"""The whole loop on ONE demonstration, at the scale of a params file (full version of
tests/policy/test_overfit.py).

    .venv/bin/python bench/overfit_one_demo.py [--params params.yaml] [--steps 400]
        [--suite libero_object] [--task 0] [--init-state 0] [--out /tmp/vivla-overfit]
        [-s eval.policy.actions_per_call=1 ...]

Records one scripted Panda demonstration, trains the params file's policy on it alone
(full samples, no masking, no augmentation), reports the fit on the episode's own frames
(action L1 against the episode's median action, gripper agreement, arm R^2) and replays
the policy in LIBERO from the demonstration's initial state with the params' execution
settings (actions per call, binarised gripper; ``-s`` overrides any param). It must
succeed. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import torch

from vivla.config import load_params
from vivla.policy.overfit import run_overfit_check


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--init-state", type=int, default=0)
    ap.add_argument("--out", default="/tmp/vivla-overfit")
    ap.add_argument("-s", "--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a param (repeatable)")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    params = load_params(a.params, a.set)
    torch.set_num_threads(params.torch_threads)
    out = run_overfit_check(params, Path(a.out), a.suite, a.task, a.init_state, a.steps)
    print(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
