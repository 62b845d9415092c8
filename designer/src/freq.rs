//! Frequency responses `G(jω) = C (jωI − A)⁻¹ E` of an error system: σ_max(G(jω)), the
//! gradient vectors of σ_max, and the frequency sets the H∞ computations sample.
//!
//! Uses: `linalg`. Used by: `certificate`, `synthesis::certified` (its tests also use
//! `tuning`, for a stable closed loop).
//!
//! **Reduced evaluation** ([`Response`]) by block elimination of the states that do not
//! couple to each other. In the error system (`dcmg_fmu::model::equations`) no line
//! current couples directly to another line current or to an integrator, and no integrator
//! couples to another integrator: with S the set of such states (found from A's sparsity,
//! greedily, so that `A_SS` is diagonal) and T the rest, `Z = jωI − A` splits as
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
//! σ_max of the evaluated matrix is [`crate::linalg::sigma_max`]. [`sigma_max_full`] is the
//! same quantity by the plain dense solve of the full system (the reference the reduced
//! evaluation is tested against).
//!
//! **Gradient.** For the top singular triplet (σ, u, v) of G(jω) and a perturbation dA of
//! A, `dσ = Re(bᴴ dA a)` with `a = (jωI − A)⁻¹ E v` and `b = (jωI − A)⁻ᴴ Cᵀ u`
//! ([`frequency_points`], on the full system; every triplet within a relative `rel` of
//! σ_max is returned, so a descent method sees each active branch of the non-smooth σ_max).
//!
//! **Frequency sets** (rad/s): [`log_grid`] (log-spaced), [`modulus_grid`] (a log grid over
//! the moduli of A's eigenvalues) and [`resonance_frequencies`] (the imaginary parts of the
//! least damped oscillatory eigenvalues, near which resonance peaks sit).

use crate::linalg::{self, ComplexLu};
use nalgebra::{Complex, DMatrix, DVector};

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
    /// Whether the transposed form `Eᵀ (jωI − Aᵀ)⁻¹ Cᵀ = G(jω)ᵀ` is evaluated.
    transposed: bool,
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
            transposed,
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

    /// `G(jω)` itself, in the orientation of `C (jωI − A)⁻¹ E`; `None` if jωI − A is
    /// singular.
    pub fn transfer(&self, omega: f64) -> Option<DMatrix<C64>> {
        let g = self.evaluate(omega)?;
        Some(if self.transposed { g.transpose() } else { g })
    }

    /// σ_max(G(jω)); +∞ if jωI − A is singular.
    pub fn sigma_max(&self, omega: f64) -> f64 {
        match self.evaluate(omega) {
            Some(g) => linalg::sigma_max(&g),
            None => f64::INFINITY,
        }
    }

    /// Whether state k may be eliminated (for tests).
    #[cfg(test)]
    fn eliminable(&self, k: usize) -> bool {
        self.elim.contains(&k)
    }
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

/// A real matrix as a complex one.
pub fn to_complex(m: &DMatrix<f64>) -> DMatrix<Complex<f64>> {
    m.map(|x| Complex::new(x, 0.0))
}

/// `jωI − A` as a complex matrix (the matrix every frequency-response solve factorises).
pub fn jw_minus(a: &DMatrix<f64>, omega: f64) -> DMatrix<Complex<f64>> {
    let mut m = to_complex(&(-a));
    for i in 0..a.nrows() {
        m[(i, i)] += Complex::new(0.0, omega);
    }
    m
}

/// σ_max(G(jω)) by a dense LU of the full `jωI − A` (+∞ if it is singular). With fewer
/// outputs than inputs the adjoint `Gᴴ = Eᵀ (−jωI − Aᵀ)⁻¹ Cᵀ` is formed instead (fewer
/// right-hand sides).
pub fn sigma_max_full(a: &DMatrix<f64>, e: &DMatrix<f64>, c: &DMatrix<f64>, omega: f64) -> f64 {
    let adjoint = c.nrows() < e.ncols();
    let m = if adjoint {
        jw_minus(&a.transpose(), -omega)
    } else {
        jw_minus(a, omega)
    };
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
    linalg::sigma_max(&g)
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
    let m = jw_minus(a, omega);
    let ec = to_complex(e);
    let cc = to_complex(c);
    let Some(lu) = ComplexLu::new(m) else {
        return vec![];
    };
    let Some(x) = lu.solve(&ec) else {
        return vec![];
    };
    let g = linalg::mul_c(&cc, &x);
    let mut out = Vec::new();
    for (sigma, uk, vk) in linalg::top_singular_triplets(&g, rel) {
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

/// How many of the least damped oscillatory modes [`resonance_frequencies`] returns.
pub const RESONANCE_CANDIDATES: usize = 24;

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

#[cfg(test)]
mod tests {
    use super::*;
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
                kc: vec![0.0; n],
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
                    let full = sigma_max_full(&a, &e, &c, w);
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
    fn gradient_matches_finite_difference() {
        // the second-order resonance 1/(s² + 2ζs + 1) at ζ = 0.2
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, -2.0 * 0.2]);
        let e = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let w = 0.7;
        let fp = frequency_point(&a, &e, &c, w).unwrap();
        let (i, j) = (1, 0);
        let g = (fp.b[i].conj() * fp.a[j]).re;
        let h = 1e-6;
        let mut ap = a.clone();
        ap[(i, j)] += h;
        let fd = (sigma_max_full(&ap, &e, &c, w) - fp.sigma) / h;
        assert!((g - fd).abs() < 1e-4 * fd.abs().max(1.0), "{g} vs {fd}");
    }
}
