//! Certificates of a closed loop, independent of any LMI solver: the H∞ norm with a proved
//! bracket, the bounded-real (L2-gain) certificate and the decay-rate certificate.
//!
//! Uses: `linalg`, `freq`, `par`. Used by: `verify`, `synthesis::shared` (the certificate
//! block's types).
//!
//! For the error system `x̃' = A x̃ + E w`, `z = C x̃` (paper Eqs. (27)–(33), assembled in
//! `dcmg_fmu::model::equations`) with transfer matrix `G(s) = C (sI − A)⁻¹ E`:
//!
//! 1. **Eigenvalues.** `max Re λ(A)` ([`crate::linalg::eigenvalues`]: real Schur form of
//!    the balanced matrix); every certificate requires A Hurwitz.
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
//!    reporting λmin of both. The Riccati solution is [`crate::linalg::riccati`] (the
//!    stable invariant subspace `[I; P]` of the Hamiltonian, by the matrix sign function).
//!    Both checks run on the state scaled by A's balancing diagonal (powers of two, an exact
//!    similarity; [`bounded_real`]), where rounding in R(P) stays far below the margin.
//! 4. **Decay-rate floor**: `max Re λ(A) ≤ −σ` is proved by the Lyapunov certificate of
//!    `A + σI`: the Lyapunov solver ([`crate::linalg::lyapunov`], the sign iteration of the
//!    Riccati solver with R = 0 on blocks of order n) gives `P` with
//!    `(A+σI)ᵀP + P(A+σI) = −I`, then Cholesky of P and of `−((A+σI)ᵀP + P(A+σI))`.
//!
//! All of this is O(n³) dense linear algebra (n = 3N + L states).

use crate::freq::{self, Response};
use crate::linalg::{
    self, balancing, eigenvalues, hamiltonian, has_imaginary_axis_eigenvalue, is_positive_definite,
    min_eig, spectral_abscissa, try_riccati, ComplexLu, SignFailure,
};
use nalgebra::{Complex, DMatrix};

/// Why a verification could not be carried out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CertificateError {
    #[error("the closed loop is not Hurwitz (max Re λ = {0:.3e})")]
    Unstable(f64),
    #[error("non-finite entry in the system matrices")]
    NonFinite,
}

/// A bracket `[lower, upper]` of `sup_ω f(ω)` proved by [`level_set_iteration`]: the H∞
/// norm ([`hinf_norm`]) or the robust bound `γ_env(D)` ([`crate::robust::robust_bound`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelBracket {
    /// Lower bound (a value f(ω) actually attained): the reported value.
    pub lower: f64,
    /// Upper bound: the level-`upper` Hamiltonian has no confirmed imaginary-axis
    /// eigenvalue (+∞ if the iteration did not converge).
    pub upper: f64,
    /// Frequency (rad/s) where the lower bound is attained.
    pub omega: f64,
    pub iterations: usize,
}

impl LevelBracket {
    pub fn value(&self) -> f64 {
        self.lower
    }
}

/// The H∞ norm with the bracket the iteration proved.
pub type HinfNorm = LevelBracket;

/// Iterations of [`level_set_iteration`] before it gives up (upper = +∞).
pub const LEVEL_SET_ITERATIONS: usize = 60;

/// The Boyd–Balakrishnan–Kabamba level-set iteration for `sup_ω f(ω)` of a continuous
/// frequency function f ≥ 0 that vanishes as ω → ∞ (σ_max(G(jω)) of [`hinf_norm`], the
/// robust level γ*(ω) of [`crate::robust::robust_bound`]).
///
/// `value(ω)` is f(ω) (an `Err` aborts the iteration and is returned); `crossings(γ)` are
/// the frequencies ω ≥ 0 where a level-γ Hamiltonian has an imaginary eigenvalue jω, i.e.
/// where f(ω) = γ ([`imaginary_frequencies`]). From the largest f at `candidates`, each
/// step takes γ = (1 + 2 tol) γ_lb; without a crossing, or without one that f confirms
/// (f(ω) ≥ (1 − 10⁻⁶) γ, so that rounding-level real parts are not taken for crossings),
/// `sup f ∈ [γ_lb, γ]` and it stops; otherwise the crossings jω_1 < … < jω_k bound the
/// intervals where f ≥ γ, and γ_lb becomes the largest f at their midpoints and at the
/// crossings themselves (at least γ: a confirmed crossing at γ proves sup f ≥ γ). Values at
/// a set of frequencies are computed in parallel ([`crate::par::map`]).
pub fn level_set_iteration<E: Send>(
    candidates: &[f64],
    value: impl Fn(f64) -> Result<f64, E> + Sync,
    crossings: impl Fn(f64) -> Vec<f64>,
    tol: f64,
) -> Result<LevelBracket, E> {
    let values_at = |ws: &[f64]| -> Result<Vec<f64>, E> {
        crate::par::map(ws, |&w| value(w)).into_iter().collect()
    };
    let (mut lower, mut omega) = (0.0, 0.0);
    for (&w, s) in candidates.iter().zip(values_at(candidates)?) {
        if s > lower {
            (lower, omega) = (s, w);
        }
    }
    if lower == 0.0 {
        return Ok(LevelBracket {
            lower: 0.0,
            upper: 0.0,
            omega: 0.0,
            iterations: 0,
        });
    }
    let at_zero = value(0.0)?;
    for it in 1..=LEVEL_SET_ITERATIONS {
        let gamma = (1.0 + 2.0 * tol) * lower;
        let mut ws = crossings(gamma);
        ws.sort_by(|x, y| x.total_cmp(y));
        let at_crossings = values_at(&ws)?;
        if !at_crossings.iter().any(|&s| s >= (1.0 - 1e-6) * gamma) {
            return Ok(LevelBracket {
                lower,
                upper: gamma,
                omega,
                iterations: it,
            });
        }
        // the intervals between 0 and the crossings: their midpoints, then the crossings
        let bounds: Vec<f64> = std::iter::once(0.0).chain(ws.iter().copied()).collect();
        let mids: Vec<f64> = bounds.windows(2).map(|p| 0.5 * (p[0] + p[1])).collect();
        let at_mids = values_at(&mids)?;
        let mut best = (lower, omega);
        let at_bounds = std::iter::once(&at_zero).chain(&at_crossings);
        for (&w, &s) in mids
            .iter()
            .zip(&at_mids)
            .chain(bounds.iter().zip(at_bounds))
        {
            if s > best.0 {
                best = (s, w);
            }
        }
        (lower, omega) = (best.0.max(gamma), best.1);
    }
    Ok(LevelBracket {
        lower,
        upper: f64::INFINITY,
        omega,
        iterations: LEVEL_SET_ITERATIONS,
    })
}

/// The frequencies ω ≥ 0 of the (numerically) imaginary eigenvalues jω of a Hamiltonian
/// matrix: `|Re z| ≤ 10⁻¹⁰ max(‖H‖_max, |z|)`.
pub fn imaginary_frequencies(h: &DMatrix<f64>) -> Vec<f64> {
    let hscale = h.amax();
    eigenvalues(h)
        .iter()
        .filter(|z| z.im >= 0.0 && linalg::on_imaginary_axis(**z, hscale))
        .map(|z| z.im)
        .collect()
}

/// Points of the log grid that seeds the H∞ iteration.
pub const GRID_CANDIDATES: usize = 32;

/// Frequencies (rad/s) where σ_max(G(jω)) is worth evaluating first, from A's eigenvalues:
/// 0, the imaginary parts of the [`freq::RESONANCE_CANDIDATES`] least damped oscillatory
/// eigenvalues (resonance peaks sit near them), and a log grid of [`GRID_CANDIDATES`]
/// points spanning the eigenvalue moduli. This only seeds the lower bound of the
/// Hamiltonian iteration, which then finds the peak wherever it is.
pub fn candidates_from_eigenvalues(eig: &[Complex<f64>]) -> Vec<f64> {
    let mut w = vec![0.0];
    w.extend(freq::resonance_frequencies(eig));
    w.extend(freq::modulus_grid(eig, 1.0, GRID_CANDIDATES));
    w.sort_by(|x, y| x.total_cmp(y));
    w.dedup_by(|x, y| (*x - *y).abs() <= 1e-9 * y.abs().max(1.0));
    w
}

/// H∞ norm of `C (sI − A)⁻¹ E` by Boyd–Balakrishnan–Kabamba with relative tolerance `tol`.
/// σ_max(G(jω)) is evaluated on the reduced system ([`freq::Response`]); the Hamiltonian's
/// eigenvalues by [`crate::linalg::eigenvalues`].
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
    let response = Response::new(a, e, c);
    let eet = e * e.transpose();
    let ctc = c.transpose() * c;
    let crossings =
        |gamma: f64| imaginary_frequencies(&hamiltonian(a, &(&eet / (gamma * gamma)), &ctc));
    level_set_iteration(
        &candidates_from_eigenvalues(eig),
        |w| Ok(response.sigma_max(w)),
        crossings,
        tol,
    )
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

/// The relative excesses δ of a certified bound over the computed norm, tried in order.
pub const DELTAS: [f64; 4] = [1e-4, 1e-3, 1e-2, 5e-2];

/// The checks of one strict Riccati inequality `R(P) = AᵀP + PA + P R P + Q ≺ 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundedReal {
    /// λmin(P) (must be > 0).
    pub p_min_eig: f64,
    /// λmin(−R(P)) with R(P) recomputed in floating point (must be > 0).
    pub lmi_min_eig: f64,
    /// λmin(−R(P)) / ‖P‖ (a scale-free margin).
    pub relative_margin: f64,
    /// Both Cholesky factorisations succeeded.
    pub holds: bool,
}

/// The relative perturbations ε/‖Q̂‖ of [`bounded_real`], tried from the largest (the
/// widest margin against rounding in R(P)).
const EPSILONS: [f64; 4] = [1e-4, 1e-6, 1e-8, 1e-10];

/// `Y = A⁻¹ R A⁻ᵀ` (the input Gram of `(sI − A)⁻¹ R^{1/2}` at ω = 0); `None` if A is
/// singular.
fn dc_input_gram(a: &DMatrix<f64>, r: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let y = linalg::inverse_congruence(a, r)?;
    Some((&y + y.transpose()) * 0.5)
}

/// `λmax(Y Q) = λmax(Lᵀ Y L)` (Q = L Lᵀ ≻ 0): the squared norm at ω = 0 of
/// `Q^{1/2} (sI − A)⁻¹ R^{1/2}`; `None` if it cannot be computed.
fn dc_level(y: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<f64> {
    let l = linalg::cholesky_factor(q)?;
    let m = l.transpose() * y * &l;
    let sym = (&m + m.transpose()) * 0.5;
    linalg::symmetric_eigenvalues(&sym)?
        .into_iter()
        .reduce(f64::max)
}

/// Power steps of [`level_lower_bound`].
const LEVEL_POWER_STEPS: usize = 20;

/// A lower bound on the level `λmax(Y S)` at one frequency, `Y = X R Xᴴ` with
/// `X = (jωI − A)⁻¹` (`lu` factorises jωI − A) and S ≻ 0: `Y S` is similar to the Hermitian
/// `S^{1/2} Y S^{1/2}`, so for every x ≠ 0 the Rayleigh quotient `(Sx)ᴴ Y (Sx) / xᴴ S x` is at
/// most λmax; x is taken after [`LEVEL_POWER_STEPS`] power steps `x ← Y S x` from a fixed
/// start. `None` if a solve fails. A bound only: an ε it does not rule out is still tried.
fn level_lower_bound(lu: &ComplexLu, r: &DMatrix<f64>, s: &DMatrix<f64>) -> Option<f64> {
    let n = r.nrows();
    let (rc, sc) = (freq::to_complex(r), freq::to_complex(s));
    // Y v = X (R (Xᴴ v))
    let apply_y = |v: &DMatrix<Complex<f64>>| -> Option<DMatrix<Complex<f64>>> {
        lu.solve(&(&rc * lu.solve_adjoint(v)?))
    };
    let mut x = DMatrix::from_fn(n, 1, |i, _| {
        Complex::new(1.0 + (i % 7) as f64 * 0.1, (i % 5) as f64 * 0.1)
    });
    let mut bound = 0.0_f64;
    for _ in 0..LEVEL_POWER_STEPS {
        let sx = &sc * &x;
        let y = apply_y(&sx)?;
        let num = sx.dotc(&y).re;
        let den = x.dotc(&sx).re;
        if !(num.is_finite() && den > 0.0) {
            return None;
        }
        bound = bound.max(num / den);
        let size = y.norm();
        if !(size.is_finite() && size > 0.0) {
            break;
        }
        x = y / Complex::new(size, 0.0);
    }
    Some(bound)
}

/// Prove `AᵀP + PA + P R P + Q ≺ 0` for some `P ≻ 0`.
///
/// The state is first scaled by the diagonal D of A's balancing (powers of two, so the
/// scaled data `Â = D⁻¹AD`, `R̂ = D⁻¹RD⁻¹`, `Q̂ = DQD` are exact): with `P = D⁻¹P̂D⁻¹`,
/// `R(P) = D⁻¹ R̂(P̂) D⁻¹`, so the inequality holds for (A, R, Q) iff it holds for the scaled
/// data, whose entries no longer span many decades (integral gains over nanohenries make
/// A's entries reach 10⁶ next to 1, and forming R(P) in floating point would then cost more
/// than the margin). P̂ is the stabilising solution of `ÂᵀP̂ + P̂Â + P̂R̂P̂ + Q̂ + εI = 0`,
/// ε/‖Q̂‖ ∈ {10⁻⁴, 10⁻⁶, 10⁻⁸, 10⁻¹⁰} tried in order; R̂(P̂) is recomputed and P̂, −R̂(P̂) are
/// Cholesky-checked (λmin are those of the scaled matrices). The first passing ε gives the
/// result; else the last one computed (`None` if the Riccati solver failed for every ε).
///
/// An ε is tried only if it can fit: the perturbed equation has a stabilising solution
/// only if `‖(Q̂ + εI)^{1/2} (sI − Â)⁻¹ R̂^{1/2}‖∞ < 1` (for R̂ = B̃B̃ᵀ, Q̂ = C̃ᵀC̃ the
/// bounded-real lemma at level 1), so in particular at ω = 0:
/// `λmax(Â⁻¹ R̂ Â⁻ᵀ (Q̂ + εI)) < 1`. ε that fail this are skipped (the smallest ε is always
/// tried): on a 100-DG grid the voltage certificate's ε = 10⁻⁴‖Q̂‖ fails it by orders of
/// magnitude, and its Riccati solve (a matrix-sign iteration that cannot converge with
/// eigenvalues on the imaginary axis) took six times as long as the one that holds. The
/// test only saves time: whatever is tried is still proved by Cholesky or refused.
///
/// For the same reason the ε left are not tried once one has failed on an imaginary-axis
/// eigenvalue of its Hamiltonian ([`SignFailure::ImaginaryAxis`]) and the smallest ε's
/// Hamiltonian has one too: with Â Hurwitz, the Hamiltonian of `(Â, R̂, Q̂ + εI)` has no
/// imaginary eigenvalue iff the level above is below 1 at every frequency, and the level
/// grows with ε, so no ε left can fit (with Â not Hurwitz no P can pass the checks anyway).
/// On a 20-DG sharing design the delay cover's cells too wide to prove failed every ε in
/// turn, each sign iteration wandering 41 steps.
pub fn bounded_real(a: &DMatrix<f64>, r: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<BoundedReal> {
    bounded_real_probed(a, r, q, &[])
}

/// [`bounded_real`], whose ε must also fit at the frequencies `probes` (rad/s, > 0): an ε is
/// skipped when a lower bound on the level there ([`level_lower_bound`]) already reaches 1.
/// A gain certificate probes the peak of its transfer function, where the margin is
/// smallest: on a 100-DG grid the voltage certificate's ε = 10⁻⁴‖Q̂‖ passes the ω = 0 test,
/// fails at the peak (1230 rad/s), and its failed Riccati solve was the longest part of the
/// verification.
pub fn bounded_real_probed(
    a: &DMatrix<f64>,
    r: &DMatrix<f64>,
    q: &DMatrix<f64>,
    probes: &[f64],
) -> Option<BoundedReal> {
    let d = balancing(a);
    let n = a.nrows();
    let a = DMatrix::from_fn(n, n, |i, j| a[(i, j)] * d[j] / d[i]);
    let r = DMatrix::from_fn(n, n, |i, j| r[(i, j)] / (d[i] * d[j]));
    let q = DMatrix::from_fn(n, n, |i, j| q[(i, j)] * (d[i] * d[j]));
    let (a, r, q) = (&a, &r, &q);
    let qscale = q.amax().max(1e-12);
    // skip the ε for which the perturbed equation already fails at ω = 0 (see above)
    let y = dc_input_gram(a, r);
    let mut last = None;
    // the resolvents at the probes (a similarity leaves the frequencies as they are)
    let resolvents: Vec<ComplexLu> = probes
        .iter()
        .filter(|&&w| w > 0.0)
        .filter_map(|&w| ComplexLu::new(freq::jw_minus(a, w)))
        .collect();
    let shifted = |eps_rel: f64| q + DMatrix::identity(n, n) * (eps_rel * qscale);
    let at_dc = |eps_rel: f64| {
        y.as_ref()
            .is_none_or(|y| dc_level(y, &shifted(eps_rel)).is_none_or(|l| l < 1.0))
    };
    let at_probes = |eps_rel: f64| {
        let shifted = shifted(eps_rel);
        resolvents
            .iter()
            .all(|lu| level_lower_bound(lu, r, &shifted).is_none_or(|l| l < 1.0))
    };
    // the level at ω = 0 grows with ε: once an ε fits there, every smaller one does
    // (EPSILONS descend), and its eigenvalue problem need not be solved again
    let mut fits_at_dc = false;
    let mut tried: Vec<f64> = EPSILONS
        .iter()
        .copied()
        .filter(|&e| {
            fits_at_dc = fits_at_dc || at_dc(e);
            fits_at_dc && at_probes(e)
        })
        .collect();
    if tried.is_empty() {
        tried.push(EPSILONS[EPSILONS.len() - 1]);
    }
    let smallest = tried[tried.len() - 1];
    let mut smallest_checked = false;
    for eps_rel in tried {
        let eps = eps_rel * qscale;
        let perturbed = q + DMatrix::identity(n, n) * eps;
        let p = match try_riccati(a, r, &perturbed) {
            Ok(p) => p,
            Err(SignFailure::ImaginaryAxis) if !smallest_checked && eps_rel != smallest => {
                // the level grows with ε: if the smallest ε's Hamiltonian has an
                // imaginary-axis eigenvalue too, no ε left can fit (see above)
                smallest_checked = true;
                let q_min = q + DMatrix::identity(n, n) * (smallest * qscale);
                if has_imaginary_axis_eigenvalue(&hamiltonian(a, r, &q_min)) {
                    break;
                }
                continue;
            }
            Err(_) => continue,
        };
        let ric = a.transpose() * &p + &p * a + &p * r * &p + q;
        let neg = -ric;
        let neg_min = min_eig(&neg);
        let check = BoundedReal {
            p_min_eig: min_eig(&p),
            lmi_min_eig: neg_min,
            relative_margin: neg_min / p.amax().max(1e-300),
            holds: is_positive_definite(&p) && is_positive_definite(&neg),
        };
        if check.holds {
            return Some(check);
        }
        last = Some(check);
    }
    last
}

/// Certify `‖G‖∞ < γ = (1+δ)·hinf` by a Riccati-based bounded-real certificate
/// ([`bounded_real`] with `R = EEᵀ/γ²`, `Q = CᵀC`), trying the δ of [`DELTAS`] in order
/// until the Cholesky checks pass.
pub fn certify_gain(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    c: &DMatrix<f64>,
    hinf: f64,
) -> GainCertificate {
    certify_gain_at_peak(a, e, c, hinf, 0.0)
}

/// [`certify_gain`] for a transfer function whose norm is reached at `peak` (rad/s; the
/// level-set iteration's ω): the ε of each δ must also fit there
/// ([`bounded_real_probed`]).
pub fn certify_gain_at_peak(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    c: &DMatrix<f64>,
    hinf: f64,
    peak: f64,
) -> GainCertificate {
    let eet = e * e.transpose();
    let ctc = c.transpose() * c;
    let mut last = None;
    for &delta in &DELTAS {
        let gamma = (1.0 + delta) * hinf.max(1e-300);
        let r = &eet / (gamma * gamma);
        let Some(check) = bounded_real_probed(a, &r, &ctc, &[peak]) else {
            continue;
        };
        let cert = GainCertificate {
            gamma,
            hinf,
            p_min_eig: check.p_min_eig,
            lmi_min_eig: check.lmi_min_eig,
            relative_margin: check.relative_margin,
            delta,
            holds: check.holds,
        };
        if cert.holds {
            return cert;
        }
        last = Some(cert);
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

/// Prove `A + σI` Hurwitz with a Lyapunov matrix (Cholesky-checked), on the balanced
/// `D⁻¹(A + σI)D` (an exact similarity; see [`bounded_real`]); P from
/// [`crate::linalg::lyapunov`].
pub fn certify_decay(a: &DMatrix<f64>, sigma: f64) -> DecayCertificate {
    let n = a.nrows();
    let shifted = linalg::balance(&(a + DMatrix::identity(n, n) * sigma));
    let fail = DecayCertificate {
        sigma,
        p_min_eig: f64::NAN,
        lmi_min_eig: f64::NAN,
        holds: false,
    };
    // the Lyapunov solver refuses a shifted matrix that is not Hurwitz
    let Some(p) = linalg::lyapunov(&shifted, &DMatrix::identity(n, n)) else {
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

    /// `bounded_real` stops testing ε at ω = 0 once one fits, which is right only if
    /// they are tried from the largest down.
    #[test]
    fn the_perturbations_descend() {
        assert!(EPSILONS.windows(2).all(|w| w[0] > w[1]));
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

    /// Two resonances at ω = 1 rad/s: a damped one (ζ = 0.1) that the output sees and a
    /// lightly damped one (ζ = 0.002) that it does not, both driven by the input. At the
    /// peak the states are far larger than the output, so a perturbation εI of Q that fits at
    /// ω = 0 can fail there.
    fn hidden_resonance() -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let mut a = DMatrix::zeros(4, 4);
        for (k, zeta) in [(0, 0.1), (2, 0.002)] {
            a[(k, k + 1)] = 1.0;
            a[(k + 1, k)] = -1.0;
            a[(k + 1, k + 1)] = -2.0 * zeta;
        }
        let e = DMatrix::from_row_slice(4, 1, &[0.0, 1.0, 0.0, 1.0]);
        let c = DMatrix::from_row_slice(1, 4, &[1.0, 0.0, 0.0, 0.0]);
        (a, e, c)
    }

    /// The probe's bound is a lower bound on the level at its frequency, and its power steps
    /// bring it to the level: λmax(Y S) = σ_max([C; √ε I] X E)² / γ² for R = EEᵀ/γ²,
    /// S = CᵀC + εI (‖S^{1/2} v‖² = ‖Cv‖² + ε‖v‖²), computed here by an SVD.
    #[test]
    fn the_probe_bounds_the_level_from_below_and_reaches_it() {
        let (a, e, c) = hidden_resonance();
        let gamma = 5.5;
        let r = &e * e.transpose() / (gamma * gamma);
        for (w, eps) in [(1.0, 1e-4), (0.7, 1e-2), (3.0, 1e-6)] {
            let s = c.transpose() * &c + DMatrix::identity(4, 4) * eps;
            let lu = ComplexLu::new(freq::jw_minus(&a, w)).unwrap();
            let bound = level_lower_bound(&lu, &r, &s).unwrap();
            let mut stacked = DMatrix::zeros(5, 4);
            stacked.view_mut((0, 0), (1, 4)).copy_from(&c);
            stacked
                .view_mut((1, 0), (4, 4))
                .copy_from(&(DMatrix::identity(4, 4) * eps.sqrt()));
            let x_e = lu.solve(&freq::to_complex(&e)).unwrap();
            let exact = (freq::to_complex(&stacked) * x_e)
                .singular_values()
                .max()
                .powi(2)
                / (gamma * gamma);
            assert!(
                bound <= exact * (1.0 + 1e-12),
                "{w} {eps}: {bound} > {exact}"
            );
            assert!(
                bound >= exact * (1.0 - 1e-9),
                "{w} {eps}: {bound} < {exact}"
            );
        }
    }

    /// Probing the peak skips ε, never the result: with and without the probe the same
    /// certificate, at every δ, on a system whose peak makes the larger ε fail; and the
    /// probe does rule out an ε there (which the ω = 0 test lets through).
    #[test]
    fn probing_the_peak_skips_failing_perturbations_only() {
        let (a, e, c) = hidden_resonance();
        let h = hinf_norm(&a, &e, &c, 1e-9).unwrap();
        assert!((h.omega - 1.0).abs() < 0.05, "{h:?}");
        for delta in DELTAS {
            let gamma = (1.0 + delta) * h.lower;
            let r = &e * e.transpose() / (gamma * gamma);
            let q = c.transpose() * &c;
            assert_eq!(
                bounded_real_probed(&a, &r, &q, &[h.omega]),
                bounded_real(&a, &r, &q),
                "δ = {delta}"
            );
        }
        let with = certify_gain_at_peak(&a, &e, &c, h.lower, h.omega);
        assert!(with.holds, "{with:?}");
        assert_eq!(with, certify_gain(&a, &e, &c, h.lower));
        // at the largest ε the level at the peak is above 1 (the ω = 0 one below it)
        let gamma = (1.0 + DELTAS[0]) * h.lower;
        let r = &e * e.transpose() / (gamma * gamma);
        let d = balancing(&a);
        let ab = DMatrix::from_fn(4, 4, |i, j| a[(i, j)] * d[j] / d[i]);
        let rb = DMatrix::from_fn(4, 4, |i, j| r[(i, j)] / (d[i] * d[j]));
        let qb = DMatrix::from_fn(4, 4, |i, j| (c.transpose() * &c)[(i, j)] * d[i] * d[j]);
        let s = &qb + DMatrix::identity(4, 4) * (EPSILONS[0] * qb.amax());
        let lu = ComplexLu::new(freq::jw_minus(&ab, h.omega)).unwrap();
        assert!(level_lower_bound(&lu, &rb, &s).unwrap() >= 1.0);
        assert!(dc_level(&dc_input_gram(&ab, &rb).unwrap(), &s).unwrap() < 1.0);
    }

    #[test]
    fn decay_certificate_brackets_the_spectral_abscissa() {
        let (a, _, _) = second_order(0.3); // Re λ = −0.3
        assert!(certify_decay(&a, 0.29).holds);
        assert!(certify_decay(&a, 0.2999).holds);
        assert!(!certify_decay(&a, 0.31).holds);
    }
}
