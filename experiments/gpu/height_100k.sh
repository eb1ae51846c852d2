#!/usr/bin/env bash
# Issue 5's GPU run (device machine, one call): the height task, 100k env steps on the MJX backend
# with the paper-size model (latent 128, K = 256, H = 10) and 64 episodes per iteration, evaluated
# on 64 episodes (more than the paper's 10: a steadier MAE, and the evaluation reuses the training
# collector instead of compiling a second one, ~90 s on an H100); then the newest checkpoint,
# metrics and evaluation episodes are packed into $OUT/gpu_height.tgz so that `activetouch eval`
# can restore the GPU-written checkpoint on a CPU-only machine (about 6 MB at this size).
#   bash experiments/gpu/height_100k.sh [extra --config KEY=VALUE ...]
# A run stopped by the time limit resumes on the same (warm) machine with
#   RESUME=1 bash experiments/gpu/height_100k.sh
set -u
source experiments/gpu/setup.sh || exit 1
dir=runs/gpu_height
out=${OUT:-/tmp}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
python3 -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())" | tee -a "$out/gpu.txt"
start=$(date +%s)
if [ "${RESUME:-0}" = 1 ]; then
  timeout "${LIMIT:-540}" python3 -m activetouch train --out $dir --resume --no-progress 2>&1 | grep -v warp | tee -a "$out/train.log"
else
  rm -rf $dir
  timeout "${LIMIT:-540}" python3 -m activetouch train --task height --backend mjx --steps 100000 --seed 0 --out $dir \
    --no-progress --config batch=64 --config eval_episodes=64 "$@" 2>&1 | grep -v warp | tee "$out/train.log"
fi
echo "wall_s_this_call $(( $(date +%s) - start ))" | tee -a "$out/train.log"
cp $dir/metrics.jsonl "$out/" 2>/dev/null
newest=$(ls $dir/checkpoints | grep -E '^[0-9]+$' | sort -n | tail -1)
tar czf "$out/gpu_height.tgz" $dir/metrics.jsonl $dir/checkpoints/$newest $dir/episodes && ls -l "$out"
python3 -m activetouch plot $dir --out "$out/gpu_height_mae.png" --no-render 2>&1 | grep -v warp | tail -2
