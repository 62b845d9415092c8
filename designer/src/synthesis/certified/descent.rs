//! The proximal-gradient descent of the certified search, its restarts and the pruning of
//! small links.

use super::objective::{all_states_estimate, evaluate, evaluate_envelope, gradient, Eval};
use super::start::Search;
use super::structure::Structure;
use super::CertifiedSettings;
use crate::rng::SplitMix64;

/// A step whose relative gain in F is below this counts as a stall.
///
/// At a non-smooth point (several active peaks) the min-norm direction shrinks and the
/// accepted steps become tiny: on the 100-DG, 240-line grid the last 12 of 48 iterations of
/// a run gained 10⁻⁵ of F together, at a second each. Three steps below 10⁻⁴ in a row end
/// the run (F is then within ~10⁻⁴ of where the old rule, 10⁻⁵ eight times, stopped).
const STALL_GAIN: f64 = 1e-4;

/// Stalled steps in a row that end a run.
const STALL_STEPS: usize = 3;

impl Search<'_> {
    /// The objective's norm term at θ.
    pub(super) fn evaluate(&self, theta: &[f64]) -> Eval {
        match &self.envelope {
            None => evaluate(self.microgrid, &self.structure, theta, &self.c),
            Some(env) => evaluate_envelope(self.microgrid, &self.structure, theta, &self.c, env),
        }
    }

    /// The descent direction at an evaluated point θ.
    pub(super) fn gradient(&self, theta: &[f64], e: &Eval) -> Option<Vec<f64>> {
        gradient(
            self.microgrid,
            &self.structure,
            theta,
            &self.c,
            self.envelope.as_ref(),
            e,
        )
    }

    /// The L1 term `λ Σ c_ij |θ_ij|`.
    pub(super) fn l1(&self, theta: &[f64]) -> f64 {
        let off = self.structure.n_local();
        self.structure
            .pairs
            .iter()
            .enumerate()
            .map(|(p, &(_, _, w))| w * theta[off + p].abs())
            .sum::<f64>()
            * self.lambda
    }

    /// The constraints at θ (evaluated as `e`): a finite peak, the decay floor (with a 1 %
    /// margin), and the all-states cap (nominal designs) or the bandwidth cap (envelope
    /// designs), all on the nominal loop.
    pub(super) fn feasible(&self, theta: &[f64], e: &Eval) -> bool {
        if !e.sigma.is_finite() {
            return false;
        }
        let nominal = e.nominal(self.microgrid, &self.structure, theta);
        nominal.max_re <= -(1.0 + 1e-2) * self.decay_floor
            && match &self.envelope {
                None => all_states_estimate(self.microgrid, nominal) <= self.all_cap,
                Some(env) => nominal.radius <= env.max_radius,
            }
    }

    /// The proximal-gradient step of length t: a gradient step on σ, then soft thresholding
    /// of the link entries by `t λ c_ij`.
    pub(super) fn proximal_step(&self, theta: &[f64], grad: &[f64], t: f64) -> Vec<f64> {
        let off = self.structure.n_local();
        let mut trial: Vec<f64> = theta.iter().zip(grad).map(|(x, g)| x - t * g).collect();
        for (p, &(_, _, w)) in self.structure.pairs.iter().enumerate() {
            let x = trial[off + p];
            let thr = t * self.lambda * w;
            trial[off + p] = x.signum() * (x.abs() - thr).max(0.0);
        }
        trial
    }

    /// One proximal-gradient run from θ with a backtracking line search (a step is
    /// accepted only if F decreases and the constraints hold), at most `iterations` steps;
    /// it stops when no step is accepted or F stalls (relative gain below [`STALL_GAIN`]
    /// [`STALL_STEPS`] times in a row). Returns F and θ at its end, `None` if θ itself is not feasible; `used` counts
    /// the iterations.
    pub(super) fn descend(
        &self,
        mut theta: Vec<f64>,
        iterations: usize,
        used: &mut usize,
    ) -> Option<(f64, Vec<f64>)> {
        let cur = self.evaluate(&theta);
        if !self.feasible(&theta, &cur) {
            return None;
        }
        let mut f_cur = cur.sigma + self.l1(&theta);
        let Some(mut grad) = self.gradient(&theta, &cur) else {
            return Some((f_cur, theta));
        };
        let gnorm = grad.iter().map(|g| g * g).sum::<f64>().sqrt().max(1e-12);
        let mut t = 0.05 / gnorm * cur.sigma.max(1e-9);
        let mut stall = 0;
        for _ in 0..iterations {
            *used += 1;
            let mut accepted = None;
            for _ in 0..12 {
                let trial = self.proximal_step(&theta, &grad, t);
                let e = self.evaluate(&trial);
                let f = e.sigma + self.l1(&trial);
                if f < f_cur && self.feasible(&trial, &e) {
                    accepted = Some((trial, e, f));
                    t *= 1.6;
                    break;
                }
                t *= 0.35;
            }
            let Some((trial, e, f)) = accepted else {
                break;
            };
            let gain = (f_cur - f) / f_cur;
            stall = if gain < STALL_GAIN { stall + 1 } else { 0 };
            theta = trial;
            f_cur = f;
            if stall >= STALL_STEPS {
                break;
            }
            match self.gradient(&theta, &e) {
                Some(g) => grad = g,
                None => break,
            }
        }
        Some((f_cur, theta))
    }

    /// The restarts: one run from θ₀, then one from each of `restarts` random consensus
    /// gains (θ_ij uniform in ±0.15, local gains at the start); the least F wins, θ₀ if no
    /// run was feasible. Without consensus links (`--primary-consensus off`, the default
    /// beside the sharing layer) a restart would start from θ₀ again and repeat the first
    /// run step for step, so there is none. Returns θ and the iterations used over all runs.
    pub(super) fn restarts(&self, settings: &CertifiedSettings) -> (Vec<f64>, usize) {
        let mut rng = SplitMix64::new(settings.seed);
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut iterations = 0;
        let restarts = if self.structure.links().next().is_some() {
            settings.restarts
        } else {
            0
        };
        for restart in 0..=restarts {
            let mut theta = self.theta0.clone();
            if restart > 0 {
                for k in self.structure.links() {
                    theta[k] = 0.3 * (rng.unit() - 0.5);
                }
            }
            let Some((f, theta)) = self.descend(theta, settings.iterations, &mut iterations) else {
                continue;
            };
            if best.as_ref().is_none_or(|b| f < b.0) {
                best = Some((f, theta));
            }
        }
        let theta = best.map(|b| b.1).unwrap_or_else(|| self.theta0.clone());
        (theta, iterations)
    }
}

/// Pruning: link entries with |θ_ij| ≤ `prune_relative` · max|θ_ij| become zero. Returns
/// the number of nonzero links before.
pub(super) fn prune(structure: &Structure, theta: &mut [f64], prune_relative: f64) -> usize {
    let kmax = structure
        .links()
        .map(|k| theta[k].abs())
        .fold(0.0, f64::max);
    let before = structure.links().filter(|&k| theta[k] != 0.0).count();
    for k in structure.links() {
        if theta[k].abs() <= prune_relative * kmax {
            theta[k] = 0.0;
        }
    }
    before
}
