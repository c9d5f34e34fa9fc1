#!/usr/bin/env bash
# Trains the shipped default model models/motionglot-tiny from scratch on this machine:
# synthetic dataset -> human and robot VQ-VAEs (in parallel) -> GPT-2 -> bundle.
#
#   scripts/train-default-model.sh [WORK_DIR]      (default WORK_DIR: target/train-default)
#
# Every stage writes resumable checkpoints under WORK_DIR/ckpt and a log under WORK_DIR/logs;
# rerunning the script resumes the stages that did not finish (RESUME=0 starts over).
# The step counts are sized for a 2-core CPU (see models/motionglot-tiny/README.md).
set -euo pipefail

cd "$(dirname "$0")/.."
WORK=${1:-target/train-default}
OUT=${OUT:-models/motionglot-tiny}
SEED=${SEED:-1234}
VQ_HUMAN_STEPS=${VQ_HUMAN_STEPS:-400}
# The human VQ-VAE then continues alone (resumed, new cosine horizon) to this many steps.
VQ_HUMAN_TOTAL=${VQ_HUMAN_TOTAL:-1200}
VQ_ROBOT_STEPS=${VQ_ROBOT_STEPS:-400}
GPT_STEPS=${GPT_STEPS:-800}
# The GPT then continues (resumed, new cosine horizon) to this many steps.
GPT_TOTAL=${GPT_TOTAL:-6000}
RESUME=${RESUME:-1}

resume_flag=()
if [[ "$RESUME" == 1 ]]; then resume_flag=(--resume); fi

CARGO_INCREMENTAL=0 cargo build --release
BIN="$WORK/bin/motionglot"
mkdir -p "$WORK/bin" "$WORK/ckpt" "$WORK/logs"
# A private copy: other builds may replace target/release while training runs.
cp target/release/motionglot "$BIN"

start=$(date +%s)
if [[ ! -f "$WORK/data/summary.json" ]]; then
  "$BIN" dataset build --out "$WORK/data" --size small --seed 2024 --quiet > "$WORK/logs/dataset.json"
fi

"$BIN" train vqvae --embodiment human --width 64 --nb-code 256 --data "$WORK/data" \
  --out "$WORK/ckpt/vq-human" --steps "$VQ_HUMAN_STEPS" --batch 32 --lr 5e-4 --warmup 40 \
  --val-every 100 --checkpoint-every 50 --seed "$SEED" "${resume_flag[@]}" \
  > "$WORK/logs/vq-human.json" 2> "$WORK/logs/vq-human.log" &
human_pid=$!
"$BIN" train vqvae --embodiment robot --width 64 --nb-code 128 --data "$WORK/data" \
  --out "$WORK/ckpt/vq-robot" --steps "$VQ_ROBOT_STEPS" --batch 32 --lr 5e-4 --warmup 40 \
  --val-every 100 --checkpoint-every 50 --seed "$SEED" "${resume_flag[@]}" \
  > "$WORK/logs/vq-robot.json" 2> "$WORK/logs/vq-robot.log" &
robot_pid=$!
wait "$human_pid"
wait "$robot_pid"
"$BIN" train vqvae --embodiment human --width 64 --nb-code 256 --data "$WORK/data" \
  --out "$WORK/ckpt/vq-human" --steps "$VQ_HUMAN_TOTAL" --batch 32 --lr 5e-4 --warmup 40 \
  --val-every 100 --checkpoint-every 50 --seed "$SEED" --resume \
  > "$WORK/logs/vq-human-resume.json" 2> "$WORK/logs/vq-human-resume.log"

"$BIN" train gpt --data "$WORK/data" --human-vqvae "$WORK/ckpt/vq-human" \
  --robot-vqvae "$WORK/ckpt/vq-robot" --out "$WORK/ckpt/gpt" --steps "$GPT_STEPS" \
  --batch 16 --lr 1e-3 --warmup 50 --n-layer 4 --n-embd 192 --n-head 6 --n-positions 256 \
  --text-vocab 1024 --val-every 200 --val-per-task 32 --checkpoint-every 100 --seed "$SEED" "${resume_flag[@]}" \
  > "$WORK/logs/gpt.json" 2> "$WORK/logs/gpt.log"
"$BIN" train gpt --data "$WORK/data" --human-vqvae "$WORK/ckpt/vq-human" \
  --robot-vqvae "$WORK/ckpt/vq-robot" --out "$WORK/ckpt/gpt" --steps "$GPT_TOTAL" \
  --batch 16 --lr 1e-3 --warmup 50 --n-layer 4 --n-embd 192 --n-head 6 --n-positions 256 \
  --text-vocab 1024 --val-every 500 --val-per-task 32 --checkpoint-every 100 --seed "$SEED" --resume \
  > "$WORK/logs/gpt-resume.json" 2> "$WORK/logs/gpt-resume.log"

"$BIN" train export --checkpoint "$WORK/ckpt/gpt" --out "$OUT"
echo "trained in $(( $(date +%s) - start )) s; bundle: $OUT" >&2
