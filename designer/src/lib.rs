//! `dcmg-designer`: from a microgrid to a design file.
//!
//! Stages (each reports its own errors with [`DesignError`]; [`synthesis`] runs them with
//! timings):
//! 1. [`equilibrium`] — Theorem 1's QP for the references `V_r` and the sharing index `I_s`.
//! 2. `paper` mode ([`paper`]): line indices (line lemma, ν̄ < 0), local PI synthesis
//!    (Theorem 4 with the PI pattern forced), global consensus/topology co-design
//!    (Theorem 3, W with slack, Schur-reduced when large).
//! 3. `certified` mode ([`certified`]): structured H∞ search over PI and consensus gains
//!    with an L1 link penalty, pruning, then the certificate.
//! 4. [`certificate`] / [`verify`] — eigenvalues, H∞ norms (Hamiltonian iteration), Riccati
//!    bounded-real and Lyapunov decay certificates for every design.
//!
//! [`linalg`] holds the dense kernels on faer (balancing, eigenvalues, definiteness, σ_max,
//! complex LU, the Riccati solver); [`freq`] evaluates frequency responses on the Schur
//! complement of the lines and integrators. [`lmi`] is the LMI modelling layer over Clarabel; [`baseline`] the local-only design;
//! [`generate`] the generator of random test microgrids. The derivations are in
//! `docs/derivation.md`.

// Links the system OpenBLAS that Clarabel's SDP support calls.
extern crate openblas_src;

pub mod baseline;
pub mod certificate;
pub mod certified;
pub mod equilibrium;
pub mod freq;
pub mod generate;
pub mod linalg;
pub mod lmi;
pub mod paper;
pub mod par;
pub mod secondary;
pub mod synthesis;
pub mod tuning;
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

/// A shipped example microgrid (`examples/<name>.json`), for the unit tests.
#[cfg(test)]
pub(crate) fn test_example(name: &str) -> dcmg_fmu::Microgrid {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../examples/{name}.json"));
    dcmg_fmu::Microgrid::from_path(&path).expect("shipped examples are valid")
}
