//! Where each named parameter of the GPT-2 lives in one flat f32 buffer. The names are the
//! checkpoint's (`motionglot_core::model::gpt2::Gpt2::load` reads them); shapes follow HF's
//! `Conv1D`, `[in, out]`, so a dense layer is `x @ w + b` on row-major buffers.

use std::collections::HashMap;
use std::ops::Range;

use anyhow::Context;
use candle_core::{Device, Tensor};

use motionglot_core::model::gpt2::Config;

/// One named tensor of the flat buffer.
#[derive(Debug, Clone)]
pub struct Entry {
    pub name: String,
    pub shape: Vec<usize>,
    pub offset: usize,
}

impl Entry {
    pub fn range(&self) -> Range<usize> {
        self.offset..self.offset + self.shape.iter().product::<usize>()
    }
}

/// Offsets of one transformer block's parameters.
#[derive(Debug, Clone, Copy)]
pub struct BlockOffsets {
    pub ln_1_weight: usize,
    pub ln_1_bias: usize,
    pub attn_weight: usize,
    pub attn_bias: usize,
    pub attn_proj_weight: usize,
    pub attn_proj_bias: usize,
    pub ln_2_weight: usize,
    pub ln_2_bias: usize,
    pub fc_weight: usize,
    pub fc_bias: usize,
    pub mlp_proj_weight: usize,
    pub mlp_proj_bias: usize,
}

/// The model's dimensions and the offsets of every parameter.
#[derive(Debug, Clone)]
pub struct Layout {
    pub vocab: usize,
    pub positions: usize,
    pub embd: usize,
    pub inner: usize,
    pub heads: usize,
    pub eps: f32,
    pub attention_scale: f32,
    pub wte: usize,
    pub wpe: usize,
    pub blocks: Vec<BlockOffsets>,
    pub ln_f_weight: usize,
    pub ln_f_bias: usize,
    entries: Vec<Entry>,
    len: usize,
}

impl Layout {
    /// The layout of `cfg`, which must tie the LM head to the token embedding (every bundle
    /// this project trains does) and use the tanh GELU.
    pub fn new(cfg: &Config) -> anyhow::Result<Self> {
        cfg.validate()?;
        if !cfg.tie_word_embeddings {
            anyhow::bail!("the trainer supports tied word embeddings only");
        }
        if cfg.activation_function == "gelu" {
            anyhow::bail!("the trainer implements the tanh GELU (gelu_new) only");
        }
        let (c, inner) = (cfg.n_embd, cfg.inner_dim());
        let mut builder = Builder::default();
        let wte = builder.push("wte.weight", &[cfg.vocab_size, c]);
        let wpe = builder.push("wpe.weight", &[cfg.n_positions, c]);
        let blocks = (0..cfg.n_layer)
            .map(|i| {
                let mut at =
                    |suffix: &str, shape: &[usize]| builder.push(&format!("h.{i}.{suffix}"), shape);
                BlockOffsets {
                    ln_1_weight: at("ln_1.weight", &[c]),
                    ln_1_bias: at("ln_1.bias", &[c]),
                    attn_weight: at("attn.c_attn.weight", &[c, 3 * c]),
                    attn_bias: at("attn.c_attn.bias", &[3 * c]),
                    attn_proj_weight: at("attn.c_proj.weight", &[c, c]),
                    attn_proj_bias: at("attn.c_proj.bias", &[c]),
                    ln_2_weight: at("ln_2.weight", &[c]),
                    ln_2_bias: at("ln_2.bias", &[c]),
                    fc_weight: at("mlp.c_fc.weight", &[c, inner]),
                    fc_bias: at("mlp.c_fc.bias", &[inner]),
                    mlp_proj_weight: at("mlp.c_proj.weight", &[inner, c]),
                    mlp_proj_bias: at("mlp.c_proj.bias", &[c]),
                }
            })
            .collect();
        let ln_f_weight = builder.push("ln_f.weight", &[c]);
        let ln_f_bias = builder.push("ln_f.bias", &[c]);
        let attention_scale = if cfg.scale_attn_weights {
            1.0 / (cfg.head_dim() as f32).sqrt()
        } else {
            1.0
        };
        Ok(Self {
            vocab: cfg.vocab_size,
            positions: cfg.n_positions,
            embd: c,
            inner,
            heads: cfg.n_head,
            eps: cfg.layer_norm_epsilon as f32,
            attention_scale,
            wte,
            wpe,
            blocks,
            ln_f_weight,
            ln_f_bias,
            entries: builder.entries,
            len: builder.len,
        })
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn head_dim(&self) -> usize {
        self.embd / self.heads
    }

    /// The attention shape of a batch of `batch` sequences of `time` positions.
    pub fn attention_shape(&self, batch: usize, time: usize) -> super::attention::Shape {
        super::attention::Shape {
            batch,
            time,
            heads: self.heads,
            head_dim: self.head_dim(),
            scale: self.attention_scale,
        }
    }

    /// Every tensor, sorted by name (the order in which the seeded initialisation draws).
    pub fn entries_by_name(&self) -> Vec<&Entry> {
        let mut sorted: Vec<&Entry> = self.entries.iter().collect();
        sorted.sort_by(|a, b| a.name.cmp(&b.name));
        sorted
    }

    pub fn entry(&self, name: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The named tensors of `flat` (parameters, or anything laid out like them).
    pub fn tensors(&self, flat: &[f32]) -> anyhow::Result<HashMap<String, Tensor>> {
        self.entries
            .iter()
            .map(|e| {
                let values = flat[e.range()].to_vec();
                Ok((
                    e.name.clone(),
                    Tensor::from_vec(values, e.shape.as_slice(), &Device::Cpu)?,
                ))
            })
            .collect()
    }

    /// The flat buffer of the named `tensors`, which must hold every parameter in its shape
    /// (extra tensors are ignored); `what` names the source in errors.
    pub fn flatten(
        &self,
        tensors: &HashMap<String, Tensor>,
        what: &str,
    ) -> anyhow::Result<Vec<f32>> {
        let mut flat = vec![0f32; self.len];
        for e in &self.entries {
            let value = tensors
                .get(&e.name)
                .with_context(|| format!("{what}: tensor {} is missing", e.name))?;
            if value.dims() != e.shape.as_slice() {
                anyhow::bail!(
                    "{what}: tensor {} has shape {:?}, the model expects {:?}",
                    e.name,
                    value.dims(),
                    e.shape
                );
            }
            let values = value
                .to_dtype(candle_core::DType::F32)?
                .flatten_all()?
                .to_vec1::<f32>()?;
            flat[e.range()].copy_from_slice(&values);
        }
        Ok(flat)
    }
}

#[derive(Default)]
struct Builder {
    entries: Vec<Entry>,
    len: usize,
}

impl Builder {
    fn push(&mut self, name: &str, shape: &[usize]) -> usize {
        let offset = self.len;
        self.len += shape.iter().product::<usize>();
        self.entries.push(Entry {
            name: name.to_string(),
            shape: shape.to_vec(),
            offset,
        });
        offset
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::{VarBuilder, VarMap};
    use motionglot_core::model::gpt2::Gpt2;

    #[test]
    fn names_and_shapes_are_those_the_model_loads() {
        let cfg = Config::with_shape(50, 16, 24, 2, 3);
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
        Gpt2::load(vb, &cfg).unwrap();
        let layout = Layout::new(&cfg).unwrap();
        let vars = varmap.data().lock().unwrap();
        assert_eq!(vars.len(), layout.entries_by_name().len());
        let mut total = 0;
        for e in layout.entries_by_name() {
            let var = vars.get(&e.name).unwrap_or_else(|| panic!("{}", e.name));
            assert_eq!(var.dims(), e.shape.as_slice(), "{}", e.name);
            total += var.elem_count();
        }
        assert_eq!(total, layout.len());
        let flat: Vec<f32> = (0..layout.len()).map(|i| i as f32).collect();
        let back = layout
            .flatten(&layout.tensors(&flat).unwrap(), "test")
            .unwrap();
        assert_eq!(back, flat);
    }
}
