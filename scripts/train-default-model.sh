#!/usr/bin/env bash
# Trains the shipped default model models/motionglot-tiny from scratch on this machine:
# synthetic datasets -> robot and human VQ-VAEs (in parallel) -> GPT-2 (4 layers, grown to 8
# for its last three legs) -> bundle -> the human VQ-VAE's decoder fine-tuned (ten times).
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
VQ_HUMAN_STEPS=${VQ_HUMAN_STEPS:-1600}
VQ_ROBOT_STEPS=${VQ_ROBOT_STEPS:-400}
GPT_STEPS=${GPT_STEPS:-12000}
GPT_LEG2_STEPS=${GPT_LEG2_STEPS:-22000}
GPT_LEG3_STEPS=${GPT_LEG3_STEPS:-36000}
GPT_LEG4_STEPS=${GPT_LEG4_STEPS:-56000}
GPT_LEG5_STEPS=${GPT_LEG5_STEPS:-72000}
GPT_LEG7_STEPS=${GPT_LEG7_STEPS:-12000}
GPT_LEG8_STEPS=${GPT_LEG8_STEPS:-12000}
GPT_LEG9_STEPS=${GPT_LEG9_STEPS:-7000}
VQ_HUMAN_DECODER2_STEPS=${VQ_HUMAN_DECODER2_STEPS:-3000}
VQ_HUMAN_DECODER3_STEPS=${VQ_HUMAN_DECODER3_STEPS:-1500}
VQ_HUMAN_DECODER4_STEPS=${VQ_HUMAN_DECODER4_STEPS:-1500}
VQ_HUMAN_DECODER5_STEPS=${VQ_HUMAN_DECODER5_STEPS:-1500}
VQ_HUMAN_DECODER6_STEPS=${VQ_HUMAN_DECODER6_STEPS:-1500}
VQ_HUMAN_DECODER_LEG_STEPS=${VQ_HUMAN_DECODER_LEG_STEPS:-3000}
RESUME=${RESUME:-1}

resume_flag=()
if [[ "$RESUME" == 1 ]]; then resume_flag=(--resume); fi

CARGO_INCREMENTAL=0 cargo build --release
BIN="$WORK/bin/motionglot"
mkdir -p "$WORK/bin" "$WORK/ckpt" "$WORK/logs"
# A private copy: other builds may replace target/release while training runs.
cp target/release/motionglot "$BIN"

start=$(date +%s)
# The robot VQ-VAE learns from the small set (velocities are simple); the human VQ-VAE and the
# GPT's first legs from the medium one, its last leg from the full-size one.
if [[ ! -f "$WORK/data-small/summary.json" ]]; then
  "$BIN" dataset build --out "$WORK/data-small" --size small --seed 2024 --quiet > "$WORK/logs/dataset-small.json"
fi
if [[ ! -f "$WORK/data/summary.json" ]]; then
  "$BIN" dataset build --out "$WORK/data" --size medium --seed 2024 --quiet > "$WORK/logs/dataset.json"
fi

"$BIN" train vqvae --embodiment robot --width 64 --nb-code 128 --data "$WORK/data-small" \
  --out "$WORK/ckpt/vq-robot" --steps "$VQ_ROBOT_STEPS" --batch 32 --lr 5e-4 --warmup 40 \
  --val-every 100 --checkpoint-every 50 --seed "$SEED" "${resume_flag[@]}" \
  > "$WORK/logs/vq-robot.json" 2> "$WORK/logs/vq-robot.log" &
robot_pid=$!
"$BIN" train vqvae --embodiment human --width 64 --nb-code 256 --data "$WORK/data" \
  --out "$WORK/ckpt/vq-human" --steps "$VQ_HUMAN_STEPS" --batch 32 --lr 5e-4 --warmup 40 \
  --arm-weight 2.0 --val-every 200 --checkpoint-every 100 --seed "$SEED" "${resume_flag[@]}" \
  > "$WORK/logs/vq-human.json" 2> "$WORK/logs/vq-human.log"
wait "$robot_pid"

"$BIN" train gpt --data "$WORK/data" --human-vqvae "$WORK/ckpt/vq-human" \
  --robot-vqvae "$WORK/ckpt/vq-robot" --out "$WORK/ckpt/gpt" --steps "$GPT_STEPS" \
  --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 --n-head 6 --n-positions 256 \
  --text-vocab 1024 --goal-init fixed-grid --val-every 1000 --val-per-task 32 \
  --checkpoint-every 250 --seed "$SEED" "${resume_flag[@]}" \
  > "$WORK/logs/gpt.json" 2> "$WORK/logs/gpt.log"

# Leg 2 of the shipped run: resumed (AdamW moments included) to 22,000 steps on the same data.
"$BIN" train gpt --data "$WORK/data" --human-vqvae "$WORK/ckpt/vq-human" \
  --robot-vqvae "$WORK/ckpt/vq-robot" --out "$WORK/ckpt/gpt" --steps "$GPT_LEG2_STEPS" \
  --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 --n-head 6 --n-positions 256 \
  --text-vocab 1024 --goal-init fixed-grid --val-every 1000 --val-per-task 32 \
  --checkpoint-every 250 --seed "$SEED" --resume \
  > "$WORK/logs/gpt-leg2.json" 2> "$WORK/logs/gpt-leg2.log"
if [[ ! -f "$WORK/data-full/summary.json" ]]; then
  "$BIN" dataset build --out "$WORK/data-full" --size full --seed 2024 --quiet > "$WORK/logs/dataset-full.json"
fi
# Legs 3 to 5 continue the checkpoint on the full-size set with the robot tasks drawn more
# often: full_set_leg STEPS LOG_NAME [more train gpt options].
full_set_leg() {
  local steps=$1 log=$2
  shift 2
  "$BIN" train gpt --data "$WORK/data-full" --human-vqvae "$WORK/ckpt/vq-human" \
    --robot-vqvae "$WORK/ckpt/vq-robot" --out "$WORK/ckpt/gpt" --steps "$steps" \
    --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 --n-head 6 --n-positions 256 \
    --text-vocab 1024 --goal-init fixed-grid --val-every 1000 --val-per-task 32 \
    --checkpoint-every 250 --seed "$SEED" --task-weight robot=3 --task-weight caption-robot=1.5 \
    --task-weight caption-human=0.5 --resume "$@" \
    > "$WORK/logs/$log.json" 2> "$WORK/logs/$log.log"
}
full_set_leg "$GPT_LEG3_STEPS" gpt-leg3
full_set_leg "$GPT_LEG4_STEPS" gpt-leg4
# Leg 5: a quarter of the text-to-motion prompts also given with distractor nouns inserted.
full_set_leg "$GPT_LEG5_STEPS" gpt-leg5 --distractor-share 0.25
# Legs 7 to 9 train the 8-layer GPT on from the weights in FROM, each with a schedule of its own
# (fresh AdamW moments): deep_leg FROM OUT_DIR STEPS LR WARMUP SEED LOG_NAME.
deep_leg() {
  local from=$1 out=$2 steps=$3 lr=$4 warmup=$5 seed=$6 log=$7
  if [[ "$RESUME" != 1 ]]; then rm -rf "$out"; fi
  local start=(--init-from "$from")
  if [[ -f "$out/train_state.json" ]]; then start=(--resume); fi
  "$BIN" train gpt --data "$WORK/data-full" --human-vqvae "$WORK/ckpt/vq-human" \
    --robot-vqvae "$WORK/ckpt/vq-robot" --out "$out" --steps "$steps" --batch 16 --lr "$lr" \
    --warmup "$warmup" --text-vocab 1024 --goal-init fixed-grid --val-every 1000 \
    --val-per-task 32 --checkpoint-every 250 --seed "$seed" --task-weight robot=3 \
    --task-weight caption-robot=1.5 --task-weight caption-human=0.5 --distractor-share 0.25 \
    "${start[@]}" > "$WORK/logs/$log.json" 2> "$WORK/logs/$log.log"
}
# Leg 7: the 4-layer GPT grown to 8 layers (each layer followed by a copy of itself with zero
# output projections, so it starts as the same model), then trained on.
if [[ "$RESUME" != 1 ]]; then rm -rf "$WORK/ckpt/gpt-grown"; fi
if [[ ! -f "$WORK/ckpt/gpt-grown/gpt2.safetensors" ]]; then
  "$BIN" train grow --checkpoint "$WORK/ckpt/gpt" --out "$WORK/ckpt/gpt-grown" --n-layer 8 \
    > "$WORK/logs/grow.json"
fi
deep_leg "$WORK/ckpt/gpt-grown" "$WORK/ckpt/gpt8" "$GPT_LEG7_STEPS" 3e-4 300 7 gpt-leg7
deep_leg "$WORK/ckpt/gpt8" "$WORK/ckpt/gpt8-leg8" "$GPT_LEG8_STEPS" 2e-4 300 8 gpt-leg8
deep_leg "$WORK/ckpt/gpt8-leg8" "$WORK/ckpt/gpt8-leg9" "$GPT_LEG9_STEPS" 1.5e-4 200 9 gpt-leg9
"$BIN" train export --checkpoint "$WORK/ckpt/gpt8-leg9" --out "$OUT" --data "$WORK/data-full"

# The human VQ-VAE's decoder alone, fine-tuned from checkpoint FROM into NAME on dataset DATA
# (the encoder and codebook stay, so every motion keeps its codes and the GPT stays valid),
# always with a term of weight HEADING on the heading its decoded motions drift to:
# decoder_fine_tune FROM NAME DATA HEADING [more options].
decoder_fine_tune() {
  local from=$1 name=$2 data=$3 heading=$4
  shift 4
  "$BIN" train vqvae --embodiment human --width 64 --nb-code 256 --data "$WORK/$data" \
    --init-from "$WORK/ckpt/$from" --decoder-only --heading-weight "$heading" --arm-weight 2.0 \
    --batch 32 --out "$WORK/ckpt/$name" "$@" \
    > "$WORK/logs/$name.json" 2> "$WORK/logs/$name.log"
}
decoder_fine_tune vq-human vq-human-decoder data 0.005 --steps 300 --lr 2e-4 --warmup 20 \
  --val-every 300 --checkpoint-every 300 --log-every 100 --seed 7
# Then 3,000 steps more with a term on the path the decoded root drifts from as well (the
# running sum of its ground-plane velocity error), and 1,500 more at a lower learning rate.
decoder_fine_tune vq-human-decoder vq-human-decoder2 data 0.005 --root-path-weight 0.005 \
  --steps "$VQ_HUMAN_DECODER2_STEPS" --lr 2e-4 --warmup 50 --val-every 1000 \
  --checkpoint-every 500 --log-every 250 --seed 7
decoder_fine_tune vq-human-decoder2 vq-human-decoder3 data 0.005 --root-path-weight 0.005 \
  --steps "$VQ_HUMAN_DECODER3_STEPS" --lr 1e-4 --warmup 50 --val-every 1500 \
  --checkpoint-every 500 --log-every 250 --seed 8
# Then twice 1,500 steps on the full-size data with the heading term ten, then thirty times as
# heavy: decoded turns around had turned 0.5 to 4.5 rad for the real motions' pi.
decoder_fine_tune vq-human-decoder3 vq-human-decoder4 data-full 0.05 --root-path-weight 0.005 \
  --steps "$VQ_HUMAN_DECODER4_STEPS" --lr 1e-4 --warmup 50 --val-every 1500 \
  --checkpoint-every 500 --log-every 250 --seed 10
decoder_fine_tune vq-human-decoder4 vq-human-decoder5 data-full 0.15 --root-path-weight 0.01 \
  --steps "$VQ_HUMAN_DECODER5_STEPS" --lr 1e-4 --warmup 50 --val-every 1500 \
  --checkpoint-every 500 --log-every 250 --seed 11
# And 1,500 more with a term on the knee, ankle and foot positions: kicks had come back smoothed.
decoder_fine_tune vq-human-decoder5 vq-human-decoder6 data-full 0.15 --root-path-weight 0.01 \
  --leg-weight 2.0 --steps "$VQ_HUMAN_DECODER6_STEPS" --lr 1e-4 --warmup 50 --val-every 1500 \
  --checkpoint-every 500 --log-every 250 --seed 13
# Then four legs of 3,000 steps more on the same terms, each from the last: each raised the
# validation split's text-to-human accuracy (chosen there; see the model card).
decoder_fine_tune vq-human-decoder6 vq-human-decoder7 data-full 0.15 --root-path-weight 0.01 \
  --leg-weight 2.0 --steps "$VQ_HUMAN_DECODER_LEG_STEPS" --lr 1e-4 --warmup 50 --val-every 1500 \
  --checkpoint-every 500 --log-every 250 --seed 14
for leg in 8:16 9:17 10:18; do
  decoder_fine_tune "vq-human-decoder$(( ${leg%%:*} - 1 ))" "vq-human-decoder${leg%%:*}" data-full \
    0.15 --root-path-weight 0.01 --leg-weight 2.0 --steps "$VQ_HUMAN_DECODER_LEG_STEPS" --lr 1e-4 \
    --warmup 50 --val-every 1500 --checkpoint-every 500 --log-every 250 --seed "${leg##*:}"
done
cp "$WORK/ckpt/vq-human-decoder10/vqvae.safetensors" "$OUT/vqvae_human.safetensors"
echo "trained in $(( $(date +%s) - start )) s; bundle: $OUT" >&2
