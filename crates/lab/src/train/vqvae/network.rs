//! The trainable twin of the inference VQ-VAE: unfolded convolutions, the encoder and decoder
//! under T2M-GPT's parameter names, the training objective, and the parameters' initialisation.

use std::collections::HashMap;
use std::ops::Range;

use anyhow::Context;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::train::{lock_vars, seeded_init, smooth_l1, snapshot, Init};
use motionglot_core::model::bundle::{MEAN_KEY, STD_KEY};
use motionglot_core::model::vqvae::VqVaeConfig;

/// The codebook's parameter name; the EMA updates it, the optimiser never does.
const CODEBOOK: &str = "quantizer.codebook";
/// Where the decoder's parameters live (what `decoder_only` trains).
const DECODER_PREFIX: &str = "decoder";
const COMMIT_BETA: f64 = 1.0;
const VEL_WEIGHT: f64 = 0.5;
/// HumanML3D: root-relative joint positions of the 21 non-root joints follow the 4 root values.
const RIC_START: usize = 4;
const RIC_LEN: usize = 21 * 3;
/// The root-relative positions of both shoulders, elbows and wrists (joints 16..=21; the
/// root has no `ric` entry, so joint j sits at `RIC_START + 3 * (j - 1)`).
const ARM_RIC: std::ops::Range<usize> = RIC_START + 3 * 15..RIC_START + RIC_LEN;
/// The root-relative positions of joints 4 to 11: both knees, ankles and feet, and the two
/// spine joints SMPL numbers between them (one contiguous range).
const LEG_RIC: std::ops::Range<usize> = RIC_START + 3 * 3..RIC_START + 3 * 11;

/// A 1-D convolution computed as unfold + matmul. candle 0.11's CPU conv1d backward feeds a
/// transposed (non-contiguous) gradient as the kernel of its weight-gradient convolution and
/// gets wrong weight gradients (huggingface/candle#3735, reported for conv2d), which made
/// training diverge; unfolding with `narrow` and one matmul keeps every op on well-tested
/// backward rules. Zero padding is applied here, as T2M-GPT's `nn.Conv1d(padding=p)` does.
struct UnfoldedConv {
    /// `[c_out, c_in * kernel]` view of the `[c_out, c_in, kernel]` weight.
    weight: Tensor,
    bias: Tensor,
    c_in: usize,
    kernel: usize,
    stride: usize,
    dilation: usize,
    pad: usize,
}

impl UnfoldedConv {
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
    conv1: UnfoldedConv,
    conv2: UnfoldedConv,
}

struct ResStack(Vec<ResBlock>);

impl ResStack {
    fn new(vb: VarBuilder, cfg: &VqVaeConfig) -> candle_core::Result<Self> {
        let vb = vb.pp("model");
        let w = cfg.width;
        let blocks = cfg
            .dilations()
            .into_iter()
            .enumerate()
            .map(|(i, d)| {
                Ok(ResBlock {
                    conv1: UnfoldedConv::same(vb.pp(i).pp("conv1"), w, w, d)?,
                    conv2: UnfoldedConv::new(vb.pp(i).pp("conv2"), w, w, 1, 1, 1, 0)?,
                })
            })
            .collect::<candle_core::Result<_>>()?;
        Ok(Self(blocks))
    }

    fn forward(&self, x: &Tensor, cfg: &VqVaeConfig) -> candle_core::Result<Tensor> {
        let act = |x: &Tensor| cfg.activation.apply(x);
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
    enc_in: UnfoldedConv,
    enc_down: Vec<(UnfoldedConv, ResStack)>,
    enc_out: UnfoldedConv,
    dec_in: UnfoldedConv,
    dec_up: Vec<(ResStack, UnfoldedConv)>,
    dec_hidden: UnfoldedConv,
    dec_out: UnfoldedConv,
    codebook: Var,
}

/// HumanML3D's root channels: the yaw velocity, whose running sum is the heading, and the
/// velocity in the ground plane, whose running sum is the path.
const YAW_VELOCITY: Range<usize> = 0..1;
const GROUND_VELOCITY: Range<usize> = 1..3;

/// Smooth L1 of the running sum along time of the error on `channels`, which are rates: the
/// sum is how far the quantity they are the rate of (the heading, the position) has drifted by
/// each frame, in the channels' normalised units; a per-frame error counts each slip once.
fn running_error(out: &Tensor, x: &Tensor, channels: Range<usize>) -> candle_core::Result<Tensor> {
    let of = |m: &Tensor| m.narrow(2, channels.start, channels.len());
    smooth_l1(&(of(out)? - of(x)?)?.cumsum(1)?)
}

/// Smooth L1 of the decoded against the real values of `channels` (joint positions).
fn position_error(out: &Tensor, x: &Tensor, channels: Range<usize>) -> candle_core::Result<Tensor> {
    let of = |m: &Tensor| m.narrow(2, channels.start, channels.len());
    smooth_l1(&(of(out)? - of(x)?)?)
}

/// Weights of the objective's terms beyond T2M-GPT's (0: off).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ExtraTerms {
    pub arm: f64,
    pub leg: f64,
    pub heading: f64,
    pub root_path: f64,
}

/// One training forward: the loss terms and what the EMA update needs.
pub(super) struct Forward {
    pub(super) total: Tensor,
    pub(super) recon: f32,
    pub(super) vel: f32,
    pub(super) commit: f32,
    pub(super) latents: Vec<f32>,
    pub(super) codes: Vec<u32>,
}

impl TrainableVqVae {
    /// Declares the parameters on `varmap` (T2M-GPT names).
    pub fn new(varmap: &VarMap, cfg: &VqVaeConfig) -> anyhow::Result<Self> {
        cfg.validate()?;
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let w = cfg.width;
        let enc = vb.pp("encoder.model");
        let dec = vb.pp(DECODER_PREFIX).pp("model");
        let k = 2 * cfg.stride_t;
        let p = cfg.stride_t / 2;
        let enc_down = (0..cfg.down_t)
            .map(|s| {
                let vb = enc.pp(2 + s);
                Ok((
                    UnfoldedConv::new(vb.pp(0), w, w, k, cfg.stride_t, 1, p)?,
                    ResStack::new(vb.pp(1), cfg)?,
                ))
            })
            .collect::<candle_core::Result<_>>()?;
        let dec_up = (0..cfg.down_t)
            .map(|s| {
                let vb = dec.pp(2 + s);
                Ok((
                    ResStack::new(vb.pp(0), cfg)?,
                    UnfoldedConv::same(vb.pp(2), w, w, 1)?,
                ))
            })
            .collect::<candle_core::Result<_>>()?;
        let model = Self {
            enc_in: UnfoldedConv::same(enc.pp(0), cfg.input_dim, w, 1)?,
            enc_down,
            enc_out: UnfoldedConv::same(enc.pp(2 + cfg.down_t), w, cfg.output_emb_width, 1)?,
            dec_in: UnfoldedConv::same(dec.pp(0), cfg.output_emb_width, w, 1)?,
            dec_up,
            dec_hidden: UnfoldedConv::same(dec.pp(2 + cfg.down_t), w, w, 1)?,
            dec_out: UnfoldedConv::same(dec.pp(4 + cfg.down_t), w, cfg.input_dim, 1)?,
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

    /// The codebook variable, which the EMA rewrites after every step.
    pub(super) fn codebook(&self) -> &Var {
        &self.codebook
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

    /// `terms` scales the extra terms on the arm and leg joints' positions, the drifting
    /// heading and the drifting root path (see [`super::VqTrainOptions`]); they apply to human
    /// features only.
    pub(super) fn forward(&self, x: &Tensor, terms: &ExtraTerms) -> candle_core::Result<Forward> {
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
        let mut total = ((&recon + (&vel * VEL_WEIGHT)?)? + (&commit * COMMIT_BETA)?)?;
        let human = self.cfg.input_dim >= RIC_START + RIC_LEN;
        for (weight, joints) in [(terms.arm, ARM_RIC), (terms.leg, LEG_RIC)] {
            if weight > 0.0 && human {
                total = (total + (position_error(&out, x, joints)? * weight)?)?;
            }
        }
        if terms.heading > 0.0 && human {
            total = (total + (running_error(&out, x, YAW_VELOCITY)? * terms.heading)?)?;
        }
        if terms.root_path > 0.0 && human {
            total = (total + (running_error(&out, x, GROUND_VELOCITY)? * terms.root_path)?)?;
        }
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
    pub(super) fn eval_recon(&self, x: &Tensor) -> candle_core::Result<(f32, Vec<u32>)> {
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

/// PyTorch's default convolution initialisation (uniform, 1/sqrt(fan_in)); a unit normal
/// codebook (replaced by encoder outputs on the first training batch).
pub(super) fn initial_value(name: &str, shape: &[usize]) -> Init {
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

/// Every parameter the optimiser updates (all but the EMA-updated codebook), in name order.
pub(super) fn optimised_vars(varmap: &VarMap, decoder_only: bool) -> anyhow::Result<Vec<Var>> {
    let vars = lock_vars(varmap)?;
    let mut names: Vec<&String> = vars
        .keys()
        .filter(|n| *n != CODEBOOK && (!decoder_only || n.starts_with(DECODER_PREFIX)))
        .collect();
    names.sort();
    Ok(names.into_iter().map(|n| vars[n].clone()).collect())
}

#[cfg(test)]
mod tests {
    use candle_core::Device;
    use rand::SeedableRng;

    use super::*;
    use crate::train::read_json;
    use crate::train::restore;
    use crate::train::vqvae::tests::{options, tiny_config, toy_set};
    use crate::train::vqvae::{
        load_checkpoint, train_vqvae, VqStart, VqState, STATE_FILE, WEIGHTS_FILE,
    };
    use motionglot_core::model::vqvae::VqVae;

    /// A constant slip of 0.5 per frame on a velocity channel adds up to 0.5 t by frame t;
    /// the other channels do not count.
    #[test]
    fn running_error_adds_up_a_constant_slip_on_its_channels_only() {
        let (b, t, c) = (1, 8, 4);
        let x = Tensor::zeros((b, t, c), DType::F32, &Device::Cpu).unwrap();
        let slip = |channel: usize| {
            let mut v = vec![0f32; b * t * c];
            for frame in 0..t {
                v[frame * c + channel] = 0.5;
            }
            Tensor::from_vec(v, (b, t, c), &Device::Cpu).unwrap()
        };
        let error = |out: &Tensor, channels| {
            running_error(out, &x, channels)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        let expected: f32 = (1..=t)
            .map(|frame| {
                let e = 0.5 * frame as f32;
                if e < 1.0 {
                    0.5 * e * e
                } else {
                    e - 0.5
                }
            })
            .sum::<f32>()
            / t as f32;
        assert!((error(&slip(1), 1..2) - expected).abs() < 1e-5);
        // Over two channels, one of them still: the mean halves.
        assert!((error(&slip(1), GROUND_VELOCITY) - expected / 2.0).abs() < 1e-5);
        assert_eq!(error(&slip(3), GROUND_VELOCITY), 0.0);
        assert_eq!(error(&slip(3), YAW_VELOCITY), 0.0);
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
            let conv = UnfoldedConv::new(vb, c_in, c_out, kernel, stride, dilation, pad).unwrap();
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
        let report =
            train_vqvae(&cfg, &train, &val, &options(40), dir.path(), VqStart::Fresh).unwrap();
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
}
