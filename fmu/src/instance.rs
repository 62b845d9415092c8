//! One FMI 2.0 co-simulation instance, in safe Rust and without any `fmi2*` C type.
//!
//! The C shell (`dcmg-fmi`) turns every exported call into one method here and reports the
//! [`Status`] that [`Instance::conclude`] returns — the ONE place where a
//! `Result<_, FmiError>` becomes an FMI status and where an error moves the instance into
//! the `error` (or `fatal`) state.
//!
//! # State machine (FMI 2.0.4 §4.2.4, as the Reference FMUs guard it)
//!
//! ```text
//!  instantiate → Instantiated ─enterInitializationMode→ InitializationMode
//!     ─exitInitializationMode→ StepComplete ─doStep ok→ StepComplete
//!                                           ─doStep discard→ StepFailed
//!     StepComplete | StepFailed ─terminate→ Terminated
//!     any fmi2Error → Error, a panic → Fatal;   reset → Instantiated
//! ```
//!
//! Each [`Function`] has a mask of the phases it may be called in ([`Function::allowed`]);
//! any other call is `IllegalCall` (fmi2Error) with a log line naming function and phase.
//!
//! # Variables
//!
//! Get/set dispatch goes through the [`VariableTable`] alone: the value reference selects
//! a variable, the variable's [`Slot`] selects the field. A set call is checked completely
//! (types, causality and variability for the phase, finiteness, declared `min`) before any
//! value changes, so a refused call leaves the instance as it was.
//!
//! # Time and stepping
//!
//! `doStep(t, h)` requires `h > 0` finite, `t` equal to the instance's time (to
//! 1e-9 relative), and `t + h` not past a declared stop time (1e-12 relative slack). It
//! steps the model's [`Simulator`] with the inputs held over the step (zero-order hold).
//! A model failure restores the state before the step and answers fmi2Discard
//! (`StepFailed`, `fmi2LastSuccessfulTime` = t).
//!
//! # FMU states
//!
//! A snapshot is a copy of every mutable datum (phase, time, inputs, parameters, initial
//! values, continuous state). Handles are process-wide unique numbers, never pointers:
//! a handle that is unknown, freed or from another instance is refused. Serialization is
//! a pointer-free little-endian byte string (see [`SERIAL_MAGIC`]): magic, format
//! version, the GUID of the design, the data, and an FNV-1a-64 checksum of everything
//! before it. A buffer that is truncated, corrupted, of another version or of another
//! design is refused.

use crate::design::Design;
use crate::model::{
    ControlMode, Inputs, Layers, ModelError, Outputs, Parameters, Simulator, State,
};
use crate::variables::{
    fnv1a_64, guid, Causality, Layer, Slot, VarType, Variability, Variable, VariableTable,
    VariablesError, CONTROL_MODE_ITEMS,
};
use std::collections::HashMap;
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};

/// The phases of the FMI 2.0 co-simulation state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    Instantiated,
    InitializationMode,
    StepComplete,
    StepFailed,
    StepCanceled,
    Terminated,
    Error,
    Fatal,
}

impl Phase {
    /// Every phase an instance can be in.
    pub const ALL: [Phase; 8] = [
        Phase::Instantiated,
        Phase::InitializationMode,
        Phase::StepComplete,
        Phase::StepFailed,
        Phase::StepCanceled,
        Phase::Terminated,
        Phase::Error,
        Phase::Fatal,
    ];

    fn bit(self) -> u16 {
        1 << (self as u16)
    }

    fn from_u8(x: u8) -> Option<Phase> {
        Phase::ALL.get(usize::from(x)).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Phase::Instantiated => "instantiated",
            Phase::InitializationMode => "initializationMode",
            Phase::StepComplete => "stepComplete",
            Phase::StepFailed => "stepFailed",
            Phase::StepCanceled => "stepCanceled",
            Phase::Terminated => "terminated",
            Phase::Error => "error",
            Phase::Fatal => "fatal",
        }
    }
}

impl fmt::Display for Phase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

const INSTANTIATED: u16 = 1 << 0;
const INIT: u16 = 1 << 1;
const STEP_COMPLETE: u16 = 1 << 2;
const STEP_FAILED: u16 = 1 << 3;
const STEP_CANCELED: u16 = 1 << 4;
const TERMINATED: u16 = 1 << 5;
const ERROR: u16 = 1 << 6;
const NEVER: u16 = 0;

/// Every FMI 2.0 function that takes an instance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Function {
    SetDebugLogging,
    FreeInstance,
    SetupExperiment,
    EnterInitializationMode,
    ExitInitializationMode,
    Terminate,
    Reset,
    GetReal,
    GetInteger,
    GetBoolean,
    GetString,
    SetReal,
    SetInteger,
    SetBoolean,
    SetString,
    GetFmuState,
    SetFmuState,
    FreeFmuState,
    SerializedFmuStateSize,
    SerializeFmuState,
    DeserializeFmuState,
    GetDirectionalDerivative,
    SetRealInputDerivatives,
    GetRealOutputDerivatives,
    DoStep,
    CancelStep,
    GetStatus,
    GetRealStatus,
    GetIntegerStatus,
    GetBooleanStatus,
    GetStringStatus,
    // Model exchange only: never allowed in this co-simulation FMU.
    EnterEventMode,
    NewDiscreteStates,
    EnterContinuousTimeMode,
    CompletedIntegratorStep,
    SetTime,
    SetContinuousStates,
    GetDerivatives,
    GetEventIndicators,
    GetContinuousStates,
    GetNominalsOfContinuousStates,
}

impl Function {
    /// Every function, for call-sequence tables.
    pub const ALL: [Function; 41] = [
        Function::SetDebugLogging,
        Function::FreeInstance,
        Function::SetupExperiment,
        Function::EnterInitializationMode,
        Function::ExitInitializationMode,
        Function::Terminate,
        Function::Reset,
        Function::GetReal,
        Function::GetInteger,
        Function::GetBoolean,
        Function::GetString,
        Function::SetReal,
        Function::SetInteger,
        Function::SetBoolean,
        Function::SetString,
        Function::GetFmuState,
        Function::SetFmuState,
        Function::FreeFmuState,
        Function::SerializedFmuStateSize,
        Function::SerializeFmuState,
        Function::DeserializeFmuState,
        Function::GetDirectionalDerivative,
        Function::SetRealInputDerivatives,
        Function::GetRealOutputDerivatives,
        Function::DoStep,
        Function::CancelStep,
        Function::GetStatus,
        Function::GetRealStatus,
        Function::GetIntegerStatus,
        Function::GetBooleanStatus,
        Function::GetStringStatus,
        Function::EnterEventMode,
        Function::NewDiscreteStates,
        Function::EnterContinuousTimeMode,
        Function::CompletedIntegratorStep,
        Function::SetTime,
        Function::SetContinuousStates,
        Function::GetDerivatives,
        Function::GetEventIndicators,
        Function::GetContinuousStates,
        Function::GetNominalsOfContinuousStates,
    ];

    /// The C name of the function.
    pub fn name(self) -> &'static str {
        use Function::*;
        match self {
            SetDebugLogging => "fmi2SetDebugLogging",
            FreeInstance => "fmi2FreeInstance",
            SetupExperiment => "fmi2SetupExperiment",
            EnterInitializationMode => "fmi2EnterInitializationMode",
            ExitInitializationMode => "fmi2ExitInitializationMode",
            Terminate => "fmi2Terminate",
            Reset => "fmi2Reset",
            GetReal => "fmi2GetReal",
            GetInteger => "fmi2GetInteger",
            GetBoolean => "fmi2GetBoolean",
            GetString => "fmi2GetString",
            SetReal => "fmi2SetReal",
            SetInteger => "fmi2SetInteger",
            SetBoolean => "fmi2SetBoolean",
            SetString => "fmi2SetString",
            GetFmuState => "fmi2GetFMUstate",
            SetFmuState => "fmi2SetFMUstate",
            FreeFmuState => "fmi2FreeFMUstate",
            SerializedFmuStateSize => "fmi2SerializedFMUstateSize",
            SerializeFmuState => "fmi2SerializeFMUstate",
            DeserializeFmuState => "fmi2DeSerializeFMUstate",
            GetDirectionalDerivative => "fmi2GetDirectionalDerivative",
            SetRealInputDerivatives => "fmi2SetRealInputDerivatives",
            GetRealOutputDerivatives => "fmi2GetRealOutputDerivatives",
            DoStep => "fmi2DoStep",
            CancelStep => "fmi2CancelStep",
            GetStatus => "fmi2GetStatus",
            GetRealStatus => "fmi2GetRealStatus",
            GetIntegerStatus => "fmi2GetIntegerStatus",
            GetBooleanStatus => "fmi2GetBooleanStatus",
            GetStringStatus => "fmi2GetStringStatus",
            EnterEventMode => "fmi2EnterEventMode",
            NewDiscreteStates => "fmi2NewDiscreteStates",
            EnterContinuousTimeMode => "fmi2EnterContinuousTimeMode",
            CompletedIntegratorStep => "fmi2CompletedIntegratorStep",
            SetTime => "fmi2SetTime",
            SetContinuousStates => "fmi2SetContinuousStates",
            GetDerivatives => "fmi2GetDerivatives",
            GetEventIndicators => "fmi2GetEventIndicators",
            GetContinuousStates => "fmi2GetContinuousStates",
            GetNominalsOfContinuousStates => "fmi2GetNominalsOfContinuousStates",
        }
    }

    /// The phases the function may be called in (the Reference FMUs' masks, restricted to
    /// co-simulation; `fmi2CancelStep` needs `stepInProgress`, which a synchronous
    /// `fmi2DoStep` never enters).
    pub fn allowed(self) -> u16 {
        use Function::*;
        let any_but_fatal =
            INSTANTIATED | INIT | STEP_COMPLETE | STEP_FAILED | STEP_CANCELED | TERMINATED | ERROR;
        let readable = INIT | STEP_COMPLETE | STEP_FAILED | STEP_CANCELED | TERMINATED | ERROR;
        match self {
            SetDebugLogging | FreeInstance | Reset => any_but_fatal,
            GetFmuState
            | SetFmuState
            | FreeFmuState
            | SerializedFmuStateSize
            | SerializeFmuState
            | DeserializeFmuState => any_but_fatal,
            SetupExperiment | EnterInitializationMode => INSTANTIATED,
            ExitInitializationMode => INIT,
            Terminate => STEP_COMPLETE | STEP_FAILED,
            GetReal | GetInteger | GetBoolean | GetString | GetDirectionalDerivative => readable,
            SetReal | SetInteger | SetBoolean | SetString => INSTANTIATED | INIT | STEP_COMPLETE,
            SetRealInputDerivatives => INSTANTIATED | INIT | STEP_COMPLETE,
            GetRealOutputDerivatives => {
                STEP_COMPLETE | STEP_FAILED | STEP_CANCELED | TERMINATED | ERROR
            }
            DoStep => STEP_COMPLETE,
            CancelStep => NEVER,
            GetStatus | GetRealStatus | GetIntegerStatus | GetBooleanStatus | GetStringStatus => {
                STEP_COMPLETE | STEP_FAILED | TERMINATED
            }
            EnterEventMode
            | NewDiscreteStates
            | EnterContinuousTimeMode
            | CompletedIntegratorStep
            | SetTime
            | SetContinuousStates
            | GetDerivatives
            | GetEventIndicators
            | GetContinuousStates
            | GetNominalsOfContinuousStates => NEVER,
        }
    }

    /// May the function be called in `phase`?
    pub fn allowed_in(self, phase: Phase) -> bool {
        self.allowed() & phase.bit() != 0
    }

    fn is_model_exchange(self) -> bool {
        use Function::*;
        matches!(
            self,
            EnterEventMode
                | NewDiscreteStates
                | EnterContinuousTimeMode
                | CompletedIntegratorStep
                | SetTime
                | SetContinuousStates
                | GetDerivatives
                | GetEventIndicators
                | GetContinuousStates
                | GetNominalsOfContinuousStates
        )
    }
}

/// The status a call reports (the FMI 2.0 `fmi2Status` values, without `fmi2Pending`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Status {
    Ok,
    Warning,
    Discard,
    Error,
    Fatal,
}

/// The log categories of `modelDescription.xml` (`LogCategories`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LogCategory {
    /// Refused calls and values, failed reads (always sent).
    Error,
    /// A step the model could not complete (fmi2Discard; always sent).
    Discard,
    /// Internal failures (a caught panic; always sent).
    Fatal,
    /// Every call with its arguments (debug logging).
    Calls,
    /// Integrator statistics of each communication step (debug logging).
    Step,
}

impl LogCategory {
    pub const ALL: [LogCategory; 5] = [
        LogCategory::Error,
        LogCategory::Discard,
        LogCategory::Fatal,
        LogCategory::Calls,
        LogCategory::Step,
    ];

    pub fn name(self) -> &'static str {
        match self {
            LogCategory::Error => "logStatusError",
            LogCategory::Discard => "logStatusDiscard",
            LogCategory::Fatal => "logStatusFatal",
            LogCategory::Calls => "logCalls",
            LogCategory::Step => "logStep",
        }
    }

    pub fn description(self) -> &'static str {
        match self {
            LogCategory::Error => "refused calls and values (always logged)",
            LogCategory::Discard => {
                "communication steps the model could not complete (always logged)"
            }
            LogCategory::Fatal => "internal failures (always logged)",
            LogCategory::Calls => "every FMI call with its arguments",
            LogCategory::Step => "integrator statistics of every communication step",
        }
    }

    /// Categories sent whether or not debug logging is on.
    fn always(self) -> bool {
        matches!(
            self,
            LogCategory::Error | LogCategory::Discard | LogCategory::Fatal
        )
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// One message for the importer's logger: plain text (the C shell escapes `%`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogRecord {
    pub status: Status,
    pub category: LogCategory,
    pub message: String,
}

/// Why a call was refused. The message names the function, variable or value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FmiError {
    #[error("{function}: illegal call sequence: not allowed in state {phase}")]
    IllegalCall {
        function: &'static str,
        phase: Phase,
    },
    #[error("{function}: not supported: {reason}")]
    Unsupported {
        function: &'static str,
        reason: &'static str,
    },
    #[error("{function}: {message}")]
    BadArgument {
        function: &'static str,
        message: String,
    },
    #[error("{function}: unknown value reference {vr}")]
    UnknownValueReference { function: &'static str, vr: u32 },
    #[error("{function}: {name} (value reference {vr}) is a {declared}, not a {requested}")]
    WrongType {
        function: &'static str,
        vr: u32,
        name: String,
        declared: &'static str,
        requested: &'static str,
    },
    #[error("{function}: {name} cannot be set {reason}")]
    NotSettable {
        function: &'static str,
        name: String,
        reason: String,
    },
    #[error("{name} must be finite, got {value}")]
    NonFinite { name: String, value: f64 },
    #[error("{name} must be >= {min}, got {value}")]
    BelowMin { name: String, min: f64, value: f64 },
    #[error("{name} must be one of {allowed}, got {value}")]
    BadEnum {
        name: String,
        allowed: String,
        value: i32,
    },
    #[error("fmi2DoStep: communicationStepSize must be finite and > 0, got {h}")]
    BadStep { h: f64 },
    #[error("fmi2DoStep: currentCommunicationPoint {got} differs from the FMU's time {expected}")]
    TimeMismatch { expected: f64, got: f64 },
    #[error("fmi2DoStep: a step from {t} by {h} ends past the declared stop time {stop}")]
    PastStopTime { t: f64, h: f64, stop: f64 },
    #[error("fmi2DoStep: step from t = {t} by h = {h} discarded: {reason}")]
    StepDiscarded { t: f64, h: f64, reason: String },
    #[error("{function}: {message}")]
    Model {
        function: &'static str,
        message: String,
    },
    #[error("{function}: unknown FMU state handle {handle} (never issued by this instance, or already freed)")]
    UnknownFmuState { function: &'static str, handle: u64 },
    #[error("fmi2DeSerializeFMUstate: refused: {reason}")]
    CorruptState { reason: String },
    #[error("fmi2Instantiate: {message}")]
    Design { message: String },
    #[error("fmi2Instantiate: GUID {got} does not match this FMU's {expected} (modelDescription.xml and resources/design.json disagree)")]
    GuidMismatch { expected: String, got: String },
    #[error("{function}: internal error: {message}")]
    Internal {
        function: &'static str,
        message: String,
    },
}

impl FmiError {
    /// The FMI status this error reports.
    pub fn status(&self) -> Status {
        match self {
            FmiError::StepDiscarded { .. } => Status::Discard,
            FmiError::Internal { .. } => Status::Fatal,
            _ => Status::Error,
        }
    }
}

impl From<VariablesError> for FmiError {
    fn from(e: VariablesError) -> Self {
        FmiError::Design {
            message: e.to_string(),
        }
    }
}

/// The initial values of the continuous states (parameters `V0`, `I_t0`, `I0`).
#[derive(Debug, Clone, PartialEq)]
struct InitialValues {
    v0: Vec<f64>,
    it0: Vec<f64>,
    i0: Vec<f64>,
}

/// Everything an FMU state captures.
#[derive(Debug, Clone, PartialEq)]
struct Data {
    phase: Phase,
    time: f64,
    stop_time: Option<f64>,
    inputs: Inputs,
    params: Parameters,
    init: InitialValues,
    state: State,
}

/// Serialized FMU states start with these bytes.
pub const SERIAL_MAGIC: &[u8; 8] = b"DCMGFMU\x01";
/// The serialization format this binary writes and reads.
pub const SERIAL_VERSION: u32 = 1;

/// Handles of FMU states, unique in the process (never 0).
static NEXT_HANDLE: AtomicU64 = AtomicU64::new(1);

/// A values from `fmi2GetBoolean`/`fmi2SetBoolean` (C `int`).
pub type CBool = i32;

/// One co-simulation instance.
pub struct Instance {
    name: String,
    design: Design,
    table: VariableTable,
    guid: String,
    sim: Simulator,
    data: Data,
    /// True while the parameters and inputs are those of the last successful `fmi2DoStep`
    /// (cleared by every store, `fmi2Reset` and `fmi2SetFMUstate`): the next step may then
    /// reuse that step's validated matrices ([`Simulator::step_again`]).
    held: bool,
    snapshots: HashMap<u64, Data>,
    logging_on: bool,
    categories: [bool; 5],
    log: Vec<LogRecord>,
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
            inputs: Inputs::from_microgrid(m),
            params: Parameters::from_design(design),
            init: InitialValues {
                v0: vec![0.0; n],
                it0: vec![0.0; n],
                i0: vec![0.0; l],
            },
            state: State::zeros(n, l),
        }
    }

    /// The state at the start: the initial values, integrators and shifts at zero.
    fn initial_state(&self) -> State {
        let mut s = State::zeros(self.init.v0.len(), self.init.i0.len());
        s.v.clone_from(&self.init.v0);
        s.i_t.clone_from(&self.init.it0);
        s.i_line.clone_from(&self.init.i0);
        s
    }
}

/// A value to store, checked against its variable before anything changes.
enum NewValue {
    Real(f64),
    Int(i32),
    Bool(bool),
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
        let data = Data::from_design(&design);
        Ok(Instance {
            name: name.to_string(),
            design,
            table,
            guid,
            sim,
            data,
            held: false,
            snapshots: HashMap::new(),
            logging_on: false,
            categories: [true; 5],
            log: Vec::new(),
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

    /// Messages for the importer's logger since the last call (the C shell forwards them).
    pub fn take_log(&mut self) -> Vec<LogRecord> {
        std::mem::take(&mut self.log)
    }

    fn emit(&mut self, status: Status, category: LogCategory, message: String) {
        let wanted = category.always() || (self.logging_on && self.categories[category.index()]);
        if wanted {
            self.log.push(LogRecord {
                status,
                category,
                message,
            });
        }
    }

    /// Log a call with its arguments (category `logCalls`, debug logging only). The text is
    /// built only when it will be sent.
    pub fn log_call(&mut self, message: impl FnOnce() -> String) {
        if self.logging_on && self.categories[LogCategory::Calls.index()] {
            let text = message();
            self.emit(Status::Ok, LogCategory::Calls, text);
        }
    }

    /// Guard: is `function` allowed now? Call first in every method.
    pub fn check_phase(&self, function: Function) -> Result<(), FmiError> {
        if function.allowed_in(self.data.phase) {
            Ok(())
        } else {
            Err(FmiError::IllegalCall {
                function: function.name(),
                phase: self.data.phase,
            })
        }
    }

    /// THE conversion of a call's result into its FMI status: an error is logged in its
    /// category and moves the instance into `error` (fmi2Error) or `fatal` (fmi2Fatal);
    /// fmi2Discard from `fmi2DoStep` leaves it in `stepFailed` (set by [`Instance::do_step`]).
    pub fn conclude<T>(&mut self, result: Result<T, FmiError>) -> (Status, Option<T>) {
        match result {
            Ok(value) => (Status::Ok, Some(value)),
            Err(e) => {
                let status = e.status();
                let category = match status {
                    Status::Discard => LogCategory::Discard,
                    Status::Fatal => LogCategory::Fatal,
                    _ => LogCategory::Error,
                };
                match status {
                    // fatal is final: nothing but fmi2FreeInstance may follow it.
                    Status::Error if self.data.phase != Phase::Fatal => {
                        self.data.phase = Phase::Error
                    }
                    Status::Fatal => self.data.phase = Phase::Fatal,
                    _ => {}
                }
                self.emit(status, category, e.to_string());
                (status, None)
            }
        }
    }

    /// Mark the instance as irreparably broken after a caught panic.
    pub fn set_fatal(&mut self, message: String) {
        let _ = self.conclude::<()>(Err(FmiError::Internal {
            function: "FMU",
            message,
        }));
    }

    /// `fmi2SetDebugLogging`: `categories` empty means all of them.
    pub fn set_debug_logging(&mut self, on: bool, categories: &[&str]) -> Result<(), FmiError> {
        self.check_phase(Function::SetDebugLogging)?;
        let mut selected = [categories.is_empty(); 5];
        for name in categories {
            let category = LogCategory::ALL
                .iter()
                .find(|c| c.name() == *name)
                .ok_or_else(|| FmiError::BadArgument {
                    function: Function::SetDebugLogging.name(),
                    message: format!(
                        "unknown log category {name:?} (declared: {})",
                        LogCategory::ALL.map(LogCategory::name).join(", ")
                    ),
                })?;
            selected[category.index()] = true;
        }
        self.logging_on = on;
        if on {
            self.categories = selected;
        } else if !categories.is_empty() {
            for (i, s) in selected.iter().enumerate() {
                if *s {
                    self.categories[i] = false;
                }
            }
            self.logging_on = self.categories.iter().any(|c| *c);
        }
        Ok(())
    }

    /// Start debug logging at instantiation (`loggingOn`).
    pub fn set_logging_on(&mut self, on: bool) {
        self.logging_on = on;
    }

    /// `fmi2SetupExperiment`.
    pub fn setup_experiment(
        &mut self,
        _tolerance: Option<f64>,
        start_time: f64,
        stop_time: Option<f64>,
    ) -> Result<(), FmiError> {
        let function = Function::SetupExperiment.name();
        self.check_phase(Function::SetupExperiment)?;
        if !start_time.is_finite() {
            return Err(FmiError::BadArgument {
                function,
                message: format!("startTime must be finite, got {start_time}"),
            });
        }
        if let Some(stop) = stop_time {
            if stop.is_nan() || stop < start_time {
                return Err(FmiError::BadArgument {
                    function,
                    message: format!("stopTime {stop} must be >= startTime {start_time}"),
                });
            }
        }
        self.data.time = start_time;
        self.data.stop_time = stop_time;
        Ok(())
    }

    /// `fmi2EnterInitializationMode`.
    pub fn enter_initialization_mode(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::EnterInitializationMode)?;
        self.data.phase = Phase::InitializationMode;
        Ok(())
    }

    /// `fmi2ExitInitializationMode`: the continuous state starts from the initial values.
    pub fn exit_initialization_mode(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::ExitInitializationMode)?;
        let state = self.data.initial_state();
        self.sim
            .check(&state, &self.data.params, &self.data.inputs)
            .map_err(|e| model_error(Function::ExitInitializationMode, &e))?;
        self.data.state = state;
        self.data.phase = Phase::StepComplete;
        Ok(())
    }

    /// `fmi2Terminate`.
    pub fn terminate(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::Terminate)?;
        self.data.phase = Phase::Terminated;
        Ok(())
    }

    /// `fmi2Reset`: back to `instantiated` with every start value (FMU states the importer
    /// holds stay valid).
    pub fn reset(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::Reset)?;
        self.data = Data::from_design(&self.design);
        self.held = false;
        Ok(())
    }

    /// The continuous state as the outputs see it now: before `exitInitializationMode` it is
    /// the one the initial values give.
    fn current_state(&self) -> State {
        match self.data.phase {
            Phase::Instantiated | Phase::InitializationMode => self.data.initial_state(),
            _ => self.data.state.clone(),
        }
    }

    fn outputs(&self) -> Outputs {
        self.sim
            .outputs(&self.current_state(), &self.data.params, &self.data.inputs)
    }

    fn lookup(
        &self,
        function: Function,
        vr: u32,
        requested: VarType,
    ) -> Result<&Variable, FmiError> {
        let var = self.table.get(vr).ok_or(FmiError::UnknownValueReference {
            function: function.name(),
            vr,
        })?;
        let compatible = var.var_type == requested
            || (requested == VarType::Integer && var.var_type == VarType::Enumeration);
        if !compatible {
            return Err(FmiError::WrongType {
                function: function.name(),
                vr,
                name: var.name.clone(),
                declared: var.var_type.as_str(),
                requested: requested.as_str(),
            });
        }
        Ok(var)
    }

    fn read_real(&self, slot: Slot, out: &Option<Outputs>) -> f64 {
        let d = &self.data;
        let is_output = matches!(
            slot,
            Slot::V(_)
                | Slot::It(_)
                | Slot::Ipu(_)
                | Slot::U(_)
                | Slot::ILine(_)
                | Slot::VAvg
                | Slot::IpuSpread
        );
        if is_output && out.is_none() {
            return self.read_real(slot, &Some(self.outputs()));
        }
        let o = || out.as_ref().expect("computed above for output slots");
        match slot {
            Slot::LoadY(i) => d.inputs.load_y[i],
            Slot::LoadI(i) => d.inputs.load_i[i],
            Slot::LoadP(i) => d.inputs.load_p[i],
            Slot::Wv(i) => d.inputs.w_v[i],
            Slot::Wc(i) => d.inputs.w_c[i],
            Slot::WLine(l) => d.inputs.w_line[l],
            Slot::V(i) => o().v[i],
            Slot::It(i) => o().i_t[i],
            Slot::Ipu(i) => o().i_pu[i],
            Slot::U(i) => o().u[i],
            Slot::ILine(l) => o().i_line[l],
            Slot::VAvg => o().v_avg,
            Slot::IpuSpread => o().i_pu_spread,
            Slot::VRef(i) => d.params.v_ref[i],
            Slot::Kp(i) => d.params.kp[i],
            Slot::Ki(i) => d.params.ki[i],
            Slot::K(i, j) => d.params.k[(i, j)],
            Slot::Is => d.params.i_s,
            Slot::CplVth => d.params.cpl_v_th,
            Slot::V0(i) => d.init.v0[i],
            Slot::It0(i) => d.init.it0[i],
            Slot::I0(l) => d.init.i0[l],
            Slot::US(i) => {
                let dg = &self.design.microgrid.dgs[i];
                let i_rated = dg.p_rated / self.design.microgrid.v_nominal;
                d.params.v_ref[i] + dg.r_t * i_rated * d.params.i_s
            }
            Slot::Integrator(i) => self.current_state().v_int[i],
            Slot::SecondaryShift(i) => self.current_state().z[i],
            Slot::DroopShift => self.current_state().delta,
            Slot::Layer(_) | Slot::Mode => f64::NAN,
        }
    }

    /// `fmi2GetReal`.
    pub fn get_real(&mut self, vrs: &[u32], values: &mut [f64]) -> Result<(), FmiError> {
        self.check_phase(Function::GetReal)?;
        let wants_outputs = vrs.iter().any(|vr| {
            self.table
                .get(*vr)
                .is_some_and(|v| v.causality == Causality::Output)
        });
        let outputs = wants_outputs.then(|| self.outputs());
        for (vr, value) in vrs.iter().zip(values.iter_mut()) {
            let slot = self.lookup(Function::GetReal, *vr, VarType::Real)?.slot;
            *value = self.read_real(slot, &outputs);
        }
        Ok(())
    }

    /// `fmi2GetInteger` (the Enumeration `control.mode`).
    pub fn get_integer(&mut self, vrs: &[u32], values: &mut [i32]) -> Result<(), FmiError> {
        self.check_phase(Function::GetInteger)?;
        for (vr, value) in vrs.iter().zip(values.iter_mut()) {
            let var = self.lookup(Function::GetInteger, *vr, VarType::Integer)?;
            *value = match var.slot {
                Slot::Mode => mode_value(self.data.params.mode),
                _ => 0,
            };
        }
        Ok(())
    }

    /// `fmi2GetBoolean` (the layer switches).
    pub fn get_boolean(&mut self, vrs: &[u32], values: &mut [CBool]) -> Result<(), FmiError> {
        self.check_phase(Function::GetBoolean)?;
        for (vr, value) in vrs.iter().zip(values.iter_mut()) {
            let var = self.lookup(Function::GetBoolean, *vr, VarType::Boolean)?;
            let layers = self.data.inputs.layers;
            *value = CBool::from(match var.slot {
                Slot::Layer(Layer::SteadyState) => layers.steady_state,
                Slot::Layer(Layer::Local) => layers.local,
                Slot::Layer(Layer::Distributed) => layers.distributed,
                Slot::Layer(Layer::Secondary) => layers.secondary,
                _ => false,
            });
        }
        Ok(())
    }

    /// `fmi2GetString`: there are no String variables, so any reference is unknown.
    pub fn get_string(&mut self, vrs: &[u32]) -> Result<Vec<&'static str>, FmiError> {
        self.check_phase(Function::GetString)?;
        for vr in vrs {
            self.lookup(Function::GetString, *vr, VarType::String)?;
        }
        Ok(Vec::new())
    }

    /// May `var` be set in the current phase (FMI 2.0.4 Table 3/§4.2.4)?
    fn check_settable(&self, function: Function, var: &Variable) -> Result<(), FmiError> {
        let refuse = |reason: String| FmiError::NotSettable {
            function: function.name(),
            name: var.name.clone(),
            reason,
        };
        if !var.is_settable() {
            return Err(refuse(format!(
                "(causality {}: only inputs and parameters can be set)",
                var.causality.as_str()
            )));
        }
        if self.data.phase == Phase::StepComplete
            && var.causality == Causality::Parameter
            && var.variability == Variability::Fixed
        {
            return Err(refuse(
                "after fmi2ExitInitializationMode (variability fixed)".to_string(),
            ));
        }
        Ok(())
    }

    fn check_value(var: &Variable, value: &NewValue) -> Result<(), FmiError> {
        match *value {
            NewValue::Real(x) => {
                if !x.is_finite() {
                    return Err(FmiError::NonFinite {
                        name: var.name.clone(),
                        value: x,
                    });
                }
                if let Some(min) = var.min {
                    if x < min {
                        return Err(FmiError::BelowMin {
                            name: var.name.clone(),
                            min,
                            value: x,
                        });
                    }
                }
                if matches!(var.slot, Slot::VRef(_) | Slot::CplVth) && x <= 0.0 {
                    return Err(FmiError::BelowMin {
                        name: format!("{} (strictly)", var.name),
                        min: 0.0,
                        value: x,
                    });
                }
            }
            NewValue::Int(v) => {
                if var.slot == Slot::Mode && !CONTROL_MODE_ITEMS.iter().any(|it| it.1 == v) {
                    return Err(FmiError::BadEnum {
                        name: var.name.clone(),
                        allowed: CONTROL_MODE_ITEMS
                            .iter()
                            .map(|(n, v, _)| format!("{v} ({n})"))
                            .collect::<Vec<_>>()
                            .join(", "),
                        value: v,
                    });
                }
            }
            NewValue::Bool(_) => {}
        }
        Ok(())
    }

    fn store(&mut self, slot: Slot, value: NewValue) {
        self.held = false;
        let d = &mut self.data;
        match (slot, value) {
            (Slot::LoadY(i), NewValue::Real(x)) => d.inputs.load_y[i] = x,
            (Slot::LoadI(i), NewValue::Real(x)) => d.inputs.load_i[i] = x,
            (Slot::LoadP(i), NewValue::Real(x)) => d.inputs.load_p[i] = x,
            (Slot::Wv(i), NewValue::Real(x)) => d.inputs.w_v[i] = x,
            (Slot::Wc(i), NewValue::Real(x)) => d.inputs.w_c[i] = x,
            (Slot::WLine(l), NewValue::Real(x)) => d.inputs.w_line[l] = x,
            (Slot::VRef(i), NewValue::Real(x)) => d.params.v_ref[i] = x,
            (Slot::Kp(i), NewValue::Real(x)) => d.params.kp[i] = x,
            (Slot::Ki(i), NewValue::Real(x)) => d.params.ki[i] = x,
            (Slot::K(i, j), NewValue::Real(x)) => d.params.k[(i, j)] = x,
            (Slot::Is, NewValue::Real(x)) => d.params.i_s = x,
            (Slot::CplVth, NewValue::Real(x)) => d.params.cpl_v_th = x,
            (Slot::V0(i), NewValue::Real(x)) => d.init.v0[i] = x,
            (Slot::It0(i), NewValue::Real(x)) => d.init.it0[i] = x,
            (Slot::I0(l), NewValue::Real(x)) => d.init.i0[l] = x,
            (Slot::Mode, NewValue::Int(v)) => d.params.mode = mode_from_value(v),
            (Slot::Layer(layer), NewValue::Bool(b)) => {
                let layers: &mut Layers = &mut d.inputs.layers;
                match layer {
                    Layer::SteadyState => layers.steady_state = b,
                    Layer::Local => layers.local = b,
                    Layer::Distributed => layers.distributed = b,
                    Layer::Secondary => layers.secondary = b,
                }
            }
            // Unreachable: `check_settable` refuses every other slot and `lookup` the types.
            _ => {}
        }
    }

    /// Check every value, then store them all (all or nothing).
    fn set_values(
        &mut self,
        function: Function,
        requested: VarType,
        vrs: &[u32],
        values: impl Iterator<Item = NewValue>,
    ) -> Result<(), FmiError> {
        self.check_phase(function)?;
        let mut checked = Vec::with_capacity(vrs.len());
        for (vr, value) in vrs.iter().zip(values) {
            let var = self.lookup(function, *vr, requested)?;
            self.check_settable(function, var)?;
            Self::check_value(var, &value)?;
            checked.push((var.slot, value));
        }
        for (slot, value) in checked {
            self.store(slot, value);
        }
        Ok(())
    }

    /// `fmi2SetReal`.
    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> Result<(), FmiError> {
        self.set_values(
            Function::SetReal,
            VarType::Real,
            vrs,
            values.iter().map(|x| NewValue::Real(*x)),
        )
    }

    /// `fmi2SetInteger`.
    pub fn set_integer(&mut self, vrs: &[u32], values: &[i32]) -> Result<(), FmiError> {
        self.set_values(
            Function::SetInteger,
            VarType::Integer,
            vrs,
            values.iter().map(|x| NewValue::Int(*x)),
        )
    }

    /// `fmi2SetBoolean` (any non-zero value is true).
    pub fn set_boolean(&mut self, vrs: &[u32], values: &[CBool]) -> Result<(), FmiError> {
        self.set_values(
            Function::SetBoolean,
            VarType::Boolean,
            vrs,
            values.iter().map(|x| NewValue::Bool(*x != 0)),
        )
    }

    /// `fmi2SetString`: there are no String variables.
    pub fn set_string(&mut self, vrs: &[u32]) -> Result<(), FmiError> {
        self.check_phase(Function::SetString)?;
        for vr in vrs {
            self.lookup(Function::SetString, *vr, VarType::String)?;
        }
        Ok(())
    }

    /// `fmi2DoStep` (synchronous).
    pub fn do_step(&mut self, t: f64, h: f64) -> Result<(), FmiError> {
        self.check_phase(Function::DoStep)?;
        if !(h.is_finite() && h > 0.0) {
            return Err(FmiError::BadStep { h });
        }
        let now = self.data.time;
        if !t.is_finite() || (t - now).abs() > 1e-9 * now.abs().max(1.0) {
            return Err(FmiError::TimeMismatch {
                expected: now,
                got: t,
            });
        }
        if let Some(stop) = self.data.stop_time {
            if t + h > stop + 1e-12 * stop.abs().max(1.0) {
                return Err(FmiError::PastStopTime { t, h, stop });
            }
        }
        // the state is left alone on error (Simulator::step's contract)
        let d = &mut self.data;
        let again = if self.held {
            self.sim.step_again(&mut d.state, h)
        } else {
            None
        };
        let result = again.unwrap_or_else(|| self.sim.step(&mut d.state, &d.params, &d.inputs, h));
        self.held = result.is_ok();
        match result {
            Ok(stats) => {
                self.data.time = t + h;
                if self.logging_on && self.categories[LogCategory::Step.index()] {
                    self.emit(
                        Status::Ok,
                        LogCategory::Step,
                        format!("step {t} -> {}: {stats:?}", t + h),
                    );
                }
                Ok(())
            }
            Err(e @ ModelError::Diverged { .. }) => {
                self.data.phase = Phase::StepFailed;
                Err(FmiError::StepDiscarded {
                    t,
                    h,
                    reason: e.to_string(),
                })
            }
            Err(e) => Err(model_error(Function::DoStep, &e)),
        }
    }

    /// `fmi2CancelStep`: `fmi2DoStep` never returns fmi2Pending, so this is never legal.
    pub fn cancel_step(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::CancelStep)
    }

    /// `fmi2GetRealStatus(fmi2LastSuccessfulTime)`.
    pub fn last_successful_time(&mut self) -> Result<f64, FmiError> {
        self.check_phase(Function::GetRealStatus)?;
        Ok(self.data.time)
    }

    /// `fmi2GetBooleanStatus(fmi2Terminated)`: the FMU never asks to stop early.
    pub fn terminated_status(&mut self) -> Result<bool, FmiError> {
        self.check_phase(Function::GetBooleanStatus)?;
        Ok(false)
    }

    /// A function (or a status kind) this FMU does not provide: checks the phase first,
    /// then refuses with the reason.
    pub fn unsupported(
        &mut self,
        function: Function,
        reason: &'static str,
    ) -> Result<(), FmiError> {
        if !function.is_model_exchange() {
            self.check_phase(function)?;
        }
        Err(FmiError::Unsupported {
            function: function.name(),
            reason,
        })
    }

    /// `fmi2GetFMUstate`: a new handle, or overwrite `existing`.
    pub fn get_fmu_state(&mut self, existing: Option<u64>) -> Result<u64, FmiError> {
        self.check_phase(Function::GetFmuState)?;
        let handle = match existing {
            Some(h) if self.snapshots.contains_key(&h) => h,
            Some(h) => {
                return Err(FmiError::UnknownFmuState {
                    function: Function::GetFmuState.name(),
                    handle: h,
                })
            }
            None => NEXT_HANDLE.fetch_add(1, Ordering::Relaxed),
        };
        self.snapshots.insert(handle, self.data.clone());
        Ok(handle)
    }

    fn snapshot(&self, function: Function, handle: u64) -> Result<&Data, FmiError> {
        self.snapshots
            .get(&handle)
            .ok_or(FmiError::UnknownFmuState {
                function: function.name(),
                handle,
            })
    }

    /// `fmi2SetFMUstate`.
    pub fn set_fmu_state(&mut self, handle: u64) -> Result<(), FmiError> {
        self.check_phase(Function::SetFmuState)?;
        self.data = self.snapshot(Function::SetFmuState, handle)?.clone();
        self.held = false;
        Ok(())
    }

    /// `fmi2FreeFMUstate`.
    pub fn free_fmu_state(&mut self, handle: u64) -> Result<(), FmiError> {
        self.check_phase(Function::FreeFmuState)?;
        self.snapshots
            .remove(&handle)
            .map(|_| ())
            .ok_or(FmiError::UnknownFmuState {
                function: Function::FreeFmuState.name(),
                handle,
            })
    }

    /// `fmi2SerializeFMUstate` / `fmi2SerializedFMUstateSize`: the bytes of a snapshot.
    pub fn serialize_fmu_state(
        &mut self,
        function: Function,
        handle: u64,
    ) -> Result<Vec<u8>, FmiError> {
        self.check_phase(function)?;
        let data = self.snapshot(function, handle)?;
        Ok(encode(&self.guid, data))
    }

    /// `fmi2DeSerializeFMUstate`: a new handle holding the decoded snapshot.
    pub fn deserialize_fmu_state(&mut self, bytes: &[u8]) -> Result<u64, FmiError> {
        self.check_phase(Function::DeserializeFmuState)?;
        let data = decode(bytes, &self.guid, &self.design)
            .map_err(|reason| FmiError::CorruptState { reason })?;
        let handle = NEXT_HANDLE.fetch_add(1, Ordering::Relaxed);
        self.snapshots.insert(handle, data);
        Ok(handle)
    }

    /// Number of FMU states this instance holds (for leak tests).
    pub fn n_fmu_states(&self) -> usize {
        self.snapshots.len()
    }
}

fn model_error(function: Function, e: &ModelError) -> FmiError {
    FmiError::Model {
        function: function.name(),
        message: e.to_string(),
    }
}

fn mode_value(mode: ControlMode) -> i32 {
    match mode {
        ControlMode::Dissipativity => CONTROL_MODE_ITEMS[0].1,
        ControlMode::Droop => CONTROL_MODE_ITEMS[1].1,
    }
}

fn mode_from_value(v: i32) -> ControlMode {
    if v == CONTROL_MODE_ITEMS[1].1 {
        ControlMode::Droop
    } else {
        ControlMode::Dissipativity
    }
}

// ---------------------------------------------------------------------------------------
// Serialization: little-endian, pointer-free.
//
//   magic[8] version:u32 guid_len:u32 guid[guid_len] phase:u8 time:f64
//   stop_defined:u8 stop:f64 n_dgs:u32 n_lines:u32
//   load_y[N] load_i[N] load_p[N] w_v[N] w_c[N] w_line[L] layers:u8
//   v_ref[N] kp[N] ki[N] k[N*N] (row-major) i_s:f64 mode:u8 cpl_v_th:f64
//   v0[N] it0[N] i0[L] state_len:u32 state[state_len]
//   checksum:u64 = FNV-1a-64 of every byte before it
// ---------------------------------------------------------------------------------------

fn encode(guid: &str, d: &Data) -> Vec<u8> {
    let n = d.init.v0.len();
    let l = d.init.i0.len();
    let mut b = Vec::with_capacity(256 + 8 * (16 * n + n * n + 4 * l));
    let u32_of = |x: usize| u32::try_from(x).expect("sizes fit in u32");
    b.extend_from_slice(SERIAL_MAGIC);
    b.extend_from_slice(&SERIAL_VERSION.to_le_bytes());
    b.extend_from_slice(&u32_of(guid.len()).to_le_bytes());
    b.extend_from_slice(guid.as_bytes());
    b.push(d.data_phase_u8());
    let f = |b: &mut Vec<u8>, xs: &[f64]| {
        for x in xs {
            b.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    };
    f(&mut b, &[d.time]);
    b.push(u8::from(d.stop_time.is_some()));
    f(&mut b, &[d.stop_time.unwrap_or(0.0)]);
    b.extend_from_slice(&u32_of(n).to_le_bytes());
    b.extend_from_slice(&u32_of(l).to_le_bytes());
    let u = &d.inputs;
    for xs in [&u.load_y, &u.load_i, &u.load_p, &u.w_v, &u.w_c, &u.w_line] {
        f(&mut b, xs);
    }
    let ly = u.layers;
    b.push(
        u8::from(ly.steady_state)
            | u8::from(ly.local) << 1
            | u8::from(ly.distributed) << 2
            | u8::from(ly.secondary) << 3,
    );
    let p = &d.params;
    f(&mut b, &p.v_ref);
    f(&mut b, &p.kp);
    f(&mut b, &p.ki);
    for i in 0..n {
        for j in 0..n {
            f(&mut b, &[p.k[(i, j)]]);
        }
    }
    f(&mut b, &[p.i_s]);
    b.push(mode_value(p.mode) as u8);
    f(&mut b, &[p.cpl_v_th]);
    f(&mut b, &d.init.v0);
    f(&mut b, &d.init.it0);
    f(&mut b, &d.init.i0);
    let x = d.state.to_vec();
    b.extend_from_slice(&u32_of(x.len()).to_le_bytes());
    f(&mut b, &x);
    let sum = fnv1a_64(&b);
    b.extend_from_slice(&sum.to_le_bytes());
    b
}

impl Data {
    fn data_phase_u8(&self) -> u8 {
        Phase::ALL
            .iter()
            .position(|p| *p == self.phase)
            .expect("every phase is listed") as u8
    }
}

/// A bounds-checked reader over a serialized state.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let end = self
            .at
            .checked_add(n)
            .filter(|e| *e <= self.bytes.len())
            .ok_or_else(|| format!("truncated buffer (while reading {what})"))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u8(&mut self, what: &str) -> Result<u8, String> {
        Ok(self.take(1, what)?[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        let s = self.take(4, what)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn f64(&mut self, what: &str) -> Result<f64, String> {
        let s = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(f64::from_bits(u64::from_le_bytes(a)))
    }
    fn finite(&mut self, what: &str) -> Result<f64, String> {
        let x = self.f64(what)?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(format!("{what} is not finite ({x})"))
        }
    }
    fn vec(&mut self, n: usize, what: &str) -> Result<Vec<f64>, String> {
        (0..n).map(|_| self.finite(what)).collect()
    }
}

fn decode(bytes: &[u8], guid: &str, design: &Design) -> Result<Data, String> {
    if bytes.len() < SERIAL_MAGIC.len() + 4 + 8 {
        return Err(format!("buffer of {} bytes is too short", bytes.len()));
    }
    if &bytes[..SERIAL_MAGIC.len()] != SERIAL_MAGIC {
        return Err("not a dcmg FMU state (bad magic bytes)".to_string());
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != SERIAL_VERSION {
        return Err(format!(
            "format version {version}, this binary reads version {SERIAL_VERSION}"
        ));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    let mut sum = [0u8; 8];
    sum.copy_from_slice(tail);
    let stored = u64::from_le_bytes(sum);
    let computed = fnv1a_64(body);
    if stored != computed {
        return Err(format!(
            "checksum mismatch (stored {stored:016x}, computed {computed:016x}): corrupted or truncated"
        ));
    }
    let mut r = Reader {
        bytes: body,
        at: SERIAL_MAGIC.len() + 4,
    };
    let glen = r.u32("GUID length")? as usize;
    let g = r.take(glen, "GUID")?;
    if g != guid.as_bytes() {
        return Err(format!(
            "state of another FMU (GUID {}), this one is {guid}",
            String::from_utf8_lossy(g)
        ));
    }
    let phase_byte = r.u8("phase")?;
    let phase = Phase::from_u8(phase_byte).ok_or_else(|| format!("bad phase {phase_byte}"))?;
    let time = r.finite("time")?;
    let stop_defined = r.u8("stop flag")?;
    let stop = r.f64("stop time")?;
    let stop_time = match stop_defined {
        0 => None,
        1 if !stop.is_nan() => Some(stop),
        _ => return Err("bad stop time".to_string()),
    };
    let n = r.u32("number of DGs")? as usize;
    let l = r.u32("number of lines")? as usize;
    let m = &design.microgrid;
    if n != m.n_dgs() || l != m.n_lines() {
        return Err(format!(
            "{n} DGs and {l} lines, this FMU has {} and {}",
            m.n_dgs(),
            m.n_lines()
        ));
    }
    let load_y = r.vec(n, "load.Y")?;
    let load_i = r.vec(n, "load.I")?;
    let load_p = r.vec(n, "load.P")?;
    let w_v = r.vec(n, "w_v")?;
    let w_c = r.vec(n, "w_c")?;
    let w_line = r.vec(l, "line w")?;
    let bits = r.u8("layers")?;
    if bits > 0xf {
        return Err(format!("bad layer bits {bits:#x}"));
    }
    let layers = Layers {
        steady_state: bits & 1 != 0,
        local: bits & 2 != 0,
        distributed: bits & 4 != 0,
        secondary: bits & 8 != 0,
    };
    if load_y
        .iter()
        .chain(&load_i)
        .chain(&load_p)
        .any(|x| *x < 0.0)
    {
        return Err("negative load".to_string());
    }
    let mut params = Parameters::from_design(design);
    params.v_ref = r.vec(n, "V_ref")?;
    params.kp = r.vec(n, "kP")?;
    params.ki = r.vec(n, "kI")?;
    for i in 0..n {
        for j in 0..n {
            params.k[(i, j)] = r.finite("k")?;
        }
    }
    params.i_s = r.finite("I_s")?;
    let mode = i32::from(r.u8("control.mode")?);
    if !CONTROL_MODE_ITEMS.iter().any(|it| it.1 == mode) {
        return Err(format!("bad control.mode {mode}"));
    }
    params.mode = mode_from_value(mode);
    params.cpl_v_th = r.finite("cpl.V_th")?;
    let init = InitialValues {
        v0: r.vec(n, "V0")?,
        it0: r.vec(n, "I_t0")?,
        i0: r.vec(l, "I0")?,
    };
    let len = r.u32("state length")? as usize;
    let x = r.vec(len, "state")?;
    let state = State::from_slice(n, l, &x).map_err(|e| e.to_string())?;
    if r.at != body.len() {
        return Err(format!("{} unexpected trailing bytes", body.len() - r.at));
    }
    Ok(Data {
        phase,
        time,
        stop_time,
        inputs: Inputs {
            load_y,
            load_i,
            load_p,
            w_v,
            w_c,
            w_line,
            layers,
        },
        params,
        init,
        state,
    })
}
