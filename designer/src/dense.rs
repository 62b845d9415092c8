//! Dense kernels on `faer` (pure Rust, blocked, SIMD chosen at run time, sequential).
//!
//! The verification and the certified search spend nearly all their time in three dense
//! operations on matrices of order n = 3N + L (2n for Hamiltonians): the eigenvalues of a
//! real nonsymmetric matrix, LU solves of complex matrices `jωI − A`, and inverses inside
//! the matrix-sign iteration. nalgebra's own decompositions are unblocked, and its real
//! Schur iteration was seen not to converge in five minutes on a 200×200 matrix. The system
//! OpenBLAS was tried first: on these virtual machines it picks its generic "Prescott"
//! kernels (the CPU model is not recognised) and its threads spend half the time in
//! `sched_yield` next to another busy process; `faer` detects AVX2/FMA itself.
//!
//! * [`eigenvalues`]: faer's real Schur (Francis QR) on the Parlett–Reinsch balanced
//!   matrix ([`crate::certificate::balance`]).
//! * [`ComplexLu`]: LU with partial pivoting; solves with the matrix or its adjoint.
//! * [`inverse_and_log_det`]: from the real LU with partial pivoting.
//!
//! Every function reports a failed factorisation (singular matrix, non-finite input) as
//! `None` rather than panicking.

use faer::linalg::solvers::{DenseSolveCore, Solve};
use faer::Mat;
use nalgebra::{Complex, DMatrix, DVector};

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

/// Eigenvalues of a real square matrix (balanced first); `None` if the iteration fails or
/// the matrix has a non-finite entry.
pub fn eigenvalues(a: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    if a.nrows() == 0 {
        return Some(vec![]);
    }
    if !finite(a) {
        return None;
    }
    let ev = to_faer(&crate::certificate::balance(a))
        .eigenvalues()
        .ok()?;
    let out: Vec<Complex<f64>> = ev.iter().map(|z| Complex::new(z.re, z.im)).collect();
    out.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite())
        .then_some(out)
}

/// Inverse of a real square matrix and log |det|; `None` if it is singular or not finite.
pub fn inverse_and_log_det(a: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
    if !finite(a) {
        return None;
    }
    let lu = to_faer(a).partial_piv_lu();
    let u = lu.U();
    let mut log_det = 0.0;
    for k in 0..u.nrows() {
        let d = u[(k, k)].abs();
        if d == 0.0 {
            return None;
        }
        log_det += d.ln();
    }
    let inv = to_nalgebra(&lu.inverse());
    (finite(&inv) && log_det.is_finite()).then_some((inv, log_det))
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

/// σ_max of a complex matrix from the Hermitian Gram matrix of its smaller side
/// (`λ_max(G Gᴴ)` or `λ_max(Gᴴ G)`), accurate to rounding relative to σ_max.
pub fn sigma_max(g: &DMatrix<Complex<f64>>) -> f64 {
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

/// Eigenvalues of a real symmetric matrix (its lower triangle is read), ascending;
/// `None` if the matrix is not finite or the iteration fails.
pub fn symmetric_eigenvalues(m: &DMatrix<f64>) -> Option<Vec<f64>> {
    if !finite(m) {
        return None;
    }
    to_faer(m).self_adjoint_eigenvalues(faer::Side::Lower).ok()
}

/// Whether the Cholesky factorisation of a real symmetric matrix (lower triangle) exists
/// with positive pivots: a proof of positive definiteness up to rounding in the pivots.
pub fn cholesky_succeeds(m: &DMatrix<f64>) -> bool {
    finite(m) && to_faer(m).llt(faer::Side::Lower).is_ok()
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

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo_random(n: usize, m: usize, seed: u64) -> DMatrix<f64> {
        let mut s = seed;
        DMatrix::from_fn(n, m, |_, _| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        })
    }

    #[test]
    fn eigenvalues_agree_with_the_characteristic_data() {
        // trace and determinant are similarity invariants: Σλ = tr A, Πλ = det A
        let a = pseudo_random(12, 12, 3);
        let ev = eigenvalues(&a).unwrap();
        let sum: Complex<f64> = ev.iter().sum();
        let prod: Complex<f64> = ev.iter().product();
        assert!((sum.re - a.trace()).abs() < 1e-12 && sum.im.abs() < 1e-12);
        assert!((prod.re - a.determinant()).abs() < 1e-12 * a.determinant().abs().max(1.0));
        // a companion-like matrix with known eigenvalues 1..6
        let d = DMatrix::from_diagonal(&DVector::from_fn(6, |i, _| (i + 1) as f64));
        let t = pseudo_random(6, 6, 4) + DMatrix::identity(6, 6) * 3.0;
        let a = &t * d * t.clone().try_inverse().unwrap();
        let mut re: Vec<f64> = eigenvalues(&a).unwrap().iter().map(|z| z.re).collect();
        re.sort_by(f64::total_cmp);
        for (k, r) in re.iter().enumerate() {
            assert!((r - (k + 1) as f64).abs() < 1e-9, "{re:?}");
        }
    }

    #[test]
    fn non_finite_input_is_refused() {
        let mut a = DMatrix::identity(3, 3);
        a[(1, 2)] = f64::NAN;
        assert!(eigenvalues(&a).is_none());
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
            assert!((sigma_max(&g) - svd).abs() < 1e-12 * svd);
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
}
