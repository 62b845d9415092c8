//! Tests of the closed loop's equations: the state vector's round trip, the affine form
//! `x' = A x + c` against the term-by-term right-hand side, the Jacobian with every layer
//! on against the certified error matrix of [`equations`], the design equilibrium as a
//! fixed point (also of a designer-written design), stability in every mode, switched-off
//! layers, and a negative load as an injection.
//!
//! Uses: the shared set-up of [`super`] (test design, perturbed states, busy inputs).

use super::*;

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
