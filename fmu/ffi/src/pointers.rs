//! The checks between C pointers and Rust values: slices from C arrays (NULL with count 0
//! is empty, NULL with a count > 0 and implausible counts are refused), C strings,
//! out-pointers, FMU-state handles.
//!
//! Uses: [`crate::types`], `dcmg_fmu::instance` (`Function`, `FmiError`). Used by the
//! export modules.

use crate::types::*;
use dcmg_fmu::instance::{FmiError, Function};
use std::ffi::{c_char, CStr};

/// Largest array count accepted (far beyond any real call; refuses garbage counts early).
const MAX_COUNT: usize = 1 << 24;

pub(crate) fn bad_argument(function: Function, message: String) -> FmiError {
    FmiError::BadArgument {
        function: function.name(),
        message,
    }
}

/// May a C array of `n` elements be formed: `Ok(false)` when it is empty (n = 0, whatever
/// the pointer), `Ok(true)` when the pointer is not NULL and the count plausible; else the
/// refusal naming `what`.
fn array_needed(function: Function, what: &str, is_null: bool, n: usize) -> Result<bool, FmiError> {
    if n == 0 {
        Ok(false)
    } else if is_null {
        Err(bad_argument(
            function,
            format!("{what} is NULL but its count is {n}"),
        ))
    } else if n > MAX_COUNT {
        Err(bad_argument(
            function,
            format!("count {n} of {what} is implausible"),
        ))
    } else {
        Ok(true)
    }
}

/// A slice from a C array, refusing NULL with a non-zero count and implausible counts.
///
/// # Safety
/// If `ptr` is not NULL it must point to `n` initialised values valid for `'a`.
pub(crate) unsafe fn slice<'a, T>(
    function: Function,
    what: &str,
    ptr: *const T,
    n: usize,
) -> Result<&'a [T], FmiError> {
    if !array_needed(function, what, ptr.is_null(), n)? {
        return Ok(&[]);
    }
    // SAFETY: non-NULL and, by the caller's contract, valid for n elements.
    Ok(unsafe { std::slice::from_raw_parts(ptr, n) })
}

/// A mutable slice from a C array (same rules as [`slice`]).
///
/// # Safety
/// If `ptr` is not NULL it must point to `n` writable values valid for `'a`, not aliased.
pub(crate) unsafe fn slice_mut<'a, T>(
    function: Function,
    what: &str,
    ptr: *mut T,
    n: usize,
) -> Result<&'a mut [T], FmiError> {
    if !array_needed(function, what, ptr.is_null(), n)? {
        return Ok(&mut []);
    }
    // SAFETY: non-NULL and, by the caller's contract, valid and unaliased for n elements.
    Ok(unsafe { std::slice::from_raw_parts_mut(ptr, n) })
}

/// A C string as Rust text (lossy), `None` for NULL.
///
/// # Safety
/// If `p` is not NULL it must point to a NUL-terminated string.
pub(crate) unsafe fn text(p: *const c_char) -> Option<String> {
    if p.is_null() {
        None
    } else {
        // SAFETY: non-NULL and NUL-terminated by the caller's contract.
        Some(unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
    }
}

/// Write one value through an out-pointer, refusing NULL.
///
/// # Safety
/// If `p` is not NULL it must be valid for a write of `T`.
pub(crate) unsafe fn put<T>(
    function: Function,
    what: &str,
    p: *mut T,
    value: T,
) -> Result<(), FmiError> {
    if p.is_null() {
        return Err(bad_argument(function, format!("{what} is NULL")));
    }
    // SAFETY: non-NULL and writable by the caller's contract.
    unsafe { p.write(value) };
    Ok(())
}

pub(crate) fn handle_of(state: fmi2FMUstate) -> u64 {
    state as usize as u64
}

pub(crate) fn state_of(handle: u64) -> fmi2FMUstate {
    handle as usize as fmi2FMUstate
}
