//! The AVX2 microkernel (no VNNI): weight bytes widened to 16 bits and multiplied by the
//! broadcast activations with `vpmaddwd`, which is exact for these ranges (the byte form,
//! `vpmaddubsw`, saturates at 16 bits). A panel is done 8 columns at a time, each column's four
//! depth values spread over two lanes that are added pairwise at the end of each block.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[cfg(target_arch = "x86_64")]
use super::{for_each_row_tile, PanelJob, GROUP, GROUPS_PER_BLOCK, PANEL, PANEL_BLOCK_BYTES};

/// Columns per pass: two registers of four columns x four depth values (as 16-bit pairs).
#[cfg(target_arch = "x86_64")]
const CHUNK: usize = 8;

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

/// Columns `chunk * 8..` of the panel for rows `row..row + ROWS`, into `tile`.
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
    let mut sums = [_mm256_setzero_ps(); ROWS];
    for block in 0..job.weights.blocks {
        let block_weights = &weights[block * PANEL_BLOCK_BYTES..][..PANEL_BLOCK_BYTES];
        // Lanes 2c and 2c + 1 of `pairs[r][0]` sum column c's products (c < 4), `[1]` the rest.
        let mut pairs = [[_mm256_setzero_si256(); 2]; ROWS];
        for group in 0..GROUPS_PER_BLOCK {
            let bytes = &block_weights[(group * PANEL + chunk * CHUNK) * GROUP..][..CHUNK * GROUP];
            // SAFETY: `bytes` holds 32 bytes, two unaligned 16-byte loads.
            let (low, high) = unsafe {
                (
                    _mm256_cvtepu8_epi16(_mm_loadu_si128(bytes.as_ptr().cast())),
                    _mm256_cvtepu8_epi16(_mm_loadu_si128(bytes.as_ptr().add(16).cast())),
                )
            };
            for (r, pair) in pairs.iter_mut().enumerate() {
                let a = acts.group_lane(row + r, block, group);
                let a = _mm256_cvtepi8_epi16(_mm_set1_epi32(a));
                pair[0] = _mm256_add_epi32(pair[0], _mm256_madd_epi16(low, a));
                pair[1] = _mm256_add_epi32(pair[1], _mm256_madd_epi16(high, a));
            }
        }
        let block_scales = &scales[block * PANEL + chunk * CHUNK..][..CHUNK];
        // SAFETY: `block_scales` holds 8 f16 values, one unaligned 16-byte load.
        let column_scales =
            unsafe { _mm256_cvtph_ps(_mm_loadu_si128(block_scales.as_ptr().cast())) };
        for r in 0..ROWS {
            // hadd gives columns 0 1 4 5 | 2 3 6 7; the permute puts them in order.
            let dots = _mm256_hadd_epi32(pairs[r][0], pairs[r][1]);
            let dots = _mm256_permute4x64_epi64::<0b11_01_10_00>(dots);
            let dots = _mm256_add_epi32(dots, _mm256_set1_epi32(acts.offset(row + r, block)));
            let scale = _mm256_mul_ps(column_scales, _mm256_set1_ps(acts.scale(row + r, block)));
            sums[r] = _mm256_fmadd_ps(_mm256_cvtepi32_ps(dots), scale, sums[r]);
        }
    }
    for r in 0..ROWS {
        // SAFETY: 8 f32 from column chunk * 8 stay inside the 32 of the row.
        unsafe { _mm256_storeu_ps(tile[r].as_mut_ptr().add(chunk * CHUNK), sums[r]) };
    }
}
