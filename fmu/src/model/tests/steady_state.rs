//! Tests of the DC operating point ([`Simulator::steady_state`]): the design equilibrium
//! with every layer on, roots of the term-by-term equations in every mode and layer set
//! (and the refused sets), constant-power loads and the refusals, and the current
//! feedback kC moving no equilibrium voltage or current.
//!
//! Uses: the shared set-up of [`super`] (test design, busy and constant-power inputs).

use super::*;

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
