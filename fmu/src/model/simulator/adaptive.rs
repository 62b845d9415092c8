//! The adaptive step (constant-power loads, or limits that may bind): the closed loop as a
//! [`Hybrid`] system for the event-locating integrator — `x' = A x + c`, the constant-power
//! currents on frozen branches of g(V) and the limits' field in frozen modes, with their
//! switching surfaces — and the integrator's failures as [`Divergence`] reasons.
//!
//! May use: the parent's buffers and caches ([`super::cache`]), [`crate::model::integrate`],
//! [`crate::model::limits`].

use super::cache::{lookup, matrix_key, store};
use super::sparse::LoopMatrix;
use super::{max_substeps, Simulator, StepStats};
use crate::model::equations::v_index;
use crate::model::integrate::{dopri5_hybrid, Budget, Failure, Hybrid, Surface, Switch, CPL_RTOL};
use crate::model::limits::{LimitMode, LimitModel};
use crate::model::{Divergence, Inputs, ModelError, Parameters, State};
use nalgebra::DVector;
use std::sync::Arc;

impl Simulator {
    /// The adaptive step from `self.x0` (constant-power loads, or limits that may bind):
    /// the closed loop as a [`Hybrid`] system.
    pub(super) fn adaptive(
        &mut self,
        state: &mut State,
        p: &Parameters,
        u: &Inputs,
        h: f64,
        c: &DVector<f64>,
    ) -> Result<StepStats, ModelError> {
        let key = matrix_key(None, p, u);
        let a = match lookup(&mut self.matrices, &key) {
            Some(a) => a,
            None => {
                let a = Arc::new(LoopMatrix::new(self.plant.matrix(p, u)));
                store(&mut self.matrices, key, a.clone());
                a
            }
        };
        let plant = &self.plant;
        let limits = p
            .limits
            .enabled
            .then(|| LimitModel::new(plant, p, &u.w_c, &a.dense, c));
        let mut x = self.x0.clone();
        let mut mode = LoopMode {
            limits: limits.as_ref().map_or(
                LimitMode {
                    dg: Vec::new(),
                    band: Vec::new(),
                },
                |l| l.modes(&x),
            ),
            // the constant-power loads: one switching surface V_i = V_th each
            cpl: (0..plant.n)
                .filter(|&i| u.load_p[i] != 0.0)
                .map(|i| x[v_index(i)] >= p.cpl_v_th)
                .collect(),
        };
        let mut system = ClosedLoop {
            a: &a,
            c,
            c_t: &p.plant.c_t,
            load_p: &u.load_p,
            cpl: (0..plant.n).filter(|&i| u.load_p[i] != 0.0).collect(),
            v_th: p.cpl_v_th,
            limits: limits.as_ref(),
            scratch: vec![0.0; plant.n],
        };
        // the substep cap, and the physical region: an accepted substep outside it ends
        // the step at once (a diverging loop), naming the state
        let budget = Budget {
            max_substeps: max_substeps(h),
            bound: &self.bound,
        };
        let result = dopri5_hybrid(
            &mut system,
            &mut mode,
            &mut x,
            h,
            CPL_RTOL,
            &self.atol,
            budget,
        );
        let counts = result.map_err(|e| ModelError::Diverged {
            t: e.t(),
            h,
            reason: match e {
                Failure::SubstepCap { cap, .. } => Divergence::SubstepCap { cap },
                Failure::StepUnderflow { h, .. } => Divergence::StepUnderflow { h },
                Failure::OutOfBounds { index, value, .. } => self.absurd(index, value),
            },
        })?;
        self.x1 = x;
        self.commit(state, h).map(|_| StepStats {
            substeps: counts.accepted,
            rejected: counts.rejected,
            exact: false,
        })
    }
}

/// The mode of the adaptive integration: the limit modes (empty with the limits off) and
/// the branch of every constant-power load (true: V ≥ V_th).
#[derive(Debug, Clone)]
struct LoopMode {
    limits: LimitMode,
    cpl: Vec<bool>,
}

/// The closed loop as the adaptive integrator sees it: `x' = A x + c`, the constant-power
/// currents on their frozen branches of g(V) (analytically continued across V_th), and the
/// limits' field in the frozen modes. Surface ids: the loads' first, then the limits'.
struct ClosedLoop<'a> {
    a: &'a LoopMatrix,
    c: &'a DVector<f64>,
    /// The simulated plant's filter capacitances C_ti (F).
    c_t: &'a [f64],
    load_p: &'a [f64],
    /// The DGs with a constant-power load.
    cpl: Vec<usize>,
    v_th: f64,
    limits: Option<&'a LimitModel>,
    scratch: Vec<f64>,
}

impl Hybrid for ClosedLoop<'_> {
    type Mode = LoopMode;

    fn rhs(&mut self, x: &[f64], mode: &LoopMode, dx: &mut [f64]) {
        self.a.affine(self.c.as_slice(), x, dx);
        let v_th2 = self.v_th * self.v_th;
        for (k, &i) in self.cpl.iter().enumerate() {
            let v = x[v_index(i)];
            // g(V) on the substep's branch, continued across V_th
            let g = if mode.cpl[k] { 1.0 / v } else { v / v_th2 };
            dx[v_index(i)] -= self.load_p[i] * g / self.c_t[i];
        }
        if let Some(limits) = self.limits {
            limits.limit_field(x, &mode.limits, &mut self.scratch, dx);
        }
    }

    fn surfaces(&self, mode: &LoopMode, out: &mut Vec<Surface>) {
        out.clear();
        for (k, (&i, &upper)) in self.cpl.iter().zip(&mode.cpl).enumerate() {
            let sw = Switch {
                index: v_index(i),
                threshold: self.v_th,
            };
            out.push(Surface::coordinate(k, sw, upper));
        }
        if let Some(limits) = self.limits {
            limits.surfaces(&mode.limits, self.cpl.len(), out);
        }
    }

    fn cross(&self, mode: &mut LoopMode, id: usize, x: &[f64]) {
        match id.checked_sub(self.cpl.len()) {
            None => mode.cpl[id] = !mode.cpl[id],
            Some(rel) => {
                if let Some(limits) = self.limits {
                    limits.cross(&mut mode.limits, rel, x);
                }
            }
        }
    }
}
