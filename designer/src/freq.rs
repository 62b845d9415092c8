//! Frequency response `G(jω) = C (jωI − A)⁻¹ E` by block elimination of the states that
//! do not couple to each other.
//!
//! In the error system (`dcmg_fmu::model::equations`) no line current couples directly to
//! another line current or to an integrator, and no integrator couples to another
//! integrator: with S the set of such states (found from A's sparsity, greedily, so that
//! `A_SS` is diagonal) and T the rest, `Z = jωI − A` splits as
//!
//! ```text
//!   [ Z_TT  Z_TS ] [x_T]   [b_T]        D = Z_SS = diag(jω − a_ss),
//!   [ Z_ST  D    ] [x_S] = [b_S],       Z_TS = −A_TS, Z_ST = −A_ST,
//! ```
//!
//! so `x_S = D⁻¹ (b_S + A_ST x_T)` and `x_T` solves the Schur complement system
//!
//! ```text
//!   M x_T = b_T + A_TS D⁻¹ b_S,      M = jωI − A_TT − A_TS D⁻¹ A_ST.
//! ```
//!
//! A state of S whose pivot `jω − a_ss` is exactly zero (an integrator at ω = 0) stays in
//! T. For N DGs and L lines, |T| = 2N for ω > 0 and 3N at ω = 0 instead of 3N + L: at
//! 100 DGs and 240 lines the dense complex LU shrinks from 540 to 200 unknowns (≈ 20×
//! fewer flops), and `A_TS`, `A_ST` are used as sparse lists. When G has fewer rows than
//! columns the transposed system `Eᵀ (jωI − Aᵀ)⁻¹ Cᵀ = G(jω)ᵀ` is evaluated instead (fewer
//! right-hand sides; same singular values).
//!
//! σ_max is taken from the Hermitian Gram matrix of G's smaller side when that side has at
//! most [`GRAM_MAX`] entries, otherwise by Lanczos on `GᴴG` with full reorthogonalisation
//! (a lower bound that converges to σ_max from below; it stops when the top Ritz value
//! changes by less than 10⁻¹³ relative).

use crate::dense::{self, ComplexLu};
use nalgebra::{Complex, DMatrix};

/// Largest side of G for which σ_max is taken from the Gram matrix.
pub const GRAM_MAX: usize = 128;

type C64 = Complex<f64>;

/// The data of one system `(A, E, C)` prepared for repeated frequency evaluations.
pub struct Response {
    /// A (or Aᵀ when `transposed`).
    a: DMatrix<f64>,
    /// The input matrix of the evaluated form (E, or Cᵀ).
    b: DMatrix<f64>,
    /// The output matrix of the evaluated form (C, or Eᵀ).
    c: DMatrix<f64>,
    /// States that may be eliminated (A_SS diagonal).
    elim: Vec<usize>,
    /// For s in `elim`: the entries `A[r, s]` with r outside `elim`.
    col: Vec<Vec<(usize, f64)>>,
    /// For s in `elim`: the entries `A[s, c]` with c outside `elim`.
    row: Vec<Vec<(usize, f64)>>,
}

impl Response {
    #[allow(non_snake_case)]
    pub fn new(A: &DMatrix<f64>, E: &DMatrix<f64>, C: &DMatrix<f64>) -> Self {
        let transposed = C.nrows() < E.ncols();
        let (a, b, c) = if transposed {
            (A.transpose(), C.transpose(), E.transpose())
        } else {
            (A.clone(), E.clone(), C.clone())
        };
        let n = a.nrows();
        // greedy, from the last state (the lines) backwards: s joins if it couples to no
        // state already chosen
        let mut in_elim = vec![false; n];
        let mut elim = Vec::new();
        for s in (0..n).rev() {
            let free = elim
                .iter()
                .all(|&t: &usize| a[(s, t)] == 0.0 && a[(t, s)] == 0.0);
            if free {
                in_elim[s] = true;
                elim.push(s);
            }
        }
        elim.reverse();
        let col = elim
            .iter()
            .map(|&s| {
                (0..n)
                    .filter(|&r| !in_elim[r] && a[(r, s)] != 0.0)
                    .map(|r| (r, a[(r, s)]))
                    .collect()
            })
            .collect();
        let row = elim
            .iter()
            .map(|&s| {
                (0..n)
                    .filter(|&k| !in_elim[k] && a[(s, k)] != 0.0)
                    .map(|k| (k, a[(s, k)]))
                    .collect()
            })
            .collect();
        Self {
            a,
            b,
            c,
            elim,
            col,
            row,
        }
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.a.nrows()
    }

    /// The number of unknowns of the dense solve at frequency ω.
    pub fn reduced_size(&self, omega: f64) -> usize {
        let eliminated = self
            .elim
            .iter()
            .filter(|&&s| C64::new(-self.a[(s, s)], omega).norm() != 0.0)
            .count();
        self.n_states() - eliminated
    }

    /// `G(jω)` (or `G(jω)ᵀ` when the transposed form is used: same singular values);
    /// `None` if jωI − A is singular.
    pub fn evaluate(&self, omega: f64) -> Option<DMatrix<C64>> {
        let n = self.n_states();
        let jw = C64::new(0.0, omega);
        // the eliminated states at this frequency, with their pivots
        let mut pivot = vec![C64::new(0.0, 0.0); n];
        let mut eliminated = vec![false; n];
        for &s in &self.elim {
            let d = jw - self.a[(s, s)];
            if d.norm() != 0.0 {
                pivot[s] = d;
                eliminated[s] = true;
            }
        }
        let keep: Vec<usize> = (0..n).filter(|&k| !eliminated[k]).collect();
        let mut pos = vec![usize::MAX; n];
        for (p, &k) in keep.iter().enumerate() {
            pos[k] = p;
        }
        let nt = keep.len();
        let m = self.b.ncols();
        let mut mat = DMatrix::<C64>::from_fn(nt, nt, |i, j| {
            let v = -self.a[(keep[i], keep[j])];
            C64::new(v, 0.0) + if i == j { jw } else { C64::new(0.0, 0.0) }
        });
        let mut rhs = DMatrix::<C64>::from_fn(nt, m, |i, j| C64::new(self.b[(keep[i], j)], 0.0));
        for (idx, &s) in self.elim.iter().enumerate() {
            if !eliminated[s] {
                continue;
            }
            let inv = C64::new(1.0, 0.0) / pivot[s];
            // A_SS is diagonal, so the rows and columns coupled to s are all in T (a state
            // of S kept at this ω, an integrator at ω = 0, couples to no other state of S)
            for &(r, ars) in &self.col[idx] {
                let f = inv * ars;
                for &(k, ask) in &self.row[idx] {
                    mat[(pos[r], pos[k])] -= f * ask;
                }
                for j in 0..m {
                    let bs = self.b[(s, j)];
                    if bs != 0.0 {
                        rhs[(pos[r], j)] += f * bs;
                    }
                }
            }
        }
        let lu = ComplexLu::new(mat)?;
        let xt = lu.solve(&rhs)?;
        // G = C_T x_T + C_S x_S, with x_S only where C has a nonzero column
        let p = self.c.nrows();
        let mut g = DMatrix::<C64>::zeros(p, m);
        for (ti, &k) in keep.iter().enumerate() {
            for i in 0..p {
                let cik = self.c[(i, k)];
                if cik != 0.0 {
                    for j in 0..m {
                        g[(i, j)] += xt[(ti, j)] * cik;
                    }
                }
            }
        }
        for (idx, &s) in self.elim.iter().enumerate() {
            if !eliminated[s] || (0..p).all(|i| self.c[(i, s)] == 0.0) {
                continue;
            }
            let inv = C64::new(1.0, 0.0) / pivot[s];
            let row = &self.row[idx];
            let xs: Vec<C64> = (0..m)
                .map(|j| {
                    let mut v = C64::new(self.b[(s, j)], 0.0);
                    for &(k, ask) in row {
                        v += xt[(pos[k], j)] * ask;
                    }
                    v * inv
                })
                .collect();
            for i in 0..p {
                let cis = self.c[(i, s)];
                if cis != 0.0 {
                    for j in 0..m {
                        g[(i, j)] += xs[j] * cis;
                    }
                }
            }
        }
        Some(g)
    }

    /// σ_max(G(jω)); +∞ if jωI − A is singular.
    pub fn sigma_max(&self, omega: f64) -> f64 {
        match self.evaluate(omega) {
            Some(g) => sigma_max(&g),
            None => f64::INFINITY,
        }
    }

    /// Whether state k may be eliminated (for tests).
    #[cfg(test)]
    fn eliminable(&self, k: usize) -> bool {
        self.elim.contains(&k)
    }
}

/// σ_max of a complex matrix (Gram matrix when small, Lanczos otherwise).
pub fn sigma_max(g: &DMatrix<C64>) -> f64 {
    if g.nrows().min(g.ncols()) <= GRAM_MAX {
        dense::sigma_max(g)
    } else {
        lanczos_sigma_max(g)
    }
}

/// σ_max by Lanczos on `GᴴG` (full reorthogonalisation, faer products), from a fixed
/// start vector. The top Ritz value is checked every few steps.
fn lanczos_sigma_max(g: &DMatrix<C64>) -> f64 {
    use faer::Mat;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::certificate;
    use dcmg_fmu::model::equations::{error_system, voltage_output, Gains};

    fn networked(name: &str) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let m = crate::test_example(name);
        let n = m.n_dgs();
        let pi = crate::tuning::robust_common_pi(&m, 0.1);
        let mut k = DMatrix::zeros(n, n);
        for (i, j) in m.physical_neighbours() {
            k[(i, j)] = 0.7;
            k[(j, i)] = 1.3;
        }
        let sys = error_system(
            &m,
            &Gains {
                kp: vec![pi.kp; n],
                ki: vec![pi.ki; n],
                k,
            },
        );
        (sys.A, sys.E, voltage_output(&m))
    }

    /// The reduced evaluation against the plain dense solve of the full system, for both
    /// outputs, at DC, at very low and at high frequencies.
    #[test]
    fn reduced_response_matches_the_full_solve() {
        for name in ["paper-4dg", "paper-10dg"] {
            let (a, e, cv) = networked(name);
            let n = a.nrows();
            for c in [cv.clone(), DMatrix::identity(n, n)] {
                let r = Response::new(&a, &e, &c);
                for w in [0.0, 1e-6, 1e-3, 0.7, 31.0, 2e3, 1e6] {
                    let full = certificate::sigma_max(&a, &e, &c, w);
                    let red = r.sigma_max(w);
                    assert!(
                        (full - red).abs() <= 1e-9 * full + 1e-12,
                        "{name} ω = {w}: full {full} vs reduced {red}"
                    );
                }
            }
            // lines and integrators are eliminated, DG voltages and currents kept
            let r = Response::new(&a, &e, &cv);
            let m = crate::test_example(name);
            let dgs = m.n_dgs();
            for i in 0..dgs {
                assert!(
                    r.eliminable(3 * i + 2) && !r.eliminable(3 * i) && !r.eliminable(3 * i + 1)
                );
            }
            assert_eq!(r.reduced_size(1.0), 2 * dgs);
            assert_eq!(r.reduced_size(0.0), 3 * dgs);
        }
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
