//! Tests of the converter limits ([`super::limits`]) and of the no-limit certificate
//! ([`super::margin`]): properties that must hold whatever the implementation (limits
//! respected, step-size independence, bit-exact restore, boundedness, soundness of the
//! certificate against a finely sampled exact trajectory, consistency of modes and
//! surfaces). The accuracy against an independent stiff reference (scipy Radau with event
//! location, written from the equations) is in tests/python/test_fmu_limits.py.

use super::equations::{int_index, it_index, v_index};
use super::limits::{DgMode, LimitMode, LimitModel};
use super::tests::{assert_agree_with, design, grid, ideal, rel_err};
use super::*;
use crate::design::limits::default_tracking;
use crate::design::Design;
use crate::microgrid::Microgrid;

/// The test design with the local gains of the designer's certified paper-4dg design
/// (kP ≈ −34, kI ≈ −490: a 1 V sag asks for 34 V more, so the command saturates early),
/// weak consensus gains, and the anti-windup's rule at these gains.
fn strong(m: &Microgrid) -> (Design, Parameters) {
    let d = design(m, 1.0);
    let mut p = Parameters::from_design(&d);
    p.kp = vec![-34.0; m.n_dgs()];
    p.ki = vec![-490.0; m.n_dgs()];
    p.limits.t_aw = default_tracking(&p.kp, &p.ki);
    (d, p)
}

fn equilibrium(d: &Design) -> State {
    let m = &d.microgrid;
    let mut s = State::zeros(m.n_dgs(), m.n_lines());
    s.v = d.equilibrium.v_ref.clone();
    s.i_t = d.equilibrium.i_t.clone();
    s.i_line = d.equilibrium.i_line.clone();
    s
}

/// Every output at a communication point within the limits (relative slack `tol`), and the
/// `limit` code consistent with what u and I_t show.
fn assert_within_limits(out: &Outputs, p: &Parameters, tol: f64, what: &str) {
    for i in 0..out.u.len() {
        let (v_in, i_max) = (p.limits.v_in[i], p.limits.i_max[i]);
        assert!(
            out.u[i] >= 0.0 && out.u[i] <= v_in,
            "{what}: u_{i} = {}",
            out.u[i]
        );
        assert!(
            out.i_t[i].abs() <= i_max * (1.0 + tol),
            "{what}: I_t{i} = {} > {i_max}",
            out.i_t[i]
        );
        match out.limit[i] {
            2 => assert!(
                (out.i_t[i].abs() - i_max).abs() <= 1e-6 * i_max,
                "{what}: limit 2 but I_t{i} = {}",
                out.i_t[i]
            ),
            1 => assert!(
                out.u[i] == 0.0 || out.u[i] == v_in,
                "{what}: limit 1 but u_{i} = {}",
                out.u[i]
            ),
            0 => assert!(
                out.u[i] > 0.0 && out.u[i] < v_in && out.i_t[i].abs() < i_max,
                "{what}: limit 0 but u_{i} = {}, I_t{i} = {}",
                out.u[i],
                out.i_t[i]
            ),
            c => panic!("{what}: limit code {c}"),
        }
    }
}

#[test]
fn far_from_the_limits_the_limited_model_is_the_exact_step_bit_for_bit() {
    for name in ["paper-4dg.json", "paper-10dg.json"] {
        let m = grid(name);
        let (d, p) = strong(&m);
        let mut off = p.clone();
        off.limits.enabled = false;
        let mut u = Inputs::from_microgrid(&m);
        let (mut a, mut b) = (equilibrium(&d), equilibrium(&d));
        a.v[0] += 0.05;
        b.v[0] += 0.05;
        let (mut sa, mut sb) = (Simulator::new(&m), Simulator::new(&m));
        for k in 0..300 {
            if k == 100 {
                u.load_i[1] += 1.0; // a load step within rating
            }
            let h = if k % 4 == 3 { 3.7e-4 } else { 1e-3 };
            let held = k % 2 == 1 && k != 101;
            let (ra, rb) = if held {
                (
                    sa.step_again(&mut a, h)
                        .unwrap_or_else(|| sa.step(&mut a, &p, &u, h)),
                    sb.step_again(&mut b, h)
                        .unwrap_or_else(|| sb.step(&mut b, &off, &u, h)),
                )
            } else {
                (sa.step(&mut a, &p, &u, h), sb.step(&mut b, &off, &u, h))
            };
            assert!(ra.unwrap().exact, "{name}: step {k} was not exact");
            rb.unwrap();
            assert_eq!(a, b, "{name}: step {k}");
            assert!(sa.outputs(&a, &p, &u).limit.iter().all(|&l| l == 0));
        }
    }
}

/// From 0 V the converters hold the inrush at i_max; with the anti-windup's rule the
/// command leaves the limit as soon as the voltage no longer needs it, so the voltages
/// come up without overshooting V_r (the rule of thumb T = |kP/kI|/2 before overshot
/// 0.7 V on paper-4dg), and the integrators' remaining deficit is recovered at the PI's own
/// pace: these weak gains' integral time |kP/kI| ≈ 70 ms leaves the last 0.05 V for about
/// 0.5 s (limits.rs, "What it leaves").
#[test]
fn a_start_up_from_zero_holds_the_inrush_at_i_max_and_respects_every_limit() {
    for name in ["paper-4dg.json", "paper-10dg.json"] {
        let m = grid(name);
        let (d, p) = strong(&m);
        let u = Inputs::from_microgrid(&m);
        let mut sim = Simulator::new(&m);
        let mut s = State::zeros(m.n_dgs(), m.n_lines());
        let (mut seen_current, mut seen_voltage) = (false, false);
        let mut overshoot: f64 = 0.0;
        for k in 0..600 {
            sim.step(&mut s, &p, &u, 1e-3).unwrap();
            let out = sim.outputs(&s, &p, &u);
            assert_within_limits(&out, &p, 1e-9, &format!("{name} step {k}"));
            seen_current |= out.limit.contains(&2);
            seen_voltage |= out.limit.contains(&1);
            for i in 0..m.n_dgs() {
                overshoot = overshoot.max(s.v[i] - d.equilibrium.v_ref[i]);
            }
        }
        assert!(seen_current && seen_voltage, "{name}");
        assert!(overshoot < 0.1, "{name}: overshoot {overshoot} V");
        // the layers take over: back at the references, every DG free
        let out = sim.outputs(&s, &p, &u);
        assert!(out.limit.iter().all(|&l| l == 0), "{name}: {:?}", out.limit);
        for i in 0..m.n_dgs() {
            assert!(
                (s.v[i] - d.equilibrium.v_ref[i]).abs() < 0.05,
                "{name}: V_{i} = {}",
                s.v[i]
            );
        }
    }
}

/// A 60 ms start-up (tens of mode changes) on a step grid of h (the last step shortened).
fn start_up(sim: &mut Simulator, p: &Parameters, u: &Inputs, h: f64) -> (Vec<f64>, usize) {
    let n = p.v_ref.len();
    let nl = u.w_line.len();
    let mut s = State::zeros(n, nl);
    let (mut t, t_end, mut substeps) = (0.0, 0.06, 0);
    while t < t_end - 1e-12 {
        let step = h.min(t_end - t);
        substeps += sim.step(&mut s, p, u, step).unwrap().substeps;
        t += step;
    }
    (s.to_vec(), substeps)
}

#[test]
fn limited_trajectories_do_not_depend_on_the_step_size() {
    let m = grid("paper-4dg.json");
    let (_, p) = strong(&m);
    let u = Inputs::from_microgrid(&m);
    let mut sim = Simulator::new(&m);
    let (a, sa) = start_up(&mut sim, &p, &u, 1e-3);
    let (b, sb) = start_up(&mut sim, &p, &u, 1e-4);
    let (c, sc) = start_up(&mut sim, &p, &u, 3.7e-4);
    let (e, se) = start_up(&mut sim, &p, &u, 0.06);
    eprintln!(
        "limited start-up: 1e-4 vs 1e-3 {:.2e}, 3.7e-4 vs 1e-3 {:.2e}, one step vs 1e-3 {:.2e}; substeps {sa} {sb} {sc} {se}",
        rel_err(&b, &a),
        rel_err(&c, &a),
        rel_err(&e, &a)
    );
    // FMU-INTERFACE.md: the same schedule gives the same trajectory to 1e-9 relative
    assert_agree_with(&a, [(&b, "1e-4"), (&c, "3.7e-4"), (&e, "one step")], 1e-9);
}

#[test]
fn a_restored_state_continues_bit_for_bit_inside_a_limit() {
    let m = grid("paper-4dg.json");
    let (_, p) = strong(&m);
    let u = Inputs::from_microgrid(&m);
    let mut sim = Simulator::new(&m);
    let mut s = State::zeros(4, 4);
    // 3 ms in: every DG current-limited
    for _ in 0..3 {
        sim.step(&mut s, &p, &u, 1e-3).unwrap();
    }
    assert!(sim.outputs(&s, &p, &u).limit.iter().all(|&l| l == 2));
    let saved = s.to_vec();
    let mut tail = Vec::new();
    for _ in 0..20 {
        sim.step(&mut s, &p, &u, 1e-3).unwrap();
        tail.push(s.to_vec());
    }
    let mut fresh = Simulator::new(&m);
    let mut r = State::from_slice(4, 4, &saved).unwrap();
    for want in &tail {
        fresh.step(&mut r, &p, &u, 1e-3).unwrap();
        assert_eq!(
            r.to_vec().iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            want.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
    }
}

/// The free region's bounds at x: min over DGs of c_i, v_in − c_i, i_max − |I_ti|.
fn free_margin(sim: &Simulator, x: &[f64], p: &Parameters, u: &Inputs) -> f64 {
    let n = p.v_ref.len();
    let c = sim.plant().control(p, u, x);
    (0..n)
        .map(|i| {
            c[i].min(p.limits.v_in[i] - c[i])
                .min(p.limits.i_max[i] - x[it_index(i)].abs())
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn the_certificate_never_passes_a_step_that_touches_a_limit_within_it() {
    // states around the limits, steps of several h: whenever the step is exact (the
    // certificate passed), a finely sampled exact trajectory of the ideal converters stays
    // inside the free region; and steps that leave it within, not at their ends, exist
    // here and are never exact
    let m = grid("paper-4dg.json");
    let (d, p) = strong(&m);
    let u = Inputs::from_microgrid(&m);
    let ip = {
        let mut q = p.clone();
        q.limits.enabled = false;
        q
    };
    let mut seed = 99u64;
    let mut next = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let (mut exact, mut inside_violations, mut checked) = (0, 0, 0);
    for trial in 0..400 {
        let mut s = equilibrium(&d);
        for i in 0..4 {
            s.v[i] += 2.0 * next();
            s.i_t[i] += 14.0 * next();
            s.v_int[i] += 0.004 * next();
        }
        let h = [2e-4, 1e-3, 4e-3][trial % 3];
        let x0 = s.to_vec();
        if free_margin(&Simulator::new(&m), &x0, &p, &u) <= 0.0 {
            continue;
        }
        let mut sim = Simulator::new(&m);
        let mut stepped = s.clone();
        let stats = sim.step(&mut stepped, &p, &u, h).unwrap();
        // the fine exact trajectory of the unlimited loop
        let mut fine = Simulator::new(&m);
        let mut f = s.clone();
        let mut lowest = f64::INFINITY;
        for _ in 0..200 {
            fine.step(&mut f, &ip, &u, h / 200.0).unwrap();
            lowest = lowest.min(free_margin(&fine, &f.to_vec(), &ip, &u));
        }
        let end = free_margin(&fine, &f.to_vec(), &ip, &u);
        checked += 1;
        if stats.exact {
            exact += 1;
            assert!(
                lowest > 0.0,
                "trial {trial}: certified, but the margin reaches {lowest}"
            );
        }
        if lowest <= 0.0 && end > 0.0 {
            inside_violations += 1;
            assert!(!stats.exact);
        }
    }
    eprintln!("certificate: {checked} steps from the free region, {exact} exact, {inside_violations} touch a limit only inside the step");
    assert!(
        exact > 50 && inside_violations > 0,
        "{exact} {inside_violations}"
    );
}

#[test]
fn the_integrators_stay_bounded_through_an_overload_and_recover() {
    // three times the design's loads: far beyond the DGs' capacity, every DG current-limited
    for (mode, secondary) in [
        (ControlMode::Dissipativity, false),
        (ControlMode::Dissipativity, true),
        (ControlMode::Droop, false),
    ] {
        let m = grid("paper-4dg.json");
        let (d, mut p) = strong(&m);
        p.mode = mode;
        let mut u = Inputs::from_microgrid(&m);
        u.layers.secondary = secondary;
        let normal = u.clone();
        for i in 0..4 {
            u.load_y[i] *= 3.0;
            u.load_i[i] *= 3.0;
        }
        let mut sim = Simulator::new(&m);
        let mut s = equilibrium(&d);
        let run = |sim: &mut Simulator, s: &mut State, u: &Inputs, seconds: f64| {
            for _ in 0..(seconds / 1e-2).round() as usize {
                sim.step(s, &p, u, 1e-2).unwrap();
            }
        };
        // droop's own equilibrium differs from the design's: settle first
        run(&mut sim, &mut s, &normal, 2.0);
        let before = s.clone();
        run(&mut sim, &mut s, &u, 1.0);
        let mid = s.clone();
        run(&mut sim, &mut s, &u, 2.0);
        let out = sim.outputs(&s, &p, &u);
        assert!(
            out.limit.iter().all(|&l| l == 2),
            "{mode:?}: {:?}",
            out.limit
        );
        // bounded: the integrators have converged, not grown, over the last 2 s
        // (winding up, v_i would move by |V_i − V*_i| ≈ 10 V·s, δ by k_avg |V_nom − V_avg|
        // ≈ 100 V over these 2 s)
        for i in 0..4 {
            assert!(
                (s.v_int[i] - mid.v_int[i]).abs() < 1e-3,
                "{mode:?} {secondary}: v_{i} {} → {}",
                mid.v_int[i],
                s.v_int[i]
            );
            assert!((s.z[i] - mid.z[i]).abs() < 1e-3, "{mode:?}: z_{i}");
        }
        assert!(
            (s.delta - mid.delta).abs() < 1e-3,
            "{mode:?}: δ {} → {}",
            mid.delta,
            s.delta
        );
        // the secondary layer's tracking is zero-sum: Σz is still what it was
        let (sum, sum0): (f64, f64) = (s.z.iter().sum(), before.z.iter().sum());
        assert!((sum - sum0).abs() < 1e-9, "{mode:?}: Σz {sum0} → {sum}");
        // recovery: within 0.5 s every voltage is within 1 % of where it was before
        let mut t = 0.0;
        let mut last_outside = 0.0;
        while t < 1.0 {
            sim.step(&mut s, &p, &normal, 1e-3).unwrap();
            t += 1e-3;
            if (0..4).any(|i| (s.v[i] - before.v[i]).abs() > 0.01 * before.v[i]) {
                last_outside = t;
            }
        }
        eprintln!(
            "overload {mode:?} secondary {secondary}: back within 1 % after {last_outside:.3} s"
        );
        // droop's recovery follows its restoration, k_avg = 5 1/s: three of its time
        // constants; the paper's controller within 0.5 s
        let allowed = match mode {
            ControlMode::Droop => 3.0 / p.droop.k_avg,
            ControlMode::Dissipativity => 0.5,
        };
        assert!(
            last_outside < allowed,
            "{mode:?} {secondary}: {last_outside}"
        );
    }
}

#[test]
fn modes_surfaces_and_fields_agree() {
    // at random states: (1) every surface of the mode the state is in is on the mode's
    // side; (2) the limited field equals the unlimited one for free DGs and is continuous
    // across the exit of the current limit and the saturation surfaces
    let m = grid("paper-4dg.json");
    let (d, p) = strong(&m);
    let sim = Simulator::new(&m);
    let plant = sim.plant();
    let mut seed = 7u64;
    let mut next = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let mut u = Inputs::from_microgrid(&m);
    u.w_c = vec![0.3, -0.2, 0.0, 0.1];
    let (a, c) = sim.linear_part(&p, &u).unwrap();
    let lm = LimitModel::new(plant, &p, &u.w_c, &a, &c);
    let mut surf = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for _ in 0..2000 {
        let mut s = equilibrium(&d);
        for i in 0..4 {
            s.v[i] += 6.0 * next();
            s.v_int[i] += 0.2 * next();
            // the admissible currents: within the limit or on it
            let i_max = p.limits.i_max[i];
            s.i_t[i] = if next() > 0.2 {
                i_max * if next() > 0.0 { 1.0 } else { -1.0 }
            } else {
                2.0 * i_max * next()
            };
        }
        let x = s.to_vec();
        let modes = lm.modes(&x);
        seen.extend(modes.dg.iter().copied());
        surf.clear();
        lm.surfaces(&modes, 0, &mut surf);
        for sf in &surf {
            assert!(
                sf.value(&x) >= -sf.tol,
                "{modes:?}: surface {} = {}",
                sf.id,
                sf.value(&x)
            );
        }
        // the output's u and limit code agree with the modes
        let out = sim.outputs(&s, &p, &u);
        for i in 0..4 {
            assert_eq!(out.limit[i], modes.dg[i].code());
        }
    }
    for mode in [
        DgMode::Free,
        DgMode::Above,
        DgMode::Below,
        DgMode::High,
        DgMode::Low,
    ] {
        assert!(seen.contains(&mode), "{mode:?} never drawn");
    }
    // continuity at the exit of the current limit: a state with I = i_max and c = u^+
    let mut s = equilibrium(&d);
    s.i_t[0] = p.limits.i_max[0];
    let x = s.to_vec();
    let cmd = |x: &[f64]| sim.plant().control(&p, &u, x)[0];
    // move v_1 until c_1 = u^+ = V + R i_max − w_c (c is affine in v_1 with slope kI)
    let target = s.v[0] + m.dgs[0].r_t * p.limits.i_max[0] - u.w_c[0];
    let mut y = x.clone();
    y[int_index(0)] += (target - cmd(&x)) / p.ki[0];
    assert!((cmd(&y) - target).abs() < 1e-9);
    let field = |modes: &LimitMode| {
        let mut dx = sim.derivative(&y, &p, &u).unwrap();
        let mut scratch = vec![0.0; 4];
        lm.limit_field(&y, modes, &mut scratch, &mut dx);
        dx
    };
    let mut free = lm.modes(&y);
    free.dg[0] = DgMode::Free;
    let mut high = free.clone();
    high.dg[0] = DgMode::High;
    let (f, g) = (field(&free), field(&high));
    let scale = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let gap = f
        .iter()
        .zip(&g)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        gap < 1e-9 * scale,
        "jump {gap} across the exit of the current limit"
    );
    assert_eq!(g[it_index(0)], 0.0, "I_t' is exactly 0 on the limit");
    assert!(g[v_index(0)] != 0.0);
}

#[test]
fn bad_limits_are_refused_by_name() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 0.0);
    let sim = Simulator::new(&m);
    let s = equilibrium(&d);
    let u = Inputs::from_microgrid(&m);
    for (field, value, want) in [
        ("v_in", 0.0, "DG2.v_in must be finite and > 0, got 0"),
        ("v_in", f64::NAN, "DG2.v_in must be finite and > 0, got NaN"),
        ("i_max", -1.0, "DG2.i_max must be finite and > 0, got -1"),
    ] {
        let mut p = ideal(&d);
        match field {
            "v_in" => p.limits.v_in[1] = value,
            _ => p.limits.i_max[1] = value,
        }
        let e = sim.check(&s, &p, &u).unwrap_err().to_string();
        assert_eq!(e, want);
    }
}

/// A steady state of the unlimited loop that needs a converter beyond a limit is refused
/// with the DG and the numbers; the same inputs with the limits off, or with loads the
/// converters can carry, are solved.
#[test]
fn a_steady_state_beyond_a_limit_is_refused() {
    let m = grid("paper-4dg.json");
    let d = design(&m, 0.0);
    let sim = Simulator::new(&m);
    let s = equilibrium(&d);
    let p = Parameters::from_design(&d);
    let mut u = Inputs::from_microgrid(&m);
    assert!(sim.steady_state(&p, &u, &s, &s).is_ok());
    // DG3's resistive load three times over: its converter current passes 1.5 I_rated
    u.load_y[2] *= 3.0;
    let e = sim.steady_state(&p, &u, &s, &s).unwrap_err().to_string();
    assert!(
        e.contains("DG3.I_t = ") && e.contains("beyond i_max"),
        "{e}"
    );
    let x = sim.steady_state(&ideal(&d), &u, &s, &s).unwrap();
    assert!(
        x.i_t[2].abs() > p.limits.i_max[2],
        "the unlimited point is beyond: {x:?}"
    );
}

/// The saturated loop exposed to designers ([`equations::SaturatedLoop`], error
/// coordinates, (S1)–(S3)) is the simulator's limited right-hand side: at random states
/// around the design's equilibrium — currents on their limits, commands saturated at 0 or
/// v_in, free — with disturbances, its modes are the simulator's and its field equals the
/// simulator's unlimited field (term by term, [`Simulator::derivative`]) turned into the
/// limited one by the limit model, for every error state. The design carries strong local
/// gains with current feedback and consensus, so every mode is drawn.
#[test]
fn the_exposed_saturated_loop_reproduces_the_simulators_limited_field() {
    use super::equations::{ConverterMode, SaturatedLoop};
    for name in ["paper-4dg.json", "paper-10dg.json"] {
        let m = grid(name);
        let n = m.n_dgs();
        let mut d = design(&m, 1.0);
        for (i, g) in d.local.iter_mut().enumerate() {
            g.kp = -34.0 - i as f64;
            g.ki = -490.0 + 7.0 * i as f64;
            g.kc = Some(-2.0);
        }
        let p = Parameters::from_design(&d);
        let sim = Simulator::new(&m);
        let mut u = Inputs::from_microgrid(&m);
        let mut seed = 11u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for i in 0..n {
            u.w_c[i] = 0.4 * next();
            u.w_v[i] = 0.2 * next();
        }
        for l in 0..m.n_lines() {
            u.w_line[l] = 0.1 * next();
        }
        let mut w = Vec::new();
        for i in 0..n {
            w.extend_from_slice(&[u.w_v[i], u.w_c[i]]);
        }
        w.extend_from_slice(&u.w_line);
        let exposed = SaturatedLoop::new(&d, &m.load_conductance(), &p.limits);
        let (a, c) = sim.linear_part(&p, &u).unwrap();
        let lm = LimitModel::new(sim.plant(), &p, &u.w_c, &a, &c);
        let ne = 3 * n + m.n_lines();
        let mut seen = std::collections::HashSet::new();
        for _ in 0..500 {
            let mut s = equilibrium(&d);
            for i in 0..n {
                s.v[i] += 8.0 * next();
                s.v_int[i] += 0.2 * next();
                let i_max = p.limits.i_max[i];
                s.i_t[i] = if next() > 0.1 {
                    i_max * if next() > 0.0 { 1.0 } else { -1.0 }
                } else {
                    2.0 * i_max * next()
                };
            }
            for l in 0..m.n_lines() {
                s.i_line[l] += 2.0 * next();
            }
            let x = s.to_vec();
            let eq = equilibrium(&d).to_vec();
            let xe: Vec<f64> = (0..ne).map(|k| x[k] - eq[k]).collect();
            let modes = lm.modes(&x);
            let exposed_modes: Vec<ConverterMode> =
                (0..n).map(|i| exposed.mode_of(i, &xe, u.w_c[i])).collect();
            for (i, (&mode, &exposed_mode)) in modes.dg.iter().zip(&exposed_modes).enumerate() {
                let want = match mode {
                    DgMode::Free => ConverterMode::Free,
                    DgMode::Above => ConverterMode::Ceiling,
                    DgMode::Below => ConverterMode::Floor,
                    DgMode::High | DgMode::HighFloor => ConverterMode::High,
                    DgMode::Low | DgMode::LowCeiling => ConverterMode::Low,
                };
                assert_eq!(exposed_mode, want, "{name} DG{i}");
                seen.insert(want as u8);
            }
            let mut dx = sim.derivative(&x, &p, &u).unwrap();
            let mut scratch = vec![0.0; n];
            lm.limit_field(&x, &modes, &mut scratch, &mut dx);
            let got = exposed.field(&xe, &w, &exposed_modes);
            // the same sums in another order: rounding of the largest terms
            let scale = dx[..ne].iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for k in 0..ne {
                assert!(
                    (got[k] - dx[k]).abs() <= 1e-9 * scale,
                    "{name} state {k}: exposed {} vs simulator {} ({modes:?})",
                    got[k],
                    dx[k]
                );
            }
        }
        assert_eq!(seen.len(), 5, "{name}: every mode drawn");
    }
}
