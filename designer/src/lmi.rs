//! A small LMI modelling layer over Clarabel.
//!
//! Uses: `error` (its tests also use `linalg`). Used by: `synthesis::paper`, `secondary`.
//!
//! Decision variables are scalars `x_k`; an [`Affine`] is `c₀ + Σ_k c_k x_k`; a
//! [`MatExpr`] is a dense matrix of affine entries. Constraints:
//!
//! * `M(x) ⪰ 0` for a symmetric `MatExpr` — Clarabel's `PSDTriangleConeT(n)`, whose
//!   members are the **scaled upper-triangular svec** of symmetric matrices, stacked
//!   column by column, off-diagonal entries multiplied by √2:
//!   `svec(M) = [M₀₀, √2 M₀₁, M₁₁, √2 M₀₂, √2 M₁₂, M₂₂, …]`, so that
//!   `⟨svec A, svec B⟩ = tr(AB)`.
//! * `a(x) = 0` (zero cone) and `a(x) ≥ 0` (non-negative cone).
//!
//! Clarabel's form is `min qᵀx` s.t. `Ax + s = b`, `s ∈ K`. A row `s = f(x) = c₀ + cᵀx`
//! is written as `A_row = −cᵀ`, `b_row = c₀`.
//!
//! Only structurally nonzero entries reach Clarabel: an entry whose [`Affine`] is
//! identically zero (no nonzero coefficient, zero constant) emits no entry of `A` and a zero
//! `b`, so Clarabel's chordal decomposition sees a sparse PSD cone's pattern and splits it
//! into its cliques (Theorem 3's W: 206×206 at 10 DGs, decomposed into ~190 small cones).
//!
//! L1 terms `|a(x)|` enter the objective through an epigraph variable `t ≥ |a|`
//! (`t − a ≥ 0`, `t + a ≥ 0`), see [`Lmi::abs`]. A strict LMI `M ≻ 0` is modelled as
//! `M − εI ⪰ 0` by the caller.

use crate::error::DesignError;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, PSDTriangleConeT,
    SolverStatus, SupportedConeT, ZeroConeT,
};
use nalgebra::DMatrix;
use std::collections::BTreeMap;

/// A decision variable (its index).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Var(pub usize);

/// `constant + Σ coef · x_var`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Affine {
    pub constant: f64,
    pub terms: BTreeMap<usize, f64>,
}

impl Affine {
    pub fn constant(c: f64) -> Self {
        Self {
            constant: c,
            terms: BTreeMap::new(),
        }
    }

    pub fn var(v: Var) -> Self {
        Self::term(v, 1.0)
    }

    pub fn term(v: Var, c: f64) -> Self {
        let mut terms = BTreeMap::new();
        if c != 0.0 {
            terms.insert(v.0, c);
        }
        Self {
            constant: 0.0,
            terms,
        }
    }

    pub fn add(&self, other: &Affine) -> Affine {
        let mut out = self.clone();
        out.add_assign_scaled(other, 1.0);
        out
    }

    pub fn add_assign_scaled(&mut self, other: &Affine, s: f64) {
        if s == 0.0 {
            return;
        }
        self.constant += s * other.constant;
        for (&k, &c) in &other.terms {
            let e = self.terms.entry(k).or_insert(0.0);
            *e += s * c;
        }
    }

    pub fn scale(&self, s: f64) -> Affine {
        let mut out = Affine::default();
        out.add_assign_scaled(self, s);
        out
    }

    /// Value at x.
    pub fn eval(&self, x: &[f64]) -> f64 {
        self.constant + self.terms.iter().map(|(&k, &c)| c * x[k]).sum::<f64>()
    }

    pub fn is_zero(&self) -> bool {
        self.constant == 0.0 && self.terms.values().all(|&c| c == 0.0)
    }
}

/// A dense matrix of affine expressions.
#[derive(Debug, Clone, PartialEq)]
pub struct MatExpr {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<Affine>,
}

impl MatExpr {
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![Affine::default(); rows * cols],
        }
    }

    pub fn from_const(m: &DMatrix<f64>) -> Self {
        let mut out = Self::zeros(m.nrows(), m.ncols());
        for i in 0..m.nrows() {
            for j in 0..m.ncols() {
                out.data[i * m.ncols() + j] = Affine::constant(m[(i, j)]);
            }
        }
        out
    }

    pub fn get(&self, i: usize, j: usize) -> &Affine {
        &self.data[i * self.cols + j]
    }

    pub fn get_mut(&mut self, i: usize, j: usize) -> &mut Affine {
        &mut self.data[i * self.cols + j]
    }

    pub fn transpose(&self) -> MatExpr {
        let mut out = Self::zeros(self.cols, self.rows);
        for i in 0..self.rows {
            for j in 0..self.cols {
                *out.get_mut(j, i) = self.get(i, j).clone();
            }
        }
        out
    }

    pub fn add(&self, other: &MatExpr) -> MatExpr {
        assert_eq!((self.rows, self.cols), (other.rows, other.cols));
        MatExpr {
            rows: self.rows,
            cols: self.cols,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(a, b)| a.add(b))
                .collect(),
        }
    }

    pub fn scale(&self, s: f64) -> MatExpr {
        MatExpr {
            rows: self.rows,
            cols: self.cols,
            data: self.data.iter().map(|a| a.scale(s)).collect(),
        }
    }

    /// `c · self` for a constant matrix c.
    pub fn left_mul(c: &DMatrix<f64>, m: &MatExpr) -> MatExpr {
        assert_eq!(c.ncols(), m.rows);
        let mut out = Self::zeros(c.nrows(), m.cols);
        for i in 0..c.nrows() {
            for k in 0..c.ncols() {
                let s = c[(i, k)];
                if s == 0.0 {
                    continue;
                }
                for j in 0..m.cols {
                    out.data[i * m.cols + j].add_assign_scaled(m.get(k, j), s);
                }
            }
        }
        out
    }

    /// `self · c` for a constant matrix c.
    pub fn right_mul(m: &MatExpr, c: &DMatrix<f64>) -> MatExpr {
        Self::left_mul(&c.transpose(), &m.transpose()).transpose()
    }

    /// Value at x.
    pub fn eval(&self, x: &[f64]) -> DMatrix<f64> {
        DMatrix::from_fn(self.rows, self.cols, |i, j| self.get(i, j).eval(x))
    }

    /// Assemble a block matrix; `None` blocks are zero. Every block row must have a
    /// consistent height and every block column a consistent width (given by `heights`
    /// and `widths`).
    pub fn blocks(heights: &[usize], widths: &[usize], blocks: &[Vec<Option<MatExpr>>]) -> Self {
        let rows: usize = heights.iter().sum();
        let cols: usize = widths.iter().sum();
        let mut out = Self::zeros(rows, cols);
        let mut r0 = 0;
        for (bi, &h) in heights.iter().enumerate() {
            let mut c0 = 0;
            for (bj, &w) in widths.iter().enumerate() {
                if let Some(b) = &blocks[bi][bj] {
                    assert_eq!((b.rows, b.cols), (h, w), "block ({bi}, {bj})");
                    for i in 0..h {
                        for j in 0..w {
                            *out.get_mut(r0 + i, c0 + j) = b.get(i, j).clone();
                        }
                    }
                }
                c0 += w;
            }
            r0 += h;
        }
        out
    }
}

/// The scaled upper-triangular svec of a symmetric matrix (column by column).
pub fn svec(m: &DMatrix<f64>) -> Vec<f64> {
    let n = m.nrows();
    let mut out = Vec::with_capacity(n * (n + 1) / 2);
    for j in 0..n {
        for i in 0..=j {
            let s = if i == j {
                1.0
            } else {
                std::f64::consts::SQRT_2
            };
            out.push(s * 0.5 * (m[(i, j)] + m[(j, i)]));
        }
    }
    out
}

/// Inverse of [`svec`].
pub fn smat(v: &[f64]) -> DMatrix<f64> {
    let n = ((((8 * v.len() + 1) as f64).sqrt() - 1.0) / 2.0).round() as usize;
    let mut m = DMatrix::zeros(n, n);
    let mut k = 0;
    for j in 0..n {
        for i in 0..=j {
            let s = if i == j {
                1.0
            } else {
                std::f64::consts::SQRT_2
            };
            m[(i, j)] = v[k] / s;
            m[(j, i)] = v[k] / s;
            k += 1;
        }
    }
    m
}

/// The outcome of a solve.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub x: Vec<f64>,
    pub status: SolverStatus,
    pub objective: f64,
    pub iterations: u32,
    pub seconds: f64,
}

impl Solution {
    /// Solved or almost solved.
    pub fn ok(&self) -> bool {
        matches!(
            self.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        )
    }

    /// Clarabel found a certificate of (primal or dual) infeasibility: a statement about
    /// the problem. Every other non-[`ok`](Self::ok) status (MaxIterations, MaxTime,
    /// NumericalError, InsufficientProgress, …) is solver trouble and says nothing about it.
    pub fn infeasible(&self) -> bool {
        matches!(
            self.status,
            SolverStatus::PrimalInfeasible
                | SolverStatus::DualInfeasible
                | SolverStatus::AlmostPrimalInfeasible
                | SolverStatus::AlmostDualInfeasible
        )
    }
}

/// Clarabel options of one solve (the rest are Clarabel's defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct SolveOptions {
    /// `tol_gap_abs = tol_gap_rel = tol_feas`.
    pub tol: f64,
    pub max_iter: u32,
    /// Chordal-decomposition merge method: `"clique_graph"` (Clarabel's default),
    /// `"parent_child"` or `"none"`. Clarabel 0.11.1's clique-graph merge panics on some
    /// large patterns (the 100-DG W: index out of bounds in `clique_graph.rs`).
    pub merge: &'static str,
    /// Clarabel's KKT solver: `"qdldl"` (the default here, always named: with the
    /// `faer-sparse` feature Clarabel's own default, `"auto"`, would pick faer for large
    /// KKT systems) or `"faer"` (supernodal, for KKT systems with large dense blocks).
    pub kkt: &'static str,
}

impl SolveOptions {
    pub fn new(tol: f64, max_iter: u32) -> Self {
        Self {
            tol,
            max_iter,
            merge: "clique_graph",
            kkt: "qdldl",
        }
    }

    pub fn merge(self, merge: &'static str) -> Self {
        Self { merge, ..self }
    }

    pub fn kkt(self, kkt: &'static str) -> Self {
        Self { kkt, ..self }
    }
}

/// An LMI problem under construction.
#[derive(Debug, Clone, Default)]
pub struct Lmi {
    n_vars: usize,
    objective: Affine,
    zero: Vec<Affine>,
    nonneg: Vec<Affine>,
    psd: Vec<MatExpr>,
}

impl Lmi {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn n_vars(&self) -> usize {
        self.n_vars
    }

    pub fn scalar(&mut self) -> Var {
        self.n_vars += 1;
        Var(self.n_vars - 1)
    }

    /// A symmetric n×n matrix of fresh variables.
    pub fn symmetric(&mut self, n: usize) -> MatExpr {
        let mut m = MatExpr::zeros(n, n);
        for j in 0..n {
            for i in 0..=j {
                let v = Affine::var(self.scalar());
                *m.get_mut(i, j) = v.clone();
                *m.get_mut(j, i) = v;
            }
        }
        m
    }

    /// A rows×cols matrix of fresh variables.
    pub fn matrix(&mut self, rows: usize, cols: usize) -> MatExpr {
        let mut m = MatExpr::zeros(rows, cols);
        for d in m.data.iter_mut() {
            *d = Affine::var(self.scalar());
        }
        m
    }

    pub fn eq(&mut self, a: Affine) {
        self.zero.push(a);
    }

    pub fn nonneg(&mut self, a: Affine) {
        self.nonneg.push(a);
    }

    /// `m ⪰ 0`; m must be symmetric (entry by entry).
    pub fn psd(&mut self, m: MatExpr) {
        assert_eq!(m.rows, m.cols, "a PSD constraint needs a square matrix");
        for i in 0..m.rows {
            for j in 0..i {
                let d = m.get(i, j).add(&m.get(j, i).scale(-1.0));
                let size = m.get(i, j).constant.abs().max(1.0);
                assert!(
                    d.constant.abs() <= 1e-12 * size && d.terms.values().all(|c| c.abs() < 1e-12),
                    "PSD constraint not symmetric at ({i}, {j})"
                );
            }
        }
        self.psd.push(m);
    }

    /// A fresh `t ≥ |a|`, returned for use in the objective.
    pub fn abs(&mut self, a: &Affine) -> Var {
        let t = self.scalar();
        self.nonneg(Affine::var(t).add(&a.scale(-1.0)));
        self.nonneg(Affine::var(t).add(a));
        t
    }

    /// Add `c · a` to the (minimised) objective.
    pub fn minimize(&mut self, a: &Affine, c: f64) {
        self.objective.add_assign_scaled(a, c);
    }

    /// Clarabel's data `(A, b, cones)`.
    fn data(&self) -> (CscMatrix<f64>, Vec<f64>, Vec<SupportedConeT<f64>>) {
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::new();
        let mut cones = Vec::new();
        let mut row = 0;
        let mut push = |a: &Affine, scale: f64, row: &mut usize, b: &mut Vec<f64>| {
            for (&k, &c) in &a.terms {
                if c != 0.0 {
                    rows.push(*row);
                    cols.push(k);
                    vals.push(-scale * c);
                }
            }
            b.push(scale * a.constant);
            *row += 1;
        };
        for a in &self.zero {
            push(a, 1.0, &mut row, &mut b);
        }
        if !self.zero.is_empty() {
            cones.push(ZeroConeT(self.zero.len()));
        }
        for a in &self.nonneg {
            push(a, 1.0, &mut row, &mut b);
        }
        if !self.nonneg.is_empty() {
            cones.push(NonnegativeConeT(self.nonneg.len()));
        }
        for m in &self.psd {
            for j in 0..m.cols {
                for i in 0..=j {
                    let s = if i == j {
                        1.0
                    } else {
                        std::f64::consts::SQRT_2
                    };
                    push(m.get(i, j), s, &mut row, &mut b);
                }
            }
            cones.push(PSDTriangleConeT(m.rows));
        }
        let a = CscMatrix::new_from_triplets(row, self.n_vars, rows, cols, vals);
        (a, b, cones)
    }

    /// Solve with Clarabel (tolerances `tol`, at most `max_iter` iterations).
    pub fn solve(&self, tol: f64, max_iter: u32) -> Result<Solution, String> {
        self.solve_with(&SolveOptions::new(tol, max_iter))
    }

    /// Solve as design stage `stage`: a solution if Clarabel solved (or almost solved) it,
    /// else [`DesignError::Infeasible`] for a certificate of infeasibility and
    /// [`DesignError::Solver`] for every other status (numerical trouble, iteration limit)
    /// or a solver fault; `what` names the problem in the message.
    pub fn solve_stage(
        &self,
        stage: &'static str,
        options: &SolveOptions,
        what: impl Fn() -> String,
    ) -> Result<Solution, DesignError> {
        let s = self
            .solve_with(options)
            .map_err(|message| DesignError::Solver {
                stage,
                message: format!("{}: {message}", what()),
            })?;
        if s.ok() {
            Ok(s)
        } else if s.infeasible() {
            Err(DesignError::Infeasible {
                stage,
                reason: format!("{}: {:?}", what(), s.status),
            })
        } else {
            Err(DesignError::Solver {
                stage,
                message: format!(
                    "{}: Clarabel stopped with {:?} after {} iterations",
                    what(),
                    s.status,
                    s.iterations
                ),
            })
        }
    }

    /// Solve with Clarabel. Dual variables are not used, so Clarabel's completion of the
    /// decomposed PSD duals is switched off.
    pub fn solve_with(&self, options: &SolveOptions) -> Result<Solution, String> {
        let (a, b, cones) = self.data();
        let mut q = vec![0.0; self.n_vars];
        for (&k, &c) in &self.objective.terms {
            q[k] = c;
        }
        let p = CscMatrix::zeros((self.n_vars, self.n_vars));
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(options.tol)
            .tol_gap_rel(options.tol)
            .tol_feas(options.tol)
            .max_iter(options.max_iter)
            .chordal_decomposition_merge_method(options.merge.to_string())
            .chordal_decomposition_complete_dual(false)
            .direct_solve_method(options.kkt.to_string())
            .build()
            .map_err(|e| format!("{e:?}"))?;
        // Clarabel can panic on some large chordal decompositions (seen at 100 DGs in
        // clique_graph.rs); a solver fault is an error of this stage, never a crash.
        let solved = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
                .map_err(|e| format!("{e:?}"))?;
            solver.solve();
            Ok::<_, String>(solver.solution)
        }))
        .map_err(|panic| {
            let what = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("unknown panic");
            format!("Clarabel panicked: {what}")
        })??;
        let x = solved.x.clone();
        Ok(Solution {
            objective: self.objective.eval(&x),
            x,
            status: solved.status,
            iterations: solved.iterations,
            seconds: solved.solve_time,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn svec_round_trip(n in 1usize..7, seed in proptest::collection::vec(-10.0f64..10.0, 49)) {
            let a = DMatrix::from_fn(n, n, |i, j| seed[i * 7 + j] + seed[j * 7 + i]);
            let v = svec(&a);
            prop_assert_eq!(v.len(), n * (n + 1) / 2);
            let back = smat(&v);
            prop_assert!((back - &a).amax() < 1e-12);
            // ⟨svec A, svec B⟩ = tr(AB)
            let b = DMatrix::from_fn(n, n, |i, j| seed[(i + j) % 49] * seed[(i * j) % 49]);
            let b = &b + b.transpose();
            let inner: f64 = svec(&a).iter().zip(svec(&b)).map(|(x, y)| x * y).sum();
            prop_assert!((inner - (&a * &b).trace()).abs() < 1e-9 * (1.0 + inner.abs()));
        }

        /// λmax(M) = min t s.t. tI − M ⪰ 0, against nalgebra's symmetric eigenvalues.
        #[test]
        fn lambda_max_sdp(n in 2usize..6, seed in proptest::collection::vec(-3.0f64..3.0, 36)) {
            let m = DMatrix::from_fn(n, n, |i, j| seed[i * 6 + j] + seed[j * 6 + i]);
            let mut lmi = Lmi::new();
            let t = lmi.scalar();
            let mut e = MatExpr::from_const(&(-&m));
            for i in 0..n {
                e.get_mut(i, i).add_assign_scaled(&Affine::var(t), 1.0);
            }
            lmi.psd(e);
            lmi.minimize(&Affine::var(t), 1.0);
            let s = lmi.solve(1e-9, 100).unwrap();
            prop_assert!(s.ok());
            let exact = m.symmetric_eigenvalues().max();
            prop_assert!((s.x[t.0] - exact).abs() < 1e-6 * (1.0 + exact.abs()), "{} vs {}", s.x[t.0], exact);
        }
    }

    /// The line lemma: max ρ̄ s.t. [[2P̄R/L − ρ̄, −P̄/L + ½], [·, −ν̄]] ⪰ 0 for a fixed
    /// ν̄ < 0 has the analytic optimum ρ̄ = R(1 + R|ν̄|) at P̄ = L(½ + R|ν̄|).
    #[test]
    fn line_lemma_optimum_is_analytic() {
        let (r, l, nu) = (0.05, 0.0018, -0.3);
        let mut lmi = Lmi::new();
        let p = lmi.scalar();
        let rho = lmi.scalar();
        let mut m = MatExpr::zeros(2, 2);
        *m.get_mut(0, 0) = Affine::term(p, 2.0 * r / l).add(&Affine::term(rho, -1.0));
        let off = Affine::term(p, -1.0 / l).add(&Affine::constant(0.5));
        *m.get_mut(0, 1) = off.clone();
        *m.get_mut(1, 0) = off;
        *m.get_mut(1, 1) = Affine::constant(-nu);
        lmi.psd(m);
        lmi.nonneg(Affine::var(p));
        lmi.minimize(&Affine::var(rho), -1.0);
        let s = lmi.solve(1e-10, 100).unwrap();
        assert!(s.ok(), "{:?}", s.status);
        let exact = r * (1.0 + r * nu.abs());
        assert!(
            (s.x[rho.0] - exact).abs() < 1e-6 * exact,
            "{} vs {exact}",
            s.x[rho.0]
        );
        assert!((s.x[p.0] - l * (0.5 + r * nu.abs())).abs() < 1e-5 * l);
    }

    /// Lyapunov: min tr(P) s.t. AᵀP + PA + I ⪯ 0 has the solution of AᵀP + PA + I = 0.
    #[test]
    fn lyapunov_lmi_matches_the_equation() {
        let a = DMatrix::from_row_slice(2, 2, &[-1.0, 2.0, 0.0, -3.0]);
        let mut lmi = Lmi::new();
        let p = lmi.symmetric(2);
        let ap = MatExpr::right_mul(&p, &a);
        let lyap = ap
            .transpose()
            .add(&ap)
            .add(&MatExpr::from_const(&DMatrix::identity(2, 2)));
        lmi.psd(lyap.scale(-1.0));
        let tr = p.get(0, 0).add(p.get(1, 1));
        lmi.minimize(&tr, 1.0);
        let s = lmi.solve(1e-10, 100).unwrap();
        assert!(s.ok());
        let pv = p.eval(&s.x);
        let exact =
            crate::linalg::riccati(&a, &DMatrix::zeros(2, 2), &DMatrix::identity(2, 2)).unwrap();
        assert!((pv - &exact).amax() < 1e-5, "{exact}");
    }

    /// Identically zero entries (also ones whose terms cancel) emit no entry of A and a
    /// zero b, so Clarabel's chordal decomposition sees the matrix's sparsity.
    #[test]
    fn structural_zeros_emit_no_entries() {
        let mut lmi = Lmi::new();
        let x = lmi.scalar();
        let mut m = MatExpr::zeros(3, 3);
        *m.get_mut(0, 0) = Affine::var(x);
        *m.get_mut(1, 1) = Affine::constant(1.0);
        *m.get_mut(2, 2) = Affine::constant(1.0);
        let cancelled = Affine::var(x).add(&Affine::term(x, -1.0));
        *m.get_mut(0, 2) = cancelled.clone();
        *m.get_mut(2, 0) = cancelled;
        lmi.psd(m);
        let (a, b, _) = lmi.data();
        // svec order (0,0), (0,1), (1,1), (0,2), (1,2), (2,2)
        assert_eq!(a.rowval, vec![0]);
        assert_eq!(a.nzval, vec![-1.0]);
        assert_eq!(b, vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
    }

    /// A certificate of infeasibility is `Infeasible`; running out of iterations is solver
    /// trouble (`Solver`), not a statement about the problem.
    #[test]
    fn solve_stage_tells_infeasible_from_solver_trouble() {
        let mut lmi = Lmi::new();
        let x = lmi.scalar();
        lmi.nonneg(Affine::var(x).add(&Affine::constant(-1.0))); // x ≥ 1
        lmi.nonneg(Affine::term(x, -1.0)); // x ≤ 0
        let e = lmi
            .solve_stage("test", &SolveOptions::new(1e-9, 100), || {
                "x ≥ 1, x ≤ 0".into()
            })
            .unwrap_err();
        assert!(
            matches!(e, DesignError::Infeasible { stage: "test", .. }),
            "{e}"
        );
        let mut lmi = Lmi::new();
        let t = lmi.scalar();
        let m = DMatrix::from_row_slice(2, 2, &[2.0, 1.0, 1.0, 3.0]);
        let mut e = MatExpr::from_const(&(-&m));
        for i in 0..2 {
            e.get_mut(i, i).add_assign_scaled(&Affine::var(t), 1.0);
        }
        lmi.psd(e);
        lmi.minimize(&Affine::var(t), 1.0);
        let e = lmi
            .solve_stage("test", &SolveOptions::new(1e-9, 1), || "λmax".into())
            .unwrap_err();
        assert!(
            matches!(&e, DesignError::Solver { message, .. } if message.contains("MaxIterations")),
            "{e}"
        );
        assert!(lmi
            .solve_stage("test", &SolveOptions::new(1e-9, 100), || "λmax".into())
            .is_ok());
    }

    #[test]
    fn l1_epigraph_and_equalities() {
        // min |x − 3| + |y| s.t. x + y = 1  →  any point with x ∈ [1, 3]... choose weights
        // 2|x − 3| + |y|: optimum x = 3, y = −2, value 2.
        let mut lmi = Lmi::new();
        let x = lmi.scalar();
        let y = lmi.scalar();
        lmi.eq(Affine::var(x)
            .add(&Affine::var(y))
            .add(&Affine::constant(-1.0)));
        let t1 = lmi.abs(&Affine::var(x).add(&Affine::constant(-3.0)));
        let t2 = lmi.abs(&Affine::var(y));
        lmi.minimize(&Affine::var(t1), 2.0);
        lmi.minimize(&Affine::var(t2), 1.0);
        let s = lmi.solve(1e-10, 100).unwrap();
        assert!(s.ok());
        assert!((s.x[x.0] - 3.0).abs() < 1e-6 && (s.objective - 2.0).abs() < 1e-6);
    }
}
