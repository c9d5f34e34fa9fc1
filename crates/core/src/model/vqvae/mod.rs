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

use std::collections::{HashMap, HashSet};
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Conv1d, Conv1dConfig, Init, VarBuilder};
use serde::{Deserialize, Serialize};

/// Result of every fallible operation of this module.
pub type Result<T, E = VqVaeError> = std::result::Result<T, E>;

/// The tensor under which the quantizer keeps its codebook.
const CODEBOOK: &str = "quantizer.codebook";

/// Prefix T2M-GPT puts before every key of its state dict.
const CHECKPOINT_PREFIX: &str = "vqvae.";

/// Bounds the time downsampling so that frames-per-token and receptive-field arithmetic
/// cannot overflow; real models use 2 or 3.
const MAX_DOWN_T: usize = 16;

/// Everything that can go wrong when configuring, loading or running the VQ-VAE.
#[derive(Debug, thiserror::Error)]
pub enum VqVaeError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("invalid VQ-VAE config: {0}")]
    Config(String),
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot parse {path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("unsupported checkpoint {0} (expected a .pth/.pt or .safetensors file)")]
    UnsupportedCheckpoint(PathBuf),
    #[error("cannot read checkpoint {path}: {source}")]
    Checkpoint {
        path: PathBuf,
        source: candle_core::Error,
    },
    #[error("tensor `{name}` is missing from the checkpoint")]
    MissingTensor { name: String },
    #[error("tensor `{name}` has shape {got:?}, the config expects {expected:?}")]
    ShapeMismatch {
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
    },
    #[error(
        "unexpected tensor `{name}`: the checkpoint does not match the config (depth, down_t?)"
    )]
    UnexpectedTensor { name: String },
    #[error("cannot load weights `{name}`: {source}")]
    Weight {
        name: String,
        source: candle_core::Error,
    },
    #[error("code {code} is out of range: the codebook has {nb_code} entries")]
    CodeOutOfRange { code: i64, nb_code: usize },
    #[error("codes must be an integer tensor (u8, u32 or i64), got {0:?}")]
    CodeDtype(DType),
    #[error("expected {expected} features per frame, got {got}")]
    WrongWidth { expected: usize, got: usize },
    #[error("expected a tensor of shape {expected}, got {got:?}")]
    WrongShape {
        expected: &'static str,
        got: Vec<usize>,
    },
    #[error("{what} has length {got}, at least {min} is needed")]
    TooShort {
        what: &'static str,
        got: usize,
        min: usize,
    },
    #[error("{0} contains NaN or infinite values")]
    NonFinite(&'static str),
    #[error("normaliser std must be strictly positive")]
    NonPositiveStd,
}

/// Non-linearity inside the residual blocks. The two stand-alone activations of the encoder
/// and decoder are always ReLU in T2M-GPT, whatever this says.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    #[default]
    Relu,
    Silu,
    /// The exact (erf) GELU, as `torch.nn.GELU()`.
    Gelu,
}

impl Activation {
    fn apply(self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            Self::Relu => x.relu(),
            Self::Silu => x.silu(),
            Self::Gelu => x.gelu_erf(),
        }
    }
}

/// Architecture of a T2M-GPT VQ-VAE, in T2M-GPT's own option names so that its
/// `arch.json`/argument dumps deserialise directly (unknown fields are ignored).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VqVaeConfig {
    pub input_dim: usize,
    pub nb_code: usize,
    pub code_dim: usize,
    pub output_emb_width: usize,
    pub width: usize,
    pub depth: usize,
    pub down_t: usize,
    pub stride_t: usize,
    pub dilation_growth_rate: usize,
    #[serde(default)]
    pub activation: Activation,
}

/// A tensor a checkpoint must provide: its name (without `vqvae.`) and shape.
pub type TensorSpec = (String, Vec<usize>);

impl VqVaeConfig {
    /// The released T2M-GPT HumanML3D tokenizer.
    pub fn t2m_gpt_humanml3d() -> Self {
        Self {
            input_dim: 263,
            nb_code: 512,
            code_dim: 512,
            output_emb_width: 512,
            width: 512,
            depth: 3,
            down_t: 2,
            stride_t: 2,
            dilation_growth_rate: 3,
            activation: Activation::Relu,
        }
    }

    /// Reads and validates a T2M-GPT architecture JSON file.
    pub fn from_arch_json(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| VqVaeError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: Self = serde_json::from_str(&text).map_err(|source| VqVaeError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks that the numbers describe a model this module can build and run.
    pub fn validate(&self) -> Result<()> {
        self.check_sizes()?;
        self.check_time_axis()
    }

    fn check_sizes(&self) -> Result<()> {
        let positive = [
            ("input_dim", self.input_dim),
            ("nb_code", self.nb_code),
            ("code_dim", self.code_dim),
            ("output_emb_width", self.output_emb_width),
            ("width", self.width),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(VqVaeError::Config(format!("{name} must be positive")));
        }
        if self.output_emb_width != self.code_dim {
            return Err(VqVaeError::Config(format!(
                "output_emb_width ({}) must equal code_dim ({}): the quantizer compares encoder outputs with codebook rows",
                self.output_emb_width, self.code_dim
            )));
        }
        if self.nb_code > u32::MAX as usize {
            return Err(VqVaeError::Config("nb_code does not fit u32 codes".into()));
        }
        Ok(())
    }

    fn check_time_axis(&self) -> Result<()> {
        // T2M-GPT's decoder always upsamples by 2, so any other stride would not invert the
        // encoder's downsampling.
        if self.stride_t != 2 {
            return Err(VqVaeError::Config(format!(
                "stride_t must be 2 (the T2M-GPT decoder upsamples by 2), got {}",
                self.stride_t
            )));
        }
        if self.down_t > MAX_DOWN_T {
            return Err(VqVaeError::Config(format!(
                "down_t must be at most {MAX_DOWN_T}, got {}",
                self.down_t
            )));
        }
        match self.res_stack_reach() {
            Some(reach) if self.dilation_growth_rate > 0 && reach <= i32::MAX as usize => Ok(()),
            _ => Err(VqVaeError::Config(
                "dilation_growth_rate must be positive and, with depth, give dilations below 2^31"
                    .into(),
            )),
        }
    }

    /// Motion frames per code: the encoder's total time downsampling.
    pub fn frames_per_token(&self) -> usize {
        u32::try_from(self.down_t).map_or(usize::MAX, |e| self.stride_t.saturating_pow(e))
    }

    /// Every tensor `VqVae::load` reads, in layer order, with its shape under this config.
    pub fn tensor_shapes(&self) -> Vec<TensorSpec> {
        let (w, emb) = (self.width, self.output_emb_width);
        let mut specs = Vec::new();
        push_conv(&mut specs, &encoder_layer(0), w, self.input_dim, 3);
        for stage in 0..self.down_t {
            let prefix = encoder_layer(2 + stage);
            push_conv(&mut specs, &format!("{prefix}.0"), w, w, self.down_kernel());
            self.push_res_stack(&mut specs, &format!("{prefix}.1"));
        }
        push_conv(&mut specs, &encoder_layer(2 + self.down_t), emb, w, 3);
        push_conv(&mut specs, &decoder_layer(0), w, emb, 3);
        for stage in 0..self.down_t {
            let prefix = decoder_layer(2 + stage);
            self.push_res_stack(&mut specs, &format!("{prefix}.0"));
            push_conv(&mut specs, &format!("{prefix}.2"), w, w, 3);
        }
        push_conv(&mut specs, &decoder_layer(2 + self.down_t), w, w, 3);
        push_conv(
            &mut specs,
            &decoder_layer(4 + self.down_t),
            self.input_dim,
            w,
            3,
        );
        specs.push((CODEBOOK.to_string(), vec![self.nb_code, self.code_dim]));
        specs
    }

    fn push_res_stack(&self, specs: &mut Vec<TensorSpec>, prefix: &str) {
        for block in 0..self.depth {
            let w = self.width;
            push_conv(specs, &format!("{prefix}.model.{block}.conv1"), w, w, 3);
            push_conv(specs, &format!("{prefix}.model.{block}.conv2"), w, w, 1);
        }
    }

    fn down_kernel(&self) -> usize {
        2 * self.stride_t
    }

    fn down_padding(&self) -> usize {
        self.stride_t / 2
    }

    /// Dilations of the residual blocks in module order: T2M-GPT builds them growing and then
    /// reverses the list, so block 0 has the largest one.
    fn dilations(&self) -> Vec<usize> {
        (0..self.depth)
            .rev()
            .map(|i| self.dilation_growth_rate.saturating_pow(i as u32))
            .collect()
    }

    /// How far (in steps at its own resolution) one residual stack looks to either side.
    fn res_stack_reach(&self) -> Option<usize> {
        (0..self.depth).try_fold(0usize, |total, i| {
            let dilation = self
                .dilation_growth_rate
                .checked_pow(u32::try_from(i).ok()?)?;
            total.checked_add(dilation)
        })
    }
}

fn encoder_layer(index: usize) -> String {
    format!("encoder.model.{index}")
}

fn decoder_layer(index: usize) -> String {
    format!("decoder.model.{index}")
}

fn push_conv(specs: &mut Vec<TensorSpec>, name: &str, c_out: usize, c_in: usize, kernel: usize) {
    specs.push((format!("{name}.weight"), vec![c_out, c_in, kernel]));
    specs.push((format!("{name}.bias"), vec![c_out]));
}

/// A 1-D convolution that zero-pads its input itself. candle's conv1d backward computes
/// `(l_in - 1) * stride - 2 * padding + ...` in `usize` and panics in debug builds whenever a
/// sequence is shorter than about twice the padding, which T2M-GPT's 64-frame training
/// windows reach at dilation 9; padding outside the conv is the same computation without it.
#[derive(Debug)]
struct PaddedConv {
    conv: Conv1d,
    padding: usize,
}

impl PaddedConv {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.conv
            .forward(&x.pad_with_zeros(2, self.padding, self.padding)?)
    }
}

/// Builds a conv layer from `vb`, naming the layer in the error so that a bad checkpoint
/// points at the offending tensor.
fn conv(
    vb: &VarBuilder,
    c_in: usize,
    c_out: usize,
    kernel: usize,
    cfg: Conv1dConfig,
) -> Result<PaddedConv> {
    let unpadded = Conv1dConfig { padding: 0, ..cfg };
    let conv = candle_nn::conv1d(c_in, c_out, kernel, unpadded, vb.clone()).map_err(|source| {
        VqVaeError::Weight {
            name: vb.prefix(),
            source,
        }
    })?;
    Ok(PaddedConv {
        conv,
        padding: cfg.padding,
    })
}

/// A stride-1 convolution whose output keeps the input length.
fn same_conv(vb: &VarBuilder, c_in: usize, c_out: usize, dilation: usize) -> Result<PaddedConv> {
    let cfg = Conv1dConfig {
        padding: dilation,
        dilation,
        ..Default::default()
    };
    conv(vb, c_in, c_out, 3, cfg)
}

/// Nearest-neighbour x2 upsampling over time, as `nn.Upsample(scale_factor=2)`.
fn upsample2(x: &Tensor) -> candle_core::Result<Tensor> {
    let (b, c, t) = x.dims3()?;
    x.unsqueeze(3)?
        .broadcast_as((b, c, t, 2))?
        .reshape((b, c, 2 * t))
}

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

/// Pre-activation residual block: `x + conv2(act(conv1(act(x))))`.
#[derive(Debug)]
struct ResBlock {
    conv1: PaddedConv,
    conv2: PaddedConv,
    activation: Activation,
}

impl ResBlock {
    fn load(
        vb: &VarBuilder,
        width: usize,
        dilation: usize,
        activation: Activation,
    ) -> Result<Self> {
        Ok(Self {
            conv1: same_conv(&vb.pp("conv1"), width, width, dilation)?,
            conv2: conv(&vb.pp("conv2"), width, width, 1, Conv1dConfig::default())?,
            activation,
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.conv1.forward(&self.activation.apply(x)?)?;
        let h = self.conv2.forward(&self.activation.apply(&h)?)?;
        x + h
    }
}

#[derive(Debug)]
struct ResStack {
    blocks: Vec<ResBlock>,
}

impl ResStack {
    fn load(vb: &VarBuilder, cfg: &VqVaeConfig) -> Result<Self> {
        let vb = vb.pp("model");
        let blocks = cfg
            .dilations()
            .into_iter()
            .enumerate()
            .map(|(i, d)| ResBlock::load(&vb.pp(i), cfg.width, d, cfg.activation))
            .collect::<Result<_>>()?;
        Ok(Self { blocks })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.blocks
            .iter()
            .try_fold(x.clone(), |h, block| block.forward(&h))
    }
}

#[derive(Debug)]
struct DownStage {
    conv: PaddedConv,
    res: ResStack,
}

#[derive(Debug)]
struct Encoder {
    input: PaddedConv,
    stages: Vec<DownStage>,
    output: PaddedConv,
}

impl Encoder {
    fn load(vb: &VarBuilder, cfg: &VqVaeConfig) -> Result<Self> {
        let w = cfg.width;
        let down = Conv1dConfig {
            padding: cfg.down_padding(),
            stride: cfg.stride_t,
            ..Default::default()
        };
        let stages = (0..cfg.down_t)
            .map(|s| {
                let vb = vb.pp(encoder_layer(2 + s));
                Ok(DownStage {
                    conv: conv(&vb.pp(0), w, w, cfg.down_kernel(), down)?,
                    res: ResStack::load(&vb.pp(1), cfg)?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            input: same_conv(&vb.pp(encoder_layer(0)), cfg.input_dim, w, 1)?,
            stages,
            output: same_conv(
                &vb.pp(encoder_layer(2 + cfg.down_t)),
                w,
                cfg.output_emb_width,
                1,
            )?,
        })
    }

    /// `[B, input_dim, T]` -> `[B, code_dim, T / frames_per_token]`.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = self.input.forward(x)?.relu()?;
        for stage in &self.stages {
            h = stage.res.forward(&stage.conv.forward(&h)?)?;
        }
        self.output.forward(&h)
    }
}

#[derive(Debug)]
struct UpStage {
    res: ResStack,
    conv: PaddedConv,
}

#[derive(Debug)]
struct Decoder {
    input: PaddedConv,
    stages: Vec<UpStage>,
    hidden: PaddedConv,
    output: PaddedConv,
}

impl Decoder {
    fn load(vb: &VarBuilder, cfg: &VqVaeConfig) -> Result<Self> {
        let w = cfg.width;
        let stages = (0..cfg.down_t)
            .map(|s| {
                let vb = vb.pp(decoder_layer(2 + s));
                Ok(UpStage {
                    res: ResStack::load(&vb.pp(0), cfg)?,
                    conv: same_conv(&vb.pp(2), w, w, 1)?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            input: same_conv(&vb.pp(decoder_layer(0)), cfg.output_emb_width, w, 1)?,
            stages,
            hidden: same_conv(&vb.pp(decoder_layer(2 + cfg.down_t)), w, w, 1)?,
            output: same_conv(&vb.pp(decoder_layer(4 + cfg.down_t)), w, cfg.input_dim, 1)?,
        })
    }

    /// `[B, code_dim, N]` -> `[B, input_dim, N * frames_per_token]`.
    fn forward(&self, z: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = self.input.forward(z)?.relu()?;
        for stage in &self.stages {
            h = stage.conv.forward(&upsample2(&stage.res.forward(&h)?)?)?;
        }
        self.output.forward(&self.hidden.forward(&h)?.relu()?)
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
        let tensors = strip_prefix(read_checkpoint(path)?);
        check_tensors(&tensors, cfg)?;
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

fn read_checkpoint(path: &Path) -> Result<HashMap<String, Tensor>> {
    let wrap = |source| VqVaeError::Checkpoint {
        path: path.to_path_buf(),
        source,
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some("safetensors") => candle_core::safetensors::load(path, &Device::Cpu).map_err(wrap),
        Some("pth" | "pt") => read_pth(path).map_err(wrap),
        _ => Err(VqVaeError::UnsupportedCheckpoint(path.to_path_buf())),
    }
}

/// T2M-GPT saves `{'net': state_dict}`; other tools save the state dict alone, so fall back
/// to the top level when there is no `net` entry.
fn read_pth(path: &Path) -> candle_core::Result<HashMap<String, Tensor>> {
    let tensors = match candle_core::pickle::read_all_with_key(path, Some("net")) {
        Ok(tensors) => tensors,
        Err(err) => match candle_core::pickle::read_all(path) {
            Ok(tensors) if !tensors.is_empty() => tensors,
            _ => return Err(err),
        },
    };
    Ok(tensors.into_iter().collect())
}

/// Drops the `vqvae.` prefix when the checkpoint uses it, along with anything outside the
/// VQ-VAE (a full MotionGlot or T2M-GPT checkpoint may hold other modules).
fn strip_prefix(tensors: HashMap<String, Tensor>) -> HashMap<String, Tensor> {
    if !tensors.keys().any(|k| k.starts_with(CHECKPOINT_PREFIX)) {
        return tensors;
    }
    tensors
        .into_iter()
        .filter_map(|(k, v)| Some((k.strip_prefix(CHECKPOINT_PREFIX)?.to_string(), v)))
        .collect()
}

/// Names the first tensor that is missing or misshaped, then any extra encoder/decoder
/// tensor: extra layers mean `depth` or `down_t` disagree with the checkpoint, which would
/// otherwise load silently with the wrong dilations.
fn check_tensors(tensors: &HashMap<String, Tensor>, cfg: &VqVaeConfig) -> Result<()> {
    let specs = cfg.tensor_shapes();
    for (name, expected) in &specs {
        let tensor = tensors
            .get(name)
            .ok_or_else(|| VqVaeError::MissingTensor { name: name.clone() })?;
        if tensor.dims() != expected.as_slice() {
            return Err(VqVaeError::ShapeMismatch {
                name: name.clone(),
                expected: expected.clone(),
                got: tensor.dims().to_vec(),
            });
        }
    }
    let known: HashSet<&str> = specs.iter().map(|(name, _)| name.as_str()).collect();
    let mut extra: Vec<&String> = tensors
        .keys()
        .filter(|k| k.starts_with("encoder.") || k.starts_with("decoder."))
        .filter(|k| !known.contains(k.as_str()))
        .collect();
    extra.sort();
    extra.first().map_or(Ok(()), |name| {
        Err(VqVaeError::UnexpectedTensor {
            name: name.to_string(),
        })
    })
}

/// Per-feature normalisation statistics: `x_norm = (x - mean) / std`. Each model bundle
/// carries its own (T2M-GPT's HumanML3D std is not the dataset's).
#[derive(Debug, Clone)]
pub struct Normalizer {
    mean: Tensor,
    std: Tensor,
}

impl Normalizer {
    /// `mean` and `std` are `[input_dim]`; `std` must be finite and strictly positive.
    pub fn new(mean: Tensor, std: Tensor, input_dim: usize) -> Result<Self> {
        for stat in [&mean, &std] {
            match stat.dims() {
                &[d] if d == input_dim => {}
                &[d] => {
                    return Err(VqVaeError::WrongWidth {
                        expected: input_dim,
                        got: d,
                    })
                }
                dims => {
                    return Err(VqVaeError::WrongShape {
                        expected: "[input_dim]",
                        got: dims.to_vec(),
                    })
                }
            }
        }
        ensure_finite(&mean, "normaliser mean")?;
        ensure_finite(&std, "normaliser std")?;
        let min_std = std.min(0)?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        if min_std <= 0.0 {
            return Err(VqVaeError::NonPositiveStd);
        }
        Ok(Self { mean, std })
    }

    pub fn width(&self) -> usize {
        self.mean.elem_count()
    }

    /// `[..., input_dim]` raw features -> normalised features.
    pub fn normalize(&self, x: &Tensor) -> Result<Tensor> {
        let (mean, std) = self.stats_for(x)?;
        Ok(x.broadcast_sub(&mean)?.broadcast_div(&std)?)
    }

    /// `[..., input_dim]` normalised features -> raw features.
    pub fn denormalize(&self, x: &Tensor) -> Result<Tensor> {
        let (mean, std) = self.stats_for(x)?;
        Ok(x.broadcast_mul(&std)?.broadcast_add(&mean)?)
    }

    fn stats_for(&self, x: &Tensor) -> Result<(Tensor, Tensor)> {
        let got = x.dims().last().copied().unwrap_or(0);
        if got != self.width() {
            return Err(VqVaeError::WrongWidth {
                expected: self.width(),
                got,
            });
        }
        let cast = |t: &Tensor| t.to_device(x.device())?.to_dtype(x.dtype());
        Ok((cast(&self.mean)?, cast(&self.std)?))
    }
}

/// A closed interval of positions at some layer of the decoder.
#[derive(Debug, Clone, Copy)]
struct Span {
    lo: i64,
    hi: i64,
}

impl Span {
    /// Inputs read by a stride-1 conv (kernel 3, padding = dilation) over this span.
    fn through_conv(self, dilation: i64) -> Self {
        Self {
            lo: self.lo - dilation,
            hi: self.hi + dilation,
        }
    }

    /// A residual block reads its input directly and through conv1 (dilated) then conv2
    /// (kernel 1); the union is the dilated span.
    fn through_res_stack(self, dilations: &[usize]) -> Self {
        dilations
            .iter()
            .fold(self, |span, &d| span.through_conv(d as i64))
    }

    /// Output position `t` of a nearest x2 upsampling reads input `floor(t / 2)`.
    fn through_upsample2(self) -> Self {
        Self {
            lo: self.lo.div_euclid(2),
            hi: self.hi.div_euclid(2),
        }
    }
}

/// The decoder's receptive field in tokens.
///
/// In a decoded sequence the `frames_per_token` output frames of token `j` depend on exactly
/// the tokens `j - left ..= j + right`: no other token can change any of them, and each of
/// those tokens is connected to at least one of them (a particular input can still hide a
/// dependence when every ReLU on the connecting paths happens to be off). Per frame the
/// window is narrower and is given by [`DecoderReach::tokens_for_frame`]. Near the ends of a
/// sequence the window is clipped, and the decoder's zero padding stands in for the missing
/// tokens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecoderReach {
    pub left: usize,
    pub right: usize,
    frames_per_token: usize,
    /// For frame `fpt * j + r`, the window is `j - behind[r] ..= j + ahead[r]`.
    behind: Vec<usize>,
    ahead: Vec<usize>,
}

impl DecoderReach {
    /// Propagates each output frame's dependency interval back through the decoder layers.
    pub fn new(cfg: &VqVaeConfig) -> Result<Self> {
        cfg.validate()?;
        let fpt = cfg.frames_per_token();
        let dilations = cfg.dilations();
        let spans: Vec<Span> = (0..fpt)
            .map(|r| decoder_input_span(r as i64, cfg.down_t, &dilations))
            .collect();
        // Frames r < fpt belong to token 0, so the offsets are relative to it; the direct path
        // through every layer keeps token 0 inside the window, hence lo <= 0 <= hi.
        let behind: Vec<usize> = spans.iter().map(|s| (-s.lo).max(0) as usize).collect();
        let ahead: Vec<usize> = spans.iter().map(|s| s.hi.max(0) as usize).collect();
        Ok(Self {
            left: behind.iter().copied().max().unwrap_or(0),
            right: ahead.iter().copied().max().unwrap_or(0),
            frames_per_token: fpt,
            behind,
            ahead,
        })
    }

    pub fn frames_per_token(&self) -> usize {
        self.frames_per_token
    }

    /// Tokens that output frame `frame` depends on (the start clipped at token 0; the end is
    /// not clipped, as the sequence length is not known here).
    pub fn tokens_for_frame(&self, frame: usize) -> RangeInclusive<usize> {
        let (token, phase) = (frame / self.frames_per_token, frame % self.frames_per_token);
        token.saturating_sub(self.behind[phase])..=token.saturating_add(self.ahead[phase])
    }

    /// Number of leading frames that no later code can change once `n_codes` codes are known.
    /// Both window ends grow monotonically with the frame index, so the final frames always
    /// form a prefix.
    pub fn frames_final_after(&self, n_codes: usize) -> usize {
        self.ahead.iter().map(|&a| n_codes.saturating_sub(a)).sum()
    }
}

/// Dependency span, in tokens, of output frame `frame`, walking the decoder backwards.
fn decoder_input_span(frame: i64, down_t: usize, dilations: &[usize]) -> Span {
    let mut span = Span {
        lo: frame,
        hi: frame,
    };
    // Output conv, then the conv before the last ReLU.
    span = span.through_conv(1).through_conv(1);
    for _ in 0..down_t {
        span = span
            .through_conv(1)
            .through_upsample2()
            .through_res_stack(dilations);
    }
    span.through_conv(1)
}

/// Incremental decoding of one code sequence, for streaming motion out while codes are still
/// being generated. Each call decodes only a window around the newly final frames (with the
/// full receptive field on both sides), so the concatenated output equals a one-shot
/// [`VqVae::decode_codes`] of all codes, while costs stay proportional to the new codes.
#[derive(Debug)]
pub struct StreamingDecoder {
    model: Arc<VqVae>,
    /// Codes from absolute index `first_code` on; older ones can no longer reach any frame
    /// that is still to be emitted.
    codes: Vec<u32>,
    first_code: usize,
    frames_emitted: usize,
}

impl StreamingDecoder {
    pub fn new(model: Arc<VqVae>) -> Self {
        Self {
            model,
            codes: Vec::new(),
            first_code: 0,
            frames_emitted: 0,
        }
    }

    /// Appends codes and returns the frames `[F, input_dim]` that became final, possibly none
    /// (`F` = 0). On an out-of-range code nothing is appended.
    pub fn push(&mut self, new_codes: &[u32]) -> Result<Tensor> {
        self.model.check_codes(new_codes)?;
        self.codes.extend_from_slice(new_codes);
        let ready = self.model.reach().frames_final_after(self.codes_pushed());
        self.release(ready)
    }

    /// Ends the sequence and returns all frames not yet emitted.
    pub fn finish(mut self) -> Result<Tensor> {
        let total = self.codes_pushed() * self.model.frames_per_token();
        self.release(total)
    }

    pub fn codes_pushed(&self) -> usize {
        self.first_code + self.codes.len()
    }

    pub fn frames_emitted(&self) -> usize {
        self.frames_emitted
    }

    /// Decodes frames `frames_emitted..end` from the smallest window of codes that determines
    /// them, then forgets the codes no remaining frame depends on.
    fn release(&mut self, end: usize) -> Result<Tensor> {
        let start = self.frames_emitted;
        if end <= start {
            let width = self.model.config().input_dim;
            let dtype = self.model.codebook.dtype();
            return Ok(Tensor::zeros((0, width), dtype, self.model.device())?);
        }
        let reach = self.model.reach();
        let first = *reach.tokens_for_frame(start).start();
        let last = (*reach.tokens_for_frame(end - 1).end()).min(self.codes_pushed() - 1);
        let window = &self.codes[first - self.first_code..=last - self.first_code];
        let fpt = self.model.frames_per_token();
        let frames =
            self.model
                .decode_codes(window)?
                .narrow(0, start - first * fpt, end - start)?;
        self.frames_emitted = end;
        self.forget_codes_before(*reach.tokens_for_frame(end).start());
        Ok(frames)
    }

    fn forget_codes_before(&mut self, token: usize) {
        let drop = token.saturating_sub(self.first_code).min(self.codes.len());
        self.codes.drain(..drop);
        self.first_code += drop;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarMap;

    const TOL: f32 = 1e-4;

    fn fixtures_dir() -> Option<PathBuf> {
        let default = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures");
        if default.is_dir() {
            return Some(default);
        }
        std::env::var_os("MOTIONGLOT_FIXTURES")
            .map(PathBuf::from)
            .filter(|p| p.is_dir())
    }

    /// The fixture directory, or `None` after saying why the test is skipped.
    fn fixtures_or_skip(test: &str) -> Option<PathBuf> {
        let dir = fixtures_dir();
        if dir.is_none() {
            eprintln!(
                "SKIPPED {test}: fixtures not found (../shared/fixtures or $MOTIONGLOT_FIXTURES)"
            );
        }
        dir
    }

    struct Fixture {
        model: VqVae,
        io: HashMap<String, Tensor>,
    }

    fn load_fixture(dir: &Path, name: &str, ext: &str) -> Result<Fixture> {
        let stem = format!("t2mgpt_vqvae_{name}_small");
        let cfg = VqVaeConfig::from_arch_json(dir.join(format!("{stem}.arch.json")))?;
        let model = VqVae::from_checkpoint(dir.join(format!("{stem}.{ext}")), &cfg, &Device::Cpu)?;
        let io = candle_core::safetensors::load(
            dir.join(format!("{stem}.io.safetensors")),
            &Device::Cpu,
        )?;
        Ok(Fixture { model, io })
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
        assert_eq!(a.dims(), b.dims());
        Ok((a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?)
    }

    fn check_parity(name: &str, ext: &str) -> Result<()> {
        let Some(dir) = fixtures_or_skip(&format!("parity {name} {ext}")) else {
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

    fn human_config() -> VqVaeConfig {
        VqVaeConfig {
            input_dim: 263,
            nb_code: 32,
            code_dim: 16,
            output_emb_width: 16,
            width: 24,
            ..VqVaeConfig::t2m_gpt_humanml3d()
        }
    }

    fn random_model(cfg: &VqVaeConfig) -> Result<(VarMap, VqVae)> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = VqVae::load(vb, cfg)?;
        Ok((varmap, model))
    }

    #[test]
    fn tensor_shapes_match_what_load_creates() -> Result<()> {
        let cfg = human_config();
        let (varmap, _) = random_model(&cfg)?;
        let created: HashMap<String, Vec<usize>> = varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.dims().to_vec()))
            .collect();
        let listed: HashMap<String, Vec<usize>> = cfg.tensor_shapes().into_iter().collect();
        assert_eq!(created, listed);
        Ok(())
    }

    /// Gradients reach every layer on a T2M-GPT training window (64 frames, 16 tokens), which
    /// is shorter than twice the largest padding at token resolution.
    #[test]
    fn random_model_is_trainable() -> Result<()> {
        let cfg = human_config();
        let (varmap, model) = random_model(&cfg)?;
        assert_eq!(varmap.all_vars().len(), cfg.tensor_shapes().len());
        let x = Tensor::randn(0f32, 1., (2, 64, cfg.input_dim), &Device::Cpu)?;
        let codes: Vec<u32> = (0..16).collect();
        let loss = (model.encode_latent(&x)?.sqr()?.sum_all()?
            + model.decode_codes(&codes)?.sqr()?.sum_all()?)?;
        let grads = loss.backward()?;
        let vars = varmap.data().lock().unwrap();
        for (name, _) in cfg.tensor_shapes() {
            assert!(
                grads.get(vars[&name].as_tensor()).is_some(),
                "no gradient for {name}"
            );
        }
        Ok(())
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
    fn arch_json_matches_fixture_description() -> Result<()> {
        let Some(dir) = fixtures_or_skip("arch_json") else {
            return Ok(());
        };
        let human = VqVaeConfig::from_arch_json(dir.join("t2mgpt_vqvae_human_small.arch.json"))?;
        assert_eq!(human, human_config());
        assert_eq!(human.frames_per_token(), 4);
        let robot = VqVaeConfig::from_arch_json(dir.join("t2mgpt_vqvae_robot_small.arch.json"))?;
        assert_eq!((robot.input_dim, robot.nb_code), (3, 16));
        Ok(())
    }

    #[test]
    fn bad_configs_are_rejected() {
        let base = VqVaeConfig::t2m_gpt_humanml3d();
        let bad = [
            VqVaeConfig {
                stride_t: 3,
                ..base.clone()
            },
            VqVaeConfig {
                width: 0,
                ..base.clone()
            },
            VqVaeConfig {
                code_dim: 256,
                ..base.clone()
            },
            VqVaeConfig {
                down_t: 40,
                ..base.clone()
            },
            VqVaeConfig {
                depth: 64,
                ..base.clone()
            },
        ];
        for cfg in bad {
            assert!(
                matches!(cfg.validate(), Err(VqVaeError::Config(_))),
                "{cfg:?}"
            );
        }
        assert!(base.validate().is_ok());
    }

    #[test]
    fn arch_json_activations() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("arch.json");
        let mut json = serde_json::to_value(VqVaeConfig::t2m_gpt_humanml3d()).unwrap();
        json["activation"] = "gelu".into();
        std::fs::write(&path, json.to_string()).unwrap();
        let cfg = VqVaeConfig::from_arch_json(&path).unwrap();
        assert_eq!(cfg.activation, Activation::Gelu);

        json["activation"] = "tanh".into();
        std::fs::write(&path, json.to_string()).unwrap();
        assert!(matches!(
            VqVaeConfig::from_arch_json(&path),
            Err(VqVaeError::Json { .. })
        ));
    }

    fn human_checkpoint_tensors(dir: &Path) -> Result<HashMap<String, Tensor>> {
        Ok(candle_core::safetensors::load(
            dir.join("t2mgpt_vqvae_human_small.safetensors"),
            &Device::Cpu,
        )?)
    }

    fn write_safetensors(tensors: &HashMap<String, Tensor>) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ckpt.safetensors");
        candle_core::safetensors::save(tensors, &path).unwrap();
        (dir, path)
    }

    #[test]
    fn unprefixed_checkpoint_loads_the_same() -> Result<()> {
        let Some(dir) = fixtures_or_skip("unprefixed_checkpoint") else {
            return Ok(());
        };
        let stripped = strip_prefix(human_checkpoint_tensors(&dir)?);
        let (_tmp, path) = write_safetensors(&stripped);
        let Fixture { io, .. } = load_fixture(&dir, "human", "safetensors")?;
        let model = VqVae::from_checkpoint(&path, &human_config(), &Device::Cpu)?;
        let decoded = model.decode(&io["decode_codes"].unsqueeze(0)?)?;
        assert!(max_abs_diff(&decoded, &io["decode_output"])? < TOL);
        Ok(())
    }

    #[test]
    fn checkpoint_problems_name_the_tensor() -> Result<()> {
        let Some(dir) = fixtures_or_skip("checkpoint_problems") else {
            return Ok(());
        };
        let pth = dir.join("t2mgpt_vqvae_human_small.pth");
        let robot = VqVaeConfig::from_arch_json(dir.join("t2mgpt_vqvae_robot_small.arch.json"))?;
        match VqVae::from_checkpoint(&pth, &robot, &Device::Cpu) {
            Err(VqVaeError::ShapeMismatch {
                name,
                expected,
                got,
            }) => {
                assert_eq!(name, "encoder.model.0.weight");
                assert_eq!((expected, got), (vec![24, 3, 3], vec![24, 263, 3]));
            }
            other => panic!("expected a shape mismatch, got {other:?}"),
        }

        let shallow = VqVaeConfig {
            depth: 2,
            ..human_config()
        };
        match VqVae::from_checkpoint(&pth, &shallow, &Device::Cpu) {
            Err(VqVaeError::UnexpectedTensor { name }) => {
                assert_eq!(name, "decoder.model.2.0.model.2.conv1.bias")
            }
            other => panic!("expected an unexpected tensor, got {other:?}"),
        }

        let mut tensors = human_checkpoint_tensors(&dir)?;
        tensors.remove("vqvae.decoder.model.3.2.weight");
        let (_tmp, path) = write_safetensors(&tensors);
        match VqVae::from_checkpoint(&path, &human_config(), &Device::Cpu) {
            Err(VqVaeError::MissingTensor { name }) => assert_eq!(name, "decoder.model.3.2.weight"),
            other => panic!("expected a missing tensor, got {other:?}"),
        }

        assert!(matches!(
            VqVae::from_checkpoint(dir.join("README.md"), &human_config(), &Device::Cpu),
            Err(VqVaeError::UnsupportedCheckpoint(_))
        ));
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

    #[test]
    fn normalizer_round_trips_and_validates() -> Result<()> {
        let dev = Device::Cpu;
        let mean = Tensor::new(&[1f32, -2., 0.5], &dev)?;
        let std = Tensor::new(&[2f32, 0.5, 1.], &dev)?;
        let norm = Normalizer::new(mean.clone(), std.clone(), 3)?;
        let x = Tensor::new(&[[[3f32, -1., 0.5]]], &dev)?;
        let z = norm.normalize(&x)?;
        assert_eq!(z.flatten_all()?.to_vec1::<f32>()?, vec![1., 2., 0.]);
        assert!(max_abs_diff(&norm.denormalize(&z)?, &x)? < 1e-6);

        let zero_std = Tensor::new(&[2f32, 0., 1.], &dev)?;
        let nan_std = Tensor::new(&[2f32, f32::NAN, 1.], &dev)?;
        assert!(matches!(
            Normalizer::new(mean.clone(), zero_std, 3),
            Err(VqVaeError::NonPositiveStd)
        ));
        assert!(matches!(
            Normalizer::new(mean.clone(), nan_std, 3),
            Err(VqVaeError::NonFinite(_))
        ));
        assert!(matches!(
            Normalizer::new(mean, std, 263),
            Err(VqVaeError::WrongWidth {
                expected: 263,
                got: 3
            })
        ));
        let wide = Tensor::zeros((2, 4), DType::F32, &dev)?;
        assert!(matches!(
            norm.normalize(&wide),
            Err(VqVaeError::WrongWidth { .. })
        ));
        Ok(())
    }

    #[test]
    fn reach_numbers() -> Result<()> {
        for cfg in [human_config(), VqVaeConfig::t2m_gpt_humanml3d()] {
            let reach = DecoderReach::new(&cfg)?;
            assert_eq!((reach.left, reach.right), (22, 22));
            assert_eq!(reach.behind, vec![22, 22, 22, 21]);
            assert_eq!(reach.ahead, vec![21, 22, 22, 22]);
            assert_eq!(reach.frames_final_after(21), 0);
            assert_eq!(reach.frames_final_after(22), 1);
            assert_eq!(reach.frames_final_after(30), 4 * 30 - 87);
        }
        let shallow = VqVaeConfig {
            depth: 1,
            down_t: 1,
            ..human_config()
        };
        let reach = DecoderReach::new(&shallow)?;
        assert_eq!((reach.left, reach.right), (4, 4));
        Ok(())
    }

    /// Changes each listed code in turn. No frame outside a window may move (bit for bit),
    /// and every (phase, token offset) pair of every window must move in at least one trial:
    /// a single trial can miss one when all ReLUs on the only path happen to be off.
    fn assert_reach_is_exact(model: &VqVae, codes: &[u32], perturbed: &[usize]) -> Result<()> {
        let (reach, fpt) = (model.reach(), model.frames_per_token());
        let nb_code = model.config().nb_code as u32;
        let base = model.decode_codes(codes)?;
        let mut witnessed = HashSet::new();
        for &j in perturbed {
            let mut changed = codes.to_vec();
            changed[j] = (codes[j] + 1) % nb_code;
            let diff = (model.decode_codes(&changed)? - &base)?
                .abs()?
                .max(1)?
                .to_vec1::<f32>()?;
            for (frame, _) in diff.iter().enumerate().filter(|(_, d)| **d > 0.0) {
                let window = reach.tokens_for_frame(frame);
                assert!(
                    window.contains(&j),
                    "code {j} moved frame {frame}, window {window:?}"
                );
                witnessed.insert((frame % fpt, j as i64 - (frame / fpt) as i64));
            }
        }
        for phase in 0..fpt {
            let (behind, ahead) = (reach.behind[phase] as i64, reach.ahead[phase] as i64);
            for offset in -behind..=ahead {
                assert!(
                    witnessed.contains(&(phase, offset)),
                    "no trial showed phase {phase} depending on token offset {offset}"
                );
            }
        }
        Ok(())
    }

    fn pseudo_random_codes(n: usize, nb_code: usize) -> Vec<u32> {
        (0..n).map(|i| ((i * 7 + 3) % nb_code) as u32).collect()
    }

    #[test]
    fn reach_is_exact_for_fixture_models() -> Result<()> {
        let Some(dir) = fixtures_or_skip("reach_is_exact_for_fixture_models") else {
            return Ok(());
        };
        for name in ["human", "robot"] {
            let model = load_fixture(&dir, name, "safetensors")?.model;
            let codes = pseudo_random_codes(50, model.config().nb_code);
            let all: Vec<usize> = (0..codes.len()).collect();
            assert_reach_is_exact(&model, &codes, &all)?;
        }
        Ok(())
    }

    #[test]
    fn reach_is_exact_for_official_shapes() -> Result<()> {
        let cfg = VqVaeConfig::t2m_gpt_humanml3d();
        let (_varmap, model) = random_model(&cfg)?;
        let codes = pseudo_random_codes(48, cfg.nb_code);
        assert_reach_is_exact(&model, &codes, &[0, 23, 47])
    }

    fn rows(t: &Tensor) -> Result<Vec<Vec<f32>>> {
        Ok(t.to_vec2::<f32>()?)
    }

    fn stream_in_chunks(
        model: &Arc<VqVae>,
        codes: &[u32],
        chunks: &[usize],
    ) -> Result<Vec<Vec<f32>>> {
        let mut stream = StreamingDecoder::new(model.clone());
        let mut out = Vec::new();
        let mut rest = codes;
        for &size in chunks.iter().cycle() {
            if rest.is_empty() {
                break;
            }
            let (chunk, tail) = rest.split_at(size.min(rest.len()));
            rest = tail;
            out.extend(rows(&stream.push(chunk)?)?);
            let expected = model.reach().frames_final_after(stream.codes_pushed());
            assert_eq!(out.len(), expected);
            assert_eq!(stream.frames_emitted(), expected);
        }
        out.extend(rows(&stream.finish()?)?);
        Ok(out)
    }

    #[test]
    fn streaming_equals_one_shot_decode() -> Result<()> {
        let Some(dir) = fixtures_or_skip("streaming_equals_one_shot_decode") else {
            return Ok(());
        };
        for name in ["human", "robot"] {
            let model = Arc::new(load_fixture(&dir, name, "safetensors")?.model);
            let codes = pseudo_random_codes(61, model.config().nb_code);
            let one_shot = rows(&model.decode_codes(&codes)?)?;
            for chunks in [&[1][..], &[3, 1, 7, 2, 11], &[codes.len()], &[30, 0, 25]] {
                let streamed = stream_in_chunks(&model, &codes, chunks)?;
                assert_eq!(streamed.len(), one_shot.len());
                for (a, b) in streamed.iter().flatten().zip(one_shot.iter().flatten()) {
                    assert!((a - b).abs() < 1e-5, "{name} {chunks:?}: {a} vs {b}");
                }
            }
        }
        Ok(())
    }

    #[test]
    fn streaming_short_sequences() -> Result<()> {
        let (_varmap, model) = random_model(&human_config())?;
        let model = Arc::new(model);
        let mut stream = StreamingDecoder::new(model.clone());
        assert_eq!(stream.push(&[5, 6])?.dims(), &[0, 263]);
        let rest = stream.finish()?;
        assert!(max_abs_diff(&rest, &model.decode_codes(&[5, 6])?)? < 1e-5);
        assert_eq!(StreamingDecoder::new(model).finish()?.dims(), &[0, 263]);
        Ok(())
    }
}
