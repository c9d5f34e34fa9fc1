//! GPT-2 (the HF `GPT2LMHeadModel` layout) with a ragged, batched KV cache.
//!
//! One forward call takes any number of sequences, each contributing any number of new tokens
//! (a prompt being prefilled or a single decode token), so a serving engine can let sequences
//! join and leave a running batch between decode steps. The dense layers run once over all new
//! tokens of the batch (or of each thread's part of it, for a small int8 model); attention runs
//! per sequence against that sequence's own cache, which is why sequences of different lengths
//! need no padding.
//!
//! The shape follows candle-transformers: a [`Config`] mirroring the HF config, [`Gpt2::load`]
//! and [`Gpt2::forward`] here; the submodules hold the layers (`layers`), the element-wise
//! steps on plain rows (`rows`), the ragged KV cache with its slice-based attention
//! (`attention`), the int8 products (`int8`), the thread sharing (`parallel`), the
//! vocabulary-subset head (`head`) and the dense, differentiable forward used for training
//! (`dense`).

mod attention;
mod dense;
mod gelu;
mod head;
mod int8;
mod layers;
mod parallel;
mod rows;

use candle_core::{DType, Device, Tensor};
use candle_nn::{LayerNorm, VarBuilder};
use serde::{Deserialize, Serialize};

use attention::attend_new_tokens;
use layers::{layer_norm, Block};

pub use attention::{KvCache, SequenceStep};
pub use head::HeadRows;

use candle_core::quantized::GgmlDType;
use head::Projection;
use int8::Activation;

/// How the weights of the dense layers and the LM head are stored. F32 is the reference (HF
/// parity); the quantized formats read 4-8x fewer bytes per decode step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Weights {
    #[default]
    F32,
    /// Dense layers in f16 (the head stays f32).
    F16,
    /// ggml q8_0 (8-bit blocks of 32) for the dense layers and the head.
    Q8_0,
    /// ggml q4_K (4-bit super-blocks of 256); layers narrower than 256 stay f32.
    Q4K,
}

impl Weights {
    /// The dtype the dense weights are loaded in.
    pub fn load_dtype(self) -> DType {
        match self {
            Weights::F16 => DType::F16,
            _ => DType::F32,
        }
    }

    fn quantization(self) -> Option<GgmlDType> {
        match self {
            Weights::Q8_0 => Some(GgmlDType::Q8_0),
            Weights::Q4K => Some(GgmlDType::Q4K),
            Weights::F32 | Weights::F16 => None,
        }
    }
}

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
        if self.head_dim() > attention::MAX_HEAD_DIM {
            return Err(GptError::Config(format!(
                "attention heads of {} channels are wider than the {} supported",
                self.head_dim(),
                attention::MAX_HEAD_DIM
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

/// Which hidden states a forward call returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outputs {
    /// One row per sequence: the state after its last new token (what decoding needs).
    LastPerSequence,
    /// One row per new token, sequences one after the other (for scoring and training).
    AllPositions,
}

#[derive(Debug, Clone)]
pub struct Gpt2 {
    wte: Tensor,
    wpe: Tensor,
    blocks: Vec<Block>,
    ln_f: LayerNorm,
    /// `[vocab, n_embd]`: the (tied or separate) output embedding, kept to build row heads.
    lm_head: Tensor,
    head: Projection,
    quantization: Option<GgmlDType>,
    config: Config,
    device: Device,
}

impl Gpt2 {
    /// Loads weights named as in an HF checkpoint, with or without the `transformer.` prefix
    /// (the attention-mask buffers `attn.bias` / `attn.masked_bias` are simply never read).
    pub fn load(vb: VarBuilder, cfg: &Config) -> Result<Self, GptError> {
        Self::load_quantized(vb, cfg, None)
    }

    /// Loads the weights in the given storage (see [`Weights`]); `vb` must hand out the dense
    /// weights in `weights.load_dtype()`.
    pub fn load_as(vb: VarBuilder, cfg: &Config, weights: Weights) -> Result<Self, GptError> {
        Self::load_quantized(vb, cfg, weights.quantization())
    }

    /// Quantizes each layer as it is loaded, so that no float copy of a quantized weight is
    /// prepared for nothing (the float head alone is a 150 MB transpose for GPT-2 small).
    fn load_quantized(
        vb: VarBuilder,
        cfg: &Config,
        quantization: Option<GgmlDType>,
    ) -> Result<Self, GptError> {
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
            .map(|i| {
                let block = Block::load(body.pp(format!("h.{i}")), cfg)?;
                match quantization {
                    Some(format) => block.quantized(format),
                    None => Ok(block),
                }
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let ln_f = layer_norm(body.pp("ln_f"), cfg.n_embd, cfg.layer_norm_epsilon)?;
        let lm_head = if !cfg.tie_word_embeddings && vb.contains_tensor("lm_head.weight") {
            vb.get((cfg.vocab_size, cfg.n_embd), "lm_head.weight")?
                .to_dtype(DType::F32)?
        } else {
            wte.clone()
        };
        Ok(Self {
            wte,
            wpe,
            blocks,
            ln_f,
            head: Projection::new(&lm_head, quantization)?,
            lm_head,
            quantization,
            config: cfg.clone(),
            device,
        })
    }

    /// The same model with its dense layers and LM head quantized to a ggml format (inference
    /// only: the training forward needs float weights).
    pub fn quantized(&self, format: GgmlDType) -> Result<Self, GptError> {
        Ok(Self {
            blocks: self
                .blocks
                .iter()
                .map(|b| b.quantized(format))
                .collect::<candle_core::Result<_>>()?,
            head: Projection::new(&self.lm_head, Some(format))?,
            quantization: Some(format),
            ..self.clone()
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn new_cache(&self) -> KvCache {
        KvCache::new(self.config.n_layer)
    }

    /// Runs the new tokens of every sequence through the model, appending them to the caches,
    /// and returns final-layer-norm hidden states as chosen by `outputs`.
    pub fn forward(
        &self,
        batch: &mut [SequenceStep<'_>],
        outputs: Outputs,
    ) -> Result<Tensor, GptError> {
        let parts = self.parts_for(batch);
        self.forward_in_parts(batch, outputs, parts)
    }

    /// [`Gpt2::forward`] with the batch cut into `parts` runs of sequences, each on its own
    /// thread (1: every operation shares its own work out instead). Each sequence's rows go
    /// through the same arithmetic either way, so the results are the same.
    fn forward_in_parts(
        &self,
        batch: &mut [SequenceStep<'_>],
        outputs: Outputs,
        parts: usize,
    ) -> Result<Tensor, GptError> {
        self.validate_batch(batch)?;
        let hidden = if parts < 2 {
            self.forward_rows(batch, outputs)?
        } else {
            let runs: Vec<std::sync::Mutex<&mut [SequenceStep<'_>]>> =
                split_by_tokens(batch, parts)
                    .into_iter()
                    .map(std::sync::Mutex::new)
                    .collect();
            let results: Vec<_> = runs.iter().map(|_| std::sync::Mutex::new(None)).collect();
            parallel::for_each_part(runs.len(), |part| {
                let mut run = runs[part].lock().unwrap_or_else(|e| e.into_inner());
                let result = self.forward_rows(&mut run, outputs);
                *results[part].lock().unwrap_or_else(|e| e.into_inner()) = Some(result);
            });
            let mut hidden = Vec::new();
            for result in results {
                let result = result.into_inner().unwrap_or_else(|e| e.into_inner());
                hidden.extend(result.expect("every part runs")?);
            }
            hidden
        };
        let rows = hidden.len() / self.config.n_embd;
        Ok(Tensor::from_vec(
            hidden,
            (rows, self.config.n_embd),
            &self.device,
        )?)
    }

    /// How many threads a forward call of `batch` should run whole parts of the batch on.
    /// Splitting the batch lets each thread run every layer without meeting the others, but
    /// makes both read every weight: it pays while the weights stay in the caches (a small
    /// model), and only on the int8 kernels, which need no candle op (the pool is busy).
    fn parts_for(&self, batch: &[SequenceStep<'_>]) -> usize {
        if self.splits_batches() {
            parallel::threads().min(batch.len())
        } else {
            1
        }
    }

    fn splits_batches(&self) -> bool {
        let int8_bytes: Option<usize> = self.blocks.iter().map(Block::int8_bytes).sum();
        int8_bytes.is_some_and(|bytes| bytes <= SPLIT_BATCH_MAX_WEIGHT_BYTES)
    }

    /// The most sequences worth stepping in one forward call (0: any number). A model whose
    /// int8 weights stay in the caches gains nothing per token from more than one int8 tile
    /// (4 sequences) per thread, while each longer step delays whoever waits to join; a model
    /// that reads its weights from memory every step gains from every sequence it adds.
    pub fn preferred_step_sequences(&self) -> usize {
        if self.splits_batches() {
            int8::MAX_TILE_ROWS * parallel::threads()
        } else {
            0
        }
    }

    /// The forward pass on plain rows: hidden states `[rows, n_embd]` after the final layer norm.
    fn forward_rows(
        &self,
        batch: &mut [SequenceStep<'_>],
        outputs: Outputs,
    ) -> Result<Vec<f32>, GptError> {
        let c = self.config.n_embd;
        let mut hidden = self.embed(batch)?;
        for (layer, block) in self.blocks.iter().enumerate() {
            self.block_forward(block, layer, &mut hidden, batch)?;
        }
        for step in batch.iter_mut() {
            step.cache.advance(step.tokens.len());
        }
        let hidden = match outputs {
            Outputs::AllPositions => hidden,
            Outputs::LastPerSequence => {
                let mut last = Vec::with_capacity(batch.len() * c);
                let mut end = 0;
                for step in batch.iter() {
                    end += step.tokens.len();
                    last.extend_from_slice(&hidden[(end - 1) * c..end * c]);
                }
                last
            }
        };
        Ok(rows::layer_norm(&self.ln_f, &hidden)?)
    }

    /// Full-vocabulary logits `[rows, vocab]` for hidden states `[rows, n_embd]`.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor, GptError> {
        Ok(self.head.logits(hidden)?)
    }

    /// Prepares a head over a subset of the vocabulary; build it once per legal-token set.
    pub fn head_rows(&self, ids: &[u32]) -> Result<HeadRows, GptError> {
        self.check_tokens(ids)?;
        Ok(HeadRows::select(&self.lm_head, ids, self.quantization)?)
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
            let needed = step.cache.len() + step.tokens.len();
            if needed > self.config.n_positions {
                return Err(GptError::ContextOverflow {
                    needed,
                    max: self.config.n_positions,
                });
            }
        }
        Ok(())
    }

    /// Token plus position embeddings of every new token, `[rows, n_embd]`.
    fn embed(&self, batch: &[SequenceStep<'_>]) -> candle_core::Result<Vec<f32>> {
        let c = self.config.n_embd;
        rows::with_f32_contents(&self.wte, |wte| {
            rows::with_f32_contents(&self.wpe, |wpe| {
                let mut hidden =
                    Vec::with_capacity(c * batch.iter().map(|s| s.tokens.len()).sum::<usize>());
                for step in batch {
                    for (i, &token) in step.tokens.iter().enumerate() {
                        let position = step.cache.len() + i;
                        let token = &wte[token as usize * c..][..c];
                        let position = &wpe[position * c..][..c];
                        hidden.extend(token.iter().zip(position).map(|(t, p)| t + p));
                    }
                }
                hidden
            })
        })?
    }

    /// One block on the rows of `hidden`, in place.
    fn block_forward(
        &self,
        block: &Block,
        layer: usize,
        hidden: &mut [f32],
        batch: &mut [SequenceStep<'_>],
    ) -> candle_core::Result<()> {
        let c = self.config.n_embd;
        let normed = rows::layer_norm(&block.ln_1, hidden)?;
        let qkv = block
            .c_attn
            .forward_rows(&normed, c, Activation::Identity)?;
        let attended = attend_new_tokens(&self.config, &qkv, layer, batch);
        rows::add_into(
            hidden,
            &block
                .attn_proj
                .forward_rows(&attended, c, Activation::Identity)?,
        );
        let normed = rows::layer_norm(&block.ln_2, hidden)?;
        let inner = block.c_fc.forward_rows(&normed, c, Activation::Gelu)?;
        let out =
            block
                .mlp_proj
                .forward_rows(&inner, self.config.inner_dim(), Activation::Identity)?;
        rows::add_into(hidden, &out);
        Ok(())
    }
}

/// Largest int8 weights (all layers) for which a batch is split over the threads: both threads
/// then read every weight, which pays while they stay in the caches (the shipped model's 1.8 MB
/// does, GPT-2 small's 90 MB does not).
const SPLIT_BATCH_MAX_WEIGHT_BYTES: usize = 16 << 20;

/// `batch` cut into at most `parts` runs of consecutive sequences with about as many new
/// tokens each (every run non-empty).
fn split_by_tokens<'b, 'a>(
    batch: &'b mut [SequenceStep<'a>],
    parts: usize,
) -> Vec<&'b mut [SequenceStep<'a>]> {
    let total: usize = batch.iter().map(|s| s.tokens.len()).sum();
    let mut runs = Vec::with_capacity(parts);
    let mut rest = batch;
    let mut done = 0;
    for part in 1..parts {
        // The run ends where the tokens so far first reach this part's share.
        let target = total * part / parts;
        let mut seen = done;
        let mut len = 0;
        while len < rest.len() - 1 && (len == 0 || seen < target) {
            seen += rest[len].tokens.len();
            len += 1;
        }
        if len == 0 || len >= rest.len() {
            break;
        }
        let (run, tail) = rest.split_at_mut(len);
        runs.push(run);
        rest = tail;
        done = seen;
    }
    runs.push(rest);
    runs
}

/// How closely a model's logits follow a reference's on the same prompts: every position of
/// every prompt, full vocabulary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogitAgreement {
    /// Positions whose most likely token is the same.
    pub top1: f64,
    /// Largest |logit - reference logit|.
    pub max_error: f32,
    /// Largest |reference logit|, for scale.
    pub max_logit: f32,
    /// Positions where the two top tokens differ by more than twice `max_error` in the
    /// reference's logits, i.e. disagreements that are not near-ties.
    pub clear_disagreements: usize,
    pub positions: usize,
}

/// Compares `model` against `reference` on `prompts` (see [`LogitAgreement`]).
pub fn logit_agreement(
    reference: &Gpt2,
    model: &Gpt2,
    prompts: &[Vec<u32>],
) -> Result<LogitAgreement, GptError> {
    let logits = |m: &Gpt2| -> Result<Tensor, GptError> {
        let mut caches: Vec<KvCache> = prompts.iter().map(|_| m.new_cache()).collect();
        let mut batch: Vec<SequenceStep> = caches
            .iter_mut()
            .zip(prompts)
            .map(|(cache, tokens)| SequenceStep { cache, tokens })
            .collect();
        let hidden = m.forward(&mut batch, Outputs::AllPositions)?;
        m.logits(&hidden)
    };
    let (expected, actual) = (logits(reference)?, logits(model)?);
    let top = |t: &Tensor| t.argmax(candle_core::D::Minus1)?.to_vec1::<u32>();
    let (a, b) = (top(&expected)?, top(&actual)?);
    let same = a.iter().zip(&b).filter(|(x, y)| x == y).count();
    let max = |t: &Tensor| -> Result<f32, GptError> {
        Ok(t.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?)
    };
    let max_error = max(&(&actual - &expected)?)?;
    let reference = expected.to_vec2::<f32>()?;
    let clear_disagreements = a
        .iter()
        .zip(&b)
        .zip(&reference)
        .filter(|((x, y), row)| row[**x as usize] - row[**y as usize] > 2.0 * max_error)
        .count();
    Ok(LogitAgreement {
        top1: same as f64 / a.len() as f64,
        max_error,
        max_logit: max(&expected)?,
        clear_disagreements,
        positions: a.len(),
    })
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
mod testing;

#[cfg(test)]
mod tests {
    use candle_core::D;

    use super::testing::{ids, max_abs_diff, tiny};
    use super::*;

    #[test]
    fn quantized_weights_keep_the_logits_of_f32() {
        let Some((model, io)) = tiny() else { return };
        let prompts = vec![ids(&io, "seq0_ids"), ids(&io, "seq1_ids")];
        let q8 = model.quantized(GgmlDType::Q8_0).unwrap();
        let a = logit_agreement(&model, &q8, &prompts).unwrap();
        // A random tiny model's logits are nearly flat, so its top tokens are often near-ties:
        // the bound is on the error, and on top-1 flips that the error cannot explain.
        assert!(a.max_error <= 0.05 * a.max_logit, "{a:?}");
        assert_eq!(a.clear_disagreements, 0, "{a:?}");
        assert!(a.top1 >= 0.8, "{a:?}");
    }

    #[test]
    fn a_batch_split_over_threads_gives_the_hidden_states_of_a_whole_one() {
        let Some((model, io)) = tiny() else { return };
        let q8 = model.quantized(GgmlDType::Q8_0).unwrap();
        let prompts = [
            ids(&io, "seq0_ids"),
            ids(&io, "seq1_ids"),
            ids(&io, "seq0_ids")[..3].to_vec(),
        ];
        for outputs in [Outputs::AllPositions, Outputs::LastPerSequence] {
            let hidden = |parts: usize| {
                let mut caches: Vec<KvCache> = prompts.iter().map(|_| q8.new_cache()).collect();
                let mut batch: Vec<SequenceStep> = caches
                    .iter_mut()
                    .zip(&prompts)
                    .map(|(cache, tokens)| SequenceStep { cache, tokens })
                    .collect();
                let first = q8.forward_in_parts(&mut batch, outputs, parts).unwrap();
                // A decode step on top of the prefill, with the caches the parts filled.
                for step in batch.iter_mut() {
                    step.tokens = &[7];
                }
                let next = q8.forward_in_parts(&mut batch, outputs, parts).unwrap();
                [first, next].map(|h| h.flatten_all().unwrap().to_vec1::<f32>().unwrap())
            };
            let whole = hidden(1);
            for parts in [2, 3] {
                assert_eq!(hidden(parts), whole, "{parts} parts, {outputs:?}");
            }
        }
    }

    #[test]
    fn only_a_model_whose_int8_weights_fit_the_caches_prefers_short_steps() {
        let Some((model, _)) = tiny() else { return };
        assert_eq!(model.preferred_step_sequences(), 0);
        let q8 = model.quantized(GgmlDType::Q8_0).unwrap();
        assert_eq!(q8.preferred_step_sequences(), 4 * parallel::threads());
    }

    #[test]
    fn batches_split_into_runs_of_about_equal_tokens() {
        let mut caches: Vec<KvCache> = (0..5).map(|_| KvCache::new(1)).collect();
        let lengths = [30, 1, 1, 1, 1];
        let tokens: Vec<Vec<u32>> = lengths.iter().map(|&n| vec![0; n]).collect();
        let mut batch: Vec<SequenceStep> = caches
            .iter_mut()
            .zip(&tokens)
            .map(|(cache, tokens)| SequenceStep { cache, tokens })
            .collect();
        let runs: Vec<usize> = split_by_tokens(&mut batch, 2)
            .iter()
            .map(|r| r.len())
            .collect();
        assert_eq!(runs, [1, 4]);
        let runs: Vec<usize> = split_by_tokens(&mut batch[1..], 2)
            .iter()
            .map(|r| r.len())
            .collect();
        assert_eq!(runs, [2, 2]);
        let runs: Vec<usize> = split_by_tokens(&mut batch[..1], 2)
            .iter()
            .map(|r| r.len())
            .collect();
        assert_eq!(runs, [1]);
        let runs: Vec<usize> = split_by_tokens(&mut batch[1..], 3)
            .iter()
            .map(|r| r.len())
            .collect();
        assert_eq!(runs, [1, 1, 2]);
    }

    #[test]
    fn a_quantized_batch_gives_each_sequence_its_alone_tokens() {
        let Some((model, io)) = tiny() else { return };
        let q8 = model.quantized(GgmlDType::Q8_0).unwrap();
        let (a, b) = (ids(&io, "seq0_ids"), ids(&io, "seq1_ids"));
        let together = greedy(&q8, &[a.clone(), b.clone()], 12);
        assert_eq!(together[0], greedy(&q8, &[a], 12)[0]);
        assert_eq!(together[1], greedy(&q8, &[b], 12)[0]);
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
