//! GPT-2 (the HF `GPT2LMHeadModel` layout) with a ragged, batched KV cache.
//!
//! One forward call takes any number of sequences, each contributing any number of new tokens
//! (a prompt being prefilled or a single decode token), so a serving engine can let sequences
//! join and leave a running batch between decode steps. The dense layers run once over all new
//! tokens of the batch; attention runs per sequence against that sequence's own cache, which is
//! why sequences of different lengths need no padding.

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{LayerNorm, VarBuilder};
use serde::{Deserialize, Serialize};

/// The fields of an HF GPT-2 `config.json` that the forward pass depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    pub vocab_size: usize,
    pub n_positions: usize,
    pub n_embd: usize,
    pub n_layer: usize,
    pub n_head: usize,
    #[serde(default)]
    pub n_inner: Option<usize>,
    #[serde(default = "default_activation")]
    pub activation_function: String,
    #[serde(default = "default_layer_norm_epsilon")]
    pub layer_norm_epsilon: f64,
    #[serde(default = "default_true")]
    pub tie_word_embeddings: bool,
    #[serde(default = "default_true")]
    pub scale_attn_weights: bool,
    /// Where plain LM generation stops (HF `generate` stops there too).
    #[serde(default)]
    pub eos_token_id: Option<u32>,
}

fn default_activation() -> String {
    "gelu_new".to_string()
}
fn default_layer_norm_epsilon() -> f64 {
    1e-5
}
fn default_true() -> bool {
    true
}

impl Config {
    /// GPT-2 small (124M) with the given vocabulary size.
    pub fn gpt2_small(vocab_size: usize) -> Self {
        Self::with_shape(vocab_size, 1024, 768, 12, 12)
    }

    pub fn with_shape(
        vocab_size: usize,
        n_positions: usize,
        n_embd: usize,
        n_layer: usize,
        n_head: usize,
    ) -> Self {
        Self {
            vocab_size,
            n_positions,
            n_embd,
            n_layer,
            n_head,
            n_inner: None,
            activation_function: default_activation(),
            layer_norm_epsilon: default_layer_norm_epsilon(),
            tie_word_embeddings: true,
            scale_attn_weights: true,
            eos_token_id: None,
        }
    }

    pub fn inner_dim(&self) -> usize {
        self.n_inner.unwrap_or(4 * self.n_embd)
    }

    pub fn head_dim(&self) -> usize {
        self.n_embd / self.n_head
    }

    pub fn validate(&self) -> Result<(), GptError> {
        let positive = [
            ("vocab_size", self.vocab_size),
            ("n_positions", self.n_positions),
            ("n_embd", self.n_embd),
            ("n_layer", self.n_layer),
            ("n_head", self.n_head),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(GptError::Config(format!("{name} must be positive")));
        }
        if !self.n_embd.is_multiple_of(self.n_head) {
            return Err(GptError::Config(format!(
                "n_embd {} is not divisible by n_head {}",
                self.n_embd, self.n_head
            )));
        }
        // HF's "gelu_new", "gelu_pytorch_tanh" and "gelu_fast" are all the tanh approximation.
        if !matches!(
            self.activation_function.as_str(),
            "gelu_new" | "gelu_pytorch_tanh" | "gelu_fast" | "gelu"
        ) {
            return Err(GptError::Config(format!(
                "activation_function {:?} is not supported (gelu_new, gelu)",
                self.activation_function
            )));
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum GptError {
    #[error("invalid GPT-2 config: {0}")]
    Config(String),
    #[error("token id {id} is outside the vocabulary of {vocab_size}")]
    TokenOutOfRange { id: u32, vocab_size: usize },
    #[error("sequence would reach {needed} positions, the model has {max}")]
    ContextOverflow { needed: usize, max: usize },
    #[error("a forward call needs at least one sequence with at least one new token")]
    EmptyBatch,
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// A dense layer stored the way HF's `Conv1D` stores it, `[in, out]`, so `x @ w` needs no
/// transpose; weights may be f16 (faster on CPU for large batches) while activations stay f32.
#[derive(Debug, Clone)]
struct Conv1D {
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

fn layer_norm(vb: VarBuilder, size: usize, eps: f64) -> candle_core::Result<LayerNorm> {
    let weight = vb.get(size, "weight")?.to_dtype(DType::F32)?;
    let bias = vb.get(size, "bias")?.to_dtype(DType::F32)?;
    Ok(LayerNorm::new(weight, bias, eps))
}

#[derive(Debug, Clone)]
struct Block {
    ln_1: LayerNorm,
    c_attn: Conv1D,
    attn_proj: Conv1D,
    ln_2: LayerNorm,
    c_fc: Conv1D,
    mlp_proj: Conv1D,
}

impl Block {
    fn load(vb: VarBuilder, cfg: &Config) -> candle_core::Result<Self> {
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

/// Keys and values of one layer of one sequence, `[len, n_embd]` row-major (heads side by side).
#[derive(Debug, Default)]
struct LayerCache {
    keys: Vec<f32>,
    values: Vec<f32>,
}

/// The attention cache of one sequence. Dropping it is how a sequence leaves the batch.
#[derive(Debug)]
pub struct KvCache {
    layers: Vec<LayerCache>,
    len: usize,
}

impl KvCache {
    /// Number of tokens already in the cache (the position of the next token).
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Forgets every token from position `len` on (a forward call overwrites what lies beyond).
    pub fn rewind(&mut self, len: usize) {
        self.len = self.len.min(len);
    }
}

/// One sequence's part of a forward call: its cache and the tokens that follow what it holds.
pub struct SequenceStep<'a> {
    pub cache: &'a mut KvCache,
    pub tokens: &'a [u32],
}

/// Which hidden states a forward call returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outputs {
    /// One row per sequence: the state after its last new token (what decoding needs).
    LastPerSequence,
    /// One row per new token, sequences one after the other (for scoring and training).
    AllPositions,
}

/// The LM head restricted to some vocabulary rows: logits for `ids` only, in that order.
#[derive(Debug, Clone)]
pub struct HeadRows {
    ids: Vec<u32>,
    weight_t: Tensor,
}

impl HeadRows {
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Logits `[rows, ids.len()]` for hidden states `[rows, n_embd]`.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor, GptError> {
        Ok(hidden.matmul(&self.weight_t)?)
    }
}

#[derive(Debug, Clone)]
pub struct Gpt2 {
    wte: Tensor,
    wpe: Tensor,
    blocks: Vec<Block>,
    ln_f: LayerNorm,
    /// `[n_embd, vocab]`: the (tied or separate) output embedding, transposed once at load.
    lm_head_t: Tensor,
    config: Config,
    device: Device,
}

impl Gpt2 {
    /// Loads weights named as in an HF checkpoint, with or without the `transformer.` prefix
    /// (the attention-mask buffers `attn.bias` / `attn.masked_bias` are simply never read).
    pub fn load(vb: VarBuilder, cfg: &Config) -> Result<Self, GptError> {
        cfg.validate()?;
        let device = vb.device().clone();
        let body = if vb.contains_tensor("transformer.wte.weight") {
            vb.pp("transformer")
        } else {
            vb.clone()
        };
        let wte = body
            .get((cfg.vocab_size, cfg.n_embd), "wte.weight")?
            .to_dtype(DType::F32)?;
        let wpe = body
            .get((cfg.n_positions, cfg.n_embd), "wpe.weight")?
            .to_dtype(DType::F32)?;
        let blocks = (0..cfg.n_layer)
            .map(|i| Block::load(body.pp(format!("h.{i}")), cfg))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let ln_f = layer_norm(body.pp("ln_f"), cfg.n_embd, cfg.layer_norm_epsilon)?;
        let lm_head = if !cfg.tie_word_embeddings && vb.contains_tensor("lm_head.weight") {
            vb.get((cfg.vocab_size, cfg.n_embd), "lm_head.weight")?
                .to_dtype(DType::F32)?
        } else {
            wte.clone()
        };
        let lm_head_t = lm_head.t()?.contiguous()?;
        Ok(Self {
            wte,
            wpe,
            blocks,
            ln_f,
            lm_head_t,
            config: cfg.clone(),
            device,
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn new_cache(&self) -> KvCache {
        KvCache {
            layers: (0..self.config.n_layer)
                .map(|_| LayerCache::default())
                .collect(),
            len: 0,
        }
    }

    /// Runs the new tokens of every sequence through the model, appending them to the caches,
    /// and returns final-layer-norm hidden states as chosen by `outputs`.
    pub fn forward(
        &self,
        batch: &mut [SequenceStep<'_>],
        outputs: Outputs,
    ) -> Result<Tensor, GptError> {
        self.validate_batch(batch)?;
        let mut hidden = self.embed(batch)?;
        for (layer, block) in self.blocks.iter().enumerate() {
            hidden = self.block_forward(block, layer, &hidden, batch)?;
        }
        for step in batch.iter_mut() {
            step.cache.len += step.tokens.len();
        }
        let hidden = match outputs {
            Outputs::AllPositions => hidden,
            Outputs::LastPerSequence => {
                let mut last = Vec::with_capacity(batch.len());
                let mut end = 0u32;
                for step in batch.iter() {
                    end += step.tokens.len() as u32;
                    last.push(end - 1);
                }
                let index = Tensor::new(last, &self.device)?;
                hidden.index_select(&index, 0)?
            }
        };
        Ok(self.ln_f.forward(&hidden)?)
    }

    /// Full-vocabulary logits `[rows, vocab]` for hidden states `[rows, n_embd]`.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor, GptError> {
        Ok(hidden.matmul(&self.lm_head_t)?)
    }

    /// Prepares a head over a subset of the vocabulary; build it once per legal-token set.
    pub fn head_rows(&self, ids: &[u32]) -> Result<HeadRows, GptError> {
        self.check_tokens(ids)?;
        let index = Tensor::new(ids, &self.device)?;
        let weight_t = self.lm_head_t.index_select(&index, 1)?.contiguous()?;
        Ok(HeadRows {
            ids: ids.to_vec(),
            weight_t,
        })
    }

    fn check_tokens(&self, ids: &[u32]) -> Result<(), GptError> {
        let vocab_size = self.config.vocab_size;
        match ids.iter().find(|&&id| id as usize >= vocab_size) {
            Some(&id) => Err(GptError::TokenOutOfRange { id, vocab_size }),
            None => Ok(()),
        }
    }

    fn validate_batch(&self, batch: &[SequenceStep<'_>]) -> Result<(), GptError> {
        if batch.is_empty() || batch.iter().any(|s| s.tokens.is_empty()) {
            return Err(GptError::EmptyBatch);
        }
        for step in batch {
            self.check_tokens(step.tokens)?;
            let needed = step.cache.len + step.tokens.len();
            if needed > self.config.n_positions {
                return Err(GptError::ContextOverflow {
                    needed,
                    max: self.config.n_positions,
                });
            }
        }
        Ok(())
    }

    fn embed(&self, batch: &[SequenceStep<'_>]) -> candle_core::Result<Tensor> {
        let mut tokens = Vec::new();
        let mut positions = Vec::new();
        for step in batch {
            tokens.extend_from_slice(step.tokens);
            let start = step.cache.len as u32;
            positions.extend(start..start + step.tokens.len() as u32);
        }
        let tokens = Tensor::new(tokens, &self.device)?;
        let positions = Tensor::new(positions, &self.device)?;
        self.wte
            .index_select(&tokens, 0)?
            .add(&self.wpe.index_select(&positions, 0)?)
    }

    fn block_forward(
        &self,
        block: &Block,
        layer: usize,
        hidden: &Tensor,
        batch: &mut [SequenceStep<'_>],
    ) -> candle_core::Result<Tensor> {
        let qkv = block.c_attn.forward(&block.ln_1.forward(hidden)?)?;
        let attended = self.attention(&qkv, layer, batch)?;
        let hidden = (hidden + block.attn_proj.forward(&attended)?)?;
        let mlp = block
            .mlp_proj
            .forward(&block.c_fc.forward(&block.ln_2.forward(&hidden)?)?.gelu()?)?;
        hidden + mlp
    }

    /// Attention of every sequence's new tokens over its cached and new keys. The arithmetic is
    /// tiny next to the dense layers (one query row per decoding sequence), so it runs on plain
    /// slices: as candle ops it would be ~20 small tensor ops per sequence and layer, whose
    /// overhead dominated large batches.
    fn attention(
        &self,
        qkv: &Tensor,
        layer: usize,
        batch: &mut [SequenceStep<'_>],
    ) -> candle_core::Result<Tensor> {
        let cfg = &self.config;
        let c = cfg.n_embd;
        let rows = qkv.dim(0)?;
        let qkv = qkv.flatten_all()?.to_vec1::<f32>()?;
        let scale = if cfg.scale_attn_weights {
            1.0 / (cfg.head_dim() as f32).sqrt()
        } else {
            1.0
        };
        let mut out = vec![0f32; rows * c];
        let mut row = 0;
        for step in batch.iter_mut() {
            let past = step.cache.len;
            let cache = &mut step.cache.layers[layer];
            cache.keys.truncate(past * c);
            cache.values.truncate(past * c);
            for r in row..row + step.tokens.len() {
                let base = r * 3 * c;
                cache.keys.extend_from_slice(&qkv[base + c..base + 2 * c]);
                cache
                    .values
                    .extend_from_slice(&qkv[base + 2 * c..base + 3 * c]);
            }
            for i in 0..step.tokens.len() {
                let r = row + i;
                let query = &qkv[r * 3 * c..r * 3 * c + c];
                attend(
                    cfg,
                    query,
                    cache,
                    past + i + 1,
                    scale,
                    &mut out[r * c..(r + 1) * c],
                );
            }
            row += step.tokens.len();
        }
        Tensor::from_vec(out, (rows, c), &self.device)
    }
}

// ---------------------------------------------------------------------------------------------
// Training forward (dense, differentiable).
// ---------------------------------------------------------------------------------------------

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
            hidden.matmul(&self.lm_head_t)?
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

/// Softmax attention of one query row (all heads) over the first `visible` cached positions.
fn attend(
    cfg: &Config,
    query: &[f32],
    cache: &LayerCache,
    visible: usize,
    scale: f32,
    out: &mut [f32],
) {
    let (c, d) = (cfg.n_embd, cfg.head_dim());
    let mut scores = vec![0f32; visible];
    for h in 0..cfg.n_head {
        let q = &query[h * d..(h + 1) * d];
        let mut max = f32::NEG_INFINITY;
        for (t, score) in scores.iter_mut().enumerate() {
            let k = &cache.keys[t * c + h * d..t * c + (h + 1) * d];
            *score = dot(q, k) * scale;
            max = max.max(*score);
        }
        let mut total = 0.0;
        for score in scores.iter_mut() {
            *score = (*score - max).exp();
            total += *score;
        }
        let o = &mut out[h * d..(h + 1) * d];
        for (t, &p) in scores.iter().enumerate() {
            let v = &cache.values[t * c + h * d..t * c + (h + 1) * d];
            let w = p / total;
            for (acc, &x) in o.iter_mut().zip(v) {
                *acc += w * x;
            }
        }
    }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Eight partial sums let the compiler vectorise without reassociating one long chain.
    let mut acc = [0f32; 8];
    let chunks = a.len() / 8 * 8;
    for (ca, cb) in a[..chunks].chunks_exact(8).zip(b[..chunks].chunks_exact(8)) {
        for j in 0..8 {
            acc[j] += ca[j] * cb[j];
        }
    }
    let tail: f32 = a[chunks..]
        .iter()
        .zip(&b[chunks..])
        .map(|(x, y)| x * y)
        .sum();
    acc.iter().sum::<f32>() + tail
}

/// Loads an HF GPT-2 directory (`config.json` + `model.safetensors`).
pub fn load_hf_dir(dir: &std::path::Path, device: &Device) -> anyhow::Result<Gpt2> {
    use anyhow::Context;
    let config_path = dir.join("config.json");
    let text = std::fs::read_to_string(&config_path)
        .with_context(|| format!("reading {}", config_path.display()))?;
    let config: Config = serde_json::from_str(&text)
        .with_context(|| format!("parsing {}", config_path.display()))?;
    let weights = dir.join("model.safetensors");
    if !weights.is_file() {
        anyhow::bail!("{}: file not found", weights.display());
    }
    // SAFETY: the file is memory-mapped read-only and not modified while the model is alive.
    let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights], DType::F32, device)? };
    Gpt2::load(vb, &config).with_context(|| format!("loading {}", weights.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::fixtures_dir;
    use candle_core::D;

    fn tiny() -> Option<(Gpt2, std::collections::HashMap<String, Tensor>)> {
        let dir = fixtures_dir()?.join("hf_gpt2_tiny");
        let model = load_hf_dir(&dir, &Device::Cpu).unwrap();
        let io = candle_core::safetensors::load(dir.join("io.safetensors"), &Device::Cpu).unwrap();
        Some((model, io))
    }

    fn ids(io: &std::collections::HashMap<String, Tensor>, key: &str) -> Vec<u32> {
        io[key]
            .to_dtype(DType::I64)
            .unwrap()
            .to_vec1::<i64>()
            .unwrap()
            .into_iter()
            .map(|x| x as u32)
            .collect()
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    fn greedy(model: &Gpt2, prompts: &[Vec<u32>], steps: usize) -> Vec<Vec<u32>> {
        let mut caches: Vec<KvCache> = prompts.iter().map(|_| model.new_cache()).collect();
        let mut next: Vec<Vec<u32>> = prompts.to_vec();
        let mut out = vec![Vec::new(); prompts.len()];
        for _ in 0..steps {
            let mut batch: Vec<SequenceStep> = caches
                .iter_mut()
                .zip(&next)
                .map(|(cache, tokens)| SequenceStep { cache, tokens })
                .collect();
            let hidden = model.forward(&mut batch, Outputs::LastPerSequence).unwrap();
            let logits = model.logits(&hidden).unwrap();
            let argmax = logits.argmax(D::Minus1).unwrap().to_vec1::<u32>().unwrap();
            for (i, id) in argmax.into_iter().enumerate() {
                out[i].push(id);
                next[i] = vec![id];
            }
        }
        out
    }

    #[test]
    fn logits_match_hf_for_every_position() {
        let Some((model, io)) = tiny() else { return };
        for seq in ["seq0", "seq1"] {
            let tokens = ids(&io, &format!("{seq}_ids"));
            let mut cache = model.new_cache();
            let mut batch = [SequenceStep {
                cache: &mut cache,
                tokens: &tokens,
            }];
            let hidden = model.forward(&mut batch, Outputs::AllPositions).unwrap();
            let logits = model.logits(&hidden).unwrap();
            let diff = max_abs_diff(&logits, &io[&format!("{seq}_logits")]);
            assert!(diff < 1e-4, "{seq}: max logit difference {diff}");
        }
    }

    #[test]
    fn greedy_tokens_match_hf_alone_and_batched() {
        let Some((model, io)) = tiny() else { return };
        let prompts = vec![ids(&io, "seq0_ids"), ids(&io, "seq1_ids")];
        let expected = vec![ids(&io, "seq0_greedy16"), ids(&io, "seq1_greedy16")];
        for (prompt, want) in prompts.iter().zip(&expected) {
            assert_eq!(&greedy(&model, std::slice::from_ref(prompt), 16)[0], want);
        }
        assert_eq!(greedy(&model, &prompts, 16), expected);
    }

    #[test]
    fn sequences_can_join_a_running_batch() {
        let Some((model, io)) = tiny() else { return };
        let (p0, p1) = (ids(&io, "seq0_ids"), ids(&io, "seq1_ids"));
        // seq0 decodes alone for 3 steps, then seq1's prefill joins seq0's 4th decode step.
        let mut c0 = model.new_cache();
        let mut c1 = model.new_cache();
        let mut next0 = p0.clone();
        let mut got0 = Vec::new();
        for _ in 0..3 {
            let mut batch = [SequenceStep {
                cache: &mut c0,
                tokens: &next0,
            }];
            let h = model.forward(&mut batch, Outputs::LastPerSequence).unwrap();
            let id = model
                .logits(&h)
                .unwrap()
                .argmax(D::Minus1)
                .unwrap()
                .to_vec1::<u32>()
                .unwrap()[0];
            got0.push(id);
            next0 = vec![id];
        }
        let mut batch = [
            SequenceStep {
                cache: &mut c0,
                tokens: &next0,
            },
            SequenceStep {
                cache: &mut c1,
                tokens: &p1,
            },
        ];
        let h = model.forward(&mut batch, Outputs::LastPerSequence).unwrap();
        let ids_now = model
            .logits(&h)
            .unwrap()
            .argmax(D::Minus1)
            .unwrap()
            .to_vec1::<u32>()
            .unwrap();
        got0.push(ids_now[0]);
        assert_eq!(got0, ids(&io, "seq0_greedy16")[..4]);
        assert_eq!(ids_now[1], ids(&io, "seq1_greedy16")[0]);
    }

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

    #[test]
    fn bad_batches_are_errors() {
        let Some((model, _)) = tiny() else { return };
        let mut cache = model.new_cache();
        let mut empty = [SequenceStep {
            cache: &mut cache,
            tokens: &[],
        }];
        assert!(matches!(
            model.forward(&mut empty, Outputs::LastPerSequence),
            Err(GptError::EmptyBatch)
        ));
        let mut cache = model.new_cache();
        let mut oov = [SequenceStep {
            cache: &mut cache,
            tokens: &[51694],
        }];
        assert!(matches!(
            model.forward(&mut oov, Outputs::LastPerSequence),
            Err(GptError::TokenOutOfRange { .. })
        ));
        let long = vec![1u32; 129];
        let mut cache = model.new_cache();
        let mut overflow = [SequenceStep {
            cache: &mut cache,
            tokens: &long,
        }];
        assert!(matches!(
            model.forward(&mut overflow, Outputs::LastPerSequence),
            Err(GptError::ContextOverflow { .. })
        ));
        // A failed call leaves the cache usable.
        assert_eq!(cache.len(), 0);
    }
}
