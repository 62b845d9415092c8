//! Order-preserving parallel map over independent evaluations (scoped std threads, one
//! per available core, taking the next item as they become free). The designer's sweeps
//! (decay rates over a PI grid, σ_max over a frequency set, jitter cells of a delay cover)
//! are embarrassingly parallel but uneven — a failing cell tries several Riccati levels, a
//! stiff matrix needs more QR sweeps —, so the items are handed out one at a time from a
//! shared counter rather than in fixed halves. Each item's result does not depend on the
//! number of threads or on the order they run in.
//!
//! Uses: nothing of this crate. Used by: `certificate`, `tuning`, `synthesis::certified`,
//! `sharing`.

use std::sync::atomic::{AtomicUsize, Ordering};

/// `items.iter().map(f).collect()`, computed on up to `available_parallelism()` threads.
/// Falls back to the sequential map for short inputs or a single core.
pub fn map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(items.len());
    if threads <= 1 || items.len() < 2 {
        return items.iter().map(f).collect();
    }
    let next = AtomicUsize::new(0);
    let (f, next) = (&f, &next);
    let work = move || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(item) = items.get(i) else {
                return done;
            };
            done.push((i, f(item)));
        }
    };
    let mut out: Vec<Option<R>> = std::iter::repeat_with(|| None).take(items.len()).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads).map(|_| scope.spawn(work)).collect();
        for (i, r) in handles.into_iter().flat_map(join) {
            out[i] = Some(r);
        }
    });
    out.into_iter()
        .map(|r| r.expect("every item is taken by one thread"))
        .collect()
}

/// A scoped thread's result; its panic is raised again on the caller's thread.
pub fn join<T>(h: std::thread::ScopedJoinHandle<'_, T>) -> T {
    h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))
}

#[cfg(test)]
mod tests {
    #[test]
    fn keeps_the_order_and_the_values() {
        let xs: Vec<u64> = (0..1001).collect();
        let ys = super::map(&xs, |x| x * x + 1);
        assert_eq!(ys, xs.iter().map(|x| x * x + 1).collect::<Vec<_>>());
        assert!(super::map(&[] as &[u64], |x| *x).is_empty());
        assert_eq!(super::map(&[3u64], |x| x + 1), vec![4]);
        // uneven items (the first ones slow) still come back in order
        let slow = super::map(&[30u64, 20, 1, 1, 1, 1], |&ms| {
            std::thread::sleep(std::time::Duration::from_millis(ms));
            ms * 2
        });
        assert_eq!(slow, vec![60, 40, 2, 2, 2, 2]);
    }
}
