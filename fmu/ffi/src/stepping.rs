//! FMI 2.0 sections 4.2.2–4.2.3: co-simulation computation (`fmi2DoStep`,
//! `fmi2CancelStep`) and the status inquiries (`fmi2Get*Status`).
//!
//! Uses: [`crate::guard`] (the panic guard), [`crate::pointers`] (out-pointers),
//! `dcmg_fmu::instance`.

use crate::guard::with_instance;
use crate::pointers::put;
use crate::types::*;
use dcmg_fmu::instance::Function;

/// `fmi2DoStep` (synchronous: never returns fmi2Pending).
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are refused.
#[no_mangle]
pub extern "C" fn fmi2DoStep(
    c: fmi2Component,
    currentCommunicationPoint: fmi2Real,
    communicationStepSize: fmi2Real,
    _noSetFMUStatePriorToCurrentPoint: fmi2Boolean,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.log_call(|| {
            format!("fmi2DoStep({currentCommunicationPoint}, {communicationStepSize})")
        });
        // Benchmark baseline only (`--features trivial`, never in the shipped binary): the
        // same shell path (lookup, lock, catch_unwind, conclude, log forwarding) without the
        // model, so bench/fmu_stepping.sh can isolate the model's cost per step.
        if cfg!(feature = "trivial") {
            return Ok(());
        }
        inst.do_step(currentCommunicationPoint, communicationStepSize)
    })
}

/// `fmi2CancelStep`: never legal (no step is ever pending).
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are refused.
#[no_mangle]
pub extern "C" fn fmi2CancelStep(c: fmi2Component) -> fmi2Status {
    with_instance(c, |inst| inst.cancel_step())
}

/// `fmi2GetStatus`: not provided (`fmi2DoStep` never returns fmi2Pending).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetStatus(
    c: fmi2Component,
    _s: fmi2StatusKind,
    _value: *mut fmi2Status,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetStatus,
            "fmi2DoStep is synchronous and never returns fmi2Pending",
        )
    })
}

/// `fmi2GetRealStatus`: `fmi2LastSuccessfulTime` only.
///
/// # Safety
/// `value` must be NULL (refused) or valid for writing an `fmi2Real`.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::GetRealStatus;
        if s != fmi2LastSuccessfulTime {
            return inst.unsupported(f, "only fmi2LastSuccessfulTime is a Real status");
        }
        let t = inst.last_successful_time()?;
        // SAFETY: by the caller's contract.
        unsafe { put(f, "value", value, t) }
    })
}

/// `fmi2GetIntegerStatus`: no Integer status kind exists in FMI 2.0.
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetIntegerStatus(
    c: fmi2Component,
    _s: fmi2StatusKind,
    _value: *mut fmi2Integer,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetIntegerStatus,
            "FMI 2.0 defines no Integer status",
        )
    })
}

/// `fmi2GetBooleanStatus`: `fmi2Terminated` only (always false).
///
/// # Safety
/// `value` must be NULL (refused) or valid for writing an `fmi2Boolean`.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::GetBooleanStatus;
        if s != fmi2Terminated {
            return inst.unsupported(f, "only fmi2Terminated is a Boolean status");
        }
        let terminated = inst.terminated_status()?;
        // SAFETY: by the caller's contract.
        unsafe { put(f, "value", value, fmi2Boolean::from(terminated)) }
    })
}

/// `fmi2GetStringStatus`: not provided (`fmi2PendingStatus` needs an asynchronous step).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetStringStatus(
    c: fmi2Component,
    _s: fmi2StatusKind,
    _value: *mut fmi2String,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetStringStatus,
            "fmi2PendingStatus needs an asynchronous fmi2DoStep",
        )
    })
}
