//! The inverse of a symmetric indefinite matrix, with the logarithm of its |determinant|,
//! at about two thirds of the cost of an LU inverse.
//!
//! Bunch–Kaufman with rook pivoting (faer): `W = Pᵀ L B Lᵀ P`, L unit lower triangular,
//! B block diagonal with 1×1 and 2×2 blocks, P a permutation (rook pivoting keeps
//! `|l_ij|` below 1/α ≈ 1.56, so the inverse of L is as accurate as the factorisation).
//! Then `W⁻¹ = Pᵀ K P` with `K = L⁻ᵀ B⁻¹ L⁻¹` and `log|det W| = Σ log|det B_k|`.
//!
//! K is symmetric, so only its lower triangle is formed, from `Y = B⁻¹ L⁻¹`: `K_rc =
//! Σ_k (L⁻¹)_kr Y_kc` with `(L⁻¹)_kr ≠ 0` only for k ≥ r ≥ c, so the lower triangle needs
//! Y only on and below its diagonal (a 2×2 block of B puts one entry of Y just above the
//! diagonal, which it never reads). Flops: n³/3 (factorisation) + n³/3 (L⁻¹) + n³/3
//! (the triangular product) against 2n³ for an LU inverse; measured 1.3–1.5× faster at
//! orders 700–2200 (faer's own `Lblt::inverse` solves against the identity and gains
//! little).
//!
//! Used by the Hamiltonian sign iteration of [`super::riccati`], whose iterates `J Z`
//! are symmetric.

use super::{finite, to_faer};
use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::lblt::factor::{
    cholesky_in_place, cholesky_in_place_scratch, LbltParams, PivotingStrategy,
};
use faer::linalg::matmul::triangular::{matmul, BlockStructure};
use faer::linalg::triangular_inverse::invert_unit_lower_triangular;
use faer::{Accum, Auto, Mat, Par};
use nalgebra::DMatrix;

/// `(W⁻¹, log|det W|)` for a real symmetric W (module documentation; its lower triangle is
/// read); `None` if W is singular or not finite or a result is not finite.
pub fn symmetric_inverse_and_log_det(w: &DMatrix<f64>) -> Option<(DMatrix<f64>, f64)> {
    if !finite(w) || w.nrows() != w.ncols() {
        return None;
    }
    let n = w.nrows();
    let mut l = to_faer(w);
    let mut subdiag = Diag::<f64>::zeros(n);
    let (mut fwd, mut bwd) = (vec![0usize; n], vec![0usize; n]);
    let params = LbltParams {
        pivoting: PivotingStrategy::Rook,
        ..Auto::<f64>::auto()
    };
    let mut mem = MemBuffer::new(cholesky_in_place_scratch::<usize, f64>(
        n,
        Par::Seq,
        params.into(),
    ));
    cholesky_in_place(
        l.as_mut(),
        subdiag.as_mut(),
        &mut fwd,
        &mut bwd,
        Par::Seq,
        MemStack::new(&mut mem),
        params.into(),
    );
    // B's blocks: log|det|, and the rows of Y = B⁻¹ L⁻¹ they give
    let diag: Vec<f64> = (0..n).map(|i| l[(i, i)]).collect();
    let mut linv = Mat::<f64>::zeros(n, n);
    invert_unit_lower_triangular(linv.as_mut(), l.as_ref(), Par::Seq);
    for i in 0..n {
        linv[(i, i)] = 1.0; // the unit diagonal, which the inversion leaves unwritten
    }
    let mut y = linv.clone();
    let mut log_det = 0.0;
    let mut i = 0;
    while i < n {
        let s = subdiag[i];
        if s == 0.0 || i + 1 == n {
            let d = diag[i];
            if d == 0.0 {
                return None;
            }
            log_det += d.abs().ln();
            for c in 0..=i {
                y[(i, c)] /= d;
            }
            i += 1;
        } else {
            let (a, b) = (diag[i], diag[i + 1]);
            let det = a * b - s * s;
            if det == 0.0 || !det.is_finite() {
                return None;
            }
            log_det += det.abs().ln();
            // [a s; s b]⁻¹ = [b −s; −s a] / det, on rows i, i + 1 (columns ≤ i + 1)
            for c in 0..=i + 1 {
                let (u, v) = (linv[(i, c)], linv[(i + 1, c)]);
                y[(i, c)] = (b * u - s * v) / det;
                y[(i + 1, c)] = (a * v - s * u) / det;
            }
            i += 2;
        }
    }
    // the lower triangle of K = L⁻ᵀ Y (Y's entry above the diagonal is not read)
    let mut k = Mat::<f64>::zeros(n, n);
    matmul(
        k.as_mut(),
        BlockStructure::TriangularLower,
        Accum::Replace,
        linv.transpose(),
        BlockStructure::UnitTriangularUpper,
        y.as_ref(),
        BlockStructure::TriangularLower,
        1.0,
        Par::Seq,
    );
    // W⁻¹_ij = K[bwd_i, bwd_j], K symmetric (lower triangle stored)
    let kl = |r: usize, c: usize| if r >= c { k[(r, c)] } else { k[(c, r)] };
    let inv = DMatrix::from_fn(n, n, |i, j| kl(bwd[i], bwd[j]));
    (finite(&inv) && log_det.is_finite()).then_some((inv, log_det))
}

#[cfg(test)]
mod tests {
    use super::super::inverse_and_log_det;
    use super::super::tests::pseudo_random;
    use super::*;

    fn symmetric(n: usize, seed: u64) -> DMatrix<f64> {
        let a = pseudo_random(n, n, seed);
        (&a + a.transpose()) * 0.5
    }

    /// Against the LU inverse, on matrices whose pivots are 1×1 and on a Hamiltonian-like
    /// `[−Q −Aᵀ; −A −R]` with zero diagonal blocks, which forces 2×2 pivots.
    #[test]
    fn the_symmetric_inverse_is_the_lu_inverse() {
        let n = 70;
        let a = pseudo_random(n, n, 7);
        let mut jh = DMatrix::zeros(2 * n, 2 * n);
        jh.view_mut((0, n), (n, n)).copy_from(&(-a.transpose()));
        jh.view_mut((n, 0), (n, n)).copy_from(&(-&a));
        for w in [symmetric(90, 3), symmetric(1, 5), jh] {
            let (inv, log_det) = symmetric_inverse_and_log_det(&w).expect("nonsingular");
            let (lu_inv, lu_log_det) = inverse_and_log_det(&w).expect("nonsingular");
            let scale = lu_inv.amax();
            assert!(
                (&inv - &lu_inv).amax() <= 1e-10 * scale,
                "{}",
                (&inv - &lu_inv).amax()
            );
            assert!((log_det - lu_log_det).abs() <= 1e-9 * lu_log_det.abs().max(1.0));
            let eye = DMatrix::<f64>::identity(w.nrows(), w.nrows());
            assert!((&w * &inv - eye).amax() <= 1e-9);
        }
    }

    /// A zero diagonal admits no 1×1 pivot: the one 2×2 block is the whole matrix.
    #[test]
    fn a_two_by_two_pivot_inverts_its_block() {
        let w = DMatrix::from_row_slice(2, 2, &[0.0, 2.0, 2.0, 0.0]);
        let (inv, log_det) = symmetric_inverse_and_log_det(&w).expect("nonsingular");
        assert_eq!(inv, DMatrix::from_row_slice(2, 2, &[0.0, 0.5, 0.5, 0.0]));
        assert!((log_det - 4f64.ln()).abs() <= 1e-15);
    }

    #[test]
    fn singular_or_non_finite_input_has_no_inverse() {
        let mut w = symmetric(6, 9);
        for j in 0..6 {
            w[(0, j)] = 0.0;
            w[(j, 0)] = 0.0;
        }
        assert!(symmetric_inverse_and_log_det(&w).is_none());
        let mut w = symmetric(6, 9);
        w[(2, 2)] = f64::NAN;
        assert!(symmetric_inverse_and_log_det(&w).is_none());
    }
}
