//! [`Simulator`]: the plant data, the step-matrix cache, and the stepping entry points.

use super::closed_loop::{ii, iv, Plant};
use super::expm::zoh_step_matrix;
use super::integrate::{dopri5, Switch, CPL_RTOL};
use super::{ControlMode, Inputs, ModelError, Outputs, Parameters, State};
use crate::microgrid::Microgrid;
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

/// How many step matrices (distinct h / A pairs) are kept.
const CACHE_SIZE: usize = 8;

/// The cache key: the bits of h and of everything A depends on.
/// The cache key of a step matrix: h, mode, layers, then the bits of every parameter and
/// input the matrix depends on, in the order of [`key_parts`].
fn key_head(h: Option<f64>, p: &Parameters, u: &Inputs) -> [u64; 3] {
    let l = u.layers;
    [
        h.map_or(u64::MAX, f64::to_bits),
        match p.mode {
            ControlMode::Dissipativity => 0,
            ControlMode::Droop => 1,
        },
        (l.steady_state as u64)
            | (l.local as u64) << 1
            | (l.distributed as u64) << 2
            | (l.secondary as u64) << 3,
    ]
}

fn key_parts<'a>(p: &'a Parameters, u: &'a Inputs) -> [&'a [f64]; 9] {
    [
        &p.kp,
        &p.ki,
        p.k.as_slice(),
        &u.load_y,
        std::slice::from_ref(&p.secondary.k),
        std::slice::from_ref(&p.secondary.k_p),
        p.secondary.a.as_slice(),
        &p.droop.d,
        std::slice::from_ref(&p.droop.k_avg),
    ]
}

fn matrix_key(h: Option<f64>, p: &Parameters, u: &Inputs) -> Vec<u64> {
    let parts = key_parts(p, u);
    let mut key = Vec::with_capacity(3 + parts.iter().map(|s| s.len()).sum::<usize>());
    key.extend(key_head(h, p, u));
    for part in parts {
        key.extend(part.iter().map(|v| v.to_bits()));
    }
    key
}

/// Does `key` equal `matrix_key(h, p, u)`? (Compared slice by slice, without allocating.)
fn key_matches(key: &[u64], h: Option<f64>, p: &Parameters, u: &Inputs) -> bool {
    let parts = key_parts(p, u);
    if key.len() != 3 + parts.iter().map(|s| s.len()).sum::<usize>()
        || key[..3] != key_head(h, p, u)
    {
        return false;
    }
    let mut off = 3;
    for part in parts {
        let stored = &key[off..off + part.len()];
        if !stored.iter().zip(part).all(|(k, v)| *k == v.to_bits()) {
            return false;
        }
        off += part.len();
    }
    true
}

/// Position of the entry whose key is `matrix_key(h, p, u)`.
fn position(
    cache: &[(Vec<u64>, Arc<DMatrix<f64>>)],
    h: Option<f64>,
    p: &Parameters,
    u: &Inputs,
) -> Option<usize> {
    cache.iter().position(|(k, _)| key_matches(k, h, p, u))
}

#[derive(Debug, Clone)]
pub struct Simulator {
    plant: Plant,
    /// Most recently used first: (key, [Φ | Γ]) for exact steps.
    steps: Vec<(Vec<u64>, Arc<DMatrix<f64>>)>,
    /// (key, A) for the adaptive path.
    matrices: Vec<(Vec<u64>, Arc<DMatrix<f64>>)>,
    /// Per-component absolute tolerance scales (V for voltages, A for currents).
    atol: Vec<f64>,
    /// The forced response Γ c of the last exact step, with the step matrix and the c it
    /// was computed from: while neither changes (held inputs), a step is Φ x + (Γ c),
    /// half the multiply-adds of [Φ | Γ] [x; c].
    forced: Option<ForcedResponse>,
}

/// `(step matrix [Φ | Γ], c, Γ c)` of the last exact step.
type ForcedResponse = (Arc<DMatrix<f64>>, DVector<f64>, DVector<f64>);

fn lookup(
    cache: &mut Vec<(Vec<u64>, Arc<DMatrix<f64>>)>,
    key: &[u64],
) -> Option<Arc<DMatrix<f64>>> {
    let pos = cache.iter().position(|(k, _)| k.as_slice() == key)?;
    let entry = cache.remove(pos);
    let m = entry.1.clone();
    cache.insert(0, entry);
    Some(m)
}

/// Move entry `pos` to the front and return its matrix.
fn lookup_at(
    cache: &mut Vec<(Vec<u64>, Arc<DMatrix<f64>>)>,
    pos: usize,
) -> Option<Arc<DMatrix<f64>>> {
    if pos == 0 {
        return cache.first().map(|e| e.1.clone());
    }
    let entry = cache.remove(pos);
    let m = entry.1.clone();
    cache.insert(0, entry);
    Some(m)
}

fn store(cache: &mut Vec<(Vec<u64>, Arc<DMatrix<f64>>)>, key: Vec<u64>, m: Arc<DMatrix<f64>>) {
    cache.insert(0, (key, m));
    cache.truncate(CACHE_SIZE);
}

impl Simulator {
    /// A simulator for a (validated) microgrid.
    pub fn new(microgrid: &Microgrid) -> Simulator {
        let plant = Plant::new(microgrid);
        let i_scale = plant.i_rated.iter().copied().fold(0.0, f64::max);
        let v_scale = microgrid.v_nominal;
        let mut atol = vec![0.0; plant.n_states()];
        for i in 0..plant.n {
            atol[iv(i)] = v_scale;
            atol[ii(i)] = i_scale;
            // integrator in V·s: the voltage scale over 10 ms
            atol[super::closed_loop::iint(i)] = 0.01 * v_scale;
            atol[plant.iz(i)] = v_scale;
        }
        for l in 0..plant.nl {
            atol[plant.iline(l)] = i_scale;
        }
        atol[plant.idelta()] = v_scale;
        for a in &mut atol {
            *a *= CPL_RTOL;
        }
        Simulator {
            plant,
            steps: Vec::new(),
            matrices: Vec::new(),
            atol,
            forced: None,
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
                i_line: vec![f64::NAN; self.plant.nl],
                v_avg: f64::NAN,
                i_pu_spread: f64::NAN,
            };
        }
        let x = state.to_vec();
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
            u: self.plant.control(p, u, &x),
            i_line: state.i_line.clone(),
            v_avg: state.v.iter().sum::<f64>() / n as f64,
            i_pu_spread: hi - lo,
            i_pu,
        }
    }

    fn shapes(&self, state: &State, p: &Parameters, u: &Inputs) -> Result<(), ModelError> {
        self.plant.state_shapes(state)?;
        self.plant.parameter_shapes(p)?;
        self.plant.input_shapes(u)
    }

    /// The plant data (for the crate's tests).
    #[cfg(test)]
    pub(crate) fn plant(&self) -> &Plant {
        &self.plant
    }

    /// How many exact step matrices are cached (at most 8, most recently used kept).
    pub fn cached_step_matrices(&self) -> usize {
        self.steps.len()
    }

    /// Validate a (state, parameters, inputs) triple: lengths, finiteness, signs.
    pub fn check(&self, state: &State, p: &Parameters, u: &Inputs) -> Result<(), ModelError> {
        self.plant.check_state(state)?;
        self.plant.check_parameters(p)?;
        self.plant.check_inputs(u)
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
        Ok(self.plant.affine(p, u))
    }

    /// Advance `state` by `h > 0` with the inputs held. On error the state is unchanged.
    pub fn step(
        &mut self,
        state: &mut State,
        p: &Parameters,
        u: &Inputs,
        h: f64,
    ) -> Result<StepStats, ModelError> {
        if !(h.is_finite() && h > 0.0) {
            return Err(ModelError::BadStep { h });
        }
        self.check(state, p, u)?;
        let x0 = state.to_vec();
        let c = self.plant.constant(p, u);
        let (x1, stats) = if u.is_linear() {
            let hit = position(&self.steps, Some(h), p, u);
            let m = match hit.and_then(|pos| lookup_at(&mut self.steps, pos)) {
                Some(m) => m,
                None => {
                    let key = matrix_key(Some(h), p, u);
                    let a = self.plant.matrix(p, u);
                    let m = zoh_step_matrix(&a, h).ok_or_else(|| ModelError::Diverged {
                        t: 0.0,
                        h,
                        reason: "the step's matrix exponential overflows (unstable loop or too long a step)".to_string(),
                    })?;
                    let m = Arc::new(m);
                    store(&mut self.steps, key, m.clone());
                    m
                }
            };
            let n = x0.len();
            let reuse =
                matches!(&self.forced, Some((fm, fc, _)) if Arc::ptr_eq(fm, &m) && *fc == c);
            if !reuse {
                let gc = m.columns(n, n) * &c;
                self.forced = Some((m.clone(), c, gc));
            }
            let gc = &self.forced.as_ref().expect("set above").2;
            let mut x1 = gc.clone();
            let xv = nalgebra::DVectorView::from_slice(&x0, n);
            x1.gemv(1.0, &m.columns(0, n), &xv, 1.0);
            let x1: Vec<f64> = x1.data.into();
            (
                x1,
                StepStats {
                    substeps: 1,
                    rejected: 0,
                    exact: true,
                },
            )
        } else {
            let key = matrix_key(None, p, u);
            let a = match lookup(&mut self.matrices, &key) {
                Some(a) => a,
                None => {
                    let a = Arc::new(self.plant.matrix(p, u));
                    store(&mut self.matrices, key, a.clone());
                    a
                }
            };
            let plant = &self.plant;
            // the constant-power loads: one switching surface V_i = V_th each
            let cpl: Vec<usize> = (0..plant.n).filter(|&i| u.load_p[i] != 0.0).collect();
            let switches: Vec<Switch> = cpl
                .iter()
                .map(|&i| Switch {
                    index: iv(i),
                    threshold: p.cpl_v_th,
                })
                .collect();
            let v_th2 = p.cpl_v_th * p.cpl_v_th;
            let mut x = x0.clone();
            let f = |x: &[f64], branches: &[bool], dx: &mut [f64]| {
                let xv = nalgebra::DVectorView::from_slice(x, x.len());
                let mut d = nalgebra::DVectorViewMut::from_slice(dx, x.len());
                d.copy_from(&c);
                d.gemv(1.0, a.as_ref(), &xv, 1.0);
                for (k, &i) in cpl.iter().enumerate() {
                    let v = x[iv(i)];
                    // g(V) on the substep's branch, continued across V_th
                    let g = if branches[k] { 1.0 / v } else { v / v_th2 };
                    dx[iv(i)] -= u.load_p[i] * g / plant.c_t[i];
                }
            };
            let counts = dopri5(f, &mut x, h, CPL_RTOL, &self.atol, &switches).map_err(|e| {
                ModelError::Diverged {
                    t: e.t,
                    h,
                    reason: e.reason,
                }
            })?;
            (
                x,
                StepStats {
                    substeps: counts.accepted,
                    rejected: counts.rejected,
                    exact: false,
                },
            )
        };
        if let Some(i) = x1.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::Diverged {
                t: h,
                h,
                reason: format!("state entry {i} became {}", x1[i]),
            });
        }
        *state = State::from_slice(self.plant.n, self.plant.nl, &x1)?;
        Ok(stats)
    }
}
