//! Both loops of attention are one operation — adding `sum_i s[i] * rows[i * stride ..][..16]`
//! into 16 outputs: a query against a block of 16 transposed keys (stride 16, one row per
//! channel) and the score-weighted sum of value rows (stride `n_embd`, 16 channels at a time).
//! It is written for the vector units the CPU has, with a portable version that the others
//! must agree with (tests).

use super::{AttentionShape, LayerCache, KEY_BLOCK, MAX_HEAD_DIM};

/// Outputs of one [`Isa::weighted_rows`] call: one AVX-512 register.
const LANES: usize = 16;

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
    // The scale goes on the query once rather than on every score.
    let mut scaled = [0f32; MAX_HEAD_DIM];
    for (h, head_scores) in scores.chunks_exact_mut(stride).enumerate() {
        let q = &mut scaled[..d];
        for (q, &x) in q.iter_mut().zip(&query[h * d..(h + 1) * d]) {
            *q = x * shape.scale;
        }
        for (block, block_scores) in head_scores.chunks_exact_mut(KEY_BLOCK).enumerate() {
            let keys = &cache.keys[block * block_len + h * d * KEY_BLOCK..][..d * KEY_BLOCK];
            block_scores.fill(0.0);
            isa.weighted_rows(q, keys, KEY_BLOCK, block_scores);
        }
        isa.softmax(&mut head_scores[..visible]);
    }
    for (h, head_scores) in scores.chunks_exact(stride).enumerate() {
        for first in (h * d..(h + 1) * d).step_by(LANES) {
            let width = LANES.min((h + 1) * d - first);
            isa.weighted_rows(
                &head_scores[..visible],
                &cache.values[first..],
                c,
                &mut out[first..first + width],
            );
        }
    }
}

/// Softmax written so that the compiler vectorises it for whichever vector unit the caller
/// enables: maxima and sums kept per lane, and [`exp_of_nonpositive`] instead of the library
/// `exp` (a scalar call per score, which cost as much as the rest of the attention).
#[inline(always)]
fn softmax_in_lanes(scores: &mut [f32]) {
    let pick_max = |m: f32, s: f32| if s > m { s } else { m };
    let mut maxima = [f32::NEG_INFINITY; LANES];
    let mut chunks = scores.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (m, &s) in maxima.iter_mut().zip(chunk) {
            *m = pick_max(*m, s);
        }
    }
    let tail_max = chunks
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |m, &s| pick_max(m, s));
    let max = maxima.iter().fold(tail_max, |m, &s| pick_max(m, s));
    let mut sums = [0f32; LANES];
    let mut chunks = scores.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        for (sum, s) in sums.iter_mut().zip(chunk.iter_mut()) {
            *s = exp_of_nonpositive(*s - max);
            *sum += *s;
        }
    }
    let mut total = 0.0;
    for s in chunks.into_remainder() {
        *s = exp_of_nonpositive(*s - max);
        total += *s;
    }
    let inverse = 1.0 / (total + sums.iter().sum::<f32>());
    for s in scores.iter_mut() {
        *s *= inverse;
    }
}

/// `e^x` for `-87 <= x <= 0` within 3 ulp (below, `e^-87`, which next to the largest score's
/// 1 is as good as 0): `x = n ln 2 + r` with `|r| <= ln 2 / 2`,
/// `e^r` by its Taylor polynomial of degree 7, `2^n` put straight into the exponent bits.
/// Plain multiplies and adds, so every vector width computes the same bits.
#[inline(always)]
fn exp_of_nonpositive(x: f32) -> f32 {
    // 1.5 * 2^23: adding it rounds to an integer, which then sits in the low mantissa bits.
    const SHIFT: f32 = 12_582_912.0;
    // ln 2 in two parts, the first with trailing zero bits so that n * LN2_HIGH is exact.
    const LN2_HIGH: f32 = 0.693_145_75;
    const LN2_LOW: f32 = 1.428_606_8e-6;
    let x = if x < -87.0 { -87.0 } else { x };
    let shifted = x * std::f32::consts::LOG2_E + SHIFT;
    let n = shifted - SHIFT;
    let r = x - n * LN2_HIGH - n * LN2_LOW;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    let n = shifted.to_bits() as i32 - SHIFT.to_bits() as i32;
    p * f32::from_bits(((n + 127) as u32) << 23)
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

    /// Adds `sum_i scalars[i] * rows[i * stride ..][..out.len()]` into `out` (at most 16).
    fn weighted_rows(self, scalars: &[f32], rows: &[f32], stride: usize, out: &mut [f32]) {
        assert!(out.len() <= LANES);
        if let Some(last) = scalars.len().checked_sub(1) {
            assert!(rows.len() >= last * stride + out.len());
        }
        match self {
            // SAFETY: `detect` only picks an ISA the CPU has; the asserts keep every read
            // inside `rows`.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { x86::weighted_rows_avx512(scalars, rows, stride, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { x86::weighted_rows_avx2(scalars, rows, stride, out) },
            Isa::Portable => weighted_rows_portable(scalars, rows, stride, out),
        }
    }

    /// Turns `scores` into their softmax, in place.
    fn softmax(self, scores: &mut [f32]) {
        match self {
            // SAFETY: `detect` only picks an ISA the CPU has.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { x86::softmax_avx512(scores) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { x86::softmax_avx2(scores) },
            Isa::Portable => softmax_in_lanes(scores),
        }
    }
}

fn weighted_rows_portable(scalars: &[f32], rows: &[f32], stride: usize, out: &mut [f32]) {
    for (i, &s) in scalars.iter().enumerate() {
        for (o, &x) in out.iter_mut().zip(&rows[i * stride..]) {
            *o += s * x;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn softmax_avx512(scores: &mut [f32]) {
        super::softmax_in_lanes(scores)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn softmax_avx2(scores: &mut [f32]) {
        super::softmax_in_lanes(scores)
    }

    /// Independent sums (rows i mod 4), so that the multiply-adds do not wait on each other's
    /// latency; masked loads and stores for fewer than 16 outputs.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn weighted_rows_avx512(
        scalars: &[f32],
        rows: &[f32],
        stride: usize,
        out: &mut [f32],
    ) {
        let mask: __mmask16 = if out.len() == 16 {
            !0
        } else {
            (1u16 << out.len()) - 1
        };
        let base = rows.as_ptr();
        let mut acc = [_mm512_setzero_ps(); 4];
        let mut i = 0;
        while i + 4 <= scalars.len() {
            for (k, a) in acc.iter_mut().enumerate() {
                let row = _mm512_maskz_loadu_ps(mask, base.add((i + k) * stride));
                *a = _mm512_fmadd_ps(_mm512_set1_ps(scalars[i + k]), row, *a);
            }
            i += 4;
        }
        while i < scalars.len() {
            let row = _mm512_maskz_loadu_ps(mask, base.add(i * stride));
            acc[0] = _mm512_fmadd_ps(_mm512_set1_ps(scalars[i]), row, acc[0]);
            i += 1;
        }
        let sum = _mm512_add_ps(_mm512_add_ps(acc[0], acc[1]), _mm512_add_ps(acc[2], acc[3]));
        let o = out.as_mut_ptr();
        _mm512_mask_storeu_ps(o, mask, _mm512_add_ps(sum, _mm512_maskz_loadu_ps(mask, o)));
    }

    /// Both registers of 8 outputs at once, four independent sums each (rows i mod 4), so that
    /// eight multiply-adds are in flight rather than waiting on each other's latency; outputs
    /// beyond whole registers go through the portable loop.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn weighted_rows_avx2(
        scalars: &[f32],
        rows: &[f32],
        stride: usize,
        out: &mut [f32],
    ) {
        const CHAINS: usize = 4;
        let base = rows.as_ptr();
        let done = if out.len() == 16 {
            let mut acc = [[_mm256_setzero_ps(); 2]; CHAINS];
            let mut i = 0;
            while i + CHAINS <= scalars.len() {
                for (k, a) in acc.iter_mut().enumerate() {
                    let row = base.add((i + k) * stride);
                    let s = _mm256_set1_ps(scalars[i + k]);
                    a[0] = _mm256_fmadd_ps(s, _mm256_loadu_ps(row), a[0]);
                    a[1] = _mm256_fmadd_ps(s, _mm256_loadu_ps(row.add(8)), a[1]);
                }
                i += CHAINS;
            }
            for (k, &scalar) in scalars[i..].iter().enumerate() {
                let row = base.add((i + k) * stride);
                let s = _mm256_set1_ps(scalar);
                acc[k][0] = _mm256_fmadd_ps(s, _mm256_loadu_ps(row), acc[k][0]);
                acc[k][1] = _mm256_fmadd_ps(s, _mm256_loadu_ps(row.add(8)), acc[k][1]);
            }
            let o = out.as_mut_ptr();
            for (half, at) in [o, o.add(8)].into_iter().enumerate() {
                let sum = _mm256_add_ps(
                    _mm256_add_ps(acc[0][half], acc[1][half]),
                    _mm256_add_ps(acc[2][half], acc[3][half]),
                );
                _mm256_storeu_ps(at, _mm256_add_ps(sum, _mm256_loadu_ps(at)));
            }
            16
        } else {
            0
        };
        super::weighted_rows_portable(scalars, &rows[done..], stride, &mut out[done..]);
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
    fn the_polynomial_exp_is_within_three_ulp_of_the_exact_one() {
        let mut x = 0.0f32;
        while x > -87.0 {
            let (ours, exact) = (exp_of_nonpositive(x), f64::from(x).exp());
            let ulp = f64::from(f32::EPSILON) * exact;
            assert!(
                (f64::from(ours) - exact).abs() <= 3.0 * ulp,
                "e^{x}: {ours} vs {exact}"
            );
            x -= 0.0137;
        }
        assert_eq!(exp_of_nonpositive(0.0), 1.0);
        assert!(exp_of_nonpositive(-1e4) < 1e-37);
    }

    #[test]
    fn every_softmax_gives_the_plain_one_bit_for_bit_across_isas() {
        for n in [1, 5, 16, 17, 40, 200] {
            let scores: Vec<f32> = wave(n, 0.3).iter().map(|s| s * 9.0).collect();
            let max = scores.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let exps: Vec<f64> = scores.iter().map(|&s| f64::from(s - max).exp()).collect();
            let total: f64 = exps.iter().sum();
            let mut first: Option<Vec<f32>> = None;
            for isa in available() {
                let mut ours = scores.clone();
                isa.softmax(&mut ours);
                for (a, e) in ours.iter().zip(&exps) {
                    assert!((f64::from(*a) - e / total).abs() < 1e-6, "{isa:?} {n}");
                }
                match &first {
                    Some(expected) => assert_eq!(&ours, expected, "{isa:?} {n}"),
                    None => first = Some(ours),
                }
            }
        }
    }

    #[test]
    fn every_kernel_agrees_with_the_portable_loop() {
        // (rows, stride, outputs): key blocks of heads 1-64 wide, value chunks of 16 and less.
        for (n, stride, width) in [
            (1, 16, 16),
            (3, 16, 16),
            (37, 16, 16),
            (64, 16, 16),
            (1, 40, 5),
            (7, 40, 13),
            (33, 40, 16),
            (16, 24, 8),
        ] {
            let (scalars, rows) = (wave(n, 0.7), wave((n - 1) * stride + width, 2.0));
            let mut expected = wave(width, 5.0);
            weighted_rows_portable(&scalars, &rows, stride, &mut expected);
            for isa in available() {
                let mut out = wave(width, 5.0);
                isa.weighted_rows(&scalars, &rows, stride, &mut out);
                for (a, b) in out.iter().zip(&expected) {
                    assert!((a - b).abs() < 1e-4, "{isa:?} {n} x {width}: {a} vs {b}");
                }
            }
        }
    }
}
