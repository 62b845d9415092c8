//! Tests of the secondary sharing layer and of the droop baseline: sharing restored after
//! load changes at the mean voltage, droop with its average-voltage restoration, the
//! secondary graph's defaults from the design, the simulated loop against
//! `equations::secondary_error_system` on the zero-sum subspace, and the load-change
//! figures on a designer-written design (ignored by default).
//!
//! Uses: the shared set-up of [`super`] (test design, `settle`, the submatrix helper).

use super::*;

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
