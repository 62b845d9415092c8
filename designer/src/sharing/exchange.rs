//! The sharing layer with a sampled, delayed exchange: the exact lifted model and the
//! certificate of its delay margin.
//!
//! Uses: [`super::family`] (the design's gains), `linalg`, `certificate` (Riccati +
//! Cholesky), the FMU crate's equations and matrix exponential. Used by [`super::search`].
//!
//! # The exchange (FMU-INTERFACE.md, `comm.period`, `comm.delay`)
//!
//! A DG's own per-unit current y_i enters its sharing error continuously; each neighbour's
//! y_j is sampled every T (from t = 0), arrives τ later and is held until the next arrival:
//!
//! ```text
//!   e_i = Σ_j a_ij (y_i − ŷ_j),   z_i' = −k e_i,   V*_ri = V_ri + z_i − k_p e_i,
//!   ŷ_j(t) = y_j(t_m)  for t ∈ [t_m + τ, t_{m+1} + τ),   t_m = m T,
//! ```
//!
//! (before the first arrival, ŷ_j = y_j(0)). ŷ_j is one value per DG (what DG j sends).
//!
//! # The flow between exchange events
//!
//! In the error coordinates of the full loop, `X = [x̃ (3N + L), z (N)]` (the state of
//! `dcmg_fmu::model::equations::secondary_error_system` before its reduction), the
//! rows of that function with e_i = d_i y_i − Σ_j a_ij ŷ_j (d_i = Σ_j a_ij) split into
//!
//! ```text
//!   X' = A_h X + B_h ŷ,      y = S_y X   (y_j = Ĩ_tj / I_rated,j),
//! ```
//!
//! A_h holding the own-value terms and B_h (column j) the neighbour value's:
//! `L_ti Ĩ_ti' += (1 − kP_i) k_p a_ij ŷ_j`, `ṽ_i' −= k_p a_ij ŷ_j`, `z_i' += k a_ij ŷ_j`.
//! With ŷ = y this is the continuous loop: `A_h + B_h S_y` is the unreduced matrix of
//! `secondary_error_system` ([`Flow::continuous`], checked in the tests).
//!
//! # The lifted model
//!
//! Write τ = q T + a, q ∈ ℕ, a ∈ [0, T). Over one period from just after a sampling
//! instant the state is `ξ = [X, ŷ, Q_0, …, Q_q]` with Q_i the sample taken i periods ago
//! (still in flight). During the flow ŷ and the queue are constant:
//! `F = [[A_h, B_h, 0], [0, 0, 0], [0, 0, 0]]`; at t_m + a the oldest sample arrives
//! (J: ŷ ← Q_q); at the period's end a sample is taken (S: Q_i ← Q_{i−1}, Q_0 ← S_y X).
//! So, exactly (linear loads, fixed g),
//!
//! ```text
//!   ξ_{m+1} = M(a) ξ_m,     M(a) = S e^{F(T − a)} J e^{F a}.
//! ```
//!
//! **The drifting mean.** With own values continuous and neighbours' late, Σ_i e_i =
//! Σ_j d_j (y_j − ŷ_j) ≠ 0 while values are in flight: Σ z_i is no longer conserved, and
//! every equilibrium of the continuous loop shifted along the direction ν of a uniform
//! reference shift (all z_i up by the same amount, the other states at the equilibrium
//! that goes with it; ŷ = Q_i = y) is an equilibrium of the exchange too: M ν = ν. The mean
//! reference therefore settles wherever the transient leaves it (a shift of about
//! k Σ_j d_j Δy_j (τ + T/2) / N after a step Δy), and what must be proved is that
//! everything else converges: the quotient by ν. With U an orthonormal basis of ν^⊥,
//! `M = [[1, *], [0, M₂₂]]` in the basis [ν, U] (ν is invariant), `M₂₂ = Uᵀ M U`, and
//! ρ(M₂₂) < 1 means ξ_m → span(ν): convergence to an equilibrium, with exact sharing.
//! ν is computed from the reduced continuous loop: `ν_X = u_σ − T A_r⁻¹ Tᵀ A u_σ`, u_σ the
//! uniform z direction, T = [I 0; 0 Q] with Q the Helmert basis (A_r = TᵀAT is the
//! Hurwitz matrix of `secondary_error_system`).
//!
//! **Stability at one delay** ([`StabilityProof`]): P ≻ 0 with `P − M₂₂ᵀ P M₂₂ ≻ 0`,
//! both proved by Cholesky in floating point (on M₂₂ balanced by an exact powers-of-two
//! diagonal similarity). P is the Stein solution `Σ_m (M₂₂ᵀ)^m M₂₂^m` summed by doubling
//! (Smith's iteration), a candidate only: the Cholesky factorisations are the proof.
//!
//! # A delay interval: jitter cells
//!
//! One delay is one point; the certificate covers intervals. Let the arrival happen at
//! a₀ + s_m instead of a₀, with any s_m ∈ [0, ε] in every period (jitter included). The
//! difference is the old value held s_m longer: an input pulse d(t) = w_m on [a₀, a₀ + s_m)
//! with `w_m = ŷ − Q_q = C_w ξ_m` (old minus arriving value, known at the period's start),
//! entering X' through B_h. Exactly,
//!
//! ```text
//!   ξ_{m+1} = M(a₀) ξ_m + 𝔅 d_m,    𝔅 d = S E_X ∫_{a₀}^{a₀+ε} e^{A_h (T − t)} B_h d(t) dt,
//! ```
//!
//! and ‖d_m‖²_{L2} = s_m |w_m|² ≤ ε |w_m|²: the uncertainty w ↦ d has ℓ2 → L2 gain ≤ √ε
//! whatever the s_m. The nominal map d ↦ w is the discrete system (M(a₀), 𝔅, C_w), and
//! since 𝔅𝔅* = S E_X W E_Xᵀ Sᵀ with the Gramian `W = ∫_{T−a₀−ε}^{T−a₀} e^{A_h u} B_h B_hᵀ
//! e^{A_hᵀu} du`, its ℓ2-induced norm is the H∞ norm of (M(a₀), S E_X W^{1/2}, C_w)
//! (lifting: Bamieh & Pearson, IEEE TAC 37(4), 1992; Chen & Francis, *Optimal Sampled-Data
//! Control Systems*, 1995, ch. 10). On the quotient (C_w ν = 0: at an equilibrium ŷ =
//! Q_q), the small-gain theorem gives ℓ2 stability of the jittered loop, hence (a linear
//! time-varying discrete system) uniform exponential stability, if
//!
//! ```text
//!   ‖C_w U (zI − M₂₂)⁻¹ Uᵀ 𝔅‖_∞ < 1/√ε.
//! ```
//!
//! This H∞ bound is proved, not sampled: the bilinear map z = (1 + s)/(1 − s) takes the
//! discrete system to a continuous one with the same H∞ norm, `A_c = K(M − I)`, `B_c =
//! √2 K B`, `C_c = √2 C K`, `D_c = −C K B`, K = (I + M)⁻¹ (G_d(z) = D_c + C_c(sI −
//! A_c)⁻¹B_c); for γ with σ_max(D_c) < γ, R = γ²I − D_cᵀD_c, the bounded-real inequality
//! with feedthrough is `ÃᵀP + PÃ + P B_cR⁻¹B_cᵀ P + C_cᵀ(I + D_cR⁻¹D_cᵀ)C_c ≺ 0`,
//! Ã = A_c + B_cR⁻¹D_cᵀC_c (the Schur complement of the KYP matrix), checked by
//! `certificate::bounded_real` (Riccati candidate, Cholesky proof).
//!
//! The bounded-real inequality with P ≻ 0 also proves M₂₂(a₀) Schur, so a proved cell
//! needs no separate Stein proof. [`certify_delays`] covers [0, τ_cap]: every period is
//! split into 8 cells proved in parallel; a cell whose proof fails is halved (down to 1/1024
//! of the period); the cover stops at the first piece that cannot be proved (an arrival at
//! a₀ = T before the sampling instant is the same delay as one at a₀ = 0 after it with one
//! more sample in flight, so the cells of consecutive periods join). τ_max is the end of the
//! covered interval: every constant delay in [0, τ_max] is proved, and every delay that
//! jitters within one cell.
//!
//! # What it covers
//!
//! The lifted model is exact for linear loads at a fixed incremental conductance g; the
//! proof is made at given load points (the search uses the nominal point and the box's
//! uniform corners). Between load points it is not a proof, and for loads that keep
//! changing it cannot be one: a load varying at the sampling frequency aliases to a
//! constant error in the sampled values and drives the mean reference (see above) without
//! bound. The continuous exchange (T = 0, τ = 0) is certified over the whole box, for
//! time-varying loads, by [`super::envelope`].

use super::family::gains;
use crate::certificate::{self, BoundedReal};
use crate::linalg::{balancing, is_positive_definite, min_eig};
use dcmg_fmu::design::Design;
use dcmg_fmu::model::equations::{
    error_system_with_loads, helmert_basis, int_index, it_index, secondary_error_system,
};
use dcmg_fmu::model::expm::expm;
use dcmg_fmu::model::SecondaryGains;
use nalgebra::{DMatrix, DVector};

/// The flow of the full loop with the neighbours' values as an input (module
/// documentation).
#[derive(Debug, Clone)]
#[allow(non_snake_case)]
pub struct Flow {
    /// A_h: (3N + L + N) square.
    pub A: DMatrix<f64>,
    /// B_h: one column per DG's sent value.
    pub B: DMatrix<f64>,
    /// S_y: the per-unit currents.
    pub S: DMatrix<f64>,
    /// The equilibrium direction ν_X of a uniform reference shift (σ = 1).
    pub nu: DVector<f64>,
    n: usize,
}

impl Flow {
    /// The flow at incremental conductances `g` (S) with the graph `a` (symmetric weights,
    /// zero diagonal) and gains (k, k_p); `None` when the continuous loop is singular.
    pub fn new(d: &Design, a: &DMatrix<f64>, g: &DVector<f64>, k: f64, k_p: f64) -> Option<Flow> {
        let m = &d.microgrid;
        let n = m.n_dgs();
        let gn = gains(d);
        let base = error_system_with_loads(m, g, &gn).A;
        let ne = base.nrows();
        let nx = ne + n;
        let rated = m.i_rated();
        let mut am = DMatrix::zeros(nx, nx);
        am.view_mut((0, 0), (ne, ne)).copy_from(&base);
        let mut bm = DMatrix::zeros(nx, n);
        for (i, dg) in m.dgs.iter().enumerate() {
            let alpha = 1.0 - gn.kp[i];
            let (it, int, z) = (it_index(i), int_index(i), ne + i);
            let deg: f64 = (0..n).filter(|&j| j != i).map(|j| a[(i, j)]).sum();
            // shift_i = z_i − k_p (d_i y_i − Σ_j a_ij ŷ_j), z_i' = −k (d_i y_i − Σ_j a_ij ŷ_j)
            am[(it, z)] += alpha / dg.l_t;
            am[(int, z)] -= 1.0;
            let own = deg / rated[i];
            am[(it, it)] -= alpha * k_p * own / dg.l_t;
            am[(int, it)] += k_p * own;
            am[(z, it)] -= k * own;
            for j in 0..n {
                let w = if i == j { 0.0 } else { a[(i, j)] };
                if w != 0.0 {
                    bm[(it, j)] += alpha * k_p * w / dg.l_t;
                    bm[(int, j)] -= k_p * w;
                    bm[(z, j)] += k * w;
                }
            }
        }
        let mut sy = DMatrix::zeros(n, nx);
        for j in 0..n {
            sy[(j, it_index(j))] = 1.0 / rated[j];
        }
        // ν_X = u_σ − T A_r⁻¹ Tᵀ A u_σ (module documentation)
        let cont = &am + &bm * &sy;
        let q = helmert_basis(n);
        let mut t = DMatrix::zeros(nx, nx - 1);
        t.view_mut((0, 0), (ne, ne)).fill_with_identity();
        t.view_mut((ne, ne), (n, n - 1)).copy_from(&q);
        let ar = t.transpose() * &cont * &t;
        let mut u = DVector::zeros(nx);
        for i in 0..n {
            u[ne + i] = 1.0 / (n as f64).sqrt();
        }
        let rhs = t.transpose() * (&cont * &u);
        let xr = ar.lu().solve(&rhs)?;
        let nu = &u - &t * xr;
        if nu.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(Flow {
            A: am,
            B: bm,
            S: sy,
            nu,
            n,
        })
    }

    /// The continuous exchange's matrix `A_h + B_h S_y` (unreduced).
    pub fn continuous(&self) -> DMatrix<f64> {
        &self.A + &self.B * &self.S
    }

    /// Number of DGs.
    pub fn n_dgs(&self) -> usize {
        self.n
    }

    /// Number of states of X.
    pub fn nx(&self) -> usize {
        self.A.nrows()
    }
}

/// `[e^{A_h t}, Γ(t) B_h]`: the flow over t acting on (X, ŷ), Γ(t) = ∫₀ᵗ e^{A_h r} dr.
fn flow_blocks(f: &Flow, t: f64) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let (nx, n) = (f.nx(), f.n);
    let mut big = DMatrix::zeros(nx + n, nx + n);
    big.view_mut((0, 0), (nx, nx)).copy_from(&(&f.A * t));
    big.view_mut((0, nx), (nx, n)).copy_from(&(&f.B * t));
    let e = expm(&big)?;
    Some((
        e.view((0, 0), (nx, nx)).into_owned(),
        e.view((0, nx), (nx, n)).into_owned(),
    ))
}

/// The lifted model at one arrival offset: layout, map and the quotient.
#[derive(Debug, Clone)]
pub struct Lifted {
    /// Samples in flight beyond the held one: the queue holds q + 1.
    pub q: usize,
    /// Arrival offset a₀ ∈ [0, T) (s).
    pub a0: f64,
    /// M(a₀).
    pub m: DMatrix<f64>,
    /// ν in the lifted coordinates, normalised.
    pub nu: DVector<f64>,
}

impl Lifted {
    /// Dimension of the lifted state.
    pub fn dim(f: &Flow, q: usize) -> usize {
        f.nx() + f.n * (q + 2)
    }

    /// M(a₀) for period T with q + 1 samples in flight.
    pub fn new(f: &Flow, period: f64, q: usize, a0: f64) -> Option<Lifted> {
        let (nx, n) = (f.nx(), f.n);
        let dim = Self::dim(f, q);
        let yh = nx; // ŷ block
        let qi = |i: usize| nx + n + i * n; // queue slot i
        let flow = |t: f64| -> Option<DMatrix<f64>> {
            let (phi, gam) = flow_blocks(f, t)?;
            let mut e = DMatrix::identity(dim, dim);
            e.view_mut((0, 0), (nx, nx)).copy_from(&phi);
            e.view_mut((0, yh), (nx, n)).copy_from(&gam);
            Some(e)
        };
        let mut arrive = DMatrix::identity(dim, dim);
        arrive.view_mut((yh, yh), (n, n)).fill(0.0);
        arrive.view_mut((yh, qi(q)), (n, n)).fill_with_identity();
        let mut sample = DMatrix::zeros(dim, dim);
        sample
            .view_mut((0, 0), (nx + n, nx + n))
            .fill_with_identity();
        sample.view_mut((qi(0), 0), (n, nx)).copy_from(&f.S);
        for i in 1..=q {
            sample
                .view_mut((qi(i), qi(i - 1)), (n, n))
                .fill_with_identity();
        }
        let m = sample * flow(period - a0)? * arrive * flow(a0)?;
        let mut nu = DVector::zeros(dim);
        nu.rows_mut(0, nx).copy_from(&f.nu);
        let y = &f.S * &f.nu;
        for i in 0..(q + 2) {
            nu.rows_mut(nx + i * n, n).copy_from(&y);
        }
        let nrm = nu.norm();
        Some(Lifted {
            q,
            a0,
            m,
            nu: nu / nrm,
        })
    }

    /// The Householder reflector H with H ν = ±e₁: its columns 2… are the basis U of ν^⊥.
    fn reflector(&self) -> DVector<f64> {
        let mut v = self.nu.clone();
        let s = if v[0] >= 0.0 { 1.0 } else { -1.0 };
        v[0] += s;
        let nrm = v.norm();
        v / nrm
    }

    /// `Uᵀ X U` for a square X (H X H without its first row and column).
    fn quotient_of(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let v = self.reflector();
        let hx = householder_left(&v, x);
        let hxh = householder_left(&v, &hx.transpose()).transpose();
        let k = x.nrows() - 1;
        hxh.view((1, 1), (k, k)).into_owned()
    }

    /// `Uᵀ B` for a block of columns.
    fn quotient_cols(&self, b: &DMatrix<f64>) -> DMatrix<f64> {
        let v = self.reflector();
        let hb = householder_left(&v, b);
        hb.rows(1, b.nrows() - 1).into_owned()
    }

    /// `C U` for a block of rows.
    fn quotient_rows(&self, c: &DMatrix<f64>) -> DMatrix<f64> {
        let v = self.reflector();
        let ch = householder_left(&v, &c.transpose()).transpose();
        ch.columns(1, c.ncols() - 1).into_owned()
    }

    /// M₂₂ = Uᵀ M U.
    pub fn m22(&self) -> DMatrix<f64> {
        self.quotient_of(&self.m)
    }

    /// ρ(M₂₂) (computed, not proved).
    pub fn radius(&self) -> f64 {
        let m = self.m22();
        crate::linalg::eigenvalues(&m)
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max)
    }
}

/// (I − 2 v vᵀ) X for a unit vector v.
fn householder_left(v: &DVector<f64>, x: &DMatrix<f64>) -> DMatrix<f64> {
    let w = x.transpose() * v; // vᵀX as a column
    let mut out = x.clone();
    out.ger(-2.0, v, &w, 1.0);
    out
}

/// The proof that ρ(M₂₂) < 1 at one delay (module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilityProof {
    /// λmin of the (balanced) P.
    pub p_min_eig: f64,
    /// λmin of P − M₂₂ᵀ P M₂₂ (balanced).
    pub lmi_min_eig: f64,
    pub holds: bool,
}

/// Prove ρ(m) < 1 by a Stein matrix and Cholesky (module documentation).
pub fn prove_schur(m: &DMatrix<f64>) -> StabilityProof {
    let fail = StabilityProof {
        p_min_eig: f64::NAN,
        lmi_min_eig: f64::NAN,
        holds: false,
    };
    let n = m.nrows();
    let d = balancing(m);
    let mb = DMatrix::from_fn(n, n, |i, j| m[(i, j)] * d[j] / d[i]);
    // Smith's doubling: P_{2k} = P_k + (Mᵏ)ᵀ P_k Mᵏ, from P_1 = I
    let mut p = DMatrix::<f64>::identity(n, n);
    let mut mk = mb.clone();
    for _ in 0..40 {
        let add = mk.transpose() * &p * &mk;
        let size = add.amax();
        p += &add;
        if !p.iter().all(|x| x.is_finite()) {
            return fail;
        }
        if size <= 1e-15 * p.amax() {
            break;
        }
        mk = &mk * &mk;
    }
    let p = (&p + p.transpose()) * 0.5;
    let gap = &p - mb.transpose() * &p * &mb;
    let gap = (&gap + gap.transpose()) * 0.5;
    StabilityProof {
        p_min_eig: min_eig(&p),
        lmi_min_eig: min_eig(&gap),
        holds: is_positive_definite(&p) && is_positive_definite(&gap),
    }
}

/// Prove `‖C (zI − M)⁻¹ B‖_∞ < γ` through the bilinear map and the bounded-real
/// inequality with feedthrough (module documentation); `None` when it could not be tried
/// (I + M singular, σ_max(D_c) ≥ γ or the Riccati solver failed).
#[allow(non_snake_case)]
pub fn prove_discrete_gain(
    M: &DMatrix<f64>,
    B: &DMatrix<f64>,
    C: &DMatrix<f64>,
    gamma: f64,
) -> Option<BoundedReal> {
    let n = M.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let k = (&id + M).try_inverse()?;
    let ac = &k * (M - &id);
    let s2 = std::f64::consts::SQRT_2;
    let bc = &k * B * s2;
    let cc = C * &k * s2;
    let dc = -(C * &k * B);
    let ny = C.nrows();
    let nw = B.ncols();
    let r = DMatrix::<f64>::identity(nw, nw) * (gamma * gamma) - dc.transpose() * &dc;
    let r_inv = r.clone().cholesky()?.inverse();
    let at = &ac + &bc * &r_inv * dc.transpose() * &cc;
    let rr = &bc * &r_inv * bc.transpose();
    let qq =
        cc.transpose() * (DMatrix::<f64>::identity(ny, ny) + &dc * &r_inv * dc.transpose()) * &cc;
    let rr = (&rr + rr.transpose()) * 0.5;
    let qq = (&qq + qq.transpose()) * 0.5;
    certificate::bounded_real(&at, &rr, &qq)
}

/// `W(t) = ∫₀ᵗ e^{Au} B Bᵀ e^{Aᵀu} du` by doubling from a short interval (every step forward
/// in time, so stiff stable modes cannot overflow): `W(2t) = W(t) + e^{At} W(t) e^{Aᵀt}`.
#[allow(non_snake_case)]
pub fn gramian(A: &DMatrix<f64>, B: &DMatrix<f64>, t: f64) -> Option<DMatrix<f64>> {
    let n = A.nrows();
    let norm = A.amax() * n as f64;
    let mut steps = 0u32;
    let mut h = t;
    while h * norm > 0.05 && steps < 60 {
        h *= 0.5;
        steps += 1;
    }
    // on [0, h]: Van Loan's block exponential, well conditioned for ‖A‖h small
    let mut big = DMatrix::zeros(2 * n, 2 * n);
    big.view_mut((0, 0), (n, n)).copy_from(&(-A * h));
    big.view_mut((0, n), (n, n))
        .copy_from(&(B * B.transpose() * h));
    big.view_mut((n, n), (n, n)).copy_from(&(A.transpose() * h));
    let e = expm(&big)?;
    let f22 = e.view((n, n), (n, n)).into_owned();
    let f12 = e.view((0, n), (n, n)).into_owned();
    let mut w = f22.transpose() * f12;
    let mut phi = f22.transpose();
    for _ in 0..steps {
        w = &w + &phi * &w * phi.transpose();
        phi = &phi * &phi;
    }
    let w = (&w + w.transpose()) * 0.5;
    w.iter().all(|x| x.is_finite()).then_some(w)
}

/// A symmetric positive semidefinite square root (eigenvalues below 0 clipped).
fn psd_sqrt(w: &DMatrix<f64>) -> DMatrix<f64> {
    let e = w.clone().symmetric_eigen();
    let s = e.eigenvalues.map(|x| x.max(0.0).sqrt());
    &e.eigenvectors * DMatrix::from_diagonal(&s) * e.eigenvectors.transpose()
}

/// One certified cell of arrival offsets `[a0, a0 + width]` with q + 1 samples in flight.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub q: usize,
    pub a0: f64,
    pub width: f64,
    /// The small-gain proof; with it P ≻ 0 and the strict inequality, M₂₂(a₀) is Schur
    /// (the bounded-real lemma implies stability), so no separate Stein proof is needed.
    pub gain: BoundedReal,
}

impl Cell {
    /// The delays it covers (s).
    pub fn delays(&self, period: f64) -> (f64, f64) {
        let start = self.q as f64 * period + self.a0;
        (start, start + self.width)
    }
}

/// The outcome of [`certify_delays`].
#[derive(Debug, Clone, PartialEq)]
pub struct DelayCover {
    pub period: f64,
    /// Every delay in [0, tau_max] is proved (s).
    pub tau_max: f64,
    pub cells: Vec<Cell>,
    /// Why the cover stopped before `tau_cap` (`None` when it reached it).
    pub stopped: Option<String>,
}

/// Cells per period tried first; a cell whose proof fails is halved, down to
/// [`MIN_CELLS_PER_PERIOD`] per period.
const CELLS_PER_PERIOD: usize = 8;
const MIN_CELLS_PER_PERIOD: usize = 1024;
/// At most this many cell proofs per cover (each costs a Riccati solution on the lifted
/// state); the cover stops there and says so.
const PROOF_BUDGET: usize = 600;

/// The small-gain proof of one cell (module documentation); `None` when a necessary
/// condition already fails or the proof could not be tried.
fn cell_gain(f: &Flow, l: &Lifted, period: f64, width: f64) -> Option<BoundedReal> {
    let (nx, n) = (f.nx(), f.n);
    let dim = l.m.nrows();
    let start = period - l.a0 - width;
    let w0 = gramian(&f.A, &f.B, width)?;
    let (phi, _) = flow_blocks(f, start.max(0.0))?;
    let w = &phi * w0 * phi.transpose();
    let root = psd_sqrt(&w);
    // 𝔅 = S E_X W^{1/2}: the x rows, and Q_0 = S_y x of them
    let mut b = DMatrix::zeros(dim, nx);
    b.view_mut((0, 0), (nx, nx)).copy_from(&root);
    b.view_mut((nx + n, 0), (n, nx)).copy_from(&(&f.S * &root));
    // w = ŷ − Q_q
    let mut c = DMatrix::zeros(n, dim);
    c.view_mut((0, nx), (n, n)).fill_with_identity();
    let qq = nx + n + l.q * n;
    for i in 0..n {
        c[(i, qq + i)] = -1.0;
    }
    let m22 = l.m22();
    let bq = l.quotient_cols(&b);
    let cq = l.quotient_rows(&c);
    let gamma = 1.0 / width.sqrt();
    // necessary conditions first: the gains at z = 1 and z = −1 (one LU each) below γ
    let k = m22.nrows();
    for z in [1.0, -1.0] {
        let lu =
            crate::linalg::inverse_and_log_det(&(DMatrix::<f64>::identity(k, k) * z - &m22))?.0;
        let g = &cq * (lu * &bq);
        if g.iter().all(|x| x.is_finite())
            && crate::linalg::symmetric_eigenvalues(&(g.transpose() * &g))
                .is_some_and(|e| e.iter().copied().fold(0.0, f64::max).sqrt() >= gamma)
        {
            return None;
        }
    }
    prove_discrete_gain(&m22, &bq, &cq, gamma)
}

/// Prove one cell: `Some` when its small-gain proof holds.
fn prove_cell(f: &Flow, period: f64, q: usize, a0: f64, width: f64) -> Option<Cell> {
    let l = Lifted::new(f, period, q, a0)?;
    let gain = cell_gain(f, &l, period, width)?;
    gain.holds.then_some(Cell { q, a0, width, gain })
}

/// Cover the delays [0, tau_cap] for sampling period `period` (module documentation):
/// every period is split into [`CELLS_PER_PERIOD`] cells proved in parallel; a cell whose
/// proof fails is halved, down to 1/[`MIN_CELLS_PER_PERIOD`] of the period; the cover
/// stops at the first piece that cannot be proved.
pub fn certify_delays(f: &Flow, period: f64, tau_cap: f64) -> DelayCover {
    let mut cells: Vec<Cell> = Vec::new();
    let min_width = period / MIN_CELLS_PER_PERIOD as f64;
    // pending pieces (q, a0, width) in delay order
    let mut pending: std::collections::VecDeque<(usize, f64, f64)> = Default::default();
    let periods = (tau_cap / period - 1e-12).ceil().max(1.0) as usize;
    for q in 0..periods {
        for c in 0..CELLS_PER_PERIOD {
            let w = period / CELLS_PER_PERIOD as f64;
            let a0 = c as f64 * w;
            if q as f64 * period + a0 < tau_cap * (1.0 - 1e-12) {
                pending.push_back((q, a0, w));
            }
        }
    }
    let mut proofs = 0usize;
    let mut stopped = None;
    // proved pieces waiting behind an unproved one, keyed by their exact bits
    let key = |q: usize, a0: f64, w: f64| (q, a0.to_bits(), w.to_bits());
    let mut ahead: std::collections::HashMap<(usize, u64, u64), Cell> = Default::default();
    while !pending.is_empty() {
        // accept the front pieces already proved
        while let Some(&(q, a0, w)) = pending.front() {
            match ahead.remove(&key(q, a0, w)) {
                Some(cell) => {
                    cells.push(cell);
                    pending.pop_front();
                }
                None => break,
            }
        }
        if pending.is_empty() {
            break;
        }
        if proofs >= PROOF_BUDGET {
            stopped = Some(format!("proof budget of {PROOF_BUDGET} cells spent"));
            break;
        }
        let batch: Vec<(usize, f64, f64)> = pending.iter().take(4).copied().collect();
        let results = crate::par::map(&batch, |&(q, a0, w)| prove_cell(f, period, q, a0, w));
        proofs += batch.len();
        // keep the proved prefix; the first failure is split (or ends the cover)
        let mut consumed = 0;
        let mut split = None;
        for (piece, r) in batch.iter().zip(results) {
            match r {
                Some(cell) if split.is_none() => {
                    cells.push(cell);
                    consumed += 1;
                }
                Some(cell) => {
                    ahead.insert(key(piece.0, piece.1, piece.2), cell);
                }
                None => {
                    if split.is_none() {
                        split = Some(*piece);
                    }
                }
            }
        }
        for _ in 0..consumed {
            pending.pop_front();
        }
        if let Some((q, a0, w)) = split {
            pending.pop_front();
            if w * 0.5 < min_width * (1.0 - 1e-9) {
                stopped = Some(format!(
                    "no jitter cell of width >= {:.3e} s proved at delay {:.4} ms",
                    min_width,
                    1e3 * (q as f64 * period + a0)
                ));
                break;
            }
            pending.push_front((q, a0 + 0.5 * w, 0.5 * w));
            pending.push_front((q, a0, 0.5 * w));
        }
    }
    // the covered interval from 0: cells are contiguous by construction
    let tau_max = cells
        .last()
        .map_or(0.0, |c| c.delays(period).1)
        .min(tau_cap);
    DelayCover {
        period,
        tau_max: if stopped.is_none() { tau_cap } else { tau_max },
        cells,
        stopped,
    }
}

/// The continuous loop of the flow reduced as `secondary_error_system` reduces it (for the
/// tests: it must be that function's matrix).
pub fn reduced_continuous(f: &Flow) -> DMatrix<f64> {
    let n = f.n;
    let nx = f.nx();
    let ne = nx - n;
    let q = helmert_basis(n);
    let mut t = DMatrix::zeros(nx, nx - 1);
    t.view_mut((0, 0), (ne, ne)).fill_with_identity();
    t.view_mut((ne, ne), (n, n - 1)).copy_from(&q);
    t.transpose() * f.continuous() * t
}

/// `secondary_error_system`'s matrix for the same design, graph, loads and gains.
pub fn fmu_reduced(
    d: &Design,
    a: &DMatrix<f64>,
    g: &DVector<f64>,
    k: f64,
    k_p: f64,
) -> DMatrix<f64> {
    let sec = SecondaryGains {
        k,
        k_p,
        a: a.clone(),
    };
    secondary_error_system(&d.microgrid, g, &gains(d), &sec).A
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sharing::network::{physical_pairs, Link, Network};

    fn local_design() -> Design {
        let m = crate::test_example("paper-4dg");
        crate::baseline::local_only(&m, &Default::default()).unwrap()
    }

    fn physical(d: &Design) -> DMatrix<f64> {
        let m = &d.microgrid;
        Network::new(
            m.n_dgs(),
            physical_pairs(m)
                .into_iter()
                .map(|(i, j)| Link::new(i, j, 1.0))
                .collect(),
        )
        .adjacency()
    }

    /// With ŷ = y the flow is the FMU crate's continuous secondary loop.
    #[test]
    fn the_flow_with_current_values_is_the_fmu_loop() {
        let d = local_design();
        let a = physical(&d);
        let g = d.microgrid.load_conductance();
        let f = Flow::new(&d, &a, &g, 3.0, 0.4).unwrap();
        let want = fmu_reduced(&d, &a, &g, 3.0, 0.4);
        let got = reduced_continuous(&f);
        assert!(
            (&got - &want).amax() <= 1e-9 * want.amax(),
            "{}",
            (&got - &want).amax()
        );
        // ν is an equilibrium direction of the continuous loop with a unit mean shift
        let r = f.continuous() * &f.nu;
        assert!(r.amax() <= 1e-9 * f.continuous().amax(), "{}", r.amax());
    }

    /// The lifted map against a brute-force simulation of the hybrid system: the same
    /// state after one period, by fine explicit integration of X' = A_h X + B_h ŷ with the
    /// jumps applied by hand.
    #[test]
    fn the_lifted_map_is_one_period_of_the_hybrid_system() {
        let d = local_design();
        let a = physical(&d);
        let g = d.microgrid.load_conductance();
        let f = Flow::new(&d, &a, &g, 2.0, 0.3).unwrap();
        let (period, q, a0) = (0.004, 1usize, 0.0013);
        let l = Lifted::new(&f, period, q, a0).unwrap();
        let (nx, n) = (f.nx(), f.n_dgs());
        let dim = Lifted::dim(&f, q);
        let mut rng = crate::rng::SplitMix64::new(3);
        let xi0: DVector<f64> = DVector::from_fn(dim, |_, _| rng.unit() - 0.5);
        // brute force: x, ŷ, queue
        let mut x = xi0.rows(0, nx).into_owned();
        let mut yh = xi0.rows(nx, n).into_owned();
        let queue: Vec<DVector<f64>> = (0..=q)
            .map(|i| xi0.rows(nx + n + i * n, n).into_owned())
            .collect();
        let steps = 40_000;
        let h = period / steps as f64;
        let mut arrived = false;
        for s in 0..steps {
            let t = s as f64 * h;
            if !arrived && t >= a0 - 1e-15 {
                yh = queue[q].clone();
                arrived = true;
            }
            // RK4 with ŷ held
            let rhs = |x: &DVector<f64>| &f.A * x + &f.B * &yh;
            let k1 = rhs(&x);
            let k2 = rhs(&(&x + &k1 * (h / 2.0)));
            let k3 = rhs(&(&x + &k2 * (h / 2.0)));
            let k4 = rhs(&(&x + &k3 * h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        let mut want = DVector::zeros(dim);
        want.rows_mut(0, nx).copy_from(&x);
        want.rows_mut(nx, n).copy_from(&yh);
        want.rows_mut(nx + n, n).copy_from(&(&f.S * &x));
        for i in 1..=q {
            want.rows_mut(nx + n + i * n, n).copy_from(&queue[i - 1]);
        }
        let got = &l.m * &xi0;
        let err = (&got - &want).amax() / want.amax();
        assert!(err < 1e-7, "relative error {err}");
        // ν is a fixed point of the lifted map
        let fixed = &l.m * &l.nu - &l.nu;
        assert!(fixed.amax() < 1e-9, "{}", fixed.amax());
    }

    /// The Stein proof agrees with the spectral radius, and the discrete gain proof with a
    /// frequency sweep: it holds just above the swept peak and never below it.
    #[test]
    fn discrete_proofs_bracket_computed_values() {
        let mut rng = crate::rng::SplitMix64::new(11);
        let n = 6;
        let raw = DMatrix::from_fn(n, n, |_, _| rng.unit() - 0.5);
        let rho = crate::linalg::eigenvalues(&raw)
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max);
        let stable = &raw * (0.9 / rho);
        let unstable = &raw * (1.05 / rho);
        assert!(prove_schur(&stable).holds);
        assert!(!prove_schur(&unstable).holds);
        let b = DMatrix::from_fn(n, 2, |_, _| rng.unit() - 0.5);
        let c = DMatrix::from_fn(3, n, |_, _| rng.unit() - 0.5);
        let mut peak = 0.0f64;
        for k in 0..20_000 {
            let th = std::f64::consts::PI * k as f64 / 19_999.0;
            let z = nalgebra::Complex::new(th.cos(), th.sin());
            let zi = DMatrix::<nalgebra::Complex<f64>>::identity(n, n) * z
                - stable.map(|x| nalgebra::Complex::new(x, 0.0));
            let g = c.map(|x| nalgebra::Complex::new(x, 0.0))
                * zi.try_inverse().unwrap()
                * b.map(|x| nalgebra::Complex::new(x, 0.0));
            peak = peak.max(g.singular_values()[0]);
        }
        assert!(
            prove_discrete_gain(&stable, &b, &c, peak * 1.01)
                .unwrap()
                .holds
        );
        assert!(!prove_discrete_gain(&stable, &b, &c, peak * 0.99).is_some_and(|p| p.holds));
    }

    /// The Gramian by doubling against a fine quadrature.
    #[test]
    fn gramian_matches_quadrature() {
        let a = DMatrix::from_row_slice(2, 2, &[-3.0, 1.0, 0.0, -400.0]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 2.0]);
        let t = 0.05;
        let w = gramian(&a, &b, t).unwrap();
        let steps = 200_000;
        let h = t / steps as f64;
        let mut want = DMatrix::zeros(2, 2);
        for s in 0..steps {
            let u = (s as f64 + 0.5) * h;
            let e = expm(&(&a * u)).unwrap() * &b;
            want += &e * e.transpose() * h;
        }
        assert!((&w - &want).amax() < 1e-6 * want.amax(), "{w} vs {want}");
    }
}
