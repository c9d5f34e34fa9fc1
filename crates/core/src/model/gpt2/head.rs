//! The LM head restricted to a subset of the vocabulary, for constrained decoding.

use candle_core::quantized::{GgmlDType, QMatMul};
use candle_core::{Module, Tensor};

use super::int8::{Activation, Q8Matrix};
use super::layers::{quantize_rows, QuantizedRows};
use super::GptError;

/// An output projection to vocabulary logits: the whole head or some of its rows.
#[derive(Debug, Clone)]
pub(super) enum Projection {
    /// `[n_embd, rows]`, transposed once so that `hidden @ w` needs no transpose.
    Float(Tensor),
    /// `[rows, n_embd]` in ggml blocks.
    Quantized(QMatMul),
    /// `[rows, n_embd]` in q8_0 panels.
    Int8(Q8Matrix),
}

impl Projection {
    /// The head over `rows` `[vocab rows, n_embd]`, quantized when a format is given and the
    /// width allows it.
    pub(super) fn new(rows: &Tensor, format: Option<GgmlDType>) -> candle_core::Result<Self> {
        if let Some(format) = format {
            match quantize_rows(rows, format)? {
                Some(QuantizedRows::Int8(q)) => return Ok(Projection::Int8(q)),
                Some(QuantizedRows::Ggml(q)) => return Ok(Projection::Quantized(q)),
                None => {}
            }
        }
        Ok(Projection::Float(rows.t()?.contiguous()?))
    }

    pub(super) fn logits(&self, hidden: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            Projection::Float(w) => hidden.matmul(w),
            Projection::Quantized(q) => q.forward(hidden),
            Projection::Int8(q) => q.forward(hidden, None, Activation::Identity),
        }
    }
}

/// The LM head restricted to some vocabulary rows: logits for `ids` only, in that order.
#[derive(Debug, Clone)]
pub struct HeadRows {
    ids: Vec<u32>,
    projection: Projection,
}

impl HeadRows {
    /// The rows `ids` of the head `[vocab, n_embd]` (ids already checked).
    pub(super) fn select(
        lm_head: &Tensor,
        ids: &[u32],
        format: Option<GgmlDType>,
    ) -> candle_core::Result<Self> {
        let index = Tensor::new(ids, lm_head.device())?;
        let rows = lm_head.index_select(&index, 0)?;
        Ok(Self {
            ids: ids.to_vec(),
            projection: Projection::new(&rows, format)?,
        })
    }

    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Logits `[rows, ids.len()]` for hidden states `[rows, n_embd]`.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor, GptError> {
        Ok(self.projection.logits(hidden)?)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use crate::model::gpt2::testing::{ids, max_abs_diff, tiny};
    use crate::model::gpt2::{Outputs, SequenceStep};

    #[test]
    fn head_rows_equal_the_matching_full_logits() {
        let Some((model, io)) = tiny() else { return };
        let tokens = ids(&io, "seq1_ids");
        let mut cache = model.new_cache();
        let mut batch = [SequenceStep {
            cache: &mut cache,
            tokens: &tokens,
        }];
        let hidden = model.forward(&mut batch, Outputs::LastPerSequence).unwrap();
        let rows: Vec<u32> = (50769..50897).chain([51688, 51693]).collect();
        let subset = model.head_rows(&rows).unwrap().logits(&hidden).unwrap();
        let full = model.logits(&hidden).unwrap();
        let index = Tensor::new(rows.as_slice(), &Device::Cpu).unwrap();
        let expected = full.index_select(&index, 1).unwrap();
        assert!(max_abs_diff(&subset, &expected) < 1e-5);
    }
}
