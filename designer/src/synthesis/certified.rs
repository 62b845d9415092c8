//! `certified` mode: structured H∞ synthesis of the paper's controller, then a certificate.
//!
//! Uses: `error`, `settings`, `rng`, `par`, `linalg`, `freq`, `verify`, `equilibrium`,
//! `tuning`, `synthesis::graph`, `synthesis::shared`. Used by: `synthesis`.
//!
//! The controller keeps the paper's structure: PI loops `u_iL = kP_i Ṽ_i + kI_i ṽ_i`
//! (paper Eq. (10)) and consensus on per-unit currents
//! `u_iG = Σ_j k_ij (Ĩ_tj/P_nj − Ĩ_ti/P_ni)` (Eq. (12)), which is a weighted Laplacian row
//! (`K_I P_n 1 = 0`, it vanishes at proportional sharing) for any k_ij. The decision
//! vector θ holds kP_i, kI_i and k_ij for the allowed directed pairs (`--graph hard`: DGs
//! joined by a line; `--graph soft`: every ordered pair, non-physical ones cost
//! `soft_factor` times more).
//!
//! **Objective** (non-smooth): `F(θ) = ‖T_{w→Ṽ}(θ)‖∞ + λ Σ_ij c_ij |θ_ij|`, with
//! `λ = link_weight · γ_0` (γ_0 the K = 0 value). The H∞ norm is the peak of
//! `σ_max(G(jω))` over a frequency set (0, the imaginary parts of A's 24 least damped
//! oscillatory eigenvalues, a 32-point log grid, evaluated on the reduced system of
//! [`crate::freq`] in parallel, then a golden-section refinement around the up to three
//! best sampled maxima within 5 % of the best); its gradient at the peak is
//! `∂σ/∂A_pq = Re(conj(b_p) a_q)` with `a = (jωI − A)⁻¹ E v`, `b = (jωI − A)⁻ᴴ Cᵀ u`
//! (u, v the top singular vectors), and A is affine in θ. The L1 term is handled by a
//! proximal step (soft thresholding), which sets unneeded links exactly to zero.
//!
//! **Constraints** kept along the way by rejecting steps (the start is feasible):
//! `max Re λ(A) ≤ −(1+10⁻²) σ_floor` with `σ_floor = decay_fraction · σ_0` (σ_0 the decay
//! rate of the start), and the all-states norm at its sampled frequencies not above the
//! K = 0 value of the start (it peaks at ω = 0 and its DC value does not depend on k).
//!
//! **Steps** of [`synthesize`]: the parametrisation θ ↦ gains (`Structure::new`), the start
//! point and what it fixes (γ_0, σ_floor, the all-states cap, λ: `Search::start`), one
//! proximal-gradient run from θ_0 and one from each of a few random consensus gains
//! (`Search::descend`, `Search::restarts`), pruning of links below
//! `prune_relative · max|k|` (`prune`); then [`crate::verify`] computes the exact norms
//! (Hamiltonian iteration) and the Riccati bounded-real certificates of the final gains,
//! and the reported γ is the certified bound. [`certified_design`] wraps it with the
//! equilibrium into a design file.

use super::graph::{is_physical, Graph};
use super::shared::{self, num, Progress};
use crate::equilibrium::EquilibriumSettings;
use crate::error::DesignError;
use crate::freq::{frequency_points, modulus_grid, resonance_frequencies, Response};
use crate::linalg::{eigenvalues, spectral_abscissa};
use crate::rng::SplitMix64;
use crate::settings::{Validate, Validated};
use crate::verify::{self, Output, Verification};
use dcmg_fmu::design::{self, Design, Extra};
use dcmg_fmu::model::equations::{
    error_system, int_index, it_index, v_index, voltage_output, Gains,
};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::time::Instant;

/// Knobs of the certified synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CertifiedSettings {
    pub graph: Graph,
    /// L1 weight per unit of scaled gain, relative to the K = 0 norm γ_0.
    pub link_weight: f64,
    /// Extra cost factor of a non-physical link (soft graph).
    pub soft_factor: f64,
    /// The decay-rate floor as a fraction of the start's decay rate.
    pub decay_fraction: f64,
    /// Relative tolerance of the all-states norm against its K = 0 value.
    pub all_gain_tolerance: f64,
    /// Re-tune the local PI gains in the same search.
    pub retune_local: bool,
    /// Proximal-gradient iterations per start.
    pub iterations: usize,
    /// Random restarts (besides the start at k = 0).
    pub restarts: usize,
    /// Links with |k| below this fraction of the largest are pruned.
    pub prune_relative: f64,
    /// Seed of the restarts.
    pub seed: u64,
}

impl Default for CertifiedSettings {
    fn default() -> Self {
        Self {
            graph: Graph::Hard,
            link_weight: 0.01,
            soft_factor: 3.0,
            decay_fraction: 0.9,
            all_gain_tolerance: 2e-3,
            retune_local: true,
            iterations: 120,
            restarts: 1,
            prune_relative: 1e-3,
            seed: 1,
        }
    }
}

impl Validate for CertifiedSettings {
    fn validate(&self) -> Result<(), String> {
        let pos = |v: f64, name: &str| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be finite and ≥ 0, got {v}"))
            }
        };
        pos(self.link_weight, "link_weight")?;
        pos(self.soft_factor, "soft_factor")?;
        pos(self.all_gain_tolerance, "all_gain_tolerance")?;
        pos(self.prune_relative, "prune_relative")?;
        if !(self.decay_fraction.is_finite() && (0.0..1.0).contains(&self.decay_fraction)) {
            return Err(format!(
                "decay_fraction must be in [0, 1), got {}",
                self.decay_fraction
            ));
        }
        Ok(())
    }
}

/// The parametrisation θ ↦ gains.
struct Structure {
    n: usize,
    /// Allowed directed pairs (i listens to j) with their L1 cost factor.
    pairs: Vec<(usize, usize, f64)>,
    kp_scale: Vec<f64>,
    ki_scale: Vec<f64>,
    k_scale: f64,
    retune_local: bool,
    kp0: Vec<f64>,
    ki0: Vec<f64>,
    l_t: Vec<f64>,
    rated: Vec<f64>,
}

impl Structure {
    /// The parametrisation around the start gains `(kp0, ki0)`: θ holds kP_i/kP_scale,i and
    /// kI_i/kI_scale,i (if the local gains are re-tuned) and k_ij/k_scale for the links the
    /// graph allows, in the order of `pairs`.
    fn new(
        microgrid: &Microgrid,
        settings: &CertifiedSettings,
        kp0: Vec<f64>,
        ki0: Vec<f64>,
    ) -> Self {
        let n = microgrid.n_dgs();
        let rated: Vec<f64> = microgrid.i_rated().iter().copied().collect();
        let physical = microgrid.physical_neighbours();
        let mut pairs = Vec::new();
        for i in 0..n {
            for j in 0..n {
                if i == j {
                    continue;
                }
                let phys = is_physical(&physical, i, j);
                if let Some(factor) = settings.graph.link_factor(phys, settings.soft_factor) {
                    pairs.push((i, j, factor));
                }
            }
        }
        // k_ij / (P_nj L_ti) comparable with R_ti / L_ti when k ≈ R_t P_n: scale k by
        // the mean of R_t · I_rated · 10 (one unit of θ is a strong link).
        let k_scale = 10.0
            * microgrid
                .dgs
                .iter()
                .zip(&rated)
                .map(|(d, r)| d.r_t * r)
                .sum::<f64>()
            / n as f64;
        Self {
            n,
            pairs,
            kp_scale: kp0.iter().map(|k| k.abs().max(0.1)).collect(),
            ki_scale: ki0.iter().map(|k| k.abs().max(0.1)).collect(),
            k_scale,
            retune_local: settings.retune_local,
            kp0,
            ki0,
            l_t: microgrid.dgs.iter().map(|d| d.l_t).collect(),
            rated,
        }
    }

    /// θ of the start gains with K = 0.
    fn start_theta(&self) -> Vec<f64> {
        let n = self.n;
        let mut theta0 = vec![0.0; self.n_local() + self.pairs.len()];
        if self.retune_local {
            for i in 0..n {
                theta0[i] = self.kp0[i] / self.kp_scale[i];
                theta0[n + i] = self.ki0[i] / self.ki_scale[i];
            }
        }
        theta0
    }

    /// The indices of θ's link entries (those the L1 term and the pruning act on).
    fn links(&self) -> std::ops::Range<usize> {
        self.n_local()..self.n_local() + self.pairs.len()
    }

    fn n_local(&self) -> usize {
        if self.retune_local {
            2 * self.n
        } else {
            0
        }
    }

    fn gains(&self, theta: &[f64]) -> Gains {
        let n = self.n;
        let (kp, ki) = if self.retune_local {
            (
                (0..n).map(|i| theta[i] * self.kp_scale[i]).collect(),
                (0..n).map(|i| theta[n + i] * self.ki_scale[i]).collect(),
            )
        } else {
            (self.kp0.clone(), self.ki0.clone())
        };
        let mut k = DMatrix::zeros(n, n);
        let off = self.n_local();
        for (p, &(i, j, _)) in self.pairs.iter().enumerate() {
            k[(i, j)] = theta[off + p] * self.k_scale;
        }
        Gains {
            kp,
            ki,
            kc: vec![0.0; n],
            k,
        }
    }

    /// ∂σ/∂θ from the matrix gradient `g_pq = ∂σ/∂A_pq` (given as a closure).
    fn gradient(&self, g: impl Fn(usize, usize) -> f64) -> Vec<f64> {
        let n = self.n;
        let mut out = Vec::with_capacity(self.n_local() + self.pairs.len());
        if self.retune_local {
            for i in 0..n {
                out.push(g(it_index(i), v_index(i)) * self.kp_scale[i] / self.l_t[i]);
            }
            for i in 0..n {
                out.push(g(it_index(i), int_index(i)) * self.ki_scale[i] / self.l_t[i]);
            }
        }
        for &(i, j, _) in &self.pairs {
            let d = g(it_index(i), it_index(j)) / (self.rated[j] * self.l_t[i])
                - g(it_index(i), it_index(i)) / (self.rated[i] * self.l_t[i]);
            out.push(d * self.k_scale);
        }
        out
    }
}

/// One evaluation of the smooth part.
struct Eval {
    sigma: f64,
    /// The min-norm element of the convex hull of the active peak gradients.
    grad: Vec<f64>,
    max_re: f64,
    /// The closed loop's error system and eigenvalues (reused by the all-states check).
    sys: dcmg_fmu::model::equations::ErrorSystem,
    eig: Vec<nalgebra::Complex<f64>>,
}

/// Golden-section iterations of the peak refinement (the bracket shrinks to 0.618¹⁸ ≈
/// 2·10⁻⁴ of the grid spacing; σ is smooth at a peak, so the value is off by ~10⁻⁸).
const GOLDEN_STEPS: usize = 18;

/// Refined local maxima `(ω, σ)` of σ_max(G(jω)), largest first (at most `keep`).
/// The frequency set: 0, the imaginary parts of the least damped oscillatory eigenvalues
/// ([`resonance_frequencies`]), and a log grid of `grid` points over A's eigenvalue moduli
/// (×0.1 … ×10).
fn peaks(
    response: &Response,
    eig: &[nalgebra::Complex<f64>],
    grid: usize,
    keep: usize,
    golden_steps: usize,
) -> Vec<(f64, f64)> {
    let mut freqs = vec![0.0];
    freqs.extend(resonance_frequencies(eig));
    freqs.extend(modulus_grid(eig, 10.0, grid));
    freqs.sort_by(|x, y| x.total_cmp(y));
    freqs.dedup();
    let vals: Vec<f64> = crate::par::map(&freqs, |&w| response.sigma_max(w));
    let mut idx: Vec<usize> = (0..freqs.len())
        .filter(|&k| {
            (k == 0 || vals[k] >= vals[k - 1]) && (k + 1 == freqs.len() || vals[k] >= vals[k + 1])
        })
        .collect();
    idx.sort_by(|&x, &y| vals[y].total_cmp(&vals[x]));
    idx.truncate(keep);
    // only peaks that can be active are refined: the gradient uses those within 1 % of
    // the best (see `evaluate`), so a sampled peak more than 5 % below it is dropped
    if let Some(&first) = idx.first() {
        let best = vals[first];
        idx.retain(|&k| vals[k] >= 0.95 * best);
    }
    let mut out = Vec::new();
    for &k in &idx {
        let (mut w, mut s) = (freqs[k], vals[k]);
        if k + 1 < freqs.len() {
            // golden section on [ω_{k−1}, ω_{k+1}]
            let (mut a, mut b) = (if k > 0 { freqs[k - 1] } else { 0.0 }, freqs[k + 1]);
            let phi = 0.618_033_988_749_895;
            let mut x1 = b - phi * (b - a);
            let mut x2 = a + phi * (b - a);
            let mut f1 = response.sigma_max(x1);
            let mut f2 = response.sigma_max(x2);
            for _ in 0..golden_steps {
                if f1 > f2 {
                    b = x2;
                    x2 = x1;
                    f2 = f1;
                    x1 = b - phi * (b - a);
                    f1 = response.sigma_max(x1);
                } else {
                    a = x1;
                    x1 = x2;
                    f1 = f2;
                    x2 = a + phi * (b - a);
                    f2 = response.sigma_max(x2);
                }
            }
            for (x, f) in [(x1, f1), (x2, f2)] {
                if f > s {
                    s = f;
                    w = x;
                }
            }
        }
        out.push((w, s));
    }
    out.sort_by(|x, y| y.1.total_cmp(&x.1));
    out
}

/// Min-norm point of the convex hull of `gs` (Frank–Wolfe on the simplex).
fn min_norm_combination(gs: &[Vec<f64>]) -> Vec<f64> {
    let m = gs.len();
    if m == 1 {
        return gs[0].clone();
    }
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
    let gram: Vec<Vec<f64>> = gs
        .iter()
        .map(|x| gs.iter().map(|y| dot(x, y)).collect())
        .collect();
    let mut lam = vec![1.0 / m as f64; m];
    for it in 0..500 {
        let grad: Vec<f64> = (0..m)
            .map(|k| (0..m).map(|l| gram[k][l] * lam[l]).sum())
            .collect();
        let (kmin, _) =
            grad.iter().enumerate().fold(
                (0, f64::INFINITY),
                |acc, (k, &g)| if g < acc.1 { (k, g) } else { acc },
            );
        let step = 2.0 / (it as f64 + 2.0);
        for (k, l) in lam.iter_mut().enumerate() {
            *l = (1.0 - step) * *l + if k == kmin { step } else { 0.0 };
        }
    }
    let dim = gs[0].len();
    (0..dim)
        .map(|d| (0..m).map(|k| lam[k] * gs[k][d]).sum())
        .collect()
}

/// Peak of σ_max over frequency (sampled + refined) and a descent-relevant gradient.
fn evaluate(
    microgrid: &Microgrid,
    structure: &Structure,
    theta: &[f64],
    c: &DMatrix<f64>,
) -> Option<Eval> {
    let sys = error_system(microgrid, &structure.gains(theta));
    let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
    let max_re = spectral_abscissa(&eig);
    if max_re.is_nan() || max_re >= 0.0 {
        return Some(Eval {
            sigma: f64::INFINITY,
            grad: vec![],
            max_re,
            sys,
            eig,
        });
    }
    let pk = peaks(&Response::new(&sys.A, &sys.E, c), &eig, 32, 3, GOLDEN_STEPS);
    let best = pk.first()?.1;
    let mut gs = Vec::new();
    for &(w, s) in &pk {
        if s < (1.0 - 1e-2) * best {
            continue;
        }
        for fp in frequency_points(&sys.A, &sys.E, c, w, 1e-3) {
            gs.push(structure.gradient(|p, q| (fp.b[p].conj() * fp.a[q]).re));
        }
    }
    if gs.is_empty() {
        return None;
    }
    Some(Eval {
        sigma: best,
        grad: min_norm_combination(&gs),
        max_re,
        sys,
        eig,
    })
}

/// The all-states peak estimate of an evaluated point (its error system and eigenvalues).
fn all_states_estimate(microgrid: &Microgrid, e: &Eval) -> f64 {
    let (sys, eig) = (&e.sys, &e.eig);
    let max_re = spectral_abscissa(eig);
    if max_re.is_nan() || max_re >= 0.0 {
        return f64::INFINITY;
    }
    let c = Output::All.matrix(microgrid);
    // the all-states peak sits at or near ω = 0: a short grid, no eigen-frequencies
    let slow: Vec<_> = eig
        .iter()
        .map(|z| nalgebra::Complex::new(z.re, 0.0))
        .collect();
    // σ is even in ω and flat near its DC peak: 10 golden steps (0.618¹⁰ ≈ 8·10⁻³ of the
    // first grid interval) leave a value error far below the cap's tolerance
    peaks(&Response::new(&sys.A, &sys.E, &c), &slow, 12, 1, 10)
        .first()
        .map(|p| p.1)
        .unwrap_or(f64::INFINITY)
}

/// The synthesis result, before it becomes a design file.
#[derive(Debug, Clone)]
pub struct CertifiedResult {
    pub gains: Gains,
    pub verification: Verification,
    /// The K = 0 voltage-output norm of the start (γ_0).
    pub gamma_start: f64,
    /// The all-states norm of the start with K = 0 (the cap).
    pub all_reference: f64,
    /// The decay-rate floor σ_floor (1/s).
    pub decay_floor: f64,
    /// Decay rate of the start.
    pub decay_start: f64,
    /// Search iterations used over all starts.
    pub iterations: usize,
    pub links_before_pruning: usize,
    /// Whether the all-states bound stays within tolerance of the K = 0 value.
    pub all_within_reference: bool,
    /// Wall-clock seconds of the search and of the verification.
    pub search_seconds: f64,
    pub verify_seconds: f64,
}

impl CertifiedResult {
    /// Everything the `certified` mode promises: both gain certificates, the decay floor,
    /// and the all-states bound within tolerance of its K = 0 value.
    pub fn holds(&self) -> bool {
        self.verification.holds() && self.all_within_reference
    }
}

/// The search problem: the parametrisation, its start point θ₀ and the constraints and
/// weights derived from the start.
struct Search<'a> {
    microgrid: &'a Microgrid,
    structure: Structure,
    /// The output matrix of the objective's z = Ṽ.
    c: DMatrix<f64>,
    /// θ of the start: the start PI gains, K = 0.
    theta0: Vec<f64>,
    /// γ₀, the voltage-output peak of the start.
    gamma_start: f64,
    /// Decay rate σ₀ of the start (1/s).
    decay_start: f64,
    /// The decay-rate floor σ_floor (1/s).
    decay_floor: f64,
    /// The all-states norm of the start's PI gains with K = 0.
    all_reference: f64,
    /// The cap on the all-states estimate along the search.
    all_cap: f64,
    /// The L1 weight λ.
    lambda: f64,
}

impl<'a> Search<'a> {
    /// The start point: common PI gains tuned on the networked loop (see `tuning`; an
    /// isolated-DG tuning leaves modes near −0.06 1/s that the decay floor would then
    /// protect), no consensus; and what follows from it: γ₀, σ₀, σ_floor, the all-states
    /// reference and cap, λ.
    fn start(microgrid: &'a Microgrid, settings: &CertifiedSettings) -> Result<Self, DesignError> {
        let n = microgrid.n_dgs();
        let start_pi = crate::tuning::robust_common_pi(microgrid, 0.1);
        let (kp0, ki0) = (vec![start_pi.kp; n], vec![start_pi.ki; n]);
        let structure = Structure::new(microgrid, settings, kp0, ki0);
        let c = voltage_output(microgrid);
        let theta0 = structure.start_theta();
        let start = match evaluate(microgrid, &structure, &theta0, &c) {
            Some(e) if e.sigma.is_finite() => e,
            other => {
                return Err(DesignError::Infeasible {
                    stage: "local",
                    reason: format!(
                        "the networked PI start (see tuning.rs) is not a stable loop (max Re λ = {:.4e} 1/s)",
                        other.map_or(f64::NAN, |e| e.max_re)
                    ),
                })
            }
        };
        let gamma_start = start.sigma;
        let decay_start = -start.max_re;
        let decay_floor = settings.decay_fraction * decay_start;
        let all_reference =
            verify::all_states_norm_without_consensus(microgrid, &structure.kp0, &structure.ki0);
        // the cap: the K = 0 value of the start, with half the tolerance kept for the certificate
        let all_cap = all_reference * (1.0 + 0.3 * settings.all_gain_tolerance);
        let lambda = settings.link_weight * gamma_start;
        Ok(Self {
            microgrid,
            structure,
            c,
            theta0,
            gamma_start,
            decay_start,
            decay_floor,
            all_reference,
            all_cap,
            lambda,
        })
    }

    fn evaluate(&self, theta: &[f64]) -> Option<Eval> {
        evaluate(self.microgrid, &self.structure, theta, &self.c)
    }

    /// The L1 term `λ Σ c_ij |θ_ij|`.
    fn l1(&self, theta: &[f64]) -> f64 {
        let off = self.structure.n_local();
        self.structure
            .pairs
            .iter()
            .enumerate()
            .map(|(p, &(_, _, w))| w * theta[off + p].abs())
            .sum::<f64>()
            * self.lambda
    }

    /// The constraints: a finite peak, the decay floor (with a 1 % margin) and the
    /// all-states cap.
    fn feasible(&self, e: &Eval) -> bool {
        e.sigma.is_finite()
            && e.max_re <= -(1.0 + 1e-2) * self.decay_floor
            && all_states_estimate(self.microgrid, e) <= self.all_cap
    }

    /// The proximal-gradient step of length t: a gradient step on σ, then soft thresholding
    /// of the link entries by `t λ c_ij`.
    fn proximal_step(&self, theta: &[f64], grad: &[f64], t: f64) -> Vec<f64> {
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
    /// it stops when no step is accepted or F stalls (relative gain < 10⁻⁵ eight times in a
    /// row). Returns F and θ at its end, `None` if θ itself is not feasible; `used` counts
    /// the iterations.
    fn descend(
        &self,
        mut theta: Vec<f64>,
        iterations: usize,
        used: &mut usize,
    ) -> Option<(f64, Vec<f64>)> {
        let mut cur = self.evaluate(&theta)?;
        if !self.feasible(&cur) {
            return None;
        }
        let mut f_cur = cur.sigma + self.l1(&theta);
        let gnorm = cur
            .grad
            .iter()
            .map(|g| g * g)
            .sum::<f64>()
            .sqrt()
            .max(1e-12);
        let mut t = 0.05 / gnorm * cur.sigma.max(1e-9);
        let mut stall = 0;
        for _ in 0..iterations {
            *used += 1;
            let mut accepted = false;
            for _ in 0..12 {
                let trial = self.proximal_step(&theta, &cur.grad, t);
                if let Some(e) = self.evaluate(&trial) {
                    let f = e.sigma + self.l1(&trial);
                    if f < f_cur && self.feasible(&e) {
                        let gain = (f_cur - f) / f_cur;
                        stall = if gain < 1e-5 { stall + 1 } else { 0 };
                        theta = trial;
                        cur = e;
                        f_cur = f;
                        accepted = true;
                        t *= 1.6;
                        break;
                    }
                }
                t *= 0.35;
            }
            if !accepted || stall >= 8 {
                break;
            }
        }
        Some((f_cur, theta))
    }

    /// The restarts: one run from θ₀, then one from each of `restarts` random consensus
    /// gains (θ_ij uniform in ±0.15, local gains at the start); the least F wins, θ₀ if no
    /// run was feasible. Returns θ and the iterations used over all runs.
    fn restarts(&self, settings: &CertifiedSettings) -> (Vec<f64>, usize) {
        let mut rng = SplitMix64::new(settings.seed);
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut iterations = 0;
        for restart in 0..=settings.restarts {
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
fn prune(structure: &Structure, theta: &mut [f64], prune_relative: f64) -> usize {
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

/// Run the structured H∞ search and verify the result: start point, restarts of the
/// proximal-gradient descent, pruning, then [`verify::verify`] of the final gains (exact
/// norms, Riccati and decay certificates) and the all-states bound against its reference.
pub fn synthesize(
    microgrid: &Microgrid,
    settings: &Validated<CertifiedSettings>,
) -> Result<CertifiedResult, DesignError> {
    let clock = Instant::now();
    let search = Search::start(microgrid, settings)?;
    let (mut theta, iterations) = search.restarts(settings);
    let links_before_pruning = prune(&search.structure, &mut theta, settings.prune_relative);
    let gains = search.structure.gains(&theta);
    let search_seconds = clock.elapsed().as_secs_f64();
    let verification = verify::verify(microgrid, &gains, Output::Voltage, Some(search.decay_floor));
    let all_within_reference = verification.all.as_ref().is_some_and(|(_, cert)| {
        cert.gamma <= (1.0 + settings.all_gain_tolerance) * search.all_reference
    });
    Ok(CertifiedResult {
        gains,
        verification,
        gamma_start: search.gamma_start,
        all_reference: search.all_reference,
        decay_floor: search.decay_floor,
        decay_start: search.decay_start,
        iterations,
        links_before_pruning,
        all_within_reference,
        search_seconds,
        verify_seconds: clock.elapsed().as_secs_f64() - search_seconds,
    })
}

/// `certified` mode: equilibrium, structured H∞ search, certificate.
pub fn certified_design(
    microgrid: &Microgrid,
    eq_settings: &Validated<EquilibriumSettings>,
    settings: &Validated<CertifiedSettings>,
    progress: Progress,
) -> Result<Design, DesignError> {
    let t = Instant::now();
    let eq = shared::equilibrium_stage(microgrid, eq_settings, progress)?;
    progress(
        "lines",
        0.0,
        "not used (certified mode needs no line indices)",
    );
    let r = synthesize(microgrid, settings)?;
    progress(
        "local",
        0.0,
        &format!(
            "start: common networked PI gains with K = 0 (gamma_v = {:.4}, decay rate {:.4} 1/s); {}",
            r.gamma_start,
            r.decay_start,
            if settings.retune_local {
                "re-tuned jointly in the global search"
            } else {
                "kept fixed"
            }
        ),
    );
    progress(
        "global",
        r.search_seconds,
        &format!(
            "structured H-inf search: {} iterations, gamma_v {:.4} (K = 0 start) -> {:.4}, {} links kept of {}",
            r.iterations,
            r.gamma_start,
            r.verification
                .performance
                .as_ref()
                .map(|p| p.0.value())
                .unwrap_or(f64::NAN),
            design::links_of(microgrid, &r.gains.k).len(),
            r.links_before_pruning
        ),
    );
    let holds = r.holds();
    progress(
        "verification",
        r.verify_seconds,
        &format!(
            "Hamiltonian H-inf, Riccati + Cholesky certificates: {}",
            if holds { "hold" } else { "DO NOT hold" }
        ),
    );
    let mut s = shared::settings_map("certified", eq_settings, settings);
    s.insert("hinf_tol".into(), json!(verify::HINF_TOL));
    s.insert("performance_output".into(), json!("voltage"));
    let mut extra = Extra::new();
    extra.insert("gamma_start".into(), num(r.gamma_start));
    extra.insert("all_states_reference_k0".into(), num(r.all_reference));
    extra.insert(
        "all_states_within_reference".into(),
        json!(r.all_within_reference),
    );
    extra.insert("decay_rate_floor".into(), num(r.decay_floor));
    extra.insert("decay_rate_start".into(), num(r.decay_start));
    let lmi = r.verification.performance.as_ref().map(|p| p.1.lmi_min_eig);
    let cert = shared::certificate_block(&r.verification, Output::Voltage, holds, lmi, 0.0, extra);
    let gamma = cert.gamma;
    let solver = shared::solver_info(
        "clarabel (equilibrium) + structured H-inf search + Riccati certificate",
        t,
        if holds { "Certified" } else { "NotCertified" },
    );
    Ok(shared::assemble(
        microgrid, s, &eq, &r.gains, None, None, gamma, cert, solver,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_example as example;

    /// The properties every certified design must have, checked independently of the
    /// certificate code where possible: a dense frequency sweep never exceeds γ, the
    /// closed loop is Hurwitz, consensus rows vanish at proportional sharing, and the hard
    /// graph uses physical links only.
    fn check(m: &Microgrid, r: &CertifiedResult, graph: Graph) {
        let v = &r.verification;
        assert!(r.holds(), "{}: {v:?}", m.name);
        assert!(v.max_real_eig < 0.0);
        let (h, cert) = v.performance.as_ref().unwrap();
        assert!(h.value() <= cert.gamma && cert.lmi_min_eig > 0.0 && cert.p_min_eig > 0.0);
        let sys = error_system(m, &r.gains);
        let c = voltage_output(m);
        let sweep = crate::freq::log_grid(1e-3, 1e5, 400)
            .into_iter()
            .chain([0.0])
            .map(|w| crate::freq::sigma_max_full(&sys.A, &sys.E, &c, w))
            .fold(0.0, f64::max);
        assert!(
            sweep <= cert.gamma,
            "{}: sweep {sweep} > gamma {}",
            m.name,
            cert.gamma
        );
        let rated = m.i_rated();
        let cons = dcmg_fmu::model::equations::consensus_matrix(m, &r.gains.k);
        assert!((cons * &rated).amax() < 1e-9 * (1.0 + r.gains.k.amax()));
        if graph == Graph::Hard {
            let phys = m.physical_neighbours();
            for i in 0..m.n_dgs() {
                for j in 0..m.n_dgs() {
                    if r.gains.k[(i, j)] != 0.0 {
                        assert!(
                            phys.contains(&(i.min(j), i.max(j))),
                            "{}: link {j}->{i}",
                            m.name
                        );
                    }
                }
            }
        }
        // the all-states bound stays at its K = 0 value (within tolerance)
        let all = v.all.as_ref().unwrap();
        assert!(all.1.holds && all.1.gamma <= (1.0 + 2e-3) * r.all_reference);
        assert!(v.decay.as_ref().unwrap().holds && -v.max_real_eig >= r.decay_floor);
    }

    #[test]
    fn shipped_four_dg_grids_are_certified() {
        for name in ["paper-4dg", "paper-4dg-varied"] {
            for graph in [Graph::Hard, Graph::Soft] {
                let m = example(name);
                let settings = CertifiedSettings {
                    graph,
                    ..Default::default()
                };
                let r = synthesize(&m, &Validated::new(settings).unwrap()).unwrap();
                check(&m, &r, graph);
                // and it improves on the K = 0 start
                assert!(r.verification.performance.as_ref().unwrap().0.value() < r.gamma_start);
            }
        }
    }

    #[test]
    fn generated_grids_are_certified() {
        for (dgs, seed) in [(3, 11), (5, 12), (8, 13), (12, 14)] {
            let m = crate::generate::generate(&crate::generate::GenerateOptions {
                dgs,
                seed,
                ..Default::default()
            })
            .unwrap();
            let graph = if dgs % 2 == 0 {
                Graph::Soft
            } else {
                Graph::Hard
            };
            let settings = CertifiedSettings {
                graph,
                iterations: if dgs > 8 { 6 } else { 25 },
                restarts: 0,
                ..Default::default()
            };
            let r = synthesize(&m, &Validated::new(settings).unwrap()).unwrap();
            check(&m, &r, graph);
        }
    }
}
