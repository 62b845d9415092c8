//! The closed-loop equations of the controlled microgrid and their integration.
//!
//! * [`equations`] — the linear error system that the designer certifies.
//! * this module — the same closed loop in absolute coordinates, as the FMU simulates it:
//!   ZIP loads and disturbances from the inputs, the three control layers with their switches,
//!   the tunable parameters, and exact stepping over a communication step.
//!
//! Absolute-coordinate equations (paper Eqs. (1)–(5), (7), (9), (12)), per DG i:
//!
//! ```text
//!   C_ti V_i'  = I_ti − I_Li(V_i) − Σ_l B_il I_l + w_vi
//!   L_ti I_ti' = −V_i − R_ti I_ti + u_i + w_ci
//!        v_i'  = V_i − V_ri                      (held while layers.local is off)
//!   u_i = s_S u_iS + s_L (kP_i (V_i − V_ri) + kI_i v_i) + s_G Σ_j k_ij (I_tj/I_rated,j − I_ti/I_rated,i)
//!   u_iS = V_ri + R_ti I_rated,i I_s
//!   I_Li(V) = Y_Li V + Ī_Li + P_Li · g(V),  g(V) = 1/V for V ≥ V_th, V/V_th² below
//! ```
//!
//! and per line l: `L_l I_l' = −R_l I_l + Σ_i B_il V_i + w̄_l`. The switches s_S, s_L, s_G are
//! the `layers.*` inputs.

pub mod equations;

use nalgebra::DMatrix;

/// Which control law drives the converters (`control.mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControlMode {
    /// The paper's controller: u = u_S + u_L + u_G.
    #[default]
    Dissipativity,
    /// The droop baseline (issue 5).
    Droop,
}

/// The layer switches (Boolean inputs `layers.*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layers {
    pub steady_state: bool,
    pub local: bool,
    pub distributed: bool,
    pub secondary: bool,
}

impl Default for Layers {
    fn default() -> Self {
        Self {
            steady_state: true,
            local: true,
            distributed: true,
            secondary: false,
        }
    }
}

/// Inputs, held constant over a communication step (zero-order hold). One entry per DG
/// (`load_*`, `w_v`, `w_c`) or per line (`w_line`).
#[derive(Debug, Clone, PartialEq)]
pub struct Inputs {
    /// Constant-impedance load conductance Y_L (S).
    pub load_y: Vec<f64>,
    /// Constant-current load Ī_L (A).
    pub load_i: Vec<f64>,
    /// Constant-power load P_L (W).
    pub load_p: Vec<f64>,
    /// Disturbance current into the filter capacitor w_v (A).
    pub w_v: Vec<f64>,
    /// Disturbance voltage in the converter loop w_c (V).
    pub w_c: Vec<f64>,
    /// Line disturbance voltage w̄ (V).
    pub w_line: Vec<f64>,
    pub layers: Layers,
}

/// Tunable parameters (FMI `parameter`s) the closed loop depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameters {
    /// Reference voltages V_r (V).
    pub v_ref: Vec<f64>,
    /// Local proportional gains kP (V/V).
    pub kp: Vec<f64>,
    /// Local integral gains kI (V/(V·s)).
    pub ki: Vec<f64>,
    /// Consensus gains k_ij (V), zero diagonal.
    pub k: DMatrix<f64>,
    /// Sharing index I_s used in u_S.
    pub i_s: f64,
    pub mode: ControlMode,
    /// Below this voltage a constant-power load draws P·V/V_th² (V).
    pub cpl_v_th: f64,
}

/// The continuous state.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// PCC voltages V_i (V).
    pub v: Vec<f64>,
    /// Converter currents I_ti (A).
    pub i_t: Vec<f64>,
    /// PI integrator states v_i (V·s).
    pub v_int: Vec<f64>,
    /// Line currents I_l (A).
    pub i_line: Vec<f64>,
}

/// What the FMU reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    pub v: Vec<f64>,
    pub i_t: Vec<f64>,
    /// I_t / I_rated.
    pub i_pu: Vec<f64>,
    /// Converter voltage command u_i (V).
    pub u: Vec<f64>,
    pub i_line: Vec<f64>,
    pub v_avg: f64,
    pub i_pu_spread: f64,
}
