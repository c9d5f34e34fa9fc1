#!/usr/bin/env bash
# The commands that produced the shipped weights, in the order they ran (2026-12-16 to -21, on the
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

motionglot train export --checkpoint ckpt/gpt --out models/motionglot-tiny   # v2

# Leg 2 (2026-12-20, v2.1): from the committed v2 bundle. The checkpoint directory is rebuilt
# from it (the AdamW moments were not committed, so they restart with a 20-step re-warm-up), and
# the horizon grows to 22,000 steps (learning rate 4.9e-4 at step 12,000, 1e-4 at the end).
mkdir -p leg2/gpt leg2/vq-human leg2/vq-robot
cp models/motionglot-tiny/{config.json,tokenizer.json,gpt2.safetensors,vqvae_human.safetensors,vqvae_robot.safetensors} leg2/gpt/
cp models/motionglot-tiny/training/gpt-state.json leg2/gpt/train_state.json   # v2's (step 12,000)
cp models/motionglot-tiny/vqvae_human.safetensors leg2/vq-human/vqvae.safetensors
cp models/motionglot-tiny/training/vq-human-state.json leg2/vq-human/state.json
cp models/motionglot-tiny/vqvae_robot.safetensors leg2/vq-robot/vqvae.safetensors
cp models/motionglot-tiny/training/vq-robot-state.json leg2/vq-robot/state.json
motionglot train gpt --data data --human-vqvae leg2/vq-human --robot-vqvae leg2/vq-robot \
  --out leg2/gpt --steps 22000 --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 \
  --n-head 6 --n-positions 256 --text-vocab 1024 --goal-init fixed-grid --val-every 1000 \
  --val-per-task 32 --checkpoint-every 250 --seed 1234 --resume > logs/gpt.json 2> logs/gpt-steps-12000-22000.log
# Also writes synonyms.tsv: the thesaurus words that no training text uses, each read as one
# that does (`train synonyms --bundle B --data data` does that alone).
motionglot train export --checkpoint leg2/gpt --out models/motionglot-tiny --data data
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --no-synonyms --out-json eval-test-no-synonyms.json --out-md eval-test-no-synonyms.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md
# Stage 1b (v2.2): the human VQ-VAE's decoder alone, fine-tuned from the shipped weights with a
# term on the heading the decoded motion drifts to; the encoder and codebook are unchanged, so
# every motion keeps its codes and the GPT above stays as trained.
mkdir -p ft/vq-human-base
cp models/motionglot-tiny/vqvae_human.safetensors ft/vq-human-base/vqvae.safetensors
motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data \
  --init-from ft/vq-human-base --decoder-only --heading-weight 0.005 --arm-weight 2.0 \
  --out ft/h0.005 --steps 300 --batch 32 --lr 2e-4 --warmup 20 --val-every 300 \
  --checkpoint-every 300 --log-every 100 --seed 7 > logs/vq-human-decoder.json 2> logs/vq-human-decoder.log
cp ft/h0.005/vqvae.safetensors models/motionglot-tiny/vqvae_human.safetensors
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --no-synonyms --out-json eval-test-no-synonyms.json --out-md eval-test-no-synonyms.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Leg 3 (2026-12-21, v2.3): resumed from leg 2's checkpoint (step 22,000, AdamW moments
# included) on the full-size dataset (same generator, seed and held-out rules; 511,589 training
# sequences), the robot tasks drawn more often: robot 3, caption-robot 1.5, caption-human 0.5,
# the others 1 (robot 37.5 % of the draws, caption-robot 18.75 %, goal / human / answer 12.5 %
# each, caption-human 6.25 %). Horizon 36,000 steps: learning rate 4.0e-4 at step 22,000, 1e-4 at
# the end. The human VQ-VAE given is v2.2's (its encoder and codebook are v2.1's, so the codes
# are the ones the GPT was trained on); the export's synonyms come from the full set's texts.
motionglot dataset build --out data-full --size full --seed 2024 --quiet > logs/dataset-full.json
mkdir -p leg3/vq-human
cp ft/h0.005/{vqvae.safetensors,state.json} leg3/vq-human/
cp -r leg2/gpt leg3/gpt        # leg 2's checkpoint: bundle, adamw.safetensors, train_state.json
motionglot train gpt --data data-full --human-vqvae leg3/vq-human --robot-vqvae leg2/vq-robot \
  --out leg3/gpt --steps 36000 --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 \
  --n-head 6 --n-positions 256 --text-vocab 1024 --goal-init fixed-grid --val-every 1000 \
  --val-per-task 32 --checkpoint-every 250 --seed 1234 \
  --task-weight robot=3 --task-weight caption-robot=1.5 --task-weight caption-human=0.5 \
  --resume > logs/gpt.json 2> logs/gpt-steps-22000-36000.log
motionglot train export --checkpoint leg3/gpt --out models/motionglot-tiny --data data-full
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --no-synonyms --out-json eval-test-no-synonyms.json --out-md eval-test-no-synonyms.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Leg 4 (2026-12-21, v2.4): leg 3's final checkpoint (step 36,000, moments included) trained on to
# 56,000 with the same data, draw weights and seed: learning rate 3.6e-4 at step 36,000, 1e-4 at
# the end. Stopped once at step 48,075 and resumed (the same command) from its step-48,000
# checkpoint.
mkdir -p leg4 && cp -r leg3/gpt leg4/gpt
motionglot train gpt --data data-full --human-vqvae leg3/vq-human --robot-vqvae leg2/vq-robot \
  --out leg4/gpt --steps 56000 --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 \
  --n-head 6 --n-positions 256 --text-vocab 1024 --goal-init fixed-grid --val-every 1000 \
  --val-per-task 32 --checkpoint-every 250 --seed 1234 \
  --task-weight robot=3 --task-weight caption-robot=1.5 --task-weight caption-human=0.5 \
  --resume > logs/gpt.json 2> logs/gpt-steps-36000-56000.log
motionglot train export --checkpoint leg4/gpt --out models/motionglot-tiny --data data-full
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --no-synonyms --out-json eval-test-no-synonyms.json --out-md eval-test-no-synonyms.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Leg 5 (2026-12-21, v2.5): leg 4's final checkpoint (step 56,000) trained on to 72,000 with the
# same data, draw weights and seed, a quarter of the text-to-robot and text-to-human prompts
# also given with one or two distractor nouns inserted (crates/lab/data/lexicon/distractors.tsv):
# learning rate 2.1e-4 at step 56,000, 1e-4 at the end.
mkdir -p leg5 && cp -r leg4/gpt leg5/gpt
motionglot train gpt --data data-full --human-vqvae leg3/vq-human --robot-vqvae leg2/vq-robot \
  --out leg5/gpt --steps 72000 --batch 16 --lr 1e-3 --warmup 200 --n-layer 4 --n-embd 192 \
  --n-head 6 --n-positions 256 --text-vocab 1024 --goal-init fixed-grid --val-every 1000 \
  --val-per-task 32 --checkpoint-every 250 --seed 1234 \
  --task-weight robot=3 --task-weight caption-robot=1.5 --task-weight caption-human=0.5 \
  --distractor-share 0.25 --resume > logs/gpt.json 2> logs/gpt-steps-56000-72000.log
motionglot train export --checkpoint leg5/gpt --out models/motionglot-tiny --data data-full
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --no-synonyms --out-json eval-test-no-synonyms.json --out-md eval-test-no-synonyms.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Leg 7 (2026-12-21, v2.6): v2.5's GPT (leg 5's final checkpoint, 4 layers) grown to 8 layers,
# each layer followed by a copy of itself with zero output projections, so that the grown model
# starts out computing exactly what v2.5 did (validation loss 0.7521 on this run's validation
# subset, the same as v2.5's); then 12,000 steps on leg 5's data, draw weights and distractor
# share, with a schedule of its own (peak learning rate 3e-4 after 300 steps of warm-up, cosine
# to 3e-5; the log's first lines, "step N/15000", are a start planned for 15,000 steps at 4e-4,
# stopped after step 300 and resumed from its step-250 checkpoint with these settings).
motionglot train grow --checkpoint leg5/gpt --out leg7/grown --n-layer 8
motionglot train gpt --data data-full --human-vqvae leg3/vq-human --robot-vqvae leg2/vq-robot \
  --out leg7/gpt --init-from leg7/grown --steps 12000 --batch 16 --lr 3e-4 --warmup 300 \
  --text-vocab 1024 --goal-init fixed-grid --val-every 1000 --val-per-task 32 \
  --checkpoint-every 250 --seed 7 \
  --task-weight robot=3 --task-weight caption-robot=1.5 --task-weight caption-human=0.5 \
  --distractor-share 0.25 > logs/gpt.json 2> logs/gpt-steps-leg7-0-12000.log
motionglot train export --checkpoint leg7/gpt --out models/motionglot-tiny --data data-full
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --no-synonyms --out-json eval-test-no-synonyms.json --out-md eval-test-no-synonyms.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Leg 8 (2026-12-21, v2.7): leg 7's weights trained 12,000 steps more with a schedule of their
# own (peak learning rate 2e-4 after 300 steps, cosine to 2e-5), seed 8, leg 7's data, draw
# weights and distractor share. The bundle's synonyms.tsv is written by the export from the
# thesaurus with the grammar's verbs and adverbs and the inflected forms (2,596 entries).
motionglot train gpt --data data-full --human-vqvae leg3/vq-human --robot-vqvae leg2/vq-robot \
  --out leg8/gpt --init-from leg7/gpt --steps 12000 --batch 16 --lr 2e-4 --warmup 300 \
  --text-vocab 1024 --goal-init fixed-grid --val-every 1000 --val-per-task 32 \
  --checkpoint-every 250 --seed 8 \
  --task-weight robot=3 --task-weight caption-robot=1.5 --task-weight caption-human=0.5 \
  --distractor-share 0.25 > logs/gpt.json 2> logs/gpt-steps-leg8-0-12000.log
motionglot train export --checkpoint leg8/gpt --out models/motionglot-tiny --data data-full
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --no-synonyms --out-json eval-test-no-synonyms.json --out-md eval-test-no-synonyms.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Stage 1c (2026-12-21, v2.8): the human VQ-VAE's decoder alone again, from the shipped v2.2
# decoder, 3,000 steps with a term on the path the decoded root drifts from added to the heading
# term; the encoder and codebook are unchanged, so the v2.7 GPT stays as trained. Chosen on the
# val split against 3,000 steps without the path term (model card).
mkdir -p ft2/vq-human-base
cp models/motionglot-tiny/vqvae_human.safetensors ft2/vq-human-base/vqvae.safetensors
motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data \
  --init-from ft2/vq-human-base --decoder-only --heading-weight 0.005 --root-path-weight 0.005 \
  --arm-weight 2.0 --out ft2/path0.005 --steps 3000 --batch 32 --lr 2e-4 --warmup 50 \
  --val-every 1000 --checkpoint-every 500 --log-every 250 --seed 7 \
  > logs/vq-human-decoder2.json 2> logs/vq-human-decoder2.log
cp ft2/path0.005/vqvae.safetensors models/motionglot-tiny/vqvae_human.safetensors
mv eval-test.json eval-test-v2.7.json && mv eval-test.md eval-test-v2.7.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Leg 9 (2026-12-21, v2.9): the v2.8 bundle's GPT (leg 8's weights) trained 7,000 steps more
# with a schedule of its own (peak learning rate 1.5e-4 after 200 steps, cosine to 1.5e-5), seed
# 9, leg 5's data (rebuilt with the same command), draw weights and distractor share. The
# VQ-VAE directories are the shipped ones (the human encoder and codebook are leg 3's).
motionglot dataset build --out data-full --size full --seed 2024 --quiet > logs/dataset-full.json
mkdir -p leg9/init leg9/vq-human leg9/vq-robot
cp models/motionglot-tiny/{config.json,tokenizer.json,gpt2.safetensors,synonyms.tsv,vqvae_human.safetensors,vqvae_robot.safetensors} leg9/init/
cp models/motionglot-tiny/vqvae_human.safetensors leg9/vq-human/vqvae.safetensors
cp models/motionglot-tiny/training/vq-human-decoder2-state.json leg9/vq-human/state.json
cp models/motionglot-tiny/vqvae_robot.safetensors leg9/vq-robot/vqvae.safetensors
cp models/motionglot-tiny/training/vq-robot-state.json leg9/vq-robot/state.json
motionglot train gpt --data data-full --human-vqvae leg9/vq-human --robot-vqvae leg9/vq-robot \
  --out leg9/gpt --init-from leg9/init --steps 7000 --batch 16 --lr 1.5e-4 --warmup 200 \
  --text-vocab 1024 --goal-init fixed-grid --val-every 1000 --val-per-task 32 \
  --checkpoint-every 250 --seed 9 \
  --task-weight robot=3 --task-weight caption-robot=1.5 --task-weight caption-human=0.5 \
  --distractor-share 0.25 > logs/gpt.json 2> logs/gpt-steps-leg9-0-7000.log
motionglot train export --checkpoint leg9/gpt --out leg9/bundle --data data-full
cp leg9/bundle/gpt2.safetensors models/motionglot-tiny/gpt2.safetensors
mv eval-test.json eval-test-v2.8.json && mv eval-test.md eval-test-v2.8.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md

# Stage 1d (2026-12-21, v2.10): the v2.8 decoder fine-tuned 1,500 steps more, alone, at a lower
# learning rate (1e-4 after 50 steps, cosine to 1e-5), the same terms, seed 8; the encoder and
# codebook are unchanged, so the v2.9 GPT stays as trained. Chosen on the val split (quick
# eval: the human rows do not depend on the goal and MMod settings).
mkdir -p ft3/vq-human-base
cp models/motionglot-tiny/vqvae_human.safetensors ft3/vq-human-base/vqvae.safetensors
cp models/motionglot-tiny/training/vq-human-decoder2-state.json ft3/vq-human-base/state.json
motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data \
  --init-from ft3/vq-human-base --decoder-only --heading-weight 0.005 --root-path-weight 0.005 \
  --arm-weight 2.0 --out ft3/lr1e-4 --steps 1500 --batch 32 --lr 1e-4 --warmup 50 \
  --val-every 1500 --checkpoint-every 500 --log-every 250 --seed 8 \
  > logs/vq-human-decoder3.json 2> logs/vq-human-decoder3.log
mkdir -p ft3/bundle
cp models/motionglot-tiny/{config.json,tokenizer.json,gpt2.safetensors,synonyms.tsv,vqvae_robot.safetensors} ft3/bundle/
cp ft3/lr1e-4/vqvae.safetensors ft3/bundle/vqvae_human.safetensors
motionglot eval --bundle models/motionglot-tiny --split val --goal-cells 2 --mmod-samples 0 --out-json eval-val-quick-v2.9.json --out-md eval-val-quick-v2.9.md
motionglot eval --bundle ft3/bundle --split val --goal-cells 2 --mmod-samples 0 --out-json eval-val-quick-v2.10.json --out-md eval-val-quick-v2.10.md
cp ft3/lr1e-4/vqvae.safetensors models/motionglot-tiny/vqvae_human.safetensors
mv eval-test.json eval-test-v2.9.json && mv eval-test.md eval-test-v2.9.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# 2026-12-21: the service answers chained clauses one by one (config.json "split_clauses": true;
# no training). Reports of the same weights read whole (--clauses whole), then as served.
mv eval-test.json eval-test-v2.10.json && mv eval-test.md eval-test-v2.10.md
cp eval-val.json eval-val-v2.9.json && cp eval-val.md eval-val-v2.9.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md
motionglot eval --bundle models/motionglot-tiny --split test --goal-cells 0 --mmod-samples 0 --best-of 4 \
  --out-json eval-test-best-of-4-clauses.json --out-md eval-test-best-of-4-clauses.md

# 2026-12-21: the evaluator's action classifier standardises the net root displacement with a
# spread of at least 0.25 m (no training; same weights). The reports of the service's reading,
# regenerated with the same commands (the 0.01 m reports are in the git history).
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md

# Human decoder v2.11 (2026-12-21): v2.10's decoder fine-tuned three times 1,500 steps more,
# alone, on the full-size data (data-full: `motionglot dataset build --out data-full --size full
# --seed 2024`), with the heading term 10x (0.05), then 30x (0.15, path term 0.01) as heavy as
# before, then with a term on the knee, ankle and foot positions (--leg-weight 2); each chosen on
# the val split's quick evaluation; the encoder and codebook unchanged (same codes, the v2.9 GPT
# stays as trained).
mkdir -p ft4/base
cp models/motionglot-tiny/vqvae_human.safetensors ft4/base/vqvae.safetensors
cp models/motionglot-tiny/training/vq-human-decoder3-state.json ft4/base/state.json
motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data-full \
  --init-from ft4/base --decoder-only --heading-weight 0.05 --root-path-weight 0.005 \
  --arm-weight 2.0 --out ft4/h0.05 --steps 1500 --batch 32 --lr 1e-4 --warmup 50 \
  --val-every 1500 --checkpoint-every 500 --log-every 250 --seed 10 \
  > logs/vq-human-decoder4.json 2> logs/vq-human-decoder4.log
motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data-full \
  --init-from ft4/h0.05 --decoder-only --heading-weight 0.15 --root-path-weight 0.01 \
  --arm-weight 2.0 --out ft4/h0.15 --steps 1500 --batch 32 --lr 1e-4 --warmup 50 \
  --val-every 1500 --checkpoint-every 500 --log-every 250 --seed 11 \
  > logs/vq-human-decoder5.json 2> logs/vq-human-decoder5.log
motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data-full \
  --init-from ft4/h0.15 --decoder-only --heading-weight 0.15 --root-path-weight 0.01 \
  --arm-weight 2.0 --leg-weight 2.0 --out ft4/leg2 --steps 1500 --batch 32 --lr 1e-4 --warmup 50 \
  --val-every 1500 --checkpoint-every 500 --log-every 250 --seed 13 \
  > logs/vq-human-decoder6.json 2> logs/vq-human-decoder6.log
for f in heading-0.05:h0.05 heading-0.15:h0.15 legs-2:leg2; do
  mkdir -p ft4/bundle-${f%%:*}
  cp models/motionglot-tiny/{config.json,tokenizer.json,gpt2.safetensors,synonyms.tsv,vqvae_robot.safetensors} ft4/bundle-${f%%:*}/
  cp ft4/${f##*:}/vqvae.safetensors ft4/bundle-${f%%:*}/vqvae_human.safetensors
done
motionglot eval --bundle models/motionglot-tiny --split val --goal-cells 0 --mmod-samples 0 --out-json eval-val-quick-v2.10-floor.json --out-md eval-val-quick-v2.10-floor.md
motionglot eval --bundle ft4/bundle-heading-0.05 --split val --goal-cells 0 --mmod-samples 0 --out-json eval-val-quick-heading-0.05.json --out-md eval-val-quick-heading-0.05.md
motionglot eval --bundle ft4/bundle-heading-0.15 --split val --goal-cells 0 --mmod-samples 0 --out-json eval-val-quick-heading-0.15.json --out-md eval-val-quick-heading-0.15.md
motionglot eval --bundle ft4/bundle-legs-2 --split val --goal-cells 0 --mmod-samples 0 --out-json eval-val-quick-v2.11.json --out-md eval-val-quick-v2.11.md
cp ft4/leg2/vqvae.safetensors models/motionglot-tiny/vqvae_human.safetensors
mv eval-test.json eval-test-v2.10-clauses.json && mv eval-test.md eval-test-v2.10-clauses.md
mv eval-val.json eval-val-v2.10.json && mv eval-val.md eval-val-v2.10.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md
# The same evaluation with another sampling seed, f32 against q8_0 (quick: no goals, no MMod).
motionglot eval --bundle models/motionglot-tiny --split test --seed 1 --goal-cells 0 --mmod-samples 0 --out-json eval-test-seed-1-quick.json --out-md eval-test-seed-1-quick.md
motionglot eval --bundle models/motionglot-tiny --split test --seed 1 --dtype q8_0 --goal-cells 0 --mmod-samples 0 --out-json eval-test-q8_0-seed-1-quick.json --out-md eval-test-q8_0-seed-1-quick.md

# 2026-12-22: the synonyms read "to the rear" as "back" (a direction as the place a phrase goes
# to; the weights unchanged). The thesaurus is derived again (crates/lab/data/lexicon/README.md:
# wordnet-base, vaderSentiment 3.3.2), the bundle's synonyms.tsv rewritten from the full set's
# texts, the test split evaluated again (eval-test-v2.11.* is the run before).
python3 scripts/lexicon/derive.py /usr/share/wordnet \
  /tmp/vader/lib/python3*/site-packages/vaderSentiment/vader_lexicon.txt \
  crates/lab/data/lexicon/grammar-words.txt crates/lab/data/lexicon
cargo build --release
motionglot train synonyms --bundle models/motionglot-tiny --data data-full
mv eval-test.json eval-test-v2.11.json && mv eval-test.md eval-test-v2.11.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md

# 2026-12-22: the bundle's known_words.txt (words outside it without a synonym are left out of
# prompts), written with synonyms.tsv by the same command; the test split evaluated again
# (eval-test-v2.11-synonyms-2598.* is the run before), and the val split.
motionglot train synonyms --bundle models/motionglot-tiny --data data-full
mv eval-test.json eval-test-v2.11-synonyms-2598.json && mv eval-test.md eval-test-v2.11-synonyms-2598.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md
# 2026-12-22: " and after " splits a chain too (the synonyms' reading of " and afterwards "); the
# test split evaluated again (eval-test-v2.11-known-words.* is the run before).
mv eval-test.json eval-test-v2.11-known-words.json && mv eval-test.md eval-test-v2.11-known-words.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split test --seed 1 --goal-cells 0 --mmod-samples 0 --out-json eval-test-seed-1-quick.json --out-md eval-test-seed-1-quick.md
motionglot eval --bundle models/motionglot-tiny --split test --seed 1 --dtype q8_0 --goal-cells 0 --mmod-samples 0 --out-json eval-test-q8_0-seed-1-quick.json --out-md eval-test-q8_0-seed-1-quick.md

# 2026-12-22: a light verb with the noun of an act reads as its verb ("takes a leap" -> "leaps";
# scripts/lexicon/derive.py, acts_with_light_verbs) and a phrase of the thesaurus reads through
# its own candidates only; the thesaurus derived again, synonyms.tsv rewritten (3,021 entries),
# the test split evaluated again (eval-test-v2.11-and-after.* is the run before), and the val
# split.
python3 scripts/lexicon/derive.py /usr/share/wordnet \
  /tmp/vader/lib/python3*/site-packages/vaderSentiment/vader_lexicon.txt \
  crates/lab/data/lexicon/grammar-words.txt crates/lab/data/lexicon
cargo build --release
motionglot train synonyms --bundle models/motionglot-tiny --data data-full
mv eval-test.json eval-test-v2.11-and-after.json && mv eval-test.md eval-test-v2.11-and-after.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md
motionglot eval --bundle models/motionglot-tiny --split test --seed 1 --goal-cells 0 --mmod-samples 0 --out-json eval-test-seed-1-quick.json --out-md eval-test-seed-1-quick.md
motionglot eval --bundle models/motionglot-tiny --split test --seed 1 --dtype q8_0 --goal-cells 0 --mmod-samples 0 --out-json eval-test-q8_0-seed-1-quick.json --out-md eval-test-q8_0-seed-1-quick.md

# 2026-12-22: the human VQ-VAE decoder v2.12: four legs of 3,000 steps more on v2.11's terms,
# each from the one before (ft5/base holds the bundle's v2.11 vqvae_human.safetensors as
# vqvae.safetensors), each evaluated on the val split (quick) and kept because text-to-human
# rose there; then the test split (eval-test-v2.11-light-verbs.* is the run before) and val.
mkdir -p ft5/base && cp models/motionglot-tiny/vqvae_human.safetensors ft5/base/vqvae.safetensors
from=ft5/base
for leg in 7:14:same3000 8:16:more3000 9:17:third3000 10:18:fourth3000; do
  IFS=: read -r n seed name <<< "$leg"
  motionglot train vqvae --embodiment human --width 64 --nb-code 256 --data data-full \
    --init-from "$from" --decoder-only --heading-weight 0.15 --root-path-weight 0.01 \
    --arm-weight 2.0 --leg-weight 2.0 --out "ft5/$name" --steps 3000 --batch 32 --lr 1e-4 \
    --warmup 50 --val-every 1500 --checkpoint-every 500 --log-every 250 --seed "$seed" \
    > "ft5/$name.json" 2> "vq-human-decoder$n.log"
  cp "ft5/$name/state.json" "vq-human-decoder$n-state.json"
  mkdir -p "ft5/bundle-decoder$n"
  cp models/motionglot-tiny/{config.json,tokenizer.json,gpt2.safetensors,synonyms.tsv,known_words.txt,vqvae_robot.safetensors} "ft5/bundle-decoder$n/"
  cp "ft5/$name/vqvae.safetensors" "ft5/bundle-decoder$n/vqvae_human.safetensors"
  motionglot eval --bundle "ft5/bundle-decoder$n" --split val --goal-cells 0 --mmod-samples 0 \
    --out-json "eval-val-quick-decoder$n.json" --out-md "eval-val-quick-decoder$n.md"
  from="ft5/$name"
done
motionglot eval --bundle models/motionglot-tiny --split val --goal-cells 0 --mmod-samples 0 --out-json eval-val-quick-decoder6.json --out-md eval-val-quick-decoder6.md   # before the copy below
# Tried beside the first leg, not kept: --root-path-weight 0.05 (seed 15, "path05").
cp ft5/fourth3000/vqvae.safetensors models/motionglot-tiny/vqvae_human.safetensors
mv eval-test.json eval-test-v2.11-light-verbs.json && mv eval-test.md eval-test-v2.11-light-verbs.md
motionglot eval --bundle models/motionglot-tiny --split test --out-json eval-test.json --out-md eval-test.md
motionglot eval --bundle models/motionglot-tiny --split test --dtype q8_0 --out-json eval-test-q8_0.json --out-md eval-test-q8_0.md
motionglot eval --bundle models/motionglot-tiny --split val --out-json eval-val.json --out-md eval-val.md
# Tried after the four legs, not kept: a fifth from ft5/fourth3000 (seed 19): val text-to-human,
# round trip and Q&A unchanged (93.5 / 91.8 / 98.0 %).
