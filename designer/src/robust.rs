//! The load envelope as a norm-bounded diagonal uncertainty, and the diagonally scaled
//! bounded-real certificate that holds over all of it.
//!
//! Uses: `linalg`, `freq`, `par`, `certificate`. Used by: `tuning` (the envelope start),
//! `synthesis::certified` (the search's objective and the `robust` block), `secondary` (its
//! envelope certificate).
//!
//! # The uncertainty
//!
//! In the error system (`dcmg_fmu::model::equations`) a DG's load enters only through
//! `A[V_i, V_i] = −g_i / C_ti`, with g_i the *incremental* conductance at the PCC
//! (`g = Y_L − P_L / V²`; constant-current loads do not enter A). The load envelope
//! (FORMAT.md) is a box `g_lo ≤ g ≤ g_hi` ([`LoadBox`]). With its centre
//! `g_c = (g_lo + g_hi)/2`, radius `r = (g_hi − g_lo)/2` and `g_i = g_ci + r_i δ_i`,
//! `|δ_i(t)| ≤ 1`:
//!
//! ```text
//!   A(δ) = A_c + B_p Δ C_q,   B_p = −E_v diag(r),   C_q = C_v,   Δ = diag(δ_1 … δ_N)
//! ```
//!
//! where A_c is the error system at g_c, E_v the w_v columns of E (`E[V_i, w_vi] = 1/C_ti`)
//! and C_v picks the voltage errors: the uncertainty is a feedback `p = Δ q` from the DG
//! voltages into the w_v inputs, scaled by −r. A constant-power load is nonlinear, but its
//! current deviation from an equilibrium V_E, `P/V − P/V_E = −P/(V V_E) · (V − V_E)`, has an
//! incremental conductance in `[−P/v_min², −P/v_max²]` while V and V_E stay in the band, so
//! the same box covers it there (FORMAT.md's g-interval).
//!
//! # The certificate (norm-bound LDI with diagonal scaling)
//!
//! Boyd, El Ghaoui, Feron, Balakrishnan, *LMIs in System and Control Theory* (SIAM 1994),
//! §5.1 and §6.3.2: with the performance output `z = C_v x̃` (the DG voltage errors) and the
//! disturbances w, if there are `P ≻ 0` and `D = diag(d) ≻ 0` with
//!
//! ```text
//!   R(P) = AᵀP + PA + P (B_p D⁻¹ B_pᵀ + E Eᵀ/γ²) P + C_qᵀ D C_q + C_zᵀ C_z ≺ 0,
//! ```
//!
//! then `V = x̃ᵀ P x̃` satisfies `V' + zᵀz − γ² wᵀw + Σ_i d_i (q_i² − p_i²) < 0` along every
//! trajectory, and `p_i² ≤ q_i²` for every |δ_i(t)| ≤ 1 (the S-procedure): one quadratic
//! Lyapunov function proves exponential stability for **every time-varying** δ(t) in the
//! box and an L2 gain below γ from w to z over all of them. `R(P) ≺ 0` is the strict
//! bounded-real inequality of the augmented system
//! `Σ_γ = (A_c, [B_p D^{-1/2}, E/γ], [D^{1/2} C_q; C_z])` at level 1, so it is checked as
//! the nominal certificates are ([`certificate::bounded_real`]): the stabilising solution of
//! the ε-perturbed Riccati equation, R(P) recomputed in floating point, and Cholesky of P
//! and of −R(P).
//!
//! # The level γ*(ω) (what the search minimises)
//!
//! Everything above depends on the voltage response `G(jω) = C_v (jωI − A_c)⁻¹ E` only,
//! since B_p is a scaled column subset of E. With `G_p = G J` (J picks the w_v columns and
//! multiplies them by −r), `X = G Gᴴ`, `Y = G_p D⁻¹ G_pᴴ` and `W = I + D`, the output
//! matrix `[D^{1/2}; I] ⊗ C_v` of Σ_γ has Gram W, and (push-through identity)
//!
//! ```text
//!   σ_max(Σ_γ(jω)) < 1   ⇔   W⁻¹ − Y ≻ 0   and   γ² > λ_max(X, W⁻¹ − Y),
//! ```
//!
//! the largest generalised eigenvalue of the N × N Hermitian pencil. So the smallest γ
//! the frequency ω allows is `γ*(ω) = √λ_max(X, W⁻¹ − Y)` ([`level`]), +∞ where
//! `W⁻¹ − Y` is not positive definite (robust stability fails at ω), and the bound of a
//! scaling D is `γ_env(D) = sup_ω γ*(ω)`.
//!
//! **Gradient** at ω (v the eigenvector with `vᴴ(W⁻¹ − Y)v = 1`, λ = γ*²,
//! `y = Gᴴ v + λ J D⁻¹ G_pᴴ v`, `a = (jωI − A)⁻¹ E y`, `b = (jωI − A)⁻ᴴ C_vᵀ v`):
//!
//! ```text
//!   ∂λ/∂A_pq = 2 Re(conj(b_p) a_q),   ∂λ/∂(ln d_i) = λ (|v_i|² d_i/(1 + d_i)² − |(G_pᴴ v)_i|²/d_i)
//! ```
//!
//! and `∂γ* = ∂λ / (2γ*)` ([`level_gradient`]; checked against finite differences in the
//! tests).
//!
//! # The exact bound
//!
//! [`robust_bound`] finds `γ_env(D)` as the H∞ norm is found (Boyd–Balakrishnan–Kabamba):
//! from the largest sampled γ*, the Hamiltonian of Σ_γ at level 1,
//! `[[A, B̃B̃ᵀ], [−C̃ᵀC̃, −Aᵀ]]`, has an eigenvalue jω iff 1 is a singular value of Σ_γ(jω),
//! i.e. iff γ*(ω) ≥ γ there; confirmed crossings raise γ to the largest γ* at the midpoints
//! between them, until none is left (then σ_max(Σ_γ(jω)) < 1 at every ω: it is continuous
//! and vanishes as ω → ∞).

use crate::certificate::{self, BoundedReal};
use crate::freq::{self, Response};
use crate::linalg::{
    eigenvalues, hamiltonian, is_hurwitz, mul_c, spectral_abscissa, top_generalised_gram, ComplexLu,
};
use dcmg_fmu::Microgrid;
use nalgebra::{Complex, DMatrix, DVector};

type C64 = Complex<f64>;

/// The incremental-conductance box a design holds for, per DG (S).
#[derive(Debug, Clone, PartialEq)]
pub struct LoadBox {
    pub g_lo: Vec<f64>,
    pub g_hi: Vec<f64>,
    /// The nominal point the box shrinks around: `Y_L − P_L / v_nominal²` of the file's loads.
    pub g_nominal: Vec<f64>,
}

impl LoadBox {
    /// The microgrid's envelope (the file's, or FORMAT.md's default).
    pub fn of(microgrid: &Microgrid) -> LoadBox {
        let b = microgrid.conductance_box();
        LoadBox {
            g_lo: b.g_lo,
            g_hi: b.g_hi,
            g_nominal: microgrid
                .incremental_conductance()
                .iter()
                .copied()
                .collect(),
        }
    }

    /// Number of DGs.
    pub fn len(&self) -> usize {
        self.g_lo.len()
    }

    /// True for a box of no DG.
    pub fn is_empty(&self) -> bool {
        self.g_lo.is_empty()
    }

    /// The centre g_c (S).
    pub fn centre(&self) -> DVector<f64> {
        DVector::from_fn(self.len(), |i, _| 0.5 * (self.g_lo[i] + self.g_hi[i]))
    }

    /// The radius r (S).
    pub fn radius(&self) -> Vec<f64> {
        (0..self.len())
            .map(|i| 0.5 * (self.g_hi[i] - self.g_lo[i]))
            .collect()
    }

    /// The box shrunk homothetically by `f ∈ [0, 1]` about the nominal point.
    pub fn shrunk(&self, f: f64) -> LoadBox {
        if f >= 1.0 {
            return self.clone();
        }
        let n = self.len();
        let at = |i: usize, edge: f64| self.g_nominal[i] + f * (edge - self.g_nominal[i]);
        LoadBox {
            g_lo: (0..n).map(|i| at(i, self.g_lo[i])).collect(),
            g_hi: (0..n).map(|i| at(i, self.g_hi[i])).collect(),
            g_nominal: self.g_nominal.clone(),
        }
    }

    /// Corner `k` of the box (bit i of k set: DG i at g_hi).
    pub fn corner(&self, k: u64) -> DVector<f64> {
        self.vertex(|i| i < 64 && (k >> i) & 1 == 1)
    }

    /// The corner with DG i at g_hi where `hi(i)`, else at g_lo (exactly those values).
    pub fn vertex(&self, hi: impl Fn(usize) -> bool) -> DVector<f64> {
        DVector::from_fn(
            self.len(),
            |i, _| {
                if hi(i) {
                    self.g_hi[i]
                } else {
                    self.g_lo[i]
                }
            },
        )
    }

    /// Corners that put every pair of DGs at all four combinations of their bounds (a
    /// covering array of strength 2): all DGs at g_lo, all at g_hi, and for each bit b of
    /// the DG index (b < ⌈log₂ N⌉) the corner with DG i at g_hi iff bit b of i is set, and
    /// its complement; 2 + 2⌈log₂ N⌉ corners (all of them, without repeats, for N ≤ 2).
    /// Any two DGs differ in some bit of their index, which gives (hi, lo) and its
    /// complement (lo, hi); the uniform corners give (lo, lo) and (hi, hi).
    pub fn pairwise_corners(&self) -> Vec<DVector<f64>> {
        let n = self.len();
        let mut points = vec![self.vertex(|_| false), self.vertex(|_| true)];
        let bits = usize::BITS - n.saturating_sub(1).leading_zeros();
        for b in 0..bits {
            for set in [true, false] {
                let p = self.vertex(|i| ((i >> b) & 1 == 1) == set);
                if !points.contains(&p) {
                    points.push(p);
                }
            }
        }
        points
    }

    /// Both uniform corners (all g_lo, all g_hi), then `count` further distinct corners
    /// drawn by `rng` (each DG at g_lo or g_hi with probability 1/2); the box must have more
    /// than `count + 2` distinct corners.
    pub fn random_corners(
        &self,
        count: usize,
        rng: &mut crate::rng::SplitMix64,
    ) -> Vec<DVector<f64>> {
        let n = self.len();
        let mut points = vec![self.vertex(|_| false), self.vertex(|_| true)];
        while points.len() < count + 2 {
            let hi: Vec<bool> = (0..n).map(|_| rng.unit() >= 0.5).collect();
            let p = self.vertex(|i| hi[i]);
            if !points.contains(&p) {
                points.push(p);
            }
        }
        points
    }

    /// The point at unit coordinates `t ∈ [0, 1]^N` (0: g_lo, 1: g_hi).
    pub fn point(&self, t: &[f64]) -> DVector<f64> {
        DVector::from_fn(self.len(), |i, _| {
            self.g_lo[i] + t[i] * (self.g_hi[i] - self.g_lo[i])
        })
    }
}

/// The largest homothetic shrink `f ∈ [0, 1]` of `lbox` about its nominal point on which
/// `holds(lbox.shrunk(f), f)` returns an outcome, and that outcome.
///
/// The whole box (f = 1) is tried first; then `guess` (a fraction in (0, 1) expected to
/// hold, e.g. the one a search ran on; skipped if `None`), then `steps` bisection steps
/// on the bracket `[lo, hi]` (lo the largest fraction that held so far, or 0; hi the
/// smallest that failed): the result is within `2^-steps` of the bracket's width of the
/// edge, *if* holding is monotone in f (it is for a certificate: a bound on a box holds
/// on every box inside it; the test itself need not be monotone, the result is then one
/// fraction that held). `None` if no fraction tried held. Every fraction tried is passed
/// to `holds` once, in order; a caller that needs the failed attempts records them there.
pub fn largest_certified_shrink<T>(
    lbox: &LoadBox,
    steps: usize,
    guess: Option<f64>,
    mut holds: impl FnMut(&LoadBox, f64) -> Option<T>,
) -> Option<(f64, T)> {
    if let Some(t) = holds(lbox, 1.0) {
        return Some((1.0, t));
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    let mut best = None;
    let mut try_at = |f: f64, lo: &mut f64, hi: &mut f64| match holds(&lbox.shrunk(f), f) {
        Some(t) => {
            *lo = f;
            best = Some((f, t));
        }
        None => *hi = f,
    };
    if let Some(g) = guess.filter(|g| *g > 0.0 && *g < 1.0) {
        try_at(g, &mut lo, &mut hi);
    }
    for _ in 0..steps {
        try_at(0.5 * (lo + hi), &mut lo, &mut hi);
    }
    best
}

/// γ*(ω)² with what its gradient needs.
#[derive(Debug, Clone)]
pub struct Level {
    /// λ = γ*(ω)².
    pub lambda: f64,
    /// The generalised eigenvector v (N), `vᴴ (W⁻¹ − Y) v = 1`; `None` if not asked for.
    pub v: Option<DVector<C64>>,
}

impl Level {
    /// γ*(ω).
    pub fn gamma(&self) -> f64 {
        self.lambda.max(0.0).sqrt()
    }
}

/// The w_v column of DG i in the error system's disturbance order.
fn wv(i: usize) -> usize {
    2 * i
}

/// `G_p = G J`: the w_v columns of G, column i times −r_i.
fn uncertain_columns(g: &DMatrix<C64>, r: &[f64]) -> DMatrix<C64> {
    DMatrix::from_fn(g.nrows(), r.len(), |p, i| g[(p, wv(i))] * (-r[i]))
}

/// γ*(ω)² from `G(jω) = C_v (jωI − A_c)⁻¹ E` (N × (2N + L)), the radius r and the scaling
/// d (see the module documentation); `None` where `W⁻¹ − Y` is not positive definite
/// (robust stability fails at this ω).
pub fn level(g: &DMatrix<C64>, r: &[f64], d: &[f64], vector: bool) -> Option<Level> {
    let n = r.len();
    // W⁻¹ − G_p D⁻¹ G_pᴴ with H = G_p D^{-1/2}
    let h = DMatrix::from_fn(n, n, |p, i| g[(p, wv(i))] * (-r[i] / d[i].sqrt()));
    let mut m = -mul_c(&h, &h.adjoint());
    for i in 0..n {
        m[(i, i)] += C64::new(1.0 / (1.0 + d[i]), 0.0);
    }
    let (lambda, v) = top_generalised_gram(g, &m, vector)?;
    Some(Level {
        lambda: lambda.max(0.0),
        v,
    })
}

/// The gradient of γ*(ω) at one frequency: `∂γ*/∂A_pq = Re(conj(b_p) a_q) · scale` and
/// `∂γ*/∂(ln d_i)` (see the module documentation).
#[derive(Debug, Clone)]
pub struct LevelGradient {
    pub a: DVector<C64>,
    pub b: DVector<C64>,
    /// `2 / (2 γ*) = 1/γ*`: the factor from `2 Re(conj(b_p) a_q) = ∂λ/∂A_pq` to `∂γ*/∂A_pq`.
    pub scale: f64,
    pub log_d: Vec<f64>,
}

impl LevelGradient {
    /// `∂γ*/∂A_pq`.
    pub fn d_a(&self, p: usize, q: usize) -> f64 {
        (self.b[p].conj() * self.a[q]).re * self.scale
    }
}

/// The gradient of γ*(ω) (a full LU of jωI − A; `level` must have its vector).
#[allow(clippy::too_many_arguments)]
pub fn level_gradient(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    cv: &DMatrix<f64>,
    omega: f64,
    g: &DMatrix<C64>,
    r: &[f64],
    d: &[f64],
    level: &Level,
) -> Option<LevelGradient> {
    let v = level.v.as_ref()?;
    let lambda = level.lambda;
    let gamma = level.gamma();
    if !(gamma > 0.0 && gamma.is_finite()) {
        return None;
    }
    let n = r.len();
    let gp = uncertain_columns(g, r);
    let gpv = gp.adjoint() * v;
    let mut y = g.adjoint() * v;
    for i in 0..n {
        y[wv(i)] += gpv[i] * (lambda * (-r[i]) / d[i]);
    }
    let size = a.nrows();
    let lu = ComplexLu::new(crate::freq::jw_minus(a, omega))?;
    let ey = crate::freq::to_complex(e) * &y;
    let av = lu.solve(&DMatrix::from_column_slice(size, 1, ey.as_slice()))?;
    let bv = lu.solve_adjoint_vector(&(crate::freq::to_complex(&cv.transpose()) * v))?;
    let log_d = (0..n)
        .map(|i| {
            lambda * (v[i].norm_sqr() * d[i] / (1.0 + d[i]).powi(2) - gpv[i].norm_sqr() / d[i])
                / (2.0 * gamma)
        })
        .collect();
    Some(LevelGradient {
        a: DVector::from_column_slice(av.as_slice()),
        b: bv,
        scale: 1.0 / gamma,
        log_d,
    })
}

/// The augmented system's input Gram `B̃B̃ᵀ = B_p D⁻¹ B_pᵀ + E Eᵀ/γ²` and output Gram
/// `C̃ᵀC̃ = C_vᵀ (I + D) C_v`.
fn augmented_grams(
    e: &DMatrix<f64>,
    cv: &DMatrix<f64>,
    r: &[f64],
    d: &[f64],
    gamma: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = r.len();
    let mut bb = e * e.transpose() / (gamma * gamma);
    let mut cc = DMatrix::zeros(cv.ncols(), cv.ncols());
    for i in 0..n {
        // B_p's column i is −r_i times E's w_v column of DG i
        let col = e.column(wv(i)) * (-r[i]);
        bb += &col * col.transpose() / d[i];
        let row = cv.row(i);
        cc += row.transpose() * row * (1.0 + d[i]);
    }
    (bb, cc)
}

/// Why an exact robust bound does not exist.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobustError {
    #[error("the loop at the box's centre is not Hurwitz (max Re λ = {0:.4e} 1/s)")]
    Unstable(f64),
    #[error("robust stability fails at ω = {omega:.4e} rad/s (W⁻¹ − G_p D⁻¹ G_pᴴ is not positive definite): no γ bounds the gain over the whole box with this scaling")]
    NotRobustlyStable { omega: f64 },
    #[error("the level iteration did not converge")]
    NoConvergence,
}

/// The bound `γ_env(D) = sup_ω γ*(ω)` with the bracket the iteration proved (`lower` the
/// largest γ* attained, at `omega`; σ_max(Σ_γ(jω)) < 1 at every ω for γ = `upper`).
pub type RobustBound = certificate::LevelBracket;

/// The level at one frequency through the reduced frequency response; `Err(ω)` if robust
/// stability fails there.
fn level_at(response: &Response, r: &[f64], d: &[f64], omega: f64) -> Result<f64, f64> {
    response
        .transfer(omega)
        .and_then(|g| level(&g, r, d, false))
        .map(|l| l.gamma())
        .ok_or(omega)
}

/// γ*(ω) through the reduced frequency response of `(A_c, E, C_v)`; +∞ where robust
/// stability fails (or jωI − A_c is singular).
pub fn level_value(response: &Response, r: &[f64], d: &[f64], omega: f64) -> f64 {
    level_at(response, r, d, omega).unwrap_or(f64::INFINITY)
}

/// `γ_env(D)` of the centre system `(A_c, E, C_v)` with radius r and scaling d, to
/// relative tolerance `tol` (see the module documentation). `eig` are A_c's eigenvalues.
pub fn robust_bound(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    cv: &DMatrix<f64>,
    r: &[f64],
    d: &[f64],
    eig: &[C64],
    tol: f64,
) -> Result<RobustBound, RobustError> {
    let re = spectral_abscissa(eig);
    if !is_hurwitz(re) {
        return Err(RobustError::Unstable(re));
    }
    let response = Response::new(a, e, cv);
    let crossings = |gamma: f64| {
        let (bb, cc) = augmented_grams(e, cv, r, d, gamma);
        certificate::imaginary_frequencies(&hamiltonian(a, &bb, &cc))
    };
    let bound = certificate::level_set_iteration(
        &certificate::candidates_from_eigenvalues(eig),
        |w| level_at(&response, r, d, w).map_err(|omega| RobustError::NotRobustlyStable { omega }),
        crossings,
        tol,
    )?;
    if bound.upper.is_finite() {
        Ok(bound)
    } else {
        Err(RobustError::NoConvergence)
    }
}

/// The certificate of the module documentation for one box and scaling.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustCertificate {
    /// The certified bound γ_env on the voltage output over the box.
    pub gamma: f64,
    /// The bracket of `γ_env(D)` it was built on.
    pub bound: RobustBound,
    /// The diagonal scaling D.
    pub d: Vec<f64>,
    /// Relative excess δ of γ over the bound's upper end.
    pub delta: f64,
    /// The Riccati inequality's checks (λmin(P), λmin(−R(P)), Cholesky of both).
    pub check: BoundedReal,
}

impl RobustCertificate {
    pub fn holds(&self) -> bool {
        self.check.holds
    }
}

/// Certify `γ_env ≤ γ = (1 + δ) · bound.upper` with the Riccati inequality of the module
/// documentation, trying δ ∈ {10⁻⁴, 10⁻³, 10⁻², 5·10⁻²} until the Cholesky checks pass.
pub fn certify(
    a: &DMatrix<f64>,
    e: &DMatrix<f64>,
    cv: &DMatrix<f64>,
    r: &[f64],
    d: &[f64],
    bound: RobustBound,
) -> RobustCertificate {
    let mut last = None;
    for &delta in &certificate::DELTAS {
        let gamma = (1.0 + delta) * bound.upper;
        let (bb, cc) = augmented_grams(e, cv, r, d, gamma);
        let check = certificate::bounded_real(a, &bb, &cc).unwrap_or(BoundedReal {
            p_min_eig: f64::NAN,
            lmi_min_eig: f64::NAN,
            relative_margin: f64::NAN,
            holds: false,
        });
        let cert = RobustCertificate {
            gamma,
            bound,
            d: d.to_vec(),
            delta,
            check,
        };
        if cert.holds() {
            return cert;
        }
        last = Some(cert);
    }
    last.expect("DELTAS is not empty")
}

/// The frequencies the search samples γ* at for a loop with eigenvalues `eig`: 0, the
/// least damped resonances and a 32-point log grid over the eigenvalue moduli (×0.1 … ×10).
pub fn frequencies_of(eig: &[C64]) -> Vec<f64> {
    let mut w = vec![0.0];
    w.extend(freq::resonance_frequencies(eig));
    w.extend(freq::modulus_grid(eig, 10.0, 32));
    w.sort_by(|x, y| x.total_cmp(y));
    w.dedup();
    w
}

/// `max_ω γ*(ω)` over `freqs` and where it is attained; +∞ (with that ω) where robust
/// stability fails.
pub fn sampled_level(response: &Response, r: &[f64], d: &[f64], freqs: &[f64]) -> (f64, f64) {
    let values = crate::par::map(freqs, |&w| level_at(response, r, d, w));
    let mut best = (0.0, 0.0);
    for (&w, v) in freqs.iter().zip(&values) {
        match *v {
            Ok(s) if s > best.0 => best = (s, w),
            Ok(_) => {}
            Err(w) => return (f64::INFINITY, w),
        }
    }
    best
}

/// The a-posteriori check of a certified box: the loop frozen at box points, its spectral
/// abscissa and its voltage H∞ norm (each must stay below 0 and the certified bound).
#[derive(Debug, Clone, PartialEq)]
pub struct PointChecks {
    pub points: usize,
    /// Largest max Re λ seen (1/s).
    pub max_real_eig: f64,
    /// Largest voltage H∞ norm seen.
    pub hinf_max: f64,
    /// How the points were chosen and the norms computed.
    pub method: String,
}

/// Largest error system whose checked norms are exact (Hamiltonian iteration); above it
/// they are the sampled peak of σ_max over [`frequencies_of`] (a lower bound of the norm).
const EXACT_CHECK_STATES: usize = 250;

/// Check `gains` at points of `lbox`: every corner when there are at most 2⁸; else the
/// pairwise covering set ([`LoadBox::pairwise_corners`]: both uniform corners, and every
/// pair of DGs at all four combinations of their bounds) topped up with random distinct
/// corners to 32 corners up to 20 DGs, 16 up to 50, 8 beyond (the covering set alone when
/// it is larger); plus half as many uniform interior points (at most 32) and the nominal
/// point. `seed` fixes the draw.
pub fn check_points(
    microgrid: &Microgrid,
    gains: &dcmg_fmu::model::equations::Gains,
    lbox: &LoadBox,
    seed: u64,
) -> PointChecks {
    use dcmg_fmu::model::equations::{error_system_with_loads, voltage_output};
    let n = lbox.len();
    let mut rng = crate::rng::SplitMix64::new(seed ^ 0x5EED_B0C5);
    let all_corners = n <= 8;
    let mut points: Vec<DVector<f64>> = if all_corners {
        (0..1u64 << n).map(|k| lbox.corner(k)).collect()
    } else {
        let target = if n <= 20 {
            32
        } else if n <= 50 {
            16
        } else {
            8
        };
        let mut corners = lbox.pairwise_corners();
        let pairwise = corners.len();
        if pairwise < target {
            for c in lbox.random_corners(target, &mut rng) {
                if corners.len() < target && !corners.contains(&c) {
                    corners.push(c);
                }
            }
        }
        corners
    };
    let corners = points.len();
    let interior = corners.div_ceil(2).min(32);
    for _ in 0..interior {
        let t: Vec<f64> = (0..n).map(|_| rng.unit()).collect();
        points.push(lbox.point(&t));
    }
    points.push(DVector::from_column_slice(&lbox.g_nominal));
    let cv = voltage_output(microgrid);
    let exact = 3 * n + microgrid.n_lines() <= EXACT_CHECK_STATES;
    let (mut max_re, mut hinf_max) = (f64::NEG_INFINITY, 0.0f64);
    for g in &points {
        let sys = error_system_with_loads(microgrid, g, gains);
        let eig: Vec<C64> = eigenvalues(&sys.A).iter().copied().collect();
        let re = spectral_abscissa(&eig);
        max_re = max_re.max(if re.is_nan() { f64::INFINITY } else { re });
        if !is_hurwitz(re) {
            hinf_max = f64::INFINITY;
            continue;
        }
        let h = if exact {
            certificate::hinf_norm_with_eigenvalues(&sys.A, &sys.E, &cv, 1e-7, &eig)
                .map_or(f64::INFINITY, |h| h.value())
        } else {
            let response = Response::new(&sys.A, &sys.E, &cv);
            crate::par::map(&frequencies_of(&eig), |&w| response.sigma_max(w))
                .into_iter()
                .fold(0.0, f64::max)
        };
        hinf_max = hinf_max.max(h);
    }
    PointChecks {
        points: points.len(),
        max_real_eig: max_re,
        hinf_max,
        method: format!(
            "{corners} corners{}, {interior} uniform interior points and the nominal point; H-inf by {}",
            if all_corners {
                " (all)"
            } else {
                " (every pair of DGs at all four combinations of bounds, then random)"
            },
            if exact {
                "the Hamiltonian iteration"
            } else {
                "the sampled peak of sigma_max (a lower bound)"
            }
        ),
    }
}

#[cfg(test)]
mod tests;
