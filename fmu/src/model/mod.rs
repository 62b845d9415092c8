//! The closed-loop equations of the controlled microgrid and their integration.
//!
//! * [`equations`] — the linear error system that the designer certifies.
//! * this module — the same closed loop in absolute coordinates, as the FMU simulates it:
//!   ZIP loads and disturbances from the inputs, the three control layers with their switches,
//!   the secondary sharing layer, the droop baseline, the tunable parameters, and exact
//!   stepping over a communication step ([`Simulator`]);
//! * `limits` — the converters' voltage and current limits and the anti-windup;
//! * `margin` — the certificate that no limit binds within an exact step;
//! * `steady` — its DC operating point, where the FMU starts ([`Simulator::steady_state`]).
//!
//! May use: [`crate::design`], [`crate::microgrid`], its submodules.
//!
//! # The paper's controller (`ControlMode::Dissipativity`)
//!
//! Absolute-coordinate equations (paper Eqs. (1)–(5), (7), (9), (12)), per DG i:
//!
//! ```text
//!   C_ti V_i'  = I_ti − I_Li(V_i) − Σ_l B_il I_l + w_vi
//!   L_ti I_ti' = −V_i − R_ti I_ti + u_i + w_ci
//!        v_i'  = s_L (V_i − V*_ri)                 (held while layers.local is off)
//!   u_i = s_S u_iS + s_L u_iL + s_G Σ_j k_ij (y_j − y_i)
//!   u_iL = kP_i (V_i − V*_ri) + kI_i v_i + kC_i (I_ti − I_tE,i),   I_tE,i = I_rated,i I_s
//!   u_iS = V*_ri + R_ti I_rated,i I_s,      y_i = I_ti / I_rated,i
//!   I_Li(V) = Y_Li V + Ī_Li + P_Li · g(V),  g(V) = 1/V for V ≥ V_th, V/V_th² below
//! ```
//!
//! and per line l: `L_l I_l' = −R_l I_l + Σ_i B_il V_i + w̄_l`. The switches s_S, s_L, s_G
//! ∈ {0, 1} are the `layers.*` inputs; g is continuous at V_th (the parameter `cpl.V_th`).
//!
//! The local layer's current feedback kC_i (Ω, `<DG>.kC`; 0 is the paper's PI) is taken
//! around the design's equilibrium current I_tE,i. Its Jacobian is `kC_i/L_ti` on the
//! diagonal entry of I_ti, the `Gains.kc` entry of [`equations`]; its constant part
//! `−kC_i I_tE,i` is a constant in the I_ti row next to kI_i v_i, so at any equilibrium
//! (v_i' = 0 fixes V_i = V*_ri, I_ti' = 0 fixes u_i) the integrator v_i takes it up and no
//! equilibrium voltage or current moves: only v_i shifts, by `−kC_i (I_ti − I_tE,i)/kI_i`.
//!
//! **Secondary sharing layer** (`layers.secondary`, switch s_2). A PI consensus on
//! the per-unit currents over the sharing network: undirected links {i, j} with an
//! integral gain k_ij = k_ji and a proportional gain kp_ij = kp_ji each (a link's own
//! gains from `secondary.links`, else the block's k, k_p; [`SecondaryGains`]), and a
//! switch σ_ij ∈ {0, 1} per link (the input `comm.<a>.<b>.up`):
//!
//! ```text
//!   e_i   = Σ_j σ_ij k_ij  (y_i − ŷ_j)          (integral error, V/s)
//!   p_i   = Σ_j σ_ij kp_ij (y_i − ŷ_j)          (proportional error, V)
//!   z_i'  = −s_2 e_i                            (held while the layer is off)
//!   V*_ri = V_ri + s_2 (z_i − p_i)              (used everywhere above, u_iS included)
//! ```
//!
//! ŷ_j is DG j's per-unit current as its neighbours hold it ([`exchange`], parameters
//! `comm.period`, `comm.delay`): ŷ = y for the continuous exchange (the default), a
//! sampled-and-held or delayed copy otherwise; DG i's own y_i always enters continuously.
//! With uniform gains k, k_p on a 0/1 graph a, every link up and ŷ = y this is
//! `e_i = k Σ_j a_ij (y_i − y_j)`, `z' = −k e_a`, `V* = V_r + z − k_p e_a`
//! ([`SecondaryGains::uniform`]). A link that is down carries nothing in either direction:
//! the loop is that of the graph without it.
//!
//! Because k is symmetric, with ŷ = y Σ_i e_i = 0 and Σ_i z_i is invariant: starting from
//! z = 0 the mean reference stays Σ V_ri / N. With held values
//! `Σ_i z_i' = −s_2 Σ_i d_i (y_i − ŷ_i)` (d_i = Σ_j σ_ij k_ij), which vanishes whenever the
//! held values are current, in particular at every equilibrium. At an equilibrium with the
//! layer on, z' = 0 forces e = 0 with ŷ = y, i.e. y_i = y_j on every connected component of
//! the links that are up: exact proportional sharing. With s_2 = 1 and every other layer
//! on, at P = 0, this is still an LTI system; with held values it is
//! `x' = A_h x + c₀ + B ŷ` ([`Simulator::exchange_matrix`]), A_h without the neighbours'
//! terms (`A = A_h + B C` with `C x = y`).
//!
//! # The droop baseline (`ControlMode::Droop`)
//!
//! Standard primary I–V droop with a centralised secondary average-voltage restoration, the
//! hierarchical scheme reviewed by Dragičević et al., "DC Microgrids—Part I: A Review of
//! Control Strategies and Stabilization Techniques", IEEE Trans. Power Electron. 31(7),
//! 2016. Droop coefficients d_i ∝ 1/I_rated,i make the droop lines equal in per unit, so
//! the DGs share in proportion to their ratings up to the line voltage drops:
//!
//! ```text
//!   V*_i  = V_nom − d_i I_ti + δ                     (droop reference, V)
//!   u_i   = s_S V*_i + s_L (kP_i (V_i − V*_i) + kI_i v_i + kC_i (I_ti − I_tE,i))
//!   v_i'  = s_L (V_i − V*_i)                         (inner voltage PI, the design's gains)
//!   δ'    = s_G k_avg (V_nom − (1/N) Σ_i V_i)        (secondary, one common shift δ)
//! ```
//!
//! In droop mode `layers.distributed` switches the secondary average-voltage integrator
//! (it is the layer that needs communication), the consensus gains k_ij and
//! `layers.secondary` are unused. Defaults ([`DroopGains::from_microgrid`]):
//! `d_i = ΔV / I_rated,i` with `ΔV = (v_nominal − v_min)/2` (rated current droops by half
//! the admissible band), `k_avg = 5 1/s` (τ = 0.2 s, much slower than the primary loop).
//!
//! # Plant data
//!
//! The equations integrate the plant of [`PlantData`] (R_ti, L_ti, C_ti, R_l, L_l; the
//! FMU's fixed parameters, starting at the design's microgrid values). The controller is
//! the design's: its feedforward u_iS = V*_ri + R_ti I_rated,i I_s uses the design's R_ti
//! whatever the plant's, so a user can simulate a plant that differs from the model the
//! controller was designed for. The error system of [`equations`], and with it every
//! certificate, is the design's model only.
//!
//! # State
//!
//! The state vector ([`State::to_vec`]) is, in this order,
//! `[V_1, I_t1, v_1, …, V_N, I_tN, v_N, I_1, …, I_L, z_1, …, z_N, δ]` (length 4N + L + 1).
//! Its first 3N + L entries follow the error system's order ([`equations`]); in the
//! paper's mode with every layer on (secondary off) and P = 0 the Jacobian of the right-hand
//! side restricted to them is exactly `equations::error_system_with_loads(..).A`.
//!
//! # Stepping
//!
//! Inputs are held over a communication step of length h (zero-order hold); the exchange
//! ([`exchange`]) splits a step at its sample and arrival instants (ŷ constant in between)
//! or on the delay grid, and each piece is the step below with ŷ as one more held input.
//! Then
//! `x' = A x + c + n(x)` with `A`, `c` affine in the inputs and `n(x)` the constant-power
//! current. With every `P_L = 0` the step is exact:
//! `x(h) = Φ x(0) + Γ c` with `[[Φ, Γ], [0, I]] = exp([[A, I], [0, 0]] h)` (Padé 13 with
//! scaling and squaring, [`expm`]), cached per h and per everything that changes A.
//! While (parameters, inputs, h) are held — the FMU knows: nothing was set since its last
//! step — a step is [`Simulator::step_again`]: `Γ c` kept from the previous step, and
//! `Φ x` alone, a dense mat-vec on the leading block of Φ that is not the identity (the
//! shifts z with the secondary layer off and δ in the paper's mode have no dynamics: 54 of
//! the 65 states at 10 DGs), in panels of 8 rows with the sums kept in registers.
//! With constant-power loads an embedded Dormand–Prince 5(4) pair with error control
//! (relative tolerance [`CPL_RTOL`]) integrates the full nonlinear system up to exactly
//! t + h (the last substep is shortened). Each substep runs on a frozen branch of g
//! (analytically continued across V_th); a substep that crosses V_th is redone, shortened
//! to the crossing, so the kink of g costs no accuracy. The first substep size depends on
//! (x, inputs, h) only, so a restored state reproduces a run bit for bit.
//!
//! The tests (`tests/`) hold every stepping path against an independent RK4 run of the
//! term-by-term equations, against other step sizes and against scipy (Python tests); the
//! accuracy they measure is listed in BENCHMARKS.md.
//!
//! # Converter limits
//!
//! With `limits.enabled` (the default) the converters apply `u_i ∈ [0, v_in,i]` and keep
//! `|I_ti| ≤ i_max,i`: the unlimited command u_i above is saturated, a DG at its current
//! limit becomes a current source, and the integrators are protected against windup
//! (`limits.rs`, where the mechanism is derived). The exact ZOH step (and the held step) is
//! taken whenever `margin.rs` certifies that no limit binds anywhere within it; other steps
//! run the adaptive integrator with the limits' switching surfaces. `limits.enabled =
//! false` is the ideal converter of the paper, bit for bit today's model.

pub mod equations;
pub mod exchange;
pub mod expm;

mod closed_loop;
mod integrate;
mod limits;
mod margin;
mod simulator;
mod steady;

pub use exchange::{Delayed, Exchange, ExchangeCache, ExchangeTiming, Sampled};
pub use integrate::CPL_RTOL;
pub use limits::{
    ConverterLimits, AW_EXIT_FRACTION, CURRENT_LOOP_TAU, HEADROOM_BAND, TRACKING_TAU_MAX,
    TRACKING_TAU_MIN,
};
pub use simulator::{Simulator, StepStats};

use crate::design::Design;
use crate::microgrid::Microgrid;
use nalgebra::DMatrix;

/// Which control law drives the converters (`control.mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControlMode {
    /// The paper's controller: u = u_S + u_L + u_G.
    #[default]
    Dissipativity,
    /// The droop baseline.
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
    /// `comm.<a>.<b>.up`, one per link of [`SecondaryGains::links`] (false: the link carries
    /// nothing); empty: every link up (a design without a `secondary` block has no switch).
    pub links_up: Vec<bool>,
    /// ŷ: the per-unit currents the DGs' neighbours hold, one per DG (what DG j broadcast
    /// last, as received), held over the step like the other inputs; `None`: the continuous
    /// exchange ŷ = y. Not an FMU input: the exchange ([`exchange`]) sets it.
    pub y_hat: Option<Vec<f64>>,
}

impl Inputs {
    /// The inputs' start values: the microgrid file's loads (Y = 1/load.r or 0,
    /// I = load.i, P = load.p), no disturbance, default layers.
    pub fn from_microgrid(m: &Microgrid) -> Inputs {
        Inputs {
            load_y: m.dgs.iter().map(|d| d.load.conductance()).collect(),
            load_i: m.dgs.iter().map(|d| d.load.i).collect(),
            load_p: m.dgs.iter().map(|d| d.load.p).collect(),
            w_v: vec![0.0; m.n_dgs()],
            w_c: vec![0.0; m.n_dgs()],
            w_line: vec![0.0; m.n_lines()],
            layers: Layers::default(),
            links_up: Vec::new(),
            y_hat: None,
        }
    }

    /// The FMU's start values for a design: [`Inputs::from_microgrid`], one
    /// `comm.<a>.<b>.up` = true per link of its `secondary` block, and `layers.secondary`
    /// on when that block's certificate holds (FMU-INTERFACE.md).
    pub fn from_design(d: &Design) -> Inputs {
        let mut u = Inputs::from_microgrid(&d.microgrid);
        if let Some(block) = &d.secondary {
            u.links_up = vec![true; block.links.len()];
            u.layers.secondary = block.certificate.holds;
        }
        u
    }

    /// True when no constant-power load is present (the closed loop is LTI).
    pub fn is_linear(&self) -> bool {
        self.load_p.iter().all(|&p| p == 0.0)
    }
}

/// One link of the secondary layer's sharing network and its gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkGains {
    /// The DGs it joins (indices into `microgrid.dgs`, i ≠ j; the link is undirected).
    pub i: usize,
    pub j: usize,
    /// Integral gain k_ij = k_ji in V/(pu·s).
    pub k: f64,
    /// Proportional gain kp_ij = kp_ji in V/pu.
    pub k_p: f64,
}

/// Gains and network of the secondary sharing layer (`layers.secondary`): one entry per
/// undirected link (the module documentation's k_ij, kp_ij). Link k is the design's
/// `secondary.links[k]`, switched by the input `comm.<a>.<b>.up`.
///
/// The defaults suit designs without consensus gains (K = 0); with K > 0, k and k_p must
/// grow roughly with K (settling times in BENCHMARKS.md).
#[derive(Debug, Clone, PartialEq)]
pub struct SecondaryGains {
    pub links: Vec<LinkGains>,
}

impl SecondaryGains {
    /// Default integral gain k (V/(pu·s)).
    pub const DEFAULT_K: f64 = 1.0;
    /// Default proportional gain k_p (V/pu).
    pub const DEFAULT_K_P: f64 = 0.5;

    /// The same gains on every link of a symmetric graph `a` (N×N): a link {i, j}, i < j,
    /// wherever `a_ij ≠ 0`, with k_ij = k a_ij and kp_ij = k_p a_ij. For a 0/1 graph this is
    /// the law `e_i = Σ_j a_ij (y_i − y_j)`, `z_i' = −k e_i`, `V*_ri = V_ri + z_i − k_p e_i`.
    pub fn uniform(k: f64, k_p: f64, a: &DMatrix<f64>) -> SecondaryGains {
        let n = a.nrows();
        let links = (0..n)
            .flat_map(|i| ((i + 1)..n).map(move |j| (i, j)))
            .filter(|&(i, j)| a[(i, j)] != 0.0)
            .map(|(i, j)| LinkGains {
                i,
                j,
                k: k * a[(i, j)],
                k_p: k_p * a[(i, j)],
            })
            .collect();
        SecondaryGains { links }
    }

    /// The gains and links of a design's `secondary` block (checked by [`Design`]'s
    /// parser; a link's own gains, else the block's), in the block's order; without one the
    /// defaults: k = 1, k_p = 0.5 on every pair of DGs with a consensus link in either
    /// direction, or every pair of physical neighbours if the design has none.
    pub fn from_design(d: &Design) -> SecondaryGains {
        let m = &d.microgrid;
        match &d.secondary {
            Some(block) => SecondaryGains {
                links: block
                    .links
                    .iter()
                    .filter_map(|l| {
                        let (i, j) = (m.dg_index(&l.a)?, m.dg_index(&l.b)?);
                        let (k, k_p) = l.gains(block.k, block.k_p);
                        (i != j).then_some(LinkGains { i, j, k, k_p })
                    })
                    .collect(),
            },
            None => {
                let n = m.n_dgs();
                let mut a = DMatrix::zeros(n, n);
                for (i, j) in Self::default_links(d) {
                    if i != j {
                        a[(i, j)] = 1.0;
                        a[(j, i)] = 1.0;
                    }
                }
                Self::uniform(Self::DEFAULT_K, Self::DEFAULT_K_P, &a)
            }
        }
    }

    /// The default graph's `(i, j)` pairs: the design's consensus links and non-zero k_ij,
    /// or every pair of physical neighbours if there are none.
    fn default_links(d: &Design) -> Vec<(usize, usize)> {
        let m = &d.microgrid;
        let n = m.n_dgs();
        let mut links: Vec<(usize, usize)> = d
            .distributed
            .links
            .iter()
            .filter_map(|[from, to]| Some((m.dg_index(from)?, m.dg_index(to)?)))
            .collect();
        for i in 0..n {
            for j in 0..n {
                if i != j && d.distributed.k[i][j] != 0.0 {
                    links.push((i, j));
                }
            }
        }
        if links.is_empty() {
            links = m.physical_neighbours();
        }
        links
    }

    /// The symmetric 0/1 graph of the links on N DGs (zero diagonal).
    pub fn adjacency(&self, n: usize) -> DMatrix<f64> {
        let mut a = DMatrix::zeros(n, n);
        for l in self.links.iter().filter(|l| l.i != l.j) {
            a[(l.i, l.j)] = 1.0;
            a[(l.j, l.i)] = 1.0;
        }
        a
    }

    /// The symmetric gain matrices `(K, K_p)` on N DGs, `K[(i, j)] = Σ` of the integral
    /// gains of the links joining i and j that are up, zero diagonal; `up[k]` switches
    /// link k (`up` empty: every link up).
    pub fn matrices(&self, n: usize, up: &[bool]) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut k = DMatrix::zeros(n, n);
        let mut kp = DMatrix::zeros(n, n);
        for (l, link) in self.links.iter().enumerate() {
            if up.get(l).copied().unwrap_or(true) && link.i != link.j {
                for (a, b) in [(link.i, link.j), (link.j, link.i)] {
                    k[(a, b)] += link.k;
                    kp[(a, b)] += link.k_p;
                }
            }
        }
        (k, kp)
    }
}

/// Parameters of the droop baseline (`control.mode = droop`).
#[derive(Debug, Clone, PartialEq)]
pub struct DroopGains {
    /// Nominal voltage the droop starts from and the secondary restores, V_nom (V).
    pub v_nom: f64,
    /// Droop coefficients d_i (V/A = Ω).
    pub d: Vec<f64>,
    /// Secondary average-voltage integral gain k_avg (1/s).
    pub k_avg: f64,
}

impl DroopGains {
    /// Default secondary average-voltage gain (1/s).
    pub const DEFAULT_K_AVG: f64 = 5.0;

    /// Defaults: V_nom = v_nominal, d_i = ((v_nominal − v_min)/2) / I_rated,i, k_avg = 5 1/s.
    pub fn from_microgrid(m: &Microgrid) -> DroopGains {
        let dv = 0.5 * (m.v_nominal - m.v_min);
        DroopGains {
            v_nom: m.v_nominal,
            d: m.i_rated().iter().map(|ir| dv / ir).collect(),
            k_avg: Self::DEFAULT_K_AVG,
        }
    }
}

/// The plant data the simulator integrates: the fixed parameters `<DG>.R_t`, `<DG>.L_t`,
/// `<DG>.C_t`, `<line>.R`, `<line>.L`. They start at the design's microgrid values; a user
/// may set others to simulate a plant that differs from the model the controller was
/// designed for. The controller itself keeps the design's values (its feedforward u_iS uses
/// the design's R_ti), and the design's certificates cover the design's values only.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantData {
    /// Converter internal resistances R_ti (Ω).
    pub r_t: Vec<f64>,
    /// Converter inductances L_ti (H).
    pub l_t: Vec<f64>,
    /// Filter capacitances C_ti (F).
    pub c_t: Vec<f64>,
    /// Line resistances R_l (Ω).
    pub line_r: Vec<f64>,
    /// Line inductances L_l (H).
    pub line_l: Vec<f64>,
}

impl PlantData {
    /// The microgrid file's values.
    pub fn from_microgrid(m: &Microgrid) -> PlantData {
        PlantData {
            r_t: m.dgs.iter().map(|d| d.r_t).collect(),
            l_t: m.dgs.iter().map(|d| d.l_t).collect(),
            c_t: m.dgs.iter().map(|d| d.c_t).collect(),
            line_r: m.lines.iter().map(|l| l.r).collect(),
            line_l: m.lines.iter().map(|l| l.l).collect(),
        }
    }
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
    /// Local current-feedback gains kC (Ω): the local layer's `kC_i (I_ti − I_tE,i)`.
    pub kc: Vec<f64>,
    /// Consensus gains k_ij (V), zero diagonal.
    pub k: DMatrix<f64>,
    /// Sharing index I_s used in u_S.
    pub i_s: f64,
    pub mode: ControlMode,
    /// Below this voltage a constant-power load draws P·V/V_th² (V).
    pub cpl_v_th: f64,
    /// The secondary sharing layer's gains and graph.
    pub secondary: SecondaryGains,
    /// The droop baseline's parameters.
    pub droop: DroopGains,
    /// The converters' voltage and current limits and their anti-windup (`limits.rs`).
    pub limits: ConverterLimits,
    /// The simulated plant (fixed parameters).
    pub plant: PlantData,
    /// `comm.period`, `comm.delay`: the sharing layer's exchange ([`exchange`]).
    pub exchange: ExchangeTiming,
}

impl Parameters {
    /// The design's references and gains, the paper's mode, `cpl.V_th = 0.7 v_nominal`,
    /// the default secondary and droop gains, the design's plant data and the microgrid's
    /// converter limits (on).
    pub fn from_design(d: &Design) -> Parameters {
        Parameters {
            v_ref: d.equilibrium.v_ref.clone(),
            kp: d.kp(),
            ki: d.ki(),
            kc: d.kc(),
            k: d.k_matrix(),
            i_s: d.equilibrium.i_s,
            mode: ControlMode::Dissipativity,
            cpl_v_th: 0.7 * d.microgrid.v_nominal,
            secondary: SecondaryGains::from_design(d),
            droop: DroopGains::from_microgrid(&d.microgrid),
            limits: ConverterLimits::from_design(d),
            plant: PlantData::from_microgrid(&d.microgrid),
            exchange: ExchangeTiming::default(),
        }
    }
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
    /// Secondary sharing layer's reference shifts z_i (V).
    pub z: Vec<f64>,
    /// Droop mode's common secondary voltage shift δ (V).
    pub delta: f64,
}

impl State {
    /// Length of the state vector for N DGs and L lines: 4N + L + 1.
    pub fn len_for(n_dgs: usize, n_lines: usize) -> usize {
        4 * n_dgs + n_lines + 1
    }

    /// Everything at zero.
    pub fn zeros(n_dgs: usize, n_lines: usize) -> State {
        State {
            v: vec![0.0; n_dgs],
            i_t: vec![0.0; n_dgs],
            v_int: vec![0.0; n_dgs],
            i_line: vec![0.0; n_lines],
            z: vec![0.0; n_dgs],
            delta: 0.0,
        }
    }

    /// Number of DGs.
    pub fn n_dgs(&self) -> usize {
        self.v.len()
    }

    /// Number of lines.
    pub fn n_lines(&self) -> usize {
        self.i_line.len()
    }

    /// The state vector `[V_1, I_t1, v_1, …, I_1, …, I_L, z_1, …, z_N, δ]` (see the module
    /// documentation); [`State::from_slice`] inverts it bit for bit.
    pub fn to_vec(&self) -> Vec<f64> {
        let n = self.n_dgs();
        let mut x = Vec::with_capacity(Self::len_for(n, self.n_lines()));
        for i in 0..n {
            x.extend_from_slice(&[self.v[i], self.i_t[i], self.v_int[i]]);
        }
        x.extend_from_slice(&self.i_line);
        x.extend_from_slice(&self.z);
        x.push(self.delta);
        x
    }

    /// Rebuild a state from [`State::to_vec`]'s layout.
    pub fn from_slice(n_dgs: usize, n_lines: usize, x: &[f64]) -> Result<State, ModelError> {
        let expected = Self::len_for(n_dgs, n_lines);
        if x.len() != expected {
            return Err(ModelError::BadLength {
                name: "state vector".to_string(),
                expected,
                got: x.len(),
            });
        }
        let n = n_dgs;
        let line0 = 3 * n;
        let z0 = 3 * n + n_lines;
        Ok(State {
            v: (0..n).map(|i| x[3 * i]).collect(),
            i_t: (0..n).map(|i| x[3 * i + 1]).collect(),
            v_int: (0..n).map(|i| x[3 * i + 2]).collect(),
            i_line: x[line0..z0].to_vec(),
            z: x[z0..z0 + n].to_vec(),
            delta: x[z0 + n],
        })
    }
}

/// What the FMU reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    pub v: Vec<f64>,
    pub i_t: Vec<f64>,
    /// I_t / I_rated.
    pub i_pu: Vec<f64>,
    /// Converter voltage u_i (V), after the limits.
    pub u: Vec<f64>,
    /// Which limit binds (`<DG>.limit`): 0 free, 1 voltage command saturated, 2
    /// current-limited.
    pub limit: Vec<i32>,
    pub i_line: Vec<f64>,
    pub v_avg: f64,
    pub i_pu_spread: f64,
}

/// Why the model refused a call, naming the FMU variable (`DG1.load.Y`, …).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("{name} must be finite, got {value}")]
    NonFinite { name: String, value: f64 },
    #[error("{name} must be >= 0, got {value}")]
    Negative { name: String, value: f64 },
    #[error("{name} {rule}, got {value}")]
    OutOfRange {
        name: String,
        rule: String,
        value: f64,
    },
    #[error("communication step must be finite and > 0, got {h}")]
    BadStep { h: f64 },
    #[error("{name} must have {expected} entries, got {got}")]
    BadLength {
        name: String,
        expected: usize,
        got: usize,
    },
    #[error("integration failed {t} s into a step of {h} s: {reason}")]
    Diverged { t: f64, h: f64, reason: Divergence },
    #[error("init.steady_state: no DC operating point: {reason}")]
    NoSteadyState { reason: String },
}

/// Why a step was given up ([`ModelError::Diverged`]; the FMU discards the step and logs
/// this text). Only [`Divergence::SubstepCap`] and [`Divergence::StepUnderflow`] can end a
/// step whose solution is bounded, and then only for a plant too stiff for the adaptive
/// stepper (time constants far below a microsecond); the others are a diverging loop.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Divergence {
    /// The adaptive stepper needed more than `cap` substeps (`max(10⁴, 10⁷ · h)`, at most
    /// 10⁶).
    #[error(
        "more than {cap} substeps (the cap is {per_second:e} per s of step, at least {least}): \
         the closed loop is too stiff or diverges",
        per_second = simulator::SUBSTEPS_PER_SECOND,
        least = simulator::MIN_SUBSTEPS
    )]
    SubstepCap { cap: usize },
    /// The adaptive stepper's step size fell to `h` (s), below the resolution of t.
    #[error("the adaptive step size fell to {h:e} s: the closed loop is too stiff or diverges")]
    StepUnderflow { h: f64 },
    /// A state became NaN or infinite.
    #[error("{state} became {value}")]
    NonFinite { state: String, value: f64 },
    /// A state left the physical region, `|value| > bound` = [`simulator::ABSURD`] times
    /// its scale.
    #[error(
        "{state} = {value:.6e} left the physical region |{state}| <= {bound:.6e} \
         ({absurd} x {scale}): the closed loop diverges",
        absurd = simulator::ABSURD
    )]
    Absurd {
        state: String,
        value: f64,
        bound: f64,
        scale: StateScale,
    },
    /// The exact step's matrix exponential overflows.
    #[error("the step's matrix exponential overflows (unstable loop or too long a step)")]
    MatrixOverflow,
    /// The delayed exchange's input-correction matrix (the exponential of the step's
    /// augmented matrix, fmu/src/model/exchange.rs) overflows.
    #[error("the delayed exchange's correction overflows (unstable loop or too long a step)")]
    DelayCorrectionOverflow,
}

/// The scale of a state's physical region ([`Divergence::Absurd`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateScale {
    /// Voltages, integrators, shifts: v_nominal.
    VNominal,
    /// Converter and line currents: the largest rated current.
    RatedCurrent,
}

impl std::fmt::Display for StateScale {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StateScale::VNominal => "v_nominal",
            StateScale::RatedCurrent => "the largest rated current",
        })
    }
}

#[cfg(test)]
pub(crate) mod tests;
#[cfg(test)]
pub(crate) mod tests_exchange;
#[cfg(test)]
mod tests_limits;
