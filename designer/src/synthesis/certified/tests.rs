//! Tests of the certified mode.

use super::verification::EnvelopeOutcome;
use super::*;
use dcmg_fmu::model::equations::{error_system, voltage_output};
use nalgebra::DVector;

use crate::test_example as example;

/// The properties every certified design must have, checked independently of the
/// certificate code where possible: a dense frequency sweep never exceeds γ, the
/// closed loop is Hurwitz, consensus rows vanish at proportional sharing, and the hard
/// graph uses physical links only.
fn check(m: &Microgrid, r: &CertifiedResult, graph: Graph) {
    let v = &r.verification;
    assert!(r.holds(), "{}: {v:?}", m.name);
    assert!(v.max_real_eig < 0.0);
    let (h, cert) = v.performance.as_ref().unwrap();
    assert!(h.value() <= cert.gamma && cert.lmi_min_eig > 0.0 && cert.p_min_eig > 0.0);
    let sys = error_system(m, &r.gains);
    let c = voltage_output(m);
    let sweep = crate::freq::log_grid(1e-3, 1e5, 400)
        .into_iter()
        .chain([0.0])
        .map(|w| crate::freq::sigma_max_full(&sys.A, &sys.E, &c, w))
        .fold(0.0, f64::max);
    assert!(
        sweep <= cert.gamma,
        "{}: sweep {sweep} > gamma {}",
        m.name,
        cert.gamma
    );
    let rated = m.i_rated();
    let cons = dcmg_fmu::model::equations::consensus_matrix(m, &r.gains.k);
    assert!((cons * &rated).amax() < 1e-9 * (1.0 + r.gains.k.amax()));
    if graph == Graph::Hard {
        let phys = m.physical_neighbours();
        for i in 0..m.n_dgs() {
            for j in 0..m.n_dgs() {
                if r.gains.k[(i, j)] != 0.0 {
                    assert!(
                        phys.contains(&(i.min(j), i.max(j))),
                        "{}: link {j}->{i}",
                        m.name
                    );
                }
            }
        }
    }
    // the all-states bound stays at its K = 0 value (within tolerance)
    let all = v.all.as_ref().unwrap();
    assert!(all.1.holds && all.1.gamma <= (1.0 + 2e-3) * r.all_reference);
    assert!(v.decay.as_ref().unwrap().holds && -v.max_real_eig >= r.decay_floor);
    if let Some(env) = &r.envelope {
        check_envelope(m, r, env);
    }
}

/// The microgrid with DG i's load replaced by one of incremental conductance `g[i]`
/// (a resistor for g ≥ 0, a constant-power load P = −g·v_nominal² for g < 0).
fn at_conductance(m: &Microgrid, g: &DVector<f64>) -> Microgrid {
    let mut m = m.clone();
    let v2 = m.v_nominal * m.v_nominal;
    for (d, &gi) in m.dgs.iter_mut().zip(g.iter()) {
        d.load.r = (gi > 0.0).then(|| 1.0 / gi);
        d.load.p = if gi < 0.0 { -gi * v2 } else { 0.0 };
    }
    m
}

/// Over the whole requested envelope (certified fully): at the corners of the box (its
/// extreme points; all of them up to 6 DGs, else the pairwise covering set of
/// `LoadBox::pairwise_corners`, which puts every DG at both bounds against every other,
/// and 8 random ones) the closed loop is Hurwitz and a dense sweep of the voltage output
/// stays below γ_env; the error system is rebuilt from the microgrid file, not from the
/// robust module.
fn check_envelope(m: &Microgrid, r: &CertifiedResult, env: &EnvelopeOutcome) {
    assert!(env.holds_fully(), "{}: fraction {}", m.name, env.fraction);
    let gamma = env.certificate.as_ref().unwrap().gamma;
    let b = env.certified_box();
    let n = m.n_dgs();
    let corners: Vec<DVector<f64>> = if n <= 6 {
        (0..1u64 << n).map(|k| b.corner(k)).collect()
    } else {
        let mut rng = crate::rng::SplitMix64::new(3);
        let mut c = b.pairwise_corners();
        c.extend(b.random_corners(8, &mut rng));
        c
    };
    for i in 0..n {
        assert!(
            corners.iter().any(|g| g[i] == b.g_lo[i]) && corners.iter().any(|g| g[i] == b.g_hi[i])
        );
    }
    for (k, g) in corners.iter().enumerate() {
        let mg = at_conductance(m, g);
        assert!(
            (mg.incremental_conductance() - g).amax() < 1e-9,
            "the corner's loads reproduce its conductances"
        );
        let sys = error_system(&mg, &r.gains);
        let eig = sys.A.clone().complex_eigenvalues();
        assert!(eig.iter().all(|e| e.re < 0.0), "{} corner {k}", m.name);
        let c = voltage_output(&mg);
        let sweep = crate::freq::log_grid(1e-2, 1e5, 200)
            .into_iter()
            .chain([0.0])
            .map(|w| crate::freq::sigma_max_full(&sys.A, &sys.E, &c, w))
            .fold(0.0, f64::max);
        assert!(sweep <= gamma, "{} corner {k}: {sweep} > {gamma}", m.name);
    }
}

#[test]
fn shipped_four_dg_grids_are_certified() {
    for name in ["paper-4dg", "paper-4dg-varied"] {
        for graph in [Graph::Hard, Graph::Soft] {
            let m = example(name);
            let settings = CertifiedSettings {
                graph,
                ..Default::default()
            };
            let r = synthesize(&m, &Validated::new(settings).unwrap()).unwrap();
            check(&m, &r, graph);
            // and it improves on the K = 0 start
            assert!(r.verification.performance.as_ref().unwrap().0.value() < r.gamma_start);
        }
    }
}

/// Without an envelope the search keeps kC = 0 and certifies the nominal point only;
/// with the default envelope every DG gets current feedback (kC < 0) and the loop is
/// stable with no load at all.
#[test]
fn nominal_only_design_has_no_current_feedback() {
    let m = example("paper-4dg");
    let settings = CertifiedSettings {
        envelope: Envelope::None,
        ..Default::default()
    };
    let r = synthesize(&m, &Validated::new(settings).unwrap()).unwrap();
    assert!(r.envelope.is_none());
    check(&m, &r, Graph::Hard);
    assert!(r.gains.kc.iter().all(|&k| k == 0.0));
    let robust = synthesize(&m, &Validated::new(CertifiedSettings::default()).unwrap());
    let robust = robust.unwrap();
    assert!(robust.gains.kc.iter().all(|&k| k < 0.0));
    // no load at all: the envelope design stays stable
    let none = at_conductance(&m, &DVector::zeros(m.n_dgs()));
    let eig = error_system(&none, &robust.gains).A.complex_eigenvalues();
    assert!(eig.iter().all(|e| e.re < 0.0));
}

#[test]
fn generated_grids_are_certified() {
    for (dgs, seed) in [(3, 11), (5, 12), (8, 13), (12, 14)] {
        let m = crate::generate::generate(&crate::generate::GenerateOptions {
            dgs,
            seed,
            ..Default::default()
        })
        .unwrap();
        let graph = if dgs % 2 == 0 {
            Graph::Soft
        } else {
            Graph::Hard
        };
        let settings = CertifiedSettings {
            graph,
            iterations: if dgs > 8 { 6 } else { 25 },
            restarts: 0,
            ..Default::default()
        };
        let r = synthesize(&m, &Validated::new(settings).unwrap()).unwrap();
        check(&m, &r, graph);
    }
}

/// The parametrisation of a nominal design with these settings.
fn structure_of(m: &Microgrid, settings: &CertifiedSettings) -> super::structure::Structure {
    let n = m.n_dgs();
    let gains = (vec![1.0; n], vec![1.0; n], vec![0.0; n]);
    super::structure::Structure::new(m, settings, gains, false).unwrap()
}

/// Settings with consensus on this graph (soft factor 3).
fn with_consensus(graph: Graph) -> CertifiedSettings {
    CertifiedSettings {
        graph,
        soft_factor: 3.0,
        consensus: true,
        ..Default::default()
    }
}

/// With `communication.candidates`, θ's links are exactly the candidates, both directions,
/// with their costs as L1 factors; a nominal design links only candidate pairs.
#[test]
fn consensus_pairs_are_the_microgrids_candidates() {
    use crate::synthesis::graph::testing::{four_dg_expected_pairs, four_dg_with_candidates};
    let m = four_dg_with_candidates();
    for graph in [Graph::Hard, Graph::Soft] {
        // either graph: the file's candidates override both
        let pairs = structure_of(&m, &with_consensus(graph)).pairs;
        assert_eq!(pairs, four_dg_expected_pairs());
    }
    let settings = CertifiedSettings {
        envelope: Envelope::None,
        ..Default::default()
    };
    let r = synthesize(&m, &Validated::new(settings).unwrap()).unwrap();
    check(&m, &r, Graph::Soft);
    let allowed = four_dg_expected_pairs();
    for i in 0..m.n_dgs() {
        for j in 0..m.n_dgs() {
            if i != j && r.gains.k[(i, j)] != 0.0 {
                assert!(
                    allowed.iter().any(|&(a, b, _)| (a, b) == (i, j)),
                    "link {j}->{i}: {}",
                    r.gains.k
                );
            }
        }
    }
}

/// Without a `communication` block the pairs are the rule of the lines (hard: physical
/// pairs, factor 1; soft: every pair, 1 if physical else the soft factor), and none
/// without consensus.
#[test]
fn consensus_pairs_without_candidates_follow_the_lines() {
    use crate::synthesis::graph::testing::{old_rule, without_communication};
    for m in without_communication() {
        for graph in [Graph::Hard, Graph::Soft] {
            let pairs = structure_of(&m, &with_consensus(graph)).pairs;
            assert_eq!(pairs, old_rule(&m, graph, 3.0), "{} {graph:?}", m.name);
        }
        let off = CertifiedSettings {
            consensus: false,
            ..with_consensus(Graph::Soft)
        };
        assert!(structure_of(&m, &off).pairs.is_empty());
    }
}

/// A search that cannot reach the whole envelope is run again with a wider limit on the
/// start's virtual resistance, and the search whose box is larger is kept (`attempt`). A
/// tiny first limit (|kC| ≤ Z₀/2 at the start) leaves paper-10dg's first search short of
/// the whole box; the second one (8 Z₀) is then exactly the single search of the default
/// limits, whose first search reaches the whole box and runs no second. A second search
/// that reaches less than the first is reported and not kept.
#[test]
fn a_search_short_of_the_envelope_runs_again_with_a_wider_virtual_resistance() {
    let m = example("paper-10dg");
    let s = CertifiedSettings::default();
    let (default, none) = attempt::best_run(&m, &s).unwrap();
    assert!(none.is_none() && default.search_fraction == 1.0);
    let (kept, other) = attempt::best_run_with(&m, &s, [0.5, 8.0]).unwrap();
    let other = other.expect("a second search");
    assert_eq!(other.kc_limit_per_z0, 0.5);
    assert!(
        other.search_fraction < 1.0 && other.error.is_none(),
        "{other:?}"
    );
    assert_eq!(kept.search.kc_limit_per_z0, 8.0);
    assert_eq!(kept.search_fraction, 1.0);
    assert_eq!(kept.theta, default.theta);
    // a wider start that holds on less is not kept
    let (first, worse) = attempt::best_run_with(&m, &s, [0.5, 0.0625]).unwrap();
    let worse = worse.expect("a second search");
    assert_eq!(first.search.kc_limit_per_z0, 0.5);
    assert_eq!(first.search_fraction, other.search_fraction);
    assert!(worse.search_fraction <= first.search_fraction, "{worse:?}");
    // the start honours the limit
    let z0 = m.dgs.iter().map(|d| (d.l_t / d.c_t).sqrt()).sum::<f64>() / m.n_dgs() as f64;
    assert!(first.search.structure.kc0[0].abs() <= 0.5 * z0 * (1.0 + 1e-12));
}
