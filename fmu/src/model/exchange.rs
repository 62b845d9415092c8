//! The sharing layer's exchange of per-unit currents: `comm.period` T and `comm.delay` τ
//! (FMU-INTERFACE.md).
//!
//! DG i's sharing errors (module documentation of [`super`]) use its own per-unit current
//! y_i continuously and, for each neighbour j, ŷ_j: one value per DG, what DG j broadcasts,
//! as the neighbours hold it:
//!
//! ```text
//!   T = 0, τ = 0   continuous:   ŷ_j(t) = y_j(t)
//!   T > 0          sampled:      s_k = t0 + k T, a_k = s_k + τ (k = 0, 1, …)
//!                                ŷ_j(t) = y_j(s_k) for a_k ≤ t < a_{k+1},  y_j(t0) for t < a_0
//!   T = 0, τ > 0   delayed:      ŷ_j(t) = y_j(t − τ),  y_j(t0) for t < t0 + τ
//! ```
//!
//! (t0 the time at which initialization ended). The held values enter the closed loop as
//! an input: `x' = A x + c₀ + B ŷ` with A without the neighbours' terms and
//! `B = ∂c/∂ŷ` ([`Simulator::exchange_matrix`]); the continuous exchange is the
//! simulator's ŷ = y.
//!
//! # Sampled: exact
//!
//! Between two events ŷ is constant, so a communication step `[t, t + h]` is split at the
//! sample and arrival instants inside it and each piece is the simulator's own step with ŷ
//! held (the exact ZOH product, or the adaptive integrator where a constant-power load or a
//! limit needs it): the linear hybrid system is stepped exactly. Event times come from the
//! integer indices, `s_k = t0 + k·T`, never from sums of steps; an event within
//! `ε = 1e-12 · max(1, |t + h|)` of the step end is processed at the step end (a step that
//! ends a hair before a sample takes it, instead of a sliver step after it). At one instant
//! samples come first (they read the state, which does not jump: with τ = 0 a sample
//! arrives as it is taken), then arrivals, in time order. Samples taken and not yet arrived
//! (τ > T: several) wait in a queue. While nothing changes (no event, same step, held
//! inputs) a step is the simulator's held step.
//!
//! # Delayed: method of steps on a grid
//!
//! A grid `g_m = t0 + m δ` with `δ = τ / M`, M ≥ 5 an integer, so that `g_m − τ = g_{m−M}`:
//! y is recorded at every grid point, and on the cell `[g_m, g_{m+1}]`
//!
//! ```text
//!   ŷ(t) = P_{m−M}(θ),  θ = (t − g_m)/δ ∈ [0, 1]
//! ```
//!
//! with `P_k` the degree-5 polynomial through the recorded y at the 6 grid points
//! `g_{k−2} … g_{k+3}` (`g_0 … g_5` for k < 2): all recorded before cell m starts, since
//! M ≥ 5; `P_k ≡ y(t0)` for k < 0. The interpolation error is
//! `|y⁽⁶⁾| δ⁶ · 3.52/720` on a smooth stretch (`max Π_r |θ − p_r| = 3.52` on the middle
//! cell), O(δ²) times the jump of y'' at an input step.
//!
//! Each piece `[a, a + ℓ]` of a cell (split at the grid points and the step ends; ℓ taken
//! as δ or h when within 1e-9 of it, so that aligned grids and steps reuse one exponential)
//! is the simulator's step with ŷ held at its mean `ȳ = (1/ℓ) ∫ ŷ`; when that step was the exact
//! one, the correction
//!
//! ```text
//!   x(a + ℓ) += Σ_{q=0..5} Ψ_q b_q − Ψ_0 ȳ,   Ψ_q = ∫₀^ℓ e^{A(ℓ−r)} B r^q/q! dr,   b_q = ŷ⁽q⁾(a)
//! ```
//!
//! makes it the exact response to the polynomial input (variation of constants with
//! `ŷ(a + r) = Σ_q b_q r^q/q!`; the ZOH step's forced response to ȳ is `Γ B ȳ = Ψ_0 ȳ`).
//! The Ψ_q are the first block row `[Φ, Ψ_0, …, Ψ_5]` of
//! `exp(ℓ [[A, B, 0, …, 0], [0, 0, I, …, 0], …, [0, …, 0, I], [0, …, 0]])` (Van Loan), one
//! exponential per piece length while the inputs are held. An adaptive step keeps the mean:
//! second order in ℓ (local error `−A B ŷ' ℓ³/12`).
//!
//! The grid: `δ_max = min(1e-4 s, 0.2/ρ)` with ρ the spectral radius of the closed loop at
//! the start, rounded down to 1, 2 or 5 × 10^k; `M = max(5, ⌈τ/δ_max⌉)` (at most
//! [`MAX_LAG`]), `δ = τ/M`: a round τ gives a round δ, whose grid points fall on the ends
//! of a round communication step.
//!
//! The exchange's state ([`Exchange`]: held values, queue, next sample index; the grid,
//! the recorded history) is part of the FMU state; [`ExchangeCache`] holds what is derived
//! from it.
//!
//! May use: the parent's types, [`super::expm`], [`Simulator`]'s public stepping.

use super::expm::expm;
use super::{Divergence, Inputs, ModelError, Parameters, Simulator, State, StepStats};
use crate::microgrid::Microgrid;
use nalgebra::{DMatrix, DVector};
use std::collections::VecDeque;

/// The delayed exchange's grid has at most this many cells per delay.
pub const MAX_LAG: u64 = 100_000;
/// The least number of cells per delay (the interpolant's nodes must be recorded).
pub const MIN_LAG: u64 = 5;
/// The largest cell of the delayed exchange's grid (s).
pub const MAX_CELL: f64 = 1e-4;
/// The delayed exchange's cell is at most this over the loop's spectral radius.
pub const CELL_PER_RHO: f64 = 0.2;
/// Degree of the delayed exchange's interpolant, plus 1 (its nodes).
const NODES: usize = 6;

/// `comm.period` and `comm.delay` (s, fixed parameters).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExchangeTiming {
    /// Sampling period T (0: continuous).
    pub period: f64,
    /// Delay τ (0: none).
    pub delay: f64,
}

impl ExchangeTiming {
    /// Refuse a period or delay that is not finite and ≥ 0, by name.
    pub fn check(&self) -> Result<(), ModelError> {
        for (name, value) in [("comm.period", self.period), ("comm.delay", self.delay)] {
            if !value.is_finite() {
                return Err(ModelError::NonFinite {
                    name: name.to_string(),
                    value,
                });
            }
            if value < 0.0 {
                return Err(ModelError::Negative {
                    name: name.to_string(),
                    value,
                });
            }
        }
        Ok(())
    }

    /// True for ŷ = y.
    pub fn is_continuous(&self) -> bool {
        self.period == 0.0 && self.delay == 0.0
    }
}

/// The sampled exchange's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampled {
    /// Samples are taken at t0 + k T.
    pub t0: f64,
    /// ŷ: the last sample received from each DG.
    pub held: Vec<f64>,
    /// Index of the next sample to take.
    pub next: u64,
    /// Samples taken and not yet received, oldest first: indices `next − len … next − 1`.
    pub pending: VecDeque<Vec<f64>>,
}

/// The delayed exchange's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Delayed {
    /// Grid points at t0 + m δ.
    pub t0: f64,
    /// δ (s).
    pub cell: f64,
    /// M = τ/δ.
    pub lag: u64,
    /// Index of the last grid point reached (its y recorded).
    pub grid: u64,
    /// y(t0): ŷ before t0 + τ.
    pub y0: Vec<f64>,
    /// y at the grid points `grid − len + 1 … grid` (len ≤ M + 4), N values each, flat.
    pub history: VecDeque<f64>,
}

/// The state of the exchange (part of the FMU state).
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Exchange {
    /// ŷ = y, or initialization has not ended.
    #[default]
    Continuous,
    Sampled(Sampled),
    Delayed(Delayed),
}

/// What the exchange derives from its state and the inputs (not part of the FMU state):
/// the rated currents, the delayed exchange's correction matrices per piece length (valid
/// while the inputs are held), and whether ŷ changed since the simulator's last step.
#[derive(Debug, Clone)]
pub struct ExchangeCache {
    i_rated: Vec<f64>,
    /// (ℓ bits, `[Ψ_0 … Ψ_5]`), most recent first.
    corrections: Vec<(u64, DMatrix<f64>)>,
    /// ŷ was changed since the simulator's last step: its held step is stale.
    dirty: bool,
    /// The inverse Vandermonde matrices of the interpolant's nodes, per offset o = 0, 1, 2
    /// (nodes at θ = −o … 5 − o).
    vandermonde: [DMatrix<f64>; 3],
}

/// Correction matrices kept per piece length.
const CORRECTIONS: usize = 4;

impl ExchangeCache {
    pub fn new(m: &Microgrid) -> ExchangeCache {
        let vandermonde = std::array::from_fn(|o| {
            let v = DMatrix::from_fn(NODES, NODES, |r, q| {
                ((r as f64) - (o as f64)).powi(q as i32)
            });
            v.try_inverse().expect("distinct nodes")
        });
        ExchangeCache {
            i_rated: m.i_rated().iter().copied().collect(),
            corrections: Vec::new(),
            dirty: true,
            vandermonde,
        }
    }

    /// Forget everything derived from the inputs (they changed) and the held step.
    fn invalidate(&mut self) {
        self.corrections.clear();
        self.dirty = true;
    }

    fn per_unit(&self, state: &State) -> Vec<f64> {
        state
            .i_t
            .iter()
            .zip(&self.i_rated)
            .map(|(i, r)| i / r)
            .collect()
    }
}

/// A piece's length `len`, or the one of `lengths` it is within 1e-9 (relative) of: the
/// difference of two times carries their rounding, and a length that differs from the cell
/// or the step in its last bits would miss the step-matrix caches (an exponential per
/// piece) for nothing.
fn snapped(len: f64, lengths: [f64; 2]) -> f64 {
    lengths
        .into_iter()
        .find(|&l| (len - l).abs() <= 1e-9 * l)
        .unwrap_or(len)
}

/// The event tolerance at time t: an event within it of a step end is at the step end.
fn event_tol(t: f64) -> f64 {
    1e-12 * t.abs().max(1.0)
}

fn add_stats(total: &mut Option<StepStats>, s: StepStats) {
    *total = Some(match *total {
        None => s,
        Some(t) => StepStats {
            substeps: t.substeps + s.substeps,
            rejected: t.rejected + s.rejected,
            exact: t.exact && s.exact,
        },
    });
}

/// What a step of the exchange works on: the simulator, the continuous state, the
/// parameters and inputs (`u.y_hat` is the exchange's), the derived data.
pub struct Stepping<'a> {
    pub w: &'a mut ExchangeCache,
    pub sim: &'a mut Simulator,
    pub state: &'a mut State,
    pub p: &'a Parameters,
    pub u: &'a mut Inputs,
}

impl Stepping<'_> {
    /// One piece of a step: the held step when nothing changed since the simulator's last
    /// (same length, inputs held, ŷ unchanged), else the simulator's full step.
    fn piece(&mut self, len: f64, held: bool) -> Result<StepStats, ModelError> {
        let again = if held && !self.w.dirty {
            self.sim.step_again(self.state, len)
        } else {
            None
        };
        let result = again.unwrap_or_else(|| self.sim.step(self.state, self.p, self.u, len));
        self.w.dirty = result.is_err();
        result
    }

    /// The per-unit currents of the state now.
    fn per_unit(&self) -> Vec<f64> {
        self.w.per_unit(self.state)
    }
}

/// Write ŷ into the inputs (reusing their allocation).
fn set_y_hat(u: &mut Inputs, values: &[f64]) {
    match &mut u.y_hat {
        Some(v) if v.len() == values.len() => v.copy_from_slice(values),
        slot => *slot = Some(values.to_vec()),
    }
}

impl Exchange {
    /// The exchange of `p.exchange` starting at `t0` from `state` (`p`, `u`: the parameters
    /// and inputs then, for the delayed exchange's grid). Continuous when both are 0.
    pub fn start(
        t0: f64,
        state: &State,
        w: &ExchangeCache,
        sim: &Simulator,
        p: &Parameters,
        u: &Inputs,
    ) -> Exchange {
        let timing = &p.exchange;
        if timing.is_continuous() {
            return Exchange::Continuous;
        }
        let y0 = w.per_unit(state);
        if timing.period > 0.0 {
            let mut s = Sampled {
                t0,
                held: y0.clone(),
                next: 0,
                pending: VecDeque::new(),
            };
            s.process(timing, t0, &y0);
            return Exchange::Sampled(s);
        }
        let cell_max = max_cell(sim, p, u);
        let lag = ((timing.delay / cell_max) * (1.0 - 1e-9))
            .ceil()
            .clamp(MIN_LAG as f64, MAX_LAG as f64) as u64;
        Exchange::Delayed(Delayed {
            t0,
            cell: timing.delay / lag as f64,
            lag,
            grid: 0,
            history: y0.iter().copied().collect(),
            y0,
        })
    }

    /// ŷ now (`None`: the continuous exchange, ŷ = y).
    pub fn y_hat(&self, t: f64, w: &ExchangeCache) -> Option<Vec<f64>> {
        match self {
            Exchange::Continuous => None,
            Exchange::Sampled(s) => Some(s.held.clone()),
            Exchange::Delayed(d) => Some(d.polynomial(w).value((t - d.point(d.grid)) / d.cell)),
        }
    }

    /// Advance `s.state` from t to t + h with the inputs held (`s.u.y_hat` is the
    /// exchange's and is left at ŷ(t + h)). `held`: the parameters and inputs are those of
    /// the last successful step (the held step may apply). On error the state, the exchange
    /// and `u.y_hat` are left as they were.
    pub fn step(
        &mut self,
        s: &mut Stepping,
        t: f64,
        h: f64,
        held: bool,
    ) -> Result<StepStats, ModelError> {
        if !held {
            s.w.invalidate();
        }
        if !(h.is_finite() && h > 0.0) {
            return Err(ModelError::BadStep { h });
        }
        let t_end = t + h;
        if let Exchange::Sampled(e) = self {
            if e.next_event(&s.p.exchange) > t_end + event_tol(t_end) {
                // no event in this step: the simulator's step alone
                return s.piece(h, held);
            }
        }
        if let Exchange::Continuous = self {
            return s.piece(h, held);
        }
        let backup = (s.state.clone(), self.clone(), s.u.y_hat.clone());
        let result = match self {
            Exchange::Sampled(e) => e.step(s, t, h, held),
            Exchange::Delayed(d) => d.step(s, t, h),
            Exchange::Continuous => unreachable!("stepped above"),
        };
        if result.is_err() {
            (*s.state, *self, s.u.y_hat) = backup;
            s.w.dirty = true;
        }
        result
    }

    /// Refuse a restored exchange that cannot be one of `timing` on N DGs (the reason).
    pub fn check_restored(&self, timing: &ExchangeTiming, n: usize) -> Result<(), String> {
        match self {
            Exchange::Continuous => Ok(()),
            Exchange::Sampled(s) => {
                if timing.period <= 0.0 {
                    return Err("a sampled exchange with comm.period = 0".to_string());
                }
                if s.held.len() != n || s.pending.iter().any(|v| v.len() != n) {
                    return Err(format!("exchange values not of {n} DGs"));
                }
                if s.next == 0 || s.pending.len() as u64 > s.next {
                    return Err(format!(
                        "{} samples pending of {} taken",
                        s.pending.len(),
                        s.next
                    ));
                }
                Ok(())
            }
            Exchange::Delayed(d) => {
                if !(timing.period == 0.0 && timing.delay > 0.0) {
                    return Err("a delayed exchange with comm.period > 0 or comm.delay = 0".into());
                }
                let points = (d.grid + 1).min(d.lag + 4);
                let grid_ok =
                    (MIN_LAG..=MAX_LAG).contains(&d.lag) && d.cell.is_finite() && d.cell > 0.0;
                if !grid_ok || d.y0.len() != n || d.history.len() as u64 != points * n as u64 {
                    return Err(format!(
                        "a delay grid of {} cells of {} s with {} recorded values at grid point {}",
                        d.lag,
                        d.cell,
                        d.history.len(),
                        d.grid
                    ));
                }
                Ok(())
            }
        }
    }
}

impl Sampled {
    fn sample_time(&self, timing: &ExchangeTiming, k: u64) -> f64 {
        self.t0 + k as f64 * timing.period
    }

    /// Index of the oldest sample not yet received.
    fn oldest(&self) -> u64 {
        self.next - self.pending.len() as u64
    }

    fn arrival_time(&self, timing: &ExchangeTiming, k: u64) -> f64 {
        self.sample_time(timing, k) + timing.delay
    }

    /// The next sample or arrival instant.
    fn next_event(&self, timing: &ExchangeTiming) -> f64 {
        let sample = self.sample_time(timing, self.next);
        match self.pending.front() {
            Some(_) => sample.min(self.arrival_time(timing, self.oldest())),
            None => sample,
        }
    }

    /// Take the samples and deliver the arrivals due at `now` (within the event tolerance),
    /// in time order, samples first at equal times; `y` the per-unit currents now. True when
    /// ŷ changed.
    fn process(&mut self, timing: &ExchangeTiming, now: f64, y: &[f64]) -> bool {
        let due = now + event_tol(now);
        let mut changed = false;
        loop {
            let sample = self.sample_time(timing, self.next);
            let arrival = self
                .pending
                .front()
                .map(|_| self.arrival_time(timing, self.oldest()));
            if sample <= due && arrival.is_none_or(|a| sample <= a) {
                self.pending.push_back(y.to_vec());
                self.next += 1;
            } else if arrival.is_some_and(|a| a <= due) {
                if let Some(v) = self.pending.pop_front() {
                    changed |= v != self.held;
                    self.held = v;
                }
            } else {
                return changed;
            }
        }
    }

    /// The step with events inside it (see [`Exchange::step`]).
    fn step(
        &mut self,
        s: &mut Stepping,
        t: f64,
        h: f64,
        held: bool,
    ) -> Result<StepStats, ModelError> {
        let timing = s.p.exchange;
        let t_end = t + h;
        let tol = event_tol(t_end);
        let mut total = None;
        let mut now = t;
        // after the first piece the simulator's last step had these inputs
        let mut held = held;
        loop {
            let event = self.next_event(&timing);
            let target = if event < t_end - tol { event } else { t_end };
            if target > now {
                add_stats(&mut total, s.piece(target - now, held)?);
                held = true;
            }
            // (an event before the step's start, by the importer's time rounding: at once)
            now = now.max(target);
            if self.process(&timing, now, &s.per_unit()) {
                set_y_hat(s.u, &self.held);
                s.w.dirty = true;
            }
            if now == t_end {
                break;
            }
        }
        Ok(total.unwrap_or(StepStats {
            substeps: 0,
            rejected: 0,
            exact: true,
        }))
    }
}

/// The interpolant of one cell, `P(θ) = Σ_q c_q θ^q`, per DG (`coeffs[q][i]`).
struct Polynomial {
    coeffs: [Vec<f64>; NODES],
}

impl Polynomial {
    fn value(&self, theta: f64) -> Vec<f64> {
        let n = self.coeffs[0].len();
        (0..n)
            .map(|i| {
                self.coeffs
                    .iter()
                    .rev()
                    .fold(0.0, |acc, c| acc * theta + c[i])
            })
            .collect()
    }

    /// The mean over [θ_a, θ_b] (θ_b > θ_a).
    fn mean(&self, a: f64, b: f64) -> Vec<f64> {
        let n = self.coeffs[0].len();
        (0..n)
            .map(|i| {
                let integral: f64 = self
                    .coeffs
                    .iter()
                    .enumerate()
                    .map(|(q, c)| {
                        let e = q as i32 + 1;
                        c[i] * (b.powi(e) - a.powi(e)) / f64::from(e)
                    })
                    .sum();
                integral / (b - a)
            })
            .collect()
    }

    /// The Taylor coefficients in time at θ_a, `b_q = d^q ŷ/dt^q` (δ the cell), q = 0 … 5,
    /// stacked `[b_0; …; b_5]` (6N).
    fn taylor(&self, a: f64, cell: f64) -> DVector<f64> {
        let n = self.coeffs[0].len();
        let mut b = DVector::zeros(NODES * n);
        for q in 0..NODES {
            // d^q/dθ^q of θ^r at a: r!/(r−q)! a^(r−q)
            for i in 0..n {
                let mut s = 0.0;
                for r in q..NODES {
                    let falling: f64 = ((r - q + 1)..=r).map(|x| x as f64).product();
                    s += self.coeffs[r][i] * falling * a.powi((r - q) as i32);
                }
                b[q * n + i] = s / cell.powi(q as i32);
            }
        }
        b
    }
}

impl Delayed {
    fn point(&self, m: u64) -> f64 {
        self.t0 + m as f64 * self.cell
    }

    fn n(&self) -> usize {
        self.y0.len()
    }

    /// Index of the oldest grid point recorded.
    fn first(&self) -> u64 {
        self.grid + 1 - (self.history.len() / self.n()) as u64
    }

    /// y recorded at grid point k (≥ [`Delayed::first`]).
    fn recorded(&self, k: u64, i: usize) -> f64 {
        self.history[(k - self.first()) as usize * self.n() + i]
    }

    /// The interpolant of the cell `grid` (the past cell `grid − M`).
    fn polynomial(&self, w: &ExchangeCache) -> Polynomial {
        let n = self.n();
        let mut coeffs: [Vec<f64>; NODES] = std::array::from_fn(|_| vec![0.0; n]);
        let Some(k) = self.grid.checked_sub(self.lag) else {
            coeffs[0].clone_from(&self.y0);
            return Polynomial { coeffs };
        };
        let first = k.saturating_sub(2);
        let inverse = &w.vandermonde[(k - first) as usize];
        for i in 0..n {
            for (q, c) in coeffs.iter_mut().enumerate() {
                c[i] = (0..NODES)
                    .map(|r| inverse[(q, r)] * self.recorded(first + r as u64, i))
                    .sum();
            }
        }
        Polynomial { coeffs }
    }

    /// Record y at the grid point just reached.
    fn record(&mut self, y: &[f64]) {
        self.grid += 1;
        self.history.extend(y.iter().copied());
        let keep = (self.lag + 4) as usize * self.n();
        while self.history.len() > keep {
            self.history.pop_front();
        }
    }

    /// The step (see [`Exchange::step`]).
    fn step(&mut self, s: &mut Stepping, t: f64, h: f64) -> Result<StepStats, ModelError> {
        let t_end = t + h;
        let tol = event_tol(t_end);
        let mut total = None;
        let mut now = t;
        let mut poly = self.polynomial(s.w);
        loop {
            let start = self.point(self.grid);
            let grid = self.point(self.grid + 1);
            let target = if grid < t_end - tol { grid } else { t_end };
            if target > now {
                let (a, b) = ((now - start) / self.cell, (target - start) / self.cell);
                set_y_hat(s.u, &poly.mean(a, b));
                let len = snapped(target - now, [self.cell, h]);
                let stats = s.sim.step(s.state, s.p, s.u, len)?;
                if stats.exact {
                    self.correct(s, &poly, a, len)?;
                }
                add_stats(&mut total, stats);
            }
            now = now.max(target);
            if now >= grid - tol {
                self.record(&s.per_unit());
                poly = self.polynomial(s.w);
            }
            if now == t_end {
                break;
            }
        }
        s.w.dirty = true;
        let theta = (t_end - self.point(self.grid)) / self.cell;
        set_y_hat(s.u, &poly.value(theta));
        Ok(total.unwrap_or(StepStats {
            substeps: 0,
            rejected: 0,
            exact: true,
        }))
    }

    /// Add `Σ_q Ψ_q b_q − Ψ_0 ȳ` to the state after an exact piece of length ℓ from θ_a
    /// (module documentation); ȳ is `u.y_hat`.
    fn correct(
        &self,
        s: &mut Stepping,
        poly: &Polynomial,
        a: f64,
        len: f64,
    ) -> Result<(), ModelError> {
        let Stepping {
            w,
            sim,
            state,
            p,
            u,
            ..
        } = s;
        if !u.layers.secondary || p.mode != super::ControlMode::Dissipativity {
            return Ok(()); // B = 0
        }
        let n = self.n();
        let bits = len.to_bits();
        let psi = match w.corrections.iter().position(|(k, _)| *k == bits) {
            Some(pos) => {
                let entry = w.corrections.remove(pos);
                w.corrections.insert(0, entry);
                &w.corrections[0].1
            }
            None => {
                let psi = correction_matrices(sim, p, u, len)?;
                w.corrections.insert(0, (bits, psi));
                w.corrections.truncate(CORRECTIONS);
                &w.corrections[0].1
            }
        };
        let mut b = poly.taylor(a, self.cell);
        let mean = u.y_hat.as_deref().unwrap_or(&[]);
        for (i, m) in mean.iter().enumerate().take(n) {
            b[i] -= m;
        }
        let dx = psi * b;
        let mut x = state.to_vec();
        for (xi, d) in x.iter_mut().zip(dx.iter()) {
            *xi += d;
        }
        **state = State::from_slice(state.n_dgs(), state.n_lines(), &x)?;
        Ok(())
    }
}

/// `[Ψ_0 … Ψ_5]` (n × 6N) for a piece of length ℓ (module documentation).
#[allow(non_snake_case)]
fn correction_matrices(
    sim: &Simulator,
    p: &Parameters,
    u: &Inputs,
    len: f64,
) -> Result<DMatrix<f64>, ModelError> {
    let (A, _) = sim.linear_part(p, u)?;
    let B = sim.exchange_matrix(p, u)?;
    let (ns, n) = B.shape();
    let size = ns + NODES * n;
    let mut m = DMatrix::zeros(size, size);
    m.view_mut((0, 0), (ns, ns)).copy_from(&(&A * len));
    m.view_mut((0, ns), (ns, n)).copy_from(&(&B * len));
    for q in 0..NODES - 1 {
        let (r, c) = (ns + q * n, ns + (q + 1) * n);
        m.view_mut((r, c), (n, n)).fill_with_identity();
        m.view_mut((r, c), (n, n)).scale_mut(len);
    }
    let e = expm(&m).ok_or(ModelError::Diverged {
        t: 0.0,
        h: len,
        reason: Divergence::DelayCorrectionOverflow,
    })?;
    Ok(e.view((0, ns), (ns, NODES * n)).into_owned())
}

/// The grid cell bound of the module documentation: min(1e-4 s, 0.2/ρ), rounded down to
/// 1, 2 or 5 × 10^k.
fn max_cell(sim: &Simulator, p: &Parameters, u: &Inputs) -> f64 {
    let continuous = Inputs {
        y_hat: None,
        ..u.clone()
    };
    let rho = sim
        .linear_part(p, &continuous)
        .ok()
        .map(|(a, _)| {
            let eig = a.complex_eigenvalues();
            if eig.iter().all(|z| z.re.is_finite() && z.im.is_finite()) {
                eig.iter().map(|z| z.norm()).fold(0.0, f64::max)
            } else {
                super::expm::one_norm(&a)
            }
        })
        .unwrap_or(0.0);
    let bound = if rho > 0.0 {
        MAX_CELL.min(CELL_PER_RHO / rho)
    } else {
        MAX_CELL
    };
    let decade = 10f64.powf(bound.log10().floor());
    [5.0, 2.0, 1.0]
        .iter()
        .map(|f| f * decade)
        .find(|&c| c <= bound * (1.0 + 1e-12))
        .unwrap_or(decade)
}
