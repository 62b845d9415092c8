//! Tests of the closed loop against independent computations: the error system of
//! [`equations`], a term-by-term right-hand side integrated by classical RK4 with a tiny
//! fixed step, and properties that must hold (fixed points, invariants, h-independence).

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

/// Largest component error, each component relative to its own magnitude (floored at
/// 1e-6), the stricter figure the pytest cross-checks use.
fn rel_err_per_component(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs() / y.abs().max(1e-6)))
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

#[test]
fn state_vector_round_trips_bit_for_bit() {
    let d = design(&grid("paper-4dg.json"), 30.0);
    let mut s = perturbed(&d);
    s.delta = 0.1 + 1e-17;
    s.v[0] = f64::MIN_POSITIVE;
    let x = s.to_vec();
    assert_eq!(x.len(), State::len_for(4, 4));
    let back = State::from_slice(4, 4, &x).unwrap();
    assert_eq!(back, s);
    assert_eq!(
        back.to_vec()
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>(),
        x.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    assert!(matches!(
        State::from_slice(4, 4, &x[1..]),
        Err(ModelError::BadLength {
            expected: 21,
            got: 20,
            ..
        })
    ));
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

#[test]
fn affine_form_equals_the_term_by_term_equations() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 40.0);
    let sim = Simulator::new(&m);
    let x = perturbed(&d).to_vec();
    for mode in [ControlMode::Dissipativity, ControlMode::Droop] {
        for layers in all_layer_combinations() {
            let mut p = Parameters::from_design(&d);
            p.mode = mode;
            let mut u = busy_inputs(&m);
            u.layers = layers;
            let (a, c) = sim.linear_part(&p, &u).unwrap();
            let affine = &a * DVector::from_column_slice(&x) + &c;
            let direct = sim.derivative(&x, &p, &u).unwrap();
            let err = rel_err(affine.as_slice(), &direct);
            assert!(err < 1e-13, "{mode:?} {layers:?}: {err:e}");
        }
    }
}

/// With and without the local layer's current feedback kC (kC/L_t on the I_t diagonal
/// of the certified matrix, an offset the integrator absorbs in the FMU's).
#[test]
fn jacobian_with_every_layer_on_is_the_certified_error_matrix() {
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let n = grid(name).n_dgs();
        let kcs: Vec<f64> = (0..n).map(|i| -0.3 - 0.2 * i as f64).collect();
        for kc in [vec![0.0; n], kcs] {
            let m = grid(name);
            let d = design(&m, k);
            let sim = Simulator::new(&m);
            let mut p = Parameters::from_design(&d);
            p.kc = kc.clone();
            let u = busy_inputs(&m);
            let x0 = perturbed(&d).to_vec();
            let ns = x0.len();
            // central differences of the term-by-term right-hand side (affine at P = 0)
            let mut jac = DMatrix::zeros(ns, ns);
            for j in 0..ns {
                let step = 1e-3 * (1.0 + x0[j].abs());
                let (mut xp, mut xm) = (x0.clone(), x0.clone());
                xp[j] += step;
                xm[j] -= step;
                let (fp, fm) = (
                    sim.derivative(&xp, &p, &u).unwrap(),
                    sim.derivative(&xm, &p, &u).unwrap(),
                );
                for i in 0..ns {
                    jac[(i, j)] = (fp[i] - fm[i]) / (2.0 * step);
                }
            }
            let gains = Gains {
                kp: p.kp.clone(),
                ki: p.ki.clone(),
                kc,
                k: p.k.clone(),
            };
            let y = DVector::from_vec(u.load_y.clone());
            let certified = equations::error_system_with_loads(&m, &y, &gains).A;
            let ne = certified.nrows();
            let block = jac.view((0, 0), (ne, ne)).into_owned();
            let err = (&block - &certified).amax() / certified.amax();
            assert!(err < 1e-9, "{name}: {err:e}");
            // the assembled A is the same matrix, and the extra states do not feed back
            let (a, _) = sim.linear_part(&p, &u).unwrap();
            let err = (a.view((0, 0), (ne, ne)) - &certified).amax() / certified.amax();
            assert!(err < 1e-15, "{name}: assembled {err:e}");
            assert_eq!(a.view((0, ne), (ne, ns - ne)).amax(), 0.0);
            assert_eq!(a.view((ne, 0), (ns - ne, ns)).amax(), 0.0);
        }
    }
}

#[test]
fn exact_step_matches_an_independent_rk4_integration() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 40.0);
    let mut sim = Simulator::new(&m);
    for (mode, secondary) in [
        (ControlMode::Dissipativity, false),
        (ControlMode::Dissipativity, true),
        (ControlMode::Droop, false),
    ] {
        let mut p = Parameters::from_design(&d);
        p.mode = mode;
        let mut u = busy_inputs(&m);
        u.layers.secondary = secondary;
        let x0 = perturbed(&d);
        let h = 5e-3;
        let reference = rk4_reference(&sim, &x0, &p, &u, h, 50_000);
        let mut s = x0.clone();
        let stats = sim.step(&mut s, &p, &u, h).unwrap();
        assert_eq!(
            stats,
            StepStats {
                substeps: 1,
                rejected: 0,
                exact: true
            }
        );
        let err = rel_err(&s.to_vec(), &reference);
        eprintln!("exact vs RK4, {mode:?}, secondary {secondary}: {err:.2e}");
        assert!(err < 1e-12, "{mode:?} secondary {secondary}: {err:e}");
    }
}

#[test]
fn results_do_not_depend_on_the_step_size() {
    let Case {
        m, d, mut sim, p, ..
    } = case("paper-4dg.json", 40.0);
    let mut u = busy_inputs(&m);
    u.layers.secondary = true;
    let x0 = perturbed(&d);
    let mut coarse = x0.clone();
    sim.step(&mut coarse, &p, &u, 1e-3).unwrap();
    let mut fine = x0.clone();
    for _ in 0..10 {
        sim.step(&mut fine, &p, &u, 1e-4).unwrap();
    }
    let err = rel_err(&fine.to_vec(), &coarse.to_vec());
    eprintln!("exact: 10 × 1e-4 vs 1 × 1e-3: {err:.2e}");
    assert!(err < 1e-12, "10 × 1e-4 vs 1e-3: {err:e}");
    // long steps (many squarings) agree too: 1 × 2 s vs 2000 × 1 ms, stiff design
    let dk = design(&m, 1000.0);
    let pk = Parameters::from_design(&dk);
    let mut long = x0.clone();
    sim.step(&mut long, &pk, &u, 2.0).unwrap();
    let mut many = x0.clone();
    for _ in 0..2000 {
        sim.step(&mut many, &pk, &u, 1e-3).unwrap();
    }
    let err = rel_err(&long.to_vec(), &many.to_vec());
    eprintln!("exact: 1 × 2 s vs 2000 × 1e-3 (K = 1000): {err:.2e}");
    assert!(err < 1e-11, "{err:e}");
    // a schedule on a common grid: 0.2 s in 1e-3, in 1e-4 and in 3.7e-4 (+ the remainder)
    let run = |sim: &mut Simulator, h: f64| {
        let mut s = x0.clone();
        let mut t = 0.0;
        let t_end = 0.2;
        let mut u = u.clone();
        while t < t_end - 1e-12 {
            let step = h.min(t_end - t);
            // load step at 0.1 s (on every grid: 0.1 is a multiple of 1e-4 and 1e-3; the
            // 3.7e-4 grid is cut at 0.1 below)
            u.load_i[0] = if t >= 0.1 - 1e-12 { 5.0 } else { 3.0 };
            let step = if t < 0.1 - 1e-12 {
                step.min(0.1 - t)
            } else {
                step
            };
            sim.step(&mut s, &p, &u, step).unwrap();
            t += step;
        }
        s.to_vec()
    };
    let a = run(&mut sim, 1e-3);
    let b = run(&mut sim, 1e-4);
    let c = run(&mut sim, 3.7e-4);
    eprintln!(
        "exact: 0.2 s schedule, 1e-4 vs 1e-3 {:.2e}, 3.7e-4 vs 1e-3 {:.2e}",
        rel_err(&b, &a),
        rel_err(&c, &a)
    );
    assert!(rel_err(&b, &a) < 1e-11, "{:e}", rel_err(&b, &a));
    assert!(rel_err(&c, &a) < 1e-11, "{:e}", rel_err(&c, &a));
}

#[test]
fn the_design_equilibrium_is_a_fixed_point() {
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let Case {
            m, d, mut sim, p, ..
        } = case(name, k);
        let mut u = Inputs::from_microgrid(&m);
        u.layers.secondary = true;
        let x0 = equilibrium_state(&d);
        let f = sim.derivative(&x0.to_vec(), &p, &u).unwrap();
        // residuals of the load balance are ~1e-12 A, divided by C_t ~ 2e-3 F
        assert!(f.iter().all(|v| v.abs() < 1e-8), "{name}: f = {f:?}");
        let mut s = x0.clone();
        for _ in 0..100 {
            sim.step(&mut s, &p, &u, 1e-2).unwrap();
        }
        let err = rel_err(&s.to_vec(), &x0.to_vec());
        assert!(err < 1e-9, "{name}: drift {err:e}");
        let out = sim.outputs(&s, &p, &u);
        assert!(out.i_pu_spread < 1e-9);
        for i in 0..m.n_dgs() {
            assert!((out.u[i] - d.equilibrium.u_s[i]).abs() < 1e-9 * d.equilibrium.u_s[i]);
        }
    }
}

/// The submatrix of the given state indices.
fn sub(a: &DMatrix<f64>, idx: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(idx.len(), idx.len(), |r, c| a[(idx[r], idx[c])])
}

#[test]
fn every_mode_is_stable_on_the_test_designs() {
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let m = grid(name);
        let (n, nl) = (m.n_dgs(), m.n_lines());
        let d = design(&m, k);
        let sim = Simulator::new(&m);
        let mut p = Parameters::from_design(&d);
        let mut u = Inputs::from_microgrid(&m);
        let base: Vec<usize> = (0..3 * n + nl).collect();
        let (a, _) = sim.linear_part(&p, &u).unwrap();
        let paper = max_real_eig(&sub(&a, &base));
        assert!(paper < 0.0, "{name}: paper's loop {paper}");
        // secondary on: z joins; Σ z is conserved, so exactly one eigenvalue is 0
        u.layers.secondary = true;
        let (a, _) = sim.linear_part(&p, &u).unwrap();
        let with_z: Vec<usize> = (0..4 * n + nl).collect();
        let mut re: Vec<f64> = sub(&a, &with_z)
            .complex_eigenvalues()
            .iter()
            .map(|z| z.re)
            .collect();
        re.sort_by(|x, y| y.total_cmp(x));
        assert!(re[0].abs() < 1e-9, "{name}: conserved Σz mode {}", re[0]);
        assert!(re[1] < 0.0, "{name}: secondary loop {}", re[1]);
        // droop with its secondary average-voltage integrator
        u.layers.secondary = false;
        p.mode = ControlMode::Droop;
        let (a, _) = sim.linear_part(&p, &u).unwrap();
        let mut droop = base.clone();
        droop.push(4 * n + nl);
        let e = max_real_eig(&sub(&a, &droop));
        assert!(e < 0.0, "{name}: droop {e}");
    }
}

#[test]
fn switched_off_layers_hold_their_states_and_drop_their_terms() {
    let m = grid("paper-4dg.json");
    let n = m.n_dgs();
    let d = design(&m, 40.0);
    let mut sim = Simulator::new(&m);
    let p = ideal(&d);
    let x0 = perturbed(&d);
    for layers in all_layer_combinations() {
        let mut u = busy_inputs(&m);
        u.layers = layers;
        let mut s = x0.clone();
        sim.step(&mut s, &p, &u, 2e-3).unwrap();
        let x = s.to_vec();
        let x0v = x0.to_vec();
        if !layers.local {
            for i in 0..n {
                assert_eq!(
                    x[int_index(i)],
                    x0v[int_index(i)],
                    "{layers:?}: integrator {i} moved"
                );
            }
        } else {
            assert!((0..n).any(|i| x[int_index(i)] != x0v[int_index(i)]));
        }
        if !layers.secondary {
            assert_eq!(s.z, x0.z, "{layers:?}: z moved");
        } else {
            let sum: f64 = s.z.iter().sum();
            let sum0: f64 = x0.z.iter().sum();
            assert!((sum - sum0).abs() < 1e-13, "{layers:?}: Σz {sum0} → {sum}");
        }
        assert_eq!(s.delta, x0.delta, "δ is unused in the paper's mode");
        // u term by term
        let out = sim.outputs(&x0, &p, &u);
        let y: Vec<f64> = (0..n).map(|i| x0v[it_index(i)] / m.i_rated()[i]).collect();
        for i in 0..n {
            let shift = if layers.secondary {
                let (_, kp) = p.secondary.matrices(n, &u.links_up);
                let e: f64 = (0..n).map(|j| kp[(i, j)] * (y[i] - y[j])).sum();
                x0.z[i] - e
            } else {
                0.0
            };
            let vr = p.v_ref[i] + shift;
            let mut want = 0.0;
            if layers.steady_state {
                want += vr + m.dgs[i].r_t * m.i_rated()[i] * p.i_s;
            }
            if layers.local {
                want += p.kp[i] * (x0v[v_index(i)] - vr) + p.ki[i] * x0.v_int[i];
            }
            if layers.distributed {
                want += (0..n).map(|j| p.k[(i, j)] * (y[j] - y[i])).sum::<f64>();
            }
            assert!(
                (out.u[i] - want).abs() < 1e-12 * want.abs().max(1.0),
                "{layers:?}"
            );
        }
    }
}

/// Constant-power loads on top of the file's loads.
fn cpl_inputs(m: &Microgrid, watts: f64) -> Inputs {
    let mut u = Inputs::from_microgrid(m);
    for (i, p) in u.load_p.iter_mut().enumerate() {
        *p = watts * (1.0 + 0.25 * i as f64);
    }
    u
}

#[test]
fn constant_power_step_is_accurate_against_a_fine_rk4_reference() {
    let Case {
        m, d, mut sim, p, ..
    } = case("paper-4dg.json", 40.0);
    for (label, x0, h, watts) in [
        ("near equilibrium, 1 ms", perturbed(&d), 1e-3, 150.0),
        ("near equilibrium, 7.3 ms", perturbed(&d), 7.3e-3, 150.0),
        // negative P: constant-power sources, the same equations
        (
            "sources near equilibrium, 1 ms",
            perturbed(&d),
            1e-3,
            -150.0,
        ),
        // start-up from 0 V: the loads follow the V/V_th² branch, then cross V_th
        ("start-up from 0 V, 150 ms", State::zeros(4, 4), 0.15, 100.0),
    ] {
        let u = cpl_inputs(&m, watts);
        let reference = rk4_reference(&sim, &x0, &p, &u, h, (h / 1e-7) as usize);
        let mut s = x0.clone();
        let stats = sim.step(&mut s, &p, &u, h).unwrap();
        assert!(!stats.exact);
        let err = rel_err(&s.to_vec(), &reference);
        let per = rel_err_per_component(&s.to_vec(), &reference);
        eprintln!("CPL {label}: rel err {err:.2e} (per component {per:.2e}), {stats:?}");
        assert!(err < 1e-8, "{label}: {err:e}");
        assert!(per < 1e-8, "{label}: per component {per:e}");
        assert!(stats.substeps >= 1);
        if x0.v[0] == 0.0 {
            // the start-up crossed V_th on the way up
            assert!(s.v.iter().all(|&v| v > p.cpl_v_th), "{:?}", s.v);
        }
    }
}

#[test]
fn constant_power_results_do_not_depend_on_the_step_size() {
    let Case {
        m, d, mut sim, p, ..
    } = case("paper-4dg.json", 40.0);
    let u = cpl_inputs(&m, 150.0);
    let x0 = perturbed(&d);
    let t_end = 0.05;
    let run = |sim: &mut Simulator, h: f64| {
        let mut s = x0.clone();
        let mut t = 0.0;
        let (mut substeps, mut calls) = (0, 0);
        while t < t_end - 1e-13 {
            let step = h.min(t_end - t);
            substeps += sim.step(&mut s, &p, &u, step).unwrap().substeps;
            calls += 1;
            t += step;
        }
        (s.to_vec(), substeps, calls)
    };
    let (a, sa, ca) = run(&mut sim, 1e-3);
    let (b, sb, cb) = run(&mut sim, 1e-4);
    let (c, sc, cc) = run(&mut sim, 3.7e-4);
    let (e, se, ce) = run(&mut sim, t_end);
    eprintln!(
        "CPL h-independence over {t_end} s: 1e-4 vs 1e-3 {:.2e}, 3.7e-4 vs 1e-3 {:.2e}, one step vs 1e-3 {:.2e}; substeps/calls {sa}/{ca} {sb}/{cb} {sc}/{cc} {se}/{ce}",
        rel_err(&b, &a),
        rel_err(&c, &a),
        rel_err(&e, &a)
    );
    assert_agree_with(&a, [(&b, "1e-4"), (&c, "3.7e-4"), (&e, "one step")], 1e-8);
    // one long step takes several substeps (the error control works inside a step)
    assert!(se > 5);
}

#[test]
fn stiff_consensus_gains_are_handled_with_counted_rejections() {
    // k = 1000 V/pu over L_t = 0.01 H: fast modes ~1e5 1/s
    let m = grid("paper-4dg.json");
    let d = design(&m, 1000.0);
    let mut sim = Simulator::new(&m);
    let p = ideal(&d);
    let (a, _) = sim.linear_part(&p, &Inputs::from_microgrid(&m)).unwrap();
    let fastest = a
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    let u = cpl_inputs(&m, 150.0);
    let x0 = perturbed(&d);
    let h = 5e-3;
    let reference = rk4_reference(&sim, &x0, &p, &u, h, (h / 2e-8) as usize);
    let mut s = x0.clone();
    let stats = sim.step(&mut s, &p, &u, h).unwrap();
    let err = rel_err(&s.to_vec(), &reference);
    eprintln!("stiff CPL (|λ|max {fastest:.3e} 1/s): rel err {err:.2e}, {stats:?}");
    assert!(err < 1e-8, "{err:e}");
    assert!(stats.substeps > 10);
}

#[test]
fn bad_values_are_refused_with_the_variable_name_and_leave_the_state_alone() {
    let Case {
        d, mut sim, p, u, ..
    } = case("paper-4dg.json", 40.0);
    let x0 = perturbed(&d);
    let mut s = x0.clone();
    let expect =
        |sim: &mut Simulator, s: &mut State, p: &Parameters, u: &Inputs, h: f64, want: &str| {
            let e = sim.step(s, p, u, h).unwrap_err();
            assert!(e.to_string().contains(want), "{e} should name {want}");
            e
        };
    for h in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            expect(&mut sim, &mut s, &p, &u, h, "step"),
            ModelError::BadStep { .. }
        ));
    }
    let mut bad = u.clone();
    bad.load_y[1] = -0.1;
    assert!(matches!(
        expect(&mut sim, &mut s, &p, &bad, 1e-3, "DG2.load.Y"),
        ModelError::Negative { .. }
    ));
    let mut bad = u.clone();
    bad.load_i[2] = f64::NAN;
    assert!(matches!(
        expect(&mut sim, &mut s, &p, &bad, 1e-3, "DG3.load.I"),
        ModelError::NonFinite { .. }
    ));
    let mut bad = u.clone();
    bad.load_p[3] = f64::NAN;
    expect(&mut sim, &mut s, &p, &bad, 1e-3, "DG4.load.P");
    let mut bad = u.clone();
    bad.w_line[0] = f64::INFINITY;
    expect(&mut sim, &mut s, &p, &bad, 1e-3, "L1.w");
    let mut bad = u.clone();
    bad.w_c.pop();
    assert!(matches!(
        expect(&mut sim, &mut s, &p, &bad, 1e-3, "w_c"),
        ModelError::BadLength {
            expected: 4,
            got: 3,
            ..
        }
    ));
    let mut bp = p.clone();
    bp.kp[0] = f64::NAN;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "DG1.kP");
    let mut bp = p.clone();
    bp.k[(0, 2)] = f64::NEG_INFINITY;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "DG1.k.DG3");
    let mut bp = p.clone();
    bp.cpl_v_th = 0.0;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "cpl.V_th");
    let mut bp = p.clone();
    bp.secondary.links[0].k = f64::NAN;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "secondary.links[0].k");
    let mut bp = p.clone();
    bp.secondary.links[1].j = bp.secondary.links[1].i;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "secondary.links[1]");
    let mut bs = s.clone();
    bs.i_line[2] = f64::NAN;
    expect(&mut sim, &mut bs, &p, &u, 1e-3, "L3.I");
    assert_eq!(s, x0, "a refused step must not touch the state");
    // an unstable loop over a long step overflows: an error, not a panic or an inf state
    let mut bp = p.clone();
    bp.kp = vec![50.0; 4];
    let e = expect(&mut sim, &mut s, &bp, &u, 1e3, "overflow");
    assert!(matches!(e, ModelError::Diverged { .. }));
    let mut cpl = u.clone();
    cpl.load_p = vec![100.0; 4];
    let e = sim.step(&mut s, &bp, &cpl, 1e3).unwrap_err();
    assert!(matches!(e, ModelError::Diverged { .. }), "{e}");
    assert_eq!(s, x0);
    // and the simulator is still usable
    sim.step(&mut s, &p, &u, 1e-3).unwrap();
}

/// A negative constant-current load is an injection: the same step, bit for bit, as the
/// file's load with that current injected as the disturbance w_v, which enters the same
/// node equation `C V' = I_t − Ī_L − … + w_v`.
#[test]
fn a_negative_load_current_is_an_injection_into_the_bus() {
    let Case {
        m, d, mut sim, p, ..
    } = case("paper-4dg.json", 40.0);
    let base = Inputs::from_microgrid(&m);
    let mut negative = base.clone();
    negative.load_i[1] = -2.0;
    let mut injected = base.clone();
    injected.w_v[1] = base.load_i[1] + 2.0;
    let (mut a, mut b) = (perturbed(&d), perturbed(&d));
    for _ in 0..20 {
        sim.step(&mut a, &p, &negative, 1e-3).unwrap();
        sim.step(&mut b, &p, &injected, 1e-3).unwrap();
    }
    assert_eq!(a, b);
    // and it feeds the bus: once settled (V back at V_r, the integrators), the converters
    // deliver the 5 A less in total
    let (mut with, mut without) = (a, perturbed(&d));
    settle(&mut sim, &mut with, &p, &negative, 5.0);
    settle(&mut sim, &mut without, &p, &base, 5.0);
    let less = without.i_t.iter().sum::<f64>() - with.i_t.iter().sum::<f64>();
    assert!((less - 5.0).abs() < 1e-6, "{less}");
}

/// Run to (near) steady state with exact steps.
fn settle(sim: &mut Simulator, s: &mut State, p: &Parameters, u: &Inputs, seconds: f64) {
    let h = 1e-2;
    for _ in 0..(seconds / h).round() as usize {
        sim.step(s, p, u, h).unwrap();
    }
}

#[test]
fn the_secondary_layer_restores_sharing_after_load_changes_and_keeps_the_mean_voltage() {
    // (grid, consensus gain K of the test design, secondary k, k_p): the defaults with
    // K = 0; with K > 0 the consensus already shrinks e, so the
    // secondary gains must grow with K (the defaults then settle only over minutes)
    for (name, k_cons, k, k_p) in [
        ("paper-4dg.json", 0.0, 1.0, 0.5),
        ("paper-10dg.json", 0.0, 1.0, 0.5),
        ("paper-4dg.json", 40.0, 1000.0, 50.0),
        ("paper-10dg.json", 250.0, 10000.0, 500.0),
    ] {
        let m = grid(name);
        let n = m.n_dgs();
        let d = design(&m, k_cons);
        let mut sim = Simulator::new(&m);
        let mut p = Parameters::from_design(&d);
        p.secondary = SecondaryGains::uniform(k, k_p, &p.secondary.adjacency(n));
        let mut u = Inputs::from_microgrid(&m);
        // a load change the controller was not designed for: +3 A on DG1, R_L of DG2 / 1.5
        u.load_i[0] += 3.0;
        u.load_y[1] *= 1.5;
        let mean_ref = p.v_ref.iter().sum::<f64>() / n as f64;
        let x0 = equilibrium_state(&d);
        let mut without = x0.clone();
        settle(&mut sim, &mut without, &p, &u, 300.0);
        let spread_without = sim.outputs(&without, &p, &u).i_pu_spread;
        u.layers.secondary = true;
        let mut with = x0.clone();
        settle(&mut sim, &mut with, &p, &u, 30.0);
        let out = sim.outputs(&with, &p, &u);
        eprintln!(
            "{name} K={k_cons} k={k} k_p={k_p}: spread without secondary {spread_without:.3e} (300 s), with {:.3e} (30 s); V_avg {:.6} (mean V_r {mean_ref:.6}); Σz {:.1e}",
            out.i_pu_spread,
            out.v_avg,
            with.z.iter().sum::<f64>()
        );
        assert!(spread_without > 3e-3, "the paper's loop loses sharing");
        assert!(out.i_pu_spread < 1e-4);
        assert!((out.v_avg - mean_ref).abs() < 1e-9 * mean_ref);
        // Σz is conserved up to rounding (which grows with the gain k)
        assert!(with.z.iter().sum::<f64>().abs() < 1e-8);
        // it is a steady state
        let f = sim.derivative(&with.to_vec(), &p, &u).unwrap();
        assert!(f.iter().all(|v| v.abs() < 1e-4), "{f:?}");
    }
}

#[test]
fn droop_shares_roughly_and_its_secondary_restores_the_mean_voltage() {
    let m = grid("paper-4dg.json");
    let n = m.n_dgs();
    let d = design(&m, 40.0);
    let mut sim = Simulator::new(&m);
    let mut p = Parameters::from_design(&d);
    p.mode = ControlMode::Droop;
    let mut u = Inputs::from_microgrid(&m);
    let mut s = State::zeros(n, m.n_lines());
    s.v = vec![m.v_nominal; n];
    settle(&mut sim, &mut s, &p, &u, 20.0);
    let out = sim.outputs(&s, &p, &u);
    eprintln!(
        "droop: V_avg {:.6}, spread {:.3e}, δ {:.4}",
        out.v_avg, out.i_pu_spread, s.delta
    );
    assert!((out.v_avg - m.v_nominal).abs() < 1e-6 * m.v_nominal);
    // each DG sits on its droop line: V_i = V_nom − d_i I_ti + δ
    for i in 0..n {
        let line = p.droop.v_nom - p.droop.d[i] * s.i_t[i] + s.delta;
        assert!((s.v[i] - line).abs() < 1e-6, "DG{i}: {} vs {line}", s.v[i]);
    }
    assert!(out.i_pu_spread < 0.05, "droop shares up to line drops");
    // without its secondary (layers.distributed off) the mean voltage sags below V_nom
    u.layers.distributed = false;
    let mut s2 = State::zeros(n, m.n_lines());
    s2.v = vec![m.v_nominal; n];
    settle(&mut sim, &mut s2, &p, &u, 20.0);
    let sag = m.v_nominal - sim.outputs(&s2, &p, &u).v_avg;
    assert!(sag > 0.1, "sag {sag}");
    assert_eq!(s2.delta, 0.0);
}

/// The same fixed-point and exactness checks on a design the designer wrote:
/// `DCMG_TEST_DESIGN=/tmp/d.json cargo test --release -p dcmg-fmu designer_design -- --ignored`
/// (after `dcmg synthesize examples/paper-4dg.json -o /tmp/d.json --allow-uncertified`).
#[test]
#[ignore = "needs DCMG_TEST_DESIGN=<design file written by the designer>"]
fn designer_design_equilibrium_is_a_fixed_point() {
    let path = std::env::var("DCMG_TEST_DESIGN").expect("set DCMG_TEST_DESIGN");
    let d = Design::from_path(std::path::Path::new(&path)).unwrap();
    let m = d.microgrid.clone();
    let mut sim = Simulator::new(&m);
    let p = Parameters::from_design(&d);
    let mut u = Inputs::from_microgrid(&m);
    u.layers.secondary = true;
    let x0 = equilibrium_state(&d);
    let mut s = x0.clone();
    for _ in 0..1000 {
        sim.step(&mut s, &p, &u, 1e-2).unwrap();
    }
    let err = rel_err(&s.to_vec(), &x0.to_vec());
    eprintln!("{path}: drift over 10 s {err:.2e}");
    assert!(err < 1e-9, "drift {err:e}");
    let out = sim.outputs(&s, &p, &u);
    for i in 0..m.n_dgs() {
        assert!((out.u[i] - d.equilibrium.u_s[i]).abs() < 1e-9 * d.equilibrium.u_s[i]);
    }
    let x1 = perturbed(&d);
    let reference = rk4_reference(&sim, &x1, &p, &u, 5e-3, 50_000);
    let mut s1 = x1.clone();
    sim.step(&mut s1, &p, &u, 5e-3).unwrap();
    let err = rel_err(&s1.to_vec(), &reference);
    eprintln!("{path}: exact step vs RK4 {err:.2e}");
    assert!(err < 1e-12);
}

#[test]
fn step_matrices_are_cached_per_h_and_per_matrix_and_reused() {
    fn send_clone<T: Send + Sync + Clone>() {}
    send_clone::<Simulator>();
    let Case {
        m, d, mut sim, p, ..
    } = case("paper-4dg.json", 40.0);
    let mut u = Inputs::from_microgrid(&m);
    let mut s = perturbed(&d);
    sim.step(&mut s, &p, &u, 1e-3).unwrap();
    sim.step(&mut s, &p, &u, 1e-3).unwrap();
    assert_eq!(sim.cached_step_matrices(), 1);
    // disturbances, constant-current loads and references enter c only: no new matrix
    u.w_v[0] = 1.0;
    u.load_i[1] = 7.0;
    let mut p2 = p.clone();
    p2.v_ref[2] += 0.5;
    sim.step(&mut s, &p2, &u, 1e-3).unwrap();
    assert_eq!(sim.cached_step_matrices(), 1);
    // a new h, a new conductance, a layer switch, a gain: one matrix each
    sim.step(&mut s, &p2, &u, 2.5e-4).unwrap();
    u.load_y[0] *= 2.0;
    sim.step(&mut s, &p2, &u, 1e-3).unwrap();
    u.layers.distributed = false;
    sim.step(&mut s, &p2, &u, 1e-3).unwrap();
    p2.kp[3] -= 0.1;
    sim.step(&mut s, &p2, &u, 1e-3).unwrap();
    assert_eq!(sim.cached_step_matrices(), 5);
    // a cached matrix gives the same bits as a freshly computed one
    let mut fresh = Simulator::new(&m);
    let (mut a, mut b) = (s.clone(), s.clone());
    sim.step(&mut a, &p2, &u, 1e-3).unwrap();
    fresh.step(&mut b, &p2, &u, 1e-3).unwrap();
    assert_eq!(a, b);
    // clones share nothing mutable: stepping one leaves the other's cache alone
    let mut other = sim.clone();
    for k in 0..10 {
        other.step(&mut b, &p2, &u, 1e-5 * (k + 1) as f64).unwrap();
    }
    assert_eq!(sim.cached_step_matrices(), 5);
    assert_eq!(other.cached_step_matrices(), 8);
}

/// Plant data are parameters: a step never reuses a matrix of other plant data (one new
/// matrix per changed value, the same bits as a fresh simulator), the plant's values drive
/// the dynamics while u_S keeps the design's R_t, and bad values are refused by name.
#[test]
fn plant_data_select_their_own_step_matrices_and_are_checked() {
    let Case {
        m, d, mut sim, p, ..
    } = case("paper-4dg.json", 40.0);
    let u = busy_inputs(&m);
    let x0 = perturbed(&d);
    let step = |sim: &mut Simulator, p: &Parameters| {
        let mut s = x0.clone();
        sim.step(&mut s, p, &u, 1e-3).unwrap();
        s
    };
    let nominal = step(&mut sim, &p);
    let mut variants = Vec::new();
    for k in 0..5 {
        let mut q = p.clone();
        match k {
            0 => q.plant.r_t[0] *= 1.5,
            1 => q.plant.l_t[1] *= 0.8,
            2 => q.plant.c_t[2] *= 1.2,
            3 => q.plant.line_r[3] *= 2.0,
            _ => q.plant.line_l[0] *= 0.5,
        }
        variants.push(q);
    }
    for (k, q) in variants.iter().enumerate() {
        let s = step(&mut sim, q);
        assert_eq!(
            sim.cached_step_matrices(),
            k + 2,
            "variant {k}: a new matrix"
        );
        assert_ne!(s, nominal, "variant {k}");
        assert_eq!(
            s,
            step(&mut Simulator::new(&m), q),
            "variant {k}: fresh simulator"
        );
        // the term-by-term equations with the plant's values, u_S with the design's R_t
        let reference = rk4_reference(&sim, &x0, q, &u, 1e-3, 10_000);
        assert!(rel_err(&s.to_vec(), &reference) < 1e-12, "variant {k}");
    }
    assert_eq!(
        step(&mut sim, &p),
        nominal,
        "the nominal matrix is still the nominal one"
    );
    // the controller's u_S does not follow the plant's R_t
    let (out_p, out_q) = (
        sim.outputs(&x0, &p, &u).u,
        sim.outputs(&x0, &variants[0], &u).u,
    );
    assert_eq!(out_p, out_q);
    // the plant's R_t enters the converter current equation: dI_t/dt changes by −ΔR I_t / L_t
    let (fp, fq) = (
        sim.derivative(&x0.to_vec(), &p, &u).unwrap(),
        sim.derivative(&x0.to_vec(), &variants[0], &u).unwrap(),
    );
    let want = -0.5 * m.dgs[0].r_t * x0.i_t[0] / m.dgs[0].l_t;
    assert!((fq[it_index(0)] - fp[it_index(0)] - want).abs() < 1e-12 * want.abs());
    for (name, edit) in [
        (
            "DG1.R_t",
            (|q: &mut Parameters| q.plant.r_t[0] = 0.0) as fn(&mut Parameters),
        ),
        ("DG2.L_t", |q| q.plant.l_t[1] = -1e-3),
        ("DG3.C_t", |q| q.plant.c_t[2] = f64::NAN),
        ("L4.R", |q| q.plant.line_r[3] = f64::INFINITY),
        ("L1.L", |q| q.plant.line_l[0] = 0.0),
    ] {
        let mut q = p.clone();
        edit(&mut q);
        let e = sim.step(&mut x0.clone(), &q, &u, 1e-3).unwrap_err();
        assert!(e.to_string().starts_with(name), "{e}");
    }
}

/// Rough cost figures (not a benchmark harness):
/// `cargo test --release -p dcmg-fmu timing -- --ignored --nocapture`.
#[test]
#[ignore = "timing figures only"]
fn timing() {
    use std::time::Instant;
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let Case {
            m,
            d,
            mut sim,
            p,
            u,
            ..
        } = case(name, k);
        let mut s = perturbed(&d);
        let t0 = Instant::now();
        sim.step(&mut s, &p, &u, 1e-3).unwrap();
        let first = t0.elapsed();
        let t0 = Instant::now();
        let steps = 10_000;
        for _ in 0..steps {
            sim.step(&mut s, &p, &u, 1e-3).unwrap();
        }
        let cached = t0.elapsed() / steps;
        let u = cpl_inputs(&m, 100.0);
        let t0 = Instant::now();
        let mut substeps = 0;
        for _ in 0..1000 {
            substeps += sim.step(&mut s, &p, &u, 1e-3).unwrap().substeps;
        }
        let cpl = t0.elapsed() / 1000;
        eprintln!(
            "{name}: {} states; first exact step (exp) {first:?}, cached exact step {cached:?}, CPL step {cpl:?} ({:.1} substeps)",
            s.to_vec().len(),
            substeps as f64 / 1000.0
        );
    }
}

#[test]
fn secondary_graph_defaults_follow_the_design() {
    let m = grid("paper-4dg.json");
    // no links: every physical neighbour pair, symmetric
    let d = design(&m, 0.0);
    let g = SecondaryGains::from_design(&d);
    assert!(g.links.iter().all(|l| (l.k, l.k_p) == (1.0, 0.5)));
    let mut want = DMatrix::zeros(4, 4);
    for (a, b) in m.physical_neighbours() {
        want[(a, b)] = 1.0;
        want[(b, a)] = 1.0;
    }
    assert_eq!(g.adjacency(4), want);
    // one directed consensus link DG4 → DG1: a is symmetric on that pair only
    let mut d = design(&m, 0.0);
    d.distributed.k[0][3] = 5.0;
    d.distributed.links = vec![["DG4".to_string(), "DG1".to_string()]];
    let g = SecondaryGains::from_design(&d);
    let mut want = DMatrix::zeros(4, 4);
    want[(0, 3)] = 1.0;
    want[(3, 0)] = 1.0;
    assert_eq!(g.adjacency(4), want);
    // a `secondary` block overrides gains and links
    d.secondary = Some(
        crate::design::Secondary::from_value(
            serde_json::json!({"k": 3.0, "k_p": 0.25, "links": [["DG1", "DG2"]],
                               "certificate": {"holds": false, "box": null}}),
            "secondary",
        )
        .unwrap(),
    );
    let g = SecondaryGains::from_design(&d);
    assert_eq!(
        g.links,
        vec![LinkGains {
            i: 0,
            j: 1,
            k: 3.0,
            k_p: 0.25
        }]
    );
    // the rest of Parameters::from_design
    let p = Parameters::from_design(&d);
    assert_eq!(p.cpl_v_th, 0.7 * m.v_nominal);
    assert_eq!(p.mode, ControlMode::Dissipativity);
    assert_eq!(p.droop.v_nom, m.v_nominal);
    for (i, ir) in m.i_rated().iter().enumerate() {
        assert!((p.droop.d[i] * ir - 0.5 * (m.v_nominal - m.v_min)).abs() < 1e-12);
    }
    let u = Inputs::from_microgrid(&m);
    assert_eq!(u.load_y, vec![0.2; 4]);
    assert_eq!(u.load_i, vec![3.0; 4]);
    assert_eq!(u.layers, Layers::default());
    assert!(!u.layers.secondary);
}

/// Writes a trajectory for an outside cross-check (numpy/scipy from the design file alone):
/// `DCMG_TEST_DESIGN=d.json DCMG_DUMP=out.json cargo test --release -p dcmg-fmu dump -- --ignored`.
/// Schedule: start at V = v_nominal, everything else 0; +2 A on DG1's constant-current load
/// at 50 ms; w_v = 0.5 A on DG2 at 100 ms; distributed layer off at 150 ms; h = 1 ms to 0.2 s.
#[test]
#[ignore = "needs DCMG_TEST_DESIGN and DCMG_DUMP"]
fn dump_trajectory_for_an_outside_cross_check() {
    let path = std::env::var("DCMG_TEST_DESIGN").expect("set DCMG_TEST_DESIGN");
    let out = std::env::var("DCMG_DUMP").expect("set DCMG_DUMP");
    let d = Design::from_path(std::path::Path::new(&path)).unwrap();
    let m = d.microgrid.clone();
    let mut sim = Simulator::new(&m);
    let p = Parameters::from_design(&d);
    let mut u = Inputs::from_microgrid(&m);
    let mut s = State::zeros(m.n_dgs(), m.n_lines());
    s.v = vec![m.v_nominal; m.n_dgs()];
    let mut rows = vec![s.to_vec()];
    let mut us = vec![sim.outputs(&s, &p, &u).u];
    for k in 0..200 {
        if k == 50 {
            u.load_i[0] += 2.0;
        }
        if k == 100 {
            u.w_v[1] = 0.5;
        }
        if k == 150 {
            u.layers.distributed = false;
        }
        sim.step(&mut s, &p, &u, 1e-3).unwrap();
        rows.push(s.to_vec());
        us.push(sim.outputs(&s, &p, &u).u);
    }
    let doc = serde_json::json!({"x": rows, "u": us});
    std::fs::write(out, doc.to_string()).unwrap();
}

#[test]
fn wrong_shapes_give_errors_or_nan_outputs_never_a_panic() {
    let Case { sim, p, u, .. } = case("paper-4dg.json", 40.0);
    let s = State::zeros(3, 4);
    let out = sim.outputs(&s, &p, &u);
    assert!(out.v.iter().all(|v| v.is_nan()) && out.v_avg.is_nan());
    assert_eq!(out.v.len(), 4);
    assert!(sim.derivative(&[0.0; 5], &p, &u).is_err());
    let mut bp = p.clone();
    bp.k = DMatrix::zeros(3, 3);
    assert!(sim.linear_part(&bp, &u).is_err());
    assert!(sim.check(&State::zeros(4, 4), &bp, &u).is_err());
}

#[test]
fn a_restored_state_reproduces_a_constant_power_run_bit_for_bit() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 40.0);
    let p = Parameters::from_design(&d);
    let u = cpl_inputs(&m, 120.0);
    let mut sim = Simulator::new(&m);
    let mut s = perturbed(&d);
    let mut saved = Vec::new();
    let mut tail = Vec::new();
    for k in 0..10 {
        if k == 5 {
            saved = s.to_vec();
        }
        sim.step(&mut s, &p, &u, 1e-3).unwrap();
        if k >= 5 {
            tail.push(s.to_vec());
        }
    }
    // a fresh simulator (empty caches) from the saved vector
    let mut other = Simulator::new(&m);
    let mut r = State::from_slice(4, 4, &saved).unwrap();
    for want in &tail {
        other.step(&mut r, &p, &u, 1e-3).unwrap();
        let got: Vec<u64> = r.to_vec().iter().map(|v| v.to_bits()).collect();
        let want: Vec<u64> = want.iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, want);
    }
}

#[test]
fn the_secondary_error_system_is_the_simulated_loop_on_the_zero_sum_subspace() {
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let m = grid(name);
        let (n, nl) = (m.n_dgs(), m.n_lines());
        let ne = 3 * n + nl;
        let d = design(&m, k);
        let sim = Simulator::new(&m);
        let mut p = Parameters::from_design(&d);
        // per-link gains, different on every link
        for (l, link) in p.secondary.links.iter_mut().enumerate() {
            link.k = 7.0 + l as f64;
            link.k_p = 1.5 + 0.1 * l as f64;
        }
        let mut u = busy_inputs(&m);
        u.layers.secondary = true;
        let gains = Gains {
            kp: p.kp.clone(),
            ki: p.ki.clone(),
            kc: vec![0.0; p.kp.len()],
            k: p.k.clone(),
        };
        let y = DVector::from_vec(u.load_y.clone());
        let sys = equations::secondary_error_system(&m, &y, &gains, &p.secondary);
        assert_eq!(sys.n_states(), ne + n - 1);
        // the simulated loop's Jacobian over [x̃, z], mapped through T = diag(I, Q)
        let (a, _) = sim.linear_part(&p, &u).unwrap();
        let idx: Vec<usize> = (0..ne + n).collect();
        let full = sub(&a, &idx);
        let q = equations::helmert_basis(n);
        assert!((q.transpose() * &q - DMatrix::<f64>::identity(n - 1, n - 1)).amax() < 1e-15);
        assert!((q.transpose() * DVector::from_element(n, 1.0)).amax() < 1e-15);
        let mut t = DMatrix::zeros(ne + n, ne + n - 1);
        t.view_mut((0, 0), (ne, ne)).fill_with_identity();
        t.view_mut((ne, ne), (n, n - 1)).copy_from(&q);
        let mapped = t.transpose() * &full * &t;
        let err = (&mapped - &sys.A).amax() / sys.A.amax();
        assert!(err < 1e-14, "{name}: {err:e}");
        // 1^⊥ is invariant: the z rows of the full matrix have zero column sums
        let z_rows = full.view((ne, 0), (n, ne + n)).row_sum();
        assert!(z_rows.amax() < 1e-12 * full.amax());
        // same spectrum as the full loop minus the conserved mode, and Hurwitz
        let mut full_re: Vec<f64> = full.complex_eigenvalues().iter().map(|z| z.re).collect();
        full_re.sort_by(|x, y| y.total_cmp(x));
        let reduced = max_real_eig(&sys.A);
        assert!(reduced < 0.0 && (reduced - full_re[1]).abs() < 1e-6 * full_re[1].abs().max(1e-3));
    }
}

/// Load-change figures on a designer-written design (printed, loosely asserted):
/// `DCMG_TEST_DESIGN=d.json cargo test --release -p dcmg-fmu load_change -- --ignored --nocapture`.
#[test]
#[ignore = "needs DCMG_TEST_DESIGN=<design file written by the designer>"]
fn load_change_sharing_on_a_designer_design() {
    let path = std::env::var("DCMG_TEST_DESIGN").expect("set DCMG_TEST_DESIGN");
    let d = Design::from_path(std::path::Path::new(&path)).unwrap();
    let m = d.microgrid.clone();
    let n = m.n_dgs();
    let mut sim = Simulator::new(&m);
    let p = Parameters::from_design(&d);
    for (label, di, fy) in [
        ("+3 A per DG", 3.0, 1.0),
        ("+3 A per DG, R_L halved", 3.0, 2.0),
    ] {
        for secondary in [false, true] {
            let mut u = Inputs::from_microgrid(&m);
            for i in 0..n {
                u.load_i[i] += di;
                u.load_y[i] *= fy;
            }
            u.layers.secondary = secondary;
            let mut s = equilibrium_state(&d);
            let mut settled = None;
            let h = 1e-3;
            for k in 0..60_000 {
                sim.step(&mut s, &p, &u, h).unwrap();
                let spread = sim.outputs(&s, &p, &u).i_pu_spread;
                if spread >= 1e-3 {
                    settled = None;
                } else if settled.is_none() {
                    settled = Some((k + 1) as f64 * h);
                }
            }
            let out = sim.outputs(&s, &p, &u);
            let loading = out.i_pu.iter().sum::<f64>() / n as f64;
            eprintln!(
                "{path} {label}, secondary {secondary}: spread at 60 s {:.3e}, below 1e-3 from {settled:?} s, mean loading {loading:.3} pu, V_avg {:.4}",
                out.i_pu_spread, out.v_avg
            );
            if secondary {
                assert!(out.i_pu_spread < 1e-3);
            }
        }
    }
}

/// The exact step's panel kernel (leading block + identity tail) against the plain product
/// `[Φ | Γ] [x; c]` of `expm::zoh_step_matrix` in nalgebra, for every mode and layer set
/// (secondary on: z is active, no identity tail; droop: δ is active); and `step_again`
/// gives exactly what `step` gives while (p, u, h) are held, and refuses otherwise.
#[test]
fn the_exact_step_is_the_zoh_product_and_step_again_repeats_it() {
    for (name, kc) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let m = grid(name);
        let d = design(&m, kc);
        for (mode, secondary) in [
            (ControlMode::Dissipativity, false),
            (ControlMode::Dissipativity, true),
            (ControlMode::Droop, false),
        ] {
            let mut p = ideal(&d);
            p.mode = mode;
            let mut u = Inputs::from_microgrid(&m);
            u.layers.secondary = secondary;
            u.w_v[0] = 0.7;
            u.w_line[1] = -0.2;
            let h = 1e-3;
            let mut sim = Simulator::new(&m);
            let mut s = perturbed(&d);
            s.delta = 0.3;
            let (a, c) = sim.linear_part(&p, &u).unwrap();
            let mc = expm::zoh_step_matrix(&a, h).unwrap();
            let n = a.nrows();
            let mut reference = DVector::from_vec(s.to_vec());
            for k in 0..6 {
                let xc = DVector::from_iterator(2 * n, reference.iter().chain(c.iter()).copied());
                reference = &mc * xc;
                if k % 2 == 0 {
                    sim.step(&mut s, &p, &u, h).unwrap();
                } else {
                    // the same step through `step` on a clone: the same bits
                    let (mut other, mut t) = (sim.clone(), s.clone());
                    other.step(&mut t, &p, &u, h).unwrap();
                    let stats = sim.step_again(&mut s, h).expect("held").unwrap();
                    assert!(stats.exact);
                    assert_eq!(s, t, "{name} {mode:?} {secondary}: step {k}");
                }
                let err = (DVector::from_vec(s.to_vec()) - &reference).amax() / reference.amax();
                assert!(
                    err < 1e-14,
                    "{name} {mode:?} {secondary}: step {k}: {err:e}"
                );
            }
            // the identity tail: z (secondary off) and δ (paper's mode) have no dynamics;
            // in droop mode δ is the last state and active, so there is no tail
            let active = match (mode, secondary) {
                (ControlMode::Dissipativity, false) => 3 * m.n_dgs() + m.n_lines(),
                (ControlMode::Dissipativity, true) => n - 1,
                (ControlMode::Droop, _) => n,
            };
            assert_eq!(
                sim.held_block(),
                Some(active),
                "{name} {mode:?} {secondary}"
            );
            // another h, a non-finite state, a constant-power step: no held step
            assert!(sim.step_again(&mut s.clone(), 2e-3).is_none());
            let mut bad = s.clone();
            bad.v[0] = f64::NAN;
            assert!(sim.step_again(&mut bad, h).is_none());
            u.load_p[0] = 100.0;
            sim.step(&mut s, &p, &u, h).unwrap();
            assert!(sim.step_again(&mut s.clone(), h).is_none());
            // a refused step clears it as well
            u.load_p[0] = 0.0;
            sim.step(&mut s, &p, &u, h).unwrap();
            assert!(sim.step_again(&mut s.clone(), h).is_some());
            u.load_y[0] = -1.0;
            assert!(sim.step(&mut s, &p, &u, h).is_err());
            assert!(sim.step_again(&mut s.clone(), h).is_none());
        }
    }
}

/// The steady start with the file's loads and every layer on is the design's equilibrium
/// (V = V_r, I_t = I_tE, I_l = Ī_E, v = 0), whatever the start values of V, I_t, I_l, and
/// a second of exact steps keeps it.
#[test]
fn the_steady_state_with_every_layer_on_is_the_design_equilibrium() {
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let Case {
            m,
            d,
            mut sim,
            p,
            u,
            ..
        } = case(name, k);
        let mut start = perturbed(&d);
        start.v_int.fill(0.0);
        start.z.fill(0.0);
        let want = equilibrium_state(&d);
        let s = sim.steady_state(&p, &u, &start, &want).unwrap();
        let x = s.to_vec();
        let w = want.to_vec();
        let err = (0..x.len())
            .filter(|&k| k % 3 != 2 || k >= 3 * m.n_dgs())
            .fold(0.0f64, |e, k| {
                e.max((x[k] - w[k]).abs() / w[k].abs().max(1.0))
            });
        eprintln!("{name}: steady start vs the design's equilibrium {err:.2e}");
        assert!(err < 1e-12, "{name}: {err:e}");
        // the integrators hold what the test design's load balance leaves (~1e-12 A):
        // kI v is a voltage of that order times R_t
        for i in 0..m.n_dgs() {
            let kv = p.ki[i] * s.v_int[i];
            assert!(kv.abs() < 1e-9, "{name}: DG{i} kI v = {kv}");
        }
        let mut after = s.clone();
        for _ in 0..1000 {
            sim.step(&mut after, &p, &u, 1e-3).unwrap();
        }
        assert!(
            rel_err(&after.to_vec(), &s.to_vec()) < 1e-12,
            "{name}: drift"
        );
    }
}

/// In every mode and layer set, with every input non-zero and start values away from
/// anything: the steady state is a root of the term-by-term equations, the states without
/// dynamics keep their start values, Σ z is conserved with the secondary layer on, and one
/// second of stepping keeps it. The sets without a steady state are refused naming the
/// states and the layers: with the steady-state and local layers off, nothing removes the
/// error that droop's δ (with its integrator on) or the secondary layer's z integrate.
#[test]
fn steady_states_are_roots_in_every_mode_and_layer_set() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 40.0);
    let mut sim = Simulator::new(&m);
    let mut start = perturbed(&d);
    start.delta = 0.3;
    let frozen_of = |sim: &Simulator, p: &Parameters, u: &Inputs| {
        let (a, c) = sim.linear_part(p, u).unwrap();
        (0..a.nrows())
            .filter(|&r| c[r] == 0.0 && a.row(r).iter().all(|v| *v == 0.0))
            .collect::<Vec<_>>()
    };
    let (mut solved, mut stable) = (0, 0);
    for mode in [ControlMode::Dissipativity, ControlMode::Droop] {
        for layers in all_layer_combinations() {
            let mut p = Parameters::from_design(&d);
            p.mode = mode;
            // the unlimited loop's roots (some of these busy points need a converter beyond
            // its limits: tests_limits checks that those are refused)
            p.limits.enabled = false;
            let mut u = busy_inputs(&m);
            u.layers = layers;
            let result = sim.steady_state(&p, &u, &start, &equilibrium_state(&d));
            let u_free = !layers.steady_state && !layers.local;
            if u_free && mode == ControlMode::Droop && layers.distributed {
                let e = result.unwrap_err().to_string();
                assert!(e.contains("no unique value of droop.delta"), "{e}");
                assert!(e.contains("control.mode = 2 (droop), layers.steady_state off, layers.local off, layers.distributed on"), "{e}");
                continue;
            }
            if u_free && mode == ControlMode::Dissipativity && layers.secondary {
                let e = result.unwrap_err().to_string();
                assert!(
                    e.contains("no unique value of DG1.z, DG2.z, DG3.z, DG4.z"),
                    "{e}"
                );
                continue;
            }
            let s = result.unwrap_or_else(|e| panic!("{mode:?} {layers:?}: {e}"));
            let x = s.to_vec();
            let f = sim.derivative(&x, &p, &u).unwrap();
            let frozen = frozen_of(&sim, &p, &u);
            let x0 = start.to_vec();
            for r in 0..x.len() {
                if frozen.contains(&r) {
                    assert_eq!(x[r], x0[r], "{mode:?} {layers:?}: state {r} kept");
                } else {
                    // |f| relative to the size of the terms it balances (x/τ, τ ~ 1 ms)
                    let scale = 1e3 * x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                    assert!(
                        f[r].abs() < 1e-11 * scale,
                        "{mode:?} {layers:?}: f[{r}] = {}",
                        f[r]
                    );
                }
            }
            if mode == ControlMode::Dissipativity && layers.secondary {
                let (sum, sum0) = (s.z.iter().sum::<f64>(), start.z.iter().sum::<f64>());
                assert!((sum - sum0).abs() < 1e-12, "{layers:?}: Σz {sum0} → {sum}");
            }
            // where the loop is stable (neutral modes included: Σ z), stepping keeps it
            let (a, _) = sim.linear_part(&p, &u).unwrap();
            let dynamic: Vec<usize> = (0..x.len()).filter(|r| !frozen.contains(r)).collect();
            if max_real_eig(&sub(&a, &dynamic)) < 1e-9 {
                let mut after = s.clone();
                for _ in 0..100 {
                    sim.step(&mut after, &p, &u, 1e-2).unwrap();
                }
                let drift = rel_err(&after.to_vec(), &x);
                assert!(drift < 1e-10, "{mode:?} {layers:?}: drift {drift:e}");
                stable += 1;
            }
            solved += 1;
        }
    }
    eprintln!("steady states: {solved} layer sets solved, {stable} of them stable");
    assert_eq!(solved, 28);
    assert!(stable >= 16, "{stable}");
}

/// Constant-power loads (and sources): Newton from the design's equilibrium lands on a root
/// of the nonlinear equations, on the branch of g the voltage is on, and the adaptive
/// stepper keeps it (for loads this test design's loop is stable at: at 4 × 600 W and more
/// the root exists and is unstable); loads the network cannot feed and a singular loop are refused with
/// the reason.
#[test]
fn constant_power_steady_states_and_the_refusals() {
    let Case {
        m, d, mut sim, p, ..
    } = case("paper-4dg.json", 40.0);
    let guess = equilibrium_state(&d);
    let start = State::zeros(4, m.n_lines());
    for watts in [150.0, -150.0, 300.0] {
        let mut u = cpl_inputs(&m, watts);
        u.layers.secondary = true;
        let s = sim.steady_state(&p, &u, &start, &guess).unwrap();
        let f = sim.derivative(&s.to_vec(), &p, &u).unwrap();
        let worst = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        eprintln!(
            "CPL {watts} W: max |f| at the steady state {worst:.2e}, V {:?}",
            s.v
        );
        assert!(worst < 1e-8, "{watts}: {f:?}");
        assert!(s.v.iter().all(|&v| v > p.cpl_v_th));
        let mut after = s.clone();
        for _ in 0..20 {
            sim.step(&mut after, &p, &u, 5e-2).unwrap();
        }
        let drift = rel_err(&after.to_vec(), &s.to_vec());
        assert!(drift < 1e-10, "{watts}: drift {drift:e}");
    }
    // far more power than the network can deliver: no root near the design's equilibrium
    let u = cpl_inputs(&m, 1e6);
    let e = sim
        .steady_state(&p, &u, &start, &guess)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("init.steady_state: no DC operating point: Newton's method"),
        "{e}"
    );
    assert!(e.contains("DG1.load.P = 1000000 W"), "{e}");
    // an integrator without gain
    let mut bp = p.clone();
    bp.ki[1] = 0.0;
    let u = Inputs::from_microgrid(&m);
    let e = sim
        .steady_state(&bp, &u, &start, &guess)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("DG2.v") && e.contains("DG2.kI = 0 with layers.local on"),
        "{e}"
    );
    assert!(e.contains("control.mode = 1 (dissipativity)"), "{e}");
}

/// A diverging run ends fast: steps of an unstable loop with constant-power loads fail
/// (with a reason that names the state or the substep cap) within a second of wall time,
/// both over many short steps and over one long step, instead of grinding through the
/// integrator's full substep budget. On ideal converters (with the limits on, the limits
/// keep the states bounded and such a loop ends on the substep cap instead).
#[test]
fn a_diverging_run_is_discarded_fast_with_a_reason() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 40.0);
    let mut sim = Simulator::new(&m);
    let mut p = Parameters::from_design(&d);
    p.limits.enabled = false;
    p.kp = vec![50.0; 4];
    let u = cpl_inputs(&m, 100.0);
    for h in [1e-4, 1e-2, 1.0] {
        let mut s = equilibrium_state(&d);
        s.v[0] *= 1.01;
        let start = std::time::Instant::now();
        let mut t = 0.0;
        let e = loop {
            match sim.step(&mut s, &p, &u, h) {
                Ok(_) => t += h,
                Err(e) => break e,
            }
            assert!(t < 100.0, "h = {h}: still running at t = {t} s");
        };
        let took = start.elapsed().as_secs_f64();
        let ModelError::Diverged { reason, .. } = &e else {
            panic!("h = {h}: {e}")
        };
        assert!(
            matches!(
                reason,
                Divergence::Absurd { .. } | Divergence::NonFinite { .. }
            ),
            "h = {h}: {reason}"
        );
        assert!(took < 1.0, "h = {h}: the discard took {took} s ({reason})");
        eprintln!("h = {h}: discarded at t = {t} s after {took:.3} s wall: {reason}");
    }
    // a stable but absurdly stiff plant (C_t = 1 pF: time constants of picoseconds) needs
    // more substeps than the cap allows: the step fails on the cap, fast
    let mut p = Parameters::from_design(&d);
    p.plant.c_t = vec![1e-12; 4];
    let mut s = equilibrium_state(&d);
    let start = std::time::Instant::now();
    let e = sim.step(&mut s, &p, &u, 1e-3).unwrap_err();
    let took = start.elapsed().as_secs_f64();
    assert!(
        matches!(
            e,
            ModelError::Diverged {
                reason: Divergence::SubstepCap { cap: 10_000 },
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("more than 10000 substeps"), "{e}");
    assert!(took < 1.0, "the capped step took {took} s");
    eprintln!("stiff: failed after {took:.3} s wall: {e}");
}

/// The current feedback kC moves no equilibrium: at loads away from the design's, in both
/// control modes, the steady state with kC ≠ 0 has the voltages and currents of kC = 0,
/// and only the integrators differ, by `v_i(kC) − v_i(0) = −kC_i (I_ti − I_tE,i) / kI_i`
/// (the offset the integrator takes up); the steady state is a fixed point of the step.
#[test]
fn the_current_feedback_moves_no_equilibrium_voltage_or_current() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 40.0);
    let mut sim = Simulator::new(&m);
    let n = m.n_dgs();
    let mut u = Inputs::from_microgrid(&m);
    for (i, y) in u.load_y.iter_mut().enumerate() {
        *y *= 1.0 + 0.1 * (i + 1) as f64;
    }
    for mode in [ControlMode::Dissipativity, ControlMode::Droop] {
        let mut p0 = Parameters::from_design(&d);
        p0.mode = mode;
        let mut p1 = p0.clone();
        p1.kc = (0..n).map(|i| -0.4 - 0.3 * i as f64).collect();
        let start = equilibrium_state(&d);
        let s0 = sim.steady_state(&p0, &u, &start, &start).unwrap();
        let s1 = sim.steady_state(&p1, &u, &start, &start).unwrap();
        for i in 0..n {
            let i_te = m.i_rated()[i] * d.equilibrium.i_s;
            assert!((s1.v[i] - s0.v[i]).abs() < 1e-9, "{mode:?} V{i}");
            assert!((s1.i_t[i] - s0.i_t[i]).abs() < 1e-9, "{mode:?} I_t{i}");
            assert!((s0.i_t[i] - i_te).abs() > 0.1, "the loads moved I_t{i}");
            let shift = -p1.kc[i] * (s0.i_t[i] - i_te) / p1.ki[i];
            let got = s1.v_int[i] - s0.v_int[i];
            assert!(
                (got - shift).abs() < 1e-9 * shift.abs().max(1.0),
                "{mode:?} v{i}: {got} vs {shift}"
            );
        }
        for l in 0..m.n_lines() {
            assert!((s1.i_line[l] - s0.i_line[l]).abs() < 1e-9, "{mode:?} L{l}");
        }
        let mut s = s1.clone();
        for _ in 0..10 {
            sim.step(&mut s, &p1, &u, 0.1).unwrap();
        }
        let err = rel_err(&s.to_vec(), &s1.to_vec());
        assert!(err < 1e-9, "{mode:?}: the steady state drifts {err:e}");
    }
}

/// Every run of `others` ends where the reference run `a` does, to `tol` relative.
pub(crate) fn assert_agree_with(a: &[f64], others: [(&[f64], &str); 3], tol: f64) {
    for (other, label) in others {
        let err = rel_err(other, a);
        assert!(err < tol, "{label}: {err:e}");
    }
}
