//! Theorem 3 through an exact Schur reduction of W, for W larger than `max_sdp_dim`.
//!
//! Uses: [`super::w_matrix`], [`super::global`] (its solver options), [`super::settings`],
//! `lmi`, `linalg`, `error`. Used by [`super::global`].
//!
//! Only if `max_sdp_dim` is set and
//! W is larger, the rows of W that hold no decision variable (all but the I_t rows of
//! the first and fourth block rows and the w rows) are eliminated exactly by a Schur
//! complement, `W ≻ 0 ⇔ W_SS ≻ 0 and W_TT − W_TS W_SS⁻¹ W_ST ≻ 0`, with a bisection on
//! s; if the constant part W_SS is not positive definite the LMI is infeasible for every
//! choice of the variables and the stage reports its smallest eigenvalue and worst 2×2
//! minor.

use super::global::global_options;
use super::settings::PaperSettings;
use super::w_matrix::{w_row_name, worst_minor, Network};
use crate::error::DesignError;
use crate::lmi::{Lmi, MatExpr};
use nalgebra::DMatrix;

/// Theorem 3 through the exact Schur reduction of W's constant rows, with the slack
/// s_W = s·I found by bisection on s (W + sI ⪰ εI is monotone in s): for fixed s the
/// rows S without decision variables give W_SS + (s−ε)I constant, and
/// W + (s−ε)I ⪰ 0 ⇔ W_SS + (s−ε)I ≻ 0 ∧ W_TT + (s−ε)I − W_TS (W_SS + (s−ε)I)⁻¹ W_ST ⪰ 0.
pub(super) fn solve_reduced(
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
