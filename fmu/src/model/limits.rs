//! Converter limits: voltage-command saturation, current limiting, and anti-windup.
//!
//! A buck converter fed from `v_in,i` can apply only `0 ≤ u_i ≤ v_in,i`, and its current
//! controller keeps `|I_ti| ≤ i_max,i`. The closed loop of the module documentation
//! ([`super`]) computes an *unlimited command* c_i(x), affine in the state for held
//! parameters and inputs,
//!
//! ```text
//!   c_i(x) = κ_iᵀ x + κ0_i,    κ_i = L_ti A[I_ti, ·] + e_{V_i} + R_ti e_{I_ti},
//!                              κ0_i = L_ti c[I_ti] − w_ci
//! ```
//!
//! read off the converter row of `x' = A x + c` (`L_ti I_ti' = −V_i − R_ti I_ti + c_i + w_ci`),
//! so that whatever the control layers compute (references, local PI, consensus, secondary
//! shifts, droop) is limited the same way. The converter applies u_i^a instead of c_i.
//!
//! # Modes (per DG), and the applied voltage
//!
//! With `u_i^± = V_i ± R_ti i_max,i − w_ci`, the voltage that holds `I_ti = ±i_max,i` at rest:
//!
//! | mode | region | u_i^a | `<DG>.limit` |
//! |---|---|---|---|
//! | free | 0 ≤ c_i ≤ v_in, \|I_ti\| < i_max | c_i | 0 |
//! | above / below | c_i > v_in / c_i < 0 | v_in / 0 | 1 |
//! | high | I_ti = i_max and min(c_i, v_in) > u_i^+ | clamp(u_i^+ − R_ci (I_ti − i_max), 0, v_in) | 2 |
//! | low | I_ti = −i_max and max(c_i, 0) < u_i^− | clamp(u_i^− − R_ci (I_ti + i_max), 0, v_in) | 2 |
//!
//! and in every mode `L_ti I_ti' = −V_i − R_ti I_ti + u_i^a + w_ci`. Current-limited, the
//! DG is a current source: its converter's current loop applies the voltage that holds the
//! limit, `u^a = u^+` at `I_t = i_max` (so `I_t' = 0` there exactly), with a proportional
//! correction `R_ci = L_ti/τ_c − R_ti` (τ_c = [`CURRENT_LOOP_TAU`]) that makes the limit
//! an attracting manifold, `L_t (I_t − i_max)' = −(R_t + R_c)(I_t − i_max)`. When even
//! that voltage is out of [0, v_in] (a bus voltage below −R_t i_max), the limit cannot be
//! held and the clamp says so (sub-modes "high, floor" / "low, ceiling").
//!
//! **Entering and leaving** are decided by continuous (linear) functions of the state, the
//! switching surfaces of the adaptive integrator ([`super::integrate::Hybrid`]):
//! free → high when I_ti reaches i_max (it can only get there with `L I' = c_sat − u^+ > 0`,
//! so `min(c, v_in) > u^+` holds on entry); high → free when `min(c_i, v_in) − u_i^+`
//! falls to 0, i.e. exactly when the free converter would start to lower its current
//! (`L I' = c_sat − u^+ < 0` at `I = i_max`); likewise for low. The saturation of the
//! command has the surfaces `c_i = 0` and `c_i = v_in`. Each mode's field is affine (with
//! linear loads) and continued analytically beyond its surfaces while a substep is
//! integrated in it.
//!
//! # Anti-windup: back-calculation with a designed tracking time, and droop's headroom gate
//!
//! While a limit binds, the command excess `e_i = c_i − u_i^a` is fed back into the
//! integrators that reach c_i (Åström & Hägglund, *Advanced PID Control*, 2006, §3.5,
//! "back-calculation"), with the tracking time constant T_aw,i (the parameter
//! `<DG>.T_aw`, s; its design below):
//!
//! ```text
//!   v_i' = s_L (V_i − V*_ri) − e_i / (β_v,i T_aw,i)         β_v,i = ∂c_i/∂v_i = s_L kI_i      (L1)
//!   z_i' = −s_2 k e_sh,i − (ρ_i − (1/N) Σ_j ρ_j),  ρ_i = e_i / (β_z,i T_aw,i),  β_z,i = ∂c_i/∂z_i   (L2)
//! ```
//!
//! (a term is absent where its β is 0 or the state has no dynamics: layer off, the other
//! control mode). Each term moves c_i towards u_i^a at the rate 1/T_aw. Droop's common
//! restoration integrator runs in proportion to the DGs' remaining current headroom,
//!
//! ```text
//!   δ' = s_G k_avg (V_nom − V_avg) · (1/N) Σ_i φ_i,   φ_i = clamp((i_max,i − |I_ti|) / (ε_b i_max,i), 0, 1)
//! ```
//!
//! (ε_b = [`HEADROOM_BAND`]; φ_i = 1 below `(1 − ε_b) i_max`, falls linearly to 0 at the
//! limit): the shared reference rises only while some converter can still deliver more
//! current.
//!
//! ## The tracking time, designed ([`crate::design::limits::default_tracking`])
//!
//! T_aw decides how far the command stands above what a current-limited converter applies,
//! and with it how long the converter stays limited once the overload ends.
//!
//! *At rest in the limit.* In mode high the current is held at i_max and u^a = u^+ = V +
//! R_t i_max − w_c, so e = c − u^+. The local layer gives c the V-coefficient kP (u_S's
//! V*_r does not depend on V), and by (L1) kI v' = kI (V − V*_r) − e/T_aw, so
//!
//! ```text
//!   e' = −e / T_aw + kI (V − V*_r) + (kP − 1) V' + r(t)                                    (L3)
//! ```
//!
//! (r: the rest of c' — the neighbours' currents through the consensus, the secondary
//! shift — small while the neighbours are limited too). Held in the limit (V' = 0, r = 0):
//!
//! ```text
//!   e_0 = T_aw kI (V − V*_r) = T_aw |kI| (V*_r − V)       (kI < 0; V sags below V*_r)       (L4)
//! ```
//!
//! *After the overload.* When the load falls below what i_max feeds, the limited converter
//! charges C_t: V' ≈ ΔI/C_t > 0, and by (L3) e falls at |1 − kP| V' (the command falls with
//! kP < 0 as V rises, the holding voltage u^+ rises with V), against which −e/T_aw and
//! kI (V − V*_r) are small while it lasts. The converter stays limited until e = 0 (its exit
//! surface c = u^+), i.e. while the voltage rises by
//!
//! ```text
//!   ΔV_exit = e_0 / |1 − kP| = (T_aw |kI| / |1 − kP|) · (V*_r − V)                        (L5)
//! ```
//!
//! and all that while it feeds i_max into the lighter load: ΔV_exit adds to the voltage
//! overshoot, on top of what the converters' own limits allow. After the exit the command
//! falls below 0 and the converter applies u = 0, the least a buck converter can: its
//! current falls at `L_t I_t' = −V − R_t I_t`, and no anti-windup makes it fall faster
//! (ideal converters apply tens of volts *below* 0 there).
//!
//! *The rule.* Asking the anti-windup to add at most a fraction ε of the overload's sag,
//!
//! ```text
//!   T_aw,i = ε |1 − kP_i| / |kI_i|,     ε = AW_EXIT_FRACTION = 0.05,     clamped to [τ_c, 1 s]   (L6)
//! ```
//!
//! (L5) assumes the exit is fast against T_aw: t_exit = ΔV_exit C_t / ΔI, on paper-4dg
//! 0.05 · 2.5 V · 2.2 mF / 12 A ≈ 23 µs against T_aw ≈ 0.85 ms. The floor τ_c
//! ([`CURRENT_LOOP_TAU`], [`TRACKING_TAU_MIN`]) is the averaged model's current-loop time:
//! a controller state of the converter is not made faster than the model's fastest
//! converter dynamics. The ceiling [`TRACKING_TAU_MAX`] = 1 s covers kI → 0 (and with
//! kI = 0, β_v = 0: no tracking of v at all). A design may carry its own T_aw
//! (`limits.anti_windup.t_aw`, [`crate::design::AntiWindup`]); they are the parameters'
//! start values instead of (L6).
//!
//! *What it leaves.* By (L4) the integral part rests η P below the applied voltage, with
//! P = kP (V − V*_r) the proportional part and η = T_aw |kI/kP| = ε |1 − kP|/|kP| ≈ ε: once
//! the converter leaves its limit with V still below V*_r, the PI recovers from that
//! voltage error as from any other (the integral fills in while V < V*_r). A rule of thumb
//! before, T_t = |kP/kI| / 2 (η = 1/2), made the voltage climb half the sag before the exit:
//! after the beyond-rating release 4.45 V above V_r on paper-4dg against 3.64 V with (L6),
//! and 3.55 V with T_aw → 0 (u = 0 on every converter from the first step after the release
//! to the peak): the floor the converters' limits leave, which (L6) reaches within ε.
//!
//! ## Why back-calculation, not conditional integration
//!
//! Conditional integration (freezing an integrator while a limit binds) holds the integral
//! where the overload found it, so the command stands P_0 (η = 1) above the holding voltage:
//! the worst exit delay of (L5). Besides:
//!
//! * The field stays **continuous** across every surface by which a mode is *left*: e_i = 0
//!   on `c = 0`, `c = v_in` and on the exits of the current limit (`c_sat = u^±` there), and
//!   φ is continuous, so the vector fields on both sides agree and no Filippov sliding
//!   motion can arise. A frozen integrator makes the field jump at the exit, and wherever
//!   the integrator alone would push the command back into the limit (a slow load ramp
//!   through the limit) the state slides along the surface: an event-located integrator
//!   chatters there. The only jump left is at the *entry* of the current limit, where the
//!   constraint catches the state; it is left again only through the continuous exit.
//!   (Where a limit could not be held — "high, floor", "low, ceiling" — the exit may come
//!   with the current still beyond the limit; the free converter then brings it back, and
//!   the stepper keeps the free mode while it returns: integrate.rs.)
//! * The states stay **bounded** whatever the overload: the tracking term balances the
//!   integrand at the finite excess (L4), and δ stops when every current is at its limit.
//! * The secondary layer's tracking is **zero-sum** (ρ minus its mean), so Σ z_i stays
//!   invariant and the mean reference is the same after an overload as before it (a
//!   tracking of z_i alone would leave a permanent offset, since nothing restores Σ z).
//!   The limited DG's z_i is pulled down, its neighbours' up: the others take over.
//! * δ is **not** tracked: with every DG current-limited, the tracking of its command
//!   excess would pull the common reference down to the sagging voltages, and after the
//!   overload the restoration would have to climb back at its own slow rate (k_avg); the
//!   headroom gate keeps δ where the last free converter left it.
//!
//! The model is a piecewise-smooth ODE (affine in each mode with linear loads, but for δ's
//! gate, which is bilinear in the band; its kinks at `|I_t| = (1 − ε) i_max` are located
//! like the others), Lipschitz within each mode, no algebraic loop (u^a is an explicit
//! function of the state), and the mode is a function of the state alone
//! ([`LimitModel::modes`]), so a restored FMU state continues bit for bit. With every DG
//! free (and, in droop mode, clear of the band) the field is exactly the unlimited one. A
//! start value beyond the current limit is cut to it at the start of a step
//! ([`Converters::project`]).
//!
//! May use: the parent's types, [`super::equations`] (state indices), [`super::closed_loop`]
//! (plant data), [`super::integrate`] (the surface type, in the child module `surfaces`:
//! the switching surfaces and the mode changes across them).

mod surfaces;

use super::closed_loop::Plant;
use super::equations::{command_row, int_index, it_index, v_index};
use super::{ModelError, Parameters};
use crate::design::Design;
use crate::microgrid::Microgrid;
use nalgebra::{DMatrix, DVector};

/// Time constant τ_c of the converters' current loop at the current limit (s): the limit
/// attracts with `(I_t − i_max)' = −(I_t − i_max)/τ_c`.
pub const CURRENT_LOOP_TAU: f64 = 5e-4;

pub use crate::design::limits::{AW_EXIT_FRACTION, TRACKING_TAU_MAX, TRACKING_TAU_MIN};

// the rule's floor is the current loop's time (L6)
const _: () = assert!(TRACKING_TAU_MIN == CURRENT_LOOP_TAU);

/// Width ε of the current-headroom band (fraction of i_max) over which droop's common
/// restoration δ stops: see the module documentation.
pub const HEADROOM_BAND: f64 = 0.05;

/// Relative event tolerance of the limit surfaces (of v_in for voltages, i_max for currents).
const EVENT_TOL: f64 = 1e-9;

/// The converters' limits and their anti-windup (parameters `limits.enabled`,
/// `<DG>.v_in`, `<DG>.i_max`, `<DG>.T_aw`).
#[derive(Debug, Clone, PartialEq)]
pub struct ConverterLimits {
    /// false: ideal converters (u and I_t unbounded, the paper's model).
    pub enabled: bool,
    /// Converter input voltages v_in,i (V): 0 ≤ u_i ≤ v_in,i.
    pub v_in: Vec<f64>,
    /// Converter current limits i_max,i (A): |I_ti| ≤ i_max,i.
    pub i_max: Vec<f64>,
    /// The back-calculation's tracking time constants T_aw,i (s, > 0; (L1), (L2)).
    pub t_aw: Vec<f64>,
}

impl ConverterLimits {
    /// Enabled, with the microgrid file's `v_in`, `i_max` (or FORMAT.md's defaults) and the
    /// tracking time constants `t_aw` (s, one per DG).
    pub fn from_microgrid(m: &Microgrid, t_aw: Vec<f64>) -> ConverterLimits {
        ConverterLimits {
            enabled: true,
            v_in: (0..m.n_dgs()).map(|i| m.v_in(i)).collect(),
            i_max: (0..m.n_dgs()).map(|i| m.i_max(i)).collect(),
            t_aw,
        }
    }

    /// The design's limits: the microgrid's, with the design's anti-windup
    /// (`limits.anti_windup.t_aw`) or else the rule (L6) at the design's local gains
    /// ([`Design::anti_windup_tracking`]).
    pub fn from_design(d: &Design) -> ConverterLimits {
        Self::from_microgrid(&d.microgrid, d.anti_windup_tracking())
    }

    /// Refuse non-finite or non-positive limits, naming `<DG>.v_in` / `<DG>.i_max` /
    /// `<DG>.T_aw`.
    pub(crate) fn check(&self, dg_ids: &[String]) -> Result<(), ModelError> {
        for (name, values) in [
            ("v_in", &self.v_in),
            ("i_max", &self.i_max),
            ("T_aw", &self.t_aw),
        ] {
            if values.len() != dg_ids.len() {
                return Err(ModelError::BadLength {
                    name: name.to_string(),
                    expected: dg_ids.len(),
                    got: values.len(),
                });
            }
            for (id, &value) in dg_ids.iter().zip(values) {
                if !(value.is_finite() && value > 0.0) {
                    return Err(ModelError::OutOfRange {
                        name: format!("{id}.{name}"),
                        rule: "must be finite and > 0".to_string(),
                        value,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Is some |I_ti| of state x beyond its limit (more than the event tolerance)?
pub(crate) fn beyond_current_limit(limits: &ConverterLimits, x: &[f64]) -> bool {
    limits
        .i_max
        .iter()
        .enumerate()
        .any(|(i, &i_max)| x[it_index(i)].abs() > i_max * (1.0 + EVENT_TOL))
}

/// Turn the unlimited commands `u` at state x into the applied voltages and write each DG's
/// `<DG>.limit` code into `codes` ([`Converters::mode_of`]). A DG whose current is clear of
/// its limit is free or saturated by its command alone, so the converter data are built
/// only when some current is at a limit.
pub(crate) fn apply_limits(
    plant: &Plant,
    p: &Parameters,
    w_c: &[f64],
    x: &[f64],
    u: &mut [f64],
    codes: &mut [i32],
) {
    let mut conv: Option<Converters> = None;
    for (i, (ui, code)) in u.iter_mut().zip(codes.iter_mut()).enumerate() {
        let (v_in, i_max) = (p.limits.v_in[i], p.limits.i_max[i]);
        let mode = if x[it_index(i)].abs() < i_max * (1.0 - EVENT_TOL) {
            saturation(*ui, v_in)
        } else {
            conv.get_or_insert_with(|| Converters::new(plant, p, w_c))
                .mode_of(i, *ui, x)
        };
        *ui = match mode {
            DgMode::Free => *ui,
            DgMode::Above => v_in,
            DgMode::Below => 0.0,
            _ => conv
                .get_or_insert_with(|| Converters::new(plant, p, w_c))
                .applied(i, mode, *ui, x),
        };
        *code = mode.code();
    }
}

/// The limit mode of one DG (see the module documentation's table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum DgMode {
    Free,
    Above,
    Below,
    High,
    /// Current-limited at +i_max, the holding voltage below 0: u^a = 0.
    HighFloor,
    Low,
    /// Current-limited at −i_max, the holding voltage above v_in: u^a = v_in.
    LowCeiling,
}

impl DgMode {
    /// The `<DG>.limit` output: 0 free, 1 voltage command saturated, 2 current-limited.
    pub fn code(self) -> i32 {
        match self {
            DgMode::Free => 0,
            DgMode::Above | DgMode::Below => 1,
            DgMode::High | DgMode::HighFloor | DgMode::Low | DgMode::LowCeiling => 2,
        }
    }

    fn current_limited(self) -> bool {
        self.code() == 2
    }
}

/// Where DG i's current is relative to the headroom band of droop's δ gate:
/// `|I_ti| ≤ (1 − ε) i_max` (`Clear`), or above / below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Band {
    Clear,
    Top,
    Bottom,
}

/// The limit modes of all DGs, and (only when droop's δ has dynamics) their bands.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LimitMode {
    pub dg: Vec<DgMode>,
    pub band: Vec<Band>,
}

/// The command rows κ_i (sparse, exact zeros dropped) of `x' = A x + c`: see the module
/// documentation ([`super::equations::command_row`], with the simulated plant's R_t, L_t,
/// read through [`plant_rl`] only).
pub(crate) fn command_rows(
    plant: &Plant,
    p: &Parameters,
    a: &DMatrix<f64>,
) -> Vec<Vec<(usize, f64)>> {
    (0..plant.n)
        .map(|i| {
            let (r_t, l_t) = plant_rl(p, i);
            command_row(a, i, r_t, l_t)
        })
        .collect()
}

/// (R_ti, L_ti) of DG i, the simulated plant's (`Parameters::plant`): the one place the
/// limit model reads plant data.
fn plant_rl(p: &Parameters, i: usize) -> (f64, f64) {
    (p.plant.r_t[i], p.plant.l_t[i])
}

/// A sparse linear function `Σ a_j x_j` evaluated at x.
fn dot(row: &[(usize, f64)], x: &[f64]) -> f64 {
    let mut s = 0.0;
    for &(j, a) in row {
        s += a * x[j];
    }
    s
}

/// The per-DG data of the limits for one (parameters, inputs) pair: enough for the modes
/// and the applied voltages given the commands.
#[derive(Debug, Clone)]
pub(crate) struct Converters {
    v_in: Vec<f64>,
    i_max: Vec<f64>,
    r_t: Vec<f64>,
    l_t: Vec<f64>,
    /// R_ci of the current loop at the limit (Ω).
    r_c: Vec<f64>,
    w_c: Vec<f64>,
}

impl Converters {
    pub fn new(plant: &Plant, p: &Parameters, w_c: &[f64]) -> Converters {
        let (r_t, l_t): (Vec<f64>, Vec<f64>) = (0..plant.n).map(|i| plant_rl(p, i)).unzip();
        Converters {
            v_in: p.limits.v_in.clone(),
            i_max: p.limits.i_max.clone(),
            r_c: r_t
                .iter()
                .zip(&l_t)
                .map(|(r, l)| (l / CURRENT_LOOP_TAU - r).max(0.0))
                .collect(),
            r_t,
            l_t,
            w_c: w_c.to_vec(),
        }
    }

    /// u^± of DG i at x.
    fn holding(&self, i: usize, x: &[f64], sign: f64) -> f64 {
        x[v_index(i)] + sign * self.r_t[i] * self.i_max[i] - self.w_c[i]
    }

    /// The mode of DG i at x with unlimited command c, a function of the state (see the
    /// module documentation): current-limited where I_t is at its limit (within the event
    /// tolerance) and the converter would push it further; else the command's saturation.
    pub fn mode_of(&self, i: usize, c: f64, x: &[f64]) -> DgMode {
        let (v_in, i_max) = (self.v_in[i], self.i_max[i]);
        let current = x[it_index(i)];
        let tol = EVENT_TOL * i_max;
        if current >= i_max - tol && c.min(v_in) > self.holding(i, x, 1.0) {
            let floor = self.holding(i, x, 1.0) - self.r_c[i] * (current - i_max);
            return if floor < 0.0 {
                DgMode::HighFloor
            } else {
                DgMode::High
            };
        }
        if current <= -i_max + tol && c.max(0.0) < self.holding(i, x, -1.0) {
            let ceiling = self.holding(i, x, -1.0) - self.r_c[i] * (current + i_max);
            return if ceiling > v_in {
                DgMode::LowCeiling
            } else {
                DgMode::Low
            };
        }
        saturation(c, v_in)
    }

    /// Cut every |I_ti| beyond its limit back to it (commands `c`), except where the
    /// converter is rightly beyond it: current-limited with the holding voltage out of
    /// [0, v_in] ("high, floor" / "low, ceiling"). Only a start value (or such a bus
    /// voltage) puts a state there; the converters' current loops act much faster than
    /// the model's time scales.
    pub fn project(&self, c: &[f64], x: &mut [f64]) {
        for (i, &ci) in c.iter().enumerate() {
            let it = it_index(i);
            let i_max = self.i_max[i];
            if x[it] > i_max * (1.0 + EVENT_TOL) {
                if self.mode_of(i, ci, x) != DgMode::HighFloor {
                    x[it] = i_max;
                }
            } else if x[it] < -i_max * (1.0 + EVENT_TOL)
                && self.mode_of(i, ci, x) != DgMode::LowCeiling
            {
                x[it] = -i_max;
            }
        }
    }

    /// The applied voltage u^a of DG i in `mode`, with command c, at x.
    pub fn applied(&self, i: usize, mode: DgMode, c: f64, x: &[f64]) -> f64 {
        let v_in = self.v_in[i];
        match mode {
            DgMode::Free => c,
            DgMode::Above => v_in,
            DgMode::Below => 0.0,
            DgMode::High | DgMode::HighFloor => {
                let d = x[it_index(i)] - self.i_max[i];
                (self.holding(i, x, 1.0) - self.r_c[i] * d).clamp(0.0, v_in)
            }
            DgMode::Low | DgMode::LowCeiling => {
                let d = x[it_index(i)] + self.i_max[i];
                (self.holding(i, x, -1.0) - self.r_c[i] * d).clamp(0.0, v_in)
            }
        }
    }
}

/// The free mode's saturation of command c.
fn saturation(c: f64, v_in: f64) -> DgMode {
    if c > v_in {
        DgMode::Above
    } else if c < 0.0 {
        DgMode::Below
    } else {
        DgMode::Free
    }
}

/// The offsets b_m of the free region's bounds `g_m(x) = r_mᵀ x + b_m ≥ 0`, four per DG in
/// the order (c ≥ 0, v_in − c ≥ 0, i_max − I ≥ 0, I + i_max ≥ 0) (the rows are ±κ_i,
/// ±e_{I_ti}; see [`super::margin`]), for the constant term `c` of `x' = A x + c`, written
/// into `out` (its allocation reused).
///
/// With droop's δ gate (`gate`) the free region ends at the headroom band,
/// `|I_ti| ≤ (1 − ε) i_max`, where the field stops being the unlimited one.
pub(crate) fn free_offsets(
    plant: &Plant,
    p: &Parameters,
    w_c: &[f64],
    c: &DVector<f64>,
    gate: bool,
    out: &mut Vec<f64>,
) {
    let reach = if gate { 1.0 - HEADROOM_BAND } else { 1.0 };
    out.clear();
    for i in 0..plant.n {
        let k0 = plant_rl(p, i).1 * c[it_index(i)] - w_c[i];
        let (v_in, i_max) = (p.limits.v_in[i], reach * p.limits.i_max[i]);
        out.extend_from_slice(&[k0, v_in - k0, i_max, i_max]);
    }
}

/// The limits of one (parameters, inputs) pair, in the state coordinates: everything the
/// modes, their fields and their surfaces need.
#[derive(Debug, Clone)]
pub(crate) struct LimitModel {
    n: usize,
    conv: Converters,
    /// κ_i and κ0_i: c_i(x) = κ_iᵀ x + κ0_i.
    command: Vec<Vec<(usize, f64)>>,
    command0: Vec<f64>,
    /// Back-calculation gains 1/(β T_aw) per DG (0: no tracking) for v_i and z_i.
    track_v: Vec<f64>,
    track_z: Vec<f64>,
    /// Indices of z_1 and δ in the state vector.
    z0: usize,
    delta: usize,
    /// δ has dynamics (droop mode, restoration on): its rate is gated by the headroom.
    gate: bool,
}

impl LimitModel {
    /// The limits for `x' = A x + c` of (p, u) (`w_c` the inputs' converter disturbances).
    pub fn new(
        plant: &Plant,
        p: &Parameters,
        w_c: &[f64],
        a: &DMatrix<f64>,
        c: &DVector<f64>,
    ) -> LimitModel {
        let n = plant.n;
        let command = command_rows(plant, p, a);
        let (z0, delta) = (plant.iz(0), plant.idelta());
        let has_dynamics = |row: usize| a.row(row).iter().any(|&v| v != 0.0);
        let coefficient = |i: usize, j: usize| {
            command[i]
                .iter()
                .find(|(k, _)| *k == j)
                .map_or(0.0, |&(_, v)| v)
        };
        let (mut track_v, mut track_z) = (vec![0.0; n], vec![0.0; n]);
        for i in 0..n {
            let t_t = p.limits.t_aw[i];
            let gain = |beta: f64, dynamic: bool| {
                if beta != 0.0 && dynamic {
                    1.0 / (beta * t_t)
                } else {
                    0.0
                }
            };
            track_v[i] = gain(coefficient(i, int_index(i)), has_dynamics(int_index(i)));
            track_z[i] = gain(coefficient(i, z0 + i), has_dynamics(z0 + i));
        }
        LimitModel {
            n,
            conv: Converters::new(plant, p, w_c),
            command0: (0..n)
                .map(|i| plant_rl(p, i).1 * c[it_index(i)] - w_c[i])
                .collect(),
            command,
            track_v,
            track_z,
            z0,
            delta,
            gate: has_dynamics(delta),
        }
    }

    /// The unlimited command c_i(x).
    fn command(&self, i: usize, x: &[f64]) -> f64 {
        dot(&self.command[i], x) + self.command0[i]
    }

    /// The band of DG i's current (δ gate).
    fn band_of(&self, i: usize, x: &[f64]) -> Band {
        let edge = (1.0 - HEADROOM_BAND) * self.conv.i_max[i];
        let current = x[it_index(i)];
        if current > edge {
            Band::Top
        } else if current < -edge {
            Band::Bottom
        } else {
            Band::Clear
        }
    }

    /// The mode of every DG at x ([`Converters::mode_of`]) and, with the δ gate, its band.
    pub fn modes(&self, x: &[f64]) -> LimitMode {
        LimitMode {
            dg: (0..self.n)
                .map(|i| self.conv.mode_of(i, self.command(i, x), x))
                .collect(),
            band: if self.gate {
                (0..self.n).map(|i| self.band_of(i, x)).collect()
            } else {
                Vec::new()
            },
        }
    }

    /// Turn the unlimited field `dx = A x + c (+ loads)` into the limited one in `mode`:
    /// the converter rows of the DGs that are not free, the back-calculation terms and δ's
    /// headroom gate. Leaves dx untouched when every DG is free and clear of the band.
    /// `scratch` has length N.
    pub fn limit_field(&self, x: &[f64], mode: &LimitMode, scratch: &mut [f64], dx: &mut [f64]) {
        let free = mode.dg.iter().all(|&m| m == DgMode::Free);
        if free && mode.band.iter().all(|&b| b == Band::Clear) {
            return;
        }
        let conv = &self.conv;
        let (mut rho_sum, mut any_rho) = (0.0, false);
        for (i, &dg_mode) in mode.dg.iter().enumerate() {
            scratch[i] = 0.0; // ρ_i
            if dg_mode == DgMode::Free {
                continue;
            }
            let ci = self.command(i, x);
            let ua = conv.applied(i, dg_mode, ci, x);
            let it = it_index(i);
            dx[it] = if dg_mode.current_limited() {
                // (u^a − u^±) − R_t (I_t ∓ i_max): exactly 0 on the limit
                let sign = if matches!(dg_mode, DgMode::High | DgMode::HighFloor) {
                    1.0
                } else {
                    -1.0
                };
                let d = x[it] - sign * conv.i_max[i];
                ((ua - conv.holding(i, x, sign)) - conv.r_t[i] * d) / conv.l_t[i]
            } else {
                (ua - x[v_index(i)] - conv.r_t[i] * x[it] + conv.w_c[i]) / conv.l_t[i]
            };
            let excess = ci - ua;
            dx[int_index(i)] -= self.track_v[i] * excess;
            let rho = self.track_z[i] * excess;
            any_rho |= rho != 0.0;
            rho_sum += rho;
            scratch[i] = rho;
        }
        if any_rho {
            let mean = rho_sum / self.n as f64;
            for (j, rho) in scratch.iter().enumerate().take(self.n) {
                dx[self.z0 + j] -= rho - mean;
            }
        }
        if !mode.band.is_empty() {
            // δ' · (1/N) Σ φ_i: φ_i = 1 clear of the band, (i_max ∓ I)/(ε i_max) in it
            let phi: f64 = mode
                .band
                .iter()
                .enumerate()
                .map(|(i, band)| {
                    let i_max = conv.i_max[i];
                    let current = x[it_index(i)];
                    match band {
                        Band::Clear => 1.0,
                        Band::Top => (i_max - current) / (HEADROOM_BAND * i_max),
                        Band::Bottom => (i_max + current) / (HEADROOM_BAND * i_max),
                    }
                })
                .sum();
            dx[self.delta] *= phi / self.n as f64;
        }
    }
}
