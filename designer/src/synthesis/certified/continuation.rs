//! Continuation of an envelope search that runs on a shrink of the box: grow the box while
//! the gains reached hold on a larger one.

use super::objective::{evaluate_envelope, EnvelopeObjective};
use super::start::Search;

impl Search<'_> {
    /// The envelope objective on the requested box shrunk by `f`.
    pub(super) fn objective_at(&self, f: f64) -> Option<EnvelopeObjective> {
        let (env, requested) = (self.envelope.as_ref()?, self.requested.as_ref()?);
        Some(EnvelopeObjective::new(
            &requested.shrunk(f),
            f,
            env.max_radius,
        ))
    }

    /// Continuation of an envelope search that runs on a shrink of the box: the largest
    /// shrink `f` in (current, 1] (1 itself, else bisection, 6 steps) on which `theta` is
    /// feasible, if it grows the box by at least 2 %; `None` when the box is whole or
    /// cannot grow.
    pub(super) fn growth(&self, theta: &[f64]) -> Option<f64> {
        let current = self.envelope.as_ref()?.fraction;
        if current >= 1.0 {
            return None;
        }
        let feasible_at = |f: f64| {
            let env = self.objective_at(f).expect("an envelope search");
            evaluate_envelope(self.microgrid, &self.structure, theta, &self.c, &env)
                .is_some_and(|e| self.feasible(&e))
        };
        if feasible_at(1.0) {
            return Some(1.0);
        }
        let (mut lo, mut hi) = (current, 1.0);
        for _ in 0..6 {
            let mid = 0.5 * (lo + hi);
            if feasible_at(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        (lo >= current * 1.02).then_some(lo)
    }
}
