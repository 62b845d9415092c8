//! Time and stepping (see the parent's "Time and stepping"): `fmi2DoStep` through the
//! sharing layer's exchange with the inputs held over the step, its checks of `t` and
//! `h`, fmi2Discard on a diverged step, the continuous state the outputs see, and the
//! step statuses.
//!
//! May use: the parent's [`Instance`], [`super::error`], [`super::phase`], `crate::model`
//! (exchange stepping, simulator, state).

use super::error::{FmiError, LogCategory, Status};
use super::phase::{Function, Phase};
use super::{model_error, Instance};
use crate::model::exchange::Stepping;
use crate::model::{ModelError, State};

impl Instance {
    /// The continuous state as the outputs see it now: before `exitInitializationMode` it is
    /// the one it would start in (the initial values where no steady state exists yet: the
    /// refusal comes with `fmi2ExitInitializationMode`).
    pub(super) fn current_state(&self) -> State {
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
}
