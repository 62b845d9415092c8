//! Tests of the secondary layer's per-link gains, link switches and exchange
//! ([`super::exchange`]) against independent computations: the former uniform law written
//! out, the graph without a link, the linear hybrid system built here by hand and stepped
//! with the matrix exponential (sampled exchange), a method-of-steps RK4 with a Hermite
//! history (delayed exchange), and independence of the communication step.

use super::equations::{int_index, it_index, v_index};
use super::exchange::{Exchange, ExchangeCache, ExchangeTiming, Stepping};
use super::expm::expm;
use super::tests::{design, grid, ideal};
use super::*;
use crate::design::Secondary;
use nalgebra::{DMatrix, DVector};
use serde_json::json;

/// paper-4dg's test design (consensus gain 40 on every line) with a `secondary` block on
/// its four physical pairs: the block's gains k = 200, k_p = 1 on two links, per-link gains
/// on the other two.
pub(crate) fn secondary_design(holds: bool) -> Design {
    let m = grid("paper-4dg.json");
    let mut d = design(&m, 40.0);
    let id = |i: usize| m.dgs[i].id.clone();
    let links: Vec<serde_json::Value> = m
        .physical_neighbours()
        .iter()
        .enumerate()
        .map(|(l, &(i, j))| {
            if l % 2 == 0 {
                json!([id(i), id(j)])
            } else {
                json!([id(j), id(i), 150.0 + 40.0 * l as f64, 0.8 + 0.2 * l as f64])
            }
        })
        .collect();
    let cube = json!({"load_scale": [1.0, 1.0], "gain_scale": [1.0, 1.0], "holds": true,
                      "p_min_eig": 1.0, "lmi_min_eig": 1e-3, "decay_rate": null,
                      "solver_seconds": 0.0, "status": "test"});
    d.secondary = Some(
        Secondary::from_value(
            json!({"k": 200.0, "k_p": 1.0, "links": links,
                   "certificate": {"holds": holds, "box": if holds { cube } else { json!(null) }}}),
            "secondary",
        )
        .unwrap(),
    );
    d
}

/// The set-up: simulator, ideal converters, the design's inputs with the secondary layer
/// on, and the steady state of the continuous exchange.
struct Loop {
    d: Design,
    sim: Simulator,
    p: Parameters,
    u: Inputs,
    x0: State,
}

fn secondary_loop() -> Loop {
    let d = secondary_design(true);
    let m = &d.microgrid;
    let sim = Simulator::new(m);
    let p = ideal(&d);
    let mut u = Inputs::from_design(&d);
    assert!(
        u.layers.secondary,
        "a certified block switches the layer on"
    );
    u.layers.secondary = true;
    let start = State::zeros(m.n_dgs(), m.n_lines());
    let mut guess = start.clone();
    guess.v.clone_from(&d.equilibrium.v_ref);
    let x0 = sim.steady_state(&p, &u, &start, &guess).unwrap();
    Loop { d, sim, p, u, x0 }
}

/// z_i's index in the state vector.
fn iz(n: usize, nl: usize, i: usize) -> usize {
    3 * n + nl + i
}

#[test]
fn per_link_gains_equal_to_the_blocks_are_the_former_uniform_law() {
    let Loop {
        d, sim, mut p, u, ..
    } = secondary_loop();
    let m = &d.microgrid;
    let (n, nl) = (m.n_dgs(), m.n_lines());
    let (k, kp) = (200.0, 1.0);
    let a = p.secondary.adjacency(n);
    p.secondary = SecondaryGains::uniform(k, kp, &a);
    // the same through the block: every link given the block's gains explicitly
    let mut explicit = d.clone();
    for link in &mut explicit.secondary.as_mut().unwrap().links {
        (link.k, link.k_p) = (Some(k), Some(kp));
    }
    let explicit = SecondaryGains::from_design(&explicit);
    assert_eq!(explicit.matrices(n, &[]), p.secondary.matrices(n, &[]));
    assert!(explicit.links.iter().all(|l| (l.k, l.k_p) == (k, kp)));
    // the former law, written out: e_i = Σ_j a_ij (y_i − y_j), z_i' = −k e_i,
    // V*_ri = V_ri + z_i − k_p e_i, u_i = V*_ri + R I_r I_s + kP (V_i − V*_ri) + kI v_i
    //        + kC (I_ti − I_r I_s) + Σ_j k_ij (y_j − y_i)
    let rated = m.i_rated();
    for seed in 0..5 {
        let x: Vec<f64> = (0..sim.n_states())
            .map(|r| 10.0 * ((r * 7 + seed * 13) as f64).sin())
            .collect();
        let dx = sim.derivative(&x, &p, &u).unwrap();
        let state = State::from_slice(n, nl, &x).unwrap();
        let out = sim.outputs(&state, &p, &u);
        let y: Vec<f64> = (0..n).map(|i| x[it_index(i)] / rated[i]).collect();
        for i in 0..n {
            let e: f64 = (0..n).map(|j| a[(i, j)] * (y[i] - y[j])).sum();
            let z = x[iz(n, nl, i)];
            let want_z = -k * e;
            assert!((dx[iz(n, nl, i)] - want_z).abs() <= 1e-12 * want_z.abs().max(1.0));
            let vr = p.v_ref[i] + z - kp * e;
            let want_v = x[v_index(i)] - vr;
            assert!((dx[int_index(i)] - want_v).abs() <= 1e-12 * want_v.abs().max(1.0));
            let ug: f64 = (0..n).map(|j| p.k[(i, j)] * (y[j] - y[i])).sum();
            let want_u = vr
                + m.dgs[i].r_t * rated[i] * p.i_s
                + p.kp[i] * (x[v_index(i)] - vr)
                + p.ki[i] * x[int_index(i)]
                + p.kc[i] * (x[it_index(i)] - rated[i] * p.i_s)
                + ug;
            assert!((out.u[i] - want_u).abs() <= 1e-12 * want_u.abs().max(1.0));
        }
    }
}

#[test]
fn a_lost_link_changes_the_loop_exactly_as_removing_it_from_the_graph() {
    let Loop { sim, p, u, x0, .. } = secondary_loop();
    let n = x0.n_dgs();
    let links = p.secondary.links.len();
    let (all_a, _) = sim.linear_part(&p, &u).unwrap();
    for held in [false, true] {
        for k in 0..links {
            let mut lost = u.clone();
            lost.links_up = vec![true; links];
            lost.links_up[k] = false;
            let mut removed_p = p.clone();
            removed_p.secondary.links.remove(k);
            let mut removed_u = u.clone();
            removed_u.links_up = vec![true; links - 1];
            if held {
                let y_hat: Vec<f64> = (0..n).map(|i| 0.3 + 0.1 * i as f64).collect();
                lost.y_hat = Some(y_hat.clone());
                removed_u.y_hat = Some(y_hat);
            }
            let (a1, c1) = sim.linear_part(&p, &lost).unwrap();
            let (a2, c2) = sim.linear_part(&removed_p, &removed_u).unwrap();
            assert_eq!(a1, a2, "link {k} (held {held})");
            assert_eq!(c1, c2, "link {k} (held {held})");
            assert_eq!(
                sim.exchange_matrix(&p, &lost).unwrap(),
                sim.exchange_matrix(&removed_p, &removed_u).unwrap()
            );
            let x = x0.to_vec();
            assert_eq!(
                sim.derivative(&x, &p, &lost).unwrap(),
                sim.derivative(&x, &removed_p, &removed_u).unwrap()
            );
            if !held {
                assert_ne!(a1, all_a, "losing link {k} changes the loop");
            }
        }
    }
    // a switch per link, or none
    let mut bad = u.clone();
    bad.links_up = vec![true; links + 1];
    let e = sim.linear_part(&p, &bad).unwrap_err().to_string();
    assert!(e.contains("comm.<a>.<b>.up"), "{e}");
}

/// The held form of the loop, built here by hand from the sharing law: `x' = A_h x + c₀ +
/// B ŷ`, with B's z, I_t and v rows `k_ij`, `(s_S − s_L kP_i) kp_ij / L_ti`, `−s_L kp_ij`
/// (all layers on), and `A_h = A − B C` (C x = y = I_t / I_rated): with ŷ = y the two
/// forms are one loop.
#[allow(non_snake_case)]
fn held_form(l: &Loop, u: &Inputs) -> (DMatrix<f64>, DVector<f64>, DMatrix<f64>, DMatrix<f64>) {
    let m = &l.d.microgrid;
    let (n, nl) = (m.n_dgs(), m.n_lines());
    let ns = l.sim.n_states();
    let (A, _) = l.sim.linear_part(&l.p, u).unwrap();
    let mut B = DMatrix::zeros(ns, n);
    let mut kmat = DMatrix::<f64>::zeros(n, n);
    let mut kpmat = DMatrix::<f64>::zeros(n, n);
    for (k, link) in l.p.secondary.links.iter().enumerate() {
        if u.links_up.get(k).copied().unwrap_or(true) {
            for (a, b) in [(link.i, link.j), (link.j, link.i)] {
                kmat[(a, b)] = link.k;
                kpmat[(a, b)] = link.k_p;
            }
        }
    }
    for i in 0..n {
        for j in 0..n {
            B[(iz(n, nl, i), j)] = kmat[(i, j)];
            B[(it_index(i), j)] = (1.0 - l.p.kp[i]) * kpmat[(i, j)] / l.p.plant.l_t[i];
            B[(int_index(i), j)] = -kpmat[(i, j)];
        }
    }
    let rated = m.i_rated();
    let mut C = DMatrix::zeros(n, ns);
    for i in 0..n {
        C[(i, it_index(i))] = 1.0 / rated[i];
    }
    let A_h = &A - &B * &C;
    // c₀: the held constant at ŷ = 0
    let mut zero = u.clone();
    zero.y_hat = Some(vec![0.0; n]);
    let (A_code, c0) = l.sim.linear_part(&l.p, &zero).unwrap();
    assert!((&A_code - &A_h).amax() <= 1e-12 * A.amax(), "held matrix");
    let B_code = l.sim.exchange_matrix(&l.p, &zero).unwrap();
    assert!((&B_code - &B).amax() <= 1e-12 * B.amax(), "exchange matrix");
    (A_h, c0, B, C)
}

/// `[x(t + h); 1] = exp([[A, c], [0, 0]] h) [x(t); 1]`.
fn exact_step(a: &DMatrix<f64>, c: &DVector<f64>, x: &DVector<f64>, h: f64) -> DVector<f64> {
    let n = a.nrows();
    let mut m = DMatrix::zeros(n + 1, n + 1);
    m.view_mut((0, 0), (n, n)).copy_from(&(a * h));
    m.view_mut((0, n), (n, 1)).copy_from(&(c * h));
    let e = expm(&m).unwrap();
    e.view((0, 0), (n, n)) * x + e.view((0, n), (n, 1))
}

/// The load step of the exchange tests: +1 A on every DG's constant-current load.
fn load_step(u: &Inputs) -> Inputs {
    let mut u = u.clone();
    for i in &mut u.load_i {
        *i += 1.0;
    }
    u
}

/// The exchange of `p.exchange` started at t = 0 from the loop's start state, and `u.y_hat`
/// set as the FMU sets it.
fn begin(l: &Loop, p: &Parameters, u: &mut Inputs) -> (Exchange, ExchangeCache) {
    let w = ExchangeCache::new(&l.d.microgrid);
    let ex = Exchange::start(0.0, &l.x0, &w, &l.sim, p, u);
    u.y_hat = ex.y_hat(0.0, &w);
    (ex, w)
}

/// Run the exchange of `timing` from `x0` at t = 0 with `h` for `steps` steps, the inputs
/// `u_of(t)` held over each; the states at every step end.
fn run(
    l: &Loop,
    timing: ExchangeTiming,
    h: f64,
    steps: usize,
    u_of: impl Fn(f64) -> Inputs,
) -> Vec<State> {
    let mut sim = l.sim.clone();
    let mut p = l.p.clone();
    p.exchange = timing;
    let mut u = u_of(0.0);
    let (mut ex, mut w) = begin(l, &p, &mut u);
    let mut x = l.x0.clone();
    let mut out = Vec::with_capacity(steps);
    let mut previous: Option<Inputs> = None;
    for k in 0..steps {
        let t = k as f64 * h;
        let mut next = u_of(t);
        next.y_hat = u.y_hat.clone();
        let held = previous.as_ref() == Some(&next);
        u = next;
        let mut s = Stepping {
            w: &mut w,
            sim: &mut sim,
            state: &mut x,
            p: &p,
            u: &mut u,
        };
        ex.step(&mut s, t, h, held).unwrap();
        previous = Some(u.clone());
        out.push(x.clone());
    }
    out
}

fn relative(a: &State, b: &DVector<f64>) -> f64 {
    let a = DVector::from_vec(a.to_vec());
    (&a - b).amax() / b.amax()
}

#[test]
#[allow(non_snake_case)]
fn the_sampled_exchange_with_delay_equal_to_period_is_the_exact_hybrid_system() {
    let l = secondary_loop();
    let u1 = load_step(&l.u);
    let (A_h, c0, B, C) = held_form(&l, &u1);
    let period = 0.01;
    let timing = ExchangeTiming {
        period,
        delay: period,
    };
    // the FMU's stepping at h = 1e-4 (100 steps a period) …
    let h = 1e-4;
    let states = run(&l, timing, h, 1000, |_| u1.clone());
    // … and the hybrid system stepped from event to event: ŷ = y(0) on [0, T), then on
    // [kT, (k+1)T) the sample taken at (k−1)T, received one period later
    let mut x = DVector::from_vec(l.x0.to_vec());
    let mut samples = vec![&C * &x];
    let mut worst: f64 = 0.0;
    for k in 0..10 {
        let y_hat = if k == 0 {
            samples[0].clone()
        } else {
            samples[k - 1].clone()
        };
        x = exact_step(&A_h, &(&c0 + &B * &y_hat), &x, period);
        samples.push(&C * &x);
        worst = worst.max(relative(&states[100 * (k + 1) - 1], &x));
    }
    eprintln!("sampled exchange vs the exact hybrid system: {worst:.2e}");
    assert!(worst < 1e-11, "{worst:e}");
    // the exchange moved the loop: not the continuous one
    let continuous = run(&l, ExchangeTiming::default(), h, 1000, |_| u1.clone());
    assert!(relative(&continuous[999], &x) > 1e-6);
}

/// Classical RK4 with step `dt` on `x' = A_h x + c₀ + B C x(t − τ)` (x(t) = x0 for t < 0),
/// the delayed values from a cubic Hermite history of the RK4 points (their exact
/// derivatives): the method of steps, independent of the FMU's grid and interpolant.
#[allow(non_snake_case)]
fn dde_reference(
    (A_h, c0, B, C): &(DMatrix<f64>, DVector<f64>, DMatrix<f64>, DMatrix<f64>),
    x0: &DVector<f64>,
    tau: f64,
    dt: f64,
    steps: usize,
) -> DVector<f64> {
    let lag = (tau / dt).round() as usize;
    assert!(((lag as f64) * dt - tau).abs() < 1e-12 * tau);
    let f = |x: &DVector<f64>, y_hat: &DVector<f64>| A_h * x + c0 + B * y_hat;
    // history: (x, x') at the RK4 points
    let mut xs: Vec<DVector<f64>> = vec![x0.clone()];
    let mut ds: Vec<DVector<f64>> = vec![f(x0, &(C * x0))];
    let y_at = |xs: &[DVector<f64>], ds: &[DVector<f64>], s: f64| -> DVector<f64> {
        // s in steps from 0; before 0: x0
        if s <= 0.0 {
            return C * &xs[0];
        }
        let k = (s.floor() as usize).min(xs.len() - 2);
        let th = s - k as f64;
        let (h00, h10, h01, h11) = (
            2.0 * th.powi(3) - 3.0 * th * th + 1.0,
            th.powi(3) - 2.0 * th * th + th,
            -2.0 * th.powi(3) + 3.0 * th * th,
            th.powi(3) - th * th,
        );
        C * (&xs[k] * h00 + &ds[k] * (h10 * dt) + &xs[k + 1] * h01 + &ds[k + 1] * (h11 * dt))
    };
    for step in 0..steps {
        let s = step as f64 - lag as f64;
        let x = xs[step].clone();
        let (ya, ym, yb) = (
            y_at(&xs, &ds, s),
            y_at(&xs, &ds, s + 0.5),
            y_at(&xs, &ds, s + 1.0),
        );
        let k1 = f(&x, &ya);
        let k2 = f(&(&x + &k1 * (dt / 2.0)), &ym);
        let k3 = f(&(&x + &k2 * (dt / 2.0)), &ym);
        let k4 = f(&(&x + &k3 * dt), &yb);
        let next = &x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        ds[step] = f(&x, &ya);
        ds.push(f(&next, &yb));
        xs.push(next);
    }
    xs.pop().unwrap()
}

#[test]
fn the_delayed_exchange_matches_a_method_of_steps_reference() {
    let l = secondary_loop();
    let u1 = load_step(&l.u);
    let system = held_form(&l, &u1);
    let tau = 5e-3;
    let timing = ExchangeTiming {
        period: 0.0,
        delay: tau,
    };
    let t_end = 0.06;
    // the grid: a round cell, M ≥ 5 of them per delay
    let mut p = l.p.clone();
    p.exchange = timing;
    let w = ExchangeCache::new(&l.d.microgrid);
    let Exchange::Delayed(grid) = Exchange::start(0.0, &l.x0, &w, &l.sim, &p, &u1) else {
        panic!("a delayed exchange")
    };
    eprintln!("delay grid: {} cells of {:e} s", grid.lag, grid.cell);
    assert!(grid.lag >= 5 && (grid.cell * grid.lag as f64 - tau).abs() < 1e-15);
    let states = run(&l, timing, 1e-4, 600, |_| u1.clone());
    let x0 = DVector::from_vec(l.x0.to_vec());
    let reference = dde_reference(&system, &x0, tau, tau / 500.0, 6000);
    let err = relative(&states[599], &reference);
    // the reference's own error: halve its step
    let finer = dde_reference(&system, &x0, tau, tau / 1000.0, 12000);
    let own = (&reference - &finer).amax() / finer.amax();
    eprintln!(
        "delayed exchange vs method of steps at t = {t_end}: {err:.2e} (reference {own:.2e})"
    );
    assert!(err < 1e-8, "{err:e} (reference's own {own:e})");
    // the delay moved the loop
    let continuous = run(&l, ExchangeTiming::default(), 1e-4, 600, |_| u1.clone());
    assert!(relative(&continuous[599], &reference) > 1e-6);
}

#[test]
fn results_do_not_depend_on_the_communication_step() {
    let l = secondary_loop();
    let step_at = 0.021; // a multiple of every h below
    let u_of = |t: f64| {
        if t >= step_at - 1e-12 {
            load_step(&l.u)
        } else {
            l.u.clone()
        }
    };
    let t_end: f64 = 0.35;
    for timing in [
        ExchangeTiming {
            period: 0.01,
            delay: 0.025,
        },
        ExchangeTiming {
            period: 0.01,
            delay: 0.0,
        },
        ExchangeTiming {
            period: 0.0,
            delay: 5e-3,
        },
    ] {
        let ends: Vec<(f64, State)> = [1e-4f64, 1e-3, 7e-4]
            .iter()
            .map(|&h| {
                let steps = (t_end / h).round() as usize;
                (h, run(&l, timing, h, steps, u_of).pop().unwrap())
            })
            .collect();
        let base = DVector::from_vec(ends[0].1.to_vec());
        for (h, s) in &ends[1..] {
            let err = relative(s, &base);
            eprintln!("{timing:?}: h = {h} vs 1e-4: {err:.2e}");
            assert!(err < 1e-9, "{timing:?}, h = {h}: {err:e}");
        }
    }
}

/// An importer whose communication points carry rounding (the instance accepts a start
/// time within 1e-9 of its own): steps that start a hair before or after an event take it
/// once, at once, and the run stays the undisturbed one.
#[test]
fn communication_points_with_rounding_take_each_event_once() {
    let l = secondary_loop();
    let u1 = load_step(&l.u);
    for timing in [
        ExchangeTiming {
            period: 0.01,
            delay: 0.025,
        },
        ExchangeTiming {
            period: 0.0,
            delay: 5e-3,
        },
    ] {
        let h = 1e-3;
        let clean = run(&l, timing, h, 100, |_| u1.clone());
        let mut sim = l.sim.clone();
        let mut p = l.p.clone();
        p.exchange = timing;
        let mut u = u1.clone();
        let (mut ex, mut w) = begin(&l, &p, &mut u);
        let mut x = l.x0.clone();
        for k in 0..100 {
            // ±3e-12 s on every start (beyond the event tolerance), steps of h: a step may
            // start after the event the previous one ended just before
            let jitter = if k % 2 == 0 { 3e-12 } else { -3e-12 };
            let t = k as f64 * h + jitter;
            let mut s = Stepping {
                w: &mut w,
                sim: &mut sim,
                state: &mut x,
                p: &p,
                u: &mut u,
            };
            ex.step(&mut s, t, h, k > 0).unwrap();
        }
        if let Exchange::Sampled(e) = &ex {
            assert_eq!(
                (e.next, e.pending.len()),
                (10, 2),
                "samples 0–9 taken (the last step ends 3e-12 s before 0.1 s), 8, 9 in flight"
            );
        }
        let err = relative(&x, &DVector::from_vec(clean[99].to_vec()));
        assert!(err < 1e-8, "{timing:?}: {err:e}");
    }
}

#[test]
fn the_steady_state_is_flat_under_every_exchange() {
    let l = secondary_loop();
    for timing in [
        ExchangeTiming {
            period: 0.01,
            delay: 0.025,
        },
        ExchangeTiming {
            period: 0.0,
            delay: 5e-3,
        },
    ] {
        let states = run(&l, timing, 1e-3, 100, |_| l.u.clone());
        let x0 = DVector::from_vec(l.x0.to_vec());
        let drift = relative(states.last().unwrap(), &x0);
        assert!(drift < 1e-12, "{timing:?}: {drift:e}");
    }
}

#[test]
fn a_failed_step_leaves_the_state_and_the_exchange_alone() {
    let l = secondary_loop();
    let timing = ExchangeTiming {
        period: 0.01,
        delay: 0.025,
    };
    let mut sim = l.sim.clone();
    let mut p = l.p.clone();
    p.exchange = timing;
    let mut u = l.u.clone();
    let (mut ex, mut w) = begin(&l, &p, &mut u);
    let mut x = l.x0.clone();
    for k in 0..37 {
        let mut s = Stepping {
            w: &mut w,
            sim: &mut sim,
            state: &mut x,
            p: &p,
            u: &mut u,
        };
        ex.step(&mut s, k as f64 * 1e-3, 1e-3, k > 0).unwrap();
    }
    let Exchange::Sampled(s) = &ex else {
        panic!("sampled")
    };
    assert_eq!(
        (s.next, s.pending.len()),
        (4, 2),
        "samples 2, 3 in flight at 37 ms"
    );
    let (before, ex_before, u_before) = (x.clone(), ex.clone(), u.clone());
    // an unstable loop over a long step (with events inside) overflows
    let mut bad = p.clone();
    bad.kp = vec![50.0; 4];
    let mut s = Stepping {
        w: &mut w,
        sim: &mut sim,
        state: &mut x,
        p: &bad,
        u: &mut u,
    };
    let e = ex.step(&mut s, 0.037, 1e3, false);
    assert!(e.is_err());
    assert_eq!((x, ex, u), (before, ex_before, u_before));
    // refused timings name the parameter
    for (period, delay, name) in [(-1.0, 0.0, "comm.period"), (0.0, f64::NAN, "comm.delay")] {
        let t = ExchangeTiming { period, delay };
        assert!(t.check().unwrap_err().to_string().contains(name));
    }
}
