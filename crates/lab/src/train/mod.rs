//! Training: stage 1 (one motion VQ-VAE per embodiment, [`vqvae`]) and stage 2 (the GPT-2 over
//! text, motion, goal and control tokens, [`gpt`]), both on the synthetic dataset of
//! [`crate::data`], with checkpoints that can be resumed. The GPT trains on [`fast_gpt`], an
//! engine with a hand-written backward pass; the VQ-VAEs on candle's autograd. [`corpus`] turns a dataset into the
//! instruction-formatted token sequences of the six tasks and trains the compact text BPE.
//!
//! Everything runs on the CPU in f32. Random initialisation, batch sampling and dead-code
//! resets draw from one seeded ChaCha generator, so a run is reproducible up to the thread
//! scheduling of the math kernels.

pub mod corpus;
pub mod distractors;
pub mod fast_gpt;
pub mod gpt;
pub mod grow;
pub mod vqvae;

use std::io::IsTerminal;
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use indicatif::{ProgressBar, ProgressStyle};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{de::DeserializeOwned, Serialize};

/// How a parameter is initialised by [`seeded_init`].
#[derive(Debug, Clone, Copy)]
pub(crate) enum Init {
    Zero,
    One,
    Normal(f32),
    Uniform(f32),
}

/// Fills every variable of `varmap` from `rng`, in name order, so that the result depends on
/// the seed only (candle's own initialisers use an unseeded generator).
pub(crate) fn seeded_init(
    varmap: &VarMap,
    rng: &mut ChaCha8Rng,
    init: impl Fn(&str, &[usize]) -> Init,
) -> anyhow::Result<()> {
    let vars = lock_vars(varmap)?;
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    for name in names {
        let var = &vars[name];
        let shape = var.dims().to_vec();
        let values = init_values(init(name, &shape), shape.iter().product(), rng);
        var.set(&Tensor::from_vec(values, shape, var.device())?)?;
    }
    Ok(())
}

/// `n` values drawn from `rng` as `init` says.
pub(crate) fn init_values(init: Init, n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    match init {
        Init::Zero => vec![0.0; n],
        Init::One => vec![1.0; n],
        Init::Normal(std) => (0..n).map(|_| std * standard_normal(rng)).collect(),
        Init::Uniform(bound) => (0..n).map(|_| rng.random_range(-bound..=bound)).collect(),
    }
}

pub(crate) fn lock_vars(
    varmap: &VarMap,
) -> anyhow::Result<std::sync::MutexGuard<'_, std::collections::HashMap<String, Var>>> {
    varmap
        .data()
        .lock()
        .map_err(|_| anyhow::anyhow!("the parameter map lock is poisoned"))
}

/// Box-Muller (rand's normal distribution lives in another crate).
pub(crate) fn standard_normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Linear warm-up to `peak`, then cosine decay to `floor * peak` at `total` steps.
pub fn learning_rate(step: usize, total: usize, warmup: usize, peak: f64, floor: f64) -> f64 {
    if warmup > 0 && step < warmup {
        return peak * (step + 1) as f64 / warmup as f64;
    }
    let span = total.saturating_sub(warmup).max(1) as f64;
    let progress = ((step.saturating_sub(warmup)) as f64 / span).min(1.0);
    let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
    peak * (floor + (1.0 - floor) * cosine)
}

/// Scales the gradients of `vars` so that their global L2 norm is at most `max_norm`; returns
/// the norm before clipping.
pub(crate) fn clip_gradients(
    grads: &mut candle_core::backprop::GradStore,
    vars: &[Var],
    max_norm: f64,
) -> anyhow::Result<f64> {
    let mut total = 0f64;
    for var in vars {
        if let Some(g) = grads.get(var.as_tensor()) {
            total += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
    }
    let norm = total.sqrt();
    if !norm.is_finite() {
        anyhow::bail!("the gradient norm is not finite (training diverged; lower --lr)");
    }
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for var in vars {
            if let Some(g) = grads.remove(var.as_tensor()) {
                grads.insert(var.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(norm)
}

/// Progress reporting: an indicatif bar on a terminal, plain log lines on stderr otherwise
/// (a background run's log file), and the log lines above the bar on a terminal.
pub(crate) struct Progress {
    bar: ProgressBar,
    start: Instant,
    quiet: bool,
}

impl Progress {
    pub(crate) fn new(total: u64, position: u64, quiet: bool) -> Self {
        let bar = if quiet || !std::io::stderr().is_terminal() {
            ProgressBar::hidden()
        } else {
            let bar = ProgressBar::new(total);
            if let Ok(style) =
                ProgressStyle::with_template("[{elapsed_precise}] {wide_bar} {pos}/{len} {msg}")
            {
                bar.set_style(style);
            }
            bar
        };
        bar.set_position(position);
        Self {
            bar,
            start: Instant::now(),
            quiet,
        }
    }

    pub(crate) fn step(&self, message: String) {
        self.bar.set_message(message);
        self.bar.inc(1);
    }

    pub(crate) fn log(&self, line: String) {
        if !self.quiet {
            self.bar.suspend(|| eprintln!("{line}"));
        }
    }

    pub(crate) fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    pub(crate) fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Writes a JSON file through a temporary name, so that a killed run never leaves half a file.
pub(crate) fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

pub(crate) fn read_json<T: DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Saves tensors through a temporary name (see [`write_json`]).
pub(crate) fn save_tensors(
    path: &Path,
    tensors: &std::collections::HashMap<String, Tensor>,
) -> anyhow::Result<()> {
    let tmp = path.with_extension("safetensors.tmp");
    candle_core::safetensors::save(tensors, &tmp)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// A copy of every variable's current value (detached), by name.
pub(crate) fn snapshot(
    varmap: &VarMap,
) -> anyhow::Result<std::collections::HashMap<String, Tensor>> {
    let vars = lock_vars(varmap)?;
    vars.iter()
        .map(|(name, var)| Ok((name.clone(), var.as_tensor().detach().copy()?)))
        .collect()
}

/// Loads values for every variable of `varmap` from `tensors` (extra tensors are ignored).
pub(crate) fn restore(
    varmap: &VarMap,
    tensors: &std::collections::HashMap<String, Tensor>,
    what: &Path,
) -> anyhow::Result<()> {
    let vars = lock_vars(varmap)?;
    for (name, var) in vars.iter() {
        let value = tensors
            .get(name)
            .with_context(|| format!("{}: tensor {name} is missing", what.display()))?;
        if value.dims() != var.dims() {
            anyhow::bail!(
                "{}: tensor {name} has shape {:?}, the model expects {:?} (different architecture options?)",
                what.display(),
                value.dims(),
                var.dims()
            );
        }
        var.set(&value.to_device(&Device::Cpu)?)?;
    }
    Ok(())
}

/// Smooth L1 (Huber with beta 1) of a difference, averaged over all elements.
pub(crate) fn smooth_l1(diff: &Tensor) -> candle_core::Result<Tensor> {
    let a = diff.abs()?;
    let q = a.clamp(0f32, 1f32)?;
    ((q.sqr()? * 0.5)? + (a - q)?)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_warms_up_then_decays() {
        let lr = |s| learning_rate(s, 100, 10, 1.0, 0.1);
        assert!((lr(0) - 0.1).abs() < 1e-9);
        assert!((lr(9) - 1.0).abs() < 1e-9);
        assert!((lr(10) - 1.0).abs() < 1e-9);
        assert!(lr(55) < 1.0 && lr(55) > 0.1);
        assert!((lr(100) - 0.1).abs() < 1e-9);
        assert!((lr(1000) - 0.1).abs() < 1e-9);
    }

    #[test]
    fn smooth_l1_is_quadratic_then_linear() {
        let d = Tensor::new(&[0.5f32, -2.0], &Device::Cpu).unwrap();
        let v = smooth_l1(&d).unwrap().to_scalar::<f32>().unwrap();
        assert!((v - (0.125 + 1.5) / 2.0).abs() < 1e-6);
    }
}
