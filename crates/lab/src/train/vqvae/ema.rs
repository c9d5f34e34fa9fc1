//! The quantizer's EMA codebook (T2M-GPT's `QuantizeEMAReset`): running sums and counts, dead
//! codes reset to random encoder outputs, and their checkpoint tensors.

use std::collections::HashMap;

use anyhow::Context;
use candle_core::{Device, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::checkpoint::EMA_FILE;
use motionglot_core::model::vqvae::VqVaeConfig;

const EMA_MU: f32 = 0.99;

/// EMA state of the quantizer (T2M-GPT's `QuantizeEMAReset`).
pub(super) struct Ema {
    sum: Vec<f32>,
    count: Vec<f32>,
    initialised: bool,
}

impl Ema {
    pub(super) fn new(cfg: &VqVaeConfig) -> Self {
        Self {
            sum: vec![0.0; cfg.nb_code * cfg.code_dim],
            count: vec![0.0; cfg.nb_code],
            initialised: false,
        }
    }

    /// Updates the sums and counts with a batch and writes the new codebook; codes whose
    /// count is below 1 take random latents of the batch. Returns the number of live codes.
    pub(super) fn update(
        &mut self,
        codebook: &Var,
        latents: &[f32],
        codes: &[u32],
        cfg: &VqVaeConfig,
        rng: &mut ChaCha8Rng,
    ) -> anyhow::Result<usize> {
        let (k, c) = (cfg.nb_code, cfg.code_dim);
        let n = codes.len();
        if n == 0 {
            return Ok(0);
        }
        let random_row = |rng: &mut ChaCha8Rng| {
            let r = rng.random_range(0..n);
            latents[r * c..(r + 1) * c].to_vec()
        };
        let mut book = vec![0f32; k * c];
        if !self.initialised {
            for code in 0..k {
                let row = random_row(rng);
                book[code * c..(code + 1) * c].copy_from_slice(&row);
                self.sum[code * c..(code + 1) * c].copy_from_slice(&row);
                self.count[code] = 1.0;
            }
            self.initialised = true;
            codebook.set(&Tensor::from_vec(book, (k, c), &Device::Cpu)?)?;
            return Ok(k);
        }
        let mut batch_sum = vec![0f32; k * c];
        let mut batch_count = vec![0f32; k];
        for (i, &code) in codes.iter().enumerate() {
            let code = code as usize;
            batch_count[code] += 1.0;
            for j in 0..c {
                batch_sum[code * c + j] += latents[i * c + j];
            }
        }
        let mut live = 0;
        for code in 0..k {
            self.count[code] = EMA_MU * self.count[code] + (1.0 - EMA_MU) * batch_count[code];
            for j in 0..c {
                let s = &mut self.sum[code * c + j];
                *s = EMA_MU * *s + (1.0 - EMA_MU) * batch_sum[code * c + j];
            }
            let row = &mut book[code * c..(code + 1) * c];
            if self.count[code] >= 1.0 {
                live += 1;
                let count = self.count[code];
                for (r, s) in row.iter_mut().zip(&self.sum[code * c..(code + 1) * c]) {
                    *r = s / count;
                }
            } else {
                row.copy_from_slice(&random_row(rng));
            }
        }
        codebook.set(&Tensor::from_vec(book, (k, c), &Device::Cpu)?)?;
        Ok(live)
    }

    pub(super) fn tensors(&self, cfg: &VqVaeConfig) -> anyhow::Result<HashMap<String, Tensor>> {
        let dev = Device::Cpu;
        Ok(HashMap::from([
            (
                "ema.sum".to_string(),
                Tensor::from_vec(self.sum.clone(), (cfg.nb_code, cfg.code_dim), &dev)?,
            ),
            (
                "ema.count".to_string(),
                Tensor::from_vec(self.count.clone(), cfg.nb_code, &dev)?,
            ),
        ]))
    }

    pub(super) fn from_tensors(
        tensors: &HashMap<String, Tensor>,
        cfg: &VqVaeConfig,
    ) -> anyhow::Result<Self> {
        let get = |name: &str, len: usize| -> anyhow::Result<Vec<f32>> {
            let t = tensors
                .get(name)
                .with_context(|| format!("{EMA_FILE}: tensor {name} is missing"))?;
            let v = t.flatten_all()?.to_vec1::<f32>()?;
            if v.len() != len {
                anyhow::bail!(
                    "{EMA_FILE}: tensor {name} has {} values, expected {len}",
                    v.len()
                );
            }
            Ok(v)
        };
        Ok(Self {
            sum: get("ema.sum", cfg.nb_code * cfg.code_dim)?,
            count: get("ema.count", cfg.nb_code)?,
            initialised: true,
        })
    }
}
