#!/usr/bin/env bash
# The estimator at the paper's size (latent 128, MLPs 5 x 128) trained offline on mass's random
# waypoints (experiments/offline_estimator.py), on one GPU, in one call (< 10 min): the preset's
# loss, then alpha 0.001 with windows of the whole episode (experiments/FINDINGS.md, "Why the estimator learns no mass").
set -u
source experiments/gpu/setup.sh || exit 1
out=${OUT:-/tmp}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
timeout 270 python3 experiments/offline_estimator.py --task mass --motion random --epochs 10 $PAPER_SIZE \
  2>&1 | grep -v -i warn | tee "$out/mass_random_paper_size.md"
timeout 270 python3 experiments/offline_estimator.py --task mass --motion random --epochs 10 $PAPER_SIZE \
  --config train.loss.alpha=0.001 --config train.seq_len=49 \
  2>&1 | grep -v -i warn | tee "$out/mass_random_paper_size_seq_len49_alpha0.001.md"
