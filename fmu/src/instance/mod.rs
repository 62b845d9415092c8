//! One FMI 2.0 co-simulation instance, in safe Rust and without any `fmi2*` C type.
//!
//! The C shell (`dcmg-fmi`) turns every exported call into one method here and reports the
//! [`Status`] that [`Instance::conclude`] returns — the ONE place where a
//! `Result<_, FmiError>` becomes an FMI status and where an error moves the instance into
//! the `error` (or `fatal`) state. As in the Reference FMUs, the generic FMI logic stands
//! apart from the model's part:
//!
//! * [`phase`] — the state machine: phases, functions and the mask of phases each function
//!   may be called in (any other call is `IllegalCall`, fmi2Error, with a log line naming
//!   function and phase);
//! * [`error`] — statuses, log categories and records, [`FmiError`];
//! * [`access`] — get/set of the model's variables by value reference ([`Kind`]);
//! * [`snapshot`] — the byte encoding of FMU states;
//! * `lifecycle` — the phase guard, setup, initialization (the start state), the load
//!   envelope's `envelope.inside`, terminate, reset, unsupported functions;
//! * `stepping` — time and stepping (below);
//! * `logging` — log records, debug categories, and [`Instance::conclude`];
//! * `fmu_states` — FMU-state handles (below);
//! * this module — the instance and the data an FMU state captures.
//!
//! # Time and stepping
//!
//! `doStep(t, h)` requires `h > 0` finite, `t` equal to the instance's time (to
//! 1e-9 relative), and `t + h` not past a declared stop time (1e-12 relative slack). It
//! steps the model's [`Simulator`] with the inputs held over the step (zero-order hold),
//! through the sharing layer's exchange ([`Exchange`], started at
//! `fmi2ExitInitializationMode`: it splits the step at its sample and arrival instants).
//! A model failure restores the state before the step and answers fmi2Discard
//! (`StepFailed`, `fmi2LastSuccessfulTime` = t).
//!
//! # FMU states
//!
//! A snapshot is a copy of every mutable datum (phase, time, inputs, parameters, initial
//! values, continuous state, the exchange's held values, queue and history). Handles are process-wide unique numbers, never pointers:
//! a handle that is unknown, freed or from another instance is refused. Serialization is
//! [`snapshot`]'s pointer-free byte string (magic, format version, the GUID of the design,
//! the data, a checksum).
//!
//! May use: its submodules, `crate::design`, `crate::model`, `crate::variables`.

pub mod access;
pub mod error;
mod fmu_states;
mod lifecycle;
mod logging;
pub mod phase;
pub mod snapshot;
mod stepping;

pub use access::{Boolean, CBool, Integer, Kind, Real};
pub use error::{FmiError, LogCategory, LogRecord, Status};
pub use phase::{Function, Phase};
pub use snapshot::{SERIAL_MAGIC, SERIAL_VERSION};

use crate::design::Design;
use crate::envelope::Envelope;
use crate::model::{Exchange, ExchangeCache, Inputs, ModelError, Parameters, Simulator, State};
use crate::variables::{guid, VariableTable};
use std::collections::HashMap;
use std::fmt;

/// How the continuous state starts: `init.steady_state`, and the initial values
/// (parameters `V0`, `I_t0`, `I0`) used when it is false.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct InitialValues {
    steady_state: bool,
    v0: Vec<f64>,
    it0: Vec<f64>,
    i0: Vec<f64>,
}

/// Everything an FMU state captures.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Data {
    phase: Phase,
    time: f64,
    stop_time: Option<f64>,
    inputs: Inputs,
    params: Parameters,
    init: InitialValues,
    state: State,
    /// The sharing layer's exchange (`comm.period`, `comm.delay`): held values, queue,
    /// grid history; started at `fmi2ExitInitializationMode`.
    exchange: Exchange,
    /// Per DG: was the last `load.Y` set negative (and stored as 0)? A warning is logged
    /// only when this becomes true.
    negative_y: Vec<bool>,
    /// The `envelope.inside` output: were the load inputs inside the design's certified
    /// envelope at exitInitializationMode / over the last step?
    envelope_inside: bool,
}

/// One co-simulation instance.
pub struct Instance {
    name: String,
    design: Design,
    table: VariableTable,
    guid: String,
    sim: Simulator,
    /// What the exchange derives from its state and the inputs (not part of a snapshot).
    exchange_cache: ExchangeCache,
    /// The design's certified load envelope (`None`: no robust block, always inside).
    envelope: Option<Envelope>,
    data: Data,
    /// True while the parameters and inputs are those of the last successful `fmi2DoStep`
    /// (cleared by every store, `fmi2Reset` and `fmi2SetFMUstate`): the next step may then
    /// reuse that step's validated matrices ([`Simulator::step_again`]).
    held: bool,
    snapshots: HashMap<u64, Data>,
    logging_on: bool,
    /// The debug categories (`logCalls`, `logStep`) named in `fmi2SetDebugLogging`; the
    /// status categories are sent regardless ([`LogCategory::always`]).
    categories: [bool; LogCategory::ALL.len()],
    log: Vec<LogRecord>,
    /// Set when the current call corrected a value: it then reports fmi2Warning.
    warned: bool,
}

impl fmt::Debug for Instance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Instance")
            .field("name", &self.name)
            .field("guid", &self.guid)
            .field("phase", &self.data.phase)
            .field("time", &self.data.time)
            .finish_non_exhaustive()
    }
}

impl Data {
    fn from_design(design: &Design) -> Data {
        let m = &design.microgrid;
        let (n, l) = (m.n_dgs(), m.n_lines());
        Data {
            phase: Phase::Instantiated,
            time: 0.0,
            stop_time: None,
            inputs: Inputs::from_design(design),
            params: Parameters::from_design(design),
            init: InitialValues {
                steady_state: true,
                v0: vec![0.0; n],
                it0: vec![0.0; n],
                i0: vec![0.0; l],
            },
            state: State::zeros(n, l),
            exchange: Exchange::Continuous,
            negative_y: vec![false; n],
            envelope_inside: true,
        }
    }

    /// The state the initial values give: V0, I_t0, I0, integrators and shifts at zero.
    fn initial_state(&self) -> State {
        let mut s = State::zeros(self.init.v0.len(), self.init.i0.len());
        s.v.clone_from(&self.init.v0);
        s.i_t.clone_from(&self.init.it0);
        s.i_line.clone_from(&self.init.i0);
        s
    }
}

impl Instance {
    /// An instance of the FMU built from the design file text `design_json` (`file` names
    /// it in messages). `expected_guid` is the importer's GUID from modelDescription.xml.
    pub fn new(
        name: &str,
        design_json: &str,
        file: &str,
        expected_guid: &str,
    ) -> Result<Instance, FmiError> {
        let design = Design::from_json_str(design_json, file).map_err(|e| FmiError::Design {
            message: e.to_string(),
        })?;
        let table = VariableTable::from_design(&design)?;
        let guid = guid(&table, &design);
        if guid != expected_guid {
            return Err(FmiError::GuidMismatch {
                expected: guid,
                got: expected_guid.to_string(),
            });
        }
        let sim = Simulator::new(&design.microgrid);
        let exchange_cache = ExchangeCache::new(&design.microgrid);
        let data = Data::from_design(&design);
        let envelope = Envelope::from_design(&design);
        Ok(Instance {
            name: name.to_string(),
            design,
            table,
            guid,
            sim,
            exchange_cache,
            envelope,
            data,
            held: false,
            snapshots: HashMap::new(),
            logging_on: false,
            categories: [false; LogCategory::ALL.len()],
            log: Vec::new(),
            warned: false,
        })
    }

    /// The GUID an FMU built from `design_json` carries (what `dcmg package` writes).
    pub fn guid_of(design_json: &str, file: &str) -> Result<String, FmiError> {
        let design = Design::from_json_str(design_json, file).map_err(|e| FmiError::Design {
            message: e.to_string(),
        })?;
        let table = VariableTable::from_design(&design)?;
        Ok(guid(&table, &design))
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn guid(&self) -> &str {
        &self.guid
    }

    pub fn phase(&self) -> Phase {
        self.data.phase
    }

    pub fn time(&self) -> f64 {
        self.data.time
    }

    pub fn table(&self) -> &VariableTable {
        &self.table
    }
}

fn model_error(function: Function, e: &ModelError) -> FmiError {
    FmiError::Model {
        function: function.name(),
        message: e.to_string(),
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod tests_exchange;
