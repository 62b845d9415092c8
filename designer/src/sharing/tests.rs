//! The sharing layer's design checked against what must hold, by computations independent of
//! the proofs: the network's graph facts by brute force, the loops by eigenvalues of the FMU
//! crate's equations, the delay cover by a fine scan of the exact lifted model.

use super::exchange::{certify_delays, Flow, Lifted};
use super::family::testing::envelope_design;
use super::family::{abscissa, corner_points, loads_of, Loads};
use super::network::{link, network, Network, NetworkFacts};
use super::search::Requirements;
use super::{design, Options};
use crate::synthesis::Graph;
use dcmg_fmu::design::{Design, Secondary};
use dcmg_fmu::model::equations::secondary_error_system;
use dcmg_fmu::model::SecondaryGains;
use nalgebra::{DMatrix, DVector};

fn network_of(d: &Design, s: &Secondary) -> Network {
    let m = &d.microgrid;
    network(
        m.n_dgs(),
        s.links
            .iter()
            .map(|l| link(m.dg_index(&l.a).unwrap(), m.dg_index(&l.b).unwrap(), 1.0)),
    )
}

/// Worst max Re λ of the FMU crate's secondary loop on `net` over the box's corners and
/// nominal point.
fn worst_abscissa(d: &Design, net: &Network, k: f64, k_p: f64) -> f64 {
    let Loads::Envelope(b, _) = loads_of(d) else {
        panic!("an envelope design")
    };
    let mut pts = corner_points(&b);
    pts.push(DVector::from_column_slice(&b.g_nominal));
    let gains = super::family::gains(d);
    let sec = SecondaryGains::uniform(k, k_p, &net.adjacency());
    pts.iter()
        .map(|g| abscissa(&secondary_error_system(&d.microgrid, g, &gains, &sec).A))
        .fold(f64::NEG_INFINITY, f64::max)
}

fn options(graph: Graph) -> Options {
    Options {
        graph,
        soft_factor: 3.0,
        candidates: None,
        requirements: Requirements::default(),
    }
}

/// paper-4dg, soft graph: a cheaper, bridge-free network than all candidates, every lost
/// link certified, the delay proved beyond the requirement; and what is claimed is
/// confirmed: every lost link leaves a connected graph whose loop is Hurwitz at every corner.
#[test]
fn paper_4dg_soft_network_is_cheaper_resilient_and_certified() {
    let d = envelope_design("paper-4dg");
    let s = design(&d, &options(Graph::Soft), &mut |_, _, _| {}).unwrap();
    let all = d.microgrid.default_candidates(Graph::Soft, 3.0).unwrap();
    let net = network_of(&d, &s);
    assert!(net.connected() && net.bridges().is_empty(), "{:?}", s.links);
    let cost = s.cost.unwrap();
    assert!(cost < all.cost(), "{cost} vs {}", all.cost());
    assert!(s.certificate.holds);
    assert_eq!(s.n_minus_1.len(), net.len());
    assert!(s.n_minus_1.iter().all(|e| e.holds), "{:?}", s.n_minus_1);
    for k in 0..net.len() {
        let rest = net.without(k);
        assert!(rest.connected());
        let w = worst_abscissa(&d, &rest, s.k, s.k_p);
        assert!(w < 0.0, "without link {k}: max Re λ {w}");
    }
    let delay = s.delay.as_ref().unwrap();
    assert!(delay.holds, "{delay:?}");
    assert!(delay.tau_max_s >= 0.01);
}

/// paper-4dg, hard graph: DG1 hangs on one line, so its link is named as unprotectable,
/// recorded as disconnecting, and every other loss is certified.
#[test]
fn paper_4dg_hard_names_its_bridge() {
    let d = envelope_design("paper-4dg");
    let s = design(&d, &options(Graph::Hard), &mut |_, _, _| {}).unwrap();
    let un = s.extra["unprotectable"].as_array().unwrap();
    assert_eq!(un.len(), 1);
    let pair: Vec<&str> = un[0]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(pair.contains(&"DG1") && pair.contains(&"DG3"), "{pair:?}");
    for e in &s.n_minus_1 {
        if e.lost.iter().any(|id| id == "DG1") {
            assert_eq!(e.extra["connected"], false, "{e:?}");
            assert_eq!(e.extra["unprotectable"], true, "{e:?}");
        } else {
            assert!(e.holds, "{e:?}");
        }
    }
    // a requirement it cannot meet is reported, not hidden
    assert!(s.extra["failures"].as_array().unwrap().is_empty());
}

/// ρ(M₂₂) at delay τ for period T (computed).
fn radius(f: &Flow, period: f64, tau: f64) -> f64 {
    let q = (tau / period + 1e-9).floor() as usize;
    let a0 = (tau - q as f64 * period).max(0.0);
    Lifted::new(f, period, q, a0).unwrap().radius()
}

/// The delay cover never claims a delay at which the exact lifted model is unstable: with
/// proportional gains large enough to open an instability window (found by a fine scan),
/// the proved interval ends before the window; and with gains unstable at once, nothing is
/// proved.
#[test]
fn the_delay_cover_stops_before_an_instability_window() {
    let d = envelope_design("paper-4dg");
    let a = d
        .microgrid
        .default_candidates(Graph::Soft, 3.0)
        .unwrap()
        .adjacency();
    let g = DVector::from_column_slice(&match loads_of(&d) {
        Loads::Envelope(b, _) => b.g_nominal,
        Loads::Scaling => unreachable!(),
    });
    let period = 0.01;
    let cap = 0.04;
    let mut found = false;
    for (k, kp) in [
        (10.0, 3.16),
        (10.0, 5.62),
        (31.6, 5.62),
        (31.6, 10.0),
        (100.0, 10.0),
    ] {
        let f = Flow::new(&d, &a, &g, k, kp).unwrap();
        let step = period / 200.0;
        let window = (0..((cap / step) as usize))
            .map(|i| i as f64 * step)
            .find(|&t| radius(&f, period, t) >= 1.0);
        let Some(start) = window else { continue };
        found = true;
        let cover = certify_delays(&f, period, cap);
        assert!(
            cover.tau_max < start,
            "({k}, {kp}): proved up to {} s but unstable at {start} s",
            cover.tau_max
        );
        assert!(cover.stopped.is_some());
    }
    assert!(
        found,
        "no gain pair of the list opens an instability window below {cap} s"
    );
    // unstable at zero delay: no cell at all
    let f = Flow::new(&d, &a, &g, 3000.0, 30.0).unwrap();
    if radius(&f, period, 0.0) >= 1.0 {
        let cover = certify_delays(&f, period, cap);
        assert!(cover.cells.is_empty() && cover.tau_max == 0.0, "{cover:?}");
    }
}

/// Where the cover claims stability, a fine scan of the exact lifted model agrees.
#[test]
fn a_proved_delay_interval_is_stable_on_a_fine_scan() {
    let d = envelope_design("paper-4dg");
    let s = design(&d, &options(Graph::Soft), &mut |_, _, _| {}).unwrap();
    let net = network_of(&d, &s);
    let g = DVector::from_column_slice(&match loads_of(&d) {
        Loads::Envelope(b, _) => b.g_nominal,
        Loads::Scaling => unreachable!(),
    });
    let f = Flow::new(&d, &net.adjacency(), &g, s.k, s.k_p).unwrap();
    let tau = s.delay.as_ref().unwrap().extra["nominal_tau_max_s"]
        .as_f64()
        .unwrap();
    assert!(tau >= 0.01);
    for i in 0..=400 {
        let t = tau * i as f64 / 400.0;
        assert!(
            radius(&f, 0.01, t) < 1.0,
            "unstable at {t} s inside the proved interval"
        );
    }
    let _ = DMatrix::<f64>::zeros(1, 1);
}
