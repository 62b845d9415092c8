//! `certified` mode: structured H∞ synthesis of the paper's controller, then a certificate —
//! over the microgrid's load envelope (the default) or at its nominal loads only.
//!
//! Uses: `error`, `settings`, `rng`, `par`, `linalg`, `freq`, `verify`, `robust`,
//! `equilibrium`, `tuning`, `synthesis::graph`, `synthesis::shared`. Used by: `synthesis`.
//!
//! **Over the envelope** (`envelope = auto`): the local layer gains the current feedback
//! kC_i (u_iL = kP_i Ṽ_i + kI_i ṽ_i + kC_i Ĩ_ti; see `tuning` for why the PI alone cannot
//! hold at light or constant-power load), θ also holds kC_i and the diagonal scaling
//! ln d_i of [`crate::robust`], and the objective's first term is the robust level
//! `γ_env(θ, D) = sup_ω γ*(ω)` over the box instead of the nominal norm: the search
//! minimises the bound it will certify. Its gradient at a peak is that of
//! [`crate::robust::level_gradient`], mapped through θ as below (∂A[I_ti, I_ti]/∂kC_i =
//! 1/L_ti). Constraints: the nominal loop's decay floor as below, its spectral radius
//! within `2π · max_bandwidth_hz` (an averaged converter model holds well below the
//! switching frequency, and without a cap the voltage norm keeps falling as the gains
//! grow), and robust stability at every sampled frequency (γ* finite). The start is
//! [`crate::tuning::envelope_start`] with D = I; if no grid point holds over the whole box,
//! the search runs on the largest of the boxes shrunk by 1/2, 1/4, … about the nominal
//! point that its start holds on. After the search, [`certify_envelope`] proves the bound
//! on the requested box, or on the largest homothetic shrink of it that it can
//! (`robust.fraction`), and checks it at corners and interior points.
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
//! rate of the start), and (nominal designs) the all-states norm at its sampled frequencies
//! not above the K = 0 value of the start (it peaks at ω = 0 and its DC value does not
//! depend on k); the design then requires the computed all-states norm within
//! `all_gain_tolerance` of that value (its certified bound may sit a few per cent above the
//! norm on large grids, so the bound is not what is compared).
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
use crate::certificate;
use crate::equilibrium::EquilibriumSettings;
use crate::error::DesignError;
use crate::freq::{frequency_points, modulus_grid, resonance_frequencies, Response};
use crate::linalg::{eigenvalues, is_hurwitz, spectral_abscissa};
use crate::rng::SplitMix64;
use crate::robust::{self, LoadBox, RobustCertificate};
use crate::settings::{Validate, Validated};
use crate::verify::{self, Output, Verification};
use dcmg_fmu::design::{self, ConductanceEnvelope, Design, Extra, Robust};
use dcmg_fmu::model::equations::{
    error_system, error_system_with_loads, int_index, it_index, v_index, voltage_output,
    ErrorSystem, Gains,
};
use dcmg_fmu::Microgrid;
use nalgebra::{Complex, DMatrix, DVector};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::time::Instant;

/// Which loads a certified design holds for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Envelope {
    /// The microgrid's load envelope: its file's `envelope` entries, else FORMAT.md's
    /// default (from no load to rated loading).
    Auto,
    /// The file's nominal loads only (no current feedback; the pre-envelope design).
    None,
}

/// Knobs of the certified synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CertifiedSettings {
    /// The loads the design must hold for.
    pub envelope: Envelope,
    /// Envelope designs: the nominal closed loop's spectral radius stays within
    /// `2π · max_bandwidth_hz` (rad/s).
    pub max_bandwidth_hz: f64,
    pub graph: Graph,
    /// The primary consensus term u_iG is designed (the paper's co-design). Off: K = 0 and
    /// no links, the sharing layer's network being the only communication (`dcmg
    /// synthesize` with the sharing layer; on paper-10dg the 26 consensus links moved
    /// γ_env by 1e-4).
    #[serde(default = "consensus_default")]
    pub consensus: bool,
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

fn consensus_default() -> bool {
    true
}

impl Default for CertifiedSettings {
    fn default() -> Self {
        Self {
            envelope: Envelope::Auto,
            max_bandwidth_hz: 500.0,
            graph: Graph::Hard,
            consensus: true,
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
        if !(self.max_bandwidth_hz.is_finite() && self.max_bandwidth_hz > 0.0) {
            return Err(format!(
                "max_bandwidth_hz must be finite and > 0, got {}",
                self.max_bandwidth_hz
            ));
        }
        if !(self.decay_fraction.is_finite() && (0.0..1.0).contains(&self.decay_fraction)) {
            return Err(format!(
                "decay_fraction must be in [0, 1), got {}",
                self.decay_fraction
            ));
        }
        Ok(())
    }
}

/// The parametrisation θ ↦ gains (and, over an envelope, the scaling D).
///
/// θ = [kP_i/kP_scale,i, kI_i/kI_scale,i, (kC_i/kC_scale,i) | k_ij/k_scale | (ln d_i)]: the
/// local block when the local gains are re-tuned (kC only with current feedback), the links
/// the graph allows in the order of `pairs`, and the scaling's logarithms over an envelope.
struct Structure {
    n: usize,
    /// Allowed directed pairs (i listens to j) with their L1 cost factor.
    pairs: Vec<(usize, usize, f64)>,
    kp_scale: Vec<f64>,
    ki_scale: Vec<f64>,
    kc_scale: Vec<f64>,
    k_scale: f64,
    retune_local: bool,
    /// kC is a decision variable (envelope designs re-tuning the local gains).
    current_feedback: bool,
    /// θ ends with ln d (envelope designs).
    scaling: bool,
    kp0: Vec<f64>,
    ki0: Vec<f64>,
    kc0: Vec<f64>,
    l_t: Vec<f64>,
    rated: Vec<f64>,
}

impl Structure {
    /// The parametrisation around the start gains `(kp0, ki0, kc0)`; `envelope` adds kC (if
    /// the local gains are re-tuned) and ln d.
    fn new(
        microgrid: &Microgrid,
        settings: &CertifiedSettings,
        (kp0, ki0, kc0): (Vec<f64>, Vec<f64>, Vec<f64>),
        envelope: bool,
    ) -> Self {
        let n = microgrid.n_dgs();
        let rated: Vec<f64> = microgrid.i_rated().iter().copied().collect();
        let physical = microgrid.physical_neighbours();
        let mut pairs = Vec::new();
        for i in 0..n {
            for j in 0..n {
                if i == j || !settings.consensus {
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
            kc_scale: kc0.iter().map(|k| k.abs().max(0.1)).collect(),
            k_scale,
            retune_local: settings.retune_local,
            current_feedback: envelope && settings.retune_local,
            scaling: envelope,
            kp0,
            ki0,
            kc0,
            l_t: microgrid.dgs.iter().map(|d| d.l_t).collect(),
            rated,
        }
    }

    /// θ of the start gains with K = 0 and D = I.
    fn start_theta(&self) -> Vec<f64> {
        let n = self.n;
        let mut theta0 = vec![0.0; self.scales().end];
        if self.retune_local {
            for i in 0..n {
                theta0[i] = self.kp0[i] / self.kp_scale[i];
                theta0[n + i] = self.ki0[i] / self.ki_scale[i];
                if self.current_feedback {
                    theta0[2 * n + i] = self.kc0[i] / self.kc_scale[i];
                }
            }
        }
        theta0
    }

    /// The indices of θ's link entries (those the L1 term and the pruning act on).
    fn links(&self) -> std::ops::Range<usize> {
        self.n_local()..self.n_local() + self.pairs.len()
    }

    /// The indices of θ's ln d entries (empty for nominal designs).
    fn scales(&self) -> std::ops::Range<usize> {
        let start = self.links().end;
        start..start + if self.scaling { self.n } else { 0 }
    }

    fn n_local(&self) -> usize {
        match (self.retune_local, self.current_feedback) {
            (false, _) => 0,
            (true, false) => 2 * self.n,
            (true, true) => 3 * self.n,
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
        let kc = if self.current_feedback {
            (0..n)
                .map(|i| theta[2 * n + i] * self.kc_scale[i])
                .collect()
        } else {
            self.kc0.clone()
        };
        let mut k = DMatrix::zeros(n, n);
        let off = self.n_local();
        for (p, &(i, j, _)) in self.pairs.iter().enumerate() {
            k[(i, j)] = theta[off + p] * self.k_scale;
        }
        Gains { kp, ki, kc, k }
    }

    /// The scaling d = exp(ln d) (all ones for nominal designs).
    fn scaling_of(&self, theta: &[f64]) -> Vec<f64> {
        if self.scaling {
            theta[self.scales()].iter().map(|x| x.exp()).collect()
        } else {
            vec![1.0; self.n]
        }
    }

    /// ∂f/∂θ from the matrix gradient `g_pq = ∂f/∂A_pq` (given as a closure) and, over an
    /// envelope, `∂f/∂(ln d_i)`.
    fn gradient(&self, g: impl Fn(usize, usize) -> f64, log_d: Option<&[f64]>) -> Vec<f64> {
        let n = self.n;
        let mut out = Vec::with_capacity(self.scales().end);
        if self.retune_local {
            for i in 0..n {
                out.push(g(it_index(i), v_index(i)) * self.kp_scale[i] / self.l_t[i]);
            }
            for i in 0..n {
                out.push(g(it_index(i), int_index(i)) * self.ki_scale[i] / self.l_t[i]);
            }
            if self.current_feedback {
                for i in 0..n {
                    out.push(g(it_index(i), it_index(i)) * self.kc_scale[i] / self.l_t[i]);
                }
            }
        }
        for &(i, j, _) in &self.pairs {
            let d = g(it_index(i), it_index(j)) / (self.rated[j] * self.l_t[i])
                - g(it_index(i), it_index(i)) / (self.rated[i] * self.l_t[i]);
            out.push(d * self.k_scale);
        }
        if self.scaling {
            out.extend_from_slice(log_d.expect("a scaling gradient over an envelope"));
        }
        out
    }
}

/// One evaluation of the smooth part.
struct Eval {
    /// The objective's norm term: the nominal σ peak, or the robust level γ_env.
    sigma: f64,
    /// The min-norm element of the convex hull of the active peak gradients.
    grad: Vec<f64>,
    /// Largest real part of the nominal loop's eigenvalues (1/s).
    max_re: f64,
    /// Spectral radius of the nominal loop (rad/s).
    radius: f64,
    /// The nominal closed loop's error system and eigenvalues (reused by the all-states check).
    sys: ErrorSystem,
    eig: Vec<Complex<f64>>,
}

impl Eval {
    /// A point whose objective is infinite (unstable, or not robustly stable).
    fn infeasible(max_re: f64, radius: f64, sys: ErrorSystem, eig: Vec<Complex<f64>>) -> Eval {
        Eval {
            sigma: f64::INFINITY,
            grad: vec![],
            max_re,
            radius,
            sys,
            eig,
        }
    }

    /// A point of objective `sigma` whose descent direction is the min-norm combination of
    /// the active gradients `gs`; `None` without any.
    fn descent(
        sigma: f64,
        gs: &[Vec<f64>],
        max_re: f64,
        radius: f64,
        sys: ErrorSystem,
        eig: Vec<Complex<f64>>,
    ) -> Option<Eval> {
        (!gs.is_empty()).then(|| Eval {
            sigma,
            grad: min_norm_combination(gs),
            max_re,
            radius,
            sys,
            eig,
        })
    }
}

/// The nominal loop of θ: its error system, eigenvalues, abscissa and spectral radius.
fn nominal_loop(
    microgrid: &Microgrid,
    gains: &Gains,
) -> (ErrorSystem, Vec<Complex<f64>>, f64, f64) {
    let sys = error_system(microgrid, gains);
    let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
    let max_re = spectral_abscissa(&eig);
    let radius = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
    (sys, eig, max_re, radius)
}

/// Golden-section iterations of the peak refinement (the bracket shrinks to 0.618¹⁸ ≈
/// 2·10⁻⁴ of the grid spacing; σ is smooth at a peak, so the value is off by ~10⁻⁸).
const GOLDEN_STEPS: usize = 18;

/// Refined local maxima `(ω, f(ω))` of a frequency function f (σ_max(G(jω)) or the robust
/// level γ*(ω)), largest first (at most `keep`). The frequency set: 0, the imaginary parts
/// of the least damped oscillatory eigenvalues ([`resonance_frequencies`]), and a log grid
/// of `grid` points over A's eigenvalue moduli (×0.1 … ×10).
fn peaks(
    f: &(dyn Fn(f64) -> f64 + Sync),
    eig: &[Complex<f64>],
    grid: usize,
    keep: usize,
    golden_steps: usize,
) -> Vec<(f64, f64)> {
    let mut freqs = vec![0.0];
    freqs.extend(resonance_frequencies(eig));
    freqs.extend(modulus_grid(eig, 10.0, grid));
    freqs.sort_by(|x, y| x.total_cmp(y));
    freqs.dedup();
    let vals: Vec<f64> = crate::par::map(&freqs, |&w| f(w));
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
            let mut f1 = f(x1);
            let mut f2 = f(x2);
            for _ in 0..golden_steps {
                if f1 > f2 {
                    b = x2;
                    x2 = x1;
                    f2 = f1;
                    x1 = b - phi * (b - a);
                    f1 = f(x1);
                } else {
                    a = x1;
                    x1 = x2;
                    f1 = f2;
                    x2 = a + phi * (b - a);
                    f2 = f(x2);
                }
            }
            for (x, fx) in [(x1, f1), (x2, f2)] {
                if fx > s {
                    s = fx;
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
    let (sys, eig, max_re, radius) = nominal_loop(microgrid, &structure.gains(theta));
    if !is_hurwitz(max_re) {
        return Some(Eval::infeasible(max_re, radius, sys, eig));
    }
    let response = Response::new(&sys.A, &sys.E, c);
    let pk = peaks(&|w| response.sigma_max(w), &eig, 32, 3, GOLDEN_STEPS);
    let best = pk.first()?.1;
    let mut gs = Vec::new();
    for &(w, s) in &pk {
        if s < (1.0 - 1e-2) * best {
            continue;
        }
        for fp in frequency_points(&sys.A, &sys.E, c, w, 1e-3) {
            gs.push(structure.gradient(|p, q| (fp.b[p].conj() * fp.a[q]).re, None));
        }
    }
    Eval::descent(best, &gs, max_re, radius, sys, eig)
}

/// The box an envelope search optimises over, as the uncertainty of [`crate::robust`].
struct EnvelopeObjective {
    /// The shrink factor of the box (about the nominal point) relative to the requested
    /// envelope.
    fraction: f64,
    centre: DVector<f64>,
    radius: Vec<f64>,
    /// The bandwidth cap on the nominal spectral radius (rad/s).
    max_radius: f64,
}

impl EnvelopeObjective {
    fn new(lbox: &LoadBox, fraction: f64, max_radius: f64) -> Self {
        Self {
            centre: lbox.centre(),
            radius: lbox.radius(),
            fraction,
            max_radius,
        }
    }
}

/// The robust level γ_env(θ, D) over the box (sampled + refined peaks of γ*(ω) of the
/// loop at the box's centre) and a descent-relevant gradient in θ (gains and ln d); the
/// decay rate and spectral radius are the nominal loop's.
fn evaluate_envelope(
    microgrid: &Microgrid,
    structure: &Structure,
    theta: &[f64],
    c: &DMatrix<f64>,
    env: &EnvelopeObjective,
) -> Option<Eval> {
    let gains = structure.gains(theta);
    let (sys, eig, max_re, radius) = nominal_loop(microgrid, &gains);
    if !is_hurwitz(max_re) {
        return Some(Eval::infeasible(max_re, radius, sys, eig));
    }
    let centre = error_system_with_loads(microgrid, &env.centre, &gains);
    let eig_c: Vec<_> = eigenvalues(&centre.A).iter().copied().collect();
    if !is_hurwitz(spectral_abscissa(&eig_c)) {
        return Some(Eval::infeasible(max_re, radius, sys, eig));
    }
    let d = structure.scaling_of(theta);
    let response = Response::new(&centre.A, &centre.E, c);
    let level = |w: f64| robust::level_value(&response, &env.radius, &d, w);
    let pk = peaks(&level, &eig_c, 32, 3, GOLDEN_STEPS);
    let best = pk.first()?.1;
    if !best.is_finite() || pk.iter().any(|p| !p.1.is_finite()) {
        return Some(Eval::infeasible(max_re, radius, sys, eig));
    }
    let mut gs = Vec::new();
    for &(w, s) in &pk {
        if s < (1.0 - 1e-2) * best {
            continue;
        }
        let Some(g) = response.transfer(w) else {
            continue;
        };
        let Some(lv) = robust::level(&g, &env.radius, &d, true) else {
            continue;
        };
        if let Some(lg) =
            robust::level_gradient(&centre.A, &centre.E, c, w, &g, &env.radius, &d, &lv)
        {
            gs.push(structure.gradient(|p, q| lg.d_a(p, q), Some(&lg.log_d)));
        }
    }
    Eval::descent(best, &gs, max_re, radius, sys, eig)
}

/// The all-states peak estimate of an evaluated point (its error system and eigenvalues).
fn all_states_estimate(microgrid: &Microgrid, e: &Eval) -> f64 {
    let (sys, eig) = (&e.sys, &e.eig);
    let max_re = spectral_abscissa(eig);
    if !is_hurwitz(max_re) {
        return f64::INFINITY;
    }
    let c = Output::All.matrix(microgrid);
    // the all-states peak sits at or near ω = 0: a short grid, no eigen-frequencies
    let slow: Vec<_> = eig.iter().map(|z| Complex::new(z.re, 0.0)).collect();
    // σ is even in ω and flat near its DC peak: 10 golden steps (0.618¹⁰ ≈ 8·10⁻³ of the
    // first grid interval) leave a value error far below the cap's tolerance
    let response = Response::new(&sys.A, &sys.E, &c);
    peaks(&|w| response.sigma_max(w), &slow, 12, 1, 10)
        .first()
        .map(|p| p.1)
        .unwrap_or(f64::INFINITY)
}

/// The outcome of [`certify_envelope`]: the box the bound is proved on and the checks.
#[derive(Debug, Clone)]
pub struct EnvelopeOutcome {
    /// The box the design was asked to hold for.
    pub requested: LoadBox,
    /// Where it came from: `file` (the microgrid's `envelope` entries) or `default`.
    pub source: &'static str,
    /// The largest homothetic shrink of `requested` about the nominal point that is
    /// certified (1 = all of it; 0 = none, then `certificate` is the nominal point's try).
    pub fraction: f64,
    /// The certificate on `requested.shrunk(fraction)`, or why there is none.
    pub certificate: Result<RobustCertificate, String>,
    /// The a-posteriori check at corners and interior points of the certified box.
    pub checks: robust::PointChecks,
}

impl EnvelopeOutcome {
    /// The whole requested box is certified.
    pub fn holds_fully(&self) -> bool {
        self.fraction >= 1.0 && self.holds()
    }

    /// A certificate holds (on the whole box or on the shrink `fraction`).
    pub fn holds(&self) -> bool {
        self.certificate.as_ref().is_ok_and(|c| c.holds())
    }

    /// The certified box.
    pub fn certified_box(&self) -> LoadBox {
        self.requested.shrunk(self.fraction)
    }
}

/// The synthesis result, before it becomes a design file.
#[derive(Debug, Clone)]
pub struct CertifiedResult {
    pub gains: Gains,
    pub verification: Verification,
    /// The objective's norm term at the start (γ_0: the nominal voltage norm, or the robust
    /// level over the envelope).
    pub gamma_start: f64,
    /// The all-states norm of the start's local gains with K = 0 (the nominal designs' cap).
    pub all_reference: f64,
    /// The decay-rate floor σ_floor (1/s).
    pub decay_floor: f64,
    /// Decay rate of the start.
    pub decay_start: f64,
    /// Search iterations used over all starts.
    pub iterations: usize,
    pub links_before_pruning: usize,
    /// Whether the computed all-states norm stays within tolerance of the K = 0 value.
    pub all_within_reference: bool,
    /// That tolerance (relative).
    pub all_gain_tolerance: f64,
    /// The envelope certificate (envelope designs).
    pub envelope: Option<EnvelopeOutcome>,
    /// The shrink of the envelope the search ran on (1 = all of it).
    pub search_fraction: f64,
    /// Over an envelope: why the nominal-only search ran instead (no robustly stable start).
    pub envelope_fallback: Option<String>,
    /// The scaling D the search ended with (all ones for nominal designs).
    pub scaling: Vec<f64>,
    /// The common start gains (kP, kI, kC).
    pub start: [f64; 3],
    /// Wall-clock seconds of the search and of the verification.
    pub search_seconds: f64,
    pub verify_seconds: f64,
    /// Wall time of the envelope certificate and its point checks (s).
    pub envelope_seconds: f64,
}

impl CertifiedResult {
    /// The nominal certificate: both gain certificates and the decay floor, and (nominal
    /// designs) the all-states norm within tolerance of its K = 0 value.
    pub fn nominal_holds(&self) -> bool {
        self.verification.holds() && (self.envelope.is_some() || self.all_within_reference)
    }

    /// Everything the `certified` mode promises: the nominal certificate and, over an
    /// envelope, the robust certificate on all of it.
    pub fn holds(&self) -> bool {
        self.nominal_holds() && self.envelope.as_ref().is_none_or(|e| e.holds_fully())
    }

    /// Every promise that does not hold, with its numbers (empty when [`Self::holds`]).
    pub fn failures(&self) -> Vec<String> {
        let v = &self.verification;
        let mut out = Vec::new();
        if let Some(e) = &v.error {
            out.push(format!("verification: {e}"));
        }
        if let Some(why) = &self.envelope_fallback {
            out.push(format!("envelope search: {why}"));
        }
        let gain =
            |name: &str, p: &Option<(certificate::HinfNorm, certificate::GainCertificate)>| {
                match p {
                Some((h, c)) if !c.holds => Some(format!(
                    "{name}: no Riccati certificate for gamma up to {:.6} (H-inf {:.6}, +{:.0e}): lambda_min(P) = {:.3e}, lambda_min(-R(P)) = {:.3e}",
                    c.gamma, h.value(), c.delta, c.p_min_eig, c.lmi_min_eig
                )),
                _ => None,
            }
            };
        out.extend(gain("voltage-gain certificate", &v.performance));
        out.extend(gain("all-states certificate", &v.all));
        if let Some(d) = &v.decay {
            if !d.holds {
                out.push(format!(
                    "decay floor: max Re(eig) = {:.6} 1/s is not below -{:.6} 1/s (short by {:.3e} 1/s)",
                    v.max_real_eig,
                    d.sigma,
                    v.max_real_eig + d.sigma
                ));
            }
        }
        if self.envelope.is_none() && !self.all_within_reference {
            if let Some((h, _)) = &v.all {
                out.push(format!(
                    "all-states norm {:.6} exceeds its K = 0 value {:.6} by {:.3} % (allowed {:.3} %)",
                    h.value(),
                    self.all_reference,
                    100.0 * (h.value() / self.all_reference - 1.0),
                    100.0 * self.all_gain_tolerance
                ));
            }
        }
        if let Some(e) = &self.envelope {
            match &e.certificate {
                Err(why) => out.push(format!(
                    "envelope certificate: none over {:.1} % of the envelope: {why}",
                    100.0 * e.fraction
                )),
                Ok(c) if !c.holds() => out.push(format!(
                    "envelope certificate: the Riccati check fails at gamma_env = {:.6} (lambda_min(P) = {:.3e}, lambda_min(-R(P)) = {:.3e})",
                    c.gamma, c.check.p_min_eig, c.check.lmi_min_eig
                )),
                Ok(_) if e.fraction < 1.0 => out.push(format!(
                    "envelope certificate: holds on {:.1} % of the envelope only (the box shrunk about the nominal loads)",
                    100.0 * e.fraction
                )),
                Ok(_) => {}
            }
        }
        out
    }
}

/// The search problem: the parametrisation, its start point θ₀ and the constraints and
/// weights derived from the start.
struct Search<'a> {
    microgrid: &'a Microgrid,
    structure: Structure,
    /// The output matrix of the objective's z = Ṽ.
    c: DMatrix<f64>,
    /// Over an envelope: the box and the cap.
    envelope: Option<EnvelopeObjective>,
    /// Over an envelope: the requested box (the search's box is a shrink of it).
    requested: Option<LoadBox>,
    /// Over an envelope with no robustly stable start: why the nominal-only search ran.
    fallback: Option<String>,
    /// θ of the start: the start gains, K = 0, D = I.
    theta0: Vec<f64>,
    /// γ₀, the objective's norm term at the start.
    gamma_start: f64,
    /// Decay rate σ₀ of the start (1/s).
    decay_start: f64,
    /// The decay-rate floor σ_floor (1/s).
    decay_floor: f64,
    /// The all-states norm of the start's local gains with K = 0.
    all_reference: f64,
    /// The cap on the all-states estimate along the search (nominal designs).
    all_cap: f64,
    /// The L1 weight λ.
    lambda: f64,
}

impl<'a> Search<'a> {
    /// The start point and what follows from it (γ₀, σ₀, σ_floor, the all-states reference
    /// and cap, λ). Nominal designs: common PI gains tuned on the networked loop (see
    /// `tuning`; an isolated-DG tuning leaves modes near −0.06 1/s that the decay floor would
    /// then protect), no consensus. Envelope designs: [`crate::tuning::envelope_start`] on
    /// the requested box, or on the largest of its shrinks by 1/2, 1/4, … it holds on.
    fn start(microgrid: &'a Microgrid, settings: &CertifiedSettings) -> Result<Self, DesignError> {
        let n = microgrid.n_dgs();
        let c = voltage_output(microgrid);
        let nominal = || {
            let pi = crate::tuning::robust_common_pi(microgrid, 0.1);
            let gains = (vec![pi.kp; n], vec![pi.ki; n], vec![0.0; n]);
            Structure::new(microgrid, settings, gains, false)
        };
        let mut fallback = None;
        let (structure, envelope) = match settings.envelope {
            Envelope::None => (nominal(), None),
            Envelope::Auto => {
                let requested = LoadBox::of(microgrid);
                let max_radius = 2.0 * std::f64::consts::PI * settings.max_bandwidth_hz;
                let mut fraction = 1.0;
                let start = loop {
                    let lbox = requested.shrunk(fraction);
                    if let Some(s) = crate::tuning::envelope_start(microgrid, &lbox, max_radius) {
                        break Some(s);
                    }
                    fraction *= 0.5;
                    if fraction < 1.0 / 64.0 {
                        break None;
                    }
                };
                match start {
                    Some(start) => {
                        let gains = (vec![start.kp; n], vec![start.ki; n], vec![start.kc; n]);
                        let env = EnvelopeObjective::new(
                            &requested.shrunk(fraction),
                            fraction,
                            max_radius,
                        );
                        (
                            Structure::new(microgrid, settings, gains, true),
                            Some((env, requested)),
                        )
                    }
                    // the nominal-only search, and the envelope certificate tried on its
                    // result (the largest certified shrink, possibly none)
                    None => {
                        fallback = Some(format!(
                            "no common (kP, kI, kC) of the start grid (tuning.rs) is robustly stable over even 1/64 of the load envelope within the bandwidth cap of {} Hz: the nominal-only search ran instead",
                            settings.max_bandwidth_hz
                        ));
                        (nominal(), None)
                    }
                }
            }
        };
        let (envelope, requested) = match envelope {
            Some((e, r)) => (Some(e), Some(r)),
            None => (None, None),
        };
        let theta0 = structure.start_theta();
        let evaluated = match &envelope {
            None => evaluate(microgrid, &structure, &theta0, &c),
            Some(env) => evaluate_envelope(microgrid, &structure, &theta0, &c, env),
        };
        let start = match evaluated {
            Some(e) if e.sigma.is_finite() => e,
            other => {
                return Err(DesignError::Infeasible {
                    stage: "local",
                    reason: format!(
                    "the start gains (see tuning.rs) are not a stable loop (max Re λ = {:.4e} 1/s)",
                    other.map_or(f64::NAN, |e| e.max_re)
                ),
                })
            }
        };
        let gamma_start = start.sigma;
        let decay_start = -start.max_re;
        let decay_floor = settings.decay_fraction * decay_start;
        let all_reference = verify::all_states_norm_without_consensus(
            microgrid,
            &structure.kp0,
            &structure.ki0,
            &structure.kc0,
        );
        // the cap: the K = 0 value of the start, with half the tolerance kept for the
        // certificate; envelope designs have none (their objective is the robust level)
        let all_cap = if envelope.is_some() {
            f64::INFINITY
        } else {
            all_reference * (1.0 + 0.3 * settings.all_gain_tolerance)
        };
        let lambda = settings.link_weight * gamma_start;
        Ok(Self {
            microgrid,
            structure,
            c,
            envelope,
            requested,
            theta0,
            gamma_start,
            decay_start,
            decay_floor,
            all_reference,
            all_cap,
            lambda,
            fallback,
        })
    }

    fn evaluate(&self, theta: &[f64]) -> Option<Eval> {
        match &self.envelope {
            None => evaluate(self.microgrid, &self.structure, theta, &self.c),
            Some(env) => evaluate_envelope(self.microgrid, &self.structure, theta, &self.c, env),
        }
    }

    /// The envelope objective on the requested box shrunk by `f`.
    fn objective_at(&self, f: f64) -> Option<EnvelopeObjective> {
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
    fn growth(&self, theta: &[f64]) -> Option<f64> {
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

    /// The constraints: a finite peak, the decay floor (with a 1 % margin), and the
    /// all-states cap (nominal designs) or the bandwidth cap (envelope designs).
    fn feasible(&self, e: &Eval) -> bool {
        e.sigma.is_finite()
            && e.max_re <= -(1.0 + 1e-2) * self.decay_floor
            && match &self.envelope {
                None => all_states_estimate(self.microgrid, e) <= self.all_cap,
                Some(env) => e.radius <= env.max_radius,
            }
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

/// Relative tolerance of the exact robust bound's iteration.
const ROBUST_TOL: f64 = 1e-7;

/// Bisection steps of the largest certified shrink of the envelope (resolution 2⁻¹⁰).
const FRACTION_STEPS: usize = 10;

/// The robust certificate of `gains` with scaling `d` on the box `lbox.shrunk(f)`, or why
/// there is none.
fn certify_box(
    microgrid: &Microgrid,
    gains: &Gains,
    d: &[f64],
    lbox: &LoadBox,
    f: f64,
) -> Result<RobustCertificate, String> {
    let b = lbox.shrunk(f);
    let sys = error_system_with_loads(microgrid, &b.centre(), gains);
    let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
    let cv = voltage_output(microgrid);
    let r = b.radius();
    let bound = robust::robust_bound(&sys.A, &sys.E, &cv, &r, d, &eig, ROBUST_TOL)
        .map_err(|e| e.to_string())?;
    Ok(robust::certify(&sys.A, &sys.E, &cv, &r, d, bound))
}

/// Prove the robust bound of `gains` (scaling `d`) on the requested envelope, or on the
/// largest homothetic shrink of it about the nominal point that holds (bisection from the
/// shrink `known` the search ran on, [`FRACTION_STEPS`] steps), then check it at corners and
/// interior points ([`robust::check_points`]).
fn certify_envelope(
    microgrid: &Microgrid,
    gains: &Gains,
    d: &[f64],
    known: f64,
    seed: u64,
) -> EnvelopeOutcome {
    let requested = LoadBox::of(microgrid);
    let source = if microgrid.conductance_box().default {
        "default"
    } else {
        "file"
    };
    let holds = |f: f64| {
        let c = certify_box(microgrid, gains, d, &requested, f);
        let ok = c.as_ref().is_ok_and(|c| c.holds());
        (ok, c)
    };
    let (mut fraction, mut certificate) = (1.0, holds(1.0).1);
    if !certificate.as_ref().is_ok_and(|c| c.holds()) {
        // bisection on [lo, hi]: lo holds (or is 0), hi does not
        let (mut lo, mut hi) = (0.0, 1.0);
        let mut best: Option<(f64, Result<RobustCertificate, String>)> = None;
        if known < 1.0 {
            let (ok, c) = holds(known);
            if ok {
                lo = known;
                best = Some((known, c));
            } else {
                hi = known;
            }
        }
        for _ in 0..FRACTION_STEPS {
            let mid = 0.5 * (lo + hi);
            let (ok, c) = holds(mid);
            if ok {
                lo = mid;
                best = Some((mid, c));
            } else {
                hi = mid;
            }
        }
        match best {
            Some((f, c)) => (fraction, certificate) = (f, c),
            None => fraction = 0.0,
        }
    }
    let checks = robust::check_points(microgrid, gains, &requested.shrunk(fraction), seed);
    EnvelopeOutcome {
        requested,
        source,
        fraction,
        certificate,
        checks,
    }
}

/// Run the structured H∞ search and verify the result: start point, restarts of the
/// proximal-gradient descent, pruning, then [`verify::verify`] of the final gains (exact
/// norms, Riccati and decay certificates), the all-states norm against its reference, and
/// over an envelope [`certify_envelope`].
pub fn synthesize(
    microgrid: &Microgrid,
    settings: &Validated<CertifiedSettings>,
) -> Result<CertifiedResult, DesignError> {
    let clock = Instant::now();
    let mut search = Search::start(microgrid, settings)?;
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
    let gains = search.structure.gains(&theta);
    let scaling = search.structure.scaling_of(&theta);
    let search_seconds = clock.elapsed().as_secs_f64();
    let verification = verify::verify(microgrid, &gains, Output::Voltage, Some(search.decay_floor));
    // the computed norm, not its certified bound (which may sit a few % above it)
    let all_within_reference = verification.all.as_ref().is_some_and(|(h, _)| {
        h.value() <= (1.0 + settings.all_gain_tolerance) * search.all_reference
    });
    let search_fraction = match (&search.envelope, &search.fallback) {
        (Some(e), _) => e.fraction,
        (None, Some(_)) => 0.0,
        (None, None) => 1.0,
    };
    let verify_seconds = clock.elapsed().as_secs_f64() - search_seconds;
    let envelope = (search.envelope.is_some() || search.fallback.is_some())
        .then(|| certify_envelope(microgrid, &gains, &scaling, search_fraction, settings.seed));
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
        all_gain_tolerance: settings.all_gain_tolerance,
        envelope,
        search_fraction,
        envelope_fallback: search.fallback.clone(),
        scaling,
        start: [
            search.structure.kp0[0],
            search.structure.ki0[0],
            search.structure.kc0[0],
        ],
        search_seconds,
        verify_seconds,
        envelope_seconds: clock.elapsed().as_secs_f64() - search_seconds - verify_seconds,
    })
}

/// The design file's `robust` block of an envelope outcome.
fn robust_block(e: &EnvelopeOutcome) -> Robust {
    let envelope = |b: &LoadBox, source: Option<&str>| ConductanceEnvelope {
        g_lo: b.g_lo.clone(),
        g_hi: b.g_hi.clone(),
        source: source.map(str::to_string),
        extra: Default::default(),
    };
    let mut extra = Extra::new();
    extra.insert("g_nominal".into(), json!(e.requested.g_nominal));
    extra.insert("check_method".into(), json!(e.checks.method));
    match &e.certificate {
        Ok(c) => {
            extra.insert(
                "bound".into(),
                json!({
                    "lower": num(c.bound.lower),
                    "upper": num(c.bound.upper),
                    "peak_omega": num(c.bound.omega),
                    "iterations": c.bound.iterations,
                }),
            );
            extra.insert("delta".into(), num(c.delta));
            extra.insert("p_min_eig".into(), num(c.check.p_min_eig));
            extra.insert("relative_margin".into(), num(c.check.relative_margin));
        }
        Err(why) => {
            extra.insert("error".into(), json!(why));
        }
    }
    let cert = e.certificate.as_ref().ok();
    Robust {
        holds: e.holds(),
        envelope: envelope(&e.requested, Some(e.source)),
        fraction: e.fraction,
        certified_box: (e.fraction < 1.0).then(|| envelope(&e.certified_box(), None)),
        method: Some(
            "scaled bounded-real inequality (norm-bound LDI, diagonal D): Riccati at gamma = (1+delta) gamma_env(D), Cholesky of P and of -R(P)".into(),
        ),
        d: cert.map_or_else(|| vec![1.0; e.requested.len()], |c| c.d.clone()),
        gamma: cert.filter(|c| c.holds()).map(|c| c.gamma),
        lmi_min_eig: cert.map(|c| c.check.lmi_min_eig).filter(|x| x.is_finite()),
        checked_points: Some(e.checks.points as u64),
        max_real_eig_checked: Some(e.checks.max_real_eig).filter(|x| x.is_finite()),
        hinf_checked_max: Some(e.checks.hinf_max).filter(|x| x.is_finite()),
        extra,
    }
}

/// `certified` mode: equilibrium, structured H∞ search, certificates.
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
    let envelope = r.envelope.is_some();
    let objective = if envelope { "gamma_env" } else { "gamma_v" };
    progress(
        "local",
        0.0,
        &format!(
            "start: common {} with K = 0 ({objective} = {:.4}, decay rate {:.4} 1/s); {}",
            if envelope {
                format!(
                    "(kP, kI, kC) = ({:.4}, {:.4}, {:.4} Ohm) over {:.1} % of the load envelope",
                    r.start[0],
                    r.start[1],
                    r.start[2],
                    100.0 * r.search_fraction
                )
            } else {
                "networked PI gains".to_string()
            },
            r.gamma_start,
            r.decay_start,
            if settings.retune_local {
                "re-tuned jointly in the global search"
            } else {
                "kept fixed"
            }
        ),
    );
    let reached = match &r.envelope {
        Some(e) => e.certificate.as_ref().map_or(f64::NAN, |c| c.bound.lower),
        None => r
            .verification
            .performance
            .as_ref()
            .map_or(f64::NAN, |p| p.0.value()),
    };
    progress(
        "global",
        r.search_seconds,
        &format!(
            "structured H-inf search: {} iterations, {objective} {:.4} (start) -> {:.4}, {} links kept of {}",
            r.iterations,
            r.gamma_start,
            reached,
            design::links_of(microgrid, &r.gains.k).len(),
            r.links_before_pruning
        ),
    );
    let nominal_holds = r.nominal_holds();
    if let Some(e) = &r.envelope {
        progress(
            "envelope",
            r.envelope_seconds,
            &format!(
                "scaled bounded-real certificate over {:.1} % of the load envelope ({}): {}; checked at {} points: max Re(eig) {:.4} 1/s, max H-inf {:.4}",
                100.0 * e.fraction,
                e.source,
                match &e.certificate {
                    Ok(c) if c.holds() => format!("gamma_env <= {:.4}", c.gamma),
                    Ok(_) => "the Riccati check fails".to_string(),
                    Err(why) => why.clone(),
                },
                e.checks.points,
                e.checks.max_real_eig,
                e.checks.hinf_max
            ),
        );
    }
    progress(
        "verification",
        r.verify_seconds,
        &format!(
            "Hamiltonian H-inf, Riccati + Cholesky certificates at the nominal loads: {}",
            if nominal_holds { "hold" } else { "DO NOT hold" }
        ),
    );
    let mut s = shared::settings_map("certified", eq_settings, settings);
    s.insert("hinf_tol".into(), json!(verify::HINF_TOL));
    s.insert("performance_output".into(), json!("voltage"));
    let mut extra = Extra::new();
    extra.insert("objective".into(), json!(objective));
    extra.insert("gamma_start".into(), num(r.gamma_start));
    extra.insert("all_states_reference_k0".into(), num(r.all_reference));
    extra.insert(
        "all_states_within_reference".into(),
        json!(r.all_within_reference),
    );
    extra.insert("decay_rate_floor".into(), num(r.decay_floor));
    extra.insert("decay_rate_start".into(), num(r.decay_start));
    let failures = r.failures();
    if !failures.is_empty() {
        extra.insert("failures".into(), json!(failures));
    }
    let lmi = r.verification.performance.as_ref().map(|p| p.1.lmi_min_eig);
    let cert = shared::certificate_block(
        &r.verification,
        Output::Voltage,
        nominal_holds,
        lmi,
        0.0,
        extra,
    );
    // DESIGN-FORMAT.md: in certified mode distributed.gamma is certificate.gamma (the
    // robust bound is robust.gamma)
    let gamma = cert.gamma;
    let holds = r.holds();
    let solver = shared::solver_info(
        "clarabel (equilibrium) + structured H-inf search + Riccati certificate",
        t,
        if holds { "Certified" } else { "NotCertified" },
    );
    let mut d = shared::assemble(microgrid, s, &eq, &r.gains, None, None, gamma, cert, solver);
    d.robust = r.envelope.as_ref().map(robust_block);
    Ok(d)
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
        if let Some(env) = &r.envelope {
            check_envelope(m, r, env);
        }
    }

    /// The microgrid with DG i's load replaced by one of incremental conductance `g[i]`
    /// (a resistor for g ≥ 0, a constant-power load P = −g·v_nominal² for g < 0).
    fn at_conductance(m: &Microgrid, g: &DVector<f64>) -> Microgrid {
        let mut m = m.clone();
        let v2 = m.v_nominal * m.v_nominal;
        for (d, &gi) in m.dgs.iter_mut().zip(g.iter()) {
            d.load.r = (gi > 0.0).then(|| 1.0 / gi);
            d.load.p = if gi < 0.0 { -gi * v2 } else { 0.0 };
        }
        m
    }

    /// Over the whole requested envelope (certified fully): at the corners of the box (its
    /// extreme points; all of them up to 6 DGs, else the 64 that vary DGs 1–6) the closed loop
    /// is Hurwitz and a dense sweep of the voltage output stays below γ_env; the error
    /// system is rebuilt from the microgrid file, not from the robust module.
    fn check_envelope(m: &Microgrid, r: &CertifiedResult, env: &EnvelopeOutcome) {
        assert!(env.holds_fully(), "{}: fraction {}", m.name, env.fraction);
        let gamma = env.certificate.as_ref().unwrap().gamma;
        let b = env.certified_box();
        let n = m.n_dgs().min(6);
        for k in 0..(1u64 << n) {
            let mg = at_conductance(m, &b.corner(k));
            assert!(
                (mg.incremental_conductance() - b.corner(k)).amax() < 1e-9,
                "the corner's loads reproduce its conductances"
            );
            let sys = error_system(&mg, &r.gains);
            let eig = sys.A.clone().complex_eigenvalues();
            assert!(eig.iter().all(|e| e.re < 0.0), "{} corner {k}", m.name);
            let c = voltage_output(&mg);
            let sweep = crate::freq::log_grid(1e-2, 1e5, 200)
                .into_iter()
                .chain([0.0])
                .map(|w| crate::freq::sigma_max_full(&sys.A, &sys.E, &c, w))
                .fold(0.0, f64::max);
            assert!(sweep <= gamma, "{} corner {k}: {sweep} > {gamma}", m.name);
        }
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

    /// Without an envelope the search keeps kC = 0 and certifies the nominal point only;
    /// with the default envelope every DG gets current feedback (kC < 0) and the loop is
    /// stable with no load at all.
    #[test]
    fn nominal_only_design_has_no_current_feedback() {
        let m = example("paper-4dg");
        let settings = CertifiedSettings {
            envelope: Envelope::None,
            ..Default::default()
        };
        let r = synthesize(&m, &Validated::new(settings).unwrap()).unwrap();
        assert!(r.envelope.is_none());
        check(&m, &r, Graph::Hard);
        assert!(r.gains.kc.iter().all(|&k| k == 0.0));
        let robust = synthesize(&m, &Validated::new(CertifiedSettings::default()).unwrap());
        let robust = robust.unwrap();
        assert!(robust.gains.kc.iter().all(|&k| k < 0.0));
        // no load at all: the envelope design stays stable
        let none = at_conductance(&m, &DVector::zeros(m.n_dgs()));
        let eig = error_system(&none, &robust.gains).A.complex_eigenvalues();
        assert!(eig.iter().all(|e| e.re < 0.0));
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
