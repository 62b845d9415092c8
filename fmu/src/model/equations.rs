//! The networked error system (paper Sec. V-B, Eqs. (27)–(33)), assembled as one LTI system
//!
//! ```text
//!   x̃' = A x̃ + E w,        x̃ = [Ṽ_1, Ĩ_t1, ṽ_1, …, Ṽ_N, Ĩ_tN, ṽ_N, Ĩ_1, …, Ĩ_L]
//!                           w = [w_v1, w_c1, …, w_vN, w_cN, w̄_1, …, w̄_L]
//! ```
//!
//! Per DG i (with `P_nj = I_rated,j`, the microgrid format's per-unit base):
//!
//! ```text
//!   C_ti Ṽ_i'  = −g_i Ṽ_i + Ĩ_ti − Σ_l B_il Ĩ_l                                     + w_vi
//!   L_ti Ĩ_ti' = −Ṽ_i − R_ti Ĩ_ti + kP_i Ṽ_i + kI_i ṽ_i + kC_i Ĩ_ti
//!                + Σ_j k_ij (Ĩ_tj/P_nj − Ĩ_ti/P_ni) + w_ci
//!        ṽ_i'  =  Ṽ_i
//! ```
//!
//! with g_i the incremental load conductance (`Y_Li − P_Li/V²`, the linearisation of the ZIP
//! load; constant-current loads do not enter) and kC_i the local layer's current feedback
//! `kC_i (I_ti − I_tE,i)`, whose constant offset the integrator absorbs (kC = 0 is the
//! paper's PI).
//!
//! and per line l (the line disturbance enters as a voltage in series with the line):
//!
//! ```text
//!   L_l Ĩ_l' = −R_l Ĩ_l + Σ_i B_il Ṽ_i + w̄_l
//! ```
//!
//! [`error_system`] takes g at the file's loads and V = v_nominal; [`error_system_with_loads`]
//! any g (the designer's load envelope is a box of them). The matrix `A` is also the
//! Jacobian of the FMU's right-hand side with every layer on and no constant-power load,
//! which the FMU's tests check. The state
//! index helpers ([`v_index`], …) serve the FMU's absolute state vector too.
//!
//! [`SaturatedLoop`] (module `saturated`) is the same error system with the converters'
//! limits and the anti-windup: the unlimited command as rows of the error state, the
//! saturation bounds at the design's equilibrium, and the excess's entry into the
//! converter rows and the integrators — what a certificate of the limited loop needs.
//!
//! May use: [`crate::microgrid`], the parent's [`super::SecondaryGains`]; `saturated` also
//! [`crate::design`] and the parent's [`super::ConverterLimits`].

use crate::microgrid::Microgrid;
use nalgebra::{DMatrix, DVector};

mod saturated;
pub(crate) use saturated::command_row;
pub use saturated::{ConverterMode, SaturatedLoop};

/// Index of DG i's voltage error Ṽ_i in the error state (and of V_i in the FMU's state
/// vector, whose first 3N + L entries follow the same order).
pub fn v_index(i: usize) -> usize {
    3 * i
}

/// Index of DG i's converter-current error Ĩ_ti (I_ti in the FMU's state).
pub fn it_index(i: usize) -> usize {
    3 * i + 1
}

/// Index of DG i's integrator error ṽ_i (v_i in the FMU's state).
pub fn int_index(i: usize) -> usize {
    3 * i + 2
}

/// Index of line l's current error Ĩ_l in a microgrid of `n` DGs (I_l in the FMU's state).
pub fn line_index(n: usize, l: usize) -> usize {
    3 * n + l
}

/// The controller gains the error system depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct Gains {
    /// Local proportional gains kP_i (V/V).
    pub kp: Vec<f64>,
    /// Local integral gains kI_i (V/(V·s)).
    pub ki: Vec<f64>,
    /// Local current-feedback gains kC_i (Ω): u_iL gains kC_i Ĩ_ti (0 = the paper's PI).
    pub kc: Vec<f64>,
    /// Consensus gains, `k[(i, j)] = k_ij` (V), zero diagonal.
    pub k: DMatrix<f64>,
}

/// The LTI error system `x̃' = A x̃ + E w`.
#[derive(Debug, Clone, PartialEq)]
#[allow(non_snake_case)]
pub struct ErrorSystem {
    pub A: DMatrix<f64>,
    pub E: DMatrix<f64>,
}

impl ErrorSystem {
    /// Number of states, 3N + L.
    pub fn n_states(&self) -> usize {
        self.A.nrows()
    }

    /// Number of disturbances, 2N + L.
    pub fn n_disturbances(&self) -> usize {
        self.E.ncols()
    }
}

/// The output matrix that picks the voltage errors Ṽ_i (the `"voltage"` performance output).
pub fn voltage_output(microgrid: &Microgrid) -> DMatrix<f64> {
    let n = microgrid.n_dgs();
    let mut c = DMatrix::zeros(n, 3 * n + microgrid.n_lines());
    for i in 0..n {
        c[(i, v_index(i))] = 1.0;
    }
    c
}

/// The consensus matrix on the converter-current errors: row i of the result, applied to
/// `[Ĩ_t1 … Ĩ_tN]`, is `Σ_j k_ij (Ĩ_tj/P_nj − Ĩ_ti/P_ni)` (in V).
pub fn consensus_matrix(microgrid: &Microgrid, k: &DMatrix<f64>) -> DMatrix<f64> {
    let n = microgrid.n_dgs();
    let rated = microgrid.i_rated();
    let mut m = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in 0..n {
            if i != j {
                m[(i, j)] += k[(i, j)] / rated[j];
                m[(i, i)] -= k[(i, j)] / rated[i];
            }
        }
    }
    m
}

/// Assemble `A` and `E` for a microgrid, incremental load conductances `y_load` (S) and gains.
#[allow(non_snake_case)]
pub fn error_system_with_loads(
    microgrid: &Microgrid,
    y_load: &DVector<f64>,
    gains: &Gains,
) -> ErrorSystem {
    let n = microgrid.n_dgs();
    let nl = microgrid.n_lines();
    assert_eq!(y_load.len(), n, "one load conductance per DG");
    assert_eq!(gains.kp.len(), n, "one kP per DG");
    assert_eq!(gains.ki.len(), n, "one kI per DG");
    assert_eq!(gains.kc.len(), n, "one kC per DG");
    assert_eq!(gains.k.shape(), (n, n), "k is N×N");
    let b = microgrid.incidence();
    let consensus = consensus_matrix(microgrid, &gains.k);
    let ns = 3 * n + nl;
    let mut A = DMatrix::zeros(ns, ns);
    let mut E = DMatrix::zeros(ns, 2 * n + nl);
    for (i, dg) in microgrid.dgs.iter().enumerate() {
        let (v, it, int) = (v_index(i), it_index(i), int_index(i));
        A[(v, v)] = -y_load[i] / dg.c_t;
        A[(v, it)] = 1.0 / dg.c_t;
        for l in 0..nl {
            A[(v, line_index(n, l))] = -b[(i, l)] / dg.c_t;
        }
        A[(it, v)] = (gains.kp[i] - 1.0) / dg.l_t;
        A[(it, int)] = gains.ki[i] / dg.l_t;
        for j in 0..n {
            A[(it, it_index(j))] += consensus[(i, j)] / dg.l_t;
        }
        A[(it, it)] -= dg.r_t / dg.l_t;
        A[(it, it)] += gains.kc[i] / dg.l_t;
        A[(int, v)] = 1.0;
        E[(v, 2 * i)] = 1.0 / dg.c_t;
        E[(it, 2 * i + 1)] = 1.0 / dg.l_t;
    }
    for (l, line) in microgrid.lines.iter().enumerate() {
        let row = line_index(n, l);
        A[(row, row)] = -line.r / line.l;
        for i in 0..n {
            A[(row, v_index(i))] = b[(i, l)] / line.l;
        }
        E[(row, 2 * n + l)] = 1.0 / line.l;
    }
    ErrorSystem { A, E }
}

/// The error system at the microgrid file's own loads: g = Y_L − P_L / v_nominal²
/// ([`Microgrid::incremental_conductance`]).
pub fn error_system(microgrid: &Microgrid, gains: &Gains) -> ErrorSystem {
    error_system_with_loads(microgrid, &microgrid.incremental_conductance(), gains)
}

/// The error system with the secondary sharing layer on (see the `model` module
/// documentation), every link up, the continuous exchange (ŷ = y), every other layer on and
/// P_L = 0, restricted to its invariant subspace Σ z_i = 0.
///
/// With the per-link gains k_ij = k_ji, kp_ij = kp_ji of `secondary`, the sharing errors are
/// e = Λ Ĩ_t and p = Π Ĩ_t, `Λ_ij = Lk_ij / P_nj`, `Π_ij = Lkp_ij / P_nj` (Lk, Lkp the
/// Laplacians of the gain graphs: `Lk_ii = Σ_j k_ij`, `Lk_ij = −k_ij`), and the rows of the
/// error system above gain
///
/// ```text
///   L_ti Ĩ_ti' += (1 − kP_i) (z_i − p_i),    ṽ_i' −= z_i − p_i,    z_i' = −e_i
/// ```
///
/// (uniform gains k, k_p on a 0/1 graph a: Λ = k Λ_a, Π = k_p Λ_a, the former law
/// `z' = −k e_a`, `V* = V_r + z − k_p e_a`). Since k is symmetric, 1ᵀ Λ = 0 and Σ z_i is
/// conserved (a zero eigenvalue that is no instability: it only moves the mean reference,
/// and starts at 0). The returned system uses coordinates `z = Q ζ` with
/// `Q ∈ ℝ^{N×(N−1)}` the orthonormal Helmert basis of 1^⊥, so its state is
/// `[x̃ (3N + L), ζ (N − 1)]`, its `A` is Hurwitz exactly when the secondary loop is
/// stable, and its `E` extends [`error_system_with_loads`]'s by zero rows.
#[allow(non_snake_case)]
pub fn secondary_error_system(
    microgrid: &Microgrid,
    y_load: &DVector<f64>,
    gains: &Gains,
    secondary: &super::SecondaryGains,
) -> ErrorSystem {
    let n = microgrid.n_dgs();
    let nl = microgrid.n_lines();
    let base = error_system_with_loads(microgrid, y_load, gains);
    let ne = 3 * n + nl;
    let rated = microgrid.i_rated();
    let (k, kp) = secondary.matrices(n, &[]);
    let per_unit_laplacian = |g: &DMatrix<f64>| {
        let mut m = DMatrix::<f64>::zeros(n, n);
        for i in 0..n {
            for j in (0..n).filter(|&j| j != i) {
                m[(i, i)] += g[(i, j)] / rated[i];
                m[(i, j)] -= g[(i, j)] / rated[j];
            }
        }
        m
    };
    let (lambda, pi) = (per_unit_laplacian(&k), per_unit_laplacian(&kp));
    // full matrix over [x̃, z]
    let mut full = DMatrix::zeros(ne + n, ne + n);
    full.view_mut((0, 0), (ne, ne)).copy_from(&base.A);
    for (i, dg) in microgrid.dgs.iter().enumerate() {
        let alpha = 1.0 - gains.kp[i];
        full[(it_index(i), ne + i)] += alpha / dg.l_t;
        full[(int_index(i), ne + i)] -= 1.0;
        for j in 0..n {
            let shift = pi[(i, j)];
            full[(it_index(i), it_index(j))] -= alpha * shift / dg.l_t;
            full[(int_index(i), it_index(j))] += shift;
            full[(ne + i, it_index(j))] = -lambda[(i, j)];
        }
    }
    let q = helmert_basis(n);
    let mut t = DMatrix::zeros(ne + n, ne + n - 1);
    t.view_mut((0, 0), (ne, ne)).fill_with_identity();
    t.view_mut((ne, ne), (n, n - 1)).copy_from(&q);
    let A = t.transpose() * full * &t;
    let mut E = DMatrix::zeros(ne + n - 1, base.E.ncols());
    E.view_mut((0, 0), (ne, base.E.ncols())).copy_from(&base.E);
    ErrorSystem { A, E }
}

/// An orthonormal basis of the vectors with zero sum (columns q_k = (1, …, 1, −k, 0, …) /
/// sqrt(k (k + 1)), k = 1 … N − 1).
pub fn helmert_basis(n: usize) -> DMatrix<f64> {
    let mut q = DMatrix::zeros(n, n.saturating_sub(1));
    for k in 1..n {
        let norm = ((k * (k + 1)) as f64).sqrt();
        for r in 0..k {
            q[(r, k - 1)] = 1.0 / norm;
        }
        q[(k, k - 1)] = -(k as f64) / norm;
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Microgrid {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-4dg.json");
        Microgrid::from_path(&path).unwrap()
    }

    #[test]
    fn consensus_rows_vanish_at_proportional_sharing() {
        let m = grid();
        let n = m.n_dgs();
        let k = DMatrix::from_fn(
            n,
            n,
            |i, j| if i == j { 0.0 } else { (1 + i + 2 * j) as f64 },
        );
        let c = consensus_matrix(&m, &k);
        // Ĩ_t = I_rated · s for any s: every DG's per-unit current is equal, so u_G = 0
        let shared = m.i_rated() * 0.37;
        assert!((c * shared).amax() < 1e-12);
    }

    #[test]
    fn dimensions_and_line_coupling_are_antisymmetric_up_to_capacitance() {
        let m = grid();
        let n = m.n_dgs();
        let g = Gains {
            kp: vec![-1.0; n],
            ki: vec![-10.0; n],
            kc: vec![-2.0; n],
            k: DMatrix::zeros(n, n),
        };
        let s = error_system(&m, &g);
        assert_eq!(s.n_states(), 3 * n + m.n_lines());
        assert_eq!(s.n_disturbances(), 2 * n + m.n_lines());
        // C_ti A[v_i, I_l] = −B_il = −L_l A[I_l, v_i]: the lossless part of the network
        for (i, dg) in m.dgs.iter().enumerate() {
            for (l, line) in m.lines.iter().enumerate() {
                let a = dg.c_t * s.A[(v_index(i), line_index(n, l))];
                let b = line.l * s.A[(line_index(n, l), v_index(i))];
                assert!((a + b).abs() < 1e-12);
            }
        }
    }

    /// kC enters only the diagonal entry of each converter current, as kC/L_t; the load only
    /// through −g/C_t on the voltage diagonal (the envelope's uncertainty channel).
    #[test]
    fn current_feedback_and_load_enter_one_diagonal_entry_each() {
        let m = grid();
        let n = m.n_dgs();
        let gains = |kc: f64| Gains {
            kp: vec![-3.0; n],
            ki: vec![-40.0; n],
            kc: vec![kc; n],
            k: DMatrix::from_fn(n, n, |i, j| if i == j { 0.0 } else { 0.5 }),
        };
        let y = m.incremental_conductance();
        let base = error_system_with_loads(&m, &y, &gains(0.0)).A;
        let with = error_system_with_loads(&m, &y, &gains(-2.5)).A;
        let loaded = error_system_with_loads(&m, &(y.clone() * 2.0), &gains(0.0)).A;
        for r in 0..base.nrows() {
            for c in 0..base.ncols() {
                let d = with[(r, c)] - base[(r, c)];
                let dl = loaded[(r, c)] - base[(r, c)];
                match (0..n).find(|&i| r == it_index(i) && c == it_index(i)) {
                    Some(i) => assert!((d + 2.5 / m.dgs[i].l_t).abs() < 1e-9),
                    None => assert_eq!(d, 0.0, "({r}, {c})"),
                }
                match (0..n).find(|&i| r == v_index(i) && c == v_index(i)) {
                    Some(i) => assert!((dl + y[i] / m.dgs[i].c_t).abs() < 1e-12),
                    None => assert_eq!(dl, 0.0, "({r}, {c})"),
                }
            }
        }
    }
}
