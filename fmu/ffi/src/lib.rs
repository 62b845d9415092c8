//! The FMI 2.0 co-simulation C shell of the dcmg FMU: the only unsafe code of the project.
//!
//! Every FMI 2.0 function is exported with its standard C name (`fmi2DoStep`, …). Each
//! export
//!
//! 1. turns the `fmi2Component` into the instance by looking it up in a registry of live
//!    instances — the pointer is a key, never dereferenced — so a NULL, freed or foreign
//!    component is refused with fmi2Error instead of undefined behaviour;
//! 2. checks pointers before forming slices (NULL with count 0 is an empty slice, NULL with
//!    a count > 0 is refused);
//! 3. runs the safe method of [`dcmg_fmu::instance::Instance`] inside `catch_unwind`; a
//!    panic becomes fmi2Fatal with a logged message, and the instance becomes `fatal`;
//! 4. reports the status from `Instance::conclude` (the single Result → status place) and
//!    forwards the instance's log records to the importer's logger callback, `%` doubled.
//!
//! Nothing is printed to stdout or stderr: the panic hook installed at the first
//! `fmi2Instantiate` records the location instead of printing.
//!
//! The design is read at `fmi2Instantiate` from `<fmuResourceLocation>/design.json`
//! ([`uri::resource_dir`]), falling back to `<dir of this library>/../../resources` (found
//! with `dladdr`) when the URI is unusable. The GUID the importer passes must be the one
//! this binary recomputes from that design.
//!
//! The C types of `fmi2TypesPlatform.h`/`fmi2FunctionTypes.h` are declared by hand (no
//! bindgen) in `types`, re-exported here.
//!
//! May use: [`uri`], `dcmg_fmu::instance` (never the model or the variables directly).
//!
//! The modules: `types` (the C types); the shared helpers `logger` (the importer's
//! logger), `guard` (registry and panic guard), `pointers` (C arrays, strings,
//! out-pointers), `resources` (finding `design.json`); the exports, grouped as the FMI 2.0
//! standard groups them: `instantiation` (2.1.4–2.1.5), `lifecycle` (2.1.6),
//! `variables` (2.1.7), `state` (2.1.8), `derivatives` (2.1.9, 4.2.1), `stepping`
//! (4.2.2–4.2.3), `model_exchange` (chapter 3). Every export is re-exported at the crate
//! root under its C name.

#![allow(non_camel_case_types, non_snake_case, non_upper_case_globals)]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]
#![deny(clippy::missing_safety_doc)]

pub mod uri;

mod guard;
mod logger;
mod pointers;
mod resources;
mod types;

// Exports. Each `# Safety` section states what the importer must guarantee; pointers that
// may be NULL are checked before use.
mod derivatives;
mod instantiation;
mod lifecycle;
mod model_exchange;
mod state;
mod stepping;
mod variables;

pub use derivatives::*;
pub use guard::phase_of;
pub use instantiation::*;
pub use lifecycle::*;
pub use model_exchange::*;
pub use resources::fallback_resources;
pub use state::*;
pub use stepping::*;
pub use types::*;
pub use variables::*;
