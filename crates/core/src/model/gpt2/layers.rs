//! The dense layers of a GPT-2 block, loaded under HF's weight names.

use candle_core::{DType, Module, Tensor};
use candle_nn::{LayerNorm, VarBuilder};

use super::Config;

/// A dense layer stored the way HF's `Conv1D` stores it, `[in, out]`, so `x @ w` needs no
/// transpose; weights may be f16 (faster on CPU for large batches) while activations stay f32.
#[derive(Debug, Clone)]
pub(super) struct Conv1D {
    weight: Tensor,
    bias: Tensor,
}

impl Conv1D {
    fn load(vb: VarBuilder, d_in: usize, d_out: usize) -> candle_core::Result<Self> {
        let weight = vb.get((d_in, d_out), "weight")?;
        let bias = vb.get(d_out, "bias")?.to_dtype(DType::F32)?;
        Ok(Self { weight, bias })
    }
}

impl Module for Conv1D {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let x = x.to_dtype(self.weight.dtype())?;
        x.matmul(&self.weight)?
            .to_dtype(DType::F32)?
            .broadcast_add(&self.bias)
    }
}

pub(super) fn layer_norm(vb: VarBuilder, size: usize, eps: f64) -> candle_core::Result<LayerNorm> {
    let weight = vb.get(size, "weight")?.to_dtype(DType::F32)?;
    let bias = vb.get(size, "bias")?.to_dtype(DType::F32)?;
    Ok(LayerNorm::new(weight, bias, eps))
}

#[derive(Debug, Clone)]
pub(super) struct Block {
    pub(super) ln_1: LayerNorm,
    pub(super) c_attn: Conv1D,
    pub(super) attn_proj: Conv1D,
    pub(super) ln_2: LayerNorm,
    pub(super) c_fc: Conv1D,
    pub(super) mlp_proj: Conv1D,
}

impl Block {
    pub(super) fn load(vb: VarBuilder, cfg: &Config) -> candle_core::Result<Self> {
        let c = cfg.n_embd;
        let eps = cfg.layer_norm_epsilon;
        Ok(Self {
            ln_1: layer_norm(vb.pp("ln_1"), c, eps)?,
            c_attn: Conv1D::load(vb.pp("attn.c_attn"), c, 3 * c)?,
            attn_proj: Conv1D::load(vb.pp("attn.c_proj"), c, c)?,
            ln_2: layer_norm(vb.pp("ln_2"), c, eps)?,
            c_fc: Conv1D::load(vb.pp("mlp.c_fc"), c, cfg.inner_dim())?,
            mlp_proj: Conv1D::load(vb.pp("mlp.c_proj"), cfg.inner_dim(), c)?,
        })
    }
}
