//! Tests of the closed loop against independent computations: the error system of
//! [`equations`], a term-by-term right-hand side integrated by classical RK4 with a tiny
//! fixed step, and properties that must hold (fixed points, invariants, h-independence).
//!
//! This module holds what the tests share (also with `tests_exchange`, `tests_limits` and
//! the instance's tests): the test design built from first principles ([`design`]), the
//! set-up [`Case`], the RK4 reference, the error figures and the test states and inputs.
//! The tests themselves, by what they test:
//!
//! * `right_hand_side` — the equations: state vector, affine form, the Jacobian against the
//!   certified error system, the design equilibrium, stability, switched-off layers;
//! * `stepping` — the exact step: against RK4, h-independence, the step-matrix cache, plant
//!   data, the panel kernel and `step_again`, timing and the trajectory dump;
//! * `constant_power` — the adaptive step with constant-power loads: accuracy, stiffness,
//!   bit-exact restore, divergence;
//! * `sharing` — the secondary sharing layer and the droop baseline;
//! * `steady_state` — the DC operating point ([`Simulator::steady_state`]);
//! * `refusals` — bad values and wrong shapes.
//!
//! May use: the model's items, [`crate::microgrid`], [`crate::design`].

mod constant_power;
mod refusals;
mod right_hand_side;
mod sharing;
mod steady_state;
mod stepping;

use super::equations::{self, int_index, it_index, v_index, Gains};
use super::*;
use crate::microgrid::Microgrid;
use nalgebra::{DMatrix, DVector};

pub(crate) fn grid(name: &str) -> Microgrid {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(name);
    Microgrid::from_path(&path).unwrap()
}

/// A design built here from first principles: Theorem 1's equilibrium conditions solved
/// directly (V_r from the load balance with the mean of V_r at v_nominal), triple-pole PI
/// gains, and consensus gains `k_consensus` on every physical neighbour pair.
pub(crate) fn design(m: &Microgrid, k_consensus: f64) -> Design {
    let n = m.n_dgs();
    let y = m.load_conductance();
    let lap = m.line_laplacian();
    let mm = DMatrix::from_diagonal(&y) + &lap;
    let lu = mm.clone().lu();
    let w_rated = lu.solve(&m.i_rated()).unwrap();
    let w_load = lu.solve(&m.load_current()).unwrap();
    let i_s = (m.v_nominal + w_load.mean()) / w_rated.mean();
    let v_ref = &w_rated * i_s - &w_load;
    let b = m.incidence();
    let r_inv = DVector::from_iterator(m.n_lines(), m.lines.iter().map(|l| 1.0 / l.r));
    let i_line = DMatrix::from_diagonal(&r_inv) * b.transpose() * &v_ref;
    let i_t = m.i_rated() * i_s;
    let u_s: Vec<f64> = (0..n)
        .map(|i| v_ref[i] + m.dgs[i].r_t * m.i_rated()[i] * i_s)
        .collect();
    let local: Vec<serde_json::Value> = m
        .dgs
        .iter()
        .map(|d| {
            let yl = d.load.conductance();
            let p = -(d.l_t * yl + d.r_t * d.c_t) / (3.0 * d.l_t * d.c_t);
            let kp = 1.0 + d.r_t * yl - 3.0 * p * p * d.l_t * d.c_t;
            let ki = p * p * p * d.l_t * d.c_t;
            serde_json::json!({"kp": kp, "ki": ki, "nu": null, "rho": null})
        })
        .collect();
    let mut k = vec![vec![0.0; n]; n];
    let mut links = Vec::new();
    if k_consensus != 0.0 {
        for (a, c) in m.physical_neighbours() {
            k[a][c] = k_consensus;
            k[c][a] = k_consensus;
            links.push([m.dgs[a].id.clone(), m.dgs[c].id.clone()]);
            links.push([m.dgs[c].id.clone(), m.dgs[a].id.clone()]);
        }
    }
    let doc = serde_json::json!({
        "schema": "dcmg-design/1",
        "microgrid": serde_json::to_value(m).unwrap(),
        "settings": {"graph": "test"},
        "equilibrium": {
            "v_ref": v_ref.as_slice(), "i_s": i_s, "i_t": i_t.as_slice(),
            "i_line": i_line.as_slice(), "u_s": u_s
        },
        "local": local,
        "lines": vec![serde_json::json!({"nu": null, "rho": null}); m.n_lines()],
        "distributed": {"k": k, "links": links, "gamma": null},
        "certificate": {
            "holds": false, "performance_output": "voltage", "gamma": null,
            "hinf_performance": null, "gamma_all": null, "hinf_norm": null,
            "max_real_eig": 0.0, "lmi_min_eig": null, "slack_trace": 0.0
        },
        "solver": {"name": "test", "seconds": 0.0, "status": "none"}
    });
    Design::from_json_str(&doc.to_string(), "test design").unwrap()
}

/// The set-up most tests share: a shipped grid, the test design with consensus gain `k`, a
/// simulator, the design's parameters (converter limits on, as the FMU starts) and the
/// file's inputs.
pub(crate) struct Case {
    pub m: Microgrid,
    pub d: Design,
    pub sim: Simulator,
    pub p: Parameters,
    pub u: Inputs,
}

pub(crate) fn case(grid_name: &str, k_consensus: f64) -> Case {
    let m = grid(grid_name);
    let d = design(&m, k_consensus);
    Case {
        sim: Simulator::new(&m),
        p: Parameters::from_design(&d),
        u: Inputs::from_microgrid(&m),
        m,
        d,
    }
}

/// The design's parameters with ideal converters (limits off): the model the RK4 and
/// matrix-exponential references of the tests below are written for.
pub(crate) fn ideal(d: &Design) -> Parameters {
    let mut p = Parameters::from_design(d);
    p.limits.enabled = false;
    p
}

/// The design's equilibrium as a state (z = 0, δ = 0, integrators at the value that
/// cancels the steady-state offset: at V = V_r, I_t = I_E, u must equal u_S, so kI v = 0).
fn equilibrium_state(d: &Design) -> State {
    let m = &d.microgrid;
    let mut s = State::zeros(m.n_dgs(), m.n_lines());
    s.v = d.equilibrium.v_ref.clone();
    s.i_t = d.equilibrium.i_t.clone();
    s.i_line = d.equilibrium.i_line.clone();
    s
}

fn max_real_eig(a: &DMatrix<f64>) -> f64 {
    a.complex_eigenvalues()
        .iter()
        .map(|z| z.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Classical RK4 with a fixed step on the term-by-term right-hand side: the independent
/// reference for both the exact and the adaptive stepper.
fn rk4_reference(
    sim: &Simulator,
    x: &State,
    p: &Parameters,
    u: &Inputs,
    h: f64,
    steps: usize,
) -> Vec<f64> {
    let plant = sim.plant();
    let mut x = x.to_vec();
    let dt = h / steps as f64;
    let n = x.len();
    let mut y = vec![0.0; n];
    for _ in 0..steps {
        let k1 = plant.rhs(p, u, &x);
        for i in 0..n {
            y[i] = x[i] + 0.5 * dt * k1[i];
        }
        let k2 = plant.rhs(p, u, &y);
        for i in 0..n {
            y[i] = x[i] + 0.5 * dt * k2[i];
        }
        let k3 = plant.rhs(p, u, &y);
        for i in 0..n {
            y[i] = x[i] + dt * k3[i];
        }
        let k4 = plant.rhs(p, u, &y);
        for i in 0..n {
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
    x
}

/// Largest component error relative to the state's scale (max |x| over the voltages and
/// currents), the figure the tolerances below are stated in.
pub(crate) fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// A state away from equilibrium (deterministic).
fn perturbed(d: &Design) -> State {
    let mut s = equilibrium_state(d);
    for i in 0..s.v.len() {
        s.v[i] += 0.8 * (i as f64 + 1.0) - 1.5;
        s.i_t[i] -= 0.6 * i as f64;
        s.v_int[i] = 0.01 * i as f64;
        s.z[i] = 0.1 * (i as f64 - 1.5);
    }
    for (l, c) in s.i_line.iter_mut().enumerate() {
        *c += 0.3 * l as f64 - 0.4;
    }
    s
}

fn all_layer_combinations() -> Vec<Layers> {
    (0..16u8)
        .map(|b| Layers {
            steady_state: b & 1 != 0,
            local: b & 2 != 0,
            distributed: b & 4 != 0,
            secondary: b & 8 != 0,
        })
        .collect()
}

/// Inputs with every kind of term non-zero (P = 0).
fn busy_inputs(m: &Microgrid) -> Inputs {
    let mut u = Inputs::from_microgrid(m);
    for i in 0..m.n_dgs() {
        u.load_i[i] += 0.5 * i as f64;
        u.load_y[i] *= 1.0 + 0.1 * i as f64;
        u.w_v[i] = 0.3 - 0.2 * i as f64;
        u.w_c[i] = -0.1 * i as f64;
    }
    for l in 0..m.n_lines() {
        u.w_line[l] = 0.05 * l as f64;
    }
    u
}

/// The submatrix of the given state indices.
fn sub(a: &DMatrix<f64>, idx: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(idx.len(), idx.len(), |r, c| a[(idx[r], idx[c])])
}

/// Constant-power loads on top of the file's loads.
fn cpl_inputs(m: &Microgrid, watts: f64) -> Inputs {
    let mut u = Inputs::from_microgrid(m);
    for (i, p) in u.load_p.iter_mut().enumerate() {
        *p = watts * (1.0 + 0.25 * i as f64);
    }
    u
}

/// Run to (near) steady state with exact steps.
fn settle(sim: &mut Simulator, s: &mut State, p: &Parameters, u: &Inputs, seconds: f64) {
    let h = 1e-2;
    for _ in 0..(seconds / h).round() as usize {
        sim.step(s, p, u, h).unwrap();
    }
}

/// Every run of `others` ends where the reference run `a` does, to `tol` relative.
pub(crate) fn assert_agree_with(a: &[f64], others: [(&[f64], &str); 3], tol: f64) {
    for (other, label) in others {
        let err = rel_err(other, a);
        assert!(err < tol, "{label}: {err:e}");
    }
}
