//! Continuation of an envelope search that runs on a shrink of the box: grow the box while
//! the gains reached hold on a larger one.

use super::objective::{evaluate_envelope, EnvelopeObjective};
use super::start::Search;
use crate::robust::{self, LoadBox};

/// Bisection steps of the box growth (resolution 2⁻⁶ of the bracket).
const GROWTH_STEPS: usize = 6;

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
    /// shrink `f` in (current, 1] (1 itself, else bisection, [`GROWTH_STEPS`] steps, by
    /// [`robust::largest_certified_shrink`]) on which `theta` is feasible, if it grows the
    /// box by at least 2 %; `None` when the box is whole or cannot grow.
    pub(super) fn growth(&self, theta: &[f64]) -> Option<f64> {
        let current = self.envelope.as_ref()?.fraction;
        let requested = self.requested.as_ref()?;
        if current >= 1.0 {
            return None;
        }
        let feasible_at = |_: &LoadBox, f: f64| {
            let env = self.objective_at(f)?;
            let e = evaluate_envelope(self.microgrid, &self.structure, theta, &self.c, &env);
            self.feasible(theta, &e).then_some(())
        };
        let (f, ()) =
            robust::largest_certified_shrink(requested, GROWTH_STEPS, Some(current), feasible_at)?;
        (f >= current * 1.02).then_some(f)
    }
}
