//! One FMI 2.0 co-simulation instance, in safe Rust and without any `fmi2*` C type.
//!
//! The C shell (`dcmg-fmi`) turns every exported call into one method here and reports the
//! [`Status`] that [`Instance::conclude`] returns — the ONE place where a
//! `Result<_, FmiError>` becomes an FMI status and where an error moves the instance into
//! the `error` (or `fatal`) state. As in the Reference FMUs, the generic FMI logic stands
//! apart from the model's part:
//!
//! * [`phase`] — the state machine: phases, functions and the mask of phases each function
//!   may be called in (any other call is `IllegalCall`, fmi2Error, with a log line naming
//!   function and phase);
//! * [`error`] — statuses, log categories and records, [`FmiError`];
//! * [`access`] — get/set of the model's variables by value reference ([`Kind`]);
//! * [`snapshot`] — the byte encoding of FMU states;
//! * this module — the instance: lifecycle, time and stepping, logging, FMU-state handles.
//!
//! # Time and stepping
//!
//! `doStep(t, h)` requires `h > 0` finite, `t` equal to the instance's time (to
//! 1e-9 relative), and `t + h` not past a declared stop time (1e-12 relative slack). It
//! steps the model's [`Simulator`] with the inputs held over the step (zero-order hold),
//! through the sharing layer's exchange ([`Exchange`], started at
//! `fmi2ExitInitializationMode`: it splits the step at its sample and arrival instants).
//! A model failure restores the state before the step and answers fmi2Discard
//! (`StepFailed`, `fmi2LastSuccessfulTime` = t).
//!
//! # FMU states
//!
//! A snapshot is a copy of every mutable datum (phase, time, inputs, parameters, initial
//! values, continuous state, the exchange's held values, queue and history). Handles are process-wide unique numbers, never pointers:
//! a handle that is unknown, freed or from another instance is refused. Serialization is
//! [`snapshot`]'s pointer-free byte string (magic, format version, the GUID of the design,
//! the data, a checksum).
//!
//! May use: its submodules, `crate::design`, `crate::model`, `crate::variables`.

pub mod access;
pub mod error;
pub mod phase;
pub mod snapshot;

pub use access::{Boolean, CBool, Integer, Kind, Real};
pub use error::{FmiError, LogCategory, LogRecord, Status};
pub use phase::{Function, Phase};
pub use snapshot::{SERIAL_MAGIC, SERIAL_VERSION};

use crate::design::Design;
use crate::envelope::Envelope;
use crate::model::exchange::Stepping;
use crate::model::{Exchange, ExchangeCache, Inputs, ModelError, Parameters, Simulator, State};
use crate::variables::{guid, VariableTable};
use std::collections::HashMap;
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};

/// How the continuous state starts: `init.steady_state`, and the initial values
/// (parameters `V0`, `I_t0`, `I0`) used when it is false.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct InitialValues {
    steady_state: bool,
    v0: Vec<f64>,
    it0: Vec<f64>,
    i0: Vec<f64>,
}

/// Everything an FMU state captures.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Data {
    phase: Phase,
    time: f64,
    stop_time: Option<f64>,
    inputs: Inputs,
    params: Parameters,
    init: InitialValues,
    state: State,
    /// The sharing layer's exchange (`comm.period`, `comm.delay`): held values, queue,
    /// grid history; started at `fmi2ExitInitializationMode`.
    exchange: Exchange,
    /// Per DG: was the last `load.Y` set negative (and stored as 0)? A warning is logged
    /// only when this becomes true.
    negative_y: Vec<bool>,
    /// The `envelope.inside` output: were the load inputs inside the design's certified
    /// envelope at exitInitializationMode / over the last step?
    envelope_inside: bool,
}

/// Handles of FMU states, unique in the process (never 0).
static NEXT_HANDLE: AtomicU64 = AtomicU64::new(1);

/// One co-simulation instance.
pub struct Instance {
    name: String,
    design: Design,
    table: VariableTable,
    guid: String,
    sim: Simulator,
    /// What the exchange derives from its state and the inputs (not part of a snapshot).
    exchange_cache: ExchangeCache,
    /// The design's certified load envelope (`None`: no robust block, always inside).
    envelope: Option<Envelope>,
    data: Data,
    /// True while the parameters and inputs are those of the last successful `fmi2DoStep`
    /// (cleared by every store, `fmi2Reset` and `fmi2SetFMUstate`): the next step may then
    /// reuse that step's validated matrices ([`Simulator::step_again`]).
    held: bool,
    snapshots: HashMap<u64, Data>,
    logging_on: bool,
    /// The debug categories (`logCalls`, `logStep`) named in `fmi2SetDebugLogging`; the
    /// status categories are sent regardless ([`LogCategory::always`]).
    categories: [bool; LogCategory::ALL.len()],
    log: Vec<LogRecord>,
    /// Set when the current call corrected a value: it then reports fmi2Warning.
    warned: bool,
}

impl fmt::Debug for Instance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Instance")
            .field("name", &self.name)
            .field("guid", &self.guid)
            .field("phase", &self.data.phase)
            .field("time", &self.data.time)
            .finish_non_exhaustive()
    }
}

impl Data {
    fn from_design(design: &Design) -> Data {
        let m = &design.microgrid;
        let (n, l) = (m.n_dgs(), m.n_lines());
        Data {
            phase: Phase::Instantiated,
            time: 0.0,
            stop_time: None,
            inputs: Inputs::from_design(design),
            params: Parameters::from_design(design),
            init: InitialValues {
                steady_state: true,
                v0: vec![0.0; n],
                it0: vec![0.0; n],
                i0: vec![0.0; l],
            },
            state: State::zeros(n, l),
            exchange: Exchange::Continuous,
            negative_y: vec![false; n],
            envelope_inside: true,
        }
    }

    /// The state the initial values give: V0, I_t0, I0, integrators and shifts at zero.
    fn initial_state(&self) -> State {
        let mut s = State::zeros(self.init.v0.len(), self.init.i0.len());
        s.v.clone_from(&self.init.v0);
        s.i_t.clone_from(&self.init.it0);
        s.i_line.clone_from(&self.init.i0);
        s
    }
}

impl Instance {
    /// An instance of the FMU built from the design file text `design_json` (`file` names
    /// it in messages). `expected_guid` is the importer's GUID from modelDescription.xml.
    pub fn new(
        name: &str,
        design_json: &str,
        file: &str,
        expected_guid: &str,
    ) -> Result<Instance, FmiError> {
        let design = Design::from_json_str(design_json, file).map_err(|e| FmiError::Design {
            message: e.to_string(),
        })?;
        let table = VariableTable::from_design(&design)?;
        let guid = guid(&table, &design);
        if guid != expected_guid {
            return Err(FmiError::GuidMismatch {
                expected: guid,
                got: expected_guid.to_string(),
            });
        }
        let sim = Simulator::new(&design.microgrid);
        let exchange_cache = ExchangeCache::new(&design.microgrid);
        let data = Data::from_design(&design);
        let envelope = Envelope::from_design(&design);
        Ok(Instance {
            name: name.to_string(),
            design,
            table,
            guid,
            sim,
            exchange_cache,
            envelope,
            data,
            held: false,
            snapshots: HashMap::new(),
            logging_on: false,
            categories: [false; LogCategory::ALL.len()],
            log: Vec::new(),
            warned: false,
        })
    }

    /// The GUID an FMU built from `design_json` carries (what `dcmg package` writes).
    pub fn guid_of(design_json: &str, file: &str) -> Result<String, FmiError> {
        let design = Design::from_json_str(design_json, file).map_err(|e| FmiError::Design {
            message: e.to_string(),
        })?;
        let table = VariableTable::from_design(&design)?;
        Ok(guid(&table, &design))
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn guid(&self) -> &str {
        &self.guid
    }

    pub fn phase(&self) -> Phase {
        self.data.phase
    }

    pub fn time(&self) -> f64 {
        self.data.time
    }

    pub fn table(&self) -> &VariableTable {
        &self.table
    }

    /// Messages for the importer's logger since the last call (the C shell forwards them).
    pub fn take_log(&mut self) -> Vec<LogRecord> {
        std::mem::take(&mut self.log)
    }

    fn emit(&mut self, status: Status, category: LogCategory, message: String) {
        let wanted = category.always() || (self.logging_on && self.categories[category.index()]);
        if wanted {
            self.log.push(LogRecord {
                status,
                category,
                message,
            });
        }
    }

    /// Report fmi2Warning for the current call and log `message` (category
    /// `logStatusWarning`, always sent); `log` false: the warning repeats one already logged.
    pub(crate) fn warn(&mut self, log: bool, message: impl FnOnce() -> String) {
        self.warned = true;
        if log {
            let text = message();
            self.emit(Status::Warning, LogCategory::Warning, text);
        }
    }

    /// Log a call with its arguments (category `logCalls`, debug logging only). The text is
    /// built only when it will be sent.
    pub fn log_call(&mut self, message: impl FnOnce() -> String) {
        if self.logging_on && self.categories[LogCategory::Calls.index()] {
            let text = message();
            self.emit(Status::Ok, LogCategory::Calls, text);
        }
    }

    /// Guard: is `function` allowed now? Call first in every method.
    pub fn check_phase(&self, function: Function) -> Result<(), FmiError> {
        if function.allowed_in(self.data.phase) {
            Ok(())
        } else {
            Err(FmiError::IllegalCall {
                function: function.name(),
                phase: self.data.phase,
            })
        }
    }

    /// THE conversion of a call's result into its FMI status: success is fmi2OK, or
    /// fmi2Warning when the call corrected a value ([`Instance::warn`]); an error is logged in
    /// its category and moves the instance into `error` (fmi2Error) or `fatal` (fmi2Fatal);
    /// fmi2Discard from `fmi2DoStep` leaves it in `stepFailed` (set by [`Instance::do_step`]).
    pub fn conclude<T>(&mut self, result: Result<T, FmiError>) -> (Status, Option<T>) {
        let warned = std::mem::take(&mut self.warned);
        match result {
            Ok(value) if warned => (Status::Warning, Some(value)),
            Ok(value) => (Status::Ok, Some(value)),
            Err(e) => {
                let status = e.status();
                let category = match status {
                    Status::Discard => LogCategory::Discard,
                    Status::Fatal => LogCategory::Fatal,
                    _ => LogCategory::Error,
                };
                match status {
                    // fatal is final: nothing but fmi2FreeInstance may follow it.
                    Status::Error if self.data.phase != Phase::Fatal => {
                        self.data.phase = Phase::Error
                    }
                    Status::Fatal => self.data.phase = Phase::Fatal,
                    _ => {}
                }
                self.emit(status, category, e.to_string());
                (status, None)
            }
        }
    }

    /// Mark the instance as irreparably broken after a caught panic.
    pub fn set_fatal(&mut self, message: String) {
        let _ = self.conclude::<()>(Err(FmiError::Internal {
            function: "FMU",
            message,
        }));
    }

    /// `fmi2SetDebugLogging`. On: the named categories are sent from now on, the others
    /// not; with none named, only the status categories (which are always sent), so that
    /// `logCalls` and `logStep` — one line per call or per step — need to be asked for by
    /// name. Off: the named categories stop; with none named, all debug logging stops.
    pub fn set_debug_logging(&mut self, on: bool, categories: &[&str]) -> Result<(), FmiError> {
        self.check_phase(Function::SetDebugLogging)?;
        let mut selected = [false; LogCategory::ALL.len()];
        for name in categories {
            let category = LogCategory::ALL
                .iter()
                .find(|c| c.name() == *name)
                .ok_or_else(|| FmiError::BadArgument {
                    function: Function::SetDebugLogging.name(),
                    message: format!(
                        "unknown log category {name:?} (declared: {})",
                        LogCategory::ALL.map(LogCategory::name).join(", ")
                    ),
                })?;
            selected[category.index()] = true;
        }
        if on {
            self.logging_on = true;
            self.categories = selected;
        } else if categories.is_empty() {
            self.logging_on = false;
            self.categories = [false; LogCategory::ALL.len()];
        } else {
            for (c, s) in self.categories.iter_mut().zip(selected) {
                *c &= !s;
            }
        }
        Ok(())
    }

    /// Debug logging at instantiation (`loggingOn`): the status categories only, until
    /// `fmi2SetDebugLogging` names others.
    pub fn set_logging_on(&mut self, on: bool) {
        self.logging_on = on;
    }

    /// `fmi2SetupExperiment`.
    pub fn setup_experiment(
        &mut self,
        _tolerance: Option<f64>,
        start_time: f64,
        stop_time: Option<f64>,
    ) -> Result<(), FmiError> {
        let function = Function::SetupExperiment.name();
        self.check_phase(Function::SetupExperiment)?;
        if !start_time.is_finite() {
            return Err(FmiError::BadArgument {
                function,
                message: format!("startTime must be finite, got {start_time}"),
            });
        }
        if let Some(stop) = stop_time {
            if stop.is_nan() || stop < start_time {
                return Err(FmiError::BadArgument {
                    function,
                    message: format!("stopTime {stop} must be >= startTime {start_time}"),
                });
            }
        }
        self.data.time = start_time;
        self.data.stop_time = stop_time;
        Ok(())
    }

    /// `fmi2EnterInitializationMode`.
    pub fn enter_initialization_mode(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::EnterInitializationMode)?;
        self.data.phase = Phase::InitializationMode;
        Ok(())
    }

    /// `fmi2ExitInitializationMode`: the continuous state starts in the steady state of the
    /// inputs and parameters in effect (`init.steady_state`, [`Simulator::steady_state`];
    /// refused with the reason if there is none), or from the initial values.
    pub fn exit_initialization_mode(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::ExitInitializationMode)?;
        let state = self
            .start_state()
            .map_err(|e| model_error(Function::ExitInitializationMode, &e))?;
        let d = &mut self.data;
        d.inputs.y_hat = None;
        d.exchange = Exchange::start(
            d.time,
            &state,
            &self.exchange_cache,
            &self.sim,
            &d.params,
            &d.inputs,
        );
        d.inputs.y_hat = d.exchange.y_hat(d.time, &self.exchange_cache);
        d.state = state;
        self.data.phase = Phase::StepComplete;
        self.data.envelope_inside = true;
        self.check_envelope();
        Ok(())
    }

    /// `envelope.inside` for the inputs held now, without logging (what the output shows
    /// before initialization ends).
    pub(crate) fn envelope_inside_now(&self) -> bool {
        let u = &self.data.inputs;
        self.envelope
            .as_ref()
            .is_none_or(|env| env.all_inside(&u.load_y, &u.load_p))
    }

    /// Evaluate `envelope.inside` for the inputs held now; log a crossing (category
    /// `logEnvelope`, status OK) naming the DGs outside and their values.
    fn check_envelope(&mut self) {
        let Some(env) = &self.envelope else {
            return;
        };
        let u = &self.data.inputs;
        let inside = env.all_inside(&u.load_y, &u.load_p);
        if inside == self.data.envelope_inside {
            return;
        }
        self.data.envelope_inside = inside;
        let t = self.data.time;
        let message = if inside {
            format!("t = {t}: the load inputs are back inside the certified load envelope")
        } else {
            let ids = &self.design.microgrid.dgs;
            let what: Vec<String> = env
                .outside(&u.load_y, &u.load_p)
                .iter()
                .map(|&i| {
                    let (lo, hi) = env.conductance_range(u.load_y[i], u.load_p[i]);
                    format!(
                        "{}.load.Y = {} S, {}.load.P = {} W (g from {lo} to {hi} S, certified [{}, {}] S, P >= 0)",
                        ids[i].id, u.load_y[i], ids[i].id, u.load_p[i], env.g_lo[i], env.g_hi[i]
                    )
                })
                .collect();
            format!(
                "t = {t}: the load inputs left the certified load envelope: {}",
                what.join("; ")
            )
        };
        self.emit(Status::Ok, LogCategory::Envelope, message);
    }

    /// The state the instance starts in (see [`Instance::exit_initialization_mode`]).
    fn start_state(&self) -> Result<State, ModelError> {
        let d = &self.data;
        let initial = d.initial_state();
        self.sim.check(&initial, &d.params, &d.inputs)?;
        if !d.init.steady_state {
            return Ok(initial);
        }
        // Newton's start (constant-power loads): the design's equilibrium, v = 0
        let eq = &self.design.equilibrium;
        let mut guess = initial.clone();
        guess.v.clone_from(&eq.v_ref);
        guess.i_t.clone_from(&eq.i_t);
        guess.i_line.clone_from(&eq.i_line);
        self.sim
            .steady_state(&d.params, &d.inputs, &initial, &guess)
    }

    /// `fmi2Terminate`.
    pub fn terminate(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::Terminate)?;
        self.data.phase = Phase::Terminated;
        Ok(())
    }

    /// `fmi2Reset`: back to `instantiated` with every start value (FMU states the importer
    /// holds stay valid).
    pub fn reset(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::Reset)?;
        self.data = Data::from_design(&self.design);
        self.held = false;
        Ok(())
    }

    /// The continuous state as the outputs see it now: before `exitInitializationMode` it is
    /// the one it would start in (the initial values where no steady state exists yet: the
    /// refusal comes with `fmi2ExitInitializationMode`).
    fn current_state(&self) -> State {
        match self.data.phase {
            Phase::Instantiated | Phase::InitializationMode => self
                .start_state()
                .unwrap_or_else(|_| self.data.initial_state()),
            _ => self.data.state.clone(),
        }
    }

    /// `fmi2DoStep` (synchronous).
    pub fn do_step(&mut self, t: f64, h: f64) -> Result<(), FmiError> {
        self.check_phase(Function::DoStep)?;
        if !(h.is_finite() && h > 0.0) {
            return Err(FmiError::BadStep { h });
        }
        let now = self.data.time;
        if !t.is_finite() || (t - now).abs() > 1e-9 * now.abs().max(1.0) {
            return Err(FmiError::TimeMismatch {
                expected: now,
                got: t,
            });
        }
        if let Some(stop) = self.data.stop_time {
            if t + h > stop + 1e-12 * stop.abs().max(1.0) {
                return Err(FmiError::PastStopTime { t, h, stop });
            }
        }
        if !self.held {
            // held parameters and inputs: the envelope test gives what it gave last step
            self.check_envelope();
        }
        // the state is left alone on error (Exchange::step's contract)
        let d = &mut self.data;
        let mut stepping = Stepping {
            w: &mut self.exchange_cache,
            sim: &mut self.sim,
            state: &mut d.state,
            p: &d.params,
            u: &mut d.inputs,
        };
        let result = d.exchange.step(&mut stepping, t, h, self.held);
        self.held = result.is_ok();
        match result {
            Ok(stats) => {
                self.data.time = t + h;
                if self.logging_on && self.categories[LogCategory::Step.index()] {
                    self.emit(
                        Status::Ok,
                        LogCategory::Step,
                        format!("step {t} -> {}: {stats:?}", t + h),
                    );
                }
                Ok(())
            }
            Err(e @ ModelError::Diverged { .. }) => {
                self.data.phase = Phase::StepFailed;
                Err(FmiError::StepDiscarded {
                    t,
                    h,
                    reason: e.to_string(),
                })
            }
            Err(e) => Err(model_error(Function::DoStep, &e)),
        }
    }

    /// `fmi2CancelStep`: `fmi2DoStep` never returns fmi2Pending, so this is never legal.
    pub fn cancel_step(&mut self) -> Result<(), FmiError> {
        self.check_phase(Function::CancelStep)
    }

    /// `fmi2GetRealStatus(fmi2LastSuccessfulTime)`.
    pub fn last_successful_time(&mut self) -> Result<f64, FmiError> {
        self.check_phase(Function::GetRealStatus)?;
        Ok(self.data.time)
    }

    /// `fmi2GetBooleanStatus(fmi2Terminated)`: the FMU never asks to stop early.
    pub fn terminated_status(&mut self) -> Result<bool, FmiError> {
        self.check_phase(Function::GetBooleanStatus)?;
        Ok(false)
    }

    /// A function (or a status kind) this FMU does not provide: checks the phase first,
    /// then refuses with the reason.
    pub fn unsupported(
        &mut self,
        function: Function,
        reason: &'static str,
    ) -> Result<(), FmiError> {
        if !function.is_model_exchange() {
            self.check_phase(function)?;
        }
        Err(FmiError::Unsupported {
            function: function.name(),
            reason,
        })
    }

    /// `fmi2GetFMUstate`: a new handle, or overwrite `existing`.
    pub fn get_fmu_state(&mut self, existing: Option<u64>) -> Result<u64, FmiError> {
        self.check_phase(Function::GetFmuState)?;
        let handle = match existing {
            Some(h) if self.snapshots.contains_key(&h) => h,
            Some(h) => {
                return Err(FmiError::UnknownFmuState {
                    function: Function::GetFmuState.name(),
                    handle: h,
                })
            }
            None => NEXT_HANDLE.fetch_add(1, Ordering::Relaxed),
        };
        self.snapshots.insert(handle, self.data.clone());
        Ok(handle)
    }

    fn snapshot(&self, function: Function, handle: u64) -> Result<&Data, FmiError> {
        self.snapshots
            .get(&handle)
            .ok_or(FmiError::UnknownFmuState {
                function: function.name(),
                handle,
            })
    }

    /// `fmi2SetFMUstate`.
    pub fn set_fmu_state(&mut self, handle: u64) -> Result<(), FmiError> {
        self.check_phase(Function::SetFmuState)?;
        self.data = self.snapshot(Function::SetFmuState, handle)?.clone();
        self.held = false;
        Ok(())
    }

    /// `fmi2FreeFMUstate`.
    pub fn free_fmu_state(&mut self, handle: u64) -> Result<(), FmiError> {
        self.check_phase(Function::FreeFmuState)?;
        self.snapshots
            .remove(&handle)
            .map(|_| ())
            .ok_or(FmiError::UnknownFmuState {
                function: Function::FreeFmuState.name(),
                handle,
            })
    }

    /// `fmi2SerializeFMUstate` / `fmi2SerializedFMUstateSize`: the bytes of a snapshot.
    pub fn serialize_fmu_state(
        &mut self,
        function: Function,
        handle: u64,
    ) -> Result<Vec<u8>, FmiError> {
        self.check_phase(function)?;
        let data = self.snapshot(function, handle)?;
        Ok(snapshot::encode(&self.guid, data))
    }

    /// `fmi2DeSerializeFMUstate`: a new handle holding the decoded snapshot.
    pub fn deserialize_fmu_state(&mut self, bytes: &[u8]) -> Result<u64, FmiError> {
        self.check_phase(Function::DeserializeFmuState)?;
        let data = snapshot::decode(bytes, &self.guid, &self.design)
            .map_err(|reason| FmiError::CorruptState { reason })?;
        let handle = NEXT_HANDLE.fetch_add(1, Ordering::Relaxed);
        self.snapshots.insert(handle, data);
        Ok(handle)
    }

    /// Number of FMU states this instance holds (for leak tests).
    pub fn n_fmu_states(&self) -> usize {
        self.snapshots.len()
    }
}

fn model_error(function: Function, e: &ModelError) -> FmiError {
    FmiError::Model {
        function: function.name(),
        message: e.to_string(),
    }
}

#[cfg(test)]
mod tests_exchange;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::tests::{design, grid};

    fn instance() -> Instance {
        let text = design(&grid("paper-4dg.json"), 2.0).to_json_pretty();
        let guid = Instance::guid_of(&text, "d.json").unwrap();
        Instance::new("test", &text, "d.json", &guid).unwrap()
    }

    /// Drive a new instance into `phase` through legal calls (None: not reachable).
    fn in_phase(phase: Phase) -> Option<Instance> {
        let mut inst = instance();
        let run = |f: &mut Instance| -> Result<(), FmiError> {
            match phase {
                Phase::Instantiated => Ok(()),
                Phase::InitializationMode => f.enter_initialization_mode(),
                Phase::StepComplete | Phase::StepFailed | Phase::Terminated | Phase::Error => {
                    f.enter_initialization_mode()?;
                    f.exit_initialization_mode()?;
                    match phase {
                        Phase::StepFailed => {
                            // a load the model cannot integrate: the step is discarded
                            let vr = f.table().by_name("DG1.load.P").unwrap().value_reference;
                            f.set::<Real>(&[vr], &[1e300])?;
                            assert!(f.do_step(0.0, 1e-3).is_err());
                            Ok(())
                        }
                        Phase::Terminated => f.terminate(),
                        Phase::Error => {
                            let result = f.do_step(5.0, 1e-3);
                            let (status, _) = f.conclude(result);
                            assert_eq!(status, Status::Error);
                            Ok(())
                        }
                        _ => Ok(()),
                    }
                }
                Phase::StepCanceled | Phase::Fatal => Err(FmiError::BadStep { h: 0.0 }),
            }
        };
        run(&mut inst).ok()?;
        assert_eq!(inst.phase(), phase);
        inst.take_log();
        Some(inst)
    }

    type Call = fn(&mut Instance) -> Result<(), FmiError>;

    /// One call of each guarded method, with arguments that are valid in a phase that
    /// allows it.
    fn calls() -> Vec<(Function, Call)> {
        vec![
            (Function::SetDebugLogging, |i| {
                i.set_debug_logging(true, &[])
            }),
            (Function::SetupExperiment, |i| {
                i.setup_experiment(None, 0.0, None)
            }),
            (Function::EnterInitializationMode, |i| {
                i.enter_initialization_mode()
            }),
            (Function::ExitInitializationMode, |i| {
                i.exit_initialization_mode()
            }),
            (Function::Terminate, |i| i.terminate()),
            (Function::Reset, |i| i.reset()),
            (Function::GetReal, |i| i.get::<Real>(&[0], &mut [0.0])),
            (Function::GetInteger, |i| i.get::<Integer>(&[], &mut [])),
            (Function::GetBoolean, |i| i.get::<Boolean>(&[], &mut [])),
            (Function::GetString, |i| i.get_string(&[]).map(|_| ())),
            (Function::SetReal, |i| i.set::<Real>(&[0], &[1.0])),
            (Function::SetInteger, |i| i.set::<Integer>(&[], &[])),
            (Function::SetBoolean, |i| i.set::<Boolean>(&[], &[])),
            (Function::SetString, |i| i.set_string(&[])),
            (Function::GetFmuState, |i| i.get_fmu_state(None).map(|_| ())),
            (Function::DoStep, |i| {
                let t = i.time();
                i.do_step(t, 1e-4)
            }),
            (Function::CancelStep, |i| i.cancel_step()),
            (Function::GetRealStatus, |i| {
                i.last_successful_time().map(|_| ())
            }),
            (Function::GetBooleanStatus, |i| {
                i.terminated_status().map(|_| ())
            }),
        ]
    }

    /// Every guarded method in every reachable phase, without the C shell: a call the mask
    /// forbids is `IllegalCall` naming function and phase and moves the instance to
    /// `error`; an allowed one succeeds.
    #[test]
    fn every_method_obeys_its_mask_in_every_phase() {
        let mut cells = 0;
        for phase in Phase::ALL {
            for (function, call) in calls() {
                let Some(mut inst) = in_phase(phase) else {
                    continue;
                };
                let result = call(&mut inst);
                if function.allowed_in(phase) {
                    assert!(result.is_ok(), "{} in {phase}: {result:?}", function.name());
                } else {
                    let e = result.unwrap_err();
                    assert_eq!(
                        e,
                        FmiError::IllegalCall {
                            function: function.name(),
                            phase
                        },
                        "{} in {phase}",
                        function.name()
                    );
                    let (status, _) = inst.conclude::<()>(Err(e));
                    assert_eq!((status, inst.phase()), (Status::Error, Phase::Error));
                    let log = inst.take_log();
                    assert_eq!(log.len(), 1);
                    assert_eq!(
                        log[0].message,
                        format!(
                            "{}: illegal call sequence: not allowed in state {phase}",
                            function.name()
                        )
                    );
                }
                cells += 1;
            }
        }
        assert_eq!(cells, 6 * calls().len());
    }

    #[test]
    fn unsupported_functions_check_the_phase_first() {
        let mut inst = instance();
        let e = inst
            .unsupported(Function::GetStatus, "never pending")
            .unwrap_err();
        assert!(matches!(e, FmiError::IllegalCall { .. }), "{e}");
        let mut inst = in_phase(Phase::StepComplete).unwrap();
        let e = inst
            .unsupported(Function::GetStatus, "never pending")
            .unwrap_err();
        assert_eq!(e.to_string(), "fmi2GetStatus: not supported: never pending");
        let e = inst
            .unsupported(Function::SetTime, "co-simulation only")
            .unwrap_err();
        assert!(matches!(e, FmiError::Unsupported { .. }), "{e}");
    }

    #[test]
    fn a_refused_set_changes_nothing_and_fatal_is_final() {
        let mut inst = in_phase(Phase::StepComplete).unwrap();
        let (y, v_ref) = (
            inst.table().by_name("DG1.load.Y").unwrap().value_reference,
            inst.table().by_name("DG1.V_ref").unwrap().value_reference,
        );
        let mut before = [0.0; 2];
        inst.get::<Real>(&[y, v_ref], &mut before).unwrap();
        let e = inst.set::<Real>(&[y, v_ref], &[0.5, f64::NAN]).unwrap_err();
        assert_eq!(e.to_string(), "DG1.V_ref must be finite, got NaN");
        let mut after = [0.0; 2];
        inst.get::<Real>(&[y, v_ref], &mut after).unwrap();
        assert_eq!(before, after);
        inst.set_fatal("test".into());
        assert_eq!(inst.phase(), Phase::Fatal);
        let result = inst.reset();
        let (status, _) = inst.conclude(result);
        assert_eq!((status, inst.phase()), (Status::Error, Phase::Fatal));
    }

    /// With `loggingOn` only the status categories are sent; `logCalls` and `logStep` only
    /// once named, and they stop when named again with logging off.
    #[test]
    fn debug_categories_are_sent_only_when_named() {
        let mut inst = in_phase(Phase::StepComplete).unwrap();
        inst.set_logging_on(true);
        let mut t = 0.0;
        let mut step = |inst: &mut Instance| {
            inst.log_call(|| "fmi2DoStep".to_string());
            inst.do_step(t, 1e-4).unwrap();
            t += 1e-4;
            inst.take_log()
        };
        for _ in 0..100 {
            assert_eq!(step(&mut inst), vec![]);
        }
        inst.set_debug_logging(true, &[]).unwrap();
        assert_eq!(step(&mut inst), vec![]);
        inst.set_debug_logging(true, &["logStep"]).unwrap();
        let log = step(&mut inst);
        assert_eq!(log.len(), 1);
        assert_eq!(log[0].category, LogCategory::Step);
        inst.set_debug_logging(true, &["logCalls", "logStep"])
            .unwrap();
        let log = step(&mut inst);
        let categories: Vec<_> = log.iter().map(|r| r.category).collect();
        assert_eq!(categories, [LogCategory::Calls, LogCategory::Step]);
        inst.set_debug_logging(false, &["logStep"]).unwrap();
        let categories: Vec<_> = step(&mut inst).iter().map(|r| r.category).collect();
        assert_eq!(categories, [LogCategory::Calls]);
        inst.set_debug_logging(false, &[]).unwrap();
        assert_eq!(step(&mut inst), vec![]);
        // a status category is sent with logging off
        let result = inst.do_step(0.0, -1.0);
        let (status, _) = inst.conclude(result);
        assert_eq!(status, Status::Error);
        assert_eq!(inst.take_log()[0].category, LogCategory::Error);
    }

    /// Setting the values already held keeps the held step (the same bits as not setting
    /// them); a changed value is never missed, even one set to its previous value again.
    #[test]
    fn repeated_sets_of_the_held_values_keep_the_held_step_and_changes_take_effect() {
        let vr = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
        let run = |changes: &[(usize, f64)], every_step: bool| {
            let mut inst = in_phase(Phase::StepComplete).unwrap();
            let (i, v) = (vr(&inst, "DG1.load.I"), vr(&inst, "DG1.V"));
            let mut load = 3.0;
            let mut out = Vec::new();
            for k in 0..40 {
                if let Some(&(_, x)) = changes.iter().find(|c| c.0 == k) {
                    load = x;
                    inst.set::<Real>(&[i], &[x]).unwrap();
                } else if every_step {
                    inst.set::<Real>(&[i], &[load]).unwrap();
                }
                inst.do_step(k as f64 * 1e-3, 1e-3).unwrap();
                let mut x = [0.0];
                inst.get::<Real>(&[v], &mut x).unwrap();
                out.push(x[0].to_bits());
            }
            out
        };
        assert_eq!(run(&[], true), run(&[], false));
        let changed = run(&[(10, 5.0), (20, 3.0)], true);
        assert_eq!(changed, run(&[(10, 5.0), (20, 3.0)], false));
        let quiet = run(&[], false);
        assert_eq!(changed[..10], quiet[..10]);
        assert!(changed[10..].iter().zip(&quiet[10..]).all(|(a, b)| a != b));
    }

    /// The plant data are fixed parameters > 0: refused by name otherwise, settable until
    /// initialization ends, and what the simulation uses.
    #[test]
    fn plant_data_are_fixed_positive_parameters() {
        let mut inst = instance();
        let vr = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
        for (name, value, want) in [
            ("DG1.R_t", 0.0, "DG1.R_t must be > 0, got 0"),
            ("L2.L", -1e-3, "L2.L must be > 0, got -0.001"),
            ("DG3.C_t", f64::NAN, "DG3.C_t must be finite, got NaN"),
            ("L1.R", f64::INFINITY, "L1.R must be finite, got inf"),
        ] {
            let e = inst.set::<Real>(&[vr(&inst, name)], &[value]).unwrap_err();
            assert_eq!(e.to_string(), want);
        }
        let lt = vr(&inst, "DG2.L_t");
        inst.set::<Real>(&[lt], &[0.02]).unwrap();
        inst.enter_initialization_mode().unwrap();
        inst.exit_initialization_mode().unwrap();
        let mut x = [0.0];
        inst.get::<Real>(&[lt], &mut x).unwrap();
        assert_eq!(x, [0.02]);
        assert_eq!(inst.data.params.plant.l_t[1], 0.02);
        let e = inst.set::<Real>(&[lt], &[0.03]).unwrap_err();
        assert!(matches!(e, FmiError::NotSettable { .. }), "{e}");
    }

    /// `init.steady_state`: true (the default) starts in the design's equilibrium — visible
    /// in initialization mode already — false from V0, I_t0, I0; a loop without a steady
    /// state is refused at fmi2ExitInitializationMode with the reason.
    #[test]
    fn the_start_state_follows_init_steady_state() {
        let vr = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
        let read = |inst: &mut Instance, names: &[&str]| {
            let vrs: Vec<u32> = names.iter().map(|n| vr(inst, n)).collect();
            let mut x = vec![0.0; vrs.len()];
            inst.get::<Real>(&vrs, &mut x).unwrap();
            x
        };
        let names = ["DG1.V", "DG4.I_t", "L2.I", "DG3.u"];
        let mut inst = instance();
        let eq = inst.design.equilibrium.clone();
        let want = [eq.v_ref[0], eq.i_t[3], eq.i_line[1], eq.u_s[2]];
        inst.enter_initialization_mode().unwrap();
        let before = read(&mut inst, &names);
        inst.exit_initialization_mode().unwrap();
        let after = read(&mut inst, &names);
        for (k, w) in want.iter().enumerate() {
            assert!(
                (before[k] - w).abs() < 1e-12 * w.abs(),
                "{}: {} vs {w}",
                names[k],
                before[k]
            );
            assert_eq!(after[k], before[k]);
        }
        // false: the initial values (V0 = 0 …, u = u_S + kP (0 − V_r))
        let mut inst = instance();
        let flag = vr(&inst, "init.steady_state");
        inst.set::<Boolean>(&[flag], &[0]).unwrap();
        inst.enter_initialization_mode().unwrap();
        inst.exit_initialization_mode().unwrap();
        assert_eq!(read(&mut inst, &names[..3]), [0.0; 3]);
        let mut b = [1];
        inst.get::<Boolean>(&[flag], &mut b).unwrap();
        assert_eq!(b, [0]);
        // no steady state: refused at the end of initialization, naming why
        let mut inst = instance();
        let ki = vr(&inst, "DG2.kI");
        inst.set::<Real>(&[ki], &[0.0]).unwrap();
        inst.enter_initialization_mode().unwrap();
        let result = inst.exit_initialization_mode();
        let (status, _) = inst.conclude(result);
        assert_eq!((status, inst.phase()), (Status::Error, Phase::Error));
        let log = inst.take_log();
        assert!(log[0].message.starts_with("fmi2ExitInitializationMode: init.steady_state: no DC operating point: the DC equations are singular"), "{log:?}");
        assert!(
            log[0].message.contains("DG2.kI = 0 with layers.local on"),
            "{log:?}"
        );
    }

    #[test]
    fn the_converter_limits_are_parameters_checked_by_name_and_limit_is_an_output() {
        let mut inst = instance();
        let vr = |i: &Instance, name: &str| i.table().by_name(name).unwrap().value_reference;
        let (v_in, i_max, enabled, limit) = (
            vr(&inst, "DG2.v_in"),
            vr(&inst, "DG3.i_max"),
            vr(&inst, "limits.enabled"),
            vr(&inst, "DG1.limit"),
        );
        for (vr, value, want) in [
            (v_in, 0.0, "DG2.v_in (strictly) must be >= 0, got 0"),
            (v_in, f64::NAN, "DG2.v_in must be finite, got NaN"),
            (i_max, -3.0, "DG3.i_max must be >= 0, got -3"),
        ] {
            let e = inst.set::<Real>(&[vr], &[value]).unwrap_err();
            assert_eq!(e.to_string(), want);
        }
        // limits the design's equilibrium cannot live with (its u_S, I_tE)
        let eq = inst.design.equilibrium.clone();
        for (vr, value, want) in [
            (
                v_in,
                eq.u_s[1] - 0.5,
                format!(
                    "DG2.v_in (the design's equilibrium needs u_S = {0}) must be >= {0}",
                    eq.u_s[1]
                ),
            ),
            (
                i_max,
                0.5 * eq.i_t[2],
                format!(
                    "DG3.i_max (the design's equilibrium needs I_t = {0}) must be >= {0}",
                    eq.i_t[2]
                ),
            ),
        ] {
            let e = inst.set::<Real>(&[vr], &[value]).unwrap_err();
            assert!(e.to_string().starts_with(&want), "{e}");
        }
        inst.enter_initialization_mode().unwrap();
        // the microgrid's defaults: 2.5 v_nominal, 1.5 I_rated
        let mut got = [0.0; 2];
        inst.get::<Real>(&[v_in, i_max], &mut got).unwrap();
        assert_eq!(got, [120.0, 1.5 * 700.0 / 48.0]);
        inst.set::<Real>(&[v_in], &[100.0]).unwrap();
        inst.set::<Boolean>(&[enabled], &[0]).unwrap();
        inst.exit_initialization_mode().unwrap();
        // fixed after initialization
        let e = inst.set::<Boolean>(&[enabled], &[1]).unwrap_err();
        assert!(matches!(e, FmiError::NotSettable { .. }), "{e}");
        let mut on = [1];
        inst.get::<Boolean>(&[enabled], &mut on).unwrap();
        assert_eq!(on, [0]);
        // ideal converters are never limited; with the limits and three times the rated
        // load at every DG (0.6 S: 32 A at 48 V against i_max <= 25 A) DG1 is
        // current-limited once the bus has charged (it sags to about 35 V)
        let mut code = [-1];
        inst.do_step(0.0, 5e-3).unwrap();
        inst.get::<Integer>(&[limit], &mut code).unwrap();
        assert_eq!(code, [0]);
        let mut limited = instance();
        let loads: Vec<u32> = (1..=4)
            .map(|i| vr(&limited, &format!("DG{i}.load.Y")))
            .collect();
        limited.enter_initialization_mode().unwrap();
        limited.exit_initialization_mode().unwrap();
        limited.set::<Real>(&loads, &[0.6; 4]).unwrap();
        limited.do_step(0.0, 0.2).unwrap();
        limited.get::<Integer>(&[limit], &mut code).unwrap();
        assert_eq!(code, [2]);
        let (mut current, mut bound) = ([0.0], [0.0]);
        limited
            .get::<Real>(&[vr(&limited, "DG1.I_t")], &mut current)
            .unwrap();
        limited
            .get::<Real>(&[vr(&limited, "DG1.i_max")], &mut bound)
            .unwrap();
        assert!(
            (current[0] - bound[0]).abs() < 1e-6,
            "DG1.I_t = {}",
            current[0]
        );
        let e = limited.set::<Integer>(&[limit], &[0]).unwrap_err();
        assert!(matches!(e, FmiError::NotSettable { .. }), "{e}");
    }

    /// `<DG>.T_aw` (s): start = the design's tracking times (here the rule), refused at 0,
    /// tunable after initialization, and it acts: after a 0.2 s overload that limits DG1,
    /// a slower tracking leaves DG1's integrator elsewhere.
    #[test]
    fn the_anti_windup_tracking_time_is_a_tunable_parameter_that_acts() {
        let vr = |i: &Instance, name: &str| i.table().by_name(name).unwrap().value_reference;
        let run = |t_aw: Option<f64>| {
            let mut inst = instance();
            let t = vr(&inst, "DG1.T_aw");
            let e = inst.set::<Real>(&[t], &[0.0]).unwrap_err();
            assert_eq!(e.to_string(), "DG1.T_aw (strictly) must be >= 0, got 0");
            let loads: Vec<u32> = (1..=4)
                .map(|i| vr(&inst, &format!("DG{i}.load.Y")))
                .collect();
            inst.enter_initialization_mode().unwrap();
            let mut start = [0.0];
            inst.get::<Real>(&[t], &mut start).unwrap();
            assert_eq!(start[0], inst.design.anti_windup_tracking()[0]);
            inst.exit_initialization_mode().unwrap();
            if let Some(x) = t_aw {
                inst.set::<Real>(&[t], &[x]).unwrap();
            }
            inst.set::<Real>(&loads, &[0.6; 4]).unwrap();
            inst.do_step(0.0, 0.2).unwrap();
            let mut v = [0.0];
            inst.get::<Real>(&[vr(&inst, "DG1.v")], &mut v).unwrap();
            v[0]
        };
        let (rule, slow) = (run(None), run(Some(0.5)));
        assert!((rule - slow).abs() > 1e-6, "{rule} vs {slow}");
    }

    #[test]
    fn fmu_states_restore_the_instance_and_foreign_handles_are_refused() {
        let mut inst = in_phase(Phase::StepComplete).unwrap();
        let h = inst.get_fmu_state(None).unwrap();
        let bytes = inst
            .serialize_fmu_state(Function::SerializeFmuState, h)
            .unwrap();
        let outputs = |i: &mut Instance| {
            let mut v = [0.0];
            let vr = i.table().by_name("DG1.V").unwrap().value_reference;
            i.get::<Real>(&[vr], &mut v).unwrap();
            v[0]
        };
        inst.do_step(0.0, 1e-3).unwrap();
        let stepped = outputs(&mut inst);
        inst.set_fmu_state(h).unwrap();
        assert_eq!(inst.time(), 0.0);
        inst.do_step(0.0, 1e-3).unwrap();
        assert_eq!(outputs(&mut inst).to_bits(), stepped.to_bits());
        let restored = inst.deserialize_fmu_state(&bytes).unwrap();
        inst.set_fmu_state(restored).unwrap();
        assert_eq!(inst.time(), 0.0);
        assert_eq!(inst.n_fmu_states(), 2);
        inst.free_fmu_state(h).unwrap();
        let e = inst.set_fmu_state(h).unwrap_err();
        assert!(matches!(e, FmiError::UnknownFmuState { .. }), "{e}");
        let mut other = instance();
        let e = other.set_fmu_state(restored).unwrap_err();
        assert!(matches!(e, FmiError::UnknownFmuState { .. }), "{e}");
    }

    /// `envelope.inside` follows the design's certified box (not the requested envelope
    /// when a smaller one is certified) for the inputs held over each step, and each
    /// crossing is one `logEnvelope` line naming the DG, even with logging off.
    #[test]
    fn envelope_inside_follows_the_certified_box_and_logs_each_crossing() {
        let m = grid("paper-4dg.json");
        let mut doc: serde_json::Value =
            serde_json::from_str(&design(&m, 2.0).to_json_pretty()).unwrap();
        let y: Vec<f64> = m.dgs.iter().map(|d| d.load.conductance()).collect();
        let scaled = |f: f64| y.iter().map(|v| v * f).collect::<Vec<f64>>();
        doc["robust"] = serde_json::json!({
            "holds": true, "fraction": 0.5, "d": [1.0, 1.0, 1.0, 1.0], "gamma": 3.0,
            "lmi_min_eig": 1e-6,
            "envelope": {"g_lo": scaled(0.0), "g_hi": scaled(2.0), "source": "file"},
            "certified_box": {"g_lo": scaled(0.5), "g_hi": scaled(1.5)},
        });
        let text = doc.to_string();
        let guid = Instance::guid_of(&text, "d.json").unwrap();
        let mut inst = Instance::new("test", &text, "d.json", &guid).unwrap();
        let var = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
        let inside = var(&inst, "envelope.inside");
        let (y2, p2) = (var(&inst, "DG2.load.Y"), var(&inst, "DG2.load.P"));
        // before initialization ends the output follows the inputs as they are set
        let read = |inst: &mut Instance| {
            let mut b = [0];
            inst.get::<Boolean>(&[inside], &mut b).unwrap();
            b[0] != 0
        };
        inst.enter_initialization_mode().unwrap();
        inst.set::<Real>(&[p2], &[-1.0]).unwrap();
        assert!(!read(&mut inst));
        inst.set::<Real>(&[p2], &[0.0]).unwrap();
        assert!(read(&mut inst));
        inst.exit_initialization_mode().unwrap();
        assert_eq!(inst.take_log(), vec![]);
        let mut t = 0.0;
        // (DG2's Y, DG2's P, inside?) held over 3 steps each
        let v_min2 = m.v_min * m.v_min;
        let cases = [
            (y[1], 0.0, true),
            (1.7 * y[1], 0.0, false), // inside the requested envelope, not the certified box
            (1.4 * y[1], 0.0, true),
            (y[1], 0.4 * y[1] * v_min2, true),  // g(v_min) = 0.6 Y
            (y[1], 0.6 * y[1] * v_min2, false), // g(v_min) = 0.4 Y < 0.5 Y
            (y[1], -1.0, false),                // an injection: the certificate covers P >= 0 only
            (y[1], 0.0, true),
        ];
        let mut was = true;
        for (yv, pv, want) in cases {
            inst.set::<Real>(&[y2, p2], &[yv, pv]).unwrap();
            for k in 0..3 {
                inst.do_step(t, 1e-3).unwrap();
                t += 1e-3;
                assert_eq!(read(&mut inst), want, "Y = {yv}, P = {pv}");
                let log = inst.take_log();
                if k == 0 && want != was {
                    assert_eq!(log.len(), 1, "{log:?}");
                    assert_eq!(
                        (log[0].status, log[0].category),
                        (Status::Ok, LogCategory::Envelope)
                    );
                    let text = &log[0].message;
                    assert_eq!(text.contains("DG2.load.P"), !want, "{text}");
                } else {
                    assert_eq!(log, vec![], "Y = {yv}, P = {pv}, step {k}");
                }
            }
            was = want;
        }
    }
}
