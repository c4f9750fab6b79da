//! Scratch that outlives no call, kept per thread and lent to the call in progress.
//!
//! A plant's identifier holds its state (the window, G, the tracked basis, G's
//! eigendecomposition); the buffers a call only works in — the batch path's H and SVDs,
//! an eigen-update's U and V U, a decomposition afresh — belong to the thread instead,
//! one set per shape, so the plants a worker thread serves share them. A call checks its
//! shape's set out (moving it into the caller's empty fields), works, and checks it back
//! in; nothing is borrowed across the call, so a nested call of the same shape just
//! sizes a set of its own. Once a thread has a shape's set, lending it allocates nothing.

use std::cell::RefCell;
use std::thread::LocalKey;

/// How many shapes one thread keeps a set for, per kind of scratch; past them the least
/// recently used set is freed (its plants then allocate at each such call).
pub const POOLED_SHAPES: usize = 8;

/// A thread's sets of one kind of scratch, least recently used first.
pub(crate) type Pool<K, T> = RefCell<Vec<(K, T)>>;

/// This thread's set for `key`, taken out of the pool (None where it has none yet).
pub(crate) fn check_out<K: PartialEq, T>(
    pool: &'static LocalKey<Pool<K, T>>,
    key: &K,
) -> Option<T> {
    pool.try_with(|pool| {
        let mut pool = pool.try_borrow_mut().ok()?;
        let at = pool.iter().position(|(k, _)| k == key)?;
        Some(pool.remove(at).1)
    })
    .ok()
    .flatten()
}

/// Return `value` as the most recently used set of `key` (freeing the least recently
/// used one past [`POOLED_SHAPES`]).
pub(crate) fn check_in<K, T>(pool: &'static LocalKey<Pool<K, T>>, key: K, value: T) {
    let _ = pool.try_with(|pool| {
        if let Ok(mut pool) = pool.try_borrow_mut() {
            if pool.capacity() == 0 {
                pool.reserve_exact(POOLED_SHAPES);
            }
            if pool.len() >= POOLED_SHAPES {
                pool.remove(0);
            }
            pool.push((key, value));
        }
    });
}

/// Make sure this thread has a set for `key` (made by `make` where it has none): what a
/// constructor calls so that its object's first call on this thread allocates nothing.
pub(crate) fn ensure<K: PartialEq, T>(
    pool: &'static LocalKey<Pool<K, T>>,
    key: K,
    make: impl FnOnce() -> T,
) {
    let set = check_out(pool, &key).unwrap_or_else(make);
    check_in(pool, key, set);
}

#[cfg(test)]
mod tests {
    use super::*;

    thread_local! {
        static TEST_POOL: Pool<usize, Vec<f64>> = const { RefCell::new(Vec::new()) };
    }

    #[test]
    fn a_set_is_lent_once_and_the_least_recently_used_shape_goes_first() {
        assert!(check_out(&TEST_POOL, &0).is_none());
        for key in 0..POOLED_SHAPES {
            check_in(&TEST_POOL, key, vec![key as f64; 4]);
        }
        // Lent: out of the pool until it is checked back in.
        let set = check_out(&TEST_POOL, &0).unwrap();
        assert_eq!(set, vec![0.0; 4]);
        assert!(check_out(&TEST_POOL, &0).is_none());
        // Back in as the most recently used; one more shape frees the least recently
        // used one, now shape 1.
        check_in(&TEST_POOL, 0, set);
        check_in(&TEST_POOL, POOLED_SHAPES, vec![0.5; 2]);
        assert!(check_out(&TEST_POOL, &1).is_none());
        for key in [0, 2, POOLED_SHAPES] {
            assert!(check_out(&TEST_POOL, &key).is_some(), "shape {key}");
        }
        // `ensure` makes a set only where there is none.
        ensure(&TEST_POOL, 3, || unreachable!("shape 3 has a set"));
        ensure(&TEST_POOL, 99, || vec![9.0]);
        assert_eq!(check_out(&TEST_POOL, &99), Some(vec![9.0]));
    }
}
