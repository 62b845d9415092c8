//! The equilibrium: paper Lemma 1, Remark 2 and Theorem 1.
//!
//! With the disturbances at zero, the closed loop (paper Eq. (8)) has an equilibrium with
//! `V_E = V_r` (the integrators force it), and KCL at every PCC and Ohm's law on every line
//! give (Lemma 1)
//!
//! ```text
//!   I_tE = (B R⁻¹ Bᵀ + Y_L) V_r + Ī_L,        Ī_E = R⁻¹ Bᵀ V_r,        u_E = V_r + R_t I_tE.
//! ```
//!
//! Proportional sharing (Remark 2) asks `I_tE = P_n 1 I_s`, with `P_n = diag(I_rated,i)` in
//! amperes (the per-unit base of the microgrid format: `I_rated,i = p_rated,i /
//! v_nominal`), hence the steady-state input `u_iS = V_ri + R_ti I_rated,i I_s`. Theorem 1
//! picks `V_r` and `I_s` by the convex QP
//!
//! ```text
//!   min  α_V ‖V_r − V̄_r 1‖² + α_I I_s
//!   s.t. P_n 1 I_s − (B R⁻¹ Bᵀ + Y_L) V_r = Ī_L,   v_min ≤ V_r ≤ v_max,   0 ≤ I_s ≤ 1.
//! ```
//!
//! In Clarabel's form (`min ½ xᵀPx + qᵀx`, `Ax + s = b`, `s ∈ K`) with `x = [V_r; I_s]`:
//! `P = diag(2α_V, …, 2α_V, 0)`, `q = [−2α_V V̄_r 1; α_I]` (the constant `α_V N V̄_r²` is
//! dropped), the N equality rows in a zero cone and the 2N + 2 bounds in a non-negative cone.
//!
//! The solver's answer satisfies the equality only to its tolerance; a final minimum-norm
//! correction of the variables that are not at a bound makes Lemma 1 hold to rounding.
//! When the QP is infeasible, relaxed problems tell which limit binds: the rating
//! (`I_s ≤ 1`) or the voltage band.
//!
//! The converters' own limits (FORMAT.md, per DG: a buck converter commands
//! `0 ≤ u_i ≤ v_in,i`, its current stays within `|I_ti| ≤ i_max,i`) are checked on the
//! solution: an equilibrium that needs `u_iS > v_in,i` or `I_tiE > i_max,i` is refused with
//! both numbers and the DG's name. (`u_iS ≥ 0` and `I_tiE ≥ 0` hold by construction:
//! `V_r ≥ v_min > 0`, `I_s ≥ 0`.) The controller's certificates are derived for the
//! unlimited closed loop, so an equilibrium on a limit would be outside what they cover.
//!
//! **Constant-power loads** (FORMAT.md `load.p`, which the paper sets to 0) draw P_L,i / V_i
//! at the equilibrium, so KCL reads `P_n 1 I_s = (B R⁻¹ Bᵀ + Y_L) V_r + Ī_L + P_L ⊘ V_r`,
//! no longer linear in V_r. It is solved by successive substitution: the QP above with the
//! constant-current load `Ī_L + P_L ⊘ V_r^(k)` gives V_r^(k+1), from V_r^(0) = v_nominal 1,
//! until `max |V_r^(k+1) − V_r^(k)| ≤ 10⁻¹² v_nominal` (at most 100 rounds; each round is
//! the convex QP, so every iterate satisfies the band and the rating). The map's
//! sensitivity is ‖(B R⁻¹ Bᵀ + Y_L)⁻¹ diag(P_L/V²)‖-sized, small against the line
//! conductances for loads within rating, so a few rounds suffice; if it does not settle the
//! error says so with the last step. A fixed point is Theorem 1's optimum for the loads
//! frozen at their currents there (not the optimum of the non-convex problem).
//!
//! Uses: `error`, `settings`. Used by: `synthesis` (every mode) and `dcmg equilibrium`.

use crate::error::DesignError;
use crate::settings::{Validate, Validated};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use dcmg_fmu::design::Equilibrium;
use dcmg_fmu::Microgrid;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Weights of Theorem 1's objective.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EquilibriumSettings {
    /// Weight α_V on the voltage deviation ‖V_r − V̄_r‖² (1/V²).
    pub alpha_v: f64,
    /// Weight α_I on the sharing index I_s.
    pub alpha_i: f64,
}

impl Default for EquilibriumSettings {
    /// The paper's values (Sec. VI): α_V = 1, α_I = 0.1.
    fn default() -> Self {
        Self {
            alpha_v: 1.0,
            alpha_i: 0.1,
        }
    }
}

impl Validate for EquilibriumSettings {
    fn validate(&self) -> Result<(), String> {
        if !(self.alpha_v.is_finite()
            && self.alpha_v > 0.0
            && self.alpha_i.is_finite()
            && self.alpha_i > 0.0)
        {
            return Err(format!(
                "alpha_v and alpha_i must be finite and > 0, got alpha_v = {}, alpha_i = {}",
                self.alpha_v, self.alpha_i
            ));
        }
        Ok(())
    }
}

/// Theorem 1's solution with the derived equilibrium quantities.
#[derive(Debug, Clone, PartialEq)]
pub struct EquilibriumSolution {
    pub v_ref: DVector<f64>,
    pub i_s: f64,
    /// `I_tE = P_n 1 I_s` (A).
    pub i_t: DVector<f64>,
    /// `Ī_E = R⁻¹ Bᵀ V_r` (A).
    pub i_line: DVector<f64>,
    /// `u_S = V_r + R_t P_n 1 I_s` (V).
    pub u_s: DVector<f64>,
    /// Clarabel's status for the QP.
    pub status: String,
    pub iterations: u32,
    pub seconds: f64,
}

impl EquilibriumSolution {
    /// The `equilibrium` block of a design file.
    pub fn to_block(&self) -> Equilibrium {
        Equilibrium {
            v_ref: self.v_ref.iter().copied().collect(),
            i_s: self.i_s,
            i_t: self.i_t.iter().copied().collect(),
            i_line: self.i_line.iter().copied().collect(),
            u_s: self.u_s.iter().copied().collect(),
            extra: Default::default(),
        }
    }

    /// Largest residual of Lemma 1's rows (KCL at each PCC in A, Ohm on each line in A,
    /// the converter loop in V, and the sharing condition in A).
    pub fn lemma1_residual(&self, microgrid: &Microgrid) -> f64 {
        lemma1_residual(
            microgrid,
            &self.v_ref,
            self.i_s,
            &self.i_t,
            &self.i_line,
            &self.u_s,
        )
    }
}

/// Residual of Lemma 1 and Remark 2 for given equilibrium quantities (max-abs over all rows).
pub fn lemma1_residual(
    microgrid: &Microgrid,
    v_ref: &DVector<f64>,
    i_s: f64,
    i_t: &DVector<f64>,
    i_line: &DVector<f64>,
    u_s: &DVector<f64>,
) -> f64 {
    let b = microgrid.incidence();
    let y = microgrid.load_conductance();
    let il = microgrid.load_current();
    let p = DVector::from_iterator(microgrid.n_dgs(), microgrid.dgs.iter().map(|d| d.load.p));
    let rated = microgrid.i_rated();
    // KCL at each PCC: I_t − Y V − Ī_L − P_L/V − B Ī = 0
    let kcl = i_t - y.component_mul(v_ref) - &il - p.component_div(v_ref) - &b * i_line;
    // each line: R_l Ī_l − Σ_i B_il V_i = 0
    let r = DVector::from_iterator(microgrid.n_lines(), microgrid.lines.iter().map(|l| l.r));
    let ohm = r.component_mul(i_line) - b.transpose() * v_ref;
    // converter loop at rest: u − V − R_t I_t = 0
    let rt = DVector::from_iterator(microgrid.n_dgs(), microgrid.dgs.iter().map(|d| d.r_t));
    let loop_ = u_s - v_ref - rt.component_mul(i_t);
    // sharing: I_t − P_n 1 I_s = 0
    let sharing = i_t - &rated * i_s;
    [kcl.amax(), ohm.amax(), loop_.amax(), sharing.amax()]
        .into_iter()
        .fold(0.0, f64::max)
}

/// The constraint data `A_eq x = b_eq` of Theorem 1, `x = [V_r; I_s]`.
fn equality(microgrid: &Microgrid) -> (DMatrix<f64>, DVector<f64>) {
    let n = microgrid.n_dgs();
    let m = microgrid.line_laplacian() + DMatrix::from_diagonal(&microgrid.load_conductance());
    let rated = microgrid.i_rated();
    let mut a = DMatrix::zeros(n, n + 1);
    a.view_mut((0, 0), (n, n)).copy_from(&(-m));
    a.column_mut(n).copy_from(&rated);
    (a, microgrid.load_current())
}

/// Which bounds of Theorem 1 are imposed.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    band: bool,
    rating: bool,
}

struct QpResult {
    x: DVector<f64>,
    status: SolverStatus,
    iterations: u32,
    seconds: f64,
}

fn dense_to_csc(m: &DMatrix<f64>) -> CscMatrix<f64> {
    let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            if m[(i, j)] != 0.0 {
                rows.push(i);
                cols.push(j);
                vals.push(m[(i, j)]);
            }
        }
    }
    CscMatrix::new_from_triplets(m.nrows(), m.ncols(), rows, cols, vals)
}

#[allow(non_snake_case)]
fn solve_qp(
    microgrid: &Microgrid,
    settings: &EquilibriumSettings,
    bounds: Bounds,
) -> Result<QpResult, DesignError> {
    let n = microgrid.n_dgs();
    let nx = n + 1;
    let mut P = DMatrix::zeros(nx, nx);
    let mut q = vec![0.0; nx];
    for i in 0..n {
        P[(i, i)] = 2.0 * settings.alpha_v;
        q[i] = -2.0 * settings.alpha_v * microgrid.v_nominal;
    }
    q[n] = settings.alpha_i;

    let (a_eq, b_eq) = equality(microgrid);
    let mut rows: Vec<DVector<f64>> = Vec::new();
    let mut rhs: Vec<f64> = Vec::new();
    let unit = |k: usize, sign: f64| {
        let mut r = DVector::zeros(nx);
        r[k] = sign;
        r
    };
    if bounds.band {
        for i in 0..n {
            rows.push(unit(i, 1.0));
            rhs.push(microgrid.v_max);
            rows.push(unit(i, -1.0));
            rhs.push(-microgrid.v_min);
        }
    } else {
        // keep the voltages positive so the relaxed problem stays physical
        for i in 0..n {
            rows.push(unit(i, -1.0));
            rhs.push(0.0);
        }
    }
    if bounds.rating {
        rows.push(unit(n, 1.0));
        rhs.push(1.0);
    }
    rows.push(unit(n, -1.0));
    rhs.push(0.0);

    let n_ineq = rows.len();
    let mut A = DMatrix::zeros(n + n_ineq, nx);
    A.view_mut((0, 0), (n, nx)).copy_from(&a_eq);
    for (k, r) in rows.iter().enumerate() {
        A.row_mut(n + k).copy_from(&r.transpose());
    }
    let mut b: Vec<f64> = b_eq.iter().copied().collect();
    b.extend(rhs);
    let cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(n), NonnegativeConeT(n_ineq)];

    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .tol_ktratio(1e-10)
        .max_iter(200)
        // QDLDL, as before Clarabel's faer factorisation was built in for the limits
        // certificate ("auto" would pick faer for large KKT systems)
        .direct_solve_method("qdldl".to_string())
        .build()
        .expect("valid Clarabel settings");
    let P_csc = dense_to_csc(&P.upper_triangle());
    let A_csc = dense_to_csc(&A);
    let mut solver = DefaultSolver::new(&P_csc, &q, &A_csc, &b, &cones, settings).map_err(|e| {
        DesignError::Solver {
            stage: "equilibrium",
            message: format!("{e:?}"),
        }
    })?;
    solver.solve();
    Ok(QpResult {
        x: DVector::from_vec(solver.solution.x.clone()),
        status: solver.solution.status,
        iterations: solver.solution.iterations,
        seconds: solver.solution.solve_time,
    })
}

fn solved(status: SolverStatus) -> bool {
    matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved)
}

/// Make `A_eq x = b_eq` hold to rounding by the minimum-norm change of the variables that are
/// not at one of their bounds.
fn polish(microgrid: &Microgrid, x: &mut DVector<f64>) {
    let n = microgrid.n_dgs();
    let (a, b) = equality(microgrid);
    let tol = 1e-7;
    let free: Vec<usize> = (0..=n)
        .filter(|&k| {
            if k < n {
                (x[k] - microgrid.v_min).abs() > tol && (x[k] - microgrid.v_max).abs() > tol
            } else {
                x[k].abs() > tol && (x[k] - 1.0).abs() > tol
            }
        })
        .collect();
    if free.is_empty() {
        return;
    }
    let a_free = DMatrix::from_fn(n, free.len(), |i, c| a[(i, free[c])]);
    for _ in 0..3 {
        let residual = &b - &a * &*x;
        let Ok(pinv) = a_free.clone().pseudo_inverse(1e-12) else {
            return;
        };
        let delta = pinv * residual;
        for (c, &k) in free.iter().enumerate() {
            x[k] += delta[c];
        }
    }
}

/// Rounds and tolerance (relative to v_nominal) of the constant-power fixed point.
const CPL_ROUNDS: usize = 100;
const CPL_TOL: f64 = 1e-12;

/// Solve Theorem 1 and derive the equilibrium. Infeasible problems are diagnosed; with
/// constant-power loads, by successive substitution (module doc).
pub fn solve(
    microgrid: &Microgrid,
    settings: &Validated<EquilibriumSettings>,
) -> Result<EquilibriumSolution, DesignError> {
    if microgrid.dgs.iter().all(|d| d.load.p == 0.0) {
        return solve_linear(microgrid, settings);
    }
    let n = microgrid.n_dgs();
    let mut v = DVector::from_element(n, microgrid.v_nominal);
    let mut frozen = microgrid.clone();
    let (mut iterations, mut seconds, mut step) = (0, 0.0, f64::INFINITY);
    for _ in 0..CPL_ROUNDS {
        for (d, (orig, &vi)) in frozen
            .dgs
            .iter_mut()
            .zip(microgrid.dgs.iter().zip(v.iter()))
        {
            d.load.i = orig.load.i + orig.load.p / vi;
            d.load.p = 0.0;
        }
        let mut s = solve_linear(&frozen, settings)?;
        iterations += s.iterations;
        seconds += s.seconds;
        step = (&s.v_ref - &v).amax();
        v = s.v_ref.clone();
        if step <= CPL_TOL * microgrid.v_nominal {
            s.iterations = iterations;
            s.seconds = seconds;
            return Ok(s);
        }
    }
    Err(DesignError::Infeasible {
        stage: "equilibrium",
        reason: format!(
            "with the constant-power loads the equilibrium's fixed point did not settle in \
             {CPL_ROUNDS} rounds (last change of V_r {step:.3e} V); the loads may be beyond what \
             the network can carry"
        ),
    })
}

/// Theorem 1 for linear loads (constant impedance and current).
fn solve_linear(
    microgrid: &Microgrid,
    settings: &Validated<EquilibriumSettings>,
) -> Result<EquilibriumSolution, DesignError> {
    let n = microgrid.n_dgs();
    let full = solve_qp(
        microgrid,
        settings,
        Bounds {
            band: true,
            rating: true,
        },
    )?;
    if !solved(full.status) {
        return Err(diagnose(microgrid, settings, full.status));
    }
    let mut x = full.x;
    polish(microgrid, &mut x);
    let v_ref = x.rows(0, n).into_owned();
    let i_s = x[n];
    let rated = microgrid.i_rated();
    let i_t = &rated * i_s;
    let b = microgrid.incidence();
    let r_inv = DVector::from_iterator(
        microgrid.n_lines(),
        microgrid.lines.iter().map(|l| 1.0 / l.r),
    );
    let i_line = (b.transpose() * &v_ref).component_mul(&r_inv);
    let rt = DVector::from_iterator(n, microgrid.dgs.iter().map(|d| d.r_t));
    let u_s = &v_ref + rt.component_mul(&i_t);
    check_converter_limits(microgrid, &u_s, &i_t)?;
    Ok(EquilibriumSolution {
        v_ref,
        i_s,
        i_t,
        i_line,
        u_s,
        status: format!("{:?}", full.status),
        iterations: full.iterations,
        seconds: full.seconds,
    })
}

/// Refuse an equilibrium that needs a converter beyond its input voltage or current limit.
fn check_converter_limits(
    microgrid: &Microgrid,
    u_s: &DVector<f64>,
    i_t: &DVector<f64>,
) -> Result<(), DesignError> {
    for (i, dg) in microgrid.dgs.iter().enumerate() {
        let (v_in, i_max) = (microgrid.v_in(i), microgrid.i_max(i));
        if u_s[i] > v_in {
            return Err(DesignError::Infeasible {
                stage: "equilibrium",
                reason: format!(
                    "{}: the equilibrium needs the voltage command u_S = {:.4} V above the converter's \
                     input voltage v_in = {v_in} V",
                    dg.id, u_s[i]
                ),
            });
        }
        if i_t[i] > i_max {
            return Err(DesignError::Infeasible {
                stage: "equilibrium",
                reason: format!(
                    "{}: the equilibrium needs the converter current I_t = {:.4} A above the converter's \
                     current limit i_max = {i_max} A",
                    dg.id, i_t[i]
                ),
            });
        }
    }
    Ok(())
}

/// Explain an infeasible Theorem 1 by relaxing one limit at a time.
fn diagnose(
    microgrid: &Microgrid,
    settings: &EquilibriumSettings,
    status: SolverStatus,
) -> DesignError {
    let n = microgrid.n_dgs();
    let total_rated: f64 = microgrid.i_rated().sum();
    let no_rating = solve_qp(
        microgrid,
        settings,
        Bounds {
            band: true,
            rating: false,
        },
    );
    if let Ok(r) = &no_rating {
        if solved(r.status) {
            let i_s = r.x[n];
            return DesignError::Infeasible {
                stage: "equilibrium",
                reason: format!(
                    "the loads exceed the DGs' capacity: proportional sharing inside the voltage band \
                     needs I_s = {i_s:.4} > 1, i.e. {:.2} A of converter current against {total_rated:.2} A rated \
                     (solver status {status:?})",
                    i_s * total_rated
                ),
            };
        }
    }
    let no_band = solve_qp(
        microgrid,
        settings,
        Bounds {
            band: false,
            rating: true,
        },
    );
    if let Ok(r) = &no_band {
        if solved(r.status) {
            let worst = (0..n)
                .map(|i| {
                    let v = r.x[i];
                    let outside = if v < microgrid.v_min {
                        microgrid.v_min - v
                    } else {
                        (v - microgrid.v_max).max(0.0)
                    };
                    (i, v, outside)
                })
                .max_by(|a, b| a.2.total_cmp(&b.2))
                .expect("at least two DGs");
            return DesignError::Infeasible {
                stage: "equilibrium",
                reason: format!(
                    "the voltage band [{}, {}] V is too narrow: proportional sharing within rating needs \
                     V_r of {} = {:.4} V (solver status {status:?})",
                    microgrid.v_min, microgrid.v_max, microgrid.dgs[worst.0].id, worst.1
                ),
            };
        }
    }
    DesignError::Infeasible {
        stage: "equilibrium",
        reason: format!(
            "no reference voltages in [{}, {}] V give proportional sharing within rating, even with one of \
             the two limits relaxed: the loads are beyond capacity and the band is too narrow (solver status {status:?})",
            microgrid.v_min, microgrid.v_max
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_example as example;

    #[test]
    fn shipped_examples_satisfy_lemma_1() {
        for name in ["paper-4dg", "paper-4dg-varied", "paper-10dg"] {
            let m = example(name);
            let s = solve(&m, &Validated::default()).unwrap();
            assert!(
                s.lemma1_residual(&m) < 1e-9,
                "{name}: residual {}",
                s.lemma1_residual(&m)
            );
            assert!(s
                .v_ref
                .iter()
                .all(|&v| v >= m.v_min - 1e-9 && v <= m.v_max + 1e-9));
            assert!((0.0..=1.0).contains(&s.i_s));
        }
    }

    /// The optimum is a KKT point: with the band inactive, the feasible set is the line
    /// V_r(s) = M⁻¹(P_n 1 s − Ī_L) and the derivative of the objective along it must vanish.
    #[test]
    fn optimum_is_stationary_along_the_feasible_line() {
        let m = example("paper-4dg");
        let st = Validated::<EquilibriumSettings>::default();
        let s = solve(&m, &st).unwrap();
        let mm = m.line_laplacian() + DMatrix::from_diagonal(&m.load_conductance());
        let dir = mm.clone().lu().solve(&m.i_rated()).unwrap();
        let grad = 2.0 * st.alpha_v * (s.v_ref.add_scalar(-m.v_nominal)).dot(&dir) + st.alpha_i;
        assert!(grad.abs() < 1e-6, "directional derivative {grad}");
    }

    /// Constant-power loads: the fixed point satisfies KCL with the P_L/V_r currents (the
    /// residual is computed from Lemma 1 with them, not from the frozen loads), and it is
    /// the linear solution for the constant-current load that draws the same currents.
    #[test]
    fn constant_power_loads_enter_kcl() {
        let base = example("paper-4dg");
        let mut m = base.clone();
        for (k, dg) in m.dgs.iter_mut().enumerate() {
            dg.load.p = 40.0 * (k + 1) as f64;
        }
        let s = solve(&m, &Validated::default()).unwrap();
        assert!(s.lemma1_residual(&m) < 1e-9, "{}", s.lemma1_residual(&m));
        // the P = 0 solution does not satisfy it, and needs less current
        let s0 = solve(&base, &Validated::default()).unwrap();
        assert!(s0.lemma1_residual(&m) > 1.0 && s.i_s > s0.i_s);
        // total power balance: Σ V_r I_tE = Σ (Y V² + Ī V + P) + line losses
        let lines: f64 = m
            .lines
            .iter()
            .zip(s.i_line.iter())
            .map(|(l, i)| l.r * i * i)
            .sum();
        let loads: f64 = (0..m.n_dgs())
            .map(|i| {
                let (v, l) = (s.v_ref[i], &m.dgs[i].load);
                l.conductance() * v * v + l.i * v + l.p
            })
            .sum();
        let supplied = s.v_ref.dot(&s.i_t);
        assert!(
            (supplied - loads - lines).abs() < 1e-8 * supplied,
            "{supplied} vs {}",
            loads + lines
        );
        // the same currents as a constant-current load give the same equilibrium
        let mut frozen = base.clone();
        for (i, dg) in frozen.dgs.iter_mut().enumerate() {
            dg.load.i += m.dgs[i].load.p / s.v_ref[i];
        }
        let sf = solve(&frozen, &Validated::default()).unwrap();
        assert!((&sf.v_ref - &s.v_ref).amax() < 1e-9 && (sf.i_s - s.i_s).abs() < 1e-9);
    }

    #[test]
    fn constant_power_beyond_rating_names_the_rating() {
        let mut m = example("paper-4dg");
        for dg in &mut m.dgs {
            dg.load.p = 2.0 * dg.p_rated;
        }
        let e = solve(&m, &Validated::default()).unwrap_err().to_string();
        assert!(e.starts_with("equilibrium: infeasible:"), "{e}");
    }

    #[test]
    fn overload_names_the_rating() {
        let mut m = example("paper-4dg");
        for dg in &mut m.dgs {
            dg.load.i = 40.0;
        }
        let e = solve(&m, &Validated::default()).unwrap_err().to_string();
        assert!(e.contains("exceed the DGs' capacity"), "{e}");
        assert!(e.starts_with("equilibrium: infeasible:"), "{e}");
    }

    /// paper-4dg at nominal load, DG2 with a lossy converter (R_t = 0.5 Ω, which Theorem 1's
    /// QP does not see): I_tE and u_S recomputed here from Lemma 1 (the grid's conductance
    /// matrix), then valid microgrids with limits just below them are refused by name.
    #[test]
    fn equilibria_beyond_a_converter_limit_are_refused_by_name() {
        let mut m = example("paper-4dg");
        m.dgs[1].r_t = 0.5;
        let s = solve(&m, &Validated::default()).unwrap();
        // independent: I_tE = (B R^-1 B' + Y_L) V_r + I_L, u_S = V_r + R_t I_tE
        let mm = m.line_laplacian() + DMatrix::from_diagonal(&m.load_conductance());
        let i_t = &mm * &s.v_ref + m.load_current();
        let u_2 = s.v_ref[1] + 0.5 * i_t[1];
        assert!((u_2 - s.u_s[1]).abs() < 1e-9);
        // the defaults (120 V, 1.5 I_rated) leave room
        assert!(u_2 < 120.0 && i_t[2] < 1.5 * m.dgs[2].p_rated / m.v_nominal);

        let mut low_v = m.clone();
        low_v.dgs[1].v_in = Some(u_2 - 0.01);
        low_v.validate("low_v").unwrap();
        let e = solve(&low_v, &Validated::default())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("equilibrium: infeasible: DG2:"), "{e}");
        assert!(e.contains(&format!("u_S = {u_2:.4} V")), "{e}");
        assert!(e.contains(&format!("v_in = {} V", u_2 - 0.01)), "{e}");

        let mut low_i = m.clone();
        low_i.dgs[2].i_max = Some(0.99 * i_t[2]);
        low_i.validate("low_i").unwrap();
        let e = solve(&low_i, &Validated::default())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("equilibrium: infeasible: DG3:"), "{e}");
        assert!(e.contains(&format!("I_t = {:.4} A", i_t[2])), "{e}");
        assert!(e.contains("current limit i_max"), "{e}");

        // just above both: solved, the same equilibrium
        let mut room = m.clone();
        room.dgs[1].v_in = Some(u_2 + 0.01);
        room.dgs[2].i_max = Some(1.01 * i_t[2]);
        assert_eq!(solve(&room, &Validated::default()).unwrap().u_s, s.u_s);
    }

    #[test]
    fn narrow_band_names_the_band() {
        let mut m = example("paper-4dg-varied");
        // an almost empty band with unequal loads: sharing needs unequal voltages
        m.v_min = m.v_nominal - 1e-4;
        m.v_max = m.v_nominal + 1e-4;
        m.dgs[0].load.i = 0.0;
        m.dgs[3].load.i = 9.0;
        let e = solve(&m, &Validated::default()).unwrap_err().to_string();
        assert!(e.contains("too narrow"), "{e}");
    }

    #[test]
    fn no_impedance_load_is_still_solved() {
        let mut m = example("paper-4dg");
        for dg in &mut m.dgs {
            dg.load.r = None;
        }
        let s = solve(&m, &Validated::default()).unwrap();
        assert!(s.lemma1_residual(&m) < 1e-9);
        let demand: f64 = m.load_current().sum();
        assert!((s.i_s - demand / m.i_rated().sum()).abs() < 1e-9);
    }

    #[test]
    fn bad_weights_are_refused() {
        let e = Validated::new(EquilibriumSettings {
            alpha_v: 0.0,
            alpha_i: 0.1,
        })
        .unwrap_err();
        assert!(e.to_string().contains("alpha_v"));
    }
}
