//! `dcmg-fmu`: the controlled DC microgrid as a model, without any FMI type.
//!
//! * [`microgrid`] — the `dcmg/1` input format, validation, incidence matrix, per-unit base.
//! * [`design`] — the `dcmg-design/1` file the designer writes and the FMU reads.
//! * [`model`] — the closed-loop equations (the designer certifies the very matrices the
//!   FMU simulates).
//!
//! The FMI C shell lives in the `dcmg-fmi` crate (`fmu/ffi`), the only unsafe code.

pub mod design;
pub mod microgrid;
pub mod model;

pub use design::Design;
pub use microgrid::{Microgrid, MicrogridError};
