//! One search from its start to its final θ, and the second one an envelope design gets
//! when the first cannot reach the whole envelope.
//!
//! A search ([`run`]) is the start ([`Search::start`]), the proximal-gradient runs
//! ([`Search::restarts`]) and, when the start holds on a shrink of the box only, the
//! continuation that grows the box ([`Search::growth`]). The start's virtual resistance is
//! limited to |kC| ≤ 8 Z₀ ([`crate::tuning::KC_LIMIT_PER_Z0`]). If the θ that search ends
//! with is not feasible over the whole requested box (sampled robust stability within the
//! caps, what the certificate needs first), a second search runs from a start allowed
//! 32 Z₀ ([`crate::tuning::KC_WIDE_LIMIT_PER_Z0`]), and the one whose box is larger is kept
//! (the first on a tie). Every design whose first search reaches the whole envelope is
//! therefore the one the single search gave; the second costs a search, not a certificate
//! (the certificate of a box the search could not reach would fail anyway).

use super::descent::prune;
use super::objective::evaluate_envelope;
use super::start::Search;
use super::CertifiedSettings;
use crate::error::DesignError;
use crate::tuning::{KC_LIMIT_PER_Z0, KC_WIDE_LIMIT_PER_Z0};
use dcmg_fmu::Microgrid;
use std::time::Instant;

/// A finished search: the problem, its final θ (pruned) and what it cost.
pub(super) struct Run<'a> {
    pub(super) search: Search<'a>,
    pub(super) theta: Vec<f64>,
    pub(super) iterations: usize,
    pub(super) links_before_pruning: usize,
    /// The shrink of the envelope the search started and ended on (1 = all of it, 0 = the
    /// nominal-only fallback; 1 and 1 for a nominal design).
    pub(super) start_fraction: f64,
    pub(super) search_fraction: f64,
    /// Wall-clock seconds of the start and of the whole run.
    pub(super) start_seconds: f64,
    pub(super) seconds: f64,
}

/// The search that was run and not kept (an envelope design's other search).
#[derive(Debug, Clone, PartialEq)]
pub struct OtherSearch {
    /// Its start's limit on |kC| (units of Z₀).
    pub kc_limit_per_z0: f64,
    /// The shrink of the envelope it reached (0 if it failed).
    pub search_fraction: f64,
    /// Its wall-clock seconds (NaN if it failed).
    pub seconds: f64,
    /// Why it failed, if it did.
    pub error: Option<String>,
}

impl Run<'_> {
    /// The final θ is feasible over the whole requested box (or the design is nominal).
    fn reaches_whole_box(&self) -> bool {
        let s = &self.search;
        if s.envelope.is_none() && s.fallback.is_none() {
            return true;
        }
        if self.search_fraction >= 1.0 {
            return true;
        }
        // the continuation does not take a growth below 2 %: ask the whole box itself
        s.objective_at(1.0).is_some_and(|env| {
            let e = evaluate_envelope(s.microgrid, &s.structure, &self.theta, &s.c, &env);
            s.feasible(&self.theta, &e)
        })
    }

    fn other(&self) -> OtherSearch {
        OtherSearch {
            kc_limit_per_z0: self.search.kc_limit_per_z0,
            search_fraction: self.search_fraction,
            seconds: self.seconds,
            error: None,
        }
    }
}

/// The box fraction a search runs on.
fn fraction_of(search: &Search) -> f64 {
    match (&search.envelope, &search.fallback) {
        (Some(e), _) => e.fraction,
        (None, Some(_)) => 0.0,
        (None, None) => 1.0,
    }
}

/// One search with the start's |kC| ≤ `kc_limit_per_z0` Z₀.
pub(super) fn run<'a>(
    microgrid: &'a Microgrid,
    settings: &CertifiedSettings,
    kc_limit_per_z0: f64,
) -> Result<Run<'a>, DesignError> {
    let clock = Instant::now();
    let mut search = Search::start(microgrid, settings, kc_limit_per_z0)?;
    let start_seconds = clock.elapsed().as_secs_f64();
    let start_fraction = fraction_of(&search);
    let (mut theta, mut iterations) = search.restarts(settings);
    // an envelope search that started on a shrink of the box grows it while the gains it
    // reached hold on a larger one, and descends again there
    while let Some(f) = search.growth(&theta) {
        search.envelope = search.objective_at(f);
        if let Some((_, t)) = search.descend(theta.clone(), settings.iterations, &mut iterations) {
            theta = t;
        }
    }
    let links_before_pruning = prune(&search.structure, &mut theta, settings.prune_relative);
    let search_fraction = fraction_of(&search);
    Ok(Run {
        search,
        theta,
        iterations,
        links_before_pruning,
        start_fraction,
        search_fraction,
        start_seconds,
        seconds: clock.elapsed().as_secs_f64(),
    })
}

/// The search of the design: the first one, or (see the module documentation) the better
/// of it and a second with the wider kC limit, with the one not kept.
pub(super) fn best_run<'a>(
    microgrid: &'a Microgrid,
    settings: &CertifiedSettings,
) -> Result<(Run<'a>, Option<OtherSearch>), DesignError> {
    best_run_with(microgrid, settings, [KC_LIMIT_PER_Z0, KC_WIDE_LIMIT_PER_Z0])
}

/// [`best_run`] with the first and the second search's kC limits.
pub(super) fn best_run_with<'a>(
    microgrid: &'a Microgrid,
    settings: &CertifiedSettings,
    [first_limit, second_limit]: [f64; 2],
) -> Result<(Run<'a>, Option<OtherSearch>), DesignError> {
    let first = run(microgrid, settings, first_limit)?;
    if first.reaches_whole_box() {
        return Ok((first, None));
    }
    match run(microgrid, settings, second_limit) {
        Ok(second) if second.search_fraction > first.search_fraction => {
            let other = first.other();
            Ok((second, Some(other)))
        }
        Ok(second) => {
            let other = second.other();
            Ok((first, Some(other)))
        }
        Err(e) => Ok((
            first,
            Some(OtherSearch {
                kc_limit_per_z0: second_limit,
                search_fraction: 0.0,
                seconds: f64::NAN,
                error: Some(e.to_string()),
            }),
        )),
    }
}
