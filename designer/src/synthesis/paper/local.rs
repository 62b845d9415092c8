//! The local PI controllers of the paper's pipeline (step 2): Theorem 4 per DG, and the
//! passivity analysis of Prop. 1 that re-checks its indices.
//!
//! Uses: `lmi`, `error`, the microgrid's DGs. Used by [`super::paper_design`].
//!
//! **Local** (Theorem 4 / Corollary 1): per DG (all DGs in one block-diagonal solve), with `A_i`, `B_i` of Eq. (20),
//! `[[ρ̃I, P, 0], [P, −He(A P + B K̃), −I + P/2], [0, ·, −νI]] ≻ 0`, `P ≻ 0`,
//! `K_i0 = K̃ P⁻¹`, ρ = 1/ρ̃, objective min ρ̃ − ν. A free K̃ gives a full 1×3 state
//! feedback; to obtain the PI pattern `[kP 0 kI]` we restrict P to the pattern
//! `P₀₁ = P₁₂ = 0` and `K̃ = [k̃₁ 0 k̃₃]` (then P⁻¹ has the same pattern and
//! `K̃P⁻¹` has a zero middle entry): a convex, conservative restriction. Corollary 1 is
//! an equivalence, so (ν_i, 1/ρ̃_i) are the PI loop's own indices; [`analysis_indices`]
//! (Prop. 1, `[[−He(P A_cl) − ρI, −P + ½I], [·, −νI]] ⪰ 0`) re-checks them in the tests.
//! The coupled necessary conditions of Lemma 5 /
//! Eq. (48) are not imposed (their printed 6×6 form mixes 3-vectors and scalars); W's
//! own principal minors are reported instead.

use crate::error::DesignError;
use crate::lmi::{Affine, Lmi, MatExpr, SolveOptions};
use nalgebra::DMatrix;

/// The open-loop A_i, B_i of Eq. (20) (state [V, I_t, v]).
pub(super) fn dg_matrices(dg: &dcmg_fmu::microgrid::Dg) -> (DMatrix<f64>, DMatrix<f64>) {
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
