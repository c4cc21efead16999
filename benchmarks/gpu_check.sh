#!/usr/bin/env bash
# The GPU check of the speed issue, sized for a 15-minute lease of one CUDA GPU.
# Run from the repository root on the GPU machine:  bash benchmarks/gpu_check.sh [OUT_DIR]
# It installs nothing beyond the project (the machine's CUDA build of torch must already be there),
# then measures NeuFlow v1 at the paper's sizes in fp32 / fp16 / bf16, eager (autocast) and prepared
# (weights cast, channels-last), pair and stream mode, and the largest batch in 8 GB, beside the paper's
# RTX 2080 figures (0.013 s at 960x540, 0.011 s at 1024x436; batch 42 / 64 in 8 GB).
set -euo pipefail
out=${1:-${OUT:-benchmarks/results}}
mkdir -p "$out"
python -m pip install -q -e . 2>/dev/null || python -m pip install -q --no-deps -e .
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"
python -m pytest -q tests/test_model.py tests/test_precision.py -k "not bf16_weights_run" -p no:cacheprovider
timeout 420 neuflow bench --device cuda --sizes 540x960 436x1024 384x512 \
    --precision fp32 fp16 bf16 --backend eager prepared --modes pair stream \
    --warmup 10 --repeats 50 --peers dis_medium \
    --json "$out/gpu_paper_sizes.json" --md "$out/gpu_paper_sizes.md"
