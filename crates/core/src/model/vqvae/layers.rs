//! The encoder and decoder networks of T2M-GPT's VQ-VAE, built from checkpoint-named weights:
//! padded convolutions, pre-activation residual stacks and the down/up-sampling stages.

use candle_core::{Module, Tensor};
use candle_nn::{Conv1d, Conv1dConfig, VarBuilder};

use super::config::{decoder_layer, encoder_layer, Activation, VqVaeConfig};
use super::{Result, VqVaeError};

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
pub(super) struct Encoder {
    input: PaddedConv,
    stages: Vec<DownStage>,
    output: PaddedConv,
}

impl Encoder {
    pub(super) fn load(vb: &VarBuilder, cfg: &VqVaeConfig) -> Result<Self> {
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
    pub(super) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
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
pub(super) struct Decoder {
    input: PaddedConv,
    stages: Vec<UpStage>,
    hidden: PaddedConv,
    output: PaddedConv,
}

impl Decoder {
    pub(super) fn load(vb: &VarBuilder, cfg: &VqVaeConfig) -> Result<Self> {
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
    pub(super) fn forward(&self, z: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = self.input.forward(z)?.relu()?;
        for stage in &self.stages {
            h = stage.conv.forward(&upsample2(&stage.res.forward(&h)?)?)?;
        }
        self.output.forward(&self.hidden.forward(&h)?.relu()?)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;
    use crate::model::vqvae::testing::{human_config, random_model};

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
}
