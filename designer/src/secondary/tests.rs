//! Tests of the secondary layer.

use super::*;
use crate::settings::Validated;
use crate::synthesis::{Mode, Settings};
use dcmg_fmu::model::equations::helmert_basis;

fn example(name: &str) -> Microgrid {
    crate::test_example(name)
}

fn local_design() -> Design {
    crate::baseline::local_only(&example("paper-4dg"), &Default::default()).unwrap()
}

/// A design made by `synthesize` in its default (certified, envelope) mode.
fn envelope_design(name: &str) -> Design {
    let settings = Settings {
        equilibrium: Validated::default(),
        mode: Mode::Certified(Validated::default()),
    };
    let d = crate::synthesis::design(&example(name), &settings, &mut |_, _, _| {}).unwrap();
    assert!(
        d.robust.is_some(),
        "the default mode designs for the envelope"
    );
    d
}

/// The loop assembled by the FMU crate's equations at box point g and gain scale t.
fn assembled(d: &Design, a: &DMatrix<f64>, g: &DVector<f64>, k: f64, k_p: f64) -> DMatrix<f64> {
    closed_loop_at(d, a, g, k, k_p).0
}

/// A(s, θ) is affine in (s, θ): the midpoint matrix is the mean of the vertices, which is
/// what lets the vertex LMI cover the whole box.
#[test]
fn closed_loop_is_affine_in_load_and_gain_scale() {
    let d = local_design();
    let a = adjacency(d.microgrid.n_dgs(), &graph(&d));
    let (k, kp) = (3.0, 0.7);
    let mid = closed_loop(&d, &a, 1.0, 1.25 * k, 1.25 * kp).0;
    let mut mean = DMatrix::zeros(mid.nrows(), mid.ncols());
    for s in [0.5, 1.5] {
        for g in [0.5, 2.0] {
            mean += closed_loop(&d, &a, s, g * k, g * kp).0 * 0.25;
        }
    }
    assert!((mid - mean).amax() < 1e-9);
    assert_eq!(helmert_basis(4).ncols(), 3);
}

/// The family (assembled once) is the FMU crate's loop at other loads and gains, and the
/// gain part lives in the converter-current columns only (what the channel S_t needs).
#[test]
fn the_family_is_the_assembled_loop() {
    let d = local_design();
    let n = d.microgrid.n_dgs();
    let a = adjacency(n, &graph(&d));
    let fam = Family::new(&d, &a, &d.microgrid.load_conductance());
    for (g, k, kp) in [
        (DVector::from_vec(vec![-0.3, 0.1, 0.25, 0.0]), 7.0, 0.3),
        (DVector::from_vec(vec![0.4, -0.2, 0.05, 0.33]), 0.2, 11.0),
    ] {
        let want = assembled(&d, &a, &g, k, kp);
        assert!((fam.at(&g, k, kp) - &want).amax() <= 1e-12 * want.amax());
    }
    let ak = fam.gain_part(2.0, 0.5);
    for c in 0..ak.ncols() {
        if !(0..n).any(|j| it_index(j) == c) {
            assert_eq!(ak.column(c).amax(), 0.0, "column {c}");
        }
    }
}

/// The certificate's claim re-checked independently: the box certified for the chosen
/// gains has Hurwitz matrices at random interior points.
#[test]
fn chosen_gains_are_certified_and_interior_points_are_stable() {
    let d = local_design();
    assert_eq!(loads_of(&d), Loads::Scaling);
    let block = design(&d).unwrap();
    let (k, kp) = (block.k, block.k_p);
    let cert = &block.certificate;
    assert!(cert.holds, "{cert:?}");
    let b = cert.certified_box.as_ref().unwrap();
    let (s, g) = (b.load_scale, b.gain_scale);
    let a = adjacency(d.microgrid.n_dgs(), &graph(&d));
    for t in [0.13, 0.5, 0.91] {
        let ss = s[0] + t * (s[1] - s[0]);
        let gg = g[0] + (1.0 - t) * (g[1] - g[0]);
        assert!(abscissa(&closed_loop(&d, &a, ss, gg * k, gg * kp).0) < 0.0);
    }
    assert!(block.settling_s.unwrap() < 30.0);
}

/// The settling time re-measured by matrix exponentials at the reported instant and one
/// step before it (not by the stepping recursion): inside the tolerances from it on at
/// the sampled instants after it, outside just before.
#[test]
fn settling_time_matches_direct_exponentials() {
    let d = local_design();
    let m = &d.microgrid;
    let n = m.n_dgs();
    let a = adjacency(n, &graph(&d));
    let (am, em) = closed_loop(&d, &a, 1.0, 3.0, 0.5);
    let ts = sharing_settling_time(m, &am, &em);
    assert!(ts.is_finite() && ts > DT, "{ts}");
    let rated = m.i_rated();
    let step = 0.1 * rated.mean();
    let outside = |t: f64| {
        (0..3).any(|c| {
            let mut w = DVector::zeros(em.ncols());
            for i in 0..n {
                if c == 0 || (c == 1 && i == 0) || (c == 2 && i == n - 1) {
                    w[2 * i] = -step;
                }
            }
            let xinf = am.clone().lu().solve(&(-(&em * w))).unwrap();
            let x = &xinf - expm(&(&am * t)).unwrap() * &xinf;
            let y: Vec<f64> = (0..n).map(|i| x[it_index(i)] / rated[i]).collect();
            let spread = y.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                - y.iter().copied().fold(f64::INFINITY, f64::min);
            let volt = (0..n)
                .map(|i| (x[v_index(i)] - xinf[v_index(i)]).abs())
                .fold(0.0, f64::max);
            spread > SHARE_TOL || volt > VOLT_TOL
        })
    };
    assert!(outside(ts), "{ts}");
    for j in 1..=20 {
        assert!(!outside(ts + j as f64 * DT), "{ts} + {j} steps");
    }
}

/// The coarse-to-fine search against the whole quarter-decade grid: its pair settles
/// within the selection window of the exhaustive best, and is admissible.
#[test]
fn coarse_to_fine_matches_the_exhaustive_grid() {
    let d = local_design();
    let n = d.microgrid.n_dgs();
    let a = adjacency(n, &graph(&d));
    let loads = Loads::Scaling;
    let fam = Family::new(&d, &a, &d.microgrid.load_conductance());
    let chosen = choose_gains(&d, &fam, &loads).unwrap();
    let points = check_loads(&d, &loads);
    let mut best = f64::INFINITY;
    for qk in K_Q.0..=K_Q.1 {
        for qp in KP_Q.0..=KP_Q.1 {
            let (k, kp) = (k_of(qk), kp_of(qp));
            let worst = points
                .iter()
                .map(|g| abscissa(&closed_loop_at(&d, &a, g, k, kp).0))
                .fold(f64::NEG_INFINITY, f64::max);
            if worst > -MIN_DECAY {
                continue;
            }
            let (am, em) = closed_loop(&d, &a, 1.0, k, kp);
            best = best.min(sharing_settling_time(&d.microgrid, &am, &em));
        }
    }
    assert!(
        chosen.settling <= (best * 1.05).max(best + DT),
        "{chosen:?} vs {best}"
    );
    assert!(chosen.abscissa <= -MIN_DECAY);
}

/// Corners of the box and gain-scale ends, by the FMU crate's assembly: (number of
/// points, worst max Re λ).
fn corners_abscissa(d: &Design, lbox: &LoadBox, k: f64, kp: f64, gs: (f64, f64)) -> (usize, f64) {
    let a = adjacency(d.microgrid.n_dgs(), &graph(d));
    let n = lbox.len();
    let mut pts: Vec<DVector<f64>> = if n <= 8 {
        (0..1u64 << n).map(|c| lbox.corner(c)).collect()
    } else {
        let mut s = 99u64;
        (0..24)
            .map(|_| {
                let t: Vec<f64> = (0..n)
                    .map(|_| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        ((s >> 33) & 1) as f64
                    })
                    .collect();
                lbox.point(&t)
            })
            .collect()
    };
    pts.push(lbox.centre());
    let worst = pts
        .iter()
        .flat_map(|g| [gs.0, gs.1].map(|t| abscissa(&assembled(d, &a, g, t * k, t * kp))))
        .fold(f64::NEG_INFINITY, |w, x| {
            if x.is_nan() {
                f64::INFINITY
            } else {
                w.max(x)
            }
        });
    (pts.len() * 2, worst)
}

fn envelope_holds_and_corners_confirm(name: &str) {
    let d = envelope_design(name);
    let Loads::Envelope(lbox, _) = loads_of(&d) else {
        panic!("a robust block")
    };
    let block = design(&d).unwrap();
    let cert = &block.certificate;
    assert!(cert.holds, "{name}: {cert:?}");
    let b = cert.certified_box.as_ref().unwrap();
    assert!(b.holds && b.extra["fraction"] == 1.0, "{b:?}");
    assert_eq!(cert.extra["envelope"]["g_lo"], serde_json::json!(lbox.g_lo));
    let gs = (b.gain_scale[0], b.gain_scale[1]);
    let (points, worst) = corners_abscissa(&d, &lbox, block.k, block.k_p, gs);
    assert!(
        worst < 0.0,
        "{name}: max Re λ {worst} over {points} corner points"
    );
    assert!(cert.grid_max_real_eig.unwrap() < 0.0);
}

#[test]
fn envelope_certificate_holds_on_paper_4dg() {
    envelope_holds_and_corners_confirm("paper-4dg");
}

#[test]
fn envelope_certificate_holds_on_paper_10dg() {
    envelope_holds_and_corners_confirm("paper-10dg");
}

/// A box far beyond the envelope (its radius ×40 about the nominal point, so the
/// corners include strongly negative conductances) is never claimed: no attempt on it
/// holds, and if a shrink does, the corners of that shrink are Hurwitz.
#[test]
fn a_huge_box_is_reported_as_not_certified() {
    let d = envelope_design("paper-4dg");
    let Loads::Envelope(lbox, _) = loads_of(&d) else {
        panic!("a robust block")
    };
    let big = |edge: f64, nom: f64| nom + 40.0 * (edge - nom);
    let huge = LoadBox {
        g_lo: (0..4)
            .map(|i| big(lbox.g_lo[i], lbox.g_nominal[i]))
            .collect(),
        g_hi: (0..4)
            .map(|i| big(lbox.g_hi[i], lbox.g_nominal[i]))
            .collect(),
        g_nominal: lbox.g_nominal.clone(),
    };
    let a = adjacency(4, &graph(&d));
    let fam = Family::new(&d, &a, &DVector::from_column_slice(&huge.g_nominal));
    let chosen = choose_gains(&d, &fam, &Loads::Envelope(lbox.clone(), "test")).unwrap();
    // the huge box is genuinely not stable at some corner
    let (_, worst) = corners_abscissa(&d, &huge, chosen.k, chosen.k_p, (1.0, 1.0));
    assert!(worst >= 0.0, "{worst}");
    let (tried, rec) = certify_envelope_with_fallback(&fam, &huge, chosen.k, chosen.k_p);
    assert!(
        tried.iter().filter(|c| c.fraction >= 1.0).all(|c| !c.holds),
        "{tried:?}"
    );
    if let Some(i) = rec {
        let c = &tried[i];
        assert!(c.fraction < 1.0 && c.holds);
        let (_, w) = corners_abscissa(&d, &c.lbox, chosen.k, chosen.k_p, (1.0, 1.0));
        assert!(w < 0.0, "shrink {} certified but max Re λ {w}", c.fraction);
    }
}
