//! [`Simulator`]: the plant data, the step-matrix cache, and the stepping entry points.
//!
//! A step with linear loads is the exact ZOH product when the converter limits are off, or
//! when [`super::margin`] certifies that no limit binds within it; otherwise (constant-power
//! loads, or a limit that may bind) the adaptive integrator runs the closed loop with its
//! switching surfaces: V_th of the constant-power loads and the limits' ([`super::limits`]).
//!
//! May use: its siblings [`super::closed_loop`], [`super::equations`] (state indices),
//! [`super::expm`], [`super::integrate`], [`super::limits`], [`super::margin`],
//! [`super::steady`], the parent's types, [`crate::microgrid`].

use super::closed_loop::Plant;
use super::equations::{int_index, it_index, v_index};
use super::expm::zoh_step_matrix;
use super::integrate::{
    dopri5_hybrid, Budget, Failure, Hybrid, Surface, Switch, CPL_RTOL, MAX_SUBSTEPS,
};
use super::limits::{
    apply_limits, beyond_current_limit, command_rows, free_offsets, Converters, LimitMode,
    LimitModel,
};
use super::margin::FreeBounds;
use super::{ControlMode, Divergence, Inputs, ModelError, Outputs, Parameters, State, StateScale};
use crate::microgrid::Microgrid;
use nalgebra::{DMatrix, DVector};
use std::sync::{Arc, OnceLock};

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

/// The cache key of a step matrix: h, mode, layers and the exchange's form (held or
/// continuous), then the bits of every parameter and input the matrix depends on, in the
/// order of [`key_parts`], then the secondary links and their switches ([`key_links`]).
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
            | (l.secondary as u64) << 3
            | (u.y_hat.is_some() as u64) << 4,
    ]
}

fn key_parts<'a>(p: &'a Parameters, u: &'a Inputs) -> [&'a [f64]; 12] {
    [
        &p.kp,
        &p.ki,
        &p.kc,
        p.k.as_slice(),
        &u.load_y,
        &p.droop.d,
        std::slice::from_ref(&p.droop.k_avg),
        &p.plant.r_t,
        &p.plant.l_t,
        &p.plant.c_t,
        &p.plant.line_r,
        &p.plant.line_l,
    ]
}

/// The secondary links (ends, gains) and their switches as key words, 4 per link.
fn key_links<'a>(p: &'a Parameters, u: &'a Inputs) -> impl Iterator<Item = u64> + 'a {
    p.secondary.links.iter().enumerate().flat_map(|(k, l)| {
        let up = u.links_up.get(k).copied().unwrap_or(true) as u64;
        [
            l.i as u64 | (l.j as u64) << 32,
            l.k.to_bits(),
            l.k_p.to_bits(),
            up,
        ]
    })
}

fn matrix_key(h: Option<f64>, p: &Parameters, u: &Inputs) -> Vec<u64> {
    let parts = key_parts(p, u);
    let mut key = Vec::with_capacity(
        3 + parts.iter().map(|s| s.len()).sum::<usize>() + 4 * p.secondary.links.len(),
    );
    key.extend(key_head(h, p, u));
    for part in parts {
        key.extend(part.iter().map(|v| v.to_bits()));
    }
    key.extend(key_links(p, u));
    key
}

/// Does `key` equal `matrix_key(h, p, u)`? (Compared slice by slice, without allocating.)
fn key_matches(key: &[u64], h: Option<f64>, p: &Parameters, u: &Inputs) -> bool {
    let parts = key_parts(p, u);
    let links = 4 * p.secondary.links.len();
    if key.len() != 3 + parts.iter().map(|s| s.len()).sum::<usize>() + links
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
    key[off..].iter().copied().eq(key_links(p, u))
}

/// Position of the entry whose key is `matrix_key(h, p, u)`.
fn position<T>(
    cache: &[(Vec<u64>, Arc<T>)],
    h: Option<f64>,
    p: &Parameters,
    u: &Inputs,
) -> Option<usize> {
    cache.iter().position(|(k, _)| key_matches(k, h, p, u))
}

/// Rows per panel of the exact step's mat-vec kernel ([`StepMatrix::apply`]).
const PANEL: usize = 8;

/// A cached exact step: what `x(h) = Φ x(0) + Γ c` needs, laid out for the per-step product.
///
/// The step is one dense mat-vec, so its layout is chosen for it: Φ is stored by panels of
/// [`PANEL`] rows, column after column (`panels[p·k + j][r] = Φ[p·PANEL + r, j]`, zero rows
/// padding the last panel), and the kernel keeps the panel's PANEL sums in registers while
/// it walks the columns once: per column one broadcast of x_j and PANEL/4 AVX2 fused
/// multiply-adds (PANEL/2 SSE2 multiplies and adds on a CPU without AVX2/FMA; the choice is
/// made at run time by `pulp`, see [`PanelProduct`]), no reduction across lanes, and for
/// every row the same order of additions as the column-by-column product
/// `Γc + Σ_j Φ[·, j] x_j` it replaces.
///
/// The states whose dynamics are identically zero (the secondary shifts z with the layer
/// off, δ outside droop mode) give unit rows of Φ and zero columns above them: with
/// `k` the size of the leading block that remains, rows `k..n` are `x_i + (Γc)_i` and
/// the product is `k × k` (paper-10dg: 54 of 65 states, 69 % of the multiply-adds).
#[derive(Debug)]
struct StepMatrix {
    /// Γ = ∫₀ʰ e^{As} ds (n × n), for the forced response Γ c when c changes.
    gamma: DMatrix<f64>,
    /// Size of the leading block of Φ that is not the identity (see above).
    k: usize,
    /// `Φ[..k, ..k]` by panels (see above): ⌈k / PANEL⌉ · k columns of PANEL rows.
    panels: Vec<[f64; PANEL]>,
    /// The instruction set [`StepMatrix::apply`] runs on, detected once when built.
    arch: pulp::Arch,
    /// The no-limit certificate's coefficients ([`super::margin`]), built on the first step
    /// with the limits on (`None` inside: no step is certified).
    free: OnceLock<Option<FreeBounds>>,
}

impl StepMatrix {
    /// From `[Φ | Γ]` (n × 2n, [`zoh_step_matrix`]).
    fn new(m: &DMatrix<f64>) -> StepMatrix {
        let n = m.nrows();
        let phi = m.columns(0, n);
        let mut k = n;
        while k > 0 {
            let i = k - 1;
            let unit_row = (0..n).all(|j| phi[(i, j)] == if j == i { 1.0 } else { 0.0 });
            let zero_column = (0..i).all(|r| phi[(r, i)] == 0.0);
            if !(unit_row && zero_column) {
                break;
            }
            k = i;
        }
        let mut panels = vec![[0.0; PANEL]; k.div_ceil(PANEL) * k];
        for (p, panel) in panels.chunks_mut(k.max(1)).enumerate() {
            for (j, col) in panel.iter_mut().enumerate() {
                for (r, v) in col.iter_mut().enumerate() {
                    let i = p * PANEL + r;
                    if i < k {
                        *v = phi[(i, j)];
                    }
                }
            }
        }
        StepMatrix {
            gamma: m.columns(n, n).into_owned(),
            k,
            panels,
            arch: pulp::Arch::new(),
            free: OnceLock::new(),
        }
    }

    /// Length of the vectors [`StepMatrix::apply`] takes as `gc` and `y`: n, or the k rows
    /// of the panels if more (the padding rows of the last panel; their entries are junk).
    fn padded_len(&self) -> usize {
        self.gamma.nrows().max(self.k.div_ceil(PANEL) * PANEL)
    }

    /// `y[..n] = Φ x + gc[..n]` for x of length n and `gc`, `y` of [`StepMatrix::padded_len`]
    /// (whole panels in and out: fixed-size moves, no bounds per row).
    fn apply(&self, x: &[f64], gc: &[f64], y: &mut [f64]) {
        let (n, k) = (self.gamma.nrows(), self.k);
        debug_assert!(x.len() == n && gc.len() == self.padded_len() && y.len() == gc.len());
        if k > 0 {
            let product = PanelProduct {
                panels: &self.panels,
                x: &x[..k],
                gc,
                y: &mut *y,
            };
            self.arch.dispatch(product);
        }
        for ((yi, xi), gi) in y[k..n].iter_mut().zip(&x[k..]).zip(&gc[k..n]) {
            *yi = gi + xi;
        }
    }
}

/// The panel product of [`StepMatrix::apply`], `y[..k'] = Φ[..k, ..k] x + gc[..k']` over
/// whole panels (k' = ⌈k / PANEL⌉ · PANEL), as a [`pulp::WithSimd`] operation: `with_simd`
/// is inlined into the function pulp compiled for the detected instruction set, so LLVM
/// vectorises the same loop for it.
///
/// * SIMD instruction set (x86-64-v3: AVX2 + FMA): `acc_r ← fma(Φ_rj, x_j, acc_r)`, one
///   rounding per multiply-add, PANEL/4 fused 256-bit operations per column;
/// * baseline (`S::IS_SCALAR`, no FMA in hardware, where `f64::mul_add` would be a libm call):
///   `acc_r ← acc_r + Φ_rj x_j`, PANEL/2 SSE2 multiplies and adds per column.
///
/// Both sum every row in the same order (Γc, then j = 0, 1, …); they differ only in the
/// rounding of the products.
struct PanelProduct<'a> {
    panels: &'a [[f64; PANEL]],
    x: &'a [f64],
    gc: &'a [f64],
    y: &'a mut [f64],
}

impl PanelProduct<'_> {
    #[inline(always)]
    fn run<const FUSED: bool>(self) {
        let k = self.x.len();
        let n_panels = self.panels.len() / k;
        // GROUP panels at a time: their accumulators are independent, so the multiply-adds
        // of one column overlap instead of waiting on each other's latency; each row still
        // sums Γc first, then j = 0, 1, … (the same result bit for bit)
        let mut p = 0;
        while p + GROUP <= n_panels {
            let mut acc = [[0.0; PANEL]; GROUP];
            for (q, a) in acc.iter_mut().enumerate() {
                a.copy_from_slice(&self.gc[(p + q) * PANEL..(p + q + 1) * PANEL]);
            }
            let cols: [&[[f64; PANEL]]; GROUP] =
                std::array::from_fn(|q| &self.panels[(p + q) * k..(p + q + 1) * k]);
            for (j, &xj) in self.x.iter().enumerate() {
                for (a, c) in acc.iter_mut().zip(&cols) {
                    let col = &c[j];
                    for r in 0..PANEL {
                        a[r] = if FUSED {
                            col[r].mul_add(xj, a[r])
                        } else {
                            a[r] + col[r] * xj
                        };
                    }
                }
            }
            for (q, a) in acc.iter().enumerate() {
                self.y[(p + q) * PANEL..(p + q + 1) * PANEL].copy_from_slice(a);
            }
            p += GROUP;
        }
        for p in p..n_panels {
            let panel = &self.panels[p * k..(p + 1) * k];
            let mut acc = [0.0; PANEL];
            acc.copy_from_slice(&self.gc[p * PANEL..(p + 1) * PANEL]);
            for (col, &xj) in panel.iter().zip(self.x) {
                for r in 0..PANEL {
                    acc[r] = if FUSED {
                        col[r].mul_add(xj, acc[r])
                    } else {
                        acc[r] + col[r] * xj
                    };
                }
            }
            self.y[p * PANEL..(p + 1) * PANEL].copy_from_slice(&acc);
        }
    }
}

/// Panels processed together by [`PanelProduct::run`] (4 × 2 ymm accumulators with AVX2).
const GROUP: usize = 4;

impl pulp::WithSimd for PanelProduct<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        if S::IS_SCALAR {
            self.run::<false>()
        } else {
            self.run::<true>()
        }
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
    matrices: Vec<(Vec<u64>, Arc<DMatrix<f64>>)>,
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

fn lookup<T>(cache: &mut Vec<(Vec<u64>, Arc<T>)>, key: &[u64]) -> Option<Arc<T>> {
    let pos = cache.iter().position(|(k, _)| k.as_slice() == key)?;
    lookup_at(cache, pos)
}

/// Move entry `pos` to the front and return its matrix.
fn lookup_at<T>(cache: &mut Vec<(Vec<u64>, Arc<T>)>, pos: usize) -> Option<Arc<T>> {
    if pos == 0 {
        return cache.first().map(|e| e.1.clone());
    }
    let entry = cache.remove(pos);
    let m = entry.1.clone();
    cache.insert(0, entry);
    Some(m)
}

fn store<T>(cache: &mut Vec<(Vec<u64>, Arc<T>)>, key: Vec<u64>, m: Arc<T>) {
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

    /// The adaptive step from `self.x0` (constant-power loads, or limits that may bind):
    /// the closed loop as a [`Hybrid`] system.
    fn adaptive(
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
                let a = Arc::new(self.plant.matrix(p, u));
                store(&mut self.matrices, key, a.clone());
                a
            }
        };
        let plant = &self.plant;
        let limits = p
            .limits
            .enabled
            .then(|| LimitModel::new(plant, p, &u.w_c, &a, c));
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
    fn commit(&self, state: &mut State, h: f64) -> Result<StepStats, ModelError> {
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
    fn absurd(&self, k: usize, value: f64) -> Divergence {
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
    a: &'a DMatrix<f64>,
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
        let xv = nalgebra::DVectorView::from_slice(x, x.len());
        let mut d = nalgebra::DVectorViewMut::from_slice(dx, x.len());
        d.copy_from(self.c);
        d.gemv(1.0, self.a, &xv, 1.0);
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

#[cfg(test)]
mod kernel_tests {
    use super::{PanelProduct, StepMatrix, PANEL};
    use nalgebra::{DMatrix, DVector};
    use pulp::WithSimd;

    /// Deterministic entries in (-1, 1) (a 64-bit LCG; no test-only dependency).
    fn entries(seed: u64, count: usize) -> Vec<f64> {
        let mut s = seed;
        (0..count)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    /// The dispatched kernel (AVX2 + FMA where the CPU has it) and the baseline one (forced
    /// through `pulp::Scalar`) against nalgebra's product, for k from 1 to beyond a few
    /// panels (partial last panels included): each within rounding of the plain product.
    #[test]
    fn dispatched_and_baseline_kernels_match_the_plain_product() {
        for n in [1, 3, PANEL - 1, PANEL, PANEL + 1, 21, 54] {
            let m = DMatrix::from_vec(n, 2 * n, entries(n as u64, 2 * n * n));
            let sm = StepMatrix::new(&m);
            assert_eq!(sm.k, n, "a random Φ has no identity tail");
            let x = entries(1000 + n as u64, n);
            let mut gc = entries(2000 + n as u64, sm.padded_len());
            gc[n..].fill(0.0);
            let phi = m.columns(0, n).into_owned();
            let want = &phi * DVector::from_column_slice(&x) + DVector::from_column_slice(&gc[..n]);
            let scale = (&phi.abs() * DVector::from_column_slice(&x).abs()).max() + 1.0;
            let mut dispatched = vec![0.0; sm.padded_len()];
            sm.apply(&x, &gc, &mut dispatched);
            let mut baseline = vec![0.0; sm.padded_len()];
            PanelProduct {
                panels: &sm.panels,
                x: &x,
                gc: &gc,
                y: &mut baseline,
            }
            .with_simd(pulp::Scalar::new());
            for (name, y) in [("dispatched", &dispatched), ("baseline", &baseline)] {
                let err = (0..n).map(|i| (y[i] - want[i]).abs()).fold(0.0, f64::max) / scale;
                assert!(err < 1e-14, "{name}, n = {n}: {err:e}");
            }
        }
    }
}
