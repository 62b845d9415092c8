//! What an instance reports: the log records it queues for the importer's logger, the
//! debug categories `fmi2SetDebugLogging` selects, and THE conversion of a call's result
//! into its FMI status ([`Instance::conclude`]), which moves the instance into `error` or
//! `fatal`.
//!
//! May use: the parent's [`Instance`], [`super::error`], [`super::phase`].

use super::error::{FmiError, LogCategory, LogRecord, Status};
use super::phase::{Function, Phase};
use super::Instance;

impl Instance {
    /// Messages for the importer's logger since the last call (the C shell forwards them).
    pub fn take_log(&mut self) -> Vec<LogRecord> {
        std::mem::take(&mut self.log)
    }

    pub(super) fn emit(&mut self, status: Status, category: LogCategory, message: String) {
        let wanted = category.always() || (self.logging_on && self.categories[category.index()]);
        if wanted {
            self.log.push(LogRecord {
                status,
                category,
                message,
            });
        }
    }

    /// Report fmi2Warning for the current call and log `message` (category
    /// `logStatusWarning`, always sent); `log` false: the warning repeats one already logged.
    pub(crate) fn warn(&mut self, log: bool, message: impl FnOnce() -> String) {
        self.warned = true;
        if log {
            let text = message();
            self.emit(Status::Warning, LogCategory::Warning, text);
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

    /// THE conversion of a call's result into its FMI status: success is fmi2OK, or
    /// fmi2Warning when the call corrected a value ([`Instance::warn`]); an error is logged in
    /// its category and moves the instance into `error` (fmi2Error) or `fatal` (fmi2Fatal);
    /// fmi2Discard from `fmi2DoStep` leaves it in `stepFailed` (set by [`Instance::do_step`]).
    pub fn conclude<T>(&mut self, result: Result<T, FmiError>) -> (Status, Option<T>) {
        let warned = std::mem::take(&mut self.warned);
        match result {
            Ok(value) if warned => (Status::Warning, Some(value)),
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

    /// `fmi2SetDebugLogging`. On: the named categories are sent from now on, the others
    /// not; with none named, only the status categories (which are always sent), so that
    /// `logCalls` and `logStep` — one line per call or per step — need to be asked for by
    /// name. Off: the named categories stop; with none named, all debug logging stops.
    pub fn set_debug_logging(&mut self, on: bool, categories: &[&str]) -> Result<(), FmiError> {
        self.check_phase(Function::SetDebugLogging)?;
        let mut selected = [false; LogCategory::ALL.len()];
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
        if on {
            self.logging_on = true;
            self.categories = selected;
        } else if categories.is_empty() {
            self.logging_on = false;
            self.categories = [false; LogCategory::ALL.len()];
        } else {
            for (c, s) in self.categories.iter_mut().zip(selected) {
                *c &= !s;
            }
        }
        Ok(())
    }

    /// Debug logging at instantiation (`loggingOn`): the status categories only, until
    /// `fmi2SetDebugLogging` names others.
    pub fn set_logging_on(&mut self, on: bool) {
        self.logging_on = on;
    }
}
