//! What a call reports: the FMI status, the log categories and records, and why a call was
//! refused ([`FmiError`], whose message names the function, variable or value).
//!
//! May use: [`super::phase`], `crate::variables` (its error type).

use super::phase::Phase;
use crate::variables::VariablesError;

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
    /// Values the FMU corrected, with fmi2Warning (a negative load conductance; always
    /// sent, once per event).
    Warning,
    /// The load inputs leaving or re-entering the design's certified envelope (status OK;
    /// always sent, once per crossing).
    Envelope,
    /// Every call with its arguments (debug logging).
    Calls,
    /// Integrator statistics of each communication step (debug logging).
    Step,
}

impl LogCategory {
    pub const ALL: [LogCategory; 7] = [
        LogCategory::Error,
        LogCategory::Discard,
        LogCategory::Fatal,
        LogCategory::Warning,
        LogCategory::Envelope,
        LogCategory::Calls,
        LogCategory::Step,
    ];

    pub fn name(self) -> &'static str {
        match self {
            LogCategory::Error => "logStatusError",
            LogCategory::Discard => "logStatusDiscard",
            LogCategory::Fatal => "logStatusFatal",
            LogCategory::Warning => "logStatusWarning",
            LogCategory::Envelope => "logEnvelope",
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
            LogCategory::Warning => {
                "values corrected with fmi2Warning, once each time it happens (always logged)"
            }
            LogCategory::Envelope => {
                "the load inputs leaving or re-entering the design's certified load envelope, once per crossing (always logged)"
            }
            LogCategory::Calls => {
                "every FMI call with its arguments (only when named in fmi2SetDebugLogging)"
            }
            LogCategory::Step => {
                "integrator statistics of every communication step (only when named in fmi2SetDebugLogging)"
            }
        }
    }

    /// Categories sent whether or not debug logging is on: the status categories, whose
    /// lines are one per event, never one per step.
    pub(crate) fn always(self) -> bool {
        matches!(
            self,
            LogCategory::Error
                | LogCategory::Discard
                | LogCategory::Fatal
                | LogCategory::Warning
                | LogCategory::Envelope
        )
    }

    pub(crate) fn index(self) -> usize {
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
    #[error("{name} must be > 0, got {value}")]
    NotPositive { name: String, value: f64 },
    #[error("{name} must be one of {allowed}, got {value}")]
    BadChoice {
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
