//! The sharing layer's gains (k, k_p) for a given graph: the smallest that settle in time.
//!
//! Uses: [`super::family`] (the loop at a load point), `linalg` (the matrix exponential),
//! `par`. Used by [`super::search`].
//!
//! # Settling time (the merit)
//!
//! The settling time of the nominal loop's response to a constant-current step
//! ΔĪ_i = 0.1 · mean(I_rated) (entering as −ΔĪ_i in the capacitor equations, i.e. through
//! w_v), computed exactly (x(t) = x∞ + e^{At}(x(0) − x∞), x(0) = 0, steps of 20 ms by one
//! matrix exponential shared by the three steps): the last instant at which the per-unit
//! spread max_i Ĩ_ti/I_rated,i − min_i Ĩ_ti/I_rated,i exceeds 10⁻³ (1 % of the step) (30 s horizon); the
//! worst of three steps (every DG, the first DG only, the last DG only) counts. It measures
//! the sharing only: the voltages' return to their references after a load step is the
//! primary loop's (its slowest mode, ~1 1/s for the envelope designs, is certified with
//! it). The run stops before the horizon once the spread is within 10⁻³ of its tolerance
//! and ‖x(t) − x∞‖_∞ ≤ 10⁻³ ‖x(0) − x∞‖_∞ (a heuristic, not a proof: leaving the tolerance
//! again would take a transient growth of the remaining deviation by 10³).
//!
//! # Choosing k and k_p
//!
//! Candidates lie on the quarter-decade grid k ∈ 10^{−1 … 4}, k_p ∈ {0} ∪ 10^{−2 … 3}.
//! A pair is *admissible* when its loop has max Re λ ≤ −0.1 1/s at every check point
//! ([`super::family::check_loads`]), so that no slow or unstable mode hides from the step
//! responses. Among the admissible pairs that settle within the target (`settle_s` of the
//! microgrid's `communication` block, default 1 s) the **smallest** wins: smallest k_p
//! first, then smallest k. Small gains are what the rest of the design needs: the
//! proportional gain k_p reaches the converter voltage through (1 − kP_i) ≈ 10² at once, so
//! it sets how hard a late or stale neighbour value hits the loop (`super::exchange`), and
//! k sets how far the mean reference drifts while values are in flight. When no admissible
//! pair settles in time, the fastest admissible one is returned, marked as missing the
//! target (the graph search then adds links).
//!
//! The search is coarse to fine: the half-decade subgrid first, then repeatedly the
//! quarter-decade neighbours of the chosen and of the fastest admissible pair, until no new
//! neighbour is left (a local refinement; when no coarse pair is admissible, the whole
//! quarter-decade grid is evaluated). Each evaluated pair first has max Re λ ≤ −0.1 1/s
//! checked at the first check point and at the nominal point, else it is dropped before
//! any simulation; the other check points are evaluated lazily, only for the pairs the
//! ranking would choose, in ranking order (which gives the same choice as checking every
//! pair). Pairs are evaluated on all cores (`par::map`).

use super::family::{abscissa, check_loads, nominal_loads, Family, Loads};
use crate::linalg::expm;
use dcmg_fmu::design::Design;
use dcmg_fmu::microgrid::Microgrid;
use dcmg_fmu::model::equations::it_index;
use nalgebra::{DMatrix, DVector};
use std::collections::HashMap;

/// Sharing tolerance (pu) of the step response.
pub const SHARE_TOL: f64 = 1e-3;
/// Every chosen loop must have max Re λ ≤ −MIN_DECAY (1/s) at every check point, so that no
/// slow mode hides from the step responses.
pub const MIN_DECAY: f64 = 0.1;
/// Horizon (s) and step (s) of the step response.
const HORIZON: f64 = 30.0;
pub const DT: f64 = 0.02;
/// The step response stops early once the spread is within this fraction of its
/// tolerance and the whole state deviation within this fraction of its initial size.
const EXIT_FRACTION: f64 = 1e-3;

/// Settling time (s) of the per-unit sharing spread after a uniform constant-current step
/// (see the module documentation); `f64::INFINITY` if not settled within the horizon.
pub fn sharing_settling_time(m: &Microgrid, a: &DMatrix<f64>, e: &DMatrix<f64>) -> f64 {
    let n = m.n_dgs();
    let rated = m.i_rated();
    let step = 0.1 * rated.mean();
    // the constant-current load enters the capacitor equation as −ΔĪ (the w_v column);
    // the three steps are the columns of W: every DG, the first DG, the last DG
    let mut w = DMatrix::zeros(e.ncols(), 3);
    for i in 0..n {
        w[(2 * i, 0)] = -step;
    }
    w[(0, 1)] = -step;
    w[(2 * (n - 1), 2)] = -step;
    let rhs = e * w;
    let Some(x_inf) = a.clone().lu().solve(&(-rhs)) else {
        return f64::INFINITY;
    };
    let Some(phi) = expm(&(a * DT)) else {
        return f64::INFINITY;
    };
    let spread = |x: &DMatrix<f64>, c: usize| {
        let ys = (0..n).map(|i| x[(it_index(i), c)] / rated[i]);
        let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
            (lo.min(y), hi.max(y))
        });
        hi - lo
    };
    let steps = (HORIZON / DT).round() as usize;
    let mut dev = -x_inf.clone();
    let dev0 = dev.amax();
    let mut next = dev.clone();
    let mut x = dev.clone();
    let mut last_out = 0usize;
    for k in 1..=steps {
        next.gemm(1.0, &phi, &dev, 0.0);
        std::mem::swap(&mut dev, &mut next);
        if !dev.iter().all(|v| v.is_finite()) {
            return f64::INFINITY;
        }
        x.copy_from(&x_inf);
        x += &dev;
        let mut margin = 0.0f64;
        for c in 0..3 {
            if spread(&x, c) > SHARE_TOL {
                last_out = k;
            }
            margin = margin.max(spread(&dev, c) / SHARE_TOL);
        }
        // early exit (module documentation): outputs at 10⁻³ of their tolerances and the
        // whole state deviation at 10⁻³ of its start
        if margin <= EXIT_FRACTION && dev.amax() <= EXIT_FRACTION * dev0 {
            break;
        }
    }
    if last_out == steps {
        f64::INFINITY
    } else {
        last_out as f64 * DT
    }
}

/// One candidate of the gain search.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub k: f64,
    pub k_p: f64,
    /// Sharing settling time of the nominal loop (s).
    pub settling: f64,
    /// Worst spectral abscissa over the check points (1/s).
    pub abscissa: f64,
}

/// The gain grid's axes in quarter decades: k = 10^{q/4}, q ∈ −4 … 16; k_p = 10^{q/4},
/// q ∈ −8 … 12, and q = −9 stands for k_p = 0.
pub(crate) const K_Q: (i32, i32) = (-4, 16);
pub(crate) const KP_Q: (i32, i32) = (-9, 12);

pub(crate) fn k_of(q: i32) -> f64 {
    10f64.powf(q as f64 / 4.0)
}

pub(crate) fn kp_of(q: i32) -> f64 {
    if q <= KP_Q.0 {
        0.0
    } else {
        10f64.powf(q as f64 / 4.0)
    }
}

/// max Re λ ≤ −MIN_DECAY (false for NaN).
fn decays(abscissa: f64) -> bool {
    abscissa <= -MIN_DECAY
}

/// Nominal evaluation of one pair: `None` when it is dropped (max Re λ above −MIN_DECAY
/// at the nominal point or at the first check point `first`, or not settled within the
/// horizon).
fn evaluate(
    m: &Microgrid,
    fam: &Family,
    nominal: &DVector<f64>,
    first: &DVector<f64>,
    k: f64,
    k_p: f64,
) -> Option<f64> {
    if !decays(abscissa(&fam.at(first, k, k_p))) {
        return None;
    }
    let a = fam.at(nominal, k, k_p);
    if !decays(abscissa(&a)) {
        return None;
    }
    let s = sharing_settling_time(m, &a, &fam.e);
    s.is_finite().then_some(s)
}

/// The check points of the gain choice, evaluated lazily per pair.
struct Checker<'a> {
    fam: &'a Family,
    points: Vec<DVector<f64>>,
    /// The order the points are tried in: a point that refuted a pair moves to the front.
    order: Vec<usize>,
    /// Per pair (grid indices): the worst max Re λ over the points (1/s), or the first
    /// value above −MIN_DECAY found.
    cache: HashMap<(i32, i32), f64>,
}

impl<'a> Checker<'a> {
    fn new(fam: &'a Family, points: Vec<DVector<f64>>) -> Self {
        let order = (0..points.len()).collect();
        Checker {
            fam,
            points,
            order,
            cache: HashMap::new(),
        }
    }

    /// Max Re λ of pair q over the points, four points at a time on the cores, stopping at
    /// the first batch that has one above −MIN_DECAY (NaN counts as +∞).
    fn worst(&mut self, q: (i32, i32)) -> f64 {
        if let Some(&w) = self.cache.get(&q) {
            return w;
        }
        let (k, k_p) = (k_of(q.0), kp_of(q.1));
        let mut worst = f64::NEG_INFINITY;
        let order = self.order.clone();
        for batch in order.chunks(4) {
            let values =
                crate::par::map(batch, |&i| abscissa(&self.fam.at(&self.points[i], k, k_p)));
            let bad = batch
                .iter()
                .zip(&values)
                .find(|(_, &x)| !decays(x))
                .map(|(&i, _)| i);
            for x in values {
                worst = if x.is_nan() {
                    f64::INFINITY
                } else {
                    worst.max(x)
                };
            }
            if let Some(i) = bad {
                self.order.retain(|&j| j != i);
                self.order.insert(0, i);
                break;
            }
        }
        self.cache.insert(q, worst);
        worst
    }

    fn admissible(&self, q: &(i32, i32)) -> bool {
        self.cache.get(q).is_some_and(|&w| w <= -MIN_DECAY)
    }
}

/// The choice of [`choose_gains`].
#[derive(Debug, Clone, PartialEq)]
pub struct Choice {
    pub candidate: Candidate,
    /// True when the pair settles within the target.
    pub meets_target: bool,
}

/// The selection rule of the module documentation over the evaluated pairs, checking the
/// points lazily: the smallest admissible pair (k_p, then k) that settles within `target`,
/// else the fastest admissible one.
fn select(
    evaluated: &HashMap<(i32, i32), Option<f64>>,
    checker: &mut Checker,
    target: f64,
    extra: &mut Extra,
) -> Option<((i32, i32), Choice)> {
    let mut ok: Vec<((i32, i32), f64)> = evaluated
        .iter()
        .filter_map(|(&q, s)| s.map(|s| (q, s)))
        .collect();
    // in time, smallest gains first (k_p index, then k index)
    let mut in_time: Vec<((i32, i32), f64)> =
        ok.iter().copied().filter(|&(_, s)| s <= target).collect();
    in_time.sort_by_key(|&(q, _)| (q.1, q.0));
    let choice = |q: (i32, i32), s: f64, w: f64, meets: bool| {
        (
            q,
            Choice {
                candidate: Candidate {
                    k: k_of(q.0),
                    k_p: kp_of(q.1),
                    settling: s,
                    abscissa: w,
                },
                meets_target: meets,
            },
        )
    };
    for (q, s) in in_time {
        let w = checker.worst(q);
        if w <= -MIN_DECAY && extra.passes(q) {
            return Some(choice(q, s, w, true));
        }
    }
    ok.sort_by(|x, y| x.1.total_cmp(&y.1).then(x.0.cmp(&y.0)));
    for (q, s) in ok {
        let w = checker.worst(q);
        if w <= -MIN_DECAY && extra.passes(q) {
            return Some(choice(q, s, w, false));
        }
    }
    None
}

/// A further admissibility test of a pair (k, k_p), evaluated lazily and cached (the
/// sampled exchange's check of [`super::search`]).
pub struct Extra<'a> {
    test: &'a (dyn Fn(f64, f64) -> bool + Sync),
    cache: HashMap<(i32, i32), bool>,
}

impl<'a> Extra<'a> {
    pub fn new(test: &'a (dyn Fn(f64, f64) -> bool + Sync)) -> Self {
        Extra {
            test,
            cache: HashMap::new(),
        }
    }

    fn passes(&mut self, q: (i32, i32)) -> bool {
        let test = self.test;
        *self
            .cache
            .entry(q)
            .or_insert_with(|| test(k_of(q.0), kp_of(q.1)))
    }

    fn passed(&self, q: &(i32, i32)) -> bool {
        self.cache.get(q).copied().unwrap_or(true)
    }
}

/// Search the gain grid coarse to fine (module documentation) for the loop family `fam`
/// (one graph) and settling target `target` (s); `extra` is a further test every chosen
/// pair must pass (evaluated lazily, in ranking order).
pub fn choose_gains(
    d: &Design,
    fam: &Family,
    loads: &Loads,
    target: f64,
    extra: &(dyn Fn(f64, f64) -> bool + Sync),
) -> Option<Choice> {
    let mut extra = Extra::new(extra);
    let m = &d.microgrid;
    let nominal = nominal_loads(d, loads);
    let points = check_loads(d, loads);
    let mut evaluated: HashMap<(i32, i32), Option<f64>> = HashMap::new();
    let first = points[0].clone();
    let mut checker = Checker::new(fam, points);
    let run = |pairs: Vec<(i32, i32)>, evaluated: &mut HashMap<(i32, i32), Option<f64>>| {
        let values = crate::par::map(&pairs, |&(qk, qp)| {
            evaluate(m, fam, &nominal, &first, k_of(qk), kp_of(qp))
        });
        evaluated.extend(pairs.into_iter().zip(values));
    };
    // half decades (k_p = 0 included)
    let coarse: Vec<(i32, i32)> = (K_Q.0..=K_Q.1)
        .step_by(2)
        .flat_map(|qk| {
            std::iter::once(KP_Q.0)
                .chain((KP_Q.0 + 1..=KP_Q.1).step_by(2))
                .map(move |qp| (qk, qp))
        })
        .collect();
    run(coarse, &mut evaluated);
    let mut chosen = select(&evaluated, &mut checker, target, &mut extra);
    if chosen.is_none() {
        // nothing admissible on the coarse grid: the whole quarter-decade grid
        let rest: Vec<(i32, i32)> = (K_Q.0..=K_Q.1)
            .flat_map(|qk| (KP_Q.0..=KP_Q.1).map(move |qp| (qk, qp)))
            .filter(|q| !evaluated.contains_key(q))
            .collect();
        run(rest, &mut evaluated);
        chosen = select(&evaluated, &mut checker, target, &mut extra);
    }
    // refine: the quarter-decade neighbours of the chosen and of the fastest pair
    for _ in 0..20 {
        let Some((q, _)) = &chosen else { break };
        let fastest = evaluated
            .iter()
            .filter(|(q, s)| s.is_some() && checker.admissible(q) && extra.passed(q))
            .min_by(|x, y| x.1.unwrap().total_cmp(&y.1.unwrap()).then(x.0.cmp(y.0)))
            .map(|(q, _)| *q);
        let mut fresh = Vec::new();
        for c in std::iter::once(*q).chain(fastest) {
            for dk in -1..=1 {
                for dp in -1..=1 {
                    let n = (c.0 + dk, c.1 + dp);
                    let inside = (K_Q.0..=K_Q.1).contains(&n.0) && (KP_Q.0..=KP_Q.1).contains(&n.1);
                    if inside && !evaluated.contains_key(&n) && !fresh.contains(&n) {
                        fresh.push(n);
                    }
                }
            }
        }
        if fresh.is_empty() {
            break;
        }
        run(fresh, &mut evaluated);
        chosen = select(&evaluated, &mut checker, target, &mut extra);
    }
    chosen.map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::super::family::testing::{local_design, physical};
    use super::super::family::{closed_loop, closed_loop_at, Loads};
    use super::*;
    use dcmg_fmu::model::equations::it_index;

    /// The settling time re-measured by matrix exponentials at the reported instant and at
    /// the sampled instants after it (not by the stepping recursion): outside the tolerance
    /// at it, inside from then on.
    #[test]
    fn settling_time_matches_direct_exponentials() {
        let d = local_design();
        let m = &d.microgrid;
        let n = m.n_dgs();
        let a = physical(&d);
        let (am, em) = closed_loop(&d, &a, 1.0, 3.0, 0.5);
        let ts = sharing_settling_time(m, &am, &em);
        assert!(ts.is_finite() && ts > DT, "{ts}");
        let rated = m.i_rated();
        let step = 0.1 * rated.mean();
        let outside = |t: f64| {
            (0..3).any(|c| {
                let mut w = DVector::zeros(em.ncols());
                for i in 0..n {
                    if c == 0 || (c == 1 && i == 0) || (c == 2 && i == n - 1) {
                        w[2 * i] = -step;
                    }
                }
                let xinf = am.clone().lu().solve(&(-(&em * w))).unwrap();
                let x = &xinf - expm(&(&am * t)).unwrap() * &xinf;
                let y: Vec<f64> = (0..n).map(|i| x[it_index(i)] / rated[i]).collect();
                let spread = y.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                    - y.iter().copied().fold(f64::INFINITY, f64::min);
                spread > SHARE_TOL
            })
        };
        assert!(outside(ts), "{ts}");
        for j in 1..=20 {
            assert!(!outside(ts + j as f64 * DT), "{ts} + {j} steps");
        }
    }

    /// The coarse-to-fine search against the whole quarter-decade grid, by the selection
    /// rule (smallest k_p, then k, among the admissible pairs in time) recomputed from
    /// scratch: the same pair, unless the refinement never evaluated the exhaustive one; in
    /// every case in time and admissible.
    #[test]
    fn the_choice_is_the_smallest_admissible_pair_in_time() {
        let d = local_design();
        let a = physical(&d);
        let loads = Loads::Scaling;
        let fam = Family::new(&d, &a, &d.microgrid.load_conductance());
        let target = 1.0;
        let chosen = choose_gains(&d, &fam, &loads, target, &|_, _| true).unwrap();
        assert!(chosen.meets_target, "{chosen:?}");
        let points = check_loads(&d, &loads);
        let mut best: Option<(i32, i32)> = None;
        for qp in KP_Q.0..=KP_Q.1 {
            for qk in K_Q.0..=K_Q.1 {
                if best.is_some() {
                    break;
                }
                let (k, kp) = (k_of(qk), kp_of(qp));
                let worst = points
                    .iter()
                    .map(|g| abscissa(&closed_loop_at(&d, &a, g, k, kp).0))
                    .fold(f64::NEG_INFINITY, f64::max);
                if worst > -MIN_DECAY {
                    continue;
                }
                let (am, em) = closed_loop(&d, &a, 1.0, k, kp);
                if sharing_settling_time(&d.microgrid, &am, &em) <= target {
                    best = Some((qk, qp));
                }
            }
        }
        let (qk, qp) = best.expect("some pair settles within 1 s");
        let c = &chosen.candidate;
        // never larger than the exhaustive smallest in k_p; equal in k when k_p is equal
        assert!(
            c.k_p <= kp_of(qp) * (1.0 + 1e-12),
            "{c:?} vs ({}, {})",
            k_of(qk),
            kp_of(qp)
        );
        assert!(c.settling <= target && c.abscissa <= -MIN_DECAY);
        // an extra test that refuses every pair leaves nothing to choose
        assert!(choose_gains(&d, &fam, &loads, target, &|_, _| false).is_none());
    }
}
