//! The AVX-512 VNNI microkernel: `vpdpbusd` multiplies the packed (offset, unsigned) weight bytes
//! of 16 columns by four broadcast signed activation bytes and sums each group of four into
//! the column's 32-bit lane, two registers covering a panel's 32 columns. Each weight register
//! serves every row of the tile.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[cfg(target_arch = "x86_64")]
use super::{
    for_each_row_tile, PanelJob, Q8Rows, GROUP, GROUPS_PER_BLOCK, PANEL, PANEL_BLOCK_BYTES,
};

#[cfg(target_arch = "x86_64")]
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512bw")
        && is_x86_feature_detected!("avx512vnni")
}

/// # Safety
/// The CPU must have the features checked by [`available`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn panel(job: &PanelJob<'_>, panel: usize) {
    for_each_row_tile!(job.activations.rows, |row, ROWS| {
        // A tile of few rows has few sums to add into: each is split into several chains
        // (added up once per block) so that consecutive `vpdpbusd` do not wait on each other.
        const CHAINS: usize = 4 / ROWS;
        let mut tile = tile::<ROWS, CHAINS>(job, panel, row);
        job.store(&mut tile, row, panel);
    });
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn tile<const ROWS: usize, const CHAINS: usize>(
    job: &PanelJob<'_>,
    panel: usize,
    row: usize,
) -> [[f32; PANEL]; ROWS] {
    let (weights, scales) = (
        job.weights.panel_weights(panel),
        job.weights.panel_scales(panel),
    );
    let acts = job.activations;
    let mut sums = [[_mm512_setzero_ps(); 2]; ROWS];
    for block in 0..job.weights.blocks {
        let block_weights = &weights[block * PANEL_BLOCK_BYTES..][..PANEL_BLOCK_BYTES];
        // Chain 0 starts from the offset correction, the others from zero; integer sums, so
        // the split changes no result. (Loops, not `array::from_fn` closures: a closure is a
        // function of its own, which the compiler did not always inline into this one.)
        let mut chains = [[[_mm512_setzero_si512(); 2]; ROWS]; CHAINS];
        for (r, sums) in chains[0].iter_mut().enumerate() {
            *sums = [_mm512_set1_epi32(acts.offset(row + r, block)); 2];
        }
        for group in 0..GROUPS_PER_BLOCK {
            let bytes = &block_weights[group * PANEL * GROUP..][..PANEL * GROUP];
            // SAFETY: `bytes` holds 128 bytes, two unaligned 64-byte loads.
            let (low, high) = unsafe {
                (
                    _mm512_loadu_si512(bytes.as_ptr().cast()),
                    _mm512_loadu_si512(bytes.as_ptr().add(64).cast()),
                )
            };
            for (r, dot) in chains[group % CHAINS].iter_mut().enumerate() {
                let a = _mm512_set1_epi32(acts.group_lane(row + r, block, group));
                dot[0] = _mm512_dpbusd_epi32(dot[0], low, a);
                dot[1] = _mm512_dpbusd_epi32(dot[1], high, a);
            }
        }
        // Summed into chain 0 in place: a copy of the array went through memcpy.
        let (dots, others) = chains.split_at_mut(1);
        let dots = &mut dots[0];
        for chain in others.iter() {
            for (dot, part) in dots.iter_mut().zip(chain) {
                dot[0] = _mm512_add_epi32(dot[0], part[0]);
                dot[1] = _mm512_add_epi32(dot[1], part[1]);
            }
        }
        add_scaled_block(
            &scales[block * PANEL..][..PANEL],
            acts,
            row,
            block,
            dots,
            &mut sums,
        );
    }
    rows_of(&sums)
}

/// Adds one block's integer dot products `dots` of the tile's rows, times the columns' scales
/// (`block_scales`, 32 f16 values) and each row's scale, into `sums`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) fn add_scaled_block<const ROWS: usize>(
    block_scales: &[u16],
    acts: &Q8Rows,
    row: usize,
    block: usize,
    dots: &[[__m512i; 2]; ROWS],
    sums: &mut [[__m512; 2]; ROWS],
) {
    assert_eq!(block_scales.len(), PANEL);
    // SAFETY: `block_scales` holds 32 f16 values, two unaligned 32-byte loads.
    let column_scales = unsafe {
        [
            _mm512_cvtph_ps(_mm256_loadu_si256(block_scales.as_ptr().cast())),
            _mm512_cvtph_ps(_mm256_loadu_si256(block_scales.as_ptr().add(16).cast())),
        ]
    };
    for r in 0..ROWS {
        let row_scale = _mm512_set1_ps(acts.scale(row + r, block));
        for half in 0..2 {
            let scale = _mm512_mul_ps(column_scales[half], row_scale);
            let dot = _mm512_cvtepi32_ps(dots[r][half]);
            sums[r][half] = _mm512_fmadd_ps(dot, scale, sums[r][half]);
        }
    }
}

/// The tile's sums as rows of 32 f32.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) fn rows_of<const ROWS: usize>(sums: &[[__m512; 2]; ROWS]) -> [[f32; PANEL]; ROWS] {
    let mut tile = [[0f32; PANEL]; ROWS];
    for r in 0..ROWS {
        // SAFETY: each row of `tile` holds 32 f32, two unaligned 64-byte stores.
        unsafe {
            _mm512_storeu_ps(tile[r].as_mut_ptr(), sums[r][0]);
            _mm512_storeu_ps(tile[r].as_mut_ptr().add(16), sums[r][1]);
        }
    }
    tile
}
