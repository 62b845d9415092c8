//! `paper` mode: the paper's pipeline (Sec. V–VI), with its printed errors corrected only
//! where the printed form cannot be evaluated, and its certificate status reported as it is.
//!
//! Uses: `error`, `settings`, `linalg`, `verify`, `equilibrium`, `lmi`, `synthesis::graph`,
//! `synthesis::shared`. Used by: `synthesis`.
//!
//! 1. **Lines** (Lemma "LineDissipativityStep"): each line error subsystem
//!    `Ĩ_l' = −(R_l/L_l) Ĩ_l + (1/L_l) ū_l` (input ū_l the voltage across it) is
//!    IF-OFP(ν̄_l, ρ̄_l) iff ∃ P̄_l > 0:
//!    `[[2P̄R/L − ρ̄, −P̄/L + ½], [·, −ν̄]] ⪰ 0`. The printed choice ν̄ = 0 gives
//!    X̄¹¹ = −p̄ν̄ = 0, an all-zero block row of W, so W ≻ 0 is impossible; we fix
//!    ν̄_l = `nu_line` < 0 and maximise ρ̄ with the LMI (analytic optimum
//!    ρ̄ = R(1 + R|ν̄|) at P̄ = L(½ + R|ν̄|), checked in the tests).
//! 2. **Local** (Theorem 4 / Corollary 1): per DG (all DGs in one block-diagonal solve), with `A_i`, `B_i` of Eq. (20),
//!    `[[ρ̃I, P, 0], [P, −He(A P + B K̃), −I + P/2], [0, ·, −νI]] ≻ 0`, `P ≻ 0`,
//!    `K_i0 = K̃ P⁻¹`, ρ = 1/ρ̃, objective min ρ̃ − ν. A free K̃ gives a full 1×3 state
//!    feedback; to obtain the PI pattern `[kP 0 kI]` we restrict P to the pattern
//!    `P₀₁ = P₁₂ = 0` and `K̃ = [k̃₁ 0 k̃₃]` (then P⁻¹ has the same pattern and
//!    `K̃P⁻¹` has a zero middle entry): a convex, conservative restriction. Corollary 1 is
//!    an equivalence, so (ν_i, 1/ρ̃_i) are the PI loop's own indices; [`analysis_indices`]
//!    (Prop. 1, `[[−He(P A_cl) − ρI, −P + ½I], [·, −νI]] ⪰ 0`) re-checks them in the tests.
//!    The coupled necessary conditions of Lemma 5 /
//!    Eq. (48) are not imposed (their printed 6×6 form mixes 3-vectors and scalars); W's
//!    own principal minors are reported instead.
//! 3. **Global** (Theorem 3): W of Eq. (46) with x = error states, z_c = all error
//!    states (H = I, H̄ = I), w = (w_v, w_c per DG, w̄ per line) — the third, always-zero
//!    component of the printed w_i is dropped, and the line disturbance enters in the line's
//!    input units (Ē = 1; the printed Ē = 1/L_l contradicts the line's own input ū_l).
//!    Decision variables Q_I (the (2,2) entries of Q = X_p¹¹ K), γ̃, and the symmetric slack
//!    s_W (by default s_W = s·I, see `full_slack`); p_i and p̄_l are the fixed design parameters of the paper's overview. Objective
//!    `Σ c_ij |Q_ij| + c₁ γ̃ + α tr(s_W)`, constraints `W + s_W ⪰ εI`, `s_W ⪰ 0`,
//!    `tr(s_W) ≤ η`, `0 ≤ γ̃ ≤ γ̄`, `Q_I P_n 1 = 0`. Then `K = (X_p¹¹)⁻¹Q`, i.e.
//!    `k_ij = Q_I[i,j] L_ti P_nj / (−p_i ν_i)` (the printed K_ij carries the opposite sign of
//!    the controller (12); we use the sign of (12)).
//!
//!    W is one PSD cone with s as a variable at every size: it is sparse and Clarabel's
//!    chordal decomposition splits it into its cliques. Only if `max_sdp_dim` is set and
//!    W is larger, the rows of W that hold no decision variable (all but the I_t rows of
//!    the first and fourth block rows and the w rows) are eliminated exactly by a Schur
//!    complement, `W ≻ 0 ⇔ W_SS ≻ 0 and W_TT − W_TS W_SS⁻¹ W_ST ≻ 0`, with a bisection on
//!    s; if the constant part W_SS is not positive definite the LMI is infeasible for every
//!    choice of the variables and the stage reports its smallest eigenvalue and worst 2×2
//!    minor.
//! 4. **Verification**: λmin(W) at the solution without slack, tr(s_W), the true H∞ norm
//!    to all error states vs the reported γ = √γ̃, eigenvalues; `holds` only if all agree.

#![allow(clippy::needless_range_loop)] // index loops mirror the paper's subscripts

use super::graph::{is_physical, Graph};
use super::shared::{self, Progress};
use crate::equilibrium::EquilibriumSettings;
use crate::error::DesignError;
use crate::lmi::{Affine, Lmi, MatExpr, SolveOptions};
use crate::settings::{Validate, Validated};
use crate::verify::{self, Output};
use dcmg_fmu::design::{Design, Extra};
use dcmg_fmu::model::equations::{it_index, v_index, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::time::Instant;

/// Knobs of the paper's pipeline (defaults: the paper's Sec. VI values where it gives them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperSettings {
    pub graph: Graph,
    /// Design parameter p_i of every DG.
    pub p_dg: f64,
    /// Design parameter p̄_l of every line.
    pub p_line: f64,
    /// The line index ν̄_l (< 0).
    pub nu_line: f64,
    /// Weight c_1 of γ̃.
    pub c1: f64,
    /// Link cost c_ij of a physical link.
    pub c_link: f64,
    /// Cost factor of a non-physical link (soft graph).
    pub soft_factor: f64,
    /// Slack penalty α.
    pub alpha: f64,
    /// Slack bound η on tr(s_W).
    pub eta: f64,
    /// Upper bound γ̄ on γ̃.
    pub gamma_bar: f64,
    /// Use the slack s_W (as printed).
    pub slack: bool,
    /// The slack as a full symmetric matrix (as printed; a second dense PSD cone, slow)
    /// instead of a multiple of the identity s·I (one cone; tr(s_W) = dim·s).
    pub full_slack: bool,
    /// |k_ij| (V) below which a link counts as absent.
    pub prune_absolute: f64,
    /// Strictness margin ε of the strict LMIs.
    pub epsilon: f64,
    /// Largest W posed as one PSD cone; larger ones are Schur-reduced (`None`, the
    /// default: never — W is sparse and Clarabel's chordal decomposition splits it).
    pub max_sdp_dim: Option<usize>,
    /// Relative |k_ij| below which a link counts as absent.
    pub prune_relative: f64,
}

impl Default for PaperSettings {
    fn default() -> Self {
        Self {
            graph: Graph::Hard,
            p_dg: 0.1,
            p_line: 0.01,
            nu_line: -0.01,
            c1: 1.0,
            c_link: 1.0,
            soft_factor: 3.0,
            alpha: 1.0,
            eta: 1e12,
            gamma_bar: 1e8,
            slack: true,
            full_slack: false,
            prune_absolute: 1e-6,
            epsilon: 1e-8,
            max_sdp_dim: None,
            prune_relative: 1e-6,
        }
    }
}

impl Validate for PaperSettings {
    fn validate(&self) -> Result<(), String> {
        if !(self.nu_line < 0.0 && self.nu_line.is_finite()) {
            return Err(format!(
                "nu_line must be < 0 (ν̄ = 0 makes X̄¹¹ = −p̄ν̄ = 0 and W singular), got {}",
                self.nu_line
            ));
        }
        for (v, name) in [
            (self.p_dg, "p_dg"),
            (self.p_line, "p_line"),
            (self.c1, "c1"),
            (self.alpha, "alpha"),
            (self.eta, "eta"),
            (self.gamma_bar, "gamma_bar"),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(format!("{name} must be > 0, got {v}"));
            }
        }
        if !(self.c_link >= 0.0 && self.soft_factor >= 0.0 && self.epsilon >= 0.0) {
            return Err("c_link, soft_factor and epsilon must be ≥ 0".into());
        }
        Ok(())
    }
}

/// Line indices (ν̄, ρ̄) by the line lemma with ν̄ fixed.
pub fn line_indices(microgrid: &Microgrid, nu_line: f64) -> Result<Vec<(f64, f64)>, DesignError> {
    let mut out = Vec::new();
    for line in &microgrid.lines {
        let mut lmi = Lmi::new();
        let p = lmi.scalar();
        let rho = lmi.scalar();
        let mut m = MatExpr::zeros(2, 2);
        *m.get_mut(0, 0) = Affine::term(p, 2.0 * line.r / line.l).add(&Affine::term(rho, -1.0));
        let off = Affine::term(p, -1.0 / line.l).add(&Affine::constant(0.5));
        *m.get_mut(0, 1) = off.clone();
        *m.get_mut(1, 0) = off;
        *m.get_mut(1, 1) = Affine::constant(-nu_line);
        lmi.psd(m);
        lmi.nonneg(Affine::var(p));
        lmi.minimize(&Affine::var(rho), -1.0);
        let s = lmi.solve_stage("lines", &SolveOptions::new(1e-10, 100), || {
            format!("line {}: line lemma LMI", line.id)
        })?;
        out.push((nu_line, s.x[rho.0]));
    }
    Ok(out)
}

/// The open-loop A_i, B_i of Eq. (20) (state [V, I_t, v]).
fn dg_matrices(dg: &dcmg_fmu::microgrid::Dg) -> (DMatrix<f64>, DMatrix<f64>) {
    let y = dg.load.conductance();
    let a = DMatrix::from_row_slice(
        3,
        3,
        &[
            -y / dg.c_t,
            1.0 / dg.c_t,
            0.0,
            -1.0 / dg.l_t,
            -dg.r_t / dg.l_t,
            0.0,
            1.0,
            0.0,
            0.0,
        ],
    );
    let b = DMatrix::from_row_slice(3, 1, &[0.0, 1.0 / dg.l_t, 0.0]);
    (a, b)
}

/// The local result of one DG.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalDesign {
    pub kp: f64,
    pub ki: f64,
    /// Indices from the synthesis LMI (ν, ρ = 1/ρ̃).
    pub synthesis_indices: (f64, f64),
    /// Indices used in W (those of the synthesis: the PI pattern is exact).
    pub nu: f64,
    pub rho: f64,
}

/// The decision variables of one DG's Theorem 4 LMI inside an [`Lmi`].
struct Theorem4 {
    p: MatExpr,
    kt: MatExpr,
    nu: crate::lmi::Var,
    rho_t: crate::lmi::Var,
}

/// Add one DG's Theorem 4 LMI with the PI pattern (its 9×9 and 3×3 cones and its
/// objective term ρ̃ − ν) to `lmi`.
fn pose_theorem4(lmi: &mut Lmi, dg: &dcmg_fmu::microgrid::Dg, eps: f64) -> Theorem4 {
    let (a, b) = dg_matrices(dg);
    // P with P01 = P12 = 0
    let p00 = Affine::var(lmi.scalar());
    let p11 = Affine::var(lmi.scalar());
    let p22 = Affine::var(lmi.scalar());
    let p02 = Affine::var(lmi.scalar());
    let mut p = MatExpr::zeros(3, 3);
    *p.get_mut(0, 0) = p00;
    *p.get_mut(1, 1) = p11;
    *p.get_mut(2, 2) = p22;
    *p.get_mut(0, 2) = p02.clone();
    *p.get_mut(2, 0) = p02;
    let k1 = lmi.scalar();
    let k3 = lmi.scalar();
    let mut kt = MatExpr::zeros(1, 3);
    *kt.get_mut(0, 0) = Affine::var(k1);
    *kt.get_mut(0, 2) = Affine::var(k3);
    let nu = lmi.scalar();
    let rho_t = lmi.scalar();
    let ap = MatExpr::left_mul(&a, &p).add(&MatExpr::left_mul(&b, &kt));
    let he = ap.add(&ap.transpose());
    let i3 = DMatrix::<f64>::identity(3, 3);
    let mut rho_block = MatExpr::zeros(3, 3);
    let mut nu_block = MatExpr::zeros(3, 3);
    for k in 0..3 {
        *rho_block.get_mut(k, k) = Affine::var(rho_t);
        *nu_block.get_mut(k, k) = Affine::term(nu, -1.0);
    }
    let off = MatExpr::from_const(&(-&i3)).add(&p.scale(0.5));
    let mut m = MatExpr::blocks(
        &[3, 3, 3],
        &[3, 3, 3],
        &[
            vec![Some(rho_block), Some(p.clone()), None],
            vec![Some(p.clone()), Some(he.scale(-1.0)), Some(off.clone())],
            vec![None, Some(off.transpose()), Some(nu_block)],
        ],
    );
    for k in 0..9 {
        m.get_mut(k, k)
            .add_assign_scaled(&Affine::constant(-eps), 1.0);
    }
    lmi.psd(m);
    let mut pe = p.clone();
    for k in 0..3 {
        pe.get_mut(k, k)
            .add_assign_scaled(&Affine::constant(-eps), 1.0);
    }
    lmi.psd(pe);
    lmi.minimize(&Affine::var(rho_t), 1.0);
    lmi.minimize(&Affine::var(nu), -1.0);
    Theorem4 { p, kt, nu, rho_t }
}

fn theorem4_what(dg: &dcmg_fmu::microgrid::Dg) -> String {
    format!(
        "DG {}: Theorem 4 LMI with the PI pattern (P01 = P12 = 0, K̃ = [k1 0 k3])",
        dg.id
    )
}

/// The PI gains and indices of one DG from a solution `x` of its Theorem 4 LMI.
fn theorem4_result(
    v: &Theorem4,
    x: &[f64],
    dg: &dcmg_fmu::microgrid::Dg,
) -> Result<LocalDesign, DesignError> {
    let pv = v.p.eval(x);
    let kv = v.kt.eval(x);
    let pinv = pv.clone().try_inverse().ok_or(DesignError::Infeasible {
        stage: "local",
        reason: format!("DG {}: P is singular", dg.id),
    })?;
    let k = kv * pinv;
    let (kp, ki) = (k[(0, 0)], k[(0, 2)]);
    let synthesis_indices = (x[v.nu.0], 1.0 / x[v.rho_t.0]);
    // Corollary 1 is an equivalence and K = K̃P⁻¹ has exactly the PI pattern, so the
    // synthesis indices are the PI loop's own.
    let (nu, rho) = synthesis_indices;
    Ok(LocalDesign {
        kp,
        ki,
        synthesis_indices,
        nu,
        rho,
    })
}

/// Theorem 4 for one DG with the PI pattern forced.
pub fn local_design(dg: &dcmg_fmu::microgrid::Dg, eps: f64) -> Result<LocalDesign, DesignError> {
    let mut lmi = Lmi::new();
    let v = pose_theorem4(&mut lmi, dg, eps);
    let s = lmi.solve_stage("local", &local_options(), || theorem4_what(dg))?;
    theorem4_result(&v, &s.x, dg)
}

/// Clarabel options of Theorem 4.
fn local_options() -> SolveOptions {
    SolveOptions::new(1e-9, 200)
}

/// Theorem 4 for every DG as ONE Clarabel problem: the DGs' LMIs share no variable, so
/// the block-diagonal problem with the summed objective has the per-DG optima as its
/// optimum. If the joint solve does not succeed, the DGs are solved one by one, so the
/// error names the DG (and a DG that is merely hard for the joint solve still gets its own).
/// Also returns how it was solved, for the stage's log line.
pub fn local_designs(
    dgs: &[dcmg_fmu::microgrid::Dg],
    eps: f64,
) -> Result<(Vec<LocalDesign>, String), DesignError> {
    let mut lmi = Lmi::new();
    let vars: Vec<Theorem4> = dgs
        .iter()
        .map(|dg| pose_theorem4(&mut lmi, dg, eps))
        .collect();
    match lmi.solve_stage("local", &local_options(), || "joint Theorem 4 LMI".into()) {
        Ok(s) => {
            let designs = vars
                .iter()
                .zip(dgs)
                .map(|(v, dg)| theorem4_result(v, &s.x, dg))
                .collect::<Result<Vec<_>, _>>()?;
            let how = format!(
                "one joint solve: {:?}, {} iterations",
                s.status, s.iterations
            );
            Ok((designs, how))
        }
        Err(e) => {
            let designs = dgs
                .iter()
                .map(|dg| local_design(dg, eps))
                .collect::<Result<Vec<_>, _>>()?;
            Ok((
                designs,
                format!("per DG after the joint solve failed ({e})"),
            ))
        }
    }
}

/// IF-OFP indices (ν, ρ) of `x' = A x + η, y = x` by Prop. 1 (max ρ + ν).
pub fn analysis_indices(acl: &DMatrix<f64>, eps: f64) -> Result<(f64, f64), DesignError> {
    let n = acl.nrows();
    let mut lmi = Lmi::new();
    let p = lmi.symmetric(n);
    let nu = lmi.scalar();
    let rho = lmi.scalar();
    let pa = MatExpr::right_mul(&p, acl);
    let mut tl = pa.add(&pa.transpose()).scale(-1.0);
    let mut br = MatExpr::zeros(n, n);
    for k in 0..n {
        tl.get_mut(k, k).add_assign_scaled(&Affine::var(rho), -1.0);
        *br.get_mut(k, k) = Affine::term(nu, -1.0);
    }
    let off = p
        .scale(-1.0)
        .add(&MatExpr::from_const(&(DMatrix::identity(n, n) * 0.5)));
    let mut m = MatExpr::blocks(
        &[n, n],
        &[n, n],
        &[
            vec![Some(tl), Some(off.clone())],
            vec![Some(off.transpose()), Some(br)],
        ],
    );
    for k in 0..2 * n {
        m.get_mut(k, k)
            .add_assign_scaled(&Affine::constant(-eps), 1.0);
    }
    lmi.psd(m);
    let mut pe = p.clone();
    for k in 0..n {
        pe.get_mut(k, k)
            .add_assign_scaled(&Affine::constant(-eps), 1.0);
    }
    lmi.psd(pe);
    lmi.nonneg(Affine::constant(1e6).add(&Affine::term(rho, -1.0)));
    lmi.minimize(&Affine::var(rho), -1.0);
    lmi.minimize(&Affine::var(nu), -1.0);
    let s = lmi.solve_stage("local", &SolveOptions::new(1e-9, 200), || {
        "passivity analysis of the PI loop".into()
    })?;
    Ok((s.x[nu.0], s.x[rho.0]))
}

/// Data of Theorem 3 that does not depend on the decision variables.
struct Network {
    n: usize,
    nl: usize,
    xp: Vec<f64>,       // −p_i ν_i per DG state (3N)
    x12: Vec<f64>,      // −1/(2ν_i) per DG state
    xp22: Vec<f64>,     // −p_i ρ_i per DG state
    xbar: Vec<f64>,     // −p̄ ν̄ per line
    xbar12: Vec<f64>,   // −1/(2ν̄)
    xbar22: Vec<f64>,   // −p̄ ρ̄
    cbar: DMatrix<f64>, // 3N × L
    c: DMatrix<f64>,    // L × 3N
    ec: DMatrix<f64>,   // 3N × (2N + L)
    ebar: DMatrix<f64>, // L × (2N + L)
}

fn network(
    microgrid: &Microgrid,
    local: &[(f64, f64)],
    lines: &[(f64, f64)],
    s: &PaperSettings,
) -> Network {
    let n = microgrid.n_dgs();
    let nl = microgrid.n_lines();
    let b = microgrid.incidence();
    let nw = 2 * n + nl;
    let mut net = Network {
        n,
        nl,
        xp: vec![0.0; 3 * n],
        x12: vec![0.0; 3 * n],
        xp22: vec![0.0; 3 * n],
        xbar: vec![0.0; nl],
        xbar12: vec![0.0; nl],
        xbar22: vec![0.0; nl],
        cbar: DMatrix::zeros(3 * n, nl),
        c: DMatrix::zeros(nl, 3 * n),
        ec: DMatrix::zeros(3 * n, nw),
        ebar: DMatrix::zeros(nl, nw),
    };
    for (i, dg) in microgrid.dgs.iter().enumerate() {
        let (nu, rho) = local[i];
        for k in 0..3 {
            net.xp[3 * i + k] = -s.p_dg * nu;
            net.x12[3 * i + k] = -1.0 / (2.0 * nu);
            net.xp22[3 * i + k] = -s.p_dg * rho;
        }
        for l in 0..nl {
            net.cbar[(v_index(i), l)] = -b[(i, l)] / dg.c_t;
            net.c[(l, v_index(i))] = b[(i, l)];
        }
        net.ec[(v_index(i), 2 * i)] = 1.0 / dg.c_t;
        net.ec[(it_index(i), 2 * i + 1)] = 1.0 / dg.l_t;
    }
    for l in 0..nl {
        let (nu, rho) = lines[l];
        net.xbar[l] = -s.p_line * nu;
        net.xbar12[l] = -1.0 / (2.0 * nu);
        net.xbar22[l] = -s.p_line * rho;
        net.ebar[(l, 2 * n + l)] = 1.0;
    }
    net
}

/// W of Eq. (46) as an affine matrix in (Q_I, γ̃): blocks
/// [X_p rows (3N), X̄_p rows (L), z rows (3N+L), x (3N), x̄ (L), w (2N+L)].
fn w_matrix(net: &Network, q: &MatExpr, gamma: &Affine) -> MatExpr {
    let (n, nl) = (net.n, net.nl);
    let nx = 3 * n;
    let nz = nx + nl;
    let nw = 2 * n + nl;
    let d = |v: &[f64]| DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(v));
    let xp = d(&net.xp);
    let xbar = d(&net.xbar);
    let x21xp = d(&net
        .xp
        .iter()
        .zip(&net.x12)
        .map(|(a, b)| a * b)
        .collect::<Vec<_>>());
    let xbar21xbar = d(&net
        .xbar
        .iter()
        .zip(&net.xbar12)
        .map(|(a, b)| a * b)
        .collect::<Vec<_>>());
    let x12 = d(&net.x12);
    let mut hc = DMatrix::zeros(nz, nx);
    let mut hbar = DMatrix::zeros(nz, nl);
    for k in 0..nx {
        hc[(k, k)] = 1.0;
    }
    for l in 0..nl {
        hbar[(nx + l, l)] = 1.0;
    }
    let cst = |m: DMatrix<f64>| Some(MatExpr::from_const(&m));
    let b14 = q.clone();
    let b15 = &xp * &net.cbar;
    let b16 = &xp * &net.ec;
    let b24 = &xbar * &net.c;
    let b26 = &xbar * &net.ebar;
    // (4,4) = −Qᵀ X¹² − X²¹ Q − X_p²²
    let qt_x12 = MatExpr::right_mul(&q.transpose(), &x12);
    let b44 = qt_x12
        .add(&qt_x12.transpose())
        .scale(-1.0)
        .add(&MatExpr::from_const(&(-d(&net.xp22))));
    // (4,5) = −X²¹X_p C̄ − Cᵀ X̄_p X̄¹²
    let b45 = -(&x21xp * &net.cbar) - net.c.transpose() * &xbar21xbar;
    let b46 = -(&x21xp * &net.ec);
    let b55 = -d(&net.xbar22);
    let b56 = -(&xbar21xbar * &net.ebar);
    let mut b66 = MatExpr::zeros(nw, nw);
    for k in 0..nw {
        *b66.get_mut(k, k) = gamma.clone();
    }
    let sizes = [nx, nl, nz, nx, nl, nw];
    let t = |m: &DMatrix<f64>| Some(MatExpr::from_const(&m.transpose()));
    MatExpr::blocks(
        &sizes,
        &sizes,
        &[
            vec![
                cst(xp.clone()),
                None,
                None,
                Some(b14.clone()),
                cst(b15.clone()),
                cst(b16.clone()),
            ],
            vec![
                None,
                cst(xbar.clone()),
                None,
                cst(b24.clone()),
                None,
                cst(b26.clone()),
            ],
            vec![
                None,
                None,
                cst(DMatrix::identity(nz, nz)),
                cst(hc.clone()),
                cst(hbar.clone()),
                None,
            ],
            vec![
                Some(b14.transpose()),
                t(&b24),
                t(&hc),
                Some(b44),
                cst(b45.clone()),
                cst(b46.clone()),
            ],
            vec![t(&b15), None, t(&hbar), t(&b45), cst(b55), cst(b56.clone())],
            vec![t(&b16), t(&b26), None, t(&b46), t(&b56), Some(b66)],
        ],
    )
}

/// The outcome of Theorem 3.
#[derive(Debug, Clone)]
pub struct GlobalDesign {
    pub k: DMatrix<f64>,
    pub gamma_tilde: f64,
    pub w_min_eig: f64,
    pub slack_trace: f64,
    pub status: String,
    pub seconds: f64,
    pub dimension: usize,
    pub reduced: bool,
    /// Clarabel's own time and iterations of the (last) solve.
    pub solver_seconds: f64,
    pub iterations: u32,
}

fn worst_minor(w: &DMatrix<f64>) -> (usize, usize, f64) {
    let mut worst = (0, 0, f64::INFINITY);
    for i in 0..w.nrows() {
        for j in 0..i {
            let det = w[(i, i)] * w[(j, j)] - w[(i, j)] * w[(j, i)];
            if det < worst.2 {
                worst = (i, j, det);
            }
        }
    }
    worst
}

fn w_row_name(net: &Network, r: usize) -> String {
    let (n, nl) = (net.n, net.nl);
    let nx = 3 * n;
    let comp = |k: usize| ["V", "I_t", "v"][k % 3];
    let sizes = [
        ("X_p", nx),
        ("Xbar_p", nl),
        ("z", nx + nl),
        ("x", nx),
        ("xbar", nl),
        ("w", 2 * n + nl),
    ];
    let mut off = 0;
    for (name, size) in sizes {
        if r < off + size {
            let k = r - off;
            return match name {
                "X_p" | "x" => format!("{name}[{} of DG{}]", comp(k), k / 3 + 1),
                "z" if k < nx => format!("z[{} of DG{}]", comp(k), k / 3 + 1),
                "z" => format!("z[line {}]", k - nx + 1),
                "w" if k < 2 * n => format!("w[{} of DG{}]", ["w_v", "w_c"][k % 2], k / 2 + 1),
                "w" => format!("w[line {}]", k - 2 * n + 1),
                _ => format!("{name}[line {}]", k + 1),
            };
        }
        off += size;
    }
    format!("row {r}")
}

/// The infeasibility message naming W's binding 2×2 minor (at Q = 0, γ̃ = γ̄); `what` is
/// the solver's verdict ("Theorem 3 LMI (…): PrimalInfeasible").
fn binding_error(w: &MatExpr, net: &Network, s: &PaperSettings, what: &str) -> DesignError {
    let dim = w.rows;
    let nvars = w
        .data
        .iter()
        .flat_map(|a| a.terms.keys().copied())
        .max()
        .map_or(0, |k| k + 1);
    let mut w0 = w.eval(&vec![0.0; nvars]);
    let nw = 2 * net.n + net.nl;
    for k in dim - nw..dim {
        w0[(k, k)] = s.gamma_bar;
    }
    let (a, b, det) = worst_minor(&w0);
    DesignError::Infeasible {
        stage: "global",
        reason: format!(
            "{what}{}; binding: 2×2 minor ({}, {}) of W has determinant {det:.3e} for every Q",
            if s.slack {
                ", with slack"
            } else {
                ", no slack"
            },
            w_row_name(net, a),
            w_row_name(net, b)
        ),
    }
}

/// Clarabel options of Theorem 3. W is sparse (its zero pattern is structural: `Lmi`
/// emits no entries for identically zero positions), so Clarabel's chordal decomposition
/// splits the one PSD cone into its cliques. They are not merged: Clarabel 0.11.1's default
/// clique-graph merge panics on the 100-DG pattern, and its parent–child merge returns an
/// inaccurate point on paper-4dg (`schur_reduction_agrees_with_the_full_lmi` catches it;
/// BENCHMARKS.md has the figures).
fn global_options() -> SolveOptions {
    SolveOptions::new(1e-8, 300).merge("none")
}

/// Theorem 3 through the exact Schur reduction of W's constant rows, with the slack
/// s_W = s·I found by bisection on s (W + sI ⪰ εI is monotone in s): for fixed s the
/// rows S without decision variables give W_SS + (s−ε)I constant, and
/// W + (s−ε)I ⪰ 0 ⇔ W_SS + (s−ε)I ≻ 0 ∧ W_TT + (s−ε)I − W_TS (W_SS + (s−ε)I)⁻¹ W_ST ⪰ 0.
fn solve_reduced(
    base: &Lmi,
    w: &MatExpr,
    net: &Network,
    s: &PaperSettings,
) -> Result<(crate::lmi::Solution, f64), DesignError> {
    let dim = w.rows;
    let var_rows: Vec<usize> = (0..dim)
        .filter(|&r| (0..dim).any(|c| !w.get(r, c).terms.is_empty()))
        .collect();
    let srows: Vec<usize> = (0..dim).filter(|r| !var_rows.contains(r)).collect();
    let wss = DMatrix::from_fn(srows.len(), srows.len(), |a, b| {
        w.get(srows[a], srows[b]).constant
    });
    let m = var_rows.len();
    let wts = DMatrix::from_fn(m, srows.len(), |a, b| w.get(var_rows[a], srows[b]).constant);
    let lmin = crate::linalg::min_eig(&wss);
    let solve_at = |sv: f64| -> Result<Option<crate::lmi::Solution>, DesignError> {
        let shift = sv - s.epsilon;
        let shifted = &wss + DMatrix::identity(srows.len(), srows.len()) * shift;
        if crate::linalg::min_eig(&shifted) <= 0.0 {
            return Ok(None);
        }
        let Some(inv) = shifted.try_inverse() else {
            return Ok(None);
        };
        let corr = &wts * inv * wts.transpose();
        let corr = (&corr + corr.transpose()) * 0.5;
        let mut red = MatExpr::zeros(m, m);
        for a in 0..m {
            for b in 0..m {
                let mut e = w.get(var_rows[a], var_rows[b]).clone();
                e.constant -= corr[(a, b)];
                if a == b {
                    e.constant += shift;
                }
                *red.get_mut(a, b) = e;
            }
        }
        let mut lmi = base.clone();
        lmi.psd(red);
        match lmi.solve_stage("global", &global_options(), || {
            format!("Schur-reduced Theorem 3 LMI at slack level s = {sv:.6e}")
        }) {
            Ok(sol) => Ok(Some(sol)),
            Err(DesignError::Infeasible { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    };
    let infeasible = |what: String| {
        let (a, b, det) = worst_minor(&wss);
        DesignError::Infeasible {
            stage: "global",
            reason: format!(
                "{what}: W's constant principal submatrix W_SS ({n}×{n}, W is {dim}×{dim} and was Schur-reduced above max_sdp_dim = {}) has λmin = {lmin:.3e}; worst 2×2 minor ({}, {}) has determinant {det:.3e}",
                s.max_sdp_dim.unwrap_or(dim),
                w_row_name(net, srows[a]),
                w_row_name(net, srows[b]),
                n = srows.len(),
            ),
        }
    };
    if !s.slack {
        return match solve_at(0.0)? {
            Some(sol) => Ok((sol, 0.0)),
            None => Err(infeasible("W ≻ 0 is infeasible without slack".into())),
        };
    }
    // bisection on the slack level s
    let mut lo = (-lmin + s.epsilon).max(0.0);
    let mut hi = lo * (1.0 + 1e-6) + s.epsilon;
    let mut best = None;
    for _ in 0..60 {
        if let Some(sol) = solve_at(hi)? {
            best = Some(sol);
            break;
        }
        lo = hi;
        hi = 2.0 * hi + 1.0;
    }
    let Some(mut best) = best else {
        return Err(infeasible(
            "no slack level makes W + s_W ⪰ 0 feasible".into(),
        ));
    };
    for _ in 0..40 {
        if hi - lo <= 1e-6 * hi {
            break;
        }
        let mid = 0.5 * (lo + hi);
        match solve_at(mid)? {
            Some(sol) => {
                hi = mid;
                best = sol;
            }
            None => lo = mid,
        }
    }
    let trace = dim as f64 * hi;
    if trace > s.eta {
        return Err(infeasible(format!(
            "the slack needed, tr(s_W) = {trace:.3e}, exceeds eta = {:.3e}",
            s.eta
        )));
    }
    Ok((best, trace))
}

/// Theorem 3.
pub fn global_design(
    microgrid: &Microgrid,
    local: &[(f64, f64)],
    lines: &[(f64, f64)],
    s: &Validated<PaperSettings>,
) -> Result<GlobalDesign, DesignError> {
    let t = Instant::now();
    let n = microgrid.n_dgs();
    let net = network(microgrid, local, lines, s);
    let rated = microgrid.i_rated();
    let physical = microgrid.physical_neighbours();
    let mut lmi = Lmi::new();
    let mut q = MatExpr::zeros(3 * n, 3 * n);
    let mut qvars = vec![vec![None; n]; n];
    for i in 0..n {
        for j in 0..n {
            // Q_ii is always a variable; a link i ≠ j costs c_link times its graph factor
            let factor = s
                .graph
                .link_factor(is_physical(&physical, i, j), s.soft_factor);
            if i == j || factor.is_some() {
                let v = lmi.scalar();
                qvars[i][j] = Some(v);
                *q.get_mut(it_index(i), it_index(j)) = Affine::var(v);
                if let (true, Some(f)) = (i != j, factor) {
                    let tv = lmi.abs(&Affine::var(v));
                    lmi.minimize(&Affine::var(tv), s.c_link * f);
                }
            }
        }
        // Q_I P_n 1 = 0
        let mut row = Affine::default();
        for j in 0..n {
            if let Some(v) = qvars[i][j] {
                row.add_assign_scaled(&Affine::var(v), rated[j]);
            }
        }
        lmi.eq(row);
    }
    let g = lmi.scalar();
    lmi.nonneg(Affine::var(g));
    lmi.nonneg(Affine::constant(s.gamma_bar).add(&Affine::term(g, -1.0)));
    lmi.minimize(&Affine::var(g), s.c1);
    let w = w_matrix(&net, &q, &Affine::var(g));
    let dim = w.rows;
    let reduced = s.max_sdp_dim.is_some_and(|max| dim > max);
    let (sol, slack_trace) = if reduced {
        solve_reduced(&lmi, &w, &net, s)?
    } else {
        let m = dim;
        let mut lhs = w.clone();
        let slack = if s.slack && !s.full_slack {
            let sv = lmi.scalar();
            lmi.nonneg(Affine::var(sv));
            for k in 0..m {
                lhs.get_mut(k, k).add_assign_scaled(&Affine::var(sv), 1.0);
            }
            let tr = Affine::term(sv, m as f64);
            lmi.nonneg(Affine::constant(s.eta).add(&tr.scale(-1.0)));
            lmi.minimize(&tr, s.alpha);
            Some(tr)
        } else if s.slack {
            let sw = lmi.symmetric(m);
            lhs = lhs.add(&sw);
            let mut tr = Affine::default();
            for k in 0..m {
                tr.add_assign_scaled(sw.get(k, k), 1.0);
            }
            lmi.psd(sw);
            lmi.nonneg(Affine::constant(s.eta).add(&tr.scale(-1.0)));
            lmi.minimize(&tr, s.alpha);
            Some(tr)
        } else {
            None
        };
        for k in 0..m {
            lhs.get_mut(k, k)
                .add_assign_scaled(&Affine::constant(-s.epsilon), 1.0);
        }
        lmi.psd(lhs);
        let sol = lmi
            .solve_stage("global", &global_options(), || {
                format!("Theorem 3 LMI ({dim}×{dim}, one PSD cone)")
            })
            .map_err(|e| match e {
                DesignError::Infeasible { reason, .. } => binding_error(&w, &net, s, &reason),
                e => e,
            })?;
        let tr = slack.as_ref().map_or(0.0, |tr| tr.eval(&sol.x));
        (sol, tr)
    };
    let x = &sol.x;
    let wv = w.eval(x);
    let w_min_eig = crate::linalg::min_eig(&wv);
    // K = X_p⁻¹ Q → k_ij = Q_I[i,j] L_ti P_nj / (−p_i ν_i)
    let mut k = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in 0..n {
            if i != j {
                if let Some(v) = qvars[i][j] {
                    k[(i, j)] = x[v.0] * microgrid.dgs[i].l_t * rated[j] / net.xp[3 * i + 1];
                }
            }
        }
    }
    let kmax = k.amax();
    for v in k.iter_mut() {
        if v.abs() <= s.prune_relative * kmax || v.abs() <= s.prune_absolute {
            *v = 0.0;
        }
    }
    Ok(GlobalDesign {
        k,
        gamma_tilde: x[g.0],
        w_min_eig,
        slack_trace,
        status: format!("{:?}", sol.status),
        seconds: t.elapsed().as_secs_f64(),
        dimension: dim,
        reduced,
        solver_seconds: sol.seconds,
        iterations: sol.iterations,
    })
}

/// The whole paper pipeline and its design file.
pub fn paper_design(
    microgrid: &Microgrid,
    eq_settings: &Validated<EquilibriumSettings>,
    settings: &Validated<PaperSettings>,
    progress: Progress,
) -> Result<Design, DesignError> {
    let t0 = Instant::now();
    let eq = shared::equilibrium_stage(microgrid, eq_settings, progress)?;
    let t = Instant::now();
    let lines = line_indices(microgrid, settings.nu_line)?;
    progress(
        "lines",
        t.elapsed().as_secs_f64(),
        &format!(
            "line lemma with nu_bar = {:.3e}: rho_bar in [{:.4e}, {:.4e}]",
            settings.nu_line,
            lines.iter().map(|l| l.1).fold(f64::INFINITY, f64::min),
            lines.iter().map(|l| l.1).fold(0.0, f64::max)
        ),
    );
    let t = Instant::now();
    let (locals, how) = local_designs(&microgrid.dgs, settings.epsilon)?;
    let idx: Vec<(f64, f64)> = locals.iter().map(|l| (l.nu, l.rho)).collect();
    progress(
        "local",
        t.elapsed().as_secs_f64(),
        &format!(
            "Theorem 4 with the PI pattern ({how}): kP in [{:.3e}, {:.3e}], kI in [{:.3e}, {:.3e}], nu in [{:.3e}, {:.3e}]",
            locals.iter().map(|l| l.kp).fold(f64::INFINITY, f64::min),
            locals.iter().map(|l| l.kp).fold(f64::NEG_INFINITY, f64::max),
            locals.iter().map(|l| l.ki).fold(f64::INFINITY, f64::min),
            locals.iter().map(|l| l.ki).fold(f64::NEG_INFINITY, f64::max),
            idx.iter().map(|l| l.0).fold(f64::INFINITY, f64::min),
            idx.iter().map(|l| l.0).fold(f64::NEG_INFINITY, f64::max),
        ),
    );
    let global = global_design(microgrid, &idx, &lines, settings)?;
    progress(
        "global",
        global.seconds,
        &format!(
            "Theorem 3 ({}×{} W{}): {} ({} iterations, Clarabel {:.3} s), gamma = sqrt(gamma~) = {:.4e}, lambda_min(W) = {:.3e}, tr(s_W) = {:.3e}",
            global.dimension,
            global.dimension,
            if global.reduced { ", Schur-reduced" } else { "" },
            global.status,
            global.iterations,
            global.solver_seconds,
            global.gamma_tilde.max(0.0).sqrt(),
            global.w_min_eig,
            global.slack_trace
        ),
    );
    let t = Instant::now();
    let gains = Gains {
        kp: locals.iter().map(|l| l.kp).collect(),
        ki: locals.iter().map(|l| l.ki).collect(),
        kc: vec![0.0; locals.len()],
        k: global.k.clone(),
    };
    let v = verify::verify(microgrid, &gains, Output::All, None);
    let gamma = global.gamma_tilde.max(0.0).sqrt();
    let hinf_all = v.all.as_ref().map(|p| p.0.value());
    let holds = global.w_min_eig > 0.0
        && global.slack_trace <= 1e-9
        && v.max_real_eig < 0.0
        && hinf_all.is_some_and(|h| h <= gamma);
    progress(
        "verification",
        t.elapsed().as_secs_f64(),
        &format!(
            "max Re(eig) = {:.3e}, H-inf(all) = {}, reported gamma = {gamma:.4e}: certificate {}",
            v.max_real_eig,
            hinf_all.map_or("n/a".into(), |h| format!("{h:.4e}")),
            if holds { "holds" } else { "does NOT hold" }
        ),
    );
    let mut sm = shared::settings_map("paper", eq_settings, settings);
    sm.insert("performance_output".into(), json!("all"));
    let mut extra = Extra::new();
    extra.insert("paper_gamma".into(), json!(gamma));
    extra.insert("w_dimension".into(), json!(global.dimension));
    extra.insert("w_schur_reduced".into(), json!(global.reduced));
    extra.insert(
        "local_synthesis_indices".into(),
        json!(locals
            .iter()
            .map(|l| [l.synthesis_indices.0, l.synthesis_indices.1])
            .collect::<Vec<_>>()),
    );
    let mut cert = shared::certificate_block(
        &v,
        Output::All,
        holds,
        Some(global.w_min_eig),
        global.slack_trace,
        extra,
    );
    // the paper's own bound is γ = √γ̃; the Riccati bound stays under its own key
    cert.gamma = Some(gamma);
    cert.gamma_all = Some(gamma);
    let solver = shared::solver_info("clarabel", t0, &global.status);
    Ok(shared::assemble(
        microgrid,
        sm,
        &eq,
        &gains,
        Some(&idx),
        Some(&lines),
        Some(gamma),
        cert,
        solver,
    ))
}

#[cfg(test)]
mod tests;
