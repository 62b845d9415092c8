//! The registry of live instances and the panic guard every export runs through
//! ([`with_instance`]): a component pointer is a key into the registry, never dereferenced;
//! a panic becomes fmi2Fatal with a logged message and the instance becomes `fatal`.
//!
//! Uses: [`crate::types`], [`crate::logger`], `dcmg_fmu::instance`. Used by every export
//! module.

use crate::logger::{status_code, Logger};
use crate::types::*;
use dcmg_fmu::instance::{FmiError, Instance, Phase};
use std::cell::RefCell;
use std::ffi::c_void;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex, Once, PoisonError};

/// One live instance.
pub(crate) struct Component {
    pub(crate) instance: Mutex<Instance>,
    pub(crate) logger: Logger,
}

/// The live instances. `fmi2Component` is the address of the `Component` inside its `Arc`.
static LIVE: Mutex<Vec<Arc<Component>>> = Mutex::new(Vec::new());

pub(crate) fn live() -> std::sync::MutexGuard<'static, Vec<Arc<Component>>> {
    LIVE.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Is `c` the key of `a`? (Compares addresses only.)
pub(crate) fn is_component(a: &Arc<Component>, c: fmi2Component) -> bool {
    std::ptr::eq(Arc::as_ptr(a).cast::<c_void>(), c.cast_const())
}

fn find(c: fmi2Component) -> Option<Arc<Component>> {
    if c.is_null() {
        return None;
    }
    live().iter().find(|a| is_component(a, c)).cloned()
}

thread_local! {
    static LAST_PANIC: RefCell<String> = const { RefCell::new(String::new()) };
}

static PANIC_HOOK: Once = Once::new();

/// Replace the default panic hook (which prints to stderr) by one that remembers the
/// location; the message is logged through the importer's logger instead.
pub(crate) fn install_panic_hook() {
    PANIC_HOOK.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            let text = info.to_string();
            LAST_PANIC.with(|p| *p.borrow_mut() = text);
        }));
    });
}

pub(crate) fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    let hooked = LAST_PANIC.with(|p| std::mem::take(&mut *p.borrow_mut()));
    if !hooked.is_empty() {
        return hooked;
    }
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".to_string())
}

/// Run `f` on the instance behind `c`: registry lookup, panic guard, status conversion,
/// log forwarding. An unknown component has no logger, so it only gets fmi2Error.
pub(crate) fn with_instance(
    c: fmi2Component,
    f: impl FnOnce(&mut Instance) -> Result<(), FmiError>,
) -> fmi2Status {
    let Some(component) = find(c) else {
        return fmi2Error;
    };
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        let mut instance = component
            .instance
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        let result = f(&mut instance);
        let (status, _) = instance.conclude(result);
        (status, instance.take_log())
    }));
    match outcome {
        Ok((status, records)) => {
            component.logger.forward(records);
            status_code(status)
        }
        Err(payload) => {
            let text = panic_text(payload.as_ref());
            let records = {
                let mut instance = component
                    .instance
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                instance.set_fatal(format!("panic caught at the FMI boundary: {text}"));
                instance.take_log()
            };
            component.logger.forward(records);
            fmi2Fatal
        }
    }
}

/// The phase of a live instance (for tests of the shell that link the rlib).
pub fn phase_of(c: fmi2Component) -> Option<Phase> {
    let component = find(c)?;
    let instance = component
        .instance
        .lock()
        .unwrap_or_else(PoisonError::into_inner);
    Some(instance.phase())
}
