//! FMI 2.0 section 2.1.6: initialization, termination and resetting
//! (`fmi2SetupExperiment`, `fmi2EnterInitializationMode`, `fmi2ExitInitializationMode`,
//! `fmi2Terminate`, `fmi2Reset`).
//!
//! Uses: [`crate::guard`] (the panic guard), `dcmg_fmu::instance` through it.

use crate::guard::with_instance;
use crate::types::*;

/// `fmi2SetupExperiment`.
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are refused.
#[no_mangle]
pub extern "C" fn fmi2SetupExperiment(
    c: fmi2Component,
    toleranceDefined: fmi2Boolean,
    tolerance: fmi2Real,
    startTime: fmi2Real,
    stopTimeDefined: fmi2Boolean,
    stopTime: fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.log_call(|| {
            format!("fmi2SetupExperiment(tolerance {toleranceDefined}:{tolerance}, start {startTime}, stop {stopTimeDefined}:{stopTime})")
        });
        inst.setup_experiment(
            (toleranceDefined != 0).then_some(tolerance),
            startTime,
            (stopTimeDefined != 0).then_some(stopTime),
        )
    })
}

/// The exports that take only the component and change its phase: log the call, run the
/// instance's method.
macro_rules! phase_exports {
    ($($name:ident => $method:ident;)*) => {$(
        #[doc = concat!("`", stringify!($name), "`.")]
        ///
        /// # Safety
        /// None: `c` is only a key into the registry of live instances (never dereferenced);
        /// NULL, freed or foreign components are refused.
        #[no_mangle]
        pub extern "C" fn $name(c: fmi2Component) -> fmi2Status {
            with_instance(c, |inst| {
                inst.log_call(|| stringify!($name).into());
                inst.$method()
            })
        }
    )*};
}

phase_exports! {
    fmi2EnterInitializationMode => enter_initialization_mode;
    fmi2ExitInitializationMode => exit_initialization_mode;
    fmi2Terminate => terminate;
    fmi2Reset => reset;
}
