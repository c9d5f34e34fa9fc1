//! The ragged KV cache (one per sequence, any lengths side by side in a batch) and the
//! attention of new tokens over it, computed on plain slices.

use candle_core::{Device, Tensor};

use super::parallel::for_each_row;
use super::Config;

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
    pub(super) fn new(n_layer: usize) -> Self {
        Self {
            layers: (0..n_layer).map(|_| LayerCache::default()).collect(),
            len: 0,
        }
    }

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

    /// Counts `tokens` more positions as cached, once every layer has stored them.
    pub(super) fn advance(&mut self, tokens: usize) {
        self.len += tokens;
    }
}

/// One sequence's part of a forward call: its cache and the tokens that follow what it holds.
pub struct SequenceStep<'a> {
    pub cache: &'a mut KvCache,
    pub tokens: &'a [u32],
}

/// Attention of every sequence's new tokens over its cached and new keys, after appending the
/// new keys and values to the caches of layer `layer` (`qkv` is `[new tokens, 3 * n_embd]`).
/// The arithmetic is tiny next to the dense layers (one query row per decoding sequence), so
/// it runs on plain slices: as candle ops it would be ~20 small tensor ops per sequence and
/// layer, whose overhead dominated large batches.
pub(super) fn attend_new_tokens(
    cfg: &Config,
    qkv: &Tensor,
    layer: usize,
    batch: &mut [SequenceStep<'_>],
    device: &Device,
) -> candle_core::Result<Tensor> {
    let c = cfg.n_embd;
    let rows = qkv.dim(0)?;
    let qkv = qkv.flatten_all()?.to_vec1::<f32>()?;
    let scale = if cfg.scale_attn_weights {
        1.0 / (cfg.head_dim() as f32).sqrt()
    } else {
        1.0
    };
    // Appending is cheap and mutates the caches; the attention itself then reads them only,
    // one independent row at a time, on every thread.
    let mut queries = Vec::with_capacity(rows);
    let mut row = 0;
    for (s, step) in batch.iter_mut().enumerate() {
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
            queries.push((s, past + r - row + 1));
        }
        row += step.tokens.len();
    }
    let caches: Vec<&LayerCache> = batch.iter().map(|s| &s.cache.layers[layer]).collect();
    let mut out = vec![0f32; rows * c];
    for_each_row(&mut out, c, |r, out| {
        let (s, visible) = queries[r];
        let query = &qkv[r * 3 * c..r * 3 * c + c];
        attend(cfg, query, caches[s], visible, scale, out);
    });
    Tensor::from_vec(out, (rows, c), device)
}

/// Softmax attention of one query row (all heads) over the first `visible` cached positions.
/// The cache is walked position by position, all heads at once, so that both passes read it
/// front to back (per head it would be a 256-byte read every `n_embd` floats).
fn attend(
    cfg: &Config,
    query: &[f32],
    cache: &LayerCache,
    visible: usize,
    scale: f32,
    out: &mut [f32],
) {
    let (c, d) = (cfg.n_embd, cfg.head_dim());
    // Scores of head h at position t are at h * visible + t.
    let mut scores = vec![0f32; cfg.n_head * visible];
    for (t, key) in cache.keys.chunks_exact(c).take(visible).enumerate() {
        for (h, (q, k)) in query.chunks_exact(d).zip(key.chunks_exact(d)).enumerate() {
            scores[h * visible + t] = dot(q, k) * scale;
        }
    }
    for head_scores in scores.chunks_exact_mut(visible) {
        let max = head_scores.iter().fold(f32::NEG_INFINITY, |m, &s| m.max(s));
        let mut total = 0.0;
        for score in head_scores.iter_mut() {
            *score = (*score - max).exp();
            total += *score;
        }
        for score in head_scores.iter_mut() {
            *score /= total;
        }
    }
    for (t, value) in cache.values.chunks_exact(c).take(visible).enumerate() {
        for (h, (o, v)) in out
            .chunks_exact_mut(d)
            .zip(value.chunks_exact(d))
            .enumerate()
        {
            let w = scores[h * visible + t];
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
