//! Dense linear algebra on `faer` (blocked, SIMD chosen at run time, sequential): the
//! kernels every other numeric module of the designer builds on.
//!
//! Uses: nothing of this crate (faer, nalgebra; the FMU crate's matrix exponential). Used
//! by: `freq`, `certificate`, `verify`, `tuning`, `sharing`, `synthesis`.
//!
//! The matrices are of order n = 3N + L (error systems) or 2n (Hamiltonians).
//!
//! * [`balance`]: Parlett–Reinsch balancing `D⁻¹ A D` (D a diagonal of powers of two), a
//!   similarity that keeps the QR iteration accurate when entries span many decades.
//! * [`eigenvalues`] / [`try_eigenvalues`]: faer's real Schur (Francis QR) on the balanced
//!   matrix; [`spectral_abscissa`] and [`max_real_eig`] `= max Re λ(A)`.
//! * [`ComplexLu`]: LU with partial pivoting of `jωI − A`; solves with the matrix or its
//!   adjoint. [`inverse_and_log_det`]: from the real LU with partial pivoting.
//! * [`sigma_max`] of a complex matrix G: `√λ_max` of the Hermitian Gram matrix of G's
//!   smaller side (`G Gᴴ` or `Gᴴ G`) when that side has at most [`GRAM_MAX`] entries,
//!   otherwise Lanczos on `GᴴG` with full reorthogonalisation (a lower bound converging
//!   from below; it stops when the top Ritz value changes by less than 10⁻¹³ relative).
//!   [`top_singular_triplets`]: the triplets near σ_max from the same Gram matrix.
//! * [`symmetric_eigenvalues`], [`min_eig`] (λmin of `(M + Mᵀ)/2`), [`psd_sqrt`], and
//!   [`is_positive_definite`] by Cholesky (a proof up to rounding in the pivots).
//! * [`top_generalised_gram`]: the top eigenpair of the Hermitian pencil `(G Gᴴ, M)` by
//!   Cholesky of M and two triangular solves.
//! * [`riccati`], [`try_riccati`], [`lyapunov`] (submodule `riccati.rs`): the stabilising
//!   solution of `AᵀP + PA + P R P + Q = 0` and of the Lyapunov equation by the matrix sign
//!   function of the [`hamiltonian`], with its imaginary-axis test.
//!
//! * [`product`], [`product_tn`]: `A B` and `Aᵀ B` by faer's blocked product on one
//!   thread (nalgebra's `*` goes to `matrixmultiply`, which at orders 400–1 000 took
//!   1.2–1.6× faer's time, both on one core).
//!
//! nalgebra's own decompositions are unblocked; faer's are used for every operation whose
//! cost grows with n³. Every function reports a failed factorisation (singular matrix,
//! non-finite input) as `None` (or NaN, where documented) rather than panicking.

use faer::linalg::solvers::{DenseSolveCore, PartialPivLu, Solve};
use faer::Mat;
use nalgebra::{Complex, DMatrix, DVector};

mod riccati;
mod symmetric;
pub use riccati::{
    hamiltonian, has_imaginary_axis_eigenvalue, lyapunov, on_imaginary_axis, riccati, try_riccati,
    SignFailure,
};
pub use symmetric::symmetric_inverse_and_log_det;

type C64 = Complex<f64>;

fn to_faer<T: Copy>(m: &DMatrix<T>) -> Mat<T> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}

fn to_nalgebra<T: Copy + nalgebra::Scalar>(m: &Mat<T>) -> DMatrix<T> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}

fn finite(m: &DMatrix<f64>) -> bool {
    m.iter().all(|x| x.is_finite())
}

fn finite_c(m: &DMatrix<Complex<f64>>) -> bool {
    m.iter().all(|z| z.re.is_finite() && z.im.is_finite())
}

/// Diagonal balancing (Parlett–Reinsch): `D⁻¹ A D` with D a diagonal of powers of two that
/// equalise the off-diagonal row and column norms. A similarity transform, so the
/// eigenvalues are those of `A`, and exact in floating point (powers of two); it keeps the
/// QR iteration accurate when the entries span many orders of magnitude (e.g. nanohenry
/// inductances give entries of 1e19 next to 1e-2).
pub fn balance(a: &DMatrix<f64>) -> DMatrix<f64> {
    balance_with_scaling(a).0
}

/// The diagonal D of [`balance`] (powers of two): `balance(A) = D⁻¹ A D`.
pub fn balancing(a: &DMatrix<f64>) -> Vec<f64> {
    balance_with_scaling(a).1
}

/// [`balance`] and its diagonal.
fn balance_with_scaling(a: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let mut a = a.clone();
    let n = a.nrows();
    let mut d = vec![1.0; n];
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
                d[i] *= f;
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
    (a, d)
}

/// Eigenvalues of a real square matrix (balanced first); `None` if the iteration fails or
/// the matrix has a non-finite entry.
pub fn try_eigenvalues(a: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    if a.nrows() == 0 {
        return Some(vec![]);
    }
    if !finite(a) {
        return None;
    }
    let ev = to_faer(&balance(a)).eigenvalues().ok()?;
    let out: Vec<Complex<f64>> = ev.iter().map(|z| Complex::new(z.re, z.im)).collect();
    out.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite())
        .then_some(out)
}

/// Eigenvalues as [`try_eigenvalues`], with NaN entries if that fails (every caller then
/// sees a NaN spectral abscissa).
pub fn eigenvalues(a: &DMatrix<f64>) -> DVector<Complex<f64>> {
    match try_eigenvalues(a) {
        Some(ev) => DVector::from_vec(ev),
        None => DVector::from_element(a.nrows(), Complex::new(f64::NAN, f64::NAN)),
    }
}

/// `max Re λ` of a spectrum (1/s for an error system), NaN if any eigenvalue is NaN
/// (`f64::max` would drop it).
pub fn spectral_abscissa(eig: &[Complex<f64>]) -> f64 {
    if eig.iter().any(|z| z.re.is_nan()) {
        return f64::NAN;
    }
    eig.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)
}

/// A spectral abscissa of a Hurwitz matrix: strictly negative (false for NaN).
pub fn is_hurwitz(abscissa: f64) -> bool {
    abscissa < 0.0
}

/// Largest real part of the eigenvalues of `a` (1/s for an error system); NaN if the
/// eigenvalues could not be computed.
pub fn max_real_eig(a: &DMatrix<f64>) -> f64 {
    spectral_abscissa(eigenvalues(a).as_slice())
}

/// faer's LU factorisation with partial pivoting of a real square matrix; `None` if the
/// matrix is not finite or a pivot is exactly zero (singular).
fn nonsingular_lu(a: &DMatrix<f64>) -> Option<PartialPivLu<f64>> {
    if !finite(a) {
        return None;
    }
    let lu = to_faer(a).partial_piv_lu();
    let u = lu.U();
    (0..u.nrows()).all(|k| u[(k, k)] != 0.0).then_some(lu)
}

/// Inverse of a real square matrix and log |det|; `None` if it is singular or not finite.
pub fn inverse_and_log_det(a: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
    let lu = nonsingular_lu(a)?;
    let u = lu.U();
    let log_det: f64 = (0..u.nrows()).map(|k| u[(k, k)].abs().ln()).sum();
    let inv = to_nalgebra(&lu.inverse());
    (finite(&inv) && log_det.is_finite()).then_some((inv, log_det))
}

/// `exp(m)` as `dcmg_fmu::model::expm::expm` computes it (scaling and squaring, [13/13]
/// Padé), its Padé system solved by faer's blocked LU ([`solve`]): nalgebra's unblocked
/// LU and triangular solves took a third of the time of an exponential of order 2 × 10³
/// (the sharing layer's Gramians at 50 DGs).
pub fn expm(m: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    dcmg_fmu::model::expm::expm_with(m, &|q, p| solve(&q, p))
}

/// `A⁻¹ R A⁻ᵀ` for a real square A (one LU with partial pivoting, two solves); `None` if A
/// is singular or a result is not finite.
pub fn inverse_congruence(a: &DMatrix<f64>, r: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    if !finite(r) {
        return None;
    }
    let lu = nonsingular_lu(a)?;
    let x = lu.solve(to_faer(r));
    let y = to_nalgebra(&lu.solve(x.transpose()));
    finite(&y).then_some(y)
}

/// `A⁻¹ B` for a real square A by LU with partial pivoting; `None` if A is singular or a
/// result is not finite.
pub fn solve(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    if !finite(b) {
        return None;
    }
    let lu = nonsingular_lu(a)?;
    let x = to_nalgebra(&lu.solve(to_faer(b)));
    finite(&x).then_some(x)
}

/// An LU factorisation (partial pivoting) of a complex square matrix.
pub struct ComplexLu {
    lu: faer::linalg::solvers::PartialPivLu<Complex<f64>>,
}

impl ComplexLu {
    /// Factorise `m`; `None` if it is exactly singular or not finite.
    pub fn new(m: DMatrix<Complex<f64>>) -> Option<Self> {
        if !finite_c(&m) {
            return None;
        }
        let lu = to_faer(&m).partial_piv_lu();
        let u = lu.U();
        let singular = (0..u.nrows()).any(|k| {
            let d = u[(k, k)].norm();
            d == 0.0 || !d.is_finite()
        });
        (!singular).then_some(Self { lu })
    }

    fn checked(x: Mat<Complex<f64>>) -> Option<DMatrix<Complex<f64>>> {
        let x = to_nalgebra(&x);
        finite_c(&x).then_some(x)
    }

    /// `M⁻¹ B`.
    pub fn solve(&self, b: &DMatrix<Complex<f64>>) -> Option<DMatrix<Complex<f64>>> {
        Self::checked(self.lu.solve(to_faer(b)))
    }

    /// `M⁻ᴴ B`.
    pub fn solve_adjoint(&self, b: &DMatrix<Complex<f64>>) -> Option<DMatrix<Complex<f64>>> {
        Self::checked(self.lu.solve_adjoint(to_faer(b)))
    }

    /// `M⁻ᴴ b` for one vector.
    pub fn solve_adjoint_vector(&self, b: &DVector<Complex<f64>>) -> Option<DVector<Complex<f64>>> {
        let m = DMatrix::from_column_slice(b.len(), 1, b.as_slice());
        self.solve_adjoint(&m)
            .map(|x| DVector::from_column_slice(x.as_slice()))
    }
}

/// Largest side of G for which [`sigma_max`] uses the Gram matrix.
pub const GRAM_MAX: usize = 128;

/// σ_max of a complex matrix: from the Gram matrix of its smaller side when that side has
/// at most [`GRAM_MAX`] entries, by Lanczos otherwise (see the module documentation).
pub fn sigma_max(g: &DMatrix<Complex<f64>>) -> f64 {
    if g.nrows().min(g.ncols()) <= GRAM_MAX {
        gram_sigma_max(g)
    } else {
        lanczos_sigma_max(g)
    }
}

/// σ_max of a complex matrix from the Hermitian Gram matrix of its smaller side
/// (`λ_max(G Gᴴ)` or `λ_max(Gᴴ G)`), accurate to rounding relative to σ_max.
fn gram_sigma_max(g: &DMatrix<Complex<f64>>) -> f64 {
    if g.is_empty() {
        return 0.0;
    }
    let f = to_faer(g);
    let gram = if g.nrows() <= g.ncols() {
        &f * f.adjoint()
    } else {
        f.adjoint() * &f
    };
    match gram.self_adjoint_eigenvalues(faer::Side::Lower) {
        Ok(ev) => ev.iter().copied().fold(0.0f64, f64::max).sqrt(),
        Err(_) => f64::INFINITY,
    }
}

/// σ_max by Lanczos on `GᴴG` (full reorthogonalisation, faer products), from a fixed
/// start vector. The top Ritz value is checked every few steps.
fn lanczos_sigma_max(g: &DMatrix<C64>) -> f64 {
    let (p, m) = (g.nrows(), g.ncols());
    let gf = Mat::<C64>::from_fn(p, m, |i, j| g[(i, j)]);
    let steps = m.min(150);
    let mut seed = 0x9E37_79B9_7F4A_7C15_u64;
    let mut q: Vec<Mat<C64>> = Vec::with_capacity(steps + 1);
    let v0 = Mat::<C64>::from_fn(m, 1, |_, _| {
        seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        C64::new(1.0 + ((seed >> 11) as f64 / (1u64 << 53) as f64), 0.0)
    });
    let norm = v0.norm_l2();
    if norm == 0.0 {
        return 0.0;
    }
    q.push(v0 * faer::Scale(C64::new(1.0 / norm, 0.0)));
    let (mut alpha, mut beta) = (Vec::<f64>::new(), Vec::<f64>::new());
    let mut last = 0.0f64;
    let dot = |x: &Mat<C64>, y: &Mat<C64>| -> C64 {
        (0..x.nrows()).map(|i| x[(i, 0)].conj() * y[(i, 0)]).sum()
    };
    let ritz = |alpha: &[f64], beta: &[f64]| -> f64 {
        let kk = alpha.len();
        let t = DMatrix::<f64>::from_fn(kk, kk, |i, j| {
            if i == j {
                alpha[i]
            } else if i + 1 == j {
                beta[i]
            } else if j + 1 == i {
                beta[j]
            } else {
                0.0
            }
        });
        t.symmetric_eigenvalues().max()
    };
    for k in 0..steps {
        let gv = &gf * &q[k];
        let mut w = gf.adjoint() * &gv;
        alpha.push(dot(&q[k], &w).re);
        for _pass in 0..2 {
            for qj in &q {
                let h = dot(qj, &w);
                w -= qj * faer::Scale(h);
            }
        }
        let b = w.norm_l2();
        let done = k + 1 == steps || b <= 1e-14 * last.abs().max(1e-300);
        if done || k % 4 == 3 {
            let top = ritz(&alpha, &beta);
            if !top.is_finite() {
                return f64::INFINITY;
            }
            let converged = (top - last).abs() <= 1e-13 * top.abs();
            last = top;
            if converged || done {
                break;
            }
        }
        beta.push(b);
        q.push(w * faer::Scale(C64::new(1.0 / b, 0.0)));
    }
    last.max(0.0).sqrt()
}

/// Eigenvalues of a real symmetric matrix (its lower triangle is read), ascending;
/// `None` if the matrix is not finite or the iteration fails.
pub fn symmetric_eigenvalues(m: &DMatrix<f64>) -> Option<Vec<f64>> {
    if !finite(m) {
        return None;
    }
    to_faer(m).self_adjoint_eigenvalues(faer::Side::Lower).ok()
}

/// The positive semidefinite square root `U diag(√max(λ, 0)) Uᵀ` of the symmetric part of
/// a real square matrix (faer's symmetric eigendecomposition); `None` if it fails or a
/// result is not finite.
pub fn psd_sqrt(m: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let sym = (m + m.transpose()) * 0.5;
    if !finite(&sym) {
        return None;
    }
    let evd = to_faer(&sym).self_adjoint_eigen(faer::Side::Lower).ok()?;
    let (u, s) = (evd.U(), evd.S());
    let n = sym.nrows();
    let scaled = Mat::<f64>::from_fn(n, n, |i, j| u[(i, j)] * s[j].max(0.0).sqrt());
    let mut root = Mat::<f64>::zeros(n, n);
    faer::linalg::matmul::matmul(
        root.as_mut(),
        faer::Accum::Replace,
        scaled.as_ref(),
        u.transpose(),
        1.0,
        faer::Par::Seq,
    );
    let root = to_nalgebra(&root);
    finite(&root).then_some(root)
}

/// A view of nalgebra's column-major storage as a faer matrix (no copy).
fn view(a: &DMatrix<f64>) -> faer::MatRef<'_, f64> {
    faer::MatRef::from_column_major_slice(a.as_slice(), a.nrows(), a.ncols())
}

/// `a b` of two faer views into a new nalgebra matrix, sequential; panics on mismatched
/// shapes, as nalgebra's `*` does.
fn faer_product(a: faer::MatRef<'_, f64>, b: faer::MatRef<'_, f64>) -> DMatrix<f64> {
    assert_eq!(a.ncols(), b.nrows(), "product: shapes do not match");
    let mut c = DMatrix::<f64>::zeros(a.nrows(), b.ncols());
    faer::linalg::matmul::matmul(
        faer::MatMut::from_column_major_slice_mut(c.as_mut_slice(), a.nrows(), b.ncols()),
        faer::Accum::Replace,
        a,
        b,
        1.0,
        faer::Par::Seq,
    );
    c
}

/// `A B` by faer's product, sequential (module documentation).
pub fn product(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    faer_product(view(a), view(b))
}

/// `Aᵀ B` by faer's product, sequential, without forming Aᵀ.
pub fn product_tn(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    faer_product(view(a).transpose(), view(b))
}

/// Whether the Cholesky factorisation of a real symmetric matrix (lower triangle) exists
/// with positive pivots: a proof of positive definiteness up to rounding in the pivots.
pub fn cholesky_succeeds(m: &DMatrix<f64>) -> bool {
    finite(m) && to_faer(m).llt(faer::Side::Lower).is_ok()
}

/// The lower Cholesky factor L (M = L Lᵀ) of a real symmetric positive definite matrix
/// (lower triangle read); `None` if the factorisation fails.
pub fn cholesky_factor(m: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    if !finite(m) {
        return None;
    }
    let llt = to_faer(m).llt(faer::Side::Lower).ok()?;
    Some(to_nalgebra(&llt.L().to_owned()))
}

/// λmin of the symmetric part `(M + Mᵀ)/2`; NaN if it cannot be computed.
pub fn min_eig(m: &DMatrix<f64>) -> f64 {
    let sym = (m + m.transpose()) * 0.5;
    symmetric_eigenvalues(&sym)
        .and_then(|ev| ev.into_iter().reduce(f64::min))
        .unwrap_or(f64::NAN)
}

/// Cholesky-proved positive definiteness of the symmetric part `(M + Mᵀ)/2`.
pub fn is_positive_definite(m: &DMatrix<f64>) -> bool {
    let sym = (m + m.transpose()) * 0.5;
    cholesky_succeeds(&sym)
}

/// Least-squares solution of `A X = B` (A tall, full column rank) by Householder QR;
/// `None` if the result is not finite.
pub fn least_squares(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    use faer::linalg::solvers::SolveLstsq;
    if !(finite(a) && finite(b)) {
        return None;
    }
    let x = to_nalgebra(&to_faer(a).qr().solve_lstsq(to_faer(b)));
    finite(&x).then_some(x)
}

/// `A B` for complex matrices (nalgebra's complex product is a plain triple loop).
pub fn mul_c(a: &DMatrix<Complex<f64>>, b: &DMatrix<Complex<f64>>) -> DMatrix<Complex<f64>> {
    to_nalgebra(&(to_faer(a) * to_faer(b)))
}

/// A singular triplet `(σ, u, v)` with `G v = σ u`, `Gᴴ u = σ v`.
pub type Triplet = (f64, DVector<Complex<f64>>, DVector<Complex<f64>>);

/// The singular triplets of G whose σ is within `rel` of σ_max, largest first, from the
/// eigen-decomposition of the Hermitian Gram matrix of G's smaller side: for `G Gᴴ =
/// U Σ² Uᴴ` the right vectors are `v = Gᴴ u / σ` (and symmetrically for `Gᴴ G`).
pub fn top_singular_triplets(g: &DMatrix<Complex<f64>>, rel: f64) -> Vec<Triplet> {
    if g.is_empty() {
        return vec![];
    }
    let f = to_faer(g);
    let wide = g.nrows() <= g.ncols();
    let gram = if wide {
        &f * f.adjoint()
    } else {
        f.adjoint() * &f
    };
    let Ok(evd) = gram.self_adjoint_eigen(faer::Side::Lower) else {
        return vec![];
    };
    let k = gram.nrows();
    let lam: Vec<f64> = (0..k).map(|i| evd.S()[i].re.max(0.0)).collect();
    let top = lam.iter().copied().fold(0.0f64, f64::max);
    if !(top.is_finite() && top > 0.0) {
        return vec![];
    }
    let smax = top.sqrt();
    let mut order: Vec<usize> = (0..k)
        .filter(|&i| lam[i].sqrt() >= (1.0 - rel) * smax)
        .collect();
    order.sort_by(|&p, &q| lam[q].total_cmp(&lam[p]));
    let u_all = evd.U();
    order
        .into_iter()
        .map(|i| {
            let sigma = lam[i].sqrt();
            let w = DVector::from_fn(k, |r, _| u_all[(r, i)]);
            let other = if wide { g.adjoint() * &w } else { g * &w } / Complex::new(sigma, 0.0);
            if wide {
                (sigma, w, other)
            } else {
                (sigma, other, w)
            }
        })
        .collect()
}

/// The largest eigenvalue λ of the Hermitian pencil `(G Gᴴ, M)`, `G Gᴴ v = λ M v`, with M
/// Hermitian positive definite, and (if `vector`) its eigenvector normalised to
/// `vᴴ M v = 1`. By Cholesky `M = L Lᴴ`: λ is the top eigenvalue of `K Kᴴ` with
/// `K = L⁻¹ G`, and `v = L⁻ᴴ u` for its eigenvector u. `None` if M is not positive
/// definite (its Cholesky factorisation fails) or an input is not finite.
pub fn top_generalised_gram(
    g: &DMatrix<C64>,
    m: &DMatrix<C64>,
    vector: bool,
) -> Option<(f64, Option<DVector<C64>>)> {
    use faer::linalg::triangular_solve::{
        solve_lower_triangular_in_place, solve_upper_triangular_in_place,
    };
    if !(finite_c(g) && finite_c(m)) || g.nrows() != m.nrows() {
        return None;
    }
    let llt = to_faer(m).llt(faer::Side::Lower).ok()?;
    let l = llt.L();
    let mut k = to_faer(g);
    solve_lower_triangular_in_place(l, k.as_mut(), faer::Par::Seq);
    let gram = &k * k.adjoint();
    if !vector {
        let ev = gram.self_adjoint_eigenvalues(faer::Side::Lower).ok()?;
        let top = ev.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        return top.is_finite().then_some((top, None));
    }
    let evd = gram.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let n = gram.nrows();
    let (mut top, mut at) = (f64::NEG_INFINITY, 0);
    for i in 0..n {
        let lam = evd.S()[i].re;
        if lam > top {
            top = lam;
            at = i;
        }
    }
    let mut v = Mat::<C64>::from_fn(n, 1, |r, _| evd.U()[(r, at)]);
    solve_upper_triangular_in_place(l.adjoint(), v.as_mut(), faer::Par::Seq);
    let v = DVector::from_fn(n, |r, _| v[(r, 0)]);
    (top.is_finite() && v.iter().all(|z| z.re.is_finite() && z.im.is_finite()))
        .then_some((top, Some(v)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// faer's products equal nalgebra's on rectangular shapes (to rounding).
    #[test]
    fn the_products_are_nalgebras() {
        let a = DMatrix::from_fn(37, 23, |i, j| ((i * 7 + j * 13) % 17) as f64 * 0.3 - 2.1);
        let b = DMatrix::from_fn(23, 41, |i, j| ((i * 3 + j * 5) % 11) as f64 * 0.7 - 3.3);
        let c = DMatrix::from_fn(37, 41, |i, j| (i as f64 - j as f64 * 0.5).sin());
        let close = |x: &DMatrix<f64>, y: &DMatrix<f64>| {
            x.shape() == y.shape() && (x - y).amax() <= 1e-12 * (1.0 + y.amax())
        };
        assert!(close(&product(&a, &b), &(&a * &b)));
        assert!(close(&product_tn(&a, &c), &(a.transpose() * &c)));
        assert!(close(&product_tn(&c, &a), &(c.transpose() * &a)));
    }

    pub(super) fn pseudo_random(n: usize, m: usize, seed: u64) -> DMatrix<f64> {
        let mut s = seed;
        DMatrix::from_fn(n, m, |_, _| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        })
    }

    #[test]
    fn inverse_congruence_is_the_explicit_product() {
        let a = pseudo_random(11, 11, 4) + DMatrix::<f64>::identity(11, 11) * 3.0;
        let g = pseudo_random(11, 11, 6);
        let r = &g * g.transpose();
        let inv = a.clone().try_inverse().unwrap();
        let expected = &inv * &r * inv.transpose();
        let y = inverse_congruence(&a, &r).unwrap();
        assert!((&y - &expected).amax() <= 1e-12 * expected.amax());
        assert!(inverse_congruence(&DMatrix::zeros(3, 3), &DMatrix::identity(3, 3)).is_none());
    }

    /// The root of a PSD matrix squares back to it; a negative direction is clipped to 0.
    #[test]
    fn psd_sqrt_squares_back_and_clips() {
        let g = pseudo_random(9, 5, 8);
        let w = &g * g.transpose(); // PSD of rank 5
        let r = psd_sqrt(&w).unwrap();
        assert!((&r * &r - &w).amax() < 1e-12 * w.amax());
        assert!((&r - r.transpose()).amax() < 1e-14);
        assert!(min_eig(&r) > -1e-12);
        // an indefinite diagonal: diag(4, −1) → diag(2, 0)
        let d = DMatrix::from_row_slice(2, 2, &[4.0, 0.0, 0.0, -1.0]);
        let r = psd_sqrt(&d).unwrap();
        assert!((r[(0, 0)] - 2.0).abs() < 1e-15 && r[(1, 1)].abs() < 1e-15);
    }

    #[test]
    fn eigenvalues_agree_with_the_characteristic_data() {
        // trace and determinant are similarity invariants: Σλ = tr A, Πλ = det A
        let a = pseudo_random(12, 12, 3);
        let ev = try_eigenvalues(&a).unwrap();
        let sum: Complex<f64> = ev.iter().sum();
        let prod: Complex<f64> = ev.iter().product();
        assert!((sum.re - a.trace()).abs() < 1e-12 && sum.im.abs() < 1e-12);
        assert!((prod.re - a.determinant()).abs() < 1e-12 * a.determinant().abs().max(1.0));
        // a companion-like matrix with known eigenvalues 1..6
        let d = DMatrix::from_diagonal(&DVector::from_fn(6, |i, _| (i + 1) as f64));
        let t = pseudo_random(6, 6, 4) + DMatrix::identity(6, 6) * 3.0;
        let a = &t * d * t.clone().try_inverse().unwrap();
        let mut re: Vec<f64> = try_eigenvalues(&a).unwrap().iter().map(|z| z.re).collect();
        re.sort_by(f64::total_cmp);
        for (k, r) in re.iter().enumerate() {
            assert!((r - (k + 1) as f64).abs() < 1e-9, "{re:?}");
        }
    }

    #[test]
    fn non_finite_input_is_refused() {
        let mut a = DMatrix::identity(3, 3);
        a[(1, 2)] = f64::NAN;
        assert!(try_eigenvalues(&a).is_none());
        assert!(inverse_and_log_det(&a).is_none());
        assert!(inverse_and_log_det(&DMatrix::zeros(3, 3)).is_none());
    }

    #[test]
    fn complex_lu_solves_both_ways() {
        let n = 9;
        let m = pseudo_random(n, n, 5).zip_map(&pseudo_random(n, n, 6), Complex::new);
        let b = pseudo_random(n, 2, 7).map(|x| Complex::new(x, 0.5 * x));
        let lu = ComplexLu::new(m.clone()).unwrap();
        let x = lu.solve(&b).unwrap();
        let y = lu.solve_adjoint(&b).unwrap();
        let r1 = (&m * x - &b).iter().map(|z| z.norm()).fold(0.0, f64::max);
        let r2 = (m.adjoint() * y - &b)
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max);
        assert!(r1 < 1e-12 && r2 < 1e-12, "{r1} {r2}");
        assert!(ComplexLu::new(DMatrix::zeros(3, 3)).is_none());
    }

    #[test]
    fn singular_triplets_satisfy_their_equations() {
        for (p, q) in [(3, 7), (7, 3)] {
            let g = pseudo_random(p, q, 10).zip_map(&pseudo_random(p, q, 11), Complex::new);
            let t = top_singular_triplets(&g, 1.0);
            assert_eq!(t.len(), p.min(q));
            let svd = g.singular_values();
            for (sigma, u, v) in &t {
                let r1 = (&g * v - u * Complex::new(*sigma, 0.0)).norm();
                let r2 = (g.adjoint() * u - v * Complex::new(*sigma, 0.0)).norm();
                assert!(r1 < 1e-12 && r2 < 1e-12 && (u.norm() - 1.0).abs() < 1e-12);
                assert!(svd.iter().any(|s| (s - sigma).abs() < 1e-12));
            }
            assert!((t[0].0 - svd.max()).abs() < 1e-12);
            assert_eq!(top_singular_triplets(&g, 0.0).len(), 1);
            let prod = mul_c(&g, &g.adjoint());
            assert!((prod - &g * g.adjoint()).iter().all(|z| z.norm() < 1e-13));
        }
    }

    #[test]
    fn sigma_max_matches_the_svd() {
        for (p, q) in [(3, 7), (7, 3), (5, 5)] {
            let g = pseudo_random(p, q, 8).zip_map(&pseudo_random(p, q, 9), Complex::new);
            let svd = g.singular_values().max();
            assert!((gram_sigma_max(&g) - svd).abs() < 1e-12 * svd);
        }
    }

    #[test]
    fn symmetric_kernels_agree_with_nalgebra() {
        let b = pseudo_random(8, 8, 12);
        let s = &b + b.transpose();
        let mut ours = symmetric_eigenvalues(&s).unwrap();
        let mut theirs: Vec<f64> = s.symmetric_eigenvalues().iter().copied().collect();
        ours.sort_by(f64::total_cmp);
        theirs.sort_by(f64::total_cmp);
        for (x, y) in ours.iter().zip(&theirs) {
            assert!((x - y).abs() < 1e-12);
        }
        let lmin = ours[0];
        let pd = &s + DMatrix::identity(8, 8) * (1e-3 - lmin);
        let not_pd = &s + DMatrix::identity(8, 8) * (-1e-3 - lmin);
        assert!(cholesky_succeeds(&pd) && !cholesky_succeeds(&not_pd));
        // least squares: an exactly consistent tall system is solved exactly
        let a = pseudo_random(10, 4, 13);
        let x = pseudo_random(4, 2, 14);
        let got = least_squares(&a, &(&a * &x)).unwrap();
        assert!((got - x).amax() < 1e-12);
    }

    #[test]
    fn lanczos_agrees_with_the_svd() {
        let mut s = 7u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let g = DMatrix::<C64>::from_fn(150, 140, |_, _| C64::new(rnd(), rnd()));
        let svd = g.singular_values().max();
        let l = lanczos_sigma_max(&g);
        assert!((l - svd).abs() <= 1e-10 * svd, "{l} vs {svd}");
    }
}
