#!/usr/bin/env bash
# Issue 4's Pallas covariance kernel on the GPU (one call, ~5 min): see kernel_bench.py.
#   bash experiments/gpu/kernel_bench.sh [--quick]
set -u
source experiments/gpu/setup.sh || exit 1
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "${OUT:-/tmp}/kernel_bench.gpu"
timeout ${LIMIT:-420} python3 experiments/gpu/kernel_bench.py "$@" 2>&1 | grep -v -i "warp\|deprecat\|return rule"
