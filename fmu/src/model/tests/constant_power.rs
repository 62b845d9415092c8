//! Tests of the adaptive step with constant-power loads: accuracy against a fine RK4
//! reference (also per component, the figure the pytest cross-checks use), independence of
//! the step size, stiff consensus gains, bit-exact reproduction from a restored state, and
//! the fast end of a diverging run with its reason.
//!
//! Uses: the shared set-up, the RK4 reference and the constant-power inputs of [`super`].

use super::*;

/// Largest component error, each component relative to its own magnitude (floored at
/// 1e-6), the stricter figure the pytest cross-checks use.
fn rel_err_per_component(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs() / y.abs().max(1e-6)))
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
