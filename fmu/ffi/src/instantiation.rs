//! FMI 2.0 sections 2.1.4–2.1.5: the platform and version inquiries, and the creation,
//! destruction and logging of instances (`fmi2Instantiate`, `fmi2FreeInstance`,
//! `fmi2SetDebugLogging`).
//!
//! Uses: [`crate::guard`] (registry, panic guard), [`crate::logger`], [`crate::pointers`],
//! [`crate::resources`] (the design file), `dcmg_fmu::instance`.

use crate::guard::{install_panic_hook, is_component, live, panic_text, with_instance, Component};
use crate::logger::Logger;
use crate::pointers::{slice, text};
use crate::resources::read_design;
use crate::types::*;
use dcmg_fmu::instance::{Function, Instance};
use std::ffi::{c_char, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex, PoisonError};

fn instantiate(
    name: Option<String>,
    fmu_type: fmi2Type,
    guid: Option<String>,
    resource_location: Option<String>,
    logger: Logger,
    logging_on: bool,
) -> fmi2Component {
    let fail = |message: String| -> fmi2Component {
        logger.send(
            fmi2Error,
            "logStatusError",
            &format!("fmi2Instantiate: {message}"),
        );
        std::ptr::null_mut()
    };
    if name.is_none() {
        return fail("instanceName is NULL".into());
    }
    if fmu_type != fmi2CoSimulation {
        return fail(format!(
            "fmuType {fmu_type}: this FMU supports co-simulation (fmi2CoSimulation = 1) only"
        ));
    }
    let Some(guid) = guid else {
        return fail("fmuGUID is NULL".into());
    };
    let (design, file) = match read_design(resource_location.as_deref()) {
        Ok(found) => found,
        Err(message) => return fail(message),
    };
    let mut instance = match Instance::new(name.as_deref().unwrap_or(""), &design, &file, &guid) {
        Ok(instance) => instance,
        Err(e) => {
            logger.send(fmi2Error, "logStatusError", &e.to_string());
            return std::ptr::null_mut();
        }
    };
    instance.set_logging_on(logging_on);
    instance.log_call(|| format!("fmi2Instantiate: design {file}, GUID {guid}"));
    let records = instance.take_log();
    let component = Arc::new(Component {
        instance: Mutex::new(instance),
        logger,
    });
    component.logger.forward(records);
    let key = Arc::as_ptr(&component) as fmi2Component;
    live().push(component);
    key
}

/// `fmi2GetTypesPlatform`: `"default"`.
///
/// # Safety
/// None: takes no arguments; the returned string is static.
#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

/// `fmi2GetVersion`: `"2.0"`.
///
/// # Safety
/// None: takes no arguments; the returned string is static.
#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

/// `fmi2Instantiate`. Returns NULL (after logging why) on any problem.
///
/// # Safety
/// The string arguments must be NULL or NUL-terminated; `functions` must be NULL or point to
/// a valid `fmi2CallbackFunctions` (it is copied, not kept).
#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instanceName: fmi2String,
    fmuType: fmi2Type,
    fmuGUID: fmi2String,
    fmuResourceLocation: fmi2String,
    functions: *const fmi2CallbackFunctions,
    _visible: fmi2Boolean,
    loggingOn: fmi2Boolean,
) -> fmi2Component {
    install_panic_hook();
    // SAFETY: NULL or NUL-terminated strings by the caller's contract.
    let (name, guid, location) =
        unsafe { (text(instanceName), text(fmuGUID), text(fmuResourceLocation)) };
    let (callback, env) = if functions.is_null() {
        (None, std::ptr::null_mut())
    } else {
        // SAFETY: non-NULL and pointing to a valid struct by the caller's contract.
        let f = unsafe { &*functions };
        (f.logger, f.componentEnvironment)
    };
    let logger = Logger {
        callback,
        env,
        name: CString::new(name.as_deref().unwrap_or("dcmg").replace('\0', " "))
            .unwrap_or_default(),
    };
    let spare = logger.clone();
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        instantiate(name, fmuType, guid, location, logger, loggingOn != 0)
    }));
    outcome.unwrap_or_else(|payload| {
        let text = panic_text(payload.as_ref());
        spare.send(
            fmi2Fatal,
            "logStatusFatal",
            &format!("fmi2Instantiate: panic caught at the FMI boundary: {text}"),
        );
        std::ptr::null_mut()
    })
}

/// `fmi2FreeInstance`. NULL and unknown components are ignored.
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are ignored.
#[no_mangle]
pub extern "C" fn fmi2FreeInstance(c: fmi2Component) {
    let _ = catch_unwind(|| {
        let removed = {
            let mut live = live();
            live.iter()
                .position(|a| is_component(a, c))
                .map(|i| live.swap_remove(i))
        };
        if let Some(component) = removed {
            let mut instance = component
                .instance
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            instance.log_call(|| "fmi2FreeInstance".to_string());
            let records = instance.take_log();
            drop(instance);
            component.logger.forward(records);
        }
    });
}

/// `fmi2SetDebugLogging`; `nCategories = 0` selects every category.
///
/// # Safety
/// `categories` must be NULL (with `nCategories = 0`) or point to `nCategories` NULL or
/// NUL-terminated strings.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: fmi2Component,
    loggingOn: fmi2Boolean,
    nCategories: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    with_instance(c, |inst| {
        // SAFETY: by the caller's contract.
        let raw = unsafe {
            slice(
                Function::SetDebugLogging,
                "categories",
                categories,
                nCategories,
            )?
        };
        let names: Vec<String> = raw
            .iter()
            // SAFETY: each entry NULL or NUL-terminated by the caller's contract.
            .map(|p| unsafe { text(*p) }.unwrap_or_default())
            .collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        inst.set_debug_logging(loggingOn != 0, &refs)
    })
}
