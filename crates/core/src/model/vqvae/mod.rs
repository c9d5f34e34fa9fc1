//! The motion VQ-VAE of T2M-GPT (`HumanVQVAE`), generic over its size so that the human
//! (263-dim, 512 codes) and robot (3-dim, 128 codes) tokenizers share one implementation.
//!
//! Tensor layout at the API: motion is `[batch, frames, input_dim]` (normalised features),
//! codes are `[batch, tokens]` integers. Internally the convolutions run over
//! `[batch, channels, time]`, as in the original.
//!
//! Weight names are those of a T2M-GPT state dict without the `vqvae.` prefix, so official
//! checkpoints load unchanged. The residual stacks use *reversed* dilations (largest first) in
//! the encoder and the decoder alike; the checkpoint does not record them.
//!
//! Submodules: `config` (the architecture and the tensors it implies), `layers` (encoder and
//! decoder), `checkpoint` (reading and checking T2M-GPT state dicts), `normalizer` (feature
//! statistics), `reach` (the decoder's exact receptive field) and `streaming` (incremental
//! decoding built on it).

mod checkpoint;
mod config;
mod error;
mod layers;
mod normalizer;
mod reach;
mod streaming;

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{Init, VarBuilder};

use config::CODEBOOK;
use layers::{Decoder, Encoder};

pub use config::{Activation, TensorSpec, VqVaeConfig};
pub use error::VqVaeError;
pub use normalizer::Normalizer;
pub use reach::DecoderReach;
pub use streaming::{decode_windows, DecodeWindow, StreamingDecoder};

/// Result of every fallible operation of this module.
pub type Result<T, E = VqVaeError> = std::result::Result<T, E>;

/// `0 * x` is zero for finite values and NaN otherwise, so one sum detects NaN and inf
/// without the risk of a finite sum overflowing.
fn ensure_finite(x: &Tensor, what: &'static str) -> Result<()> {
    let probe = x
        .affine(0.0, 0.0)?
        .sum_all()?
        .to_dtype(DType::F64)?
        .to_scalar::<f64>()?;
    if probe.is_finite() {
        Ok(())
    } else {
        Err(VqVaeError::NonFinite(what))
    }
}

/// The T2M-GPT VQ-VAE in evaluation mode. Immutable once loaded, so one instance can be
/// shared between requests behind an `Arc`.
#[derive(Debug)]
pub struct VqVae {
    cfg: VqVaeConfig,
    encoder: Encoder,
    decoder: Decoder,
    codebook: Tensor,
    reach: DecoderReach,
}

impl VqVae {
    /// Builds the model from `vb`, rooted where the checkpoint keys start after `vqvae.`
    /// (`encoder.model.0.weight`, ..., `quantizer.codebook`; use `vb.pp("vqvae")` over a
    /// prefixed file). Over a `VarMap` this creates a randomly initialised, trainable model.
    pub fn load(vb: VarBuilder, cfg: &VqVaeConfig) -> Result<Self> {
        cfg.validate()?;
        // A unit-scale normal codebook sits where fresh encoder outputs land, so that every
        // code has a chance to be picked before any dead-code reset kicks in.
        let codebook = vb
            .get_with_hints(
                (cfg.nb_code, cfg.code_dim),
                CODEBOOK,
                Init::Randn {
                    mean: 0.,
                    stdev: 1.,
                },
            )
            .map_err(|source| VqVaeError::Weight {
                name: CODEBOOK.to_string(),
                source,
            })?;
        Ok(Self {
            cfg: cfg.clone(),
            encoder: Encoder::load(&vb, cfg)?,
            decoder: Decoder::load(&vb, cfg)?,
            codebook,
            reach: DecoderReach::new(cfg)?,
        })
    }

    /// Loads a T2M-GPT checkpoint: a `.pth` pickle holding `{'net': state_dict}` (a bare state
    /// dict is accepted too) or a `.safetensors` file, with or without the `vqvae.` prefix.
    /// Every tensor is checked against `cfg` before the model is built.
    pub fn from_checkpoint(
        path: impl AsRef<Path>,
        cfg: &VqVaeConfig,
        device: &Device,
    ) -> Result<Self> {
        cfg.validate()?;
        let path = path.as_ref();
        let tensors = checkpoint::read_checked(path, cfg)?;
        Self::load(VarBuilder::from_tensors(tensors, DType::F32, device), cfg)
    }

    pub fn config(&self) -> &VqVaeConfig {
        &self.cfg
    }

    pub fn device(&self) -> &Device {
        self.codebook.device()
    }

    pub fn frames_per_token(&self) -> usize {
        self.cfg.frames_per_token()
    }

    /// The decoder's exact receptive field, for streaming.
    pub fn reach(&self) -> &DecoderReach {
        &self.reach
    }

    /// Tokenises normalised motion `[B, T, input_dim]` into codes `[B, T / frames_per_token]`
    /// (u32). As in T2M-GPT, a `T` that is not a multiple of frames-per-token is floored.
    pub fn encode(&self, x: &Tensor) -> Result<Tensor> {
        self.nearest_codes(&self.encode_latent(x)?)
    }

    /// Decodes codes `[B, N]` (u8, u32 or i64) into normalised motion
    /// `[B, N * frames_per_token, input_dim]`: T2M-GPT's `forward_decoder`, batched.
    pub fn decode(&self, codes: &Tensor) -> Result<Tensor> {
        self.check_code_tensor(codes)?;
        self.decode_unchecked(&codes.to_device(self.device())?)
    }

    /// Decodes one code sequence into `[N * frames_per_token, input_dim]`.
    pub fn decode_codes(&self, codes: &[u32]) -> Result<Tensor> {
        self.check_codes(codes)?;
        if codes.is_empty() {
            return Err(VqVaeError::TooShort {
                what: "code sequence",
                got: 0,
                min: 1,
            });
        }
        let codes = Tensor::from_slice(codes, (1, codes.len()), self.device())?;
        Ok(self.decode_unchecked(&codes)?.squeeze(0)?)
    }

    /// Evaluation-mode reconstruction: encode, snap to the nearest codes, decode.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let codes = self.nearest_codes(&self.encode_latent(x)?)?;
        self.decode_unchecked(&codes)
    }

    /// `[B, T, input_dim]` -> encoder latents `[B, T', code_dim]`.
    fn encode_latent(&self, x: &Tensor) -> Result<Tensor> {
        self.check_motion(x)?;
        let x = x
            .to_device(self.device())?
            .to_dtype(self.codebook.dtype())?
            .transpose(1, 2)?
            .contiguous()?;
        Ok(self.encoder.forward(&x)?.transpose(1, 2)?.contiguous()?)
    }

    /// Index of the nearest codebook row for every latent vector, `[B, T', C]` -> `[B, T']`.
    fn nearest_codes(&self, latent: &Tensor) -> Result<Tensor> {
        let (b, t, c) = latent.dims3()?;
        let flat = latent.reshape((b * t, c))?;
        // Same expansion as T2M-GPT (|x|^2 - 2 x.c + |c|^2), so near-ties round the same way.
        let cross = (flat.matmul(&self.codebook.t()?)? * 2.0)?;
        let code_sq = self.codebook.sqr()?.sum_keepdim(1)?.t()?;
        let dist = flat
            .sqr()?
            .sum_keepdim(1)?
            .broadcast_sub(&cross)?
            .broadcast_add(&code_sq)?;
        Ok(dist.argmin(1)?.reshape((b, t))?)
    }

    fn decode_unchecked(&self, codes: &Tensor) -> Result<Tensor> {
        let (b, n) = codes.dims2()?;
        let z = self
            .codebook
            .index_select(&codes.flatten_all()?, 0)?
            .reshape((b, n, self.cfg.code_dim))?
            .transpose(1, 2)?
            .contiguous()?;
        Ok(self.decoder.forward(&z)?.transpose(1, 2)?.contiguous()?)
    }

    fn check_motion(&self, x: &Tensor) -> Result<()> {
        let (t, d) = match x.dims() {
            &[b, t, d] if b > 0 => (t, d),
            dims => {
                return Err(VqVaeError::WrongShape {
                    expected: "[batch >= 1, frames, input_dim]",
                    got: dims.to_vec(),
                })
            }
        };
        if d != self.cfg.input_dim {
            return Err(VqVaeError::WrongWidth {
                expected: self.cfg.input_dim,
                got: d,
            });
        }
        let min = self.frames_per_token();
        if t < min {
            return Err(VqVaeError::TooShort {
                what: "motion",
                got: t,
                min,
            });
        }
        ensure_finite(x, "motion")
    }

    fn check_code_tensor(&self, codes: &Tensor) -> Result<()> {
        if !matches!(codes.dtype(), DType::U8 | DType::U32 | DType::I64) {
            return Err(VqVaeError::CodeDtype(codes.dtype()));
        }
        match codes.dims() {
            &[b, n] if b > 0 && n > 0 => {}
            dims => {
                return Err(VqVaeError::WrongShape {
                    expected: "[batch >= 1, tokens >= 1]",
                    got: dims.to_vec(),
                })
            }
        }
        let flat = codes.flatten_all()?.to_dtype(DType::I64)?;
        let min = flat.min(0)?.to_scalar::<i64>()?;
        let max = flat.max(0)?.to_scalar::<i64>()?;
        let bad = [min, max].into_iter().find(|&c| !self.code_in_range(c));
        bad.map_or(Ok(()), |code| Err(self.out_of_range(code)))
    }

    pub fn check_codes(&self, codes: &[u32]) -> Result<()> {
        let bad = codes.iter().find(|&&c| !self.code_in_range(i64::from(c)));
        bad.map_or(Ok(()), |&code| Err(self.out_of_range(i64::from(code))))
    }

    fn code_in_range(&self, code: i64) -> bool {
        usize::try_from(code).is_ok_and(|c| c < self.cfg.nb_code)
    }

    fn out_of_range(&self, code: i64) -> VqVaeError {
        VqVaeError::CodeOutOfRange {
            code,
            nb_code: self.cfg.nb_code,
        }
    }
}

#[cfg(test)]
mod testing;

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::testing::{human_config, load_fixture, max_abs_diff, random_model, Fixture, TOL};
    use super::*;
    use crate::test_support::fixtures_dir;

    fn check_parity(name: &str, ext: &str) -> Result<()> {
        let Some(dir) = fixtures_dir() else {
            return Ok(());
        };
        let Fixture { model, io } = load_fixture(&dir, name, ext)?;
        let input = &io["input"];

        let codes = model.encode(input)?;
        assert_eq!(codes.dtype(), DType::U32);
        let expected = io["encode_codes"].to_dtype(DType::U32)?;
        assert_eq!(codes.to_vec2::<u32>()?, expected.to_vec2::<u32>()?);

        let decoded = model.decode(&io["decode_codes"].unsqueeze(0)?)?;
        let diff = max_abs_diff(&decoded, &io["decode_output"])?;
        assert!(diff < TOL, "{name} {ext} decode differs by {diff}");

        let forward = model.forward(input)?;
        let diff = max_abs_diff(&forward, &io["forward_output"])?;
        assert!(diff < TOL, "{name} {ext} forward differs by {diff}");
        Ok(())
    }

    #[test]
    fn human_pth_matches_t2m_gpt() -> Result<()> {
        check_parity("human", "pth")
    }

    #[test]
    fn human_safetensors_matches_t2m_gpt() -> Result<()> {
        check_parity("human", "safetensors")
    }

    #[test]
    fn robot_pth_matches_t2m_gpt() -> Result<()> {
        check_parity("robot", "pth")
    }

    #[test]
    fn robot_safetensors_matches_t2m_gpt() -> Result<()> {
        check_parity("robot", "safetensors")
    }

    #[test]
    fn lengths_that_are_not_a_token_multiple_are_floored() -> Result<()> {
        let cfg = human_config();
        let (_varmap, model) = random_model(&cfg)?;
        for (frames, tokens) in [(4, 1), (7, 1), (10, 2), (16, 4)] {
            let x = Tensor::randn(0f32, 1., (2, frames, cfg.input_dim), &Device::Cpu)?;
            assert_eq!(model.encode(&x)?.dims(), &[2, tokens]);
            assert_eq!(model.forward(&x)?.dims(), &[2, 4 * tokens, cfg.input_dim]);
        }
        Ok(())
    }

    #[test]
    fn bad_inputs_are_errors() -> Result<()> {
        let cfg = human_config();
        let (_varmap, model) = random_model(&cfg)?;
        let dev = Device::Cpu;

        let codes = Tensor::new(&[[1u32, 32, 2]], &dev)?;
        assert!(matches!(
            model.decode(&codes),
            Err(VqVaeError::CodeOutOfRange {
                code: 32,
                nb_code: 32
            })
        ));
        let negative = Tensor::new(&[[1i64, -1]], &dev)?;
        assert!(matches!(
            model.decode(&negative),
            Err(VqVaeError::CodeOutOfRange { code: -1, .. })
        ));
        let float = Tensor::new(&[[1f32, 2.]], &dev)?;
        assert!(matches!(
            model.decode(&float),
            Err(VqVaeError::CodeDtype(DType::F32))
        ));
        let flat = Tensor::new(&[1u32, 2], &dev)?;
        assert!(matches!(
            model.decode(&flat),
            Err(VqVaeError::WrongShape { .. })
        ));
        assert!(matches!(
            model.decode_codes(&[0, 40]),
            Err(VqVaeError::CodeOutOfRange { code: 40, .. })
        ));
        assert!(matches!(
            model.decode_codes(&[]),
            Err(VqVaeError::TooShort { .. })
        ));

        let narrow = Tensor::zeros((1, 8, 262), DType::F32, &dev)?;
        assert!(matches!(
            model.encode(&narrow),
            Err(VqVaeError::WrongWidth {
                expected: 263,
                got: 262
            })
        ));
        let short = Tensor::zeros((1, 3, 263), DType::F32, &dev)?;
        assert!(matches!(
            model.encode(&short),
            Err(VqVaeError::TooShort { .. })
        ));
        let rank2 = Tensor::zeros((8, 263), DType::F32, &dev)?;
        assert!(matches!(
            model.forward(&rank2),
            Err(VqVaeError::WrongShape { .. })
        ));
        for bad in [f32::NAN, f32::INFINITY] {
            let mut values = vec![0f32; 8 * 263];
            values[100] = bad;
            let x = Tensor::from_vec(values, (1, 8, 263), &dev)?;
            assert!(matches!(model.encode(&x), Err(VqVaeError::NonFinite(_))));
            assert!(matches!(model.forward(&x), Err(VqVaeError::NonFinite(_))));
        }

        let mut stream = StreamingDecoder::new(Arc::new(model));
        stream.push(&[1, 2])?;
        assert!(matches!(
            stream.push(&[3, 99]),
            Err(VqVaeError::CodeOutOfRange { .. })
        ));
        assert_eq!(stream.codes_pushed(), 2);
        Ok(())
    }
}
