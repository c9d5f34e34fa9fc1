//! The ragged KV cache (one per sequence, any lengths side by side in a batch) and the
//! attention of new tokens over it, computed on plain slices.

mod kernels;

use std::cell::RefCell;

use super::parallel::for_each_row;
use super::Config;

/// Positions per key block.
const KEY_BLOCK: usize = 16;

/// The widest attention head (GPT-2's are 64 wide); [`Config::validate`] refuses wider ones.
pub(super) const MAX_HEAD_DIM: usize = 128;

/// Keys and values of one layer of one sequence.
///
/// Keys are stored transposed in blocks of [`KEY_BLOCK`] positions — per block, per channel,
/// the channel's value at 16 consecutive positions — so that a query's scores come out of
/// plain multiply-adds along the positions, 16 at a time, with no per-head horizontal sums
/// (a head is only 32-64 channels wide). Values stay `[len, n_embd]` row-major: the weighted
/// sum runs along the channels.
#[derive(Debug, Default)]
struct LayerCache {
    keys: Vec<f32>,
    values: Vec<f32>,
}

impl LayerCache {
    /// Stores the key and value of position `position` (`c` channels each), overwriting
    /// whatever a rewound cache held there.
    fn store(&mut self, position: usize, key: &[f32], value: &[f32]) {
        let c = key.len();
        let block_len = c * KEY_BLOCK;
        let block = position / KEY_BLOCK;
        if self.keys.len() < (block + 1) * block_len {
            self.keys.resize((block + 1) * block_len, 0.0);
        }
        let lane = position % KEY_BLOCK;
        let keys = &mut self.keys[block * block_len..][..block_len];
        for (channel, &k) in key.iter().enumerate() {
            keys[channel * KEY_BLOCK + lane] = k;
        }
        self.values.truncate(position * c);
        self.values.extend_from_slice(value);
    }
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
/// new keys and values to the caches of layer `layer` (`qkv` is `[new tokens, 3 * n_embd]`);
/// returns `[new tokens, n_embd]`. The arithmetic is tiny next to the dense layers (one query
/// row per decoding sequence), so it runs on plain slices: as candle ops it would be ~20 small
/// tensor ops per sequence and layer, whose overhead dominated large batches.
pub(super) fn attend_new_tokens(
    cfg: &Config,
    qkv: &[f32],
    layer: usize,
    batch: &mut [SequenceStep<'_>],
) -> Vec<f32> {
    let c = cfg.n_embd;
    let rows = qkv.len() / (3 * c);
    let shape = AttentionShape::of(cfg);
    // Appending is cheap and mutates the caches; the attention itself then reads them only,
    // one independent row at a time, on every thread.
    let mut queries = Vec::with_capacity(rows);
    let mut row = 0;
    for (s, step) in batch.iter_mut().enumerate() {
        let past = step.cache.len;
        let cache = &mut step.cache.layers[layer];
        for r in row..row + step.tokens.len() {
            let base = r * 3 * c;
            let position = past + r - row;
            cache.store(
                position,
                &qkv[base + c..base + 2 * c],
                &qkv[base + 2 * c..base + 3 * c],
            );
            queries.push((s, position + 1));
        }
        row += step.tokens.len();
    }
    let caches: Vec<&LayerCache> = batch.iter().map(|s| &s.cache.layers[layer]).collect();
    let mut out = vec![0f32; rows * c];
    for_each_row(&mut out, c, |r, out| {
        let (s, visible) = queries[r];
        let query = &qkv[r * 3 * c..r * 3 * c + c];
        attend(&shape, query, caches[s], visible, out);
    });
    out
}

#[derive(Debug, Clone, Copy)]
struct AttentionShape {
    heads: usize,
    head_dim: usize,
    scale: f32,
}

impl AttentionShape {
    fn of(cfg: &Config) -> Self {
        let scale = if cfg.scale_attn_weights {
            1.0 / (cfg.head_dim() as f32).sqrt()
        } else {
            1.0
        };
        Self {
            heads: cfg.n_head,
            head_dim: cfg.head_dim(),
            scale,
        }
    }
}

thread_local! {
    /// Per-thread scores of one query, reused from call to call.
    static SCORES: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Softmax attention of one query row (all heads) over the first `visible` cached positions,
/// added into `out` (zeroed by the caller).
fn attend(
    shape: &AttentionShape,
    query: &[f32],
    cache: &LayerCache,
    visible: usize,
    out: &mut [f32],
) {
    SCORES.with_borrow_mut(|scores| {
        // Scores of head h at position t are at h * stride + t, each head padded to whole
        // key blocks.
        let stride = visible.div_ceil(KEY_BLOCK) * KEY_BLOCK;
        scores.resize(shape.heads * stride, 0.0);
        kernels::attend(shape, query, cache, visible, stride, scores, out);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Softmax attention written the obvious way, one head at a time.
    fn naive(
        shape: &AttentionShape,
        q: &[f32],
        keys: &[Vec<f32>],
        values: &[Vec<f32>],
    ) -> Vec<f32> {
        let d = shape.head_dim;
        let mut out = vec![0f32; shape.heads * d];
        for h in 0..shape.heads {
            let r = h * d..(h + 1) * d;
            let scores: Vec<f32> = keys
                .iter()
                .map(|k| {
                    q[r.clone()]
                        .iter()
                        .zip(&k[r.clone()])
                        .map(|(a, b)| a * b)
                        .sum::<f32>()
                        * shape.scale
                })
                .collect();
            let max = scores.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let weights: Vec<f32> = scores.iter().map(|s| (s - max).exp()).collect();
            let total: f32 = weights.iter().sum();
            for (w, v) in weights.iter().zip(values) {
                for (o, x) in out[r.clone()].iter_mut().zip(&v[r.clone()]) {
                    *o += w / total * x;
                }
            }
        }
        out
    }

    #[test]
    fn blocked_keys_give_plain_softmax_attention_after_a_rewind() {
        let shape = AttentionShape {
            heads: 3,
            head_dim: 8,
            scale: 0.35,
        };
        let c = 24;
        let value = |p: usize, i: usize, salt: f32| ((p * 31 + i * 7) as f32 * 0.37 + salt).sin();
        let mut cache = LayerCache::default();
        // 40 positions, then positions 20.. written again with other contents (a rewind).
        for p in 0..40 {
            let row: Vec<f32> = (0..c).map(|i| value(p, i, 0.0)).collect();
            cache.store(p, &row, &row);
        }
        let mut keys: Vec<Vec<f32>> = Vec::new();
        let mut values: Vec<Vec<f32>> = Vec::new();
        for p in 0..37 {
            let salt = if p >= 20 { 1.5 } else { 0.0 };
            let k: Vec<f32> = (0..c).map(|i| value(p, i, salt)).collect();
            let v: Vec<f32> = (0..c).map(|i| value(p, i, salt + 0.25)).collect();
            if p >= 20 {
                cache.store(p, &k, &v);
            }
            keys.push(k);
            values.push(if p >= 20 { v } else { keys[p].clone() });
        }
        let q: Vec<f32> = (0..c).map(|i| (i as f32 * 0.21).cos()).collect();
        for visible in [1, 15, 16, 17, 37] {
            let mut out = vec![0f32; c];
            attend(&shape, &q, &cache, visible, &mut out);
            let expected = naive(&shape, &q, &keys[..visible], &values[..visible]);
            for (a, b) in out.iter().zip(&expected) {
                assert!((a - b).abs() < 1e-5, "visible {visible}: {a} vs {b}");
            }
        }
    }
}
