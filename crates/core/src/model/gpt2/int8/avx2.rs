//! The AVX2 microkernel (no VNNI). As in the AVX-512 BW kernel, the offset weight bytes are
//! turned back into signed ones, `vpsignb` gives each activation its weight's sign (and zero
//! where the weight is zero), `vpmaddubsw` multiplies it by the weight's magnitude (at most
//! 2 x 127 x 127 per pair: nothing saturates) and `vpmaddwd` by ones sums a column's four
//! products into its 32-bit lane. A register then holds 8 whole columns, so no lanes are added
//! across at the end of a block. A pass covers 16 columns (each broadcast activation serves two
//! registers) and keeps its running sums in the tile, so that the dot products of the tile's
//! rows and the weight operands fit in the 16 registers (a kernel that kept the sums in
//! registers spilled). The dot products are the true products: no offset correction.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[cfg(target_arch = "x86_64")]
use super::{
    for_each_row_tile, scale_for, PanelJob, Q8Rows, BLOCK, GROUP, GROUPS_PER_BLOCK, PANEL,
    PANEL_BLOCK_BYTES, ROUNDING_SHIFT, WEIGHT_OFFSET,
};

/// Columns per pass: two registers of 8 columns x 4 depth bytes, so that each broadcast
/// activation serves 16 columns.
#[cfg(target_arch = "x86_64")]
const CHUNK: usize = 16;
/// Columns per register.
#[cfg(target_arch = "x86_64")]
const LANES: usize = 8;

#[cfg(target_arch = "x86_64")]
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2")
        && is_x86_feature_detected!("fma")
        && is_x86_feature_detected!("f16c")
}

/// # Safety
/// The CPU must have the features checked by [`available`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
pub(super) unsafe fn panel(job: &PanelJob<'_>, panel: usize) {
    for_each_row_tile!(job.activations.rows, |row, ROWS| {
        let mut tile = [[0f32; PANEL]; ROWS];
        for chunk in 0..PANEL / CHUNK {
            columns::<ROWS>(job, panel, row, chunk, &mut tile);
        }
        job.store(&mut tile, row, panel);
    });
}

/// Columns `chunk * 16..` of the panel for rows `row..row + ROWS`, added into `tile` block by
/// block (the sums stay in memory so that the dot products and weights keep the registers).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
fn columns<const ROWS: usize>(
    job: &PanelJob<'_>,
    panel: usize,
    row: usize,
    chunk: usize,
    tile: &mut [[f32; PANEL]; ROWS],
) {
    let (weights, scales) = (
        job.weights.panel_weights(panel),
        job.weights.panel_scales(panel),
    );
    let acts = job.activations;
    let to_signed = _mm256_set1_epi8(i8::MIN);
    let ones = _mm256_set1_epi16(1);
    for block in 0..job.weights.blocks {
        let block_weights = &weights[block * PANEL_BLOCK_BYTES..][..PANEL_BLOCK_BYTES];
        let values: [&[i8]; ROWS] = std::array::from_fn(|r| acts.block_values(row + r, block));
        let mut dots = [[_mm256_setzero_si256(); 2]; ROWS];
        for group in 0..GROUPS_PER_BLOCK {
            let bytes = &block_weights[(group * PANEL + chunk * CHUNK) * GROUP..][..CHUNK * GROUP];
            // SAFETY: `bytes` holds 64 bytes, two unaligned 32-byte loads.
            let signed = unsafe {
                [
                    _mm256_xor_si256(_mm256_loadu_si256(bytes.as_ptr().cast()), to_signed),
                    _mm256_xor_si256(_mm256_loadu_si256(bytes.as_ptr().add(32).cast()), to_signed),
                ]
            };
            let magnitudes = [_mm256_abs_epi8(signed[0]), _mm256_abs_epi8(signed[1])];
            for (dot, values) in dots.iter_mut().zip(&values) {
                let four = &values[group * GROUP..][..GROUP];
                let a = _mm256_set1_epi32(i32::from_le_bytes([
                    four[0] as u8,
                    four[1] as u8,
                    four[2] as u8,
                    four[3] as u8,
                ]));
                for half in 0..2 {
                    // w * a = |w| * (a with w's sign): |w| <= 127 is a valid unsigned operand.
                    let pairs =
                        _mm256_maddubs_epi16(magnitudes[half], _mm256_sign_epi8(a, signed[half]));
                    dot[half] = _mm256_add_epi32(dot[half], _mm256_madd_epi16(pairs, ones));
                }
            }
        }
        let block_scales = &scales[block * PANEL + chunk * CHUNK..][..CHUNK];
        // SAFETY: `block_scales` holds 16 f16 values, two unaligned 16-byte loads.
        let column_scales = unsafe {
            [
                _mm256_cvtph_ps(_mm_loadu_si128(block_scales.as_ptr().cast())),
                _mm256_cvtph_ps(_mm_loadu_si128(block_scales.as_ptr().add(LANES).cast())),
            ]
        };
        for (r, (sums, dot)) in tile.iter_mut().zip(&dots).enumerate() {
            let row_scale = _mm256_set1_ps(acts.scale(row + r, block));
            for half in 0..2 {
                let scale = _mm256_mul_ps(column_scales[half], row_scale);
                let at = chunk * CHUNK + half * LANES;
                // SAFETY: 8 f32 from column `at` stay inside the 32 of the row.
                unsafe {
                    let sum = _mm256_loadu_ps(sums.as_ptr().add(at));
                    let sum = _mm256_fmadd_ps(_mm256_cvtepi32_ps(dot[half]), scale, sum);
                    _mm256_storeu_ps(sums.as_mut_ptr().add(at), sum);
                }
            }
        }
    }
}

/// Quantizes the activation rows `xs` into `out`, a block of 32 values per four registers, with
/// the operations of `quantize_block` in its order (see the AVX-512 version): the same bytes.
///
/// # Safety
/// The CPU must have the features checked by [`available`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
pub(super) unsafe fn quantize(xs: &[f32], out: &mut Q8Rows) {
    let (values, scales, offsets) = out.parts_mut();
    assert_eq!(xs.len(), values.len());
    assert_eq!(xs.len(), scales.len() * BLOCK);
    let shift = _mm256_set1_ps(ROUNDING_SHIFT);
    let shift_bits = _mm256_set1_epi32(ROUNDING_SHIFT.to_bits() as i32);
    let (low, high) = (_mm256_set1_epi32(-127), _mm256_set1_epi32(127));
    let magnitude = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
    for (i, (block, q)) in xs
        .chunks_exact(BLOCK)
        .zip(values.chunks_exact_mut(BLOCK))
        .enumerate()
    {
        // SAFETY: `block` holds 32 f32 (four loads of 8); the values are stored as plain bytes.
        unsafe {
            let mut quarters = [_mm256_setzero_ps(); 4];
            // `max(abs, running)` keeps the running value where a lane is NaN, as f32::max does.
            let mut running = _mm256_setzero_ps();
            for (k, quarter) in quarters.iter_mut().enumerate() {
                *quarter = _mm256_loadu_ps(block.as_ptr().add(8 * k));
                running = _mm256_max_ps(_mm256_and_ps(*quarter, magnitude), running);
            }
            let mut lanes = [0f32; 8];
            _mm256_storeu_ps(lanes.as_mut_ptr(), running);
            let mut max = 0f32;
            for lane in lanes {
                max = max.max(lane);
            }
            let (scale, inverse) = scale_for(max);
            let inverse = _mm256_set1_ps(inverse);
            let mut sum = 0i32;
            for (k, x) in quarters.into_iter().enumerate() {
                let shifted = _mm256_add_ps(_mm256_mul_ps(x, inverse), shift);
                let rounded = _mm256_sub_epi32(_mm256_castps_si256(shifted), shift_bits);
                let clamped = _mm256_min_epi32(_mm256_max_epi32(rounded, low), high);
                let mut ints = [0i32; 8];
                _mm256_storeu_si256(ints.as_mut_ptr().cast(), clamped);
                for (byte, &v) in q[8 * k..8 * k + 8].iter_mut().zip(&ints) {
                    *byte = v as i8;
                    sum += v;
                }
            }
            scales[i] = scale;
            offsets[i] = -WEIGHT_OFFSET * sum;
        }
    }
}
