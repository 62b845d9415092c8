//! The FMI 2.0 co-simulation state machine (FMI 2.0.4 §4.2.4), apart from any model.
//!
//! ```text
//!  instantiate → Instantiated ─enterInitializationMode→ InitializationMode
//!     ─exitInitializationMode→ StepComplete ─doStep ok→ StepComplete
//!                                           ─doStep discard→ StepFailed
//!     StepComplete | StepFailed ─terminate→ Terminated
//!     any fmi2Error → Error, a panic → Fatal;   reset → Instantiated
//! ```
//!
//! Each [`Function`] has a mask of the phases it may be called in ([`Function::allowed`],
//! the Reference FMUs' masks restricted to co-simulation). `stepInProgress` is not a phase:
//! `fmi2DoStep` is synchronous and never enters it.
//!
//! May use: std only.

use std::fmt;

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

    /// The phase's bit in the masks of [`Function::allowed`].
    pub fn bit(self) -> u16 {
        1 << (self as u16)
    }

    /// The phase of its position in [`Phase::ALL`] (the snapshot encoding).
    pub fn from_u8(x: u8) -> Option<Phase> {
        Phase::ALL.get(usize::from(x)).copied()
    }

    /// The position of the phase in [`Phase::ALL`].
    pub fn to_u8(self) -> u8 {
        self as u8
    }

    /// The state's name in the standard.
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

const INSTANTIATED: u16 = 1 << Phase::Instantiated as u16;
const INIT: u16 = 1 << Phase::InitializationMode as u16;
const STEP_COMPLETE: u16 = 1 << Phase::StepComplete as u16;
const STEP_FAILED: u16 = 1 << Phase::StepFailed as u16;
const STEP_CANCELED: u16 = 1 << Phase::StepCanceled as u16;
const TERMINATED: u16 = 1 << Phase::Terminated as u16;
const ERROR: u16 = 1 << Phase::Error as u16;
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

    /// A model-exchange function (never provided by this co-simulation FMU): the enum lists
    /// them last, from `EnterEventMode` on.
    pub fn is_model_exchange(self) -> bool {
        self as usize >= Function::EnterEventMode as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The table of FMI 2.0.4 §4.2.4 ("State Machine of Calling Sequence from Master to
    /// Slave"), written from the standard: per function, the states in which it may be
    /// called, in the columns
    /// instantiated, initializationMode, stepComplete, stepInProgress, stepFailed,
    /// stepCanceled, terminated, error, fatal.
    const STANDARD: [(&str, &str); 31] = [
        ("fmi2SetDebugLogging", "xxxxxxxx."),
        ("fmi2FreeInstance", "xxx.xxxx."),
        ("fmi2SetupExperiment", "x........"),
        ("fmi2EnterInitializationMode", "x........"),
        ("fmi2ExitInitializationMode", ".x......."),
        ("fmi2Terminate", "..x.x...."),
        ("fmi2Reset", "xxx.xxxx."),
        ("fmi2GetReal", ".xx.xxxx."),
        ("fmi2GetInteger", ".xx.xxxx."),
        ("fmi2GetBoolean", ".xx.xxxx."),
        ("fmi2GetString", ".xx.xxxx."),
        ("fmi2SetReal", "xxx......"),
        ("fmi2SetInteger", "xxx......"),
        ("fmi2SetBoolean", "xxx......"),
        ("fmi2SetString", "xxx......"),
        ("fmi2GetFMUstate", "xxx.xxxx."),
        ("fmi2SetFMUstate", "xxx.xxxx."),
        ("fmi2FreeFMUstate", "xxx.xxxx."),
        ("fmi2SerializedFMUstateSize", "xxx.xxxx."),
        ("fmi2SerializeFMUstate", "xxx.xxxx."),
        ("fmi2DeSerializeFMUstate", "xxx.xxxx."),
        ("fmi2GetDirectionalDerivative", ".xx.xxxx."),
        ("fmi2SetRealInputDerivatives", "xxx......"),
        ("fmi2GetRealOutputDerivatives", "..x.xxxx."),
        ("fmi2DoStep", "..x......"),
        ("fmi2CancelStep", "...x....."),
        ("fmi2GetStatus", "..xxx.x.."),
        ("fmi2GetRealStatus", "..xxx.x.."),
        ("fmi2GetIntegerStatus", "..xxx.x.."),
        ("fmi2GetBooleanStatus", "..xxx.x.."),
        ("fmi2GetStringStatus", "..xxx.x.."),
    ];

    /// The table's column of each phase (`stepInProgress`, column 3, is never entered).
    fn column(phase: Phase) -> usize {
        match phase {
            Phase::Instantiated => 0,
            Phase::InitializationMode => 1,
            Phase::StepComplete => 2,
            Phase::StepFailed => 4,
            Phase::StepCanceled => 5,
            Phase::Terminated => 6,
            Phase::Error => 7,
            Phase::Fatal => 8,
        }
    }

    #[test]
    fn masks_follow_the_standard_table() {
        let mut checked = 0;
        for function in Function::ALL {
            let row = STANDARD.iter().find(|(name, _)| *name == function.name());
            for phase in Phase::ALL {
                let want = match row {
                    Some((_, cells)) => cells.as_bytes()[column(phase)] == b'x',
                    // model exchange: not part of the co-simulation table, never allowed
                    None => false,
                };
                assert_eq!(
                    function.allowed_in(phase),
                    want,
                    "{} in {phase}",
                    function.name()
                );
                checked += 1;
            }
            assert_eq!(
                row.is_none(),
                function.is_model_exchange(),
                "{}",
                function.name()
            );
        }
        assert_eq!(checked, 41 * 8);
        // every row of the table names a function of this FMU
        for (name, _) in STANDARD {
            assert!(Function::ALL.iter().any(|f| f.name() == name), "{name}");
        }
    }

    #[test]
    fn phases_and_their_codes_round_trip() {
        for (i, phase) in Phase::ALL.into_iter().enumerate() {
            assert_eq!(usize::from(phase.to_u8()), i);
            assert_eq!(Phase::from_u8(phase.to_u8()), Some(phase));
            assert_eq!(phase.bit(), 1 << i);
        }
        assert_eq!(Phase::from_u8(8), None);
        assert_eq!(Phase::from_u8(u8::MAX), None);
    }
}
