//! The instance's lifecycle through the state machine of [`super::phase`]: the phase
//! guard every method calls first, experiment setup, initialization (the start state:
//! the steady state or the initial values, and the sharing layer's exchange), the
//! certified load envelope's `envelope.inside` and its crossings, terminate, reset, and
//! the functions this FMU does not provide.
//!
//! May use: the parent's [`Instance`] and [`Data`], [`super::error`], [`super::phase`],
//! `crate::model` (exchange, simulator, state).

use super::error::{FmiError, LogCategory, Status};
use super::phase::{Function, Phase};
use super::{model_error, Data, Instance};
use crate::model::{Exchange, ModelError, State};

impl Instance {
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
    ///
    /// [`Simulator::steady_state`]: crate::model::Simulator::steady_state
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
    pub(super) fn check_envelope(&mut self) {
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
    pub(super) fn start_state(&self) -> Result<State, ModelError> {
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
}
