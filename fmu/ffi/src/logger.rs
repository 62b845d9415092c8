//! The importer's logger callback (FMI 2.0 `fmi2CallbackLogger`), copied at
//! instantiation, and the conversion of the instance's statuses and log records to it.
//!
//! Uses: [`crate::types`], `dcmg_fmu::instance` (`Status`, `LogRecord`). Used by
//! [`crate::guard`] (log forwarding after every call) and [`crate::instantiation`].

use crate::types::*;
use dcmg_fmu::instance::{LogRecord, Status};
use std::ffi::CString;

/// The importer's logger, copied at instantiation.
#[derive(Clone)]
pub(crate) struct Logger {
    pub(crate) callback: fmi2CallbackLogger,
    pub(crate) env: fmi2ComponentEnvironment,
    pub(crate) name: CString,
}

// SAFETY: the logger callback and its environment pointer belong to the importer, which
// FMI 2.0 makes responsible for calling an instance from one thread at a time; we only pass
// the environment back to the importer's own callback and never dereference it.
unsafe impl Send for Logger {}
// SAFETY: as above; shared references only read the copied pointers.
unsafe impl Sync for Logger {}

pub(crate) fn status_code(status: Status) -> fmi2Status {
    match status {
        Status::Ok => fmi2OK,
        Status::Warning => fmi2Warning,
        Status::Discard => fmi2Discard,
        Status::Error => fmi2Error,
        Status::Fatal => fmi2Fatal,
    }
}

/// A message as a C string for a printf-like logger: `%` doubled, NUL bytes replaced.
fn c_message(text: &str) -> CString {
    let escaped = text.replace('%', "%%").replace('\0', " ");
    CString::new(escaped).unwrap_or_default()
}

impl Logger {
    pub(crate) fn send(&self, status: fmi2Status, category: &str, message: &str) {
        let Some(callback) = self.callback else {
            return;
        };
        let category = c_message(category);
        let message = c_message(message);
        // SAFETY: the importer gave us this callback for exactly this use; all string
        // arguments are valid NUL-terminated C strings that outlive the call, and the
        // message has no unescaped `%`, so a printf-like logger reads no extra arguments.
        unsafe {
            callback(
                self.env,
                self.name.as_ptr(),
                status,
                category.as_ptr(),
                message.as_ptr(),
            )
        };
    }

    pub(crate) fn forward(&self, records: Vec<LogRecord>) {
        for r in records {
            self.send(status_code(r.status), r.category.name(), &r.message);
        }
    }
}
