//! Stage 1: training a motion VQ-VAE (spec/vqvae.md).
//!
//! The trainable network mirrors [`motionglot_core::model::vqvae::VqVae`] layer for layer and names its
//! parameters the way a T2M-GPT state dict does (without `vqvae.`), so a checkpoint's
//! `vqvae.safetensors` loads with `VqVae::from_checkpoint` and goes into a bundle unchanged.
//! (The inference model keeps its encoder private and snaps latents without a straight-through
//! path, hence this training twin; a test checks that both compute the same reconstruction.)
//!
//! Objective, as T2M-GPT: smooth-L1 reconstruction + 0.5 x "velocity" loss + 1.0 x commitment
//! `|z_e - sg(z_q)|^2`, straight-through gradients to the encoder, EMA codebook (mu 0.99) with
//! codes whose EMA count falls below 1 reset to random encoder outputs of the batch, the
//! codebook initialised from encoder outputs on the first batch, random 64-frame windows.
//! The velocity term is T2M-GPT's for HumanML3D features (smooth L1 of the root-relative joint
//! positions, channels 4..67); for robot velocities it is the smooth L1 of the frame-to-frame
//! differences. `arm_weight`, `leg_weight`, `heading_weight` and `root_path_weight` add terms of
//! our own on the arm and leg joints' positions and on the heading and path the decoded root
//! drifts to.
//!
//! A checkpoint directory holds `vqvae.safetensors` (weights + `normalization.mean/std`),
//! `ema.safetensors` (EMA counts and sums) and `state.json` ([`VqState`]). The AdamW moments
//! are not saved (candle keeps them private): a resumed run restarts them, with a short
//! re-warm-up of the learning rate.
//!
//! Submodules: `network` (the trainable twin, its objective and initialisation), `ema` (the
//! codebook's EMA update), `stats` (feature statistics) and `checkpoint` (the checkpoint
//! directory: writing, resuming, loading).

mod checkpoint;
mod ema;
mod network;
mod stats;

use std::path::{Path, PathBuf};

use anyhow::Context;
use candle_core::{Device, Tensor};
use candle_nn::{Optimizer, ParamsAdamW, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{clip_gradients, learning_rate, seeded_init, Progress};
use checkpoint::save_checkpoint;
use ema::Ema;
use motionglot_core::model::vqvae::VqVaeConfig;
use network::{initial_value, optimised_vars, ExtraTerms};

pub use checkpoint::{
    load_checkpoint, LossPoint, VqCheckpoint, VqState, EMA_FILE, STATE_FILE, WEIGHTS_FILE,
};
pub use network::{initial_tensors, TrainableVqVae};
pub use stats::Stats;

/// Motions of one embodiment, raw (unnormalised) features, one `Vec` of `frames * dim` each.
#[derive(Debug, Clone)]
pub struct MotionSet {
    pub dim: usize,
    pub motions: Vec<Vec<f32>>,
}

impl MotionSet {
    pub fn frames(&self, i: usize) -> usize {
        self.motions[i].len() / self.dim
    }
}

/// Options of a stage-1 run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VqTrainOptions {
    pub steps: usize,
    pub batch: usize,
    pub window: usize,
    pub lr: f64,
    pub warmup: usize,
    pub weight_decay: f64,
    pub seed: u64,
    pub val_every: usize,
    pub checkpoint_every: usize,
    pub log_every: usize,
    /// Validation windows (one per validation motion, centred), at most this many.
    pub max_val_windows: usize,
    /// Weight of an extra smooth-L1 term on the shoulder, elbow and wrist positions of human
    /// features (0: T2M-GPT's objective). Those 18 of 263 channels carry every gesture but
    /// weigh little in the mean over all channels: without it the reconstructed arms stay
    /// near their average pose (a raised, waving hand comes back below the shoulder).
    #[serde(default)]
    pub arm_weight: f64,
    /// The same on the knee, ankle and foot positions (human only; 0: off): a kick is a
    /// brief, fast swing of one leg that the reconstruction smooths away (real kicks through
    /// the VQ-VAE were read as kicks 38 % of the time on the val split).
    #[serde(default)]
    pub leg_weight: f64,
    /// Weight of a smooth-L1 term on the running sum of the root's yaw-velocity error along the
    /// window, i.e. on the heading the decoded motion drifts to (human only; 0: off). Per-frame
    /// yaw errors that the reconstruction loss deems small add up: the decoded body faces ever
    /// further off, and every root-relative quantity downstream with it.
    #[serde(default)]
    pub heading_weight: f64,
    /// Weight of a smooth-L1 term on the running sum of the root's ground-plane velocity error
    /// along the window, i.e. on the path the decoded motion drifts from (human only; 0: off):
    /// the root position is the integral of that velocity, so small per-frame errors carry the
    /// whole body metres off over a clip.
    #[serde(default)]
    pub root_path_weight: f64,
    /// Train the decoder alone: the encoder and codebook stay as loaded, so every motion keeps
    /// its codes and a GPT trained on them stays valid (a fine-tune of how codes are decoded).
    #[serde(default)]
    pub decoder_only: bool,
    #[serde(skip)]
    pub quiet: bool,
}

impl Default for VqTrainOptions {
    fn default() -> Self {
        Self {
            steps: 2000,
            batch: 32,
            window: 64,
            lr: 5e-4,
            warmup: 100,
            weight_decay: 0.0,
            seed: 1234,
            val_every: 250,
            checkpoint_every: 250,
            log_every: 25,
            max_val_windows: 256,
            arm_weight: 0.0,
            leg_weight: 0.0,
            heading_weight: 0.0,
            root_path_weight: 0.0,
            decoder_only: false,
            quiet: false,
        }
    }
}

/// Summary of a finished run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VqReport {
    pub out: PathBuf,
    pub step: usize,
    pub train_loss: Option<f32>,
    pub val_recon: Option<f32>,
    pub live_codes: usize,
    pub elapsed_s: f64,
}

/// Where a run's weights come from.
#[derive(Debug, Clone, Copy)]
pub enum VqStart<'a> {
    /// Seeded initialisation.
    Fresh,
    /// The checkpoint in `out`, continued up to the run's steps (fresh when there is none).
    Resume,
    /// The weights and feature statistics of another checkpoint (its `vqvae.safetensors`),
    /// with a schedule of the run's own.
    From(&'a Path),
}

/// Trains a VQ-VAE on `train` from `start`, validating on `val`, writing checkpoints to `out`.
pub fn train_vqvae(
    cfg: &VqVaeConfig,
    train: &MotionSet,
    val: &MotionSet,
    opts: &VqTrainOptions,
    out: &Path,
    start: VqStart<'_>,
) -> anyhow::Result<VqReport> {
    cfg.validate()?;
    if train.dim != cfg.input_dim || val.dim != cfg.input_dim {
        anyhow::bail!(
            "the motions have {} values per frame, the VQ-VAE expects {}",
            train.dim,
            cfg.input_dim
        );
    }
    let fpt = cfg.frames_per_token();
    if opts.window < fpt || !opts.window.is_multiple_of(fpt) || opts.batch == 0 {
        anyhow::bail!("--window must be a positive multiple of {fpt} frames and --batch positive");
    }
    let windows: Vec<usize> = (0..train.motions.len())
        .filter(|&i| train.frames(i) >= opts.window)
        .collect();
    if windows.is_empty() {
        anyhow::bail!(
            "no training motion has at least {} frames (the window)",
            opts.window
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let varmap = VarMap::new();
    let model = TrainableVqVae::new(&varmap, cfg)?;
    let resuming = matches!(start, VqStart::Resume) && out.join(STATE_FILE).is_file();
    let (mut state, stats, mut ema) = if resuming {
        checkpoint::resume(out, cfg, &varmap)?
    } else if let VqStart::From(dir) = start {
        let stats = checkpoint::load_weights(dir, &varmap)?;
        (VqState::fresh(cfg, opts), stats, Ema::new(cfg))
    } else {
        seeded_init(
            &varmap,
            &mut ChaCha8Rng::seed_from_u64(opts.seed),
            initial_value,
        )?;
        (
            VqState::fresh(cfg, opts),
            Stats::compute(train)?,
            Ema::new(cfg),
        )
    };
    let resumed_at = state.step;
    state.options = opts.clone();
    // A resumed run draws a different, still seeded, stream of batches.
    let mut rng = ChaCha8Rng::seed_from_u64(
        opts.seed ^ (resumed_at as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 1,
    );
    let normalised: Vec<Vec<f32>> = train.motions.iter().map(|m| stats.normalize(m)).collect();
    let val_batches = validation_batches(val, &stats, opts)?;
    let trainable = optimised_vars(&varmap, opts.decoder_only)?;
    let mut opt = candle_nn::AdamW::new(
        trainable.clone(),
        ParamsAdamW {
            lr: opts.lr,
            weight_decay: opts.weight_decay,
            ..Default::default()
        },
    )?;
    let progress = Progress::new(opts.steps as u64, resumed_at as u64, opts.quiet);
    let elapsed_before = state.elapsed_s;
    let (mut acc, mut acc_n) = ([0f64; 4], 0usize);
    let d = cfg.input_dim;
    let terms = ExtraTerms {
        arm: opts.arm_weight,
        leg: opts.leg_weight,
        heading: opts.heading_weight,
        root_path: opts.root_path_weight,
    };
    let rewarm = if resumed_at > 0 {
        20.min(opts.warmup.max(1))
    } else {
        0
    };
    while state.step < opts.steps {
        let step = state.step;
        let mut lr = learning_rate(step, opts.steps, opts.warmup, opts.lr, 0.1);
        if step - resumed_at < rewarm {
            lr *= (step - resumed_at + 1) as f64 / rewarm as f64;
        }
        opt.set_learning_rate(lr);
        let mut batch = Vec::with_capacity(opts.batch * opts.window * d);
        for _ in 0..opts.batch {
            let i = windows[rng.random_range(0..windows.len())];
            let start = rng.random_range(0..=train.frames(i) - opts.window);
            batch.extend_from_slice(&normalised[i][start * d..(start + opts.window) * d]);
        }
        let xmax = batch.iter().fold(0f32, |m, v| m.max(v.abs()));
        let x = Tensor::from_vec(batch, (opts.batch, opts.window, d), &Device::Cpu)?;
        let f = model.forward(&x, &terms)?;
        let mut grads = f.total.backward()?;
        clip_gradients(&mut grads, &trainable, 1.0)?;
        opt.step(&grads)?;
        state.live_codes = if opts.decoder_only {
            f.codes
                .iter()
                .collect::<std::collections::HashSet<_>>()
                .len()
        } else {
            ema.update(model.codebook(), &f.latents, &f.codes, cfg, &mut rng)?
        };
        let zmax = f.latents.iter().fold(0f32, |m, v| m.max(v.abs()));
        let total = f.total.to_scalar::<f32>()?;
        if !total.is_finite() {
            anyhow::bail!("the loss became {total} at step {step} (lower --lr)");
        }
        for (a, v) in acc.iter_mut().zip([total, f.recon, f.vel, f.commit]) {
            *a += f64::from(v);
        }
        acc_n += 1;
        state.step += 1;
        let done = state.step;
        let elapsed = progress.elapsed_s();
        let rate = (done - resumed_at) as f64 * opts.batch as f64 / elapsed.max(1e-9);
        progress.step(format!("loss {total:.4} | {rate:.1} windows/s"));
        if done % opts.log_every.max(1) == 0 || done == opts.steps {
            let m: Vec<f64> = acc.iter().map(|a| a / acc_n.max(1) as f64).collect();
            state.train_loss = Some(m[0] as f32);
            progress.log(format!(
                "step {done}/{} loss {:.4} recon {:.4} vel {:.4} commit {:.4} live_codes {} lr {lr:.2e} |x|max {xmax:.1} |z|max {zmax:.2} {rate:.1} windows/s {:.0}s",
                opts.steps, m[0], m[1], m[2], m[3], state.live_codes, elapsed_before + elapsed
            ));
            acc = [0.0; 4];
            acc_n = 0;
        }
        let validate = done % opts.val_every.max(1) == 0 || done == opts.steps;
        if validate {
            let (val, used) = evaluate(&model, &val_batches)?;
            state.val_recon = val;
            progress.log(format!(
                "step {done} val_recon {} codes_used_on_val {used}",
                val.map_or("n/a".to_string(), |v| format!("{v:.4}"))
            ));
            state.history.push(LossPoint {
                step: done,
                train: state.train_loss,
                val,
            });
        }
        if done % opts.checkpoint_every.max(1) == 0 || done == opts.steps {
            state.elapsed_s = elapsed_before + progress.elapsed_s();
            save_checkpoint(out, &varmap, &stats, &ema, cfg, &state)?;
        }
    }
    progress.finish();
    if state.step == resumed_at && !out.join(WEIGHTS_FILE).is_file() {
        save_checkpoint(out, &varmap, &stats, &ema, cfg, &state)?;
    }
    Ok(VqReport {
        out: out.to_path_buf(),
        step: state.step,
        train_loss: state.train_loss,
        val_recon: state.val_recon,
        live_codes: state.live_codes,
        elapsed_s: state.elapsed_s,
    })
}

fn validation_batches(
    val: &MotionSet,
    stats: &Stats,
    opts: &VqTrainOptions,
) -> anyhow::Result<Vec<Tensor>> {
    let d = val.dim;
    let mut rows = Vec::new();
    for i in 0..val.motions.len() {
        let frames = val.frames(i);
        if frames < opts.window {
            continue;
        }
        let start = (frames - opts.window) / 2;
        rows.push(stats.normalize(&val.motions[i][start * d..(start + opts.window) * d]));
        if rows.len() >= opts.max_val_windows {
            break;
        }
    }
    rows.chunks(opts.batch.max(1))
        .map(|chunk| {
            let flat: Vec<f32> = chunk.iter().flatten().copied().collect();
            Ok(Tensor::from_vec(
                flat,
                (chunk.len(), opts.window, d),
                &Device::Cpu,
            )?)
        })
        .collect()
}

/// Mean evaluation reconstruction loss over the validation windows and the distinct codes used.
fn evaluate(model: &TrainableVqVae, batches: &[Tensor]) -> anyhow::Result<(Option<f32>, usize)> {
    if batches.is_empty() {
        return Ok((None, 0));
    }
    let (mut total, mut n) = (0f64, 0usize);
    let mut used = std::collections::HashSet::new();
    for b in batches {
        let (loss, codes) = model.eval_recon(b)?;
        let rows = b.dim(0)?;
        total += f64::from(loss) * rows as f64;
        n += rows;
        used.extend(codes);
    }
    Ok((Some((total / n as f64) as f32), used.len()))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use motionglot_core::model::bundle::MEAN_KEY;
    use motionglot_core::model::vqvae::Activation;

    pub(crate) fn tiny_config(input_dim: usize) -> VqVaeConfig {
        VqVaeConfig {
            input_dim,
            nb_code: 16,
            code_dim: 16,
            output_emb_width: 16,
            width: 16,
            depth: 2,
            down_t: 2,
            stride_t: 2,
            dilation_growth_rate: 3,
            activation: Activation::Relu,
        }
    }

    /// Smooth synthetic motions: sums of sines with random phases.
    pub(super) fn toy_set(n: usize, dim: usize, seed: u64) -> MotionSet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let motions = (0..n)
            .map(|_| {
                let frames = rng.random_range(40..80);
                let phase: Vec<f32> = (0..dim).map(|_| rng.random_range(0.0..6.0)).collect();
                (0..frames)
                    .flat_map(|t| {
                        let phase = phase.clone();
                        (0..dim).map(move |c| (t as f32 * 0.15 + phase[c]).sin() * (1.0 + c as f32))
                    })
                    .collect()
            })
            .collect();
        MotionSet { dim, motions }
    }

    pub(super) fn options(steps: usize) -> VqTrainOptions {
        VqTrainOptions {
            steps,
            batch: 8,
            window: 32,
            lr: 3e-3,
            warmup: 2,
            val_every: 10,
            checkpoint_every: 10,
            log_every: 10,
            quiet: true,
            ..Default::default()
        }
    }

    #[test]
    fn resume_continues_from_the_checkpoint() {
        let cfg = tiny_config(3);
        let train = toy_set(16, 3, 3);
        let val = toy_set(4, 3, 4);
        let dir = tempfile::tempdir().unwrap();
        let resume_to = |cfg: &VqVaeConfig, steps: usize| {
            train_vqvae(
                cfg,
                &train,
                &val,
                &options(steps),
                dir.path(),
                VqStart::Resume,
            )
        };
        train_vqvae(&cfg, &train, &val, &options(10), dir.path(), VqStart::Fresh).unwrap();
        let before = load_checkpoint(dir.path()).unwrap();
        let report = resume_to(&cfg, 20).unwrap();
        assert_eq!(report.step, 20);
        let after = load_checkpoint(dir.path()).unwrap();
        assert_eq!(after.state.history.len(), 2, "{:?}", after.state.history);
        assert_eq!(
            before.tensors[MEAN_KEY].to_vec1::<f32>().unwrap(),
            after.tensors[MEAN_KEY].to_vec1::<f32>().unwrap()
        );
        // A resume with nothing left to do keeps the checkpoint.
        assert_eq!(resume_to(&cfg, 20).unwrap().step, 20);
        // Another architecture is refused.
        let mut other = cfg.clone();
        other.width = 8;
        assert!(resume_to(&other, 30).is_err());
    }

    #[test]
    fn a_decoder_only_fine_tune_changes_the_decoder_alone() {
        // Human-width features, so that the heading term is part of the objective.
        let cfg = tiny_config(263);
        let (train, val) = (toy_set(12, 263, 5), toy_set(4, 263, 6));
        let (base, tuned) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        train_vqvae(
            &cfg,
            &train,
            &val,
            &options(10),
            base.path(),
            VqStart::Fresh,
        )
        .unwrap();
        let opts = VqTrainOptions {
            decoder_only: true,
            heading_weight: 0.5,
            root_path_weight: 0.5,
            arm_weight: 0.5,
            leg_weight: 0.5,
            ..options(10)
        };
        let report = train_vqvae(
            &cfg,
            &train,
            &val,
            &opts,
            tuned.path(),
            VqStart::From(base.path()),
        )
        .unwrap();
        assert_eq!(report.step, 10, "a fine-tune runs a schedule of its own");
        let (before, after) = (
            load_checkpoint(base.path()).unwrap().tensors,
            load_checkpoint(tuned.path()).unwrap().tensors,
        );
        let changed = |name: &str| {
            let values = |t: &std::collections::HashMap<String, Tensor>| {
                t[name].flatten_all().unwrap().to_vec1::<f32>().unwrap()
            };
            values(&before) != values(&after)
        };
        let mut decoder_changed = false;
        for name in before.keys() {
            if name.starts_with("decoder.") {
                decoder_changed |= changed(name);
            } else {
                assert!(!changed(name), "{name} changed");
            }
        }
        assert!(decoder_changed);
    }
}
