//! Offline work spread over the machine's cores: [`map_indexed`] runs independent units
//! (a sweep window, a calibration window, a network) on a few threads, each thread with
//! its own state (an identifier and its workspace), and returns the results in index
//! order. A unit depends only on its index (its seed is derived from it), so the result
//! is the same whatever the number of threads.

use std::sync::atomic::{AtomicUsize, Ordering};

/// Threads for offline work: the cores the process may use (1 if unknown).
pub fn workers() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
}

/// `f(&mut state, i)` for every i in 0..n, on up to [`workers`] threads (never more than
/// n), each thread's `state` made once by `init`; the results in index order.
///
/// # Errors
/// The first error of `init` (of any thread).
///
/// # Panics
/// Re-raises a panic of `f` or `init` (a bug, not an input error).
pub fn map_indexed<S, T, E>(
    n: usize,
    init: impl Fn() -> Result<S, E> + Sync,
    f: impl Fn(&mut S, usize) -> T + Sync,
) -> Result<Vec<T>, E>
where
    T: Send,
    E: Send,
{
    let threads = workers().min(n);
    if threads <= 1 {
        let mut state = init()?;
        return Ok((0..n).map(|i| f(&mut state, i)).collect());
    }
    let next = AtomicUsize::new(0);
    let parts: Vec<Result<Vec<(usize, T)>, E>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut state = init()?;
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= n {
                            break Ok(out);
                        }
                        out.push((i, f(&mut state, i)));
                    }
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    let mut all = Vec::with_capacity(n);
    for part in parts {
        all.extend(part?);
    }
    all.sort_unstable_by_key(|&(i, _)| i);
    Ok(all.into_iter().map(|(_, t)| t).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_in_index_order_with_per_thread_state() {
        let out: Vec<(usize, usize)> = map_indexed(
            1000,
            || Ok::<_, ()>(0usize),
            |calls, i| {
                *calls += 1;
                (i * i, *calls)
            },
        )
        .unwrap();
        assert_eq!(out.len(), 1000);
        assert!(out.iter().enumerate().all(|(i, &(v, _))| v == i * i));
        // Every unit ran once, on one of the threads' states.
        let per_thread_max = out.iter().map(|o| o.1).max().unwrap();
        assert!(per_thread_max <= 1000 && per_thread_max >= 1000 / workers().max(1));
    }

    #[test]
    fn an_init_error_is_returned_and_nothing_is_empty_work() {
        let e = map_indexed(10, || Err::<(), _>("no state"), |_, i| i).unwrap_err();
        assert_eq!(e, "no state");
        let none: Vec<usize> = map_indexed(0, || Ok::<_, ()>(()), |_, i| i).unwrap();
        assert!(none.is_empty());
    }
}
