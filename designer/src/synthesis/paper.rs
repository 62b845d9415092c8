//! `paper` mode: the paper's pipeline (Sec. V–VI), with its printed errors corrected only
//! where the printed form cannot be evaluated, and its certificate status reported as it is.
//!
//! Uses: `error`, `settings`, `linalg`, `verify`, `equilibrium`, `lmi`, `synthesis::graph`,
//! `synthesis::shared`. Used by: `synthesis`.
//!
//! The stages, each module with its maths at its top:
//! 1. **Lines** (`lines`, Lemma "LineDissipativityStep"): the line indices (ν̄_l, ρ̄_l)
//!    with ν̄_l = `nu_line` < 0 fixed.
//! 2. **Local** (`local`, Theorem 4 / Corollary 1): the PI gains and indices (ν_i, ρ_i)
//!    of every DG.
//! 3. **Global** (`global`, Theorem 3): the consensus gains and topology from W of
//!    Eq. (46) (`w_matrix`), Schur-reduced above `max_sdp_dim` (`schur`).
//! 4. **Verification**: λmin(W) at the solution without slack, tr(s_W), the true H∞ norm
//!    to all error states vs the reported γ = √γ̃, eigenvalues; `holds` only if all agree.
//!
//! [`PaperSettings`] (`settings`) holds the knobs; [`paper_design`] runs the stages and
//! writes the design file.

#![allow(clippy::needless_range_loop)] // index loops mirror the paper's subscripts

mod global;
mod lines;
mod local;
mod schur;
mod settings;
mod w_matrix;

pub use global::{global_design, GlobalDesign};
pub use lines::line_indices;
pub use local::{analysis_indices, local_design, local_designs, LocalDesign};
pub use settings::PaperSettings;

use super::shared::{self, Progress};
use crate::equilibrium::EquilibriumSettings;
use crate::error::DesignError;
use crate::settings::Validated;
use crate::verify::{self, Output};
use dcmg_fmu::design::{Design, Extra};
use dcmg_fmu::model::equations::Gains;
use dcmg_fmu::Microgrid;
use serde_json::json;
use std::time::Instant;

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
