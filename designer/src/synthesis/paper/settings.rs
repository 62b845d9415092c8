//! The knobs of the paper's pipeline, [`PaperSettings`], and their validation.
//!
//! Uses: `settings` (the `Validate` trait), `synthesis::graph` (the [`Graph`] type). Used by
//! every other `paper` module.

use crate::settings::Validate;
use crate::synthesis::graph::Graph;
use serde::{Deserialize, Serialize};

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
    /// Cost of a non-physical candidate link (soft graph, no `communication.candidates`;
    /// FORMAT.md: > 0).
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
            (self.soft_factor, "soft_factor"),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(format!("{name} must be > 0, got {v}"));
            }
        }
        if !(self.c_link >= 0.0 && self.epsilon >= 0.0) {
            return Err("c_link and epsilon must be ≥ 0".into());
        }
        Ok(())
    }
}
