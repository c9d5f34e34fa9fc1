//! Parallel loops on candle's CPU threads (the pool its own ops use, so that no second set of
//! threads competes with it for the cores).
//!
//! Two ways to share a forward call out: within each operation (rows of attention, panels of a
//! product), or whole parts of the batch, each thread running every layer for its own
//! sequences ([`for_each_part`]). Inside a part every loop runs on the calling thread: the pool
//! is busy with the parts, and the main thread calling into it again would wait on itself.

use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

thread_local! {
    /// Set while this thread runs a part of [`for_each_part`].
    static IN_PART: Cell<bool> = const { Cell::new(false) };
}

/// Whether an operation may share its work out over the pool (false inside a part).
pub(super) fn may_fan_out() -> bool {
    !IN_PART.get()
}

/// Threads a loop can use: the pool's workers and the calling thread.
pub(super) fn threads() -> usize {
    candle_core::utils::barrier_pool().n_workers() + 1
}

/// Runs `f(part)` for every part `0..parts`, the threads taking the next part as they finish
/// one (a thread the machine holds back does not hold the others up), with every loop inside a
/// part running on its thread.
pub(super) fn for_each_part(parts: usize, f: impl Fn(usize) + Sync) {
    let in_part = |part: usize| {
        let _part = PartGuard::enter();
        f(part);
    };
    if parts < 2 || !may_fan_out() {
        (0..parts).for_each(in_part);
        return;
    }
    let next = AtomicUsize::new(0);
    candle_core::utils::barrier_pool().execute(|_| loop {
        let part = next.fetch_add(1, Ordering::Relaxed);
        if part >= parts {
            break;
        }
        in_part(part);
    });
}

/// Marks the thread as running a part until dropped (a panicking part included).
struct PartGuard;

impl PartGuard {
    fn enter() -> Self {
        IN_PART.set(true);
        PartGuard
    }
}

impl Drop for PartGuard {
    fn drop(&mut self) {
        IN_PART.set(false);
    }
}

/// Calls `f(i, row)` for every `width`-wide row `i` of `out`, rows shared out over the threads.
pub(super) fn for_each_row(out: &mut [f32], width: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    assert!(width > 0 && out.len().is_multiple_of(width));
    let rows = out.len() / width;
    if rows < 2 || !may_fan_out() {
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
    use std::sync::atomic::{AtomicUsize, Ordering};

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

    #[test]
    fn parts_run_once_each_and_their_loops_stay_on_their_thread() {
        let parts = 3;
        let runs: Vec<AtomicUsize> = (0..parts).map(|_| AtomicUsize::new(0)).collect();
        super::for_each_part(parts, |part| {
            assert!(!super::may_fan_out());
            let mut out = vec![0f32; 40];
            super::for_each_row(&mut out, 4, |i, row| row.fill(i as f32));
            assert_eq!(out[39], 9.0);
            runs[part].fetch_add(1, Ordering::Relaxed);
        });
        assert!(super::may_fan_out());
        assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == 1));
    }
}
