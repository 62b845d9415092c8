//! FMI 2.0 chapter 3: the model-exchange functions, exported because importers may
//! resolve them, each refused with fmi2Error and a log line (this FMU is co-simulation
//! only).
//!
//! Uses: [`crate::guard`] (the panic guard).

use crate::guard::with_instance;
use crate::types::*;
use dcmg_fmu::instance::Function;

/// Model-exchange functions: this FMU is co-simulation only.
macro_rules! model_exchange_only {
    ($( $name:ident => $function:ident ( $($arg:ident : $ty:ty),* ) ;)*) => {$(
        /// Model exchange only: always fmi2Error with a log line (this FMU is co-simulation only).
        ///
        /// # Safety
        /// None: `c` is a registry key and no other pointer argument is read or written.
        #[no_mangle]
        pub extern "C" fn $name(c: fmi2Component, $($arg: $ty),*) -> fmi2Status {
            $( let _ = $arg; )*
            with_instance(c, |inst| {
                inst.unsupported(Function::$function, "this FMU supports co-simulation only")
            })
        }
    )*};
}

model_exchange_only! {
    fmi2EnterEventMode => EnterEventMode();
    fmi2NewDiscreteStates => NewDiscreteStates(_event_info: *mut fmi2EventInfo);
    fmi2EnterContinuousTimeMode => EnterContinuousTimeMode();
    fmi2CompletedIntegratorStep => CompletedIntegratorStep(_no_set: fmi2Boolean, _enter_event_mode: *mut fmi2Boolean, _terminate: *mut fmi2Boolean);
    fmi2SetTime => SetTime(_time: fmi2Real);
    fmi2SetContinuousStates => SetContinuousStates(_x: *const fmi2Real, _nx: usize);
    fmi2GetDerivatives => GetDerivatives(_derivatives: *mut fmi2Real, _nx: usize);
    fmi2GetEventIndicators => GetEventIndicators(_indicators: *mut fmi2Real, _ni: usize);
    fmi2GetContinuousStates => GetContinuousStates(_x: *mut fmi2Real, _nx: usize);
    fmi2GetNominalsOfContinuousStates => GetNominalsOfContinuousStates(_x_nominal: *mut fmi2Real, _nx: usize);
}
