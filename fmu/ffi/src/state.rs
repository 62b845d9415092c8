//! FMI 2.0 section 2.1.8: getting, setting, freeing and (de)serializing the complete FMU
//! state. An `fmi2FMUstate` is a handle the instance issued, never dereferenced.
//!
//! Uses: [`crate::guard`] (the panic guard), [`crate::pointers`] (out-pointers, buffers,
//! handles), `dcmg_fmu::instance`.

use crate::guard::with_instance;
use crate::pointers::{bad_argument, handle_of, put, slice, slice_mut, state_of};
use crate::types::*;
use dcmg_fmu::instance::Function;

/// `fmi2GetFMUstate`: `*FMUstate` NULL allocates a new state, else it is overwritten.
///
/// # Safety
/// `FMUstate` must be NULL (refused) or valid for reading and writing one pointer.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::GetFmuState;
        inst.check_phase(f)?;
        if FMUstate.is_null() {
            return Err(bad_argument(f, "FMUstate is NULL".into()));
        }
        // SAFETY: non-NULL and readable by the caller's contract.
        let existing = unsafe { FMUstate.read() };
        let handle = inst.get_fmu_state((!existing.is_null()).then(|| handle_of(existing)))?;
        // SAFETY: as above, writable.
        unsafe { put(f, "FMUstate", FMUstate, state_of(handle)) }
    })
}

/// `fmi2SetFMUstate`.
///
/// # Safety
/// None: `c` is a registry key and `FMUstate` is only compared with the handles this
/// instance issued; neither is dereferenced.
#[no_mangle]
pub extern "C" fn fmi2SetFMUstate(c: fmi2Component, FMUstate: fmi2FMUstate) -> fmi2Status {
    with_instance(c, |inst| inst.set_fmu_state(handle_of(FMUstate)))
}

/// `fmi2FreeFMUstate`: frees `*FMUstate` and sets it to NULL; NULL is ignored.
///
/// # Safety
/// `FMUstate` must be NULL or valid for reading and writing one pointer.
#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::FreeFmuState;
        inst.check_phase(f)?;
        if FMUstate.is_null() {
            return Ok(());
        }
        // SAFETY: non-NULL and readable by the caller's contract.
        let state = unsafe { FMUstate.read() };
        if state.is_null() {
            return Ok(());
        }
        inst.free_fmu_state(handle_of(state))?;
        // SAFETY: as above, writable.
        unsafe { put(f, "FMUstate", FMUstate, std::ptr::null_mut()) }
    })
}

/// `fmi2SerializedFMUstateSize`.
///
/// # Safety
/// `size` must be NULL (refused) or valid for writing a `size_t`.
#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::SerializedFmuStateSize;
        let bytes = inst.serialize_fmu_state(f, handle_of(FMUstate))?;
        // SAFETY: by the caller's contract.
        unsafe { put(f, "size", size, bytes.len()) }
    })
}

/// `fmi2SerializeFMUstate`: `size` must be at least `fmi2SerializedFMUstateSize`.
///
/// # Safety
/// `serializedState` must be NULL (with `size = 0`) or point to `size` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    serializedState: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::SerializeFmuState;
        let bytes = inst.serialize_fmu_state(f, handle_of(FMUstate))?;
        if size < bytes.len() {
            return Err(bad_argument(
                f,
                format!("buffer of {size} bytes, the state needs {}", bytes.len()),
            ));
        }
        // SAFETY: by the caller's contract; size >= bytes.len() > 0.
        let out = unsafe {
            slice_mut(
                f,
                "serializedState",
                serializedState.cast::<u8>(),
                bytes.len(),
            )?
        };
        out.copy_from_slice(&bytes);
        Ok(())
    })
}

/// `fmi2DeSerializeFMUstate`: a new state in `*FMUstate` (corrupt buffers are refused).
///
/// # Safety
/// `serializedState` must be NULL (with `size = 0`) or point to `size` readable bytes;
/// `FMUstate` must be NULL (refused) or valid for writing one pointer.
#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: fmi2Component,
    serializedState: *const fmi2Byte,
    size: usize,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::DeserializeFmuState;
        inst.check_phase(f)?;
        if FMUstate.is_null() {
            return Err(bad_argument(f, "FMUstate is NULL".into()));
        }
        // SAFETY: by the caller's contract.
        let bytes = unsafe { slice(f, "serializedState", serializedState.cast::<u8>(), size)? };
        let handle = inst.deserialize_fmu_state(bytes)?;
        // SAFETY: non-NULL and writable by the caller's contract.
        unsafe { put(f, "FMUstate", FMUstate, state_of(handle)) }
    })
}
