#!/usr/bin/env bash
# Toppling's estimator trained offline on 912 random-waypoint episodes (three times the sweep's
# 48,000 env steps; experiments/offline_estimator.py), on one GPU, in one call (< 6 min): is the
# swing of its held-out error from one epoch to the next (experiments/FINDINGS.md, "Toppling's estimator swings")
# the learning rate's, or the model size's? Three runs side by side on the one GPU: the CPU size
# at the preset's learning rate (1e-3) and at 3e-4, and the paper's size (latent 128, MLPs
# 5 x 128) at 3e-4, the rate at which that size generalised on mass (about 5 of its 10 epochs fit
# the 330 s limit on an H200).
set -u
source experiments/gpu/setup.sh || exit 1
out=${OUT:-/tmp}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
common="--task toppling --motion random --train 912 --epochs 10"
slow="--config train.learning_rate=0.0003"
run() {  # name, extra args...
  local name=$1; shift
  timeout 330 python3 experiments/offline_estimator.py $common "$@" 2>&1 | grep --line-buffered -v -i warn > "$out/$name.md"
}
run toppling_random_train912 &
run toppling_random_train912_lr0.0003 $slow &
run toppling_random_paper_size_train912_lr0.0003 $PAPER_SIZE $slow &
wait
tail -n 14 "$out"/toppling_*.md
