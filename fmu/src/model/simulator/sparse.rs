//! The adaptive path's closed-loop matrix ([`LoopMatrix`]): A dense (for the limits'
//! model, which reads its rows) and by compressed rows (for the right-hand side).
//!
//! The adaptive integrator evaluates `x' = A x + c` six times per accepted substep, and a
//! loop that rings or collapses near V_th of its constant-power loads takes many substeps
//! per communication step: the right-hand side is then the whole cost of a run. A is
//! sparse: a DG's rows couple its own three states, its PCC's lines, its secondary shift
//! and its consensus neighbours, a line's row its two ends. Stored by rows (CSR: for row
//! i, the column indices `cols[start[i]..start[i+1]]` in increasing order and their
//! values), the product costs nnz(A) multiply-adds instead of n² (a 30-DG grid with 260
//! lines, 381 states: 1 480 of 145 161). Row i is summed as `c_i + Σ_j A_ij x_j` over the
//! non-zero A_ij in increasing j: the dense product's terms less its exact zeros, equal to
//! it up to the order of rounding.
//!
//! May use: `nalgebra`'s dense matrix.

use nalgebra::DMatrix;

/// A, dense and by compressed rows (module doc).
#[derive(Debug, Clone)]
pub(super) struct LoopMatrix {
    pub(super) dense: DMatrix<f64>,
    start: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl LoopMatrix {
    pub(super) fn new(dense: DMatrix<f64>) -> LoopMatrix {
        let (n, m) = dense.shape();
        let mut start = Vec::with_capacity(n + 1);
        let mut cols = Vec::new();
        let mut vals = Vec::new();
        start.push(0);
        for i in 0..n {
            for j in 0..m {
                let a = dense[(i, j)];
                if a != 0.0 {
                    cols.push(j);
                    vals.push(a);
                }
            }
            start.push(cols.len());
        }
        LoopMatrix {
            dense,
            start,
            cols,
            vals,
        }
    }

    /// `out = c + A x` (shapes checked by the caller: `c`, `out` of A's rows, `x` of its
    /// columns).
    pub(super) fn affine(&self, c: &[f64], x: &[f64], out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate() {
            let (lo, hi) = (self.start[i], self.start[i + 1]);
            let mut s = c[i];
            for (&j, &a) in self.cols[lo..hi].iter().zip(&self.vals[lo..hi]) {
                s += a * x[j];
            }
            *o = s;
        }
    }

    /// Stored non-zeros.
    #[cfg(test)]
    pub(super) fn nnz(&self) -> usize {
        self.vals.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The compressed product equals the dense one (to rounding), on a matrix with empty
    /// rows, a full row and a rectangular shape.
    #[test]
    fn the_compressed_product_is_the_dense_one() {
        let (n, m) = (7, 9);
        let a = DMatrix::from_fn(n, m, |i, j| match i {
            0 => 0.0,
            3 => (j as f64) - 4.5,
            _ if (i * 7 + j * 3) % 4 == 0 => ((i + 1) as f64).sqrt() * (j as f64 + 0.25),
            _ => 0.0,
        });
        let x: Vec<f64> = (0..m).map(|j| (j as f64 * 0.7).sin()).collect();
        let c: Vec<f64> = (0..n).map(|i| 1.0 - i as f64).collect();
        let lm = LoopMatrix::new(a.clone());
        assert_eq!(lm.nnz(), a.iter().filter(|v| **v != 0.0).count());
        let mut out = vec![f64::NAN; n];
        lm.affine(&c, &x, &mut out);
        let want = nalgebra::DVector::from_vec(c) + &a * nalgebra::DVector::from_vec(x);
        for i in 0..n {
            assert!(
                (out[i] - want[i]).abs() <= 1e-14 * (1.0 + want[i].abs()),
                "row {i}"
            );
        }
        assert_eq!(out[0], 1.0, "an empty row is c alone");
    }
}
