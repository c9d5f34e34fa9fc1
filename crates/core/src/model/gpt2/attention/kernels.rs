//! The two loops of attention — a query against a block of 16 transposed keys, and the
//! score-weighted sum of value rows — for the vector units the CPU has, with a portable
//! version that the others must agree with (tests).

use super::{AttentionShape, LayerCache, KEY_BLOCK};

/// Fills the scores (`stride` per head) and adds the attended values into `out`.
pub(super) fn attend(
    shape: &AttentionShape,
    query: &[f32],
    cache: &LayerCache,
    visible: usize,
    stride: usize,
    scores: &mut [f32],
    out: &mut [f32],
) {
    let isa = Isa::detect();
    let d = shape.head_dim;
    let c = shape.heads * d;
    let block_len = c * KEY_BLOCK;
    for (h, head_scores) in scores.chunks_exact_mut(stride).enumerate() {
        let q = &query[h * d..(h + 1) * d];
        for (block, block_scores) in head_scores.chunks_exact_mut(KEY_BLOCK).enumerate() {
            let keys = &cache.keys[block * block_len + h * d * KEY_BLOCK..][..d * KEY_BLOCK];
            let sums = isa.block_dot(q, keys);
            for (s, sum) in block_scores.iter_mut().zip(sums) {
                *s = sum * shape.scale;
            }
        }
        softmax(&mut head_scores[..visible]);
    }
    let values = &cache.values[..visible * c];
    for (h, head_scores) in scores.chunks_exact(stride).enumerate() {
        let channels = h * d..(h + 1) * d;
        isa.weighted_sum(
            &head_scores[..visible],
            values,
            c,
            channels.start,
            &mut out[channels],
        );
    }
}

fn softmax(scores: &mut [f32]) {
    let max = scores.iter().fold(f32::NEG_INFINITY, |m, &s| m.max(s));
    let mut total = 0.0;
    for score in scores.iter_mut() {
        *score = (*score - max).exp();
        total += *score;
    }
    let inverse = 1.0 / total;
    for score in scores.iter_mut() {
        *score *= inverse;
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl Isa {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    /// `q . key` for each of the 16 positions of a key block (`keys`: per channel, the
    /// channel's value at the 16 positions).
    fn block_dot(self, q: &[f32], keys: &[f32]) -> [f32; KEY_BLOCK] {
        debug_assert_eq!(keys.len(), q.len() * KEY_BLOCK);
        match self {
            // SAFETY: `detect` only picks an ISA the CPU has; `keys` holds 16 values per
            // channel of `q`, which is all the kernels read.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { x86::block_dot_avx512(q, keys) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { x86::block_dot_avx2(q, keys) },
            Isa::Portable => block_dot_portable(q, keys),
        }
    }

    /// Adds `sum_t weights[t] * values[t * c + first ..][..out.len()]` into `out`.
    fn weighted_sum(
        self,
        weights: &[f32],
        values: &[f32],
        c: usize,
        first: usize,
        out: &mut [f32],
    ) {
        assert!(values.len() >= weights.len() * c && first + out.len() <= c);
        match self {
            // SAFETY: `detect` only picks an ISA the CPU has; the assert keeps every read
            // inside `values`.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { x86::weighted_sum_avx512(weights, values, c, first, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { x86::weighted_sum_avx2(weights, values, c, first, out) },
            Isa::Portable => weighted_sum_portable(weights, values, c, first, out),
        }
    }
}

fn block_dot_portable(q: &[f32], keys: &[f32]) -> [f32; KEY_BLOCK] {
    let mut sums = [0f32; KEY_BLOCK];
    for (&qj, channel) in q.iter().zip(keys.chunks_exact(KEY_BLOCK)) {
        for (s, &k) in sums.iter_mut().zip(channel) {
            *s += qj * k;
        }
    }
    sums
}

fn weighted_sum_portable(weights: &[f32], values: &[f32], c: usize, first: usize, out: &mut [f32]) {
    for (&w, row) in weights.iter().zip(values.chunks_exact(c)) {
        for (o, &x) in out.iter_mut().zip(&row[first..]) {
            *o += w * x;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::KEY_BLOCK;

    /// Four independent accumulators (channels j mod 4) so that the multiply-adds do not wait
    /// on each other's latency.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn block_dot_avx512(q: &[f32], keys: &[f32]) -> [f32; KEY_BLOCK] {
        let k = keys.as_ptr();
        let mut acc = [_mm512_setzero_ps(); 4];
        let mut j = 0;
        while j + 4 <= q.len() {
            for (i, a) in acc.iter_mut().enumerate() {
                let row = _mm512_loadu_ps(k.add((j + i) * KEY_BLOCK));
                *a = _mm512_fmadd_ps(_mm512_set1_ps(q[j + i]), row, *a);
            }
            j += 4;
        }
        while j < q.len() {
            let row = _mm512_loadu_ps(k.add(j * KEY_BLOCK));
            acc[0] = _mm512_fmadd_ps(_mm512_set1_ps(q[j]), row, acc[0]);
            j += 1;
        }
        let total = _mm512_add_ps(_mm512_add_ps(acc[0], acc[1]), _mm512_add_ps(acc[2], acc[3]));
        let mut sums = [0f32; KEY_BLOCK];
        _mm512_storeu_ps(sums.as_mut_ptr(), total);
        sums
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn block_dot_avx2(q: &[f32], keys: &[f32]) -> [f32; KEY_BLOCK] {
        let k = keys.as_ptr();
        // [accumulator][half of the block]
        let mut acc = [[_mm256_setzero_ps(); 2]; 2];
        let mut j = 0;
        while j + 2 <= q.len() {
            for (i, a) in acc.iter_mut().enumerate() {
                let qj = _mm256_set1_ps(q[j + i]);
                let row = k.add((j + i) * KEY_BLOCK);
                a[0] = _mm256_fmadd_ps(qj, _mm256_loadu_ps(row), a[0]);
                a[1] = _mm256_fmadd_ps(qj, _mm256_loadu_ps(row.add(8)), a[1]);
            }
            j += 2;
        }
        if j < q.len() {
            let qj = _mm256_set1_ps(q[j]);
            let row = k.add(j * KEY_BLOCK);
            acc[0][0] = _mm256_fmadd_ps(qj, _mm256_loadu_ps(row), acc[0][0]);
            acc[0][1] = _mm256_fmadd_ps(qj, _mm256_loadu_ps(row.add(8)), acc[0][1]);
        }
        let mut sums = [0f32; KEY_BLOCK];
        _mm256_storeu_ps(sums.as_mut_ptr(), _mm256_add_ps(acc[0][0], acc[1][0]));
        _mm256_storeu_ps(
            sums.as_mut_ptr().add(8),
            _mm256_add_ps(acc[0][1], acc[1][1]),
        );
        sums
    }

    /// 16 channels at a time (masked at the end of `out`), two accumulators over alternate
    /// positions.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn weighted_sum_avx512(
        weights: &[f32],
        values: &[f32],
        c: usize,
        first: usize,
        out: &mut [f32],
    ) {
        let v = values.as_ptr();
        let mut channel = 0;
        while channel < out.len() {
            let width = (out.len() - channel).min(16);
            let mask: __mmask16 = if width == 16 { !0 } else { (1u16 << width) - 1 };
            let column = v.add(first + channel);
            let mut acc = [_mm512_setzero_ps(); 2];
            let mut t = 0;
            while t + 2 <= weights.len() {
                for (i, a) in acc.iter_mut().enumerate() {
                    let row = _mm512_maskz_loadu_ps(mask, column.add((t + i) * c));
                    *a = _mm512_fmadd_ps(_mm512_set1_ps(weights[t + i]), row, *a);
                }
                t += 2;
            }
            if t < weights.len() {
                let row = _mm512_maskz_loadu_ps(mask, column.add(t * c));
                acc[0] = _mm512_fmadd_ps(_mm512_set1_ps(weights[t]), row, acc[0]);
            }
            let o = out.as_mut_ptr().add(channel);
            let sum = _mm512_add_ps(
                _mm512_add_ps(acc[0], acc[1]),
                _mm512_maskz_loadu_ps(mask, o),
            );
            _mm512_mask_storeu_ps(o, mask, sum);
            channel += width;
        }
    }

    /// 8 channels at a time (the last few plainly), two accumulators over alternate positions.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn weighted_sum_avx2(
        weights: &[f32],
        values: &[f32],
        c: usize,
        first: usize,
        out: &mut [f32],
    ) {
        let v = values.as_ptr();
        let whole = out.len() / 8 * 8;
        let mut channel = 0;
        while channel < whole {
            let column = v.add(first + channel);
            let mut acc = [_mm256_setzero_ps(); 2];
            let mut t = 0;
            while t + 2 <= weights.len() {
                for (i, a) in acc.iter_mut().enumerate() {
                    let row = _mm256_loadu_ps(column.add((t + i) * c));
                    *a = _mm256_fmadd_ps(_mm256_set1_ps(weights[t + i]), row, *a);
                }
                t += 2;
            }
            if t < weights.len() {
                let row = _mm256_loadu_ps(column.add(t * c));
                acc[0] = _mm256_fmadd_ps(_mm256_set1_ps(weights[t]), row, acc[0]);
            }
            let o = out.as_mut_ptr().add(channel);
            _mm256_storeu_ps(
                o,
                _mm256_add_ps(_mm256_add_ps(acc[0], acc[1]), _mm256_loadu_ps(o)),
            );
            channel += 8;
        }
        super::weighted_sum_portable(weights, values, c, first + whole, &mut out[whole..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn available() -> Vec<Isa> {
        let mut all = vec![Isa::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                all.push(Isa::Avx2);
            }
            if is_x86_feature_detected!("avx512f") {
                all.push(Isa::Avx512);
            }
        }
        all
    }

    fn wave(n: usize, salt: f32) -> Vec<f32> {
        (0..n).map(|i| (i as f32 * 0.61 + salt).sin()).collect()
    }

    #[test]
    fn every_kernel_agrees_with_the_portable_loops() {
        for d in [1, 3, 8, 32, 37, 64] {
            let (q, keys) = (wave(d, 0.3), wave(d * KEY_BLOCK, 1.1));
            let expected = block_dot_portable(&q, &keys);
            for isa in available() {
                for (a, b) in isa.block_dot(&q, &keys).iter().zip(&expected) {
                    assert!((a - b).abs() < 1e-4, "{isa:?} d {d}: {a} vs {b}");
                }
            }
        }
        let c = 40;
        for (positions, first, width) in [(1, 0, 40), (7, 3, 21), (16, 8, 32), (33, 0, 5)] {
            let (weights, values) = (wave(positions, 0.7), wave(positions * c, 2.0));
            let mut expected = wave(width, 5.0);
            weighted_sum_portable(&weights, &values, c, first, &mut expected);
            for isa in available() {
                let mut out = wave(width, 5.0);
                isa.weighted_sum(&weights, &values, c, first, &mut out);
                for (a, b) in out.iter().zip(&expected) {
                    assert!(
                        (a - b).abs() < 1e-4,
                        "{isa:?} {positions} x {width}: {a} vs {b}"
                    );
                }
            }
        }
    }
}
