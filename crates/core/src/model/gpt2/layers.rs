//! The dense layers of a GPT-2 block, loaded under HF's weight names.

use candle_core::quantized::{GgmlDType, QMatMul, QTensor};
use candle_core::{DType, Module, Tensor};
use candle_nn::{LayerNorm, VarBuilder};

use super::gelu::FastGelu;
use super::int8::{Activation, Q8Matrix};
use super::Config;

/// A dense layer. Float weights are stored the way HF's `Conv1D` stores them, `[in, out]`, so
/// `x @ w` needs no transpose (f16 halves the bytes but candle's f16 matmul is slow at large
/// batches); quantized weights are stored `[out, in]` in blocks: q8_0 in the panels of
/// [`Q8Matrix`], other ggml formats as candle's `QMatMul`. Activations stay f32 either way.
#[derive(Debug, Clone)]
pub(super) struct Conv1D {
    weight: DenseWeight,
    bias: Tensor,
}

#[derive(Debug, Clone)]
enum DenseWeight {
    Float(Tensor),
    Quantized(QMatMul),
    /// With the bias, which the int8 product adds as it stores each output.
    Int8(Q8Matrix, Vec<f32>),
}

impl Conv1D {
    fn load(vb: VarBuilder, d_in: usize, d_out: usize) -> candle_core::Result<Self> {
        let weight = DenseWeight::Float(vb.get((d_in, d_out), "weight")?);
        let bias = vb.get(d_out, "bias")?.to_dtype(DType::F32)?;
        Ok(Self { weight, bias })
    }

    /// The same layer with ggml-quantized weights; a layer whose input width is not a whole
    /// number of the format's blocks stays as it is.
    pub(super) fn quantized(&self, format: GgmlDType) -> candle_core::Result<Self> {
        let DenseWeight::Float(weight) = &self.weight else {
            return Ok(self.clone());
        };
        let weight = match quantize_rows(&weight.t()?, format)? {
            Some(QuantizedRows::Int8(q)) => DenseWeight::Int8(q, self.bias.to_vec1::<f32>()?),
            Some(QuantizedRows::Ggml(q)) => DenseWeight::Quantized(q),
            None => self.weight.clone(),
        };
        Ok(Self {
            weight,
            bias: self.bias.clone(),
        })
    }
}

/// Weight rows quantized for a matmul: q8_0 by the int8 kernels here, other formats by candle.
pub(super) enum QuantizedRows {
    Int8(Q8Matrix),
    Ggml(QMatMul),
}

/// `rows` `[out, in]` quantized, or None when `in` is not a multiple of the format's block size.
pub(super) fn quantize_rows(
    rows: &Tensor,
    format: GgmlDType,
) -> candle_core::Result<Option<QuantizedRows>> {
    if !rows.dim(1)?.is_multiple_of(format.block_size()) {
        return Ok(None);
    }
    if format == GgmlDType::Q8_0 {
        return Ok(Q8Matrix::from_tensor(rows)?.map(QuantizedRows::Int8));
    }
    let rows = rows.to_dtype(DType::F32)?.contiguous()?;
    let q = QMatMul::from_qtensor(QTensor::quantize(&rows, format)?)?;
    Ok(Some(QuantizedRows::Ggml(q)))
}

impl Conv1D {
    /// The layer followed by `activation`, for inference: GELU is the vectorised one of
    /// [`FastGelu`], fused into the int8 product's stores when the weights are q8_0.
    pub(super) fn forward_then(
        &self,
        x: &Tensor,
        activation: Activation,
    ) -> candle_core::Result<Tensor> {
        if let DenseWeight::Int8(q, bias) = &self.weight {
            return q.forward(x, Some(bias), activation);
        }
        let y = self.forward(x)?;
        match activation {
            Activation::Identity => Ok(y),
            Activation::Gelu => y.apply_op1_no_bwd(&FastGelu),
        }
    }

    /// [`Conv1D::forward_then`] on plain rows (`d_in` wide each): the int8 product reads and
    /// writes them directly, other weights go through a tensor.
    pub(super) fn forward_rows(
        &self,
        xs: &[f32],
        d_in: usize,
        activation: Activation,
    ) -> candle_core::Result<Vec<f32>> {
        if let DenseWeight::Int8(q, bias) = &self.weight {
            return Ok(q.product(xs, Some(bias), activation));
        }
        let x = Tensor::from_slice(xs, (xs.len() / d_in, d_in), &candle_core::Device::Cpu)?;
        self.forward_then(&x, activation)?.flatten_all()?.to_vec1()
    }

    /// Bytes of int8 weights, or None when the product does not run on the int8 kernels.
    pub(super) fn int8_bytes(&self) -> Option<usize> {
        match &self.weight {
            DenseWeight::Int8(q, _) => Some(q.bytes()),
            _ => None,
        }
    }
}

impl Module for Conv1D {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let y = match &self.weight {
            DenseWeight::Float(w) => x.to_dtype(w.dtype())?.matmul(w)?.to_dtype(DType::F32)?,
            DenseWeight::Quantized(q) => q.forward(x)?,
            DenseWeight::Int8(q, bias) => return q.forward(x, Some(bias), Activation::Identity),
        };
        y.broadcast_add(&self.bias)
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
    fn layers(&self) -> [&Conv1D; 4] {
        [&self.c_attn, &self.attn_proj, &self.c_fc, &self.mlp_proj]
    }

    /// Bytes of the block's weights when every product runs on the int8 kernels (so on plain
    /// rows, with no candle op).
    pub(super) fn int8_bytes(&self) -> Option<usize> {
        self.layers().iter().map(|l| l.int8_bytes()).sum()
    }

    pub(super) fn quantized(&self, format: GgmlDType) -> candle_core::Result<Self> {
        Ok(Self {
            ln_1: self.ln_1.clone(),
            c_attn: self.c_attn.quantized(format)?,
            attn_proj: self.attn_proj.quantized(format)?,
            ln_2: self.ln_2.clone(),
            c_fc: self.c_fc.quantized(format)?,
            mlp_proj: self.mlp_proj.quantized(format)?,
        })
    }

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
