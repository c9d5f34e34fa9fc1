//! The LM head restricted to a subset of the vocabulary, for constrained decoding.

use candle_core::Tensor;

use super::GptError;

/// The LM head restricted to some vocabulary rows: logits for `ids` only, in that order.
#[derive(Debug, Clone)]
pub struct HeadRows {
    ids: Vec<u32>,
    weight_t: Tensor,
}

impl HeadRows {
    /// The columns `ids` of the transposed head `[n_embd, vocab]` (ids already checked).
    pub(super) fn select(lm_head_t: &Tensor, ids: &[u32]) -> candle_core::Result<Self> {
        let index = Tensor::new(ids, lm_head_t.device())?;
        let weight_t = lm_head_t.index_select(&index, 1)?.contiguous()?;
        Ok(Self {
            ids: ids.to_vec(),
            weight_t,
        })
    }

    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Logits `[rows, ids.len()]` for hidden states `[rows, n_embd]`.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor, GptError> {
        Ok(hidden.matmul(&self.weight_t)?)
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
