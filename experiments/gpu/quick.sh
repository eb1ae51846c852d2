#!/usr/bin/env bash
# The shortest GPU measurement (one call, < 7 min): ceilings, MJX height at batch 4096, plan K = 4096 and 16384.
set -u
source experiments/gpu/setup.sh || exit 1
out=${OUT:-/tmp}/gpu_quick.jsonl
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out.gpu"
timeout 90 python3 experiments/gpu/ceilings.py 2>&1 | grep -v warp | tee -a "$out"
timeout 150 python3 -m activetouch bench env --task height --backend mjx --batch 4096 --steps 50 --json 2>&1 | grep -v warp | tee -a "$out"
timeout 150 python3 -m activetouch bench plan --candidates 4096 16384 --horizon 10 --json 2>&1 | grep -v warp | tee -a "$out"
