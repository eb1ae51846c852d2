#!/usr/bin/env bash
# Where the plan's time goes on the GPU, in one call (< 7 min): bash experiments/gpu/plan_profile.sh [--quick]
# Timings of plan variants at K = 4096 (and 16384) and a device trace of the baseline and the
# unrolled small solve, aggregated per kernel. The script writes $OUT/plan_profile.jsonl itself;
# this prints its output and keeps it (errors included) in $OUT/plan_profile.log.
set -u
source experiments/gpu/setup.sh || exit 1
out=${OUT:-/tmp}
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm --format=csv,noheader | tee "$out/plan_profile.gpu"
PYTHONUNBUFFERED=1 timeout 420 python3 experiments/gpu/plan_profile.py "$@" 2>&1 | grep -v warp | tee "$out/plan_profile.log"
echo "plan_profile.py exit status ${PIPESTATUS[0]} (124: timeout)"
