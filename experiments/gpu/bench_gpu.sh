#!/usr/bin/env bash
# GPU benchmarks in one call (device machine):
#   bash experiments/gpu/bench_gpu.sh [env] [env-mass] [filter] [plan] [jacobian] [realtime]
# Writes JSON lines to $OUT/gpu_bench.jsonl (and prints them). `jacobian` times K = 4096 with the
# dense implicit Jacobian (3 implicit steps, the default), the factored one with all 10 steps
# implicit (and K = 16384), then the factored one with 3; `realtime` searches the largest K within
# 50 ms for the variant fastest at K = 4096 before it in the same call (the defaults if none was).
set -u
source experiments/gpu/setup.sh || exit 1
out=${OUT:-/tmp}/gpu_bench.jsonl
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm --format=csv,noheader | tee "$out.gpu"
python3 experiments/gpu/ceilings.py 2>&1 | grep -v warp | tee -a "$out"
for what in "$@"; do
  case $what in
    env)
      for b in 1024 4096 16384; do
        timeout 150 python3 -m activetouch bench env --task height --backend mjx --batch $b --steps 50 --json 2>&1 | grep -v warp | tee -a "$out"
      done ;;
    env-mass)
      timeout 300 python3 -m activetouch bench env --task mass --backend mjx --batch 4096 --steps 50 --json 2>&1 | grep -v warp | tee -a "$out" ;;
    filter)
      timeout 120 python3 -m activetouch bench filter --json 2>&1 | grep -v warp | tee -a "$out" ;;
    plan)
      timeout 200 python3 -m activetouch bench plan --candidates 1024 4096 8192 16384 --horizon 10 --json 2>&1 | grep -v warp | tee -a "$out" ;;
    jacobian)
      timeout 120 python3 -m activetouch bench plan --candidates 4096 --horizon 10 --implicit-steps 3 \
        --implicit-jacobian dense --json 2>&1 | grep -v warp | tee -a "$out"
      timeout 180 python3 -m activetouch bench plan --candidates 4096 16384 --horizon 10 --implicit-steps 10 \
        --implicit-jacobian factored --json 2>&1 | grep -v warp | tee -a "$out"
      timeout 120 python3 -m activetouch bench plan --candidates 4096 --horizon 10 --implicit-steps 3 \
        --implicit-jacobian factored --json 2>&1 | grep -v warp | tee -a "$out" ;;
    realtime)  # largest K within 50 ms (20 Hz), searched from 4096 on multiples of 256
      best=$(python3 experiments/gpu/fastest_variant.py "$out")
      timeout 400 python3 -m activetouch bench plan --candidates 4096 --horizon 10 --realtime-ms 50 \
        --realtime-start 4096 --realtime-step 256 --repeats 5 $best --json 2>&1 | grep -v warp | tee -a "$out" ;;
  esac
done
