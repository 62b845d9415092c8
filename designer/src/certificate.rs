//! After-the-fact verification of a closed loop, independent of any LMI solver.
//!
//! For the error system `x̃' = A x̃ + E w`, `z = C x̃` (paper Eqs. (27)–(33), assembled in
//! `dcmg_fmu::model::equations`) with transfer matrix `G(s) = C (sI − A)⁻¹ E`:
//!
//! 1. **Eigenvalues.** `max Re λ(A)` (dense real Schur form of nalgebra).
//! 2. **H∞ norm** `‖G‖∞ = sup_ω σ_max(G(jω))` by the Boyd–Balakrishnan–Kabamba iteration.
//!    For A Hurwitz and γ > 0, the Hamiltonian
//!    ```text
//!      H(γ) = [ A        E Eᵀ/γ² ]
//!             [ −CᵀC     −Aᵀ     ]
//!    ```
//!    has an eigenvalue jω on the imaginary axis iff γ is a singular value of G(jω).
//!    Starting from a lower bound γ_lb (σ_max at ω = 0 and at the imaginary parts of A's
//!    eigenvalues), each step takes γ = (1 + 2 tol) γ_lb; if H(γ) has no imaginary
//!    eigenvalue then ‖G‖∞ ∈ [γ_lb, γ] and we stop; otherwise its imaginary eigenvalues
//!    jω_1 < … < jω_k bound the intervals where σ_max(G(jω)) ≥ γ, and γ_lb becomes the
//!    largest σ_max at their midpoints. A crossing counts only if σ_max at that ω confirms
//!    it (≥ (1 − 10⁻⁶)γ), so rounding-level real parts of eigenvalues are not taken for
//!    crossings.
//! 3. **Bounded-real certificate** (strict bounded-real lemma): ‖G‖∞ < γ iff there is
//!    `P ≻ 0` with
//!    ```text
//!      R(P) ≜ AᵀP + PA + P E Eᵀ P/γ² + CᵀC ≺ 0.
//!    ```
//!    We take `γ = (1 + δ) ‖G‖∞` and the stabilising solution of the *perturbed* Riccati
//!    equation `AᵀP + PA + PEEᵀP/γ² + CᵀC + εI = 0` (the H∞ norm of `[C; √ε I]` is still
//!    below γ for small ε). Then `R(P) = −εI` in exact arithmetic; we **recompute** R(P)
//!    in floating point and prove `−R(P) ≻ 0` and `P ≻ 0` by Cholesky factorisations,
//!    reporting λmin of both. The Riccati solution is the stable invariant subspace
//!    `[I; P]` of the Hamiltonian, found by the matrix sign function (Newton iteration with
//!    determinant scaling): with `S = sign(H)`, `(S + I)[I; P] = 0`, solved by least squares.
//! 4. **Decay-rate floor**: `max Re λ(A) ≤ −σ` is proved by the Lyapunov certificate of
//!    `A + σI`: the same solver with `E = 0` gives `P` with `(A+σI)ᵀP + P(A+σI) = −I`,
//!    then Cholesky of P and of `−((A+σI)ᵀP + P(A+σI))`.
//!
//! All of this is O(n³) dense linear algebra (n = 3N + L states).

use crate::dense::ComplexLu;
use nalgebra::{Complex, DMatrix, DVector};

/// Why a verification could not be carried out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CertificateError {
    #[error("the closed loop is not Hurwitz (max Re λ = {0:.3e})")]
    Unstable(f64),
    #[error("non-finite entry in the system matrices")]
    NonFinite,
    #[error("the matrix sign iteration did not converge")]
    SignNoConvergence,
}

/// Diagonal balancing (Parlett–Reinsch): `D⁻¹ A D` with D a diagonal of powers of two that
/// equalise the off-diagonal row and column norms. A similarity transform, so the
/// eigenvalues are those of `A`, and exact in floating point (powers of two); it keeps the
/// QR iteration accurate when the entries span many orders of magnitude (e.g. nanohenry
/// inductances give entries of 1e19 next to 1e-2).
pub fn balance(a: &DMatrix<f64>) -> DMatrix<f64> {
    let mut a = a.clone();
    let n = a.nrows();
    for _sweep in 0..200 {
        let mut changed = false;
        for i in 0..n {
            let c: f64 = (0..n).filter(|&j| j != i).map(|j| a[(j, i)].abs()).sum();
            let r: f64 = (0..n).filter(|&j| j != i).map(|j| a[(i, j)].abs()).sum();
            if c == 0.0 || r == 0.0 || !(c.is_finite() && r.is_finite()) {
                continue;
            }
            let f = 2f64.powi((0.5 * (r / c).log2()).round() as i32);
            if c * f + r / f < 0.95 * (c + r) {
                changed = true;
                for j in 0..n {
                    a[(j, i)] *= f;
                    a[(i, j)] /= f;
                }
            }
        }
        if !changed {
            break;
        }
    }
    a
}

/// Eigenvalues, computed on the balanced matrix by faer ([`crate::dense::eigenvalues`]);
/// NaN entries if that fails (every caller then sees a NaN spectral abscissa).
pub fn eigenvalues(a: &DMatrix<f64>) -> nalgebra::DVector<nalgebra::Complex<f64>> {
    match crate::dense::eigenvalues(a) {
        Some(ev) => nalgebra::DVector::from_vec(ev),
        None => nalgebra::DVector::from_element(a.nrows(), Complex::new(f64::NAN, f64::NAN)),
    }
}

/// Largest real part of the eigenvalues (1/s).
/// NaN if the eigenvalues could not be computed.
pub fn max_real_eig(a: &DMatrix<f64>) -> f64 {
    spectral_abscissa(eigenvalues(a).as_slice())
}

/// `max Re λ` of a spectrum, NaN if any eigenvalue is NaN (`f64::max` would drop it).
pub fn spectral_abscissa(eig: &[Complex<f64>]) -> f64 {
    if eig.iter().any(|z| z.re.is_nan()) {
        return f64::NAN;
    }
    eig.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)
}

/// σ_max(G(jω)) with its left/right singular vectors, and the vectors needed for the
/// gradient: `a = (jωI − A)⁻¹ E v`, `b = (jωI − A)⁻ᴴ Cᵀ u`, so that
/// `dσ = Re(bᴴ dA a)` for a perturbation dA of A.
pub struct FrequencyPoint {
    pub omega: f64,
    pub sigma: f64,
    pub a: DVector<Complex<f64>>,
    pub b: DVector<Complex<f64>>,
}

fn to_complex(m: &DMatrix<f64>) -> DMatrix<Complex<f64>> {
    m.map(|x| Complex::new(x, 0.0))
}

/// Only σ_max(G(jω)). With fewer outputs than inputs the adjoint
/// `Gᴴ = Eᵀ (−jωI − Aᵀ)⁻¹ Cᵀ` is formed instead (fewer right-hand sides).
pub fn sigma_max(a: &DMatrix<f64>, e: &DMatrix<f64>, c: &DMatrix<f64>, omega: f64) -> f64 {
    let n = a.nrows();
    let adjoint = c.nrows() < e.ncols();
    let mut m = if adjoint {
        to_complex(&(-a.transpose()))
    } else {
        to_complex(&(-a))
    };
    let jw = Complex::new(0.0, if adjoint { -omega } else { omega });
    for i in 0..n {
        m[(i, i)] += jw;
    }
    let rhs = if adjoint {
        to_complex(&c.transpose())
    } else {
        to_complex(e)
    };
    let Some(x) = ComplexLu::new(m).and_then(|lu| lu.solve(&rhs)) else {
        return f64::INFINITY;
    };
    let g = if adjoint {
        to_complex(&e.transpose()) * x
    } else {
        to_complex(c) * x
    };
    crate::freq::sigma_max(&g)
}

/// σ_max(G(jω)) with the gradient vectors (see [`FrequencyPoint`]).
pub fn frequency_point(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    c: &DMatrix<f64>,
    omega: f64,
) -> Option<FrequencyPoint> {
    frequency_points(a, e, c, omega, 0.0).into_iter().next()
}

/// Every singular value of G(jω) within `rel` of σ_max, with its gradient vectors (the
/// largest first). Several are returned where the top singular value is (nearly) repeated,
/// so that a descent method sees every active branch of the non-smooth σ_max.
pub fn frequency_points(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    c: &DMatrix<f64>,
    omega: f64,
    rel: f64,
) -> Vec<FrequencyPoint> {
    let n = a.nrows();
    let mut m = to_complex(&(-a));
    for i in 0..n {
        m[(i, i)] += Complex::new(0.0, omega);
    }
    let ec = to_complex(e);
    let cc = to_complex(c);
    let Some(lu) = ComplexLu::new(m) else {
        return vec![];
    };
    let Some(x) = lu.solve(&ec) else {
        return vec![];
    };
    let g = crate::dense::mul_c(&cc, &x);
    let mut out = Vec::new();
    for (sigma, uk, vk) in crate::dense::top_singular_triplets(&g, rel) {
        let Some(b) = lu.solve_adjoint_vector(&(cc.adjoint() * uk)) else {
            continue;
        };
        out.push(FrequencyPoint {
            omega,
            sigma,
            a: &x * vk,
            b,
        });
    }
    out
}

/// The H∞ norm with the bracket the iteration proved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HinfNorm {
    /// Lower bound (a σ_max actually attained): the reported norm.
    pub lower: f64,
    /// Upper bound: H(upper) has no imaginary-axis eigenvalue.
    pub upper: f64,
    /// Frequency (rad/s) where the lower bound is attained.
    pub omega: f64,
    pub iterations: usize,
}

impl HinfNorm {
    pub fn value(&self) -> f64 {
        self.lower
    }
}

fn hamiltonian(a: &DMatrix<f64>, r: &DMatrix<f64>, q: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let mut h = DMatrix::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(a);
    h.view_mut((0, n), (n, n)).copy_from(r);
    h.view_mut((n, 0), (n, n)).copy_from(&(-q));
    h.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));
    h
}

/// Least damped oscillatory modes whose frequencies seed the H∞ iteration.
pub const RESONANCE_CANDIDATES: usize = 24;
/// Points of the log grid that seeds the H∞ iteration.
pub const GRID_CANDIDATES: usize = 32;

/// The imaginary parts of the [`RESONANCE_CANDIDATES`] least damped oscillatory
/// eigenvalues (damping ratio ζ = −Re λ / |λ|, smallest first).
pub fn resonance_frequencies(eig: &[Complex<f64>]) -> Vec<f64> {
    let mut osc: Vec<&Complex<f64>> = eig.iter().filter(|z| z.im > 0.0).collect();
    osc.sort_by(|x, y| (-x.re / x.norm()).total_cmp(&(-y.re / y.norm())));
    osc.iter()
        .take(RESONANCE_CANDIDATES)
        .map(|z| z.im)
        .collect()
}

/// `m` log-spaced frequencies from `lo` to `hi` (both included).
pub fn log_grid(lo: f64, hi: f64, m: usize) -> Vec<f64> {
    (0..m)
        .map(|k| (lo.ln() + (hi.ln() - lo.ln()) * k as f64 / (m - 1) as f64).exp())
        .collect()
}

/// A log grid of `m` frequencies from min|λ|/`widen` to `widen`·max|λ| over the finite,
/// nonzero eigenvalue moduli; empty if there are none.
pub fn modulus_grid(eig: &[Complex<f64>], widen: f64, m: usize) -> Vec<f64> {
    let mods = eig
        .iter()
        .map(|z| z.norm())
        .filter(|m| *m > 0.0 && m.is_finite());
    match (mods.clone().reduce(f64::min), mods.reduce(f64::max)) {
        (Some(lo), Some(hi)) => log_grid(lo * (1.0 / widen), hi * widen, m),
        _ => vec![],
    }
}

/// Frequencies (rad/s) where σ_max(G(jω)) is worth evaluating first, from A's eigenvalues:
/// 0, the imaginary parts of the [`RESONANCE_CANDIDATES`] least damped oscillatory
/// eigenvalues (resonance peaks sit near them), and a log grid of [`GRID_CANDIDATES`]
/// points spanning the eigenvalue moduli. This only seeds the lower bound of the
/// Hamiltonian iteration, which then finds the peak wherever it is; before, every
/// eigenvalue's imaginary part and modulus was tried, ≈ 2n frequencies, which dominated
/// the verification at 100 DGs.
pub fn candidates_from_eigenvalues(eig: &[Complex<f64>]) -> Vec<f64> {
    let mut w = vec![0.0];
    w.extend(resonance_frequencies(eig));
    w.extend(modulus_grid(eig, 1.0, GRID_CANDIDATES));
    w.sort_by(|x, y| x.total_cmp(y));
    w.dedup_by(|x, y| (*x - *y).abs() <= 1e-9 * y.abs().max(1.0));
    w
}

/// H∞ norm of `C (sI − A)⁻¹ E` by Boyd–Balakrishnan–Kabamba with relative tolerance `tol`.
/// σ_max(G(jω)) is evaluated on the reduced system of [`crate::freq`]; the Hamiltonian's
/// eigenvalues by faer ([`crate::dense`]).
pub fn hinf_norm(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    c: &DMatrix<f64>,
    tol: f64,
) -> Result<HinfNorm, CertificateError> {
    hinf_norm_with_eigenvalues(a, e, c, tol, eigenvalues(a).as_slice())
}

/// [`hinf_norm`] with A's eigenvalues already computed (`eig` must be those of `a`), so a
/// caller that evaluates several outputs of one loop computes them once.
pub fn hinf_norm_with_eigenvalues(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    c: &DMatrix<f64>,
    tol: f64,
    eig: &[Complex<f64>],
) -> Result<HinfNorm, CertificateError> {
    if a.iter()
        .chain(e.iter())
        .chain(c.iter())
        .any(|x| !x.is_finite())
    {
        return Err(CertificateError::NonFinite);
    }
    let re = spectral_abscissa(eig);
    if re.is_nan() || re >= 0.0 {
        return Err(CertificateError::Unstable(re));
    }
    let response = crate::freq::Response::new(a, e, c);
    let (mut lower, mut omega) = (0.0, 0.0);
    let candidates = candidates_from_eigenvalues(eig);
    let values = crate::par::map(&candidates, |&w| response.sigma_max(w));
    for (&w, &s) in candidates.iter().zip(&values) {
        if s > lower {
            lower = s;
            omega = w;
        }
    }
    if lower == 0.0 {
        return Ok(HinfNorm {
            lower: 0.0,
            upper: 0.0,
            omega: 0.0,
            iterations: 0,
        });
    }
    let eet = e * e.transpose();
    let ctc = c.transpose() * c;
    for it in 1..=60 {
        let gamma = (1.0 + 2.0 * tol) * lower;
        let h = hamiltonian(a, &(&eet / (gamma * gamma)), &ctc);
        let hscale = h.amax();
        let mut ws: Vec<f64> = eigenvalues(&h)
            .iter()
            .filter(|z| z.im >= 0.0 && z.re.abs() <= 1e-10 * hscale.max(z.norm()))
            .map(|z| z.im)
            .collect();
        // an imaginary eigenvalue jω means σ_i(G(jω)) = γ exactly: confirm it, so that
        // rounding-level real parts are not mistaken for crossings
        let confirmed = ws
            .iter()
            .any(|&w| response.sigma_max(w) >= (1.0 - 1e-6) * gamma);
        if ws.is_empty() || !confirmed {
            return Ok(HinfNorm {
                lower,
                upper: gamma,
                omega,
                iterations: it,
            });
        }
        ws.push(0.0);
        ws.sort_by(|x, y| x.total_cmp(y));
        let mut best = (lower, omega);
        for pair in ws.windows(2) {
            let m = 0.5 * (pair[0] + pair[1]);
            let s = response.sigma_max(m);
            if s > best.0 {
                best = (s, m);
            }
        }
        for &w in &ws {
            let s = response.sigma_max(w);
            if s > best.0 {
                best = (s, w);
            }
        }
        if best.0 < gamma {
            // a confirmed crossing at γ: the norm is at least γ
            best.0 = gamma;
        }
        lower = best.0;
        omega = best.1;
    }
    Ok(HinfNorm {
        lower,
        upper: f64::INFINITY,
        omega,
        iterations: 60,
    })
}

/// Matrix sign function by the scaled Newton iteration.
fn matrix_sign(h: &DMatrix<f64>) -> Result<DMatrix<f64>, CertificateError> {
    // The result only seeds a candidate P that is then checked by Cholesky, so an
    // iterate that stagnates at a small step is accepted too.
    let n = h.nrows();
    let mut z = h.clone();
    let mut best_diff = f64::INFINITY;
    for it in 0..100 {
        let (inv, logdet) =
            crate::dense::inverse_and_log_det(&z).ok_or(CertificateError::SignNoConvergence)?;
        // determinant scaling c = |det Z|^(−1/n), only in the first iterations
        let c = if it < 10 {
            (-logdet / n as f64).exp()
        } else {
            1.0
        };
        let next = (&z * c + inv / c) * 0.5;
        let diff = (&next - &z).amax();
        let size = next.amax();
        z = next;
        if !size.is_finite() {
            return Err(CertificateError::SignNoConvergence);
        }
        let rel = diff / size;
        if rel <= 1e-13 && it > 2 {
            return Ok(z);
        }
        if it > 12 && rel >= 0.5 * best_diff && rel <= 1e-7 {
            return Ok(z);
        }
        best_diff = best_diff.min(rel);
    }
    if best_diff <= 1e-7 {
        return Ok(z);
    }
    Err(CertificateError::SignNoConvergence)
}

/// Stabilising solution of `AᵀP + PA + P R P + Q = 0` (R, Q symmetric) by the matrix sign
/// function of the Hamiltonian `[A R; −Q −Aᵀ]`.
pub fn riccati(
    a: &DMatrix<f64>,
    r: &DMatrix<f64>,
    q: &DMatrix<f64>,
) -> Result<DMatrix<f64>, CertificateError> {
    let n = a.nrows();
    let s = matrix_sign(&hamiltonian(a, r, q))?;
    // (S + I)[I; P] = 0  ⇔  [S12; S22 + I] P = −[S11 + I; S21]
    let mut lhs = DMatrix::zeros(2 * n, n);
    let mut rhs = DMatrix::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n))
        .copy_from(&s.view((0, n), (n, n)));
    lhs.view_mut((n, 0), (n, n))
        .copy_from(&(s.view((n, n), (n, n)) + DMatrix::identity(n, n)));
    rhs.view_mut((0, 0), (n, n))
        .copy_from(&(-(s.view((0, 0), (n, n)) + DMatrix::identity(n, n))));
    rhs.view_mut((n, 0), (n, n))
        .copy_from(&(-s.view((n, 0), (n, n))));
    let p = crate::dense::least_squares(&lhs, &rhs).ok_or(CertificateError::SignNoConvergence)?;
    let p = (&p + p.transpose()) * 0.5;
    if p.iter().any(|x| !x.is_finite()) {
        return Err(CertificateError::SignNoConvergence);
    }
    Ok(p)
}

/// λmin of a symmetric matrix.
pub fn min_eig(m: &DMatrix<f64>) -> f64 {
    let sym = (m + m.transpose()) * 0.5;
    crate::dense::symmetric_eigenvalues(&sym)
        .and_then(|ev| ev.into_iter().reduce(f64::min))
        .unwrap_or(f64::NAN)
}

/// Cholesky-proved positive definiteness.
pub fn is_positive_definite(m: &DMatrix<f64>) -> bool {
    let sym = (m + m.transpose()) * 0.5;
    crate::dense::cholesky_succeeds(&sym)
}

/// A bounded-real (L2-gain) certificate.
#[derive(Debug, Clone, PartialEq)]
pub struct GainCertificate {
    /// The certified bound γ.
    pub gamma: f64,
    /// ‖G‖∞ as computed by [`hinf_norm`] (lower bound).
    pub hinf: f64,
    /// λmin(P) (must be > 0).
    pub p_min_eig: f64,
    /// λmin(−R(P)) with R(P) recomputed at γ (must be > 0).
    pub lmi_min_eig: f64,
    /// λmin(−R(P)) / ‖P‖ (a scale-free margin).
    pub relative_margin: f64,
    /// Relative excess δ of γ over ‖G‖∞.
    pub delta: f64,
    /// Both Cholesky factorisations succeeded.
    pub holds: bool,
}

/// Certify `‖G‖∞ < γ = (1+δ)·hinf` by a Riccati-based bounded-real certificate, trying
/// the δ and ε of `schedule` in order until the Cholesky checks pass.
pub fn certify_gain(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    c: &DMatrix<f64>,
    hinf: f64,
) -> GainCertificate {
    let n = a.nrows();
    let eet = e * e.transpose();
    let ctc = c.transpose() * c;
    let qscale = ctc.amax().max(1e-12);
    let mut last = None;
    for &delta in &[1e-4, 1e-3, 1e-2, 5e-2] {
        let gamma = (1.0 + delta) * hinf.max(1e-300);
        for &eps_rel in &[1e-4, 1e-6, 1e-8, 1e-10] {
            let eps = eps_rel * qscale;
            let r = &eet / (gamma * gamma);
            let q = &ctc + DMatrix::identity(n, n) * eps;
            let Ok(p) = riccati(a, &r, &q) else {
                continue;
            };
            let ric = a.transpose() * &p + &p * a + &p * &r * &p + &ctc;
            let neg = -ric;
            let neg_min = min_eig(&neg);
            let cert = GainCertificate {
                gamma,
                hinf,
                p_min_eig: min_eig(&p),
                lmi_min_eig: neg_min,
                relative_margin: neg_min / p.amax().max(1e-300),
                delta,
                holds: is_positive_definite(&p) && is_positive_definite(&neg),
            };
            if cert.holds {
                return cert;
            }
            last = Some(cert);
        }
    }
    last.unwrap_or(GainCertificate {
        gamma: (1.0 + 5e-2) * hinf,
        hinf,
        p_min_eig: f64::NAN,
        lmi_min_eig: f64::NAN,
        relative_margin: f64::NAN,
        delta: 5e-2,
        holds: false,
    })
}

/// A decay-rate certificate: `max Re λ(A) ≤ −σ`.
#[derive(Debug, Clone, PartialEq)]
pub struct DecayCertificate {
    pub sigma: f64,
    pub p_min_eig: f64,
    pub lmi_min_eig: f64,
    pub holds: bool,
}

/// Prove `A + σI` Hurwitz with a Lyapunov matrix (Cholesky-checked).
pub fn certify_decay(a: &DMatrix<f64>, sigma: f64) -> DecayCertificate {
    let n = a.nrows();
    let shifted = a + DMatrix::identity(n, n) * sigma;
    let fail = DecayCertificate {
        sigma,
        p_min_eig: f64::NAN,
        lmi_min_eig: f64::NAN,
        holds: false,
    };
    if max_real_eig(&shifted) >= 0.0 {
        return fail;
    }
    let Ok(p) = riccati(&shifted, &DMatrix::zeros(n, n), &DMatrix::identity(n, n)) else {
        return fail;
    };
    let neg = -(shifted.transpose() * &p + &p * &shifted);
    DecayCertificate {
        sigma,
        p_min_eig: min_eig(&p),
        lmi_min_eig: min_eig(&neg),
        holds: is_positive_definite(&p) && is_positive_definite(&neg),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// G(s) = 1/(s² + 2ζs + 1): ‖G‖∞ = 1/(2ζ√(1−ζ²)) for ζ < 1/√2.
    fn second_order(zeta: f64) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, -2.0 * zeta]);
        let e = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        (a, e, c)
    }

    #[test]
    fn hinf_of_a_resonance_matches_the_formula() {
        for zeta in [0.05, 0.2, 0.5, 0.65] {
            let (a, e, c) = second_order(zeta);
            let h = hinf_norm(&a, &e, &c, 1e-9).unwrap();
            let exact = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
            assert!((h.lower - exact).abs() <= 1e-7 * exact, "{zeta}: {h:?}");
            assert!(h.upper >= exact);
        }
    }

    #[test]
    fn hinf_with_peak_at_dc() {
        // ζ = 0.9: peak at ω = 0, G(0) = 1
        let (a, e, c) = second_order(0.9);
        let h = hinf_norm(&a, &e, &c, 1e-9).unwrap();
        assert!((h.lower - 1.0).abs() < 1e-8);
    }

    #[test]
    fn certificate_holds_just_above_and_fails_below() {
        let (a, e, c) = second_order(0.1);
        let h = hinf_norm(&a, &e, &c, 1e-9).unwrap();
        let cert = certify_gain(&a, &e, &c, h.lower);
        assert!(cert.holds, "{cert:?}");
        assert!(cert.gamma <= h.lower * 1.001);
        // below the norm no P can exist: the Riccati route must not claim it
        let below = certify_gain(&a, &e, &c, 0.9 * h.lower / 1.05);
        assert!(!below.holds, "{below:?}");
    }

    #[test]
    fn riccati_residual_is_small() {
        let (a, e, c) = second_order(0.3);
        let r = &e * e.transpose() / 4.0;
        let q = c.transpose() * &c;
        let p = riccati(&a, &r, &q).unwrap();
        let res = a.transpose() * &p + &p * &a + &p * &r * &p + &q;
        assert!(res.amax() < 1e-10, "{res}");
        // stabilising: A + R P Hurwitz
        assert!(max_real_eig(&(&a + &r * &p)) < 0.0);
    }

    #[test]
    fn decay_certificate_brackets_the_spectral_abscissa() {
        let (a, _, _) = second_order(0.3); // Re λ = −0.3
        assert!(certify_decay(&a, 0.29).holds);
        assert!(certify_decay(&a, 0.2999).holds);
        assert!(!certify_decay(&a, 0.31).holds);
    }

    #[test]
    fn gradient_matches_finite_difference() {
        let (a, e, c) = second_order(0.2);
        let w = 0.7;
        let fp = frequency_point(&a, &e, &c, w).unwrap();
        let (i, j) = (1, 0);
        let g = (fp.b[i].conj() * fp.a[j]).re;
        let h = 1e-6;
        let mut ap = a.clone();
        ap[(i, j)] += h;
        let fd = (sigma_max(&ap, &e, &c, w) - fp.sigma) / h;
        assert!((g - fd).abs() < 1e-4 * fd.abs().max(1.0), "{g} vs {fd}");
    }
}
