//! Why a design stage failed. Solver outcomes become errors only here, at the API edge.
//!
//! Uses: nothing of this crate. Used by: every module that can fail.

/// Why a design stage failed: the stage's name and one line of reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    #[error("{stage}: infeasible: {reason}")]
    Infeasible { stage: &'static str, reason: String },
    #[error("{stage}: the solver failed: {message}")]
    Solver {
        stage: &'static str,
        message: String,
    },
    #[error("settings: {0}")]
    Settings(String),
}
