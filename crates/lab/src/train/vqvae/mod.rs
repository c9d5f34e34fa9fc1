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
//! differences.
//!
//! A checkpoint directory holds `vqvae.safetensors` (weights + `normalization.mean/std`),
//! `ema.safetensors` (EMA counts and sums) and `state.json` ([`VqState`]). The AdamW moments
//! are not saved (candle keeps them private): a resumed run restarts them, with a short
//! re-warm-up of the learning rate.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    clip_gradients, learning_rate, lock_vars, read_json, restore, save_tensors, seeded_init,
    smooth_l1, snapshot, write_json, Init, Progress,
};
use motionglot_core::model::bundle::{MEAN_KEY, STD_KEY};
use motionglot_core::model::vqvae::VqVaeConfig;

pub const WEIGHTS_FILE: &str = "vqvae.safetensors";
pub const EMA_FILE: &str = "ema.safetensors";
pub const STATE_FILE: &str = "state.json";
const CODEBOOK: &str = "quantizer.codebook";
const EMA_MU: f32 = 0.99;
const COMMIT_BETA: f64 = 1.0;
const VEL_WEIGHT: f64 = 0.5;
/// HumanML3D: root-relative joint positions of the 21 non-root joints follow the 4 root values.
const RIC_START: usize = 4;
const RIC_LEN: usize = 21 * 3;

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

/// Feature statistics, `x_norm = (x - mean) / std`.
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Stats {
    /// Per-channel mean and std over every frame of `set`. For 263-d HumanML3D features the
    /// std of the root channels 0..4 and of the foot contacts 259..263 is divided by 5, as in
    /// T2M-GPT's `meta/std.npy`. Constant channels get std 1.
    pub fn compute(set: &MotionSet) -> anyhow::Result<Self> {
        let d = set.dim;
        let mut sum = vec![0f64; d];
        let mut sq = vec![0f64; d];
        let mut n = 0usize;
        for motion in &set.motions {
            for frame in motion.chunks_exact(d) {
                for (c, &v) in frame.iter().enumerate() {
                    sum[c] += f64::from(v);
                    sq[c] += f64::from(v) * f64::from(v);
                }
                n += 1;
            }
        }
        if n == 0 {
            anyhow::bail!("no motion frames to compute feature statistics from");
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
        let mut std: Vec<f32> = sq
            .iter()
            .zip(&mean)
            .map(|(s, m)| {
                let var = (s / n as f64 - m * m).max(0.0);
                let sd = var.sqrt() as f32;
                if sd < 1e-5 {
                    1.0
                } else {
                    sd
                }
            })
            .collect();
        if d == 263 {
            for c in (0..4).chain(259..263) {
                std[c] /= 5.0;
            }
        }
        if mean.iter().any(|m| !m.is_finite()) || std.iter().any(|s| !s.is_finite()) {
            anyhow::bail!("the motion data contains NaN or infinite values");
        }
        Ok(Self {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        })
    }

    fn normalize(&self, motion: &[f32]) -> Vec<f32> {
        let d = self.mean.len();
        motion
            .iter()
            .enumerate()
            .map(|(i, v)| (v - self.mean[i % d]) / self.std[i % d])
            .collect()
    }
}

/// A 1-D convolution computed as unfold + matmul. candle 0.11's CPU conv1d backward feeds a
/// transposed (non-contiguous) gradient as the kernel of its weight-gradient convolution and
/// gets wrong weight gradients (huggingface/candle#3735, reported for conv2d), which made
/// training diverge; unfolding with `narrow` and one matmul keeps every op on well-tested
/// backward rules. Zero padding is applied here, as T2M-GPT's `nn.Conv1d(padding=p)` does.
struct PConv {
    /// `[c_out, c_in * kernel]` view of the `[c_out, c_in, kernel]` weight.
    weight: Tensor,
    bias: Tensor,
    c_in: usize,
    kernel: usize,
    stride: usize,
    dilation: usize,
    pad: usize,
}

impl PConv {
    fn new(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        dilation: usize,
        pad: usize,
    ) -> candle_core::Result<Self> {
        let weight = vb.get((c_out, c_in, kernel), "weight")?;
        let bias = vb.get(c_out, "bias")?;
        Ok(Self {
            weight: weight.reshape((c_out, c_in * kernel))?,
            bias,
            c_in,
            kernel,
            stride,
            dilation,
            pad,
        })
    }

    fn same(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        dilation: usize,
    ) -> candle_core::Result<Self> {
        Self::new(vb, c_in, c_out, 3, 1, dilation, dilation)
    }

    /// `[B, c_in, L]` -> `[B, c_out, L_out]`.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, c, l) = x.dims3()?;
        if c != self.c_in {
            candle_core::bail!("conv expects {} channels, got {c}", self.c_in);
        }
        let padded_len = l + 2 * self.pad;
        let span = self.dilation * (self.kernel - 1) + 1;
        if padded_len < span {
            candle_core::bail!("sequence of {l} frames is shorter than the kernel span");
        }
        let l_out = (padded_len - span) / self.stride + 1;
        // One spare zero on the right lets every strided tap be a `narrow` of length
        // `stride * l_out` followed by a reshape.
        let extra = (self.stride * l_out + span - 1).saturating_sub(padded_len + 1) + 1;
        let x = x.pad_with_zeros(2, self.pad, self.pad + extra)?;
        let taps = (0..self.kernel)
            .map(|k| {
                let tap = x.narrow(2, k * self.dilation, self.stride * l_out)?;
                if self.stride == 1 {
                    Ok(tap)
                } else {
                    tap.reshape((b, c, l_out, self.stride))?
                        .narrow(3, 0, 1)?
                        .squeeze(3)
                }
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        // [B, c_in, K, L_out] -> [B, L_out, c_in * K]
        let cols = Tensor::stack(&taps, 2)?
            .reshape((b, c * self.kernel, l_out))?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b * l_out, c * self.kernel))?;
        let c_out = self.bias.dim(0)?;
        cols.matmul(&self.weight.t()?)?
            .broadcast_add(&self.bias)?
            .reshape((b, l_out, c_out))?
            .transpose(1, 2)?
            .contiguous()
    }
}

struct ResBlock {
    conv1: PConv,
    conv2: PConv,
}

struct ResStack(Vec<ResBlock>);

impl ResStack {
    fn new(vb: VarBuilder, cfg: &VqVaeConfig) -> candle_core::Result<Self> {
        let vb = vb.pp("model");
        let w = cfg.width;
        let blocks = (0..cfg.depth)
            .rev()
            .map(|i| cfg.dilation_growth_rate.pow(i as u32))
            .enumerate()
            .map(|(i, d)| {
                Ok(ResBlock {
                    conv1: PConv::same(vb.pp(i).pp("conv1"), w, w, d)?,
                    conv2: PConv::new(vb.pp(i).pp("conv2"), w, w, 1, 1, 1, 0)?,
                })
            })
            .collect::<candle_core::Result<_>>()?;
        Ok(Self(blocks))
    }

    fn forward(&self, x: &Tensor, cfg: &VqVaeConfig) -> candle_core::Result<Tensor> {
        let act = |x: &Tensor| match cfg.activation {
            motionglot_core::model::vqvae::Activation::Relu => x.relu(),
            motionglot_core::model::vqvae::Activation::Silu => x.silu(),
            motionglot_core::model::vqvae::Activation::Gelu => x.gelu_erf(),
        };
        let mut h = x.clone();
        for b in &self.0 {
            let y = b.conv2.forward(&act(&b.conv1.forward(&act(&h)?)?)?)?;
            h = (h + y)?;
        }
        Ok(h)
    }
}

/// The trainable VQ-VAE (encoder, decoder; the codebook is a variable updated by EMA).
pub struct TrainableVqVae {
    cfg: VqVaeConfig,
    enc_in: PConv,
    enc_down: Vec<(PConv, ResStack)>,
    enc_out: PConv,
    dec_in: PConv,
    dec_up: Vec<(ResStack, PConv)>,
    dec_hidden: PConv,
    dec_out: PConv,
    codebook: Var,
}

/// One training forward: the loss terms and what the EMA update needs.
struct Forward {
    total: Tensor,
    recon: f32,
    vel: f32,
    commit: f32,
    latents: Vec<f32>,
    codes: Vec<u32>,
}

impl TrainableVqVae {
    /// Declares the parameters on `varmap` (T2M-GPT names).
    pub fn new(varmap: &VarMap, cfg: &VqVaeConfig) -> anyhow::Result<Self> {
        cfg.validate()?;
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let w = cfg.width;
        let enc = vb.pp("encoder.model");
        let dec = vb.pp("decoder.model");
        let k = 2 * cfg.stride_t;
        let p = cfg.stride_t / 2;
        let enc_down = (0..cfg.down_t)
            .map(|s| {
                let vb = enc.pp(2 + s);
                Ok((
                    PConv::new(vb.pp(0), w, w, k, cfg.stride_t, 1, p)?,
                    ResStack::new(vb.pp(1), cfg)?,
                ))
            })
            .collect::<candle_core::Result<_>>()?;
        let dec_up = (0..cfg.down_t)
            .map(|s| {
                let vb = dec.pp(2 + s);
                Ok((
                    ResStack::new(vb.pp(0), cfg)?,
                    PConv::same(vb.pp(2), w, w, 1)?,
                ))
            })
            .collect::<candle_core::Result<_>>()?;
        let model = Self {
            enc_in: PConv::same(enc.pp(0), cfg.input_dim, w, 1)?,
            enc_down,
            enc_out: PConv::same(enc.pp(2 + cfg.down_t), w, cfg.output_emb_width, 1)?,
            dec_in: PConv::same(dec.pp(0), cfg.output_emb_width, w, 1)?,
            dec_up,
            dec_hidden: PConv::same(dec.pp(2 + cfg.down_t), w, w, 1)?,
            dec_out: PConv::same(dec.pp(4 + cfg.down_t), w, cfg.input_dim, 1)?,
            codebook: {
                vb.get((cfg.nb_code, cfg.code_dim), CODEBOOK)?;
                lock_vars(varmap)?
                    .get(CODEBOOK)
                    .cloned()
                    .context("the codebook variable was not created")?
            },
            cfg: cfg.clone(),
        };
        Ok(model)
    }

    /// `[B, T, D]` -> latents `[B, T', C]`.
    fn encode(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = self
            .enc_in
            .forward(&x.transpose(1, 2)?.contiguous()?)?
            .relu()?;
        for (down, res) in &self.enc_down {
            h = res.forward(&down.forward(&h)?, &self.cfg)?;
        }
        self.enc_out.forward(&h)?.transpose(1, 2)?.contiguous()
    }

    /// Latents `[B, T', C]` -> features `[B, T, D]`.
    fn decode(&self, z: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = self
            .dec_in
            .forward(&z.transpose(1, 2)?.contiguous()?)?
            .relu()?;
        for (res, conv) in &self.dec_up {
            let r = res.forward(&h, &self.cfg)?;
            let (b, c, t) = r.dims3()?;
            let up = r
                .unsqueeze(3)?
                .broadcast_as((b, c, t, 2))?
                .reshape((b, c, 2 * t))?;
            h = conv.forward(&up)?;
        }
        let h = self.dec_hidden.forward(&h)?.relu()?;
        self.dec_out.forward(&h)?.transpose(1, 2)?.contiguous()
    }

    fn nearest(&self, flat: &Tensor) -> candle_core::Result<Tensor> {
        let cb = self.codebook.as_tensor().detach();
        let cross = (flat.matmul(&cb.t()?)? * 2.0)?;
        let code_sq = cb.sqr()?.sum_keepdim(1)?.t()?;
        flat.sqr()?
            .sum_keepdim(1)?
            .broadcast_sub(&cross)?
            .broadcast_add(&code_sq)?
            .argmin(1)
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Forward> {
        let z = self.encode(x)?;
        let (b, t, c) = z.dims3()?;
        let flat = z.reshape((b * t, c))?;
        let codes = self.nearest(&flat.detach())?;
        let zq = self.codebook.as_tensor().detach().index_select(&codes, 0)?;
        let commit = (&flat - &zq)?.sqr()?.mean_all()?;
        let st = (&flat + (&zq - &flat)?.detach())?.reshape((b, t, c))?;
        let out = self.decode(&st)?;
        let recon = smooth_l1(&(&out - x)?)?;
        let vel = self.velocity_loss(&out, x)?;
        let total = ((&recon + (&vel * VEL_WEIGHT)?)? + (&commit * COMMIT_BETA)?)?;
        Ok(Forward {
            total,
            recon: recon.to_scalar()?,
            vel: vel.to_scalar()?,
            commit: commit.to_scalar()?,
            latents: flat.detach().flatten_all()?.to_vec1()?,
            codes: codes.to_vec1()?,
        })
    }

    fn velocity_loss(&self, out: &Tensor, x: &Tensor) -> candle_core::Result<Tensor> {
        if self.cfg.input_dim >= RIC_START + RIC_LEN {
            let a = out.narrow(2, RIC_START, RIC_LEN)?;
            let b = x.narrow(2, RIC_START, RIC_LEN)?;
            smooth_l1(&(a - b)?)
        } else {
            let t = x.dim(1)?;
            let diff = |m: &Tensor| -> candle_core::Result<Tensor> {
                m.narrow(1, 1, t - 1)? - m.narrow(1, 0, t - 1)?
            };
            smooth_l1(&(diff(out)? - diff(x)?)?)
        }
    }

    /// Evaluation-mode reconstruction loss (smooth L1) and the codes used.
    fn eval_recon(&self, x: &Tensor) -> candle_core::Result<(f32, Vec<u32>)> {
        let z = self.encode(x)?;
        let (b, t, c) = z.dims3()?;
        let codes = self.nearest(&z.reshape((b * t, c))?)?;
        let zq = self
            .codebook
            .as_tensor()
            .index_select(&codes, 0)?
            .reshape((b, t, c))?;
        let out = self.decode(&zq)?;
        Ok((smooth_l1(&(out - x)?)?.to_scalar()?, codes.to_vec1()?))
    }
}

/// EMA state of the quantizer (T2M-GPT's `QuantizeEMAReset`).
struct Ema {
    sum: Vec<f32>,
    count: Vec<f32>,
    initialised: bool,
}

impl Ema {
    fn new(cfg: &VqVaeConfig) -> Self {
        Self {
            sum: vec![0.0; cfg.nb_code * cfg.code_dim],
            count: vec![0.0; cfg.nb_code],
            initialised: false,
        }
    }

    /// Updates the sums and counts with a batch and writes the new codebook; codes whose
    /// count is below 1 take random latents of the batch. Returns the number of live codes.
    fn update(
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

    fn tensors(&self, cfg: &VqVaeConfig) -> anyhow::Result<HashMap<String, Tensor>> {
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

    fn from_tensors(tensors: &HashMap<String, Tensor>, cfg: &VqVaeConfig) -> anyhow::Result<Self> {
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

/// PyTorch's default convolution initialisation (uniform, 1/sqrt(fan_in)); a unit normal
/// codebook (replaced by encoder outputs on the first training batch).
fn initial_value(name: &str, shape: &[usize]) -> Init {
    match shape {
        _ if name == CODEBOOK => Init::Normal(1.0),
        [_, fan_in @ ..] if name.ends_with("weight") => {
            Init::Uniform(1.0 / (fan_in.iter().product::<usize>() as f32).sqrt())
        }
        _ => Init::Uniform(0.05),
    }
}

/// Bundle-format tensors of an untrained VQ-VAE with identity normalisation (for tests and
/// for wiring checks before stage 1 has run).
pub fn initial_tensors(cfg: &VqVaeConfig, seed: u64) -> anyhow::Result<HashMap<String, Tensor>> {
    let varmap = VarMap::new();
    TrainableVqVae::new(&varmap, cfg)?;
    seeded_init(&varmap, &mut ChaCha8Rng::seed_from_u64(seed), initial_value)?;
    let mut tensors = snapshot(&varmap)?;
    let d = cfg.input_dim;
    tensors.insert(MEAN_KEY.into(), Tensor::zeros(d, DType::F32, &Device::Cpu)?);
    tensors.insert(STD_KEY.into(), Tensor::ones(d, DType::F32, &Device::Cpu)?);
    Ok(tensors)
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
            quiet: false,
        }
    }
}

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

/// Trains (or, with `resume` and a checkpoint in `out`, continues) a VQ-VAE on `train`,
/// validating on `val`, writing checkpoints to `out`.
pub fn train_vqvae(
    cfg: &VqVaeConfig,
    train: &MotionSet,
    val: &MotionSet,
    opts: &VqTrainOptions,
    out: &Path,
    resume: bool,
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
    let state_path = out.join(STATE_FILE);
    let (mut state, stats, mut ema) = if resume && state_path.is_file() {
        let state: VqState = read_json(&state_path)?;
        if &state.config != cfg {
            anyhow::bail!(
                "{}: the checkpoint's architecture differs from the requested one",
                state_path.display()
            );
        }
        let weights_path = out.join(WEIGHTS_FILE);
        let tensors = candle_core::safetensors::load(&weights_path, &Device::Cpu)
            .with_context(|| format!("reading {}", weights_path.display()))?;
        restore(&varmap, &tensors, &weights_path)?;
        let stat = |key: &str| -> anyhow::Result<Vec<f32>> {
            Ok(tensors
                .get(key)
                .with_context(|| format!("{}: {key} is missing", weights_path.display()))?
                .to_vec1::<f32>()?)
        };
        let stats = Stats {
            mean: stat(MEAN_KEY)?,
            std: stat(STD_KEY)?,
        };
        let ema_path = out.join(EMA_FILE);
        let ema_tensors = candle_core::safetensors::load(&ema_path, &Device::Cpu)
            .with_context(|| format!("reading {}", ema_path.display()))?;
        let ema = Ema::from_tensors(&ema_tensors, cfg)?;
        (state, stats, ema)
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        seeded_init(&varmap, &mut rng, initial_value)?;
        let state = VqState {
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
        };
        (state, Stats::compute(train)?, Ema::new(cfg))
    };
    let resumed_at = state.step;
    state.options = opts.clone();
    // A resumed run draws a different, still seeded, stream of batches.
    let mut rng = ChaCha8Rng::seed_from_u64(
        opts.seed ^ (resumed_at as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 1,
    );
    let normalised: Vec<Vec<f32>> = train.motions.iter().map(|m| stats.normalize(m)).collect();
    let val_batches = validation_batches(val, &stats, opts)?;
    let trainable: Vec<Var> = {
        let vars = lock_vars(&varmap)?;
        let mut names: Vec<&String> = vars.keys().filter(|n| *n != CODEBOOK).collect();
        names.sort();
        names.into_iter().map(|n| vars[n].clone()).collect()
    };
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
        let f = model.forward(&x)?;
        let mut grads = f.total.backward()?;
        clip_gradients(&mut grads, &trainable, 1.0)?;
        opt.step(&grads)?;
        state.live_codes = ema.update(&model.codebook, &f.latents, &f.codes, cfg, &mut rng)?;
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

fn save_checkpoint(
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

/// Reads a checkpoint directory written by [`train_vqvae`].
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use motionglot_core::model::vqvae::{Activation, VqVae};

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
    fn toy_set(n: usize, dim: usize, seed: u64) -> MotionSet {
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

    fn options(steps: usize) -> VqTrainOptions {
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

    /// Forward equals candle's conv1d; the weight gradient of `sum(out * r)` equals the
    /// hand-computed correlation of `r` with the padded input (the gradient candle's own conv1d
    /// backward gets wrong on CPU).
    #[test]
    fn unfolded_conv_has_exact_forward_and_weight_gradient() {
        let dev = Device::Cpu;
        for (kernel, stride, dilation, pad) in [(4, 2, 1, 1), (3, 1, 3, 3), (1, 1, 1, 0)] {
            let (b, c_in, c_out, l) = (2, 3, 4, 10);
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
            let conv = PConv::new(vb, c_in, c_out, kernel, stride, dilation, pad).unwrap();
            seeded_init(&varmap, &mut ChaCha8Rng::seed_from_u64(9), |_, _| {
                Init::Uniform(0.5)
            })
            .unwrap();
            let x = Tensor::randn(0f32, 1.0, (b, c_in, l), &dev).unwrap();
            let out = conv.forward(&x).unwrap();
            let w = varmap.data().lock().unwrap()["weight"].as_tensor().clone();
            let bias = varmap.data().lock().unwrap()["bias"].as_tensor().clone();
            let reference = x
                .conv1d(&w, pad, stride, dilation, 1)
                .unwrap()
                .broadcast_add(&bias.reshape((1, c_out, 1)).unwrap())
                .unwrap();
            let diff = (&out - &reference)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap();
            assert!(diff.to_scalar::<f32>().unwrap() < 1e-5);
            let l_out = out.dim(2).unwrap();
            let r = Tensor::randn(0f32, 1.0, (b, c_out, l_out), &dev).unwrap();
            let grads = (&out * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let got = grads
                .get(&w)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let xp = x
                .pad_with_zeros(2, pad, pad)
                .unwrap()
                .to_vec3::<f32>()
                .unwrap();
            let rv = r.to_vec3::<f32>().unwrap();
            for o in 0..c_out {
                for i in 0..c_in {
                    for k in 0..kernel {
                        let mut want = 0f32;
                        for bi in 0..b {
                            for t in 0..l_out {
                                want += rv[bi][o][t] * xp[bi][i][t * stride + k * dilation];
                            }
                        }
                        let g = got[(o * c_in + i) * kernel + k];
                        assert!(
                            (g - want).abs() < 1e-4,
                            "{kernel}/{stride}/{dilation}: {g} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn parameter_names_and_shapes_are_t2m_gpts() {
        let cfg = tiny_config(3);
        let varmap = VarMap::new();
        TrainableVqVae::new(&varmap, &cfg).unwrap();
        let vars = varmap.data().lock().unwrap();
        let mut ours: Vec<(String, Vec<usize>)> = vars
            .iter()
            .map(|(n, v)| (n.clone(), v.dims().to_vec()))
            .collect();
        ours.sort();
        let mut expected = cfg.tensor_shapes();
        expected.sort();
        assert_eq!(ours, expected);
    }

    #[test]
    fn training_lowers_the_loss_and_matches_the_inference_model() {
        let cfg = tiny_config(3);
        let train = toy_set(24, 3, 1);
        let val = toy_set(6, 3, 2);
        let dir = tempfile::tempdir().unwrap();
        let report = train_vqvae(&cfg, &train, &val, &options(40), dir.path(), false).unwrap();
        let state: VqState = read_json(&dir.path().join(STATE_FILE)).unwrap();
        let first = state.history.first().unwrap().val.unwrap();
        let last = report.val_recon.unwrap();
        assert!(last < first, "validation loss {first} -> {last}");
        assert_eq!(report.step, 40);

        // The checkpoint loads as the inference model, which reconstructs like the trainer.
        let ckpt = load_checkpoint(dir.path()).unwrap();
        let infer =
            VqVae::from_checkpoint(dir.path().join(WEIGHTS_FILE), &cfg, &Device::Cpu).unwrap();
        let varmap = VarMap::new();
        let twin = TrainableVqVae::new(&varmap, &cfg).unwrap();
        restore(&varmap, &ckpt.tensors, dir.path()).unwrap();
        let x = Tensor::randn(0f32, 1.0, (2, 32, 3), &Device::Cpu).unwrap();
        let ours = twin.decode(
            &twin
                .codebook
                .as_tensor()
                .index_select(
                    &twin
                        .nearest(&twin.encode(&x).unwrap().reshape((16, 16)).unwrap())
                        .unwrap(),
                    0,
                )
                .unwrap()
                .reshape((2, 8, 16))
                .unwrap(),
        );
        let theirs = infer.forward(&x).unwrap();
        let diff = (ours.unwrap() - theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-4, "trainer and inference model differ by {diff}");
    }

    #[test]
    fn resume_continues_from_the_checkpoint() {
        let cfg = tiny_config(3);
        let train = toy_set(16, 3, 3);
        let val = toy_set(4, 3, 4);
        let dir = tempfile::tempdir().unwrap();
        train_vqvae(&cfg, &train, &val, &options(10), dir.path(), false).unwrap();
        let before = load_checkpoint(dir.path()).unwrap();
        let report = train_vqvae(&cfg, &train, &val, &options(20), dir.path(), true).unwrap();
        assert_eq!(report.step, 20);
        let after = load_checkpoint(dir.path()).unwrap();
        assert_eq!(after.state.history.len(), 2, "{:?}", after.state.history);
        assert_eq!(
            before.tensors[MEAN_KEY].to_vec1::<f32>().unwrap(),
            after.tensors[MEAN_KEY].to_vec1::<f32>().unwrap()
        );
        // A resume with nothing left to do keeps the checkpoint.
        let again = train_vqvae(&cfg, &train, &val, &options(20), dir.path(), true).unwrap();
        assert_eq!(again.step, 20);
        // Another architecture is refused.
        let mut other = cfg.clone();
        other.width = 8;
        assert!(train_vqvae(&other, &train, &val, &options(30), dir.path(), true).is_err());
    }

    #[test]
    fn human_statistics_scale_root_and_contacts() {
        let set = MotionSet {
            dim: 263,
            motions: vec![(0..263 * 2)
                .map(|i| (i % 263) as f32 * (i / 263) as f32)
                .collect()],
        };
        let s = Stats::compute(&set).unwrap();
        assert!((s.std[1] - 0.5 / 5.0).abs() < 1e-5);
        assert!((s.std[10] - 5.0).abs() < 1e-4);
        assert!((s.std[260] - 260.0 / 2.0 / 5.0).abs() < 1e-3);
        assert_eq!(s.std[0], 1.0 / 5.0, "constant channel: std 1, then /5");
    }
}
