//! The exact step: [`Simulator::step`] (the ZOH product with a cached step matrix, taken
//! when the loads are linear and, limits on, the no-limit certificate holds; else the
//! adaptive step), [`Simulator::step_again`] (the held step), and the check that a step
//! ends in the physical region.
//!
//! May use: the parent's buffers and caches ([`super::cache`], [`super::kernel`]),
//! [`crate::model::expm`], [`crate::model::limits`], [`crate::model::margin`].

use super::cache::{lookup_at, matrix_key, position, store};
use super::kernel::StepMatrix;
use super::{gather, scatter, FreeState, Prepared, Simulator, StepStats};
use crate::model::equations::it_index;
use crate::model::expm::zoh_step_matrix;
use crate::model::limits::{beyond_current_limit, command_rows, free_offsets, Converters};
use crate::model::margin::FreeBounds;
use crate::model::{ControlMode, Divergence, Inputs, ModelError, Parameters, State, StateScale};
use std::sync::Arc;

impl Simulator {
    /// Advance `state` by `h > 0` with the inputs held. On error the state is unchanged.
    pub fn step(
        &mut self,
        state: &mut State,
        p: &Parameters,
        u: &Inputs,
        h: f64,
    ) -> Result<StepStats, ModelError> {
        // whatever happens below, the held step is no longer the last successful one
        let mut previous = self.prepared.take();
        if !(h.is_finite() && h > 0.0) {
            return Err(ModelError::BadStep { h });
        }
        self.check(state, p, u)?;
        gather(state, &mut self.x0);
        if p.limits.enabled && beyond_current_limit(&p.limits, &self.x0) {
            let conv = Converters::new(&self.plant, p, &u.w_c);
            let commands = self.plant.control(p, u, &self.x0);
            conv.project(&commands, &mut self.x0);
        }
        let c = self.plant.constant(p, u);
        if u.is_linear() {
            let hit = position(&self.steps, Some(h), p, u);
            let m = match hit.and_then(|pos| lookup_at(&mut self.steps, pos)) {
                Some(m) => m,
                None => {
                    let key = matrix_key(Some(h), p, u);
                    let a = self.plant.matrix(p, u);
                    let m = zoh_step_matrix(&a, h).ok_or(ModelError::Diverged {
                        t: 0.0,
                        h,
                        reason: Divergence::MatrixOverflow,
                    })?;
                    let m = Arc::new(StepMatrix::new(&m));
                    store(&mut self.steps, key, m.clone());
                    m
                }
            };
            // the previous step's buffer of the free region's offsets, if any
            let mut offsets = previous
                .as_mut()
                .and_then(|prev| prev.free.as_mut())
                .map(|free| std::mem::take(&mut free.offsets))
                .unwrap_or_default();
            // the forced response Γ c only when the matrix or c changed (held inputs)
            let gc = match previous {
                Some(prev) if Arc::ptr_eq(&prev.m, &m) && prev.c == c => prev.gc,
                _ => {
                    let mut gc: Vec<f64> = (&m.gamma * &c).data.into();
                    gc.resize(m.padded_len(), 0.0);
                    gc
                }
            };
            self.x1.resize(m.padded_len(), 0.0);
            m.apply(&self.x0, &gc, &mut self.x1);
            let free = if p.limits.enabled {
                let bounds = m.free.get_or_init(|| {
                    let a = self.plant.matrix(p, u);
                    let currents = (0..self.plant.n).map(it_index).collect();
                    let rows = command_rows(&self.plant, p, &a);
                    FreeBounds::new(&a, &m.gamma, h, rows, currents, &self.scale)
                });
                let gate = p.mode == ControlMode::Droop && u.layers.distributed;
                free_offsets(&self.plant, p, &u.w_c, &c, gate, &mut offsets);
                let n = self.x0.len();
                let certified = bounds
                    .as_ref()
                    .and_then(|b| b.certify(&self.x0, &self.x1[..n], &offsets, None));
                match certified {
                    Some(budget) => Some(FreeState { offsets, budget }),
                    // a limit may bind within the step: integrate it with the limits
                    None => return self.adaptive(state, p, u, h, &c),
                }
            } else {
                None
            };
            let stats = self.commit(state, h)?;
            self.prepared = Some(Prepared {
                h_bits: h.to_bits(),
                m,
                c,
                gc,
                free,
            });
            Ok(stats)
        } else {
            self.adaptive(state, p, u, h, &c)
        }
    }

    /// The next step of a caller that holds the parameters and inputs: `Some` only when the
    /// last call to [`Simulator::step`] (or to this) was a successful exact step with the
    /// same `h`, `state` has the simulator's shape and finite entries, and (limits on) the
    /// certificate holds for this step too; then it is that step's `[Φ | Γ]` applied again
    /// — no validation of (p, u), no cache lookup, no forced response, no allocation, one
    /// `k × k` mat-vec and (limits on) one pass over the increment. The result is the one
    /// `step(state, p, u, h)` gives with those (p, u). `None`: call `step`.
    ///
    /// The caller guarantees that (p, u) did not change since that last step (the FMU knows
    /// it: every setter, `fmi2Reset` and `fmi2SetFMUstate` clear its flag); the simulator
    /// cannot tell, since it keeps no copy of them.
    pub fn step_again(
        &mut self,
        state: &mut State,
        h: f64,
    ) -> Option<Result<StepStats, ModelError>> {
        let prepared = self.prepared.as_mut()?;
        if prepared.h_bits != h.to_bits() || self.plant.state_shapes(state).is_err() {
            return None;
        }
        gather(state, &mut self.x0);
        if !self.x0.iter().all(|v| v.is_finite()) {
            return None; // `step` names the entry
        }
        self.x1.resize(prepared.m.padded_len(), 0.0);
        prepared.m.apply(&self.x0, &prepared.gc, &mut self.x1);
        if let Some(free) = &mut prepared.free {
            let bounds = prepared.m.free.get()?.as_ref()?;
            let n = self.x0.len();
            free.budget =
                bounds.certify(&self.x0, &self.x1[..n], &free.offsets, Some(free.budget))?;
        }
        Some(self.commit(state, h))
    }

    /// Check the new state `self.x1[..n]` (finite, in the physical region) and write it
    /// into `state` (left alone on error).
    pub(super) fn commit(&self, state: &mut State, h: f64) -> Result<StepStats, ModelError> {
        let x1 = &self.x1[..self.x0.len()];
        if let Some(k) = self.outside(x1) {
            return Err(ModelError::Diverged {
                t: h,
                h,
                reason: self.absurd(k, x1[k]),
            });
        }
        scatter(x1, state);
        Ok(StepStats {
            substeps: 1,
            rejected: 0,
            exact: true,
        })
    }

    /// The first entry of the state vector `x` outside the physical region (NaN included).
    fn outside(&self, x: &[f64]) -> Option<usize> {
        x.iter()
            .zip(&self.bound)
            .position(|(x, b)| x.is_nan() || x.abs() > *b)
    }

    /// Why state `k` at `value` ends a step: not finite, or beyond the physical region.
    pub(super) fn absurd(&self, k: usize, value: f64) -> Divergence {
        let state = self.plant.state_name(k);
        if !value.is_finite() {
            return Divergence::NonFinite { state, value };
        }
        let plant = &self.plant;
        let current =
            (0..plant.n).any(|i| k == it_index(i)) || (0..plant.nl).any(|l| k == plant.iline(l));
        Divergence::Absurd {
            state,
            value,
            bound: self.bound[k],
            scale: if current {
                StateScale::RatedCurrent
            } else {
                StateScale::VNominal
            },
        }
    }
}
