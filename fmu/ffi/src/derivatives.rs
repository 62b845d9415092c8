//! The derivative functions this FMU does not provide (FMI 2.0 section 2.1.9
//! `fmi2GetDirectionalDerivative`; section 4.2.1 `fmi2SetRealInputDerivatives`,
//! `fmi2GetRealOutputDerivatives`): each is refused with fmi2Error and a log line naming the
//! modelDescription.xml attribute that says so.
//!
//! Uses: [`crate::guard`] (the panic guard).

use crate::guard::with_instance;
use crate::types::*;
use dcmg_fmu::instance::Function;

/// `fmi2GetDirectionalDerivative`: not provided (`providesDirectionalDerivative="false"`).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetDirectionalDerivative(
    c: fmi2Component,
    _vUnknown_ref: *const fmi2ValueReference,
    _nUnknown: usize,
    _vKnown_ref: *const fmi2ValueReference,
    _nKnown: usize,
    _dvKnown: *const fmi2Real,
    _dvUnknown: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetDirectionalDerivative,
            "providesDirectionalDerivative is false",
        )
    })
}

/// `fmi2SetRealInputDerivatives`: not provided (`canInterpolateInputs="false"`; inputs are
/// held constant over a step).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2SetRealInputDerivatives(
    c: fmi2Component,
    _vr: *const fmi2ValueReference,
    _nvr: usize,
    _order: *const fmi2Integer,
    _value: *const fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::SetRealInputDerivatives,
            "canInterpolateInputs is false: inputs are held constant over a step",
        )
    })
}

/// `fmi2GetRealOutputDerivatives`: not provided (`maxOutputDerivativeOrder="0"`).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetRealOutputDerivatives(
    c: fmi2Component,
    _vr: *const fmi2ValueReference,
    _nvr: usize,
    _order: *const fmi2Integer,
    _value: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetRealOutputDerivatives,
            "maxOutputDerivativeOrder is 0",
        )
    })
}
