//! `paper` mode (placeholder while the LMI stages are written).

use crate::certified::Graph;
use crate::equilibrium::EquilibriumSettings;
use crate::synthesis::Progress;
use crate::DesignError;
use dcmg_fmu::design::Design;
use dcmg_fmu::Microgrid;
use serde::{Deserialize, Serialize};

/// Knobs of the paper's pipeline (defaults: the paper's Sec. VI values where it gives them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperSettings {
    pub graph: Graph,
    pub p_dg: f64,
    pub p_line: f64,
    pub nu_line: f64,
    pub c1: f64,
    pub c_link: f64,
    pub soft_factor: f64,
    pub alpha: f64,
    pub eta: f64,
    pub gamma_bar: f64,
    /// Use the slack s_W of Theorem 3 (as printed); without it the LMI is usually infeasible.
    pub slack: bool,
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
            alpha: 1e3,
            eta: 1e3,
            gamma_bar: 1e8,
            slack: true,
        }
    }
}

pub fn paper_design(
    _microgrid: &Microgrid,
    _eq: &EquilibriumSettings,
    _settings: &PaperSettings,
    _progress: Progress,
) -> Result<Design, DesignError> {
    Err(DesignError::Settings("paper mode is not built yet".into()))
}
