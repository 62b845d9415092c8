//! `dcmg-designer`: from a microgrid to a design file.
//!
//! Stages (each reports its own errors with [`DesignError`]):
//! 1. [`equilibrium`] — Theorem 1's QP for the references `V_r` and the sharing index `I_s`.
//! 2. line passivity indices, local PI synthesis, global consensus/topology co-design and
//!    the after-the-fact certificate (issue 3).
//!
//! The generator of random test microgrids is in [`generate`].

// Links the system OpenBLAS that Clarabel's SDP support calls.
extern crate openblas_src;

pub mod baseline;
pub mod certificate;
pub mod certified;
pub mod equilibrium;
pub mod generate;
pub mod lmi;
pub mod paper;
pub mod secondary;
pub mod synthesis;
pub mod verify;

/// Why a design stage failed. Solver outcomes become errors only here, at the API edge.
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
