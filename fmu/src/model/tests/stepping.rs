//! Tests of the exact ZOH step: against an independent RK4 integration, independence of
//! the step size, the step-matrix cache (per h, per matrix, per plant data), the panel
//! kernel against the plain product of `expm::zoh_step_matrix` and `step_again` against
//! `step`; the rough timing figures and the trajectory dump for the outside cross-check
//! (both ignored by default).
//!
//! Uses: the shared set-up and the RK4 reference of [`super`].

use super::*;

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
