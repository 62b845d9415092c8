//! The matrix W of Theorem 3 (Eq. (46)): the data it needs besides the decision
//! variables ([`Network`]), W itself as an affine matrix, and the names of its rows for
//! error messages.
//!
//! Uses: `lmi` (`MatExpr`, `Affine`), the FMU crate's state indices, [`super::settings`].
//! Used by [`super::global`] and [`super::schur`].
//!
//! W of Eq. (46) with x = error states, z_c = all error
//! states (H = I, H̄ = I), w = (w_v, w_c per DG, w̄ per line) — the third, always-zero
//! component of the printed w_i is dropped, and the line disturbance enters in the line's
//! input units (Ē = 1; the printed Ē = 1/L_l contradicts the line's own input ū_l).

use super::settings::PaperSettings;
use crate::lmi::{Affine, MatExpr};
use dcmg_fmu::model::equations::{it_index, v_index};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;

/// Data of Theorem 3 that does not depend on the decision variables.
pub(super) struct Network {
    pub(super) n: usize,
    pub(super) nl: usize,
    pub(super) xp: Vec<f64>, // −p_i ν_i per DG state (3N)
    x12: Vec<f64>,           // −1/(2ν_i) per DG state
    xp22: Vec<f64>,          // −p_i ρ_i per DG state
    xbar: Vec<f64>,          // −p̄ ν̄ per line
    xbar12: Vec<f64>,        // −1/(2ν̄)
    xbar22: Vec<f64>,        // −p̄ ρ̄
    cbar: DMatrix<f64>,      // 3N × L
    c: DMatrix<f64>,         // L × 3N
    ec: DMatrix<f64>,        // 3N × (2N + L)
    ebar: DMatrix<f64>,      // L × (2N + L)
}

pub(super) fn network(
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
pub(super) fn w_matrix(net: &Network, q: &MatExpr, gamma: &Affine) -> MatExpr {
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

pub(super) fn worst_minor(w: &DMatrix<f64>) -> (usize, usize, f64) {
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

pub(super) fn w_row_name(net: &Network, r: usize) -> String {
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
