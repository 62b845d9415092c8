//! The objective's norm term at θ and a descent-relevant gradient: the peak of σ_max over
//! frequency (nominal designs) or the robust level γ_env over the box (envelope designs),
//! both sampled and refined by golden sections; and the all-states estimate of the nominal
//! designs' cap.

use super::structure::Structure;
use crate::freq::{frequency_points, modulus_grid, resonance_frequencies, Response};
use crate::linalg::{eigenvalues, is_hurwitz, spectral_abscissa};
use crate::robust::{self, LoadBox};
use crate::verify::Output;
use dcmg_fmu::model::equations::{error_system, error_system_with_loads, ErrorSystem, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::{Complex, DMatrix, DVector};

/// One evaluation of the smooth part.
pub(super) struct Eval {
    /// The objective's norm term: the nominal σ peak, or the robust level γ_env.
    pub(super) sigma: f64,
    /// The min-norm element of the convex hull of the active peak gradients.
    pub(super) grad: Vec<f64>,
    /// Largest real part of the nominal loop's eigenvalues (1/s).
    pub(super) max_re: f64,
    /// Spectral radius of the nominal loop (rad/s).
    pub(super) radius: f64,
    /// The nominal closed loop's error system and eigenvalues (reused by the all-states check).
    pub(super) sys: ErrorSystem,
    pub(super) eig: Vec<Complex<f64>>,
}

impl Eval {
    /// A point whose objective is infinite (unstable, or not robustly stable).
    pub(super) fn infeasible(
        max_re: f64,
        radius: f64,
        sys: ErrorSystem,
        eig: Vec<Complex<f64>>,
    ) -> Eval {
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
    pub(super) fn descent(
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
pub(super) fn nominal_loop(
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
pub(super) const GOLDEN_STEPS: usize = 18;

/// Refined local maxima `(ω, f(ω))` of a frequency function f (σ_max(G(jω)) or the robust
/// level γ*(ω)), largest first (at most `keep`). The frequency set: 0, the imaginary parts
/// of the least damped oscillatory eigenvalues ([`resonance_frequencies`]), and a log grid
/// of `grid` points over A's eigenvalue moduli (×0.1 … ×10).
pub(super) fn peaks(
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
pub(super) fn min_norm_combination(gs: &[Vec<f64>]) -> Vec<f64> {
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
pub(super) fn evaluate(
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
pub(super) struct EnvelopeObjective {
    /// The shrink factor of the box (about the nominal point) relative to the requested
    /// envelope.
    pub(super) fraction: f64,
    pub(super) centre: DVector<f64>,
    pub(super) radius: Vec<f64>,
    /// The bandwidth cap on the nominal spectral radius (rad/s).
    pub(super) max_radius: f64,
}

impl EnvelopeObjective {
    pub(super) fn new(lbox: &LoadBox, fraction: f64, max_radius: f64) -> Self {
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
pub(super) fn evaluate_envelope(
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
pub(super) fn all_states_estimate(microgrid: &Microgrid, e: &Eval) -> f64 {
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
