//! Token sampling: temperature, top-k, top-p or greedy, with a per-sample seeded generator so
//! that a sample's tokens depend only on its own seed, never on what else shares the batch.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SamplingParams {
    /// Divides the logits; 1 keeps the model's distribution.
    pub temperature: f32,
    /// Keep only the k most likely tokens (None: all).
    pub top_k: Option<usize>,
    /// Keep the smallest set of tokens whose probability reaches p (1: all).
    pub top_p: f32,
    /// Always take the most likely token (ignores the other fields).
    pub greedy: bool,
}

impl Default for SamplingParams {
    /// HF's generation defaults, which MotionGlot's code samples with.
    fn default() -> Self {
        Self {
            temperature: 1.0,
            top_k: Some(50),
            top_p: 1.0,
            greedy: false,
        }
    }
}

/// Accepted temperatures. Below the range the scaled logits leave f32's range (and sampling is
/// greedy in all but name); above it every token is about equally likely.
pub const MIN_TEMPERATURE: f32 = 1e-3;
pub const MAX_TEMPERATURE: f32 = 1e3;
/// The smallest accepted nucleus mass; smaller values keep only the top token anyway.
pub const MIN_TOP_P: f32 = 1e-6;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplingError {
    #[error("temperature must be between {MIN_TEMPERATURE} and {MAX_TEMPERATURE}, got {0}")]
    Temperature(f32),
    #[error("top_p must be between {MIN_TOP_P} and 1, got {0}")]
    TopP(f32),
    #[error("top_k must be at least 1")]
    TopK,
}

impl SamplingParams {
    pub fn greedy() -> Self {
        Self {
            greedy: true,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), SamplingError> {
        if !(MIN_TEMPERATURE..=MAX_TEMPERATURE).contains(&self.temperature) {
            return Err(SamplingError::Temperature(self.temperature));
        }
        if !(MIN_TOP_P..=1.0).contains(&self.top_p) {
            return Err(SamplingError::TopP(self.top_p));
        }
        if self.top_k == Some(0) {
            return Err(SamplingError::TopK);
        }
        Ok(())
    }
}

/// The seed of sample `index` of a request seeded with `seed`.
pub fn sample_seed(seed: u64, index: usize) -> u64 {
    // splitmix64 of the pair, so neighbouring seeds give unrelated streams.
    let mut z = seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[derive(Debug, Clone)]
pub struct Sampler {
    params: SamplingParams,
    rng: ChaCha8Rng,
}

impl Sampler {
    pub fn new(params: SamplingParams, seed: u64) -> Self {
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Picks an index into `logits`. Non-finite logits never win (a NaN from a broken model
    /// must not turn into a token).
    pub fn sample(&mut self, logits: &[f32]) -> usize {
        if self.params.greedy {
            return argmax(logits);
        }
        let inv_t = 1.0 / self.params.temperature;
        let mut order: Vec<usize> = (0..logits.len())
            .filter(|&i| logits[i].is_finite())
            .collect();
        if order.is_empty() {
            return 0;
        }
        // Descending by logit, ties by index, so the order is reproducible.
        order.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]).then(a.cmp(&b)));
        if let Some(k) = self.params.top_k {
            order.truncate(k.max(1));
        }
        let max = logits[order[0]];
        let weights: Vec<f32> = order
            .iter()
            .map(|&i| ((logits[i] - max) * inv_t).exp())
            .collect();
        let total: f32 = weights.iter().sum();
        let kept = nucleus_len(&weights, total, self.params.top_p);
        let kept_total: f32 = weights[..kept].iter().sum();
        let mut target = self.rng.random::<f32>() * kept_total;
        for (j, w) in weights[..kept].iter().enumerate() {
            if target < *w {
                return order[j];
            }
            target -= w;
        }
        order[kept - 1]
    }
}

/// How many of the (descending) weights the top-p nucleus keeps.
fn nucleus_len(weights: &[f32], total: f32, top_p: f32) -> usize {
    if top_p >= 1.0 {
        return weights.len();
    }
    let mut cumulative = 0.0;
    for (j, w) in weights.iter().enumerate() {
        cumulative += w / total;
        if cumulative >= top_p {
            return j + 1;
        }
    }
    weights.len()
}

/// Index of the largest finite value (the first on ties).
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    let mut best_value = f32::NEG_INFINITY;
    for (i, &v) in values.iter().enumerate() {
        if v.is_finite() && v > best_value {
            best = i;
            best_value = v;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_takes_the_maximum() {
        let mut s = Sampler::new(SamplingParams::greedy(), 0);
        assert_eq!(s.sample(&[0.1, 3.0, f32::NAN, 2.0]), 1);
    }

    #[test]
    fn top_k_one_is_greedy() {
        let params = SamplingParams {
            top_k: Some(1),
            ..Default::default()
        };
        let mut s = Sampler::new(params, 7);
        for _ in 0..20 {
            assert_eq!(s.sample(&[0.0, 1.0, 0.5]), 1);
        }
    }

    #[test]
    fn top_p_keeps_the_nucleus_only() {
        let params = SamplingParams {
            top_k: None,
            top_p: 0.5,
            ..Default::default()
        };
        let mut s = Sampler::new(params, 3);
        // Token 0 holds ~84% of the mass: the 0.5 nucleus is token 0 alone.
        for _ in 0..50 {
            assert_eq!(s.sample(&[3.0, 1.0, 0.0, -1.0]), 0);
        }
    }

    #[test]
    fn sampling_follows_the_distribution_and_the_seed() {
        let logits = [0.0f32, (3.0f32).ln()];
        let draw = |seed| {
            let mut s = Sampler::new(SamplingParams::default(), seed);
            (0..4000).map(|_| s.sample(&logits)).collect::<Vec<_>>()
        };
        let a = draw(11);
        assert_eq!(a, draw(11));
        assert_ne!(a, draw(12));
        let share = a.iter().filter(|&&i| i == 1).count() as f32 / a.len() as f32;
        assert!((share - 0.75).abs() < 0.03, "share {share}");
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        let bad = |p: SamplingParams| p.validate().is_err();
        let d = SamplingParams::default();
        assert!(bad(SamplingParams {
            temperature: 0.0,
            ..d
        }));
        assert!(bad(SamplingParams {
            temperature: f32::NAN,
            ..d
        }));
        for temperature in [1e-4, 1e4, f32::INFINITY] {
            assert!(bad(SamplingParams { temperature, ..d }), "{temperature}");
        }
        for temperature in [MIN_TEMPERATURE, MAX_TEMPERATURE] {
            assert!(!bad(SamplingParams { temperature, ..d }), "{temperature}");
        }
        assert!(bad(SamplingParams { top_p: 0.0, ..d }));
        assert!(bad(SamplingParams { top_p: 1e-7, ..d }));
        assert!(!bad(SamplingParams {
            top_p: MIN_TOP_P,
            ..d
        }));
        assert!(bad(SamplingParams { top_p: 1.5, ..d }));
        assert!(bad(SamplingParams {
            top_k: Some(0),
            ..d
        }));
        assert!(d.validate().is_ok());
    }

    #[test]
    fn sample_seeds_differ_per_index() {
        assert_ne!(sample_seed(1, 0), sample_seed(1, 1));
        assert_eq!(sample_seed(5, 3), sample_seed(5, 3));
    }
}
