//! [`Simulator`]: the plant data, the step-matrix cache, and the stepping entry points.
//!
//! A step with linear loads is the exact ZOH product when the converter limits are off, or
//! when [`super::margin`] certifies that no limit binds within it; otherwise (constant-power
//! loads, or a limit that may bind) the adaptive integrator runs the closed loop with its
//! switching surfaces: V_th of the constant-power loads and the limits' ([`super::limits`]).
//!
//! * this module — the [`Simulator`] itself (its state buffers and bounds), its
//!   construction, outputs, checks, linearisation and steady state;
//! * `step` — [`Simulator::step`] and [`Simulator::step_again`]: the exact ZOH step, the
//!   no-limit certificate, the check of a step's end (the physical region);
//! * `adaptive` — the adaptive step: the closed loop as a hybrid system (constant-power
//!   branches, limit modes) for the event-locating integrator;
//! * `cache` — the step matrices' cache keys and most-recently-used lists;
//! * `sparse` — the adaptive path's A, dense and by compressed rows;
//! * `kernel` — the cached exact step ([`StepMatrix`](kernel::StepMatrix)) and its
//!   panel mat-vec kernel.
//!
//! May use: its siblings [`super::closed_loop`], [`super::equations`] (state indices),
//! [`super::expm`], [`super::integrate`], [`super::limits`], [`super::margin`],
//! [`super::steady`], the parent's types, [`crate::microgrid`].

mod adaptive;
mod cache;
mod kernel;
mod sparse;
mod step;

use super::closed_loop::Plant;
use super::equations::{int_index, it_index, v_index};
use super::integrate::{CPL_RTOL, MAX_SUBSTEPS};
use super::limits::apply_limits;
use super::{Inputs, ModelError, Outputs, Parameters, State};
use crate::microgrid::Microgrid;
use kernel::StepMatrix;
use nalgebra::{DMatrix, DVector};
use std::sync::Arc;

/// What one communication step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepStats {
    /// Accepted internal substeps (1 for an exact step).
    pub substeps: usize,
    /// Rejected internal substeps (0 for an exact step).
    pub rejected: usize,
    /// True when the step was the exact ZOH matrix exponential (no constant-power load).
    pub exact: bool,
}

/// A state beyond this many times its scale (v_nominal for the voltages and shifts, the
/// largest rated current for the currents) is physically absurd: the loop diverges, and
/// a step that ends there fails at once instead of the run being integrated on to
/// overflow.
pub const ABSURD: f64 = 100.0;

/// The adaptive stepper's substeps per second of communication step at most (10 per µs
/// on average, far below any time constant of an averaged converter model), and at least
/// [`MIN_SUBSTEPS`] per step.
pub const SUBSTEPS_PER_SECOND: f64 = 1e7;
/// The least cap on the substeps of one communication step.
pub const MIN_SUBSTEPS: usize = 10_000;

/// The cap on the substeps of a step of `h` s: `h · SUBSTEPS_PER_SECOND` within
/// [`MIN_SUBSTEPS`] … [`MAX_SUBSTEPS`].
fn max_substeps(h: f64) -> usize {
    let want = (h * SUBSTEPS_PER_SECOND).ceil();
    if want >= MAX_SUBSTEPS as f64 {
        MAX_SUBSTEPS
    } else {
        (want as usize).max(MIN_SUBSTEPS)
    }
}

/// The last successful exact step: its h, step matrix, c and forced response Γ c. While
/// (p, u, h) are held it is the whole of the next step but the product with Φ (and, with
/// the limits on, the certificate's check).
#[derive(Debug, Clone)]
struct Prepared {
    h_bits: u64,
    m: Arc<StepMatrix>,
    c: DVector<f64>,
    gc: Vec<f64>,
    /// With the limits on: the free region's offsets and the budget at the step's end.
    free: Option<FreeState>,
}

/// The no-limit certificate carried from one exact step to the next ([`super::margin`]).
#[derive(Debug, Clone)]
struct FreeState {
    offsets: Vec<f64>,
    budget: f64,
}

#[derive(Debug, Clone)]
pub struct Simulator {
    plant: Plant,
    /// Most recently used first: (key, step matrix) for exact steps.
    steps: Vec<(Vec<u64>, Arc<StepMatrix>)>,
    /// (key, A) for the adaptive path.
    matrices: Vec<(Vec<u64>, Arc<sparse::LoopMatrix>)>,
    /// Per-component absolute tolerances of the adaptive integrator.
    atol: Vec<f64>,
    /// Per-component natural scales (V for voltages, A for currents, V·s for integrators).
    scale: Vec<f64>,
    /// Per-component bound of the physical region, `ABSURD` times the scale (f64::MAX for
    /// the integrators, which only need to be finite).
    bound: Vec<f64>,
    /// The last step, if it was a successful exact one ([`Simulator::step_again`]).
    prepared: Option<Prepared>,
    /// Scratch state vectors (before, after) of a step: no allocation per step.
    x0: Vec<f64>,
    x1: Vec<f64>,
}

/// Write `state` into `x` in the order of [`State::to_vec`] (shapes checked by the caller).
fn gather(state: &State, x: &mut Vec<f64>) {
    x.clear();
    for ((v, i), w) in state.v.iter().zip(&state.i_t).zip(&state.v_int) {
        x.extend_from_slice(&[*v, *i, *w]);
    }
    x.extend_from_slice(&state.i_line);
    x.extend_from_slice(&state.z);
    x.push(state.delta);
}

/// The inverse of [`gather`], in place (shapes checked by the caller).
fn scatter(x: &[f64], state: &mut State) {
    let n = state.v.len();
    for (i, xi) in x.chunks_exact(3).take(n).enumerate() {
        state.v[i] = xi[0];
        state.i_t[i] = xi[1];
        state.v_int[i] = xi[2];
    }
    let (lines, rest) = x[3 * n..].split_at(state.i_line.len());
    state.i_line.copy_from_slice(lines);
    state.z.copy_from_slice(&rest[..n]);
    state.delta = rest[n];
}

impl Simulator {
    /// A simulator for a (validated) microgrid.
    pub fn new(microgrid: &Microgrid) -> Simulator {
        let plant = Plant::new(microgrid);
        let i_scale = plant.i_rated.iter().copied().fold(0.0, f64::max);
        let v_scale = microgrid.v_nominal;
        let mut atol = vec![0.0; plant.n_states()];
        for i in 0..plant.n {
            atol[v_index(i)] = v_scale;
            atol[it_index(i)] = i_scale;
            // integrator in V·s: the voltage scale over 10 ms
            atol[int_index(i)] = 0.01 * v_scale;
            atol[plant.iz(i)] = v_scale;
        }
        for l in 0..plant.nl {
            atol[plant.iline(l)] = i_scale;
        }
        atol[plant.idelta()] = v_scale;
        let scale = atol.clone();
        let bound = (0..plant.n_states())
            .map(|k| {
                if (0..plant.n).any(|i| k == int_index(i)) {
                    f64::MAX
                } else {
                    ABSURD * atol[k]
                }
            })
            .collect();
        for a in &mut atol {
            *a *= CPL_RTOL;
        }
        Simulator {
            plant,
            steps: Vec::new(),
            matrices: Vec::new(),
            atol,
            scale,
            bound,
            prepared: None,
            x0: Vec::new(),
            x1: Vec::new(),
        }
    }

    /// Number of DGs.
    pub fn n_dgs(&self) -> usize {
        self.plant.n
    }

    /// Number of lines.
    pub fn n_lines(&self) -> usize {
        self.plant.nl
    }

    /// Length of the state vector (4N + L + 1).
    pub fn n_states(&self) -> usize {
        self.plant.n_states()
    }

    /// The outputs at a state (u_i, per-unit currents, mean voltage, sharing spread).
    /// Never panics: if a vector has the wrong length (see [`Simulator::check`]), every
    /// output is NaN; non-finite values propagate.
    pub fn outputs(&self, state: &State, p: &Parameters, u: &Inputs) -> Outputs {
        let n = self.plant.n;
        if self.shapes(state, p, u).is_err() {
            let nan = vec![f64::NAN; n];
            return Outputs {
                v: nan.clone(),
                i_t: nan.clone(),
                i_pu: nan.clone(),
                u: nan,
                limit: vec![0; n],
                i_line: vec![f64::NAN; self.plant.nl],
                v_avg: f64::NAN,
                i_pu_spread: f64::NAN,
            };
        }
        let x = state.to_vec();
        let mut u_out = self.plant.control(p, u, &x);
        let mut limit = vec![0; n];
        if p.limits.enabled {
            apply_limits(&self.plant, p, &u.w_c, &x, &mut u_out, &mut limit);
        }
        let i_pu: Vec<f64> = (0..n)
            .map(|i| state.i_t[i] / self.plant.i_rated[i])
            .collect();
        let (lo, hi) = i_pu
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &y| {
                (lo.min(y), hi.max(y))
            });
        Outputs {
            v: state.v.clone(),
            i_t: state.i_t.clone(),
            u: u_out,
            limit,
            i_line: state.i_line.clone(),
            v_avg: state.v.iter().sum::<f64>() / n as f64,
            i_pu_spread: hi - lo,
            i_pu,
        }
    }

    fn shapes(&self, state: &State, p: &Parameters, u: &Inputs) -> Result<(), ModelError> {
        self.plant.state_shapes(state)?;
        self.plant.parameter_shapes(p)?;
        self.plant.input_shapes(u)?;
        self.plant.switch_shapes(p, u)
    }

    /// The plant data (for the crate's tests).
    #[cfg(test)]
    pub(crate) fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The size of the leading block of Φ the last exact step multiplied (for the tests).
    #[cfg(test)]
    pub(crate) fn held_block(&self) -> Option<usize> {
        self.prepared.as_ref().map(|p| p.m.k)
    }

    /// How many exact step matrices are cached (at most 8, most recently used kept).
    pub fn cached_step_matrices(&self) -> usize {
        self.steps.len()
    }

    /// Validate a (state, parameters, inputs) triple: lengths, finiteness, signs.
    pub fn check(&self, state: &State, p: &Parameters, u: &Inputs) -> Result<(), ModelError> {
        self.plant.check_state(state)?;
        self.plant.check_parameters(p)?;
        self.plant.check_inputs(u)?;
        self.plant.switch_shapes(p, u)
    }

    /// The right-hand side x' = f(x) at a state vector (the equations term by term).
    pub fn derivative(
        &self,
        x: &[f64],
        p: &Parameters,
        u: &Inputs,
    ) -> Result<Vec<f64>, ModelError> {
        let state = State::from_slice(self.plant.n, self.plant.nl, x)?;
        self.shapes(&state, p, u)?;
        Ok(self.plant.rhs(p, u, x))
    }

    /// `B = ∂c/∂ŷ` (n_states × N): how the held neighbours' values `u.y_hat` enter
    /// `x' = A x + c` (the exchange's input matrix; see the module documentation).
    pub fn exchange_matrix(&self, p: &Parameters, u: &Inputs) -> Result<DMatrix<f64>, ModelError> {
        self.plant.parameter_shapes(p)?;
        self.plant.input_shapes(u)?;
        self.plant.switch_shapes(p, u)?;
        Ok(self.plant.exchange_matrix(p, u))
    }

    /// `x' = A x + c` without the constant-power loads (A is the Jacobian at P = 0), in the
    /// state order of [`State::to_vec`].
    #[allow(non_snake_case)]
    pub fn linear_part(
        &self,
        p: &Parameters,
        u: &Inputs,
    ) -> Result<(DMatrix<f64>, DVector<f64>), ModelError> {
        self.plant.parameter_shapes(p)?;
        self.plant.input_shapes(u)?;
        self.plant.switch_shapes(p, u)?;
        Ok(self.plant.affine(p, u))
    }

    /// The DC operating point of the closed loop with `(p, u)` held (the `steady` module's
    /// documentation): the states without dynamics and the conserved sums of z from `start`,
    /// Newton's iteration (constant-power loads) from `guess`.
    pub fn steady_state(
        &self,
        p: &Parameters,
        u: &Inputs,
        start: &State,
        guess: &State,
    ) -> Result<State, ModelError> {
        self.check(start, p, u)?;
        self.plant.check_state(guess)?;
        let scale: Vec<f64> = self.atol.iter().map(|a| a / CPL_RTOL).collect();
        let x = super::steady::steady_state(
            &self.plant,
            p,
            u,
            &start.to_vec(),
            &guess.to_vec(),
            &scale,
        )?;
        if p.limits.enabled {
            self.within_limits(p, u, &x)?;
        }
        State::from_slice(self.plant.n, self.plant.nl, &x)
    }

    /// Refuse an operating point of the unlimited loop at which a converter limit binds:
    /// the command `u_i` outside `[0, v_in,i]` or `|I_ti| > i_max,i` (the limited loop does
    /// not rest there). The reason names the DGs and the numbers.
    fn within_limits(&self, p: &Parameters, u: &Inputs, x: &[f64]) -> Result<(), ModelError> {
        let command = self.plant.control(p, u, x);
        let mut bad = Vec::new();
        for i in 0..self.plant.n {
            let (v_in, i_max) = (p.limits.v_in[i], p.limits.i_max[i]);
            let id = &self.plant.dg_ids[i];
            if !(0.0..=v_in).contains(&command[i]) {
                bad.push(format!(
                    "{id}.u = {:.6} V outside [0, v_in = {v_in}]",
                    command[i]
                ));
            }
            let it = x[it_index(i)];
            if it.abs() > i_max {
                bad.push(format!("{id}.I_t = {it:.6} A beyond i_max = {i_max}"));
            }
        }
        if bad.is_empty() {
            return Ok(());
        }
        Err(ModelError::NoSteadyState {
            reason: format!(
                "the operating point of these inputs needs a converter beyond its limits ({}); \
                 set init.steady_state = false to start from V0, I_t0, I0, or limits.enabled = false",
                bad.join(", ")
            ),
        })
    }
}
