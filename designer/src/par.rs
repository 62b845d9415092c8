//! Order-preserving parallel map over independent evaluations (scoped std threads, one
//! chunk per available core). The designer's sweeps (decay rates over a PI grid, σ_max
//! over a frequency set) are embarrassingly parallel, and each item's result does not
//! depend on the number of threads.
//!
//! Uses: nothing of this crate. Used by: `certificate`, `tuning`, `synthesis::certified`.

/// `items.iter().map(f).collect()`, computed on up to `available_parallelism()` threads.
/// Falls back to the sequential map for short inputs or a single core.
pub fn map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(items.len());
    if threads <= 1 || items.len() < 4 {
        return items.iter().map(f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .map(|part| scope.spawn(move || part.iter().map(f).collect::<Vec<R>>()))
            .collect();
        handles.into_iter().flat_map(join).collect()
    })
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
    }
}
