//! The checkpoint directory of a stage-1 run: weights with the normalisation, EMA state and
//! `state.json`, written during training and read to resume or to build a bundle.

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use super::ema::Ema;
use super::stats::Stats;
use super::VqTrainOptions;
use crate::train::{read_json, restore, save_tensors, snapshot, write_json};
use motionglot_core::model::bundle::{MEAN_KEY, STD_KEY};
use motionglot_core::model::vqvae::VqVaeConfig;

pub const WEIGHTS_FILE: &str = "vqvae.safetensors";
pub const EMA_FILE: &str = "ema.safetensors";
pub const STATE_FILE: &str = "state.json";

/// What a checkpoint records besides the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VqState {
    pub kind: String,
    pub step: usize,
    pub config: VqVaeConfig,
    pub options: VqTrainOptions,
    /// Mean training loss (total) over the last logging interval.
    pub train_loss: Option<f32>,
    pub val_recon: Option<f32>,
    pub live_codes: usize,
    /// (step, loss) pairs.
    pub history: Vec<LossPoint>,
    pub elapsed_s: f64,
    pub note: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LossPoint {
    pub step: usize,
    pub train: Option<f32>,
    pub val: Option<f32>,
}

pub(super) fn save_checkpoint(
    out: &Path,
    varmap: &VarMap,
    stats: &Stats,
    ema: &Ema,
    cfg: &VqVaeConfig,
    state: &VqState,
) -> anyhow::Result<()> {
    let mut tensors = snapshot(varmap)?;
    let dev = Device::Cpu;
    tensors.insert(MEAN_KEY.into(), Tensor::new(stats.mean.as_slice(), &dev)?);
    tensors.insert(STD_KEY.into(), Tensor::new(stats.std.as_slice(), &dev)?);
    save_tensors(&out.join(WEIGHTS_FILE), &tensors)?;
    save_tensors(&out.join(EMA_FILE), &ema.tensors(cfg)?)?;
    write_json(&out.join(STATE_FILE), state)
}

/// A finished (or intermediate) checkpoint: its architecture and bundle-ready tensors.
pub struct VqCheckpoint {
    pub config: VqVaeConfig,
    pub tensors: HashMap<String, Tensor>,
    pub state: VqState,
}

/// Reads a checkpoint directory written by [`train_vqvae`](super::train_vqvae).
pub fn load_checkpoint(dir: &Path) -> anyhow::Result<VqCheckpoint> {
    let state: VqState = read_json(&dir.join(STATE_FILE))?;
    let path = dir.join(WEIGHTS_FILE);
    let tensors = motionglot_core::model::bundle::read_finite_tensors(&path, &Device::Cpu)?;
    for key in [MEAN_KEY, STD_KEY] {
        if !tensors.contains_key(key) {
            anyhow::bail!("{}: tensor {key} is missing", path.display());
        }
    }
    Ok(VqCheckpoint {
        config: state.config.clone(),
        tensors,
        state,
    })
}

impl VqState {
    /// The state of a run that starts from scratch.
    pub(super) fn fresh(cfg: &VqVaeConfig, opts: &VqTrainOptions) -> Self {
        Self {
            kind: "vqvae".into(),
            step: 0,
            config: cfg.clone(),
            options: opts.clone(),
            train_loss: None,
            val_recon: None,
            live_codes: 0,
            history: Vec::new(),
            elapsed_s: 0.0,
            note: "AdamW moments are not checkpointed; a resumed run restarts them.".into(),
        }
    }
}

/// Reads the checkpoint in `out` back into `varmap` and returns the run's state, feature
/// statistics and EMA; refuses a checkpoint of another architecture than `cfg`.
pub(super) fn resume(
    out: &Path,
    cfg: &VqVaeConfig,
    varmap: &VarMap,
) -> anyhow::Result<(VqState, Stats, Ema)> {
    let state_path = out.join(STATE_FILE);
    let state: VqState = read_json(&state_path)?;
    if &state.config != cfg {
        anyhow::bail!(
            "{}: the checkpoint's architecture differs from the requested one",
            state_path.display()
        );
    }
    let stats = load_weights(out, varmap)?;
    let ema_path = out.join(EMA_FILE);
    let ema_tensors = candle_core::safetensors::load(&ema_path, &Device::Cpu)
        .with_context(|| format!("reading {}", ema_path.display()))?;
    let ema = Ema::from_tensors(&ema_tensors, cfg)?;
    Ok((state, stats, ema))
}

/// Sets the variables of `varmap` from the `vqvae.safetensors` in `dir` and returns the feature
/// statistics stored beside them.
pub(super) fn load_weights(dir: &Path, varmap: &VarMap) -> anyhow::Result<Stats> {
    let weights_path = dir.join(WEIGHTS_FILE);
    let tensors = candle_core::safetensors::load(&weights_path, &Device::Cpu)
        .with_context(|| format!("reading {}", weights_path.display()))?;
    restore(varmap, &tensors, &weights_path)?;
    let stat = |key: &str| -> anyhow::Result<Vec<f32>> {
        Ok(tensors
            .get(key)
            .with_context(|| format!("{}: {key} is missing", weights_path.display()))?
            .to_vec1::<f32>()?)
    };
    Ok(Stats {
        mean: stat(MEAN_KEY)?,
        std: stat(STD_KEY)?,
    })
}
