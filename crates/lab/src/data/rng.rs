//! Per-sample random streams and the few distributions the generators need.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::splits::Split;

pub(crate) type SampleRng = ChaCha8Rng;

/// Which generator a stream feeds; part of every sample's key.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Stream {
    Robot = 1,
    Human = 2,
    Question = 3,
    Goal = 4,
}

/// Each sample owns a generator keyed by what it is (set, split, index) rather than by how many
/// draws came before it, so sizes, thread counts and the other sets can change without
/// reshuffling it.
pub(crate) fn sample_rng(seed: u64, stream: Stream, split: Split, index: usize) -> SampleRng {
    let key = [stream as u64, split as u64, index as u64]
        .into_iter()
        .fold(splitmix(seed), |key, part| splitmix(key ^ part));
    SampleRng::seed_from_u64(key)
}

/// A generator keyed by a sample's id, for samples derived from another one (goal pairs from
/// robot trajectories) that have no index of their own.
pub(crate) fn keyed_rng(seed: u64, stream: Stream, id: &str) -> SampleRng {
    let key = id
        .bytes()
        .fold(splitmix(seed ^ stream as u64), |key, byte| {
            splitmix(key ^ u64::from(byte))
        });
    SampleRng::seed_from_u64(key)
}

/// SplitMix64's finaliser: neighbouring keys give unrelated seeds.
pub(crate) fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Uniform in [low, high]; equal bounds give that value.
pub(crate) fn uniform(rng: &mut SampleRng, low: f32, high: f32) -> f32 {
    low + (high - low) * rng.random::<f32>()
}

/// Zero-mean Gaussian (Box-Muller), enough for noise and small jitters.
pub(crate) fn normal(rng: &mut SampleRng, sigma: f32) -> f32 {
    let u1 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let u2 = rng.random::<f32>();
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

pub(crate) fn chance(rng: &mut SampleRng, probability: f32) -> bool {
    rng.random::<f32>() < probability
}

/// One element of a fixed, non-empty table (checked at compile time).
pub(crate) fn pick<T: Copy, const N: usize>(rng: &mut SampleRng, items: &[T; N]) -> T {
    const { assert!(N > 0) };
    items[rng.random_range(0..N)]
}

/// An index drawn with the given relative weights; all-zero weights give index 0.
pub(crate) fn weighted<const N: usize>(rng: &mut SampleRng, weights: &[f32; N]) -> usize {
    const { assert!(N > 0) };
    let total: f32 = weights.iter().sum();
    let mut target = rng.random::<f32>() * total;
    for (index, weight) in weights.iter().enumerate() {
        if target < *weight {
            return index;
        }
        target -= weight;
    }
    0
}

/// Uniform index below `n`, or 0 when `n` is 0.
pub(crate) fn below(rng: &mut SampleRng, n: usize) -> usize {
    if n == 0 {
        0
    } else {
        rng.random_range(0..n)
    }
}
