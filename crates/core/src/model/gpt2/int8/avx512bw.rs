//! The AVX-512 microkernel for CPUs without VNNI (Skylake-SP and the like): the same panels
//! and register blocking as the VNNI kernel, with `vpdpbusd` spelled out. The offset weight
//! bytes are turned back into signed ones; the activation they meet takes each weight's sign
//! and `vpmaddubsw` multiplies it by the weight's magnitude (at most 2 x 127 x 127 per pair, so
//! nothing saturates), then `vpmaddwd` by ones sums each column's four products into its 32-bit
//! lane. Magnitudes and signs are worked out once per group for all the tile's rows. The sums
//! are the true products, so no offset correction is added.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[cfg(target_arch = "x86_64")]
use super::avx512::{add_scaled_block, rows_of};
#[cfg(target_arch = "x86_64")]
use super::{
    for_each_row_tile, scale_for, PanelJob, Q8Rows, BLOCK, GROUP, GROUPS_PER_BLOCK, PANEL,
    PANEL_BLOCK_BYTES, ROUNDING_SHIFT, WEIGHT_OFFSET,
};

#[cfg(target_arch = "x86_64")]
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bw")
}

/// # Safety
/// The CPU must have the features checked by [`available`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
pub(super) unsafe fn panel(job: &PanelJob<'_>, panel: usize) {
    for_each_row_tile!(job.activations.rows, |row, ROWS| {
        let mut tile = tile::<ROWS>(job, panel, row);
        job.store(&mut tile, row, panel);
    });
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
fn tile<const ROWS: usize>(job: &PanelJob<'_>, panel: usize, row: usize) -> [[f32; PANEL]; ROWS] {
    let (weights, scales) = (
        job.weights.panel_weights(panel),
        job.weights.panel_scales(panel),
    );
    let acts = job.activations;
    let to_signed = _mm512_set1_epi8(i8::MIN);
    let ones = _mm512_set1_epi16(1);
    let zero = _mm512_setzero_si512();
    let mut sums = [[_mm512_setzero_ps(); 2]; ROWS];
    for block in 0..job.weights.blocks {
        let block_weights = &weights[block * PANEL_BLOCK_BYTES..][..PANEL_BLOCK_BYTES];
        let mut dots = [[_mm512_setzero_si512(); 2]; ROWS];
        for group in 0..GROUPS_PER_BLOCK {
            let bytes = &block_weights[group * PANEL * GROUP..][..PANEL * GROUP];
            // Shared by the tile's rows: each weight's magnitude and sign.
            // SAFETY: `bytes` holds 128 bytes, two unaligned 64-byte loads.
            let (magnitudes, negative) = unsafe {
                let signed = [
                    _mm512_xor_si512(_mm512_loadu_si512(bytes.as_ptr().cast()), to_signed),
                    _mm512_xor_si512(_mm512_loadu_si512(bytes.as_ptr().add(64).cast()), to_signed),
                ];
                (
                    [_mm512_abs_epi8(signed[0]), _mm512_abs_epi8(signed[1])],
                    [
                        _mm512_movepi8_mask(signed[0]),
                        _mm512_movepi8_mask(signed[1]),
                    ],
                )
            };
            for (r, dot) in dots.iter_mut().enumerate() {
                let a = _mm512_set1_epi32(acts.group_lane(row + r, block, group));
                for half in 0..2 {
                    // w * a = |w| * (a with w's sign): |w| <= 127 is a valid unsigned operand.
                    let a = _mm512_mask_sub_epi8(a, negative[half], zero, a);
                    let pairs = _mm512_maddubs_epi16(magnitudes[half], a);
                    dot[half] = _mm512_add_epi32(dot[half], _mm512_madd_epi16(pairs, ones));
                }
            }
        }
        add_scaled_block(
            &scales[block * PANEL..][..PANEL],
            acts,
            row,
            block,
            &dots,
            &mut sums,
        );
    }
    rows_of(&sums)
}

/// Quantizes the activation rows `xs` into `out`, a block of 32 values per two registers: the
/// same operations, in the same order, as `quantize_block` (the largest magnitude, its
/// 127th, the reciprocal, the rounding by adding 1.5 * 2^23), so the same bytes.
///
/// # Safety
/// The CPU must have the features checked by [`available`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
pub(super) unsafe fn quantize(xs: &[f32], out: &mut Q8Rows) {
    let (values, scales, offsets) = out.parts_mut();
    assert_eq!(xs.len(), values.len());
    assert_eq!(xs.len(), scales.len() * BLOCK);
    let shift = _mm512_set1_ps(ROUNDING_SHIFT);
    let shift_bits = _mm512_set1_epi32(ROUNDING_SHIFT.to_bits() as i32);
    let (low, high) = (_mm512_set1_epi32(-127), _mm512_set1_epi32(127));
    for (i, (block, q)) in xs
        .chunks_exact(BLOCK)
        .zip(values.chunks_exact_mut(BLOCK))
        .enumerate()
    {
        // SAFETY: `block` holds 32 f32 and `q` 32 bytes: two loads and two stores of 16 each.
        unsafe {
            let halves = [
                _mm512_loadu_ps(block.as_ptr()),
                _mm512_loadu_ps(block.as_ptr().add(16)),
            ];
            // `max(abs, running)` keeps the running value where a lane is NaN, as f32::max does.
            let zero = _mm512_setzero_ps();
            let max = _mm512_reduce_max_ps(_mm512_max_ps(
                _mm512_max_ps(_mm512_abs_ps(halves[0]), zero),
                _mm512_max_ps(_mm512_abs_ps(halves[1]), zero),
            ));
            let (scale, inverse) = scale_for(max);
            let inverse = _mm512_set1_ps(inverse);
            let mut sum = _mm512_setzero_si512();
            for (half, x) in halves.into_iter().enumerate() {
                let shifted = _mm512_add_ps(_mm512_mul_ps(x, inverse), shift);
                let rounded = _mm512_sub_epi32(_mm512_castps_si512(shifted), shift_bits);
                let clamped = _mm512_min_epi32(_mm512_max_epi32(rounded, low), high);
                sum = _mm512_add_epi32(sum, clamped);
                _mm_storeu_si128(
                    q.as_mut_ptr().add(16 * half).cast(),
                    _mm512_cvtepi32_epi8(clamped),
                );
            }
            scales[i] = scale;
            offsets[i] = -WEIGHT_OFFSET * _mm512_reduce_add_epi32(sum);
        }
    }
}
