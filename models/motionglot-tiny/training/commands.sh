#!/usr/bin/env bash
# The commands that produced the shipped weights, in the order they ran (2026-12-16, on the
# project's 2-core x86-64 VM; paths relative to a work directory). scripts/train-default-model.sh
# runs the same stages; the only difference is the GPT's first leg below, which was started
# with a longer horizon and stopped at a checkpoint.
set -euo pipefail
motionglot dataset build --out data --size medium --seed 2024 --quiet > logs/dataset.json
motionglot dataset build --out data-small --size small --seed 2024 --quiet > logs/dataset-small.json

# Stage 1. The human VQ-VAE ran first alone, then beside the robot one (and a build).
motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data \
  --out ckpt/vq-human --steps 1600 --batch 32 --lr 5e-4 --warmup 40 --arm-weight 2.0 \
  --val-every 200 --checkpoint-every 100 --seed 1234 > logs/vq-human.json 2> logs/vq-human.log
motionglot train vqvae --embodiment robot --width 64 --nb-code 128 --data data-small \
  --out ckpt/vq-robot --steps 400 --batch 32 --lr 5e-4 --warmup 40 \
  --val-every 100 --checkpoint-every 50 --seed 1234 > logs/vq-robot.json 2> logs/vq-robot.log

# Stage 2, leg 0: started with an 18,000-step horizon, stopped after its step-750 checkpoint
# (the learning rate was still at its peak, 9.98e-4, on either horizon).
motionglot train gpt --data data --human-vqvae ckpt/vq-human --robot-vqvae ckpt/vq-robot \
  --out ckpt/gpt --steps 18000 --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 \
  --n-head 6 --n-positions 256 --text-vocab 1024 --goal-init fixed-grid --val-every 1000 \
  --val-per-task 32 --checkpoint-every 250 --seed 1234 --resume > logs/gpt.json 2> logs/gpt-steps-0-750.log
# Leg 1: resumed from step 750 (AdamW moments restored) with the 12,000-step horizon.
motionglot train gpt --data data --human-vqvae ckpt/vq-human --robot-vqvae ckpt/vq-robot \
  --out ckpt/gpt --steps 12000 --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 \
  --n-head 6 --n-positions 256 --text-vocab 1024 --goal-init fixed-grid --val-every 1000 \
  --val-per-task 32 --checkpoint-every 250 --seed 1234 --resume > logs/gpt.json 2> logs/gpt-steps-750-12000.log

motionglot train export --checkpoint ckpt/gpt --out models/motionglot-tiny
# Added after training (2026-12-20): synonyms.tsv, the thesaurus words that no training text
# uses, each read as one that does (`train export --data data` writes it in one go).
motionglot train synonyms --bundle models/motionglot-tiny --data data
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
