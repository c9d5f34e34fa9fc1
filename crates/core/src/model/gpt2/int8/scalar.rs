//! The portable microkernel, and the reference the SIMD ones must match bit for bit: the same
//! integer block dot products, scaled and summed in the same order (one fused multiply-add
//! per block).

use super::{
    for_each_row_tile, PanelJob, BLOCK, GROUP, GROUPS_PER_BLOCK, PANEL, PANEL_BLOCK_BYTES,
};

pub(super) fn panel(job: &PanelJob<'_>, panel: usize) {
    for_each_row_tile!(job.activations.rows, |row, ROWS| {
        let mut tile = tile::<ROWS>(job, panel, row);
        job.store(&mut tile, row, panel);
    });
}

fn tile<const ROWS: usize>(job: &PanelJob<'_>, panel: usize, row: usize) -> [[f32; PANEL]; ROWS] {
    let (weights, scales) = (
        job.weights.panel_weights(panel),
        job.weights.panel_scales(panel),
    );
    let acts = job.activations;
    let mut tile = [[0f32; PANEL]; ROWS];
    for block in 0..job.weights.blocks {
        let block_weights = &weights[block * PANEL_BLOCK_BYTES..][..PANEL_BLOCK_BYTES];
        let block_scales = &scales[block * PANEL..][..PANEL];
        for (r, sums) in tile.iter_mut().enumerate() {
            let values = acts.block_values(row + r, block);
            for (column, sum) in sums.iter_mut().enumerate() {
                let mut dot = acts.offset(row + r, block);
                for group in 0..GROUPS_PER_BLOCK {
                    let w = &block_weights[(group * PANEL + column) * GROUP..][..GROUP];
                    let a = &values[group * GROUP..][..GROUP];
                    dot += w
                        .iter()
                        .zip(a)
                        .map(|(&w, &a)| w as i32 * a as i32)
                        .sum::<i32>();
                }
                let scale = half::f16::from_bits(block_scales[column]).to_f32();
                *sum = (dot as f32).mul_add(scale * acts.scale(row + r, block), *sum);
            }
        }
    }
    debug_assert_eq!(BLOCK, GROUP * GROUPS_PER_BLOCK);
    tile
}
