//! Row-parallel loops on candle's CPU threads (the pool its own ops use, so that no second set
//! of threads competes with it for the cores).

/// Calls `f(i, row)` for every `width`-wide row `i` of `out`, rows shared out over the threads.
pub(super) fn for_each_row(out: &mut [f32], width: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    assert!(width > 0 && out.len().is_multiple_of(width));
    let rows = out.len() / width;
    if rows < 2 {
        out.chunks_exact_mut(width)
            .enumerate()
            .for_each(|(i, row)| f(i, row));
        return;
    }
    let base = SharedRows(out.as_mut_ptr());
    let base = &base;
    candle_core::utils::barrier_pool().execute_chunked(rows, |range| {
        for i in range {
            // SAFETY: the pool hands out each index once, so the rows borrowed here are
            // disjoint, and `out` outlives the call.
            let row = unsafe { std::slice::from_raw_parts_mut(base.0.add(i * width), width) };
            f(i, row);
        }
    });
}

struct SharedRows(*mut f32);
// SAFETY: only ever used to hand each thread rows that no other thread touches.
unsafe impl Sync for SharedRows {}

#[cfg(test)]
mod tests {
    #[test]
    fn every_row_is_visited_once() {
        for rows in [0, 1, 2, 7, 100] {
            let mut out = vec![0f32; rows * 3];
            super::for_each_row(&mut out, 3, |i, row| {
                for (j, x) in row.iter_mut().enumerate() {
                    *x += (i * 3 + j) as f32;
                }
            });
            let expected: Vec<f32> = (0..rows * 3).map(|v| v as f32).collect();
            assert_eq!(out, expected);
        }
    }
}
