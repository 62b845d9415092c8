//! The error system *with* the converter limits: what a designer needs to certify the loop
//! when a limit binds (the FMU's limited model of `model/limits.rs`, in the coordinates of
//! [`super::error_system_with_loads`]).
//!
//! The paper's controller with the design's gains, every layer on but the secondary one
//! (as [`super::error_system`]), about the design's equilibrium x_E (V_r, I_tE, v = 0,
//! Ī_E). The unlimited command is affine in the error state,
//!
//! ```text
//!   c_i = u_S,i + K_i x̃,      K_i = L_ti A[Ĩ_ti, ·] + e_{Ṽ_i} + R_ti e_{Ĩ_ti}               (S1)
//! ```
//!
//! (read off the converter row `L_ti Ĩ_ti' = −Ṽ_i − R_ti Ĩ_ti + (c_i − u_S,i) + w_ci`; at
//! x_E the command is the steady-state input u_S,i). The converter applies u^a_i instead,
//! and the excess `ψ_i = c_i − u^a_i` (0 while the DG is free) enters twice — the converter
//! row loses it, the back-calculation feeds it into the integrator:
//!
//! ```text
//!   x̃' = A x̃ + E w + (B_aw − B_u) ψ,    B_u = Σ_i e_{Ĩ_ti} e_iᵀ / L_ti,
//!                                      B_aw = −Σ_i e_{ṽ_i} e_iᵀ / (kI_i T_aw,i)           (S2)
//! ```
//!
//! (a column of B_aw is 0 where kI_i = 0). ψ_i is, per converter mode ([`ConverterMode`]):
//!
//! ```text
//!   free        ψ = 0                        (0 ≤ c ≤ v_in, |I_t| < i_max)
//!   floor       ψ = c                        (u^a = 0: c below 0)
//!   ceiling     ψ = c − v_in                 (u^a = v_in: c above v_in)
//!   high / low  ψ = c − clamp(u^± − R_ci (I_ti ∓ i_max), 0, v_in),
//!               u^± = V_i ± R_ti i_max − w_ci                                              (S3)
//! ```
//!
//! so with the command's deviation `c̃ = K x̃` the voltage saturation is the dead zone
//! `ψ = c̃ − sat(c̃)` of the bounds `c̃ ∈ [−u_S, v_in − u_S]` ([`SaturatedLoop::command_bounds`],
//! a sector-[0, 1] nonlinearity of K x̃), and the current limit is the state constraint
//! `Ĩ_t ∈ [−i_max − I_tE, i_max − I_tE]` ([`SaturatedLoop::current_bounds`]) held by the
//! converter's current loop, `L_t (I_t ∓ i_max)' = −(R_t + R_c)(I_t ∓ i_max)` with R_c =
//! L_t/τ_c − R_t (limits.rs). Which mode a DG is in, and when it changes, is limits.rs's
//! (the mode is a function of the state there, [`SaturatedLoop::mode_of`] here).
//!
//! May use: the parent's error system, [`crate::microgrid`], [`crate::design`] (the gains,
//! the equilibrium, the anti-windup), the limits' constants.

use super::{error_system_with_loads, int_index, it_index, v_index, ErrorSystem, Gains};
use crate::design::Design;
use crate::model::{ConverterLimits, CURRENT_LOOP_TAU};
use nalgebra::{DMatrix, DVector};

/// A converter's mode with its limits ((S3); `<DG>.limit` 0, 1, 1, 2, 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConverterMode {
    /// u^a = c.
    Free,
    /// u^a = 0 (the command below 0).
    Floor,
    /// u^a = v_in (the command above v_in).
    Ceiling,
    /// Current-limited at +i_max.
    High,
    /// Current-limited at −i_max.
    Low,
}

/// The limited error system (S1)–(S3) of one design.
#[derive(Debug, Clone)]
#[allow(non_snake_case)]
pub struct SaturatedLoop {
    /// The unlimited error system `x̃' = A x̃ + E w` (where no limit binds).
    pub linear: ErrorSystem,
    /// K (N × n): `c_i − u_S,i = (K x̃)_i`.
    pub command: DMatrix<f64>,
    /// u_S,i: the command at the equilibrium (V).
    pub command_eq: Vec<f64>,
    /// B_u (n × N) of (S2).
    pub input: DMatrix<f64>,
    /// B_aw (n × N) of (S2): how the excess feeds the integrators.
    pub anti_windup: DMatrix<f64>,
    /// Per DG `[−u_S, v_in − u_S]` (V): the command deviation's range without saturation.
    pub command_bounds: Vec<[f64; 2]>,
    /// Per DG `[−i_max − I_tE, i_max − I_tE]` (A): the current deviation's range.
    pub current_bounds: Vec<[f64; 2]>,
    /// Per DG: v_in, i_max, R_t, R_c, and the equilibrium's V_r and I_tE.
    pub v_in: Vec<f64>,
    pub i_max: Vec<f64>,
    pub r_t: Vec<f64>,
    pub r_c: Vec<f64>,
    pub v_ref: Vec<f64>,
    pub i_eq: Vec<f64>,
}

/// The command row K_i of (S1) from the converter row of a state matrix `a` (sparse, exact
/// zeros dropped): `L_t a[I_ti, ·] + e_{V_i} + R_t e_{I_ti}`. The FMU's limited model reads
/// its commands off its own (absolute) matrix the same way.
pub(crate) fn command_row(a: &DMatrix<f64>, i: usize, r_t: f64, l_t: f64) -> Vec<(usize, f64)> {
    let (iv, it) = (v_index(i), it_index(i));
    (0..a.ncols())
        .filter_map(|j| {
            let mut k = l_t * a[(it, j)];
            if j == iv {
                k += 1.0;
            }
            if j == it {
                k += r_t;
            }
            (k != 0.0).then_some((j, k))
        })
        .collect()
}

impl SaturatedLoop {
    /// The limited error system of `design` at the incremental load conductances `y_load`
    /// (S), with the converters' `limits` (v_in, i_max, T_aw; [`ConverterLimits::from_design`]
    /// gives the design's own).
    pub fn new(design: &Design, y_load: &DVector<f64>, limits: &ConverterLimits) -> SaturatedLoop {
        let m = &design.microgrid;
        let n = m.n_dgs();
        let gains = Gains {
            kp: design.kp(),
            ki: design.ki(),
            kc: design.kc(),
            k: design.k_matrix(),
        };
        let linear = error_system_with_loads(m, y_load, &gains);
        let ns = linear.n_states();
        let mut command = DMatrix::zeros(n, ns);
        let mut input = DMatrix::zeros(ns, n);
        let mut anti_windup = DMatrix::zeros(ns, n);
        for (i, dg) in m.dgs.iter().enumerate() {
            for (j, k) in command_row(&linear.A, i, dg.r_t, dg.l_t) {
                command[(i, j)] = k;
            }
            input[(it_index(i), i)] = 1.0 / dg.l_t;
            let beta = gains.ki[i];
            if beta != 0.0 {
                anti_windup[(int_index(i), i)] = -1.0 / (beta * limits.t_aw[i]);
            }
        }
        let eq = &design.equilibrium;
        SaturatedLoop {
            command,
            command_eq: eq.u_s.clone(),
            input,
            anti_windup,
            command_bounds: (0..n)
                .map(|i| [-eq.u_s[i], limits.v_in[i] - eq.u_s[i]])
                .collect(),
            current_bounds: (0..n)
                .map(|i| [-limits.i_max[i] - eq.i_t[i], limits.i_max[i] - eq.i_t[i]])
                .collect(),
            v_in: limits.v_in.clone(),
            i_max: limits.i_max.clone(),
            r_t: m.dgs.iter().map(|d| d.r_t).collect(),
            r_c: m
                .dgs
                .iter()
                .map(|d| (d.l_t / CURRENT_LOOP_TAU - d.r_t).max(0.0))
                .collect(),
            v_ref: eq.v_ref.clone(),
            i_eq: eq.i_t.clone(),
            linear,
        }
    }

    /// The unlimited command c_i (V) at the error state x̃ (S1).
    pub fn command_at(&self, i: usize, x: &[f64]) -> f64 {
        self.command_eq[i]
            + self
                .command
                .row(i)
                .iter()
                .zip(x)
                .map(|(k, x)| k * x)
                .sum::<f64>()
    }

    /// The applied voltage u^a_i (V) in `mode` at x̃ with the converter disturbance
    /// `w_c` (V) of DG i (S3).
    pub fn applied(&self, i: usize, mode: ConverterMode, x: &[f64], w_c: f64) -> f64 {
        let v = self.v_ref[i] + x[v_index(i)];
        let current = self.i_eq[i] + x[it_index(i)];
        let hold = |sign: f64| {
            let target = sign * self.i_max[i];
            (v + self.r_t[i] * target - w_c - self.r_c[i] * (current - target))
                .clamp(0.0, self.v_in[i])
        };
        match mode {
            ConverterMode::Free => self.command_at(i, x),
            ConverterMode::Floor => 0.0,
            ConverterMode::Ceiling => self.v_in[i],
            ConverterMode::High => hold(1.0),
            ConverterMode::Low => hold(-1.0),
        }
    }

    /// The mode of DG i at x̃ as the FMU decides it from the state (limits.rs): current-
    /// limited where the current is at its limit (within 1e-9 of it) and the saturated
    /// command pushes it further than the holding voltage u^±, else the command's
    /// saturation.
    pub fn mode_of(&self, i: usize, x: &[f64], w_c: f64) -> ConverterMode {
        let c = self.command_at(i, x);
        let v = self.v_ref[i] + x[v_index(i)];
        let current = self.i_eq[i] + x[it_index(i)];
        let (v_in, i_max) = (self.v_in[i], self.i_max[i]);
        let tol = 1e-9 * i_max;
        let hold = |sign: f64| v + sign * self.r_t[i] * i_max - w_c;
        if current >= i_max - tol && c.min(v_in) > hold(1.0) {
            ConverterMode::High
        } else if current <= -i_max + tol && c.max(0.0) < hold(-1.0) {
            ConverterMode::Low
        } else if c > v_in {
            ConverterMode::Ceiling
        } else if c < 0.0 {
            ConverterMode::Floor
        } else {
            ConverterMode::Free
        }
    }

    /// The right-hand side (S2) at x̃, disturbances `w` (the order of [`ErrorSystem`]'s E:
    /// w_v, w_c per DG, then w̄ per line) and converter modes `modes`.
    pub fn field(&self, x: &[f64], w: &[f64], modes: &[ConverterMode]) -> DVector<f64> {
        let xv = DVector::from_column_slice(x);
        let psi = DVector::from_iterator(
            modes.len(),
            modes
                .iter()
                .enumerate()
                .map(|(i, &mode)| self.command_at(i, x) - self.applied(i, mode, x, w[2 * i + 1])),
        );
        &self.linear.A * xv
            + &self.linear.E * DVector::from_column_slice(w)
            + (&self.anti_windup - &self.input) * psi
    }
}
