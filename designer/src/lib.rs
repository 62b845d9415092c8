//! `dcmg-designer`: from a microgrid to a design file.
//!
//! Stages (each reports its own errors with [`DesignError`]; [`synthesis`] runs them with
//! timings):
//! 1. [`equilibrium`] — Theorem 1's QP for the references `V_r` and the sharing index `I_s`.
//! 2. `paper` mode ([`synthesis::paper`]): line indices (line lemma, ν̄ < 0), local PI
//!    synthesis (Theorem 4 with the PI pattern forced), global consensus/topology co-design
//!    (Theorem 3, W with slack, Schur-reduced when large).
//! 3. `certified` mode ([`synthesis::certified`]): structured H∞ search over PI and
//!    consensus gains with an L1 link penalty, pruning, then the certificate.
//! 4. [`certificate`] / [`verify`] — H∞ norms (Hamiltonian iteration), Riccati
//!    bounded-real and Lyapunov decay certificates for every design.
//!
//! The numerics in dependency order (each module uses only those before it):
//! [`linalg`] (dense kernels on faer: balancing, eigenvalues, definiteness, σ_max, complex
//! LU, the Riccati solver) ← [`freq`] (frequency responses on the Schur complement of the
//! lines and integrators, gradients, frequency sets) ← [`certificate`] ← [`verify`] (the
//! certificates of a closed loop). [`par`] maps independent evaluations over the cores;
//! [`lmi`] is the LMI modelling layer over Clarabel; [`tuning`] the networked PI rule;
//! [`synthesis`] the three modes ([`synthesis::local`] is also reachable as [`baseline`]);
//! [`sharing`] the secondary sharing layer and its communication network; [`generate`] the generator of random test
//! microgrids. Settings reach every entry point as [`settings::Validated`]. The derivations
//! are in `docs/derivation.md`.

// Links the system OpenBLAS that Clarabel's SDP support calls.
extern crate openblas_src;

// In dependency order: a module uses only modules declared above it.
pub mod error;
pub mod par;
pub mod rng;
pub mod settings;

pub mod linalg;

pub mod freq;

pub mod certificate;

pub mod verify;

pub mod robust;

pub mod equilibrium;
pub mod lmi;
pub mod saturation;
pub mod tuning;

pub mod synthesis;

pub mod generate;
pub mod sharing;

pub use error::DesignError;
/// The `local` mode under the name the FMU crates' tests use.
pub use synthesis::local as baseline;

/// A shipped example microgrid (`examples/<name>.json`), for the unit tests.
#[cfg(test)]
pub(crate) fn test_example(name: &str) -> dcmg_fmu::Microgrid {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../examples/{name}.json"));
    dcmg_fmu::Microgrid::from_path(&path).expect("shipped examples are valid")
}
