//! The objective's norm term at θ and a descent-relevant gradient: the peak of σ_max over
//! frequency (nominal designs) or the robust level γ_env over the box (envelope designs),
//! both sampled and refined by Brent's method; and the all-states estimate of the nominal
//! designs' cap.
//!
//! The value comes first and the gradient only on request ([`gradient`]): a line search
//! rejects most of the points it evaluates, and a rejected point needs no gradient. Over
//! an envelope the nominal loop (its decay rate and spectral radius, for the constraints)
//! is likewise computed only when a point's value makes it a candidate ([`Eval::nominal`]).

use super::structure::Structure;
use crate::freq::{frequency_points, modulus_grid, resonance_frequencies, Response};
use crate::linalg::{eigenvalues, is_hurwitz, spectral_abscissa};
use crate::robust::{self, LoadBox};
use crate::verify::Output;
use dcmg_fmu::model::equations::{error_system, error_system_with_loads, ErrorSystem};
use dcmg_fmu::Microgrid;
use nalgebra::{Complex, DMatrix, DVector};
use std::cell::OnceCell;

/// The nominal closed loop of θ: its error system, eigenvalues, abscissa and spectral radius.
pub(super) struct NominalLoop {
    pub(super) sys: ErrorSystem,
    pub(super) eig: Vec<Complex<f64>>,
    /// Largest real part of the eigenvalues (1/s).
    pub(super) max_re: f64,
    /// Spectral radius (rad/s).
    pub(super) radius: f64,
}

impl NominalLoop {
    fn of(microgrid: &Microgrid, structure: &Structure, theta: &[f64]) -> Self {
        let sys = error_system(microgrid, &structure.gains(theta));
        let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
        let max_re = spectral_abscissa(&eig);
        let radius = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
        Self {
            sys,
            eig,
            max_re,
            radius,
        }
    }
}

/// One evaluation of the smooth part's value.
pub(super) struct Eval {
    /// The objective's norm term: the nominal σ peak, or the robust level γ_env (+∞ where
    /// the loop is unstable or not robustly stable).
    pub(super) sigma: f64,
    /// The frequencies of the refined peaks within 1 % of `sigma` (the active branches of
    /// the non-smooth maximum, whose gradients make the descent direction).
    pub(super) active: Vec<f64>,
    nominal: OnceCell<NominalLoop>,
}

impl Eval {
    /// A point whose objective is infinite (unstable, or not robustly stable).
    fn infeasible(nominal: Option<NominalLoop>) -> Eval {
        Eval {
            sigma: f64::INFINITY,
            active: vec![],
            nominal: nominal.map(OnceCell::from).unwrap_or_default(),
        }
    }

    /// The point of objective `sigma` with its peaks (largest first).
    fn at_peaks(peaks: &[(f64, f64)], nominal: Option<NominalLoop>) -> Eval {
        let Some(&(_, best)) = peaks.first() else {
            return Eval::infeasible(nominal);
        };
        if peaks.iter().any(|p| !p.1.is_finite()) {
            return Eval::infeasible(nominal);
        }
        Eval {
            sigma: best,
            active: peaks
                .iter()
                .filter(|p| p.1 >= (1.0 - 1e-2) * best)
                .map(|p| p.0)
                .collect(),
            nominal: nominal.map(OnceCell::from).unwrap_or_default(),
        }
    }

    /// The nominal loop of θ (the θ this point was evaluated at), computed on first use.
    pub(super) fn nominal(
        &self,
        microgrid: &Microgrid,
        structure: &Structure,
        theta: &[f64],
    ) -> &NominalLoop {
        self.nominal
            .get_or_init(|| NominalLoop::of(microgrid, structure, theta))
    }
}

/// Evaluations of Brent's method per refined peak at most.
const BRENT_EVALUATIONS: usize = 8;

/// Relative tolerance on ω of the peak refinement: σ is smooth at a peak, so the value is
/// off by O(10⁻⁸) relative, far below the descent's stall threshold (10⁻⁴).
const BRENT_TOLERANCE: f64 = 1e-4;

/// The maximum of f on `[a, b]` near `x` (f(x) = `fx` given, `a ≤ x < b`) by Brent's
/// method (parabolic interpolation with golden-section safeguards; R. P. Brent,
/// *Algorithms for Minimization without Derivatives*, 1973, ch. 5), to a relative
/// tolerance [`BRENT_TOLERANCE`] on ω or [`BRENT_EVALUATIONS`] evaluations. Returns the
/// best point seen (never below `fx`).
fn brent_max(f: &dyn Fn(f64) -> f64, a: f64, b: f64, x: f64, fx: f64) -> (f64, f64) {
    const CGOLD: f64 = 0.381_966_011_250_105;
    // minimise g = −f
    let (mut a, mut b) = (a, b);
    let (mut x, mut w, mut v) = (x, x, x);
    let (mut gx, mut gw, mut gv) = (-fx, -fx, -fx);
    let (mut d, mut e) = (0.0f64, 0.0f64);
    let floor = 1e-7 * (b - a);
    for _ in 0..BRENT_EVALUATIONS {
        let xm = 0.5 * (a + b);
        let tol1 = BRENT_TOLERANCE * x.abs() + floor;
        let tol2 = 2.0 * tol1;
        if (x - xm).abs() <= tol2 - 0.5 * (b - a) {
            break;
        }
        let mut golden = true;
        if e.abs() > tol1 {
            let r = (x - w) * (gx - gv);
            let mut q = (x - v) * (gx - gw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            } else {
                q = -q;
            }
            let e_old = e;
            e = d;
            if p.abs() < (0.5 * q * e_old).abs() && p > q * (a - x) && p < q * (b - x) {
                d = p / q;
                let u = x + d;
                if u - a < tol2 || b - u < tol2 {
                    d = tol1.copysign(xm - x);
                }
                golden = false;
            }
        }
        if golden {
            e = if x >= xm { a - x } else { b - x };
            d = CGOLD * e;
        }
        let u = if d.abs() >= tol1 {
            x + d
        } else {
            x + tol1.copysign(d)
        };
        let gu = -f(u);
        if gu.is_nan() || gu == f64::NEG_INFINITY {
            return (u, f64::INFINITY);
        }
        if gu <= gx {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            (v, gv, w, gw, x, gx) = (w, gw, x, gx, u, gu);
        } else {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if gu <= gw || w == x {
                (v, gv, w, gw) = (w, gw, u, gu);
            } else if gu <= gv || v == x || v == w {
                (v, gv) = (u, gu);
            }
        }
    }
    (x, -gx)
}

/// Refined local maxima `(ω, f(ω))` of a frequency function f (σ_max(G(jω)) or the robust
/// level γ*(ω)), largest first (at most `keep`). The frequency set: 0, the imaginary parts
/// of the least damped oscillatory eigenvalues ([`resonance_frequencies`]), and a log grid
/// of `grid` points over A's eigenvalue moduli (×0.1 … ×10); each sampled local maximum
/// within 5 % of the best is refined on the interval between its grid neighbours by
/// [`brent_max`], the peaks in parallel.
pub(super) fn peaks(
    f: &(dyn Fn(f64) -> f64 + Sync),
    eig: &[Complex<f64>],
    grid: usize,
    keep: usize,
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
    // the best (see `Eval`), so a sampled peak more than 5 % below it is dropped
    if let Some(&first) = idx.first() {
        let best = vals[first];
        idx.retain(|&k| vals[k] >= 0.95 * best);
    }
    let mut out = crate::par::map(&idx, |&k| {
        if k + 1 < freqs.len() && vals[k].is_finite() {
            let a = if k > 0 { freqs[k - 1] } else { 0.0 };
            brent_max(f, a, freqs[k + 1], freqs[k], vals[k])
        } else {
            (freqs[k], vals[k])
        }
    });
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

/// Peak of σ_max over frequency (sampled + refined) of the nominal loop (nominal designs).
pub(super) fn evaluate(
    microgrid: &Microgrid,
    structure: &Structure,
    theta: &[f64],
    c: &DMatrix<f64>,
) -> Eval {
    let nominal = NominalLoop::of(microgrid, structure, theta);
    if !is_hurwitz(nominal.max_re) {
        return Eval::infeasible(Some(nominal));
    }
    let response = Response::new(&nominal.sys.A, &nominal.sys.E, c);
    let pk = peaks(&|w| response.sigma_max(w), &nominal.eig, 32, 3);
    Eval::at_peaks(&pk, Some(nominal))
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
    /// Whether the nominal loads lie in the box (see [`evaluate_envelope`]).
    nominal_inside: bool,
}

impl EnvelopeObjective {
    pub(super) fn new(lbox: &LoadBox, fraction: f64, max_radius: f64) -> Self {
        let nominal_inside = (0..lbox.len())
            .all(|i| lbox.g_lo[i] <= lbox.g_nominal[i] && lbox.g_nominal[i] <= lbox.g_hi[i]);
        Self {
            centre: lbox.centre(),
            radius: lbox.radius(),
            fraction,
            max_radius,
            nominal_inside,
        }
    }
}

/// The robust level γ_env(θ, D) over the box (sampled + refined peaks of γ*(ω) of the
/// loop at the box's centre); +∞ if the loop is not stable or robust stability fails at a
/// sampled frequency.
///
/// Stability: when the nominal loads lie in the box (always for the default envelope, and
/// for every shrink of a box about them), the nominal loop's eigenvalues stand in for the
/// centre loop's: a finite γ*(ω) means no load of the box puts an eigenvalue at jω
/// ([`crate::robust`]), so the eigenvalues of the loop cannot cross the imaginary axis
/// between the nominal point and the centre, and a Hurwitz nominal loop makes the centre's
/// Hurwitz too (at the sampled frequencies: this is the search's estimate; the certificate
/// computes the centre's eigenvalues and the exact bound). The nominal loop is needed for
/// the constraints anyway, so an evaluation costs one eigenvalue decomposition instead of
/// two, and its eigenvalues also place the frequency samples ([`peaks`]). A box without
/// the nominal point uses the centre loop's eigenvalues, and the nominal loop is computed
/// on demand ([`Eval::nominal`]).
pub(super) fn evaluate_envelope(
    microgrid: &Microgrid,
    structure: &Structure,
    theta: &[f64],
    c: &DMatrix<f64>,
    env: &EnvelopeObjective,
) -> Eval {
    let gains = structure.gains(theta);
    let centre = error_system_with_loads(microgrid, &env.centre, &gains);
    let (eig, nominal) = if env.nominal_inside {
        let nominal = NominalLoop::of(microgrid, structure, theta);
        if !is_hurwitz(nominal.max_re) {
            return Eval::infeasible(Some(nominal));
        }
        (nominal.eig.clone(), Some(nominal))
    } else {
        let eig_c: Vec<_> = eigenvalues(&centre.A).iter().copied().collect();
        if !is_hurwitz(spectral_abscissa(&eig_c)) {
            return Eval::infeasible(None);
        }
        (eig_c, None)
    };
    let d = structure.scaling_of(theta);
    let response = Response::new(&centre.A, &centre.E, c);
    let level = |w: f64| robust::level_value(&response, &env.radius, &d, w);
    let pk = peaks(&level, &eig, 32, 3);
    Eval::at_peaks(&pk, nominal)
}

/// The descent direction at an evaluated point: the min-norm element of the convex hull of
/// the gradients in θ at its active peaks (`None` without any). Nominal designs: of σ_max
/// (`∂σ/∂A_pq = Re(conj(b_p) a_q)`, every singular value within 10⁻³ of the top);
/// envelope designs (`env`): of γ*(ω) at the box's centre
/// ([`crate::robust::level_gradient`]), gains and ln d.
pub(super) fn gradient(
    microgrid: &Microgrid,
    structure: &Structure,
    theta: &[f64],
    c: &DMatrix<f64>,
    env: Option<&EnvelopeObjective>,
    e: &Eval,
) -> Option<Vec<f64>> {
    let mut gs = Vec::new();
    match env {
        None => {
            let sys = &e.nominal(microgrid, structure, theta).sys;
            for &w in &e.active {
                for fp in frequency_points(&sys.A, &sys.E, c, w, 1e-3) {
                    gs.push(structure.gradient(|p, q| (fp.b[p].conj() * fp.a[q]).re, None));
                }
            }
        }
        Some(env) => {
            let centre = error_system_with_loads(microgrid, &env.centre, &structure.gains(theta));
            let d = structure.scaling_of(theta);
            let response = Response::new(&centre.A, &centre.E, c);
            let per_peak = crate::par::map(&e.active, |&w| {
                let g = response.transfer(w)?;
                let lv = robust::level(&g, &env.radius, &d, true)?;
                let lg =
                    robust::level_gradient(&centre.A, &centre.E, c, w, &g, &env.radius, &d, &lv)?;
                Some(structure.gradient(|p, q| lg.d_a(p, q), Some(&lg.log_d)))
            });
            gs.extend(per_peak.into_iter().flatten());
        }
    }
    (!gs.is_empty()).then(|| min_norm_combination(&gs))
}

/// The all-states peak estimate of an evaluated point's nominal loop.
pub(super) fn all_states_estimate(microgrid: &Microgrid, nominal: &NominalLoop) -> f64 {
    let (sys, eig) = (&nominal.sys, &nominal.eig);
    if !is_hurwitz(nominal.max_re) {
        return f64::INFINITY;
    }
    let c = Output::All.matrix(microgrid);
    // the all-states peak sits at or near ω = 0: a short grid, no eigen-frequencies (σ is
    // even in ω and flat near its DC peak; the cap has a tolerance)
    let slow: Vec<_> = eig.iter().map(|z| Complex::new(z.re, 0.0)).collect();
    let response = Response::new(&sys.A, &sys.E, &c);
    peaks(&|w| response.sigma_max(w), &slow, 12, 1)
        .first()
        .map(|p| p.1)
        .unwrap_or(f64::INFINITY)
}

#[cfg(test)]
mod tests {
    use super::brent_max;

    /// Brent's method finds the maximum of smooth peaks to the tolerance on ω (the
    /// maximisers are known in closed form), never returns less than the start value, and
    /// reports a non-finite value as +∞.
    #[test]
    fn brent_finds_known_maxima() {
        // a resonance 1/((ω − ω₀)² + ζ²), peak at ω₀, offset from the start point
        for &(w0, zeta) in &[(3.7, 0.05), (120.0, 2.0), (0.8, 0.5)] {
            let f = move |w: f64| 1.0 / ((w - w0) * (w - w0) + zeta * zeta);
            let (a, b) = (0.5 * w0, 2.0 * w0);
            let x = 0.9 * w0;
            let (w, v) = brent_max(&f, a, b, x, f(x));
            assert!(v >= f(x));
            assert!((w - w0).abs() <= 1e-2 * w0, "{w} vs {w0}");
            assert!((v - f(w0)).abs() <= 1e-4 * f(w0), "{v} vs {}", f(w0));
        }
        // a quadratic: parabolic steps land on it at once
        let q = |w: f64| 2.0 - (w - 0.3) * (w - 0.3);
        let (w, _) = brent_max(&q, 0.0, 1.0, 0.6, q(0.6));
        assert!((w - 0.3).abs() < 1e-4);
        // the peak at the bracket's edge: the best point is at the edge, not past it
        let edge = |w: f64| w;
        let (w, v) = brent_max(&edge, 0.0, 1.0, 0.5, 0.5);
        assert!((0.5..=1.0).contains(&w) && v >= 0.5 && w > 0.95, "{w}");
        // a non-finite evaluation (loss of robust stability) is +∞
        let bad = |w: f64| if w == 0.5 { 1.0 } else { f64::NAN };
        assert_eq!(brent_max(&bad, 0.0, 1.0, 0.5, 1.0).1, f64::INFINITY);
    }
}
