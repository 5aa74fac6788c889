#!/usr/bin/env bash
# The paper scale on one GPU, ready for a lent machine: one step of each training stage and
# the inference step at the paper's shapes (random weights), one JSON line per piece
# (seconds, samples/s, peak memory, FLOPs). Under 8 minutes on one H100 (each piece has
# its own time limit); a piece that fails prints its error as JSON and the others go on.
#
#   bash bench/gpu_check.sh             # on a GPU: needs a CUDA build of torch in $PYTHON
#   bash bench/gpu_check.sh --dry-run   # the same pieces at params.yaml's tiny shapes, CPU
#
# PYTHON (default .venv/bin/python) is the interpreter; the project must be installed in it.
set -uo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
if [[ "${1:-}" == "--dry-run" ]]; then
    common=(--dry-run --micro-batch 2 --steps 1)
    declare -A extra=([tokenizer]="" [inference]="" [posttrain]="" [pretrain]="")
    declare -A limit=([tokenizer]=300 [inference]=300 [posttrain]=300 [pretrain]=300)
else
    "$PYTHON" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else \
'torch sees no GPU: ' + torch.__version__)" || exit 2
    nvidia-smi --query-gpu=name,memory.total --format=csv,noheader >&2 || true
    common=(--device cuda --steps 3)
    # bf16 weights for inference and LoRA (a frozen base); pretraining keeps fp32 weights
    # under bf16 autocast (params.paper.yaml's mixed_precision), as the stage runs it.
    declare -A extra=([tokenizer]="--micro-batch 64" [inference]="--dtype bf16"
                      [posttrain]="--dtype bf16 --micro-batch 8" [pretrain]="--micro-batch 8")
    declare -A limit=([tokenizer]=60 [inference]=90 [posttrain]=150 [pretrain]=180)
fi
failed=0
for piece in tokenizer inference posttrain pretrain; do
    # shellcheck disable=SC2086  # extra holds several flags
    log=$(mktemp)
    out=$(timeout "${limit[$piece]}" "$PYTHON" bench/paper_step.py --piece "$piece" \
          "${common[@]}" ${extra[$piece]} 2>"$log" | tail -n 1)
    status=$?                      # pipefail: the bench's own exit status
    if [[ $status -ne 0 || -z "$out" ]]; then
        if [[ $status -eq 124 ]]; then reason="ran past its ${limit[$piece]} s"
        else reason="exit $status: $(tail -n 1 "$log" | tr -d '"\\')"; fi
        out="{\"piece\": \"$piece\", \"error\": \"$reason\"}"
        failed=1
    fi
    rm -f "$log"
    echo "$out"
done
exit $failed
