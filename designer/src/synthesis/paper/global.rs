//! The global co-design of the paper's pipeline (step 3): Theorem 3, the consensus gains
//! and the topology from one LMI in W.
//!
//! Uses: [`super::w_matrix`] (W and its row names), [`super::schur`] (the reduced solve),
//! [`super::settings`], `synthesis::graph` (which links may exist and their cost factors
//! c_ij), `lmi`, `error`. Used by [`super::paper_design`].
//!
//! **Global** (Theorem 3): W of Eq. (46) (see [`super::w_matrix`]).
//! Decision variables Q_I (the (2,2) entries of Q = X_p¹¹ K), γ̃, and the symmetric slack
//! s_W (by default s_W = s·I, see `full_slack`); p_i and p̄_l are the fixed design
//! parameters of the paper's overview. Q_I[i,j], i ≠ j, is a variable only for the ordered
//! pairs the microgrid's candidate links allow ([`link_factors`]: both directions of every
//! candidate {i, j}, factor c_ij its cost; `synthesis::graph`), Q_I[i,i] always. Objective
//! `c_link Σ c_ij |Q_I[i,j]| + c₁ γ̃ + α tr(s_W)`, constraints `W + s_W ⪰ εI`, `s_W ⪰ 0`,
//! `tr(s_W) ≤ η`, `0 ≤ γ̃ ≤ γ̄`, `Q_I P_n 1 = 0`. Then `K = (X_p¹¹)⁻¹Q`, i.e.
//! `k_ij = Q_I[i,j] L_ti P_nj / (−p_i ν_i)` (the printed K_ij carries the opposite sign of
//! the controller (12); we use the sign of (12)).
//!
//! W is one PSD cone with s as a variable at every size: it is sparse and Clarabel's
//! chordal decomposition splits it into its cliques. Only if `max_sdp_dim` is set and
//! W is larger is it Schur-reduced ([`super::schur`]).

use super::schur::solve_reduced;
use super::settings::PaperSettings;
use super::w_matrix::{network, w_matrix, w_row_name, worst_minor, Network};
use crate::error::DesignError;
use crate::lmi::{Affine, Lmi, MatExpr, SolveOptions};
use crate::settings::Validated;
use crate::synthesis::graph::{candidates, pair_factors};
use dcmg_fmu::model::equations::it_index;
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;
use std::time::Instant;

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
pub(super) fn global_options() -> SolveOptions {
    SolveOptions::new(1e-8, 300).merge("none")
}

/// The L1 cost factor c_ij of Q_I[i,j] for every ordered pair i ≠ j Theorem 3 may link,
/// `None` where Q_I[i,j] is structurally 0 (and on the diagonal): the candidates' pairs
/// (module documentation).
pub(super) fn link_factors(
    microgrid: &Microgrid,
    s: &PaperSettings,
) -> Result<Vec<Vec<Option<f64>>>, DesignError> {
    Ok(pair_factors(&candidates(
        microgrid,
        s.graph,
        s.soft_factor,
    )?))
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
    let factors = link_factors(microgrid, s)?;
    let mut lmi = Lmi::new();
    let mut q = MatExpr::zeros(3 * n, 3 * n);
    let mut qvars = vec![vec![None; n]; n];
    for i in 0..n {
        for j in 0..n {
            // Q_ii is always a variable; a link i ≠ j costs c_link times its factor c_ij
            let factor = factors[i][j];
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
