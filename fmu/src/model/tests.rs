//! Tests of the closed loop against independent computations: the error system of
//! [`equations`], a term-by-term right-hand side integrated by classical RK4 with a tiny
//! fixed step, and properties that must hold (fixed points, invariants, h-independence).

use super::closed_loop::{ii, iint, iv};
use super::equations::{self, Gains};
use super::*;
use crate::microgrid::Microgrid;
use nalgebra::{DMatrix, DVector};

fn grid(name: &str) -> Microgrid {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(name);
    Microgrid::from_path(&path).unwrap()
}

/// A design built here from first principles: Theorem 1's equilibrium conditions solved
/// directly (V_r from the load balance with the mean of V_r at v_nominal), triple-pole PI
/// gains, and consensus gains `k_consensus` on every physical neighbour pair.
fn design(m: &Microgrid, k_consensus: f64) -> Design {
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
    let mut x = x.to_vec();
    let dt = h / steps as f64;
    let n = x.len();
    let mut y = vec![0.0; n];
    for _ in 0..steps {
        let k1 = sim.derivative(&x, p, u);
        for i in 0..n {
            y[i] = x[i] + 0.5 * dt * k1[i];
        }
        let k2 = sim.derivative(&y, p, u);
        for i in 0..n {
            y[i] = x[i] + 0.5 * dt * k2[i];
        }
        let k3 = sim.derivative(&y, p, u);
        for i in 0..n {
            y[i] = x[i] + dt * k3[i];
        }
        let k4 = sim.derivative(&y, p, u);
        for i in 0..n {
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
    x
}

/// Largest component error relative to the state's scale (max |x| over the voltages and
/// currents), the figure the tolerances below are stated in.
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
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
            let (a, c) = sim.linear_part(&p, &u);
            let affine = &a * DVector::from_column_slice(&x) + &c;
            let direct = sim.derivative(&x, &p, &u);
            let err = rel_err(affine.as_slice(), &direct);
            assert!(err < 1e-13, "{mode:?} {layers:?}: {err:e}");
        }
    }
}

#[test]
fn jacobian_with_every_layer_on_is_the_certified_error_matrix() {
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let m = grid(name);
        let d = design(&m, k);
        let sim = Simulator::new(&m);
        let p = Parameters::from_design(&d);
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
            let (fp, fm) = (sim.derivative(&xp, &p, &u), sim.derivative(&xm, &p, &u));
            for i in 0..ns {
                jac[(i, j)] = (fp[i] - fm[i]) / (2.0 * step);
            }
        }
        let gains = Gains {
            kp: p.kp.clone(),
            ki: p.ki.clone(),
            k: p.k.clone(),
        };
        let y = DVector::from_vec(u.load_y.clone());
        let certified = equations::error_system_with_loads(&m, &y, &gains).A;
        let ne = certified.nrows();
        let block = jac.view((0, 0), (ne, ne)).into_owned();
        let err = (&block - &certified).amax() / certified.amax();
        assert!(err < 1e-9, "{name}: {err:e}");
        // the assembled A is the same matrix, and the extra states do not feed back
        let (a, _) = sim.linear_part(&p, &u);
        let err = (a.view((0, 0), (ne, ne)) - &certified).amax() / certified.amax();
        assert!(err < 1e-15, "{name}: assembled {err:e}");
        assert_eq!(a.view((0, ne), (ne, ns - ne)).amax(), 0.0);
        assert_eq!(a.view((ne, 0), (ns - ne, ns)).amax(), 0.0);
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
        assert!(err < 1e-12, "{mode:?} secondary {secondary}: {err:e}");
    }
}

#[test]
fn results_do_not_depend_on_the_step_size() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 40.0);
    let mut sim = Simulator::new(&m);
    let p = Parameters::from_design(&d);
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
    assert!(err < 1e-12, "10 × 1e-4 vs 1e-3: {err:e}");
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
    assert!(rel_err(&b, &a) < 1e-11, "{:e}", rel_err(&b, &a));
    assert!(rel_err(&c, &a) < 1e-11, "{:e}", rel_err(&c, &a));
}

#[test]
fn the_design_equilibrium_is_a_fixed_point() {
    for (name, k) in [("paper-4dg.json", 40.0), ("paper-10dg.json", 250.0)] {
        let m = grid(name);
        let d = design(&m, k);
        let mut sim = Simulator::new(&m);
        let p = Parameters::from_design(&d);
        let mut u = Inputs::from_microgrid(&m);
        u.layers.secondary = true;
        let x0 = equilibrium_state(&d);
        let f = sim.derivative(&x0.to_vec(), &p, &u);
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
        let (a, _) = sim.linear_part(&p, &u);
        let paper = max_real_eig(&sub(&a, &base));
        assert!(paper < 0.0, "{name}: paper's loop {paper}");
        // secondary on: z joins; Σ z is conserved, so exactly one eigenvalue is 0
        u.layers.secondary = true;
        let (a, _) = sim.linear_part(&p, &u);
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
        let (a, _) = sim.linear_part(&p, &u);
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
    let p = Parameters::from_design(&d);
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
                assert_eq!(x[iint(i)], x0v[iint(i)], "{layers:?}: integrator {i} moved");
            }
        } else {
            assert!((0..n).any(|i| x[iint(i)] != x0v[iint(i)]));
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
        let y: Vec<f64> = (0..n).map(|i| x0v[ii(i)] / m.i_rated()[i]).collect();
        for i in 0..n {
            let shift = if layers.secondary {
                let e: f64 = (0..n).map(|j| p.secondary.a[(i, j)] * (y[i] - y[j])).sum();
                x0.z[i] - p.secondary.k_p * e
            } else {
                0.0
            };
            let vr = p.v_ref[i] + shift;
            let mut want = 0.0;
            if layers.steady_state {
                want += vr + m.dgs[i].r_t * m.i_rated()[i] * p.i_s;
            }
            if layers.local {
                want += p.kp[i] * (x0v[iv(i)] - vr) + p.ki[i] * x0.v_int[i];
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
