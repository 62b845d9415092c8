//! `dcmg-fmu`: the controlled DC microgrid as a model, without any FMI type.
//!
//! * [`microgrid`] — the `dcmg/1` input format, validation, incidence matrix, per-unit base.
//! * [`design`] — the `dcmg-design/1` file the designer writes and the FMU reads.
//! * [`envelope`] — whether load inputs lie in the design's certified load envelope.
//! * [`model`] — the closed-loop equations (the designer certifies the very matrices the
//!   FMU simulates).
//! * [`variables`] — the FMU's variable table (names, value references, units,
//!   causalities), the one source of get/set dispatch, modelDescription.xml and the docs.
//! * [`instance`] — one FMI 2.0 co-simulation instance: state machine, get/set, stepping,
//!   FMU states; safe Rust, no FMI C type.
//!
//! The FMI C shell lives in the `dcmg-fmi` crate (`fmu/ffi`), the only unsafe code.
//!
//! Dependencies point one way: `instance` → `variables` → `design` → `microgrid`,
//! `instance` → `envelope` → `design`, and `instance` → `model` → `design`/`microgrid`; nalgebra, pulp, serde and thiserror outside.

pub mod design;
pub mod envelope;
pub mod instance;
pub mod microgrid;
pub mod model;
pub mod variables;

pub use design::Design;
pub use microgrid::{Microgrid, MicrogridError};
