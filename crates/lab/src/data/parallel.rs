//! Generation spread over the machine's cores. Every sample is a pure function of its key
//! (see `rng`), so the result does not depend on the thread count.

use std::num::NonZeroUsize;
use std::thread;

use indicatif::ProgressBar;

use super::DataError;

/// `work(0) .. work(count - 1)` in order, computed on all cores, ticking `bar` once per item.
pub(crate) fn parallel_map<T: Send>(
    count: usize,
    bar: &ProgressBar,
    work: impl Fn(usize) -> Result<T, DataError> + Sync,
) -> Result<Vec<T>, DataError> {
    let threads = thread::available_parallelism()
        .map_or(1, NonZeroUsize::get)
        .clamp(1, count.max(1));
    let work = &work;
    let mut indexed: Vec<(usize, T)> = thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|first| {
                scope.spawn(move || {
                    // Interleaved indices keep the threads' loads even when sample costs vary.
                    (first..count)
                        .step_by(threads)
                        .map(|index| {
                            let item = work(index).map(|value| (index, value));
                            bar.inc(1);
                            item
                        })
                        .collect::<Result<Vec<_>, DataError>>()
                })
            })
            .collect();
        let mut all = Vec::with_capacity(count);
        for worker in workers {
            all.extend(worker.join().map_err(|_| DataError::Worker)??);
        }
        Ok::<_, DataError>(all)
    })?;
    indexed.sort_by_key(|(index, _)| *index);
    Ok(indexed.into_iter().map(|(_, value)| value).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_order_and_errors_propagate() {
        let bar = ProgressBar::hidden();
        let squares = parallel_map(50, &bar, |i| Ok(i * i)).unwrap();
        assert_eq!(squares, (0..50).map(|i| i * i).collect::<Vec<_>>());
        assert!(parallel_map(0, &bar, Ok).unwrap().is_empty());
        let failed = parallel_map(10, &bar, |i| {
            if i == 7 {
                Err(DataError::Worker)
            } else {
                Ok(i)
            }
        });
        assert!(matches!(failed, Err(DataError::Worker)));
    }
}
