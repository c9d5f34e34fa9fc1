//! The dense, differentiable full-sequence forward used for training: no cache, a causal mask
//! and layer norms built from candle ops, so gradients reach every weight.

use candle_core::{DType, Module, Tensor};
use candle_nn::LayerNorm;

use super::{Gpt2, GptError};

impl Gpt2 {
    /// Full-sequence forward for training: token ids `[batch, time]` (u32, every sequence
    /// starting at position 0) -> logits `[batch, time, vocab]`, with a causal mask built from
    /// candle ops, so that gradients reach the weights when the model was loaded from a
    /// `VarBuilder::from_varmap`. No cache is read or written.
    ///
    /// With tied embeddings the head reads `wte` itself, so in-place optimiser updates of the
    /// embedding are seen by the next call; an untied `lm_head` is the copy made at load time
    /// (reload the model after updating it).
    pub fn forward_dense(&self, tokens: &Tensor) -> Result<Tensor, GptError> {
        let cfg = &self.config;
        let (b, t) = match tokens.dims() {
            &[b, t] if b > 0 && t > 0 => (b, t),
            _ => return Err(GptError::EmptyBatch),
        };
        if t > cfg.n_positions {
            return Err(GptError::ContextOverflow {
                needed: t,
                max: cfg.n_positions,
            });
        }
        let flat = tokens.flatten_all()?.to_dtype(DType::U32)?;
        self.check_tokens(&flat.to_vec1::<u32>()?)?;
        let c = cfg.n_embd;
        let (nh, hd) = (cfg.n_head, cfg.head_dim());
        let positions = self.wpe.narrow(0, 0, t)?;
        let mut hidden = self
            .wte
            .index_select(&flat, 0)?
            .reshape((b, t, c))?
            .broadcast_add(&positions)?
            .reshape((b * t, c))?;
        let mask: Vec<f32> = (0..t)
            .flat_map(|i| (0..t).map(move |j| if j <= i { 0.0 } else { -1e9 }))
            .collect();
        let mask = Tensor::from_vec(mask, (1, 1, t, t), &self.device)?;
        let scale = if cfg.scale_attn_weights {
            1.0 / (hd as f64).sqrt()
        } else {
            1.0
        };
        let heads = |x: Tensor| -> candle_core::Result<Tensor> {
            x.reshape((b, t, nh, hd))?.transpose(1, 2)?.contiguous()
        };
        for block in &self.blocks {
            let qkv = block.c_attn.forward(&dense_layer_norm(
                &block.ln_1,
                &hidden,
                cfg.layer_norm_epsilon,
            )?)?;
            let q = heads(qkv.narrow(1, 0, c)?)?;
            let k = heads(qkv.narrow(1, c, c)?)?;
            let v = heads(qkv.narrow(1, 2 * c, c)?)?;
            let scores =
                (q.matmul(&k.transpose(2, 3)?.contiguous()?)? * scale)?.broadcast_add(&mask)?;
            let probs = candle_nn::ops::softmax(&scores, candle_core::D::Minus1)?;
            let attended = probs
                .matmul(&v)?
                .transpose(1, 2)?
                .contiguous()?
                .reshape((b * t, c))?;
            hidden = (hidden + block.attn_proj.forward(&attended)?)?;
            let mlp = block.mlp_proj.forward(
                &block
                    .c_fc
                    .forward(&dense_layer_norm(
                        &block.ln_2,
                        &hidden,
                        cfg.layer_norm_epsilon,
                    )?)?
                    .gelu()?,
            )?;
            hidden = (hidden + mlp)?;
        }
        let hidden = dense_layer_norm(&self.ln_f, &hidden, cfg.layer_norm_epsilon)?;
        let logits = if cfg.tie_word_embeddings {
            hidden.matmul(&self.wte.t()?)?
        } else {
            hidden.matmul(&self.lm_head.t()?)?
        };
        Ok(logits.reshape((b, t, cfg.vocab_size))?)
    }
}

/// Layer norm from basic candle ops. `candle_nn::LayerNorm::forward` takes a fused kernel for
/// contiguous input that records no backward op, so gradients would stop there; this computes
/// the same values differentiably (used by [`Gpt2::forward_dense`] only).
fn dense_layer_norm(ln: &LayerNorm, x: &Tensor, eps: f64) -> candle_core::Result<Tensor> {
    let mean = x.mean_keepdim(candle_core::D::Minus1)?;
    let centred = x.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(candle_core::D::Minus1)?;
    let normed = centred.broadcast_div(&(var + eps)?.sqrt()?)?;
    let scaled = normed.broadcast_mul(ln.weight())?;
    match ln.bias() {
        Some(bias) => scaled.broadcast_add(bias),
        None => Ok(scaled),
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;
    use candle_nn::VarBuilder;

    use super::*;
    use crate::model::gpt2::testing::max_abs_diff;
    use crate::model::gpt2::{Config, Outputs, SequenceStep};

    #[test]
    fn forward_dense_matches_the_cached_forward() {
        let cfg = Config::with_shape(97, 32, 48, 2, 4);
        let varmap = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = Gpt2::load(vb, &cfg).unwrap();
        // `VarBuilder::get` initialises a VarMap with zeros: give every weight random values.
        for (name, var) in varmap.data().lock().unwrap().iter() {
            let noise = Tensor::randn(0f32, 0.3, var.dims(), &Device::Cpu).unwrap();
            let value = if name.contains("ln_") && name.ends_with("weight") {
                (noise + 1.0).unwrap()
            } else {
                noise
            };
            var.set(&value).unwrap();
        }
        let model = Gpt2::load(
            VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
            model.config(),
        )
        .unwrap();
        let seqs: [Vec<u32>; 2] = [
            (0..11).map(|i| (i * 7 + 3) % 97).collect(),
            (0..11).map(|i| (i * 13 + 5) % 97).collect(),
        ];
        let flat: Vec<u32> = seqs.iter().flatten().copied().collect();
        let tokens = Tensor::from_vec(flat, (2, 11), &Device::Cpu).unwrap();
        let dense = model.forward_dense(&tokens).unwrap();
        assert_eq!(dense.dims(), &[2, 11, 97]);
        for (i, seq) in seqs.iter().enumerate() {
            let mut cache = model.new_cache();
            let mut batch = [SequenceStep {
                cache: &mut cache,
                tokens: seq,
            }];
            let hidden = model.forward(&mut batch, Outputs::AllPositions).unwrap();
            let cached = model.logits(&hidden).unwrap();
            let diff = max_abs_diff(&dense.get(i).unwrap(), &cached);
            assert!(diff < 1e-4, "sequence {i}: max logit difference {diff}");
        }
        assert!(model
            .forward_dense(&Tensor::from_vec(vec![97u32], (1, 1), &Device::Cpu).unwrap())
            .is_err());
        let long = Tensor::zeros((1, 33), DType::U32, &Device::Cpu).unwrap();
        assert!(matches!(
            model.forward_dense(&long),
            Err(GptError::ContextOverflow { .. })
        ));
    }
}
