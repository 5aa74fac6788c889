#!/usr/bin/env bash
# A throwaway venv in which LeRobot's own dataset loader runs, for
# bench/lerobot_export_check.py. Never touches the project venv:
#
#   bash bench/lerobot_venv.sh                 # -> /tmp/lerobot-venv (LEROBOT_VENV to change)
#   /tmp/lerobot-venv/bin/python bench/lerobot_export_check.py
#
# lerobot 0.4.4 and the pure-Python packages its dataset modules import are
# installed --no-deps (its metadata pins torch<2.11 and pulls torchvision,
# wandb, ...). torch, pandas, pyarrow, av, huggingface_hub, ... come from the
# project venv through a .pth file added after pip has run, so pip never sees
# (or upgrades) the project's packages. torchvision is a stand-in: PyPI's
# torchvision wheel links libtorch_cuda and cannot load beside the CPU torch,
# and LeRobot's loader only calls torchvision.transforms.ToTensor for image
# features (PIL -> CHW float32 in [0, 1]); the stand-in implements just that
# and raises on torchvision video decoding.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${LEROBOT_VENV:-/tmp/lerobot-venv}
PROJECT_VENV=${VIVLA_VENV:-$(pwd)/.venv}
[ -d "$PROJECT_VENV" ] || PROJECT_VENV=/work/main/.venv
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
SP_PROJECT=$("$PROJECT_VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
SP=$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
rm -f "$SP/zz_vivla_project_venv.pth"   # pip must not see the project venv
"$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps \
  lerobot==0.4.4 datasets==5.2.0 dill==0.4.1 xxhash==4.1.0 multiprocess==0.70.19 \
  draccus==0.11.6 jsonlines==4.0.0 mergedeep==1.3.4 pyyaml-include==2.2 toml==0.10.2 \
  typing-inspect==0.9.0 mypy-extensions==1.2.0
"$VENV/bin/python" -m pip uninstall -q -y torchvision 2>/dev/null || true

mkdir -p "$SP/torchvision"
cat > "$SP/torchvision/__init__.py" <<'PY'
"""Stand-in for torchvision (bench/lerobot_venv.sh): only transforms.ToTensor is real."""
from . import io, transforms  # noqa: F401

__version__ = "0.0.0+vivla-stand-in"


def set_video_backend(backend):
    raise RuntimeError("torchvision stand-in: no torchvision video decoding")
PY
cat > "$SP/torchvision/transforms.py" <<'PY'
import numpy as np
import torch


class ToTensor:
    """PIL image or HWC array -> CHW tensor; uint8 scaled to float32 in [0, 1] (torchvision's rule)."""

    def __call__(self, pic):
        arr = np.array(pic, copy=True)
        if arr.ndim == 2:
            arr = arr[:, :, None]
        t = torch.from_numpy(arr).permute(2, 0, 1).contiguous()
        return t.to(torch.float32).div(255) if t.dtype == torch.uint8 else t
PY
cat > "$SP/torchvision/io.py" <<'PY'
class VideoReader:
    def __init__(self, *args, **kwargs):
        raise RuntimeError("torchvision stand-in: no torchvision.io.VideoReader")
PY
echo "$SP_PROJECT" > "$SP/zz_vivla_project_venv.pth"
HF_HUB_OFFLINE=1 "$VENV/bin/python" -c "from lerobot.datasets.lerobot_dataset import LeRobotDataset; print('[lerobot-venv] ok:', '$VENV')"
