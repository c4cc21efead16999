#!/usr/bin/env bash
# The GPU check of the speed issues: one command, at most 10 minutes, results as JSON under $OUT.
# Run from the repository root on the GPU machine:  bash benchmarks/gpu_check.sh [OUT_DIR]
# It installs nothing beyond the project (the machine's CUDA build of torch must already be there).
# Parts (benchmarks/gpu_check.py; each in its own try/except, a failure or a skip is written into
# the JSON with its reason, and the JSON is rewritten after every part):
#   NeuFlow fp32/fp16/bf16 eager and prepared at 540x960 and 436x1024, batch 1; RAFT large/small in
#   the same run (when torchvision imports); the largest batch in 8 GB at 540x960; TensorRT through
#   ONNX (when tensorrt imports); torch.compile(mode="reduce-overhead") (CUDA graphs).
# Then, time permitting, the model tests on the GPU and the neuflow bench table.
set -uo pipefail
out=${1:-${OUT:-benchmarks/results}}
mkdir -p "$out"
start=$(date +%s)
python -m pip install -q --no-deps -e . >"$out/pip.log" 2>&1 || echo "pip install -e . failed (see pip.log)" >&2
timeout 560 python benchmarks/gpu_check.py "$out" --budget-s 500 2>"$out/gpu_check.log"
echo "gpu_check.py exit code $?" >>"$out/gpu_check.log"
left=$(( 590 - ($(date +%s) - start) ))
if [ "$left" -gt 60 ]; then
    timeout $(( left - 10 )) python -m pytest -q tests/test_model.py tests/test_precision.py -x \
        -p no:cacheprovider >"$out/pytest_gpu.txt" 2>&1
    echo "pytest exit code $?" >>"$out/pytest_gpu.txt"
fi
ls -l "$out"
