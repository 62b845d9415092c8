//! FMI 2.0 section 2.1.7: getting and setting variable values (`fmi2Get*`/`fmi2Set*` for
//! Real, Integer, Boolean and String), one generic path for all eight.
//!
//! Uses: [`crate::guard`] (the panic guard), [`crate::pointers`] (the C arrays),
//! `dcmg_fmu::instance` (`Kind`, the typed getters and setters).

use crate::guard::with_instance;
use crate::pointers::{slice, slice_mut};
use crate::types::*;
use dcmg_fmu::instance::{Boolean, FmiError, Function, Instance, Integer, Kind, Real};

/// One FMI variable type as the shell transfers it: its C value and the safe method.
trait Transfer {
    type C: Copy;
    const GET: Function;
    const SET: Function;
    fn get(inst: &mut Instance, vrs: &[u32], values: &mut [Self::C]) -> Result<(), FmiError>;
    fn set(inst: &mut Instance, vrs: &[u32], values: &[Self::C]) -> Result<(), FmiError>;
}

macro_rules! numeric_transfer {
    ($($kind:ident),*) => {$(
        impl Transfer for $kind {
            type C = <$kind as Kind>::Value;
            const GET: Function = <$kind as Kind>::GET;
            const SET: Function = <$kind as Kind>::SET;
            fn get(inst: &mut Instance, vrs: &[u32], values: &mut [Self::C]) -> Result<(), FmiError> {
                inst.get::<$kind>(vrs, values)
            }
            fn set(inst: &mut Instance, vrs: &[u32], values: &[Self::C]) -> Result<(), FmiError> {
                inst.log_call(|| format!("{}({vrs:?}, {values:?})", <Self as Transfer>::SET.name()));
                inst.set::<$kind>(vrs, values)
            }
        }
    )*};
}

numeric_transfer!(Real, Integer, Boolean);

/// `fmi2String` values: the FMU has no String variables, so only empty calls succeed.
enum Str {}

impl Transfer for Str {
    type C = fmi2String;
    const GET: Function = Function::GetString;
    const SET: Function = Function::SetString;
    fn get(inst: &mut Instance, vrs: &[u32], _: &mut [fmi2String]) -> Result<(), FmiError> {
        inst.get_string(vrs).map(|_| ())
    }
    fn set(inst: &mut Instance, vrs: &[u32], _: &[fmi2String]) -> Result<(), FmiError> {
        inst.set_string(vrs)
    }
}

/// The value array of a get (written) or a set (read).
enum Values<C> {
    Out(*mut C),
    In(*const C),
}

/// `fmi2Get<T>` and `fmi2Set<T>`: the C arrays as slices, then the safe getter or setter.
///
/// # Safety
/// `vr` and the value array must be NULL (with `nvr = 0`) or point to `nvr` elements (the
/// values writable for a get).
unsafe fn transfer<T: Transfer>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    values: Values<T::C>,
) -> fmi2Status {
    with_instance(c, |inst| {
        let function = match values {
            Values::Out(_) => T::GET,
            Values::In(_) => T::SET,
        };
        // SAFETY: by the caller's contract.
        let vrs = unsafe { slice(function, "vr", vr, nvr)? };
        match values {
            Values::Out(p) => {
                // SAFETY: by the caller's contract, writable.
                let out = unsafe { slice_mut(function, "value", p, nvr)? };
                T::get(inst, vrs, out)
            }
            Values::In(p) => {
                // SAFETY: by the caller's contract.
                let given = unsafe { slice(function, "value", p, nvr)? };
                T::set(inst, vrs, given)
            }
        }
    })
}

/// The eight `fmi2Get*`/`fmi2Set*` exports, each with its C name and `# Safety` section.
macro_rules! transfer_exports {
    ($($get:ident, $set:ident: $kind:ident, $c:ty, $what:literal;)*) => {$(
        #[doc = concat!("`", stringify!($get), "`", $what, ".")]
        ///
        /// # Safety
        /// `vr` and `value` must be NULL (with `nvr = 0`) or point to `nvr` elements.
        #[no_mangle]
        pub unsafe extern "C" fn $get(
            c: fmi2Component,
            vr: *const fmi2ValueReference,
            nvr: usize,
            value: *mut $c,
        ) -> fmi2Status {
            // SAFETY: the caller's contract is the one `transfer` needs.
            unsafe { transfer::<$kind>(c, vr, nvr, Values::Out(value)) }
        }

        #[doc = concat!("`", stringify!($set), "`", $what, "; all values are checked before any is stored.")]
        ///
        /// # Safety
        /// `vr` and `value` must be NULL (with `nvr = 0`) or point to `nvr` elements.
        #[no_mangle]
        pub unsafe extern "C" fn $set(
            c: fmi2Component,
            vr: *const fmi2ValueReference,
            nvr: usize,
            value: *const $c,
        ) -> fmi2Status {
            // SAFETY: the caller's contract is the one `transfer` needs.
            unsafe { transfer::<$kind>(c, vr, nvr, Values::In(value)) }
        }
    )*};
}

transfer_exports! {
    fmi2GetReal, fmi2SetReal: Real, fmi2Real, "";
    fmi2GetInteger, fmi2SetInteger: Integer, fmi2Integer, " (`control.mode`)";
    fmi2GetBoolean, fmi2SetBoolean: Boolean, fmi2Boolean, " (the layer switches)";
    fmi2GetString, fmi2SetString: Str, fmi2String, " (no String variables: only `nvr = 0` succeeds)";
}
