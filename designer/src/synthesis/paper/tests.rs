//! Tests of the paper's pipeline.

use super::local::dg_matrices;
use super::*;
use crate::lmi::{Affine, Lmi, MatExpr};
use crate::settings::Validate;
use crate::synthesis::Graph;
use nalgebra::DMatrix;

use crate::test_example as example;

/// The PI loop of Theorem 4 really has the indices it reports: the analysis LMI of
/// Prop. 1 at fixed ν finds a ρ at least as large.
#[test]
fn local_synthesis_gives_pi_gains_with_valid_indices() {
    for name in ["paper-4dg", "paper-4dg-varied"] {
        let m = example(name);
        for dg in &m.dgs {
            let l = local_design(dg, 1e-8).unwrap();
            let (a, _) = dg_matrices(dg);
            let mut acl = a.clone();
            acl[(1, 0)] += l.kp / dg.l_t;
            acl[(1, 2)] += l.ki / dg.l_t;
            assert!(crate::linalg::max_real_eig(&acl) < 0.0);
            assert!(l.nu < 0.0 && l.rho > 0.0, "{l:?}");
            // X-EID at the reported (ν, ρ) (Prop. 1): solve for P with ν, ρ fixed
            let mut lmi = Lmi::new();
            let p = lmi.symmetric(3);
            let pa = MatExpr::right_mul(&p, &acl);
            let mut tl = pa.add(&pa.transpose()).scale(-1.0);
            let mut br = MatExpr::zeros(3, 3);
            for k in 0..3 {
                tl.get_mut(k, k)
                    .add_assign_scaled(&Affine::constant(-l.rho * 0.999), 1.0);
                *br.get_mut(k, k) = Affine::constant(-l.nu * 1.001);
            }
            let off = p
                .scale(-1.0)
                .add(&MatExpr::from_const(&(DMatrix::identity(3, 3) * 0.5)));
            lmi.psd(MatExpr::blocks(
                &[3, 3],
                &[3, 3],
                &[
                    vec![Some(tl), Some(off.clone())],
                    vec![Some(off.transpose()), Some(br)],
                ],
            ));
            lmi.psd(p);
            let s = lmi.solve(1e-9, 200).unwrap();
            assert!(s.ok(), "{name} {}: {:?}", dg.id, s.status);
            let (nu_a, rho_a) = analysis_indices(&acl, 1e-8).unwrap();
            assert!(nu_a.is_finite() && rho_a.is_finite());
        }
    }
}

#[test]
fn line_indices_match_the_analytic_optimum() {
    let m = example("paper-4dg-varied");
    let nu = -0.01;
    for (line, (n, rho)) in m.lines.iter().zip(line_indices(&m, nu).unwrap()) {
        assert_eq!(n, nu);
        let exact = line.r * (1.0 + line.r * nu.abs());
        assert!((rho - exact).abs() < 1e-6 * exact);
    }
}

/// The paper pipeline runs end to end and reports its (failing) certificate truthfully.
#[test]
fn paper_mode_reports_its_certificate_truthfully() {
    let m = example("paper-4dg");
    let mut log = |_: &str, _: f64, _: &str| {};
    let d = paper_design(&m, &Validated::default(), &Validated::default(), &mut log).unwrap();
    let c = &d.certificate;
    let w_min = c.lmi_min_eig.unwrap();
    // holds iff every condition holds; with the printed structure W is indefinite
    assert_eq!(
        c.holds,
        w_min > 0.0 && c.slack_trace <= 1e-9 && c.hinf_norm.unwrap() <= c.gamma.unwrap()
    );
    assert!(w_min < 0.0 && c.slack_trace > 0.0 && !c.holds);
    // the slack level equals what W needs: λmin(W) ≈ −tr(s_W)/dim
    let dim = 11 * m.n_dgs() + 4 * m.n_lines();
    assert!((w_min + c.slack_trace / dim as f64).abs() <= 1e-3 * w_min.abs());
    // hard graph: physical links only; Laplacian rows
    let phys = m.physical_neighbours();
    let k = d.k_matrix();
    for i in 0..m.n_dgs() {
        for j in 0..m.n_dgs() {
            if k[(i, j)] != 0.0 {
                assert!(phys.contains(&(i.min(j), i.max(j))));
            }
        }
    }
    assert!(d
        .local
        .iter()
        .all(|g| g.nu.unwrap() < 0.0 && g.rho.unwrap() > 0.0));
    assert!(d.lines.iter().all(|g| g.nu.unwrap() < 0.0));
}

#[test]
fn paper_mode_without_slack_names_the_stage_and_the_minor() {
    let m = example("paper-4dg");
    let mut log = |_: &str, _: f64, _: &str| {};
    let s = PaperSettings {
        slack: false,
        ..Default::default()
    };
    let e = paper_design(
        &m,
        &Validated::default(),
        &Validated::new(s).unwrap(),
        &mut log,
    )
    .unwrap_err();
    let text = e.to_string();
    assert!(
        text.starts_with("global: infeasible") && text.contains("minor"),
        "{text}"
    );
    // the same through the Schur-reduced path
    let s = PaperSettings {
        slack: false,
        max_sdp_dim: Some(10),
        ..Default::default()
    };
    let text = paper_design(
        &m,
        &Validated::default(),
        &Validated::new(s).unwrap(),
        &mut log,
    )
    .unwrap_err()
    .to_string();
    assert!(text.contains("W_SS") && text.contains("minor"), "{text}");
}

/// The Schur-reduced path with slack bisection agrees with the direct solve.
#[test]
fn schur_reduction_agrees_with_the_full_lmi() {
    let m = example("paper-4dg");
    let mut log = |_: &str, _: f64, _: &str| {};
    // with the γ̃ weight negligible both minimise the slack level alone
    let s = PaperSettings {
        c1: 1e-9,
        ..Default::default()
    };
    let full = paper_design(
        &m,
        &Validated::default(),
        &Validated::new(s).unwrap(),
        &mut log,
    )
    .unwrap();
    let s = PaperSettings {
        c1: 1e-9,
        max_sdp_dim: Some(10),
        ..Default::default()
    };
    let red = paper_design(
        &m,
        &Validated::default(),
        &Validated::new(s).unwrap(),
        &mut log,
    )
    .unwrap();
    let (a, b) = (full.certificate.slack_trace, red.certificate.slack_trace);
    assert!((a - b).abs() <= 1e-3 * a, "{a} vs {b}");
    // and the bisection's slack is never above the joint optimum's
    let full = paper_design(&m, &Validated::default(), &Validated::default(), &mut log).unwrap();
    assert!(b <= full.certificate.slack_trace * (1.0 + 1e-6));
}

#[test]
fn zero_nu_line_is_refused() {
    let s = PaperSettings {
        nu_line: 0.0,
        ..Default::default()
    };
    assert!(s.validate().unwrap_err().contains("singular"));
}

/// With `communication.candidates`, Theorem 3's link variables Q_I[i,j] are exactly the
/// candidates, both directions, with their costs as L1 factors, and the design's gains
/// link only those pairs.
#[test]
fn theorem_3_links_are_the_microgrids_candidates() {
    use crate::synthesis::graph::testing::{four_dg_expected_pairs, four_dg_with_candidates};
    let m = four_dg_with_candidates();
    let n = m.n_dgs();
    let mut want = vec![vec![None; n]; n];
    for (i, j, c) in four_dg_expected_pairs() {
        want[i][j] = Some(c);
    }
    for graph in [Graph::Hard, Graph::Soft] {
        let s = PaperSettings {
            graph,
            ..Default::default()
        };
        assert_eq!(super::global::link_factors(&m, &s).unwrap(), want);
    }
    // with c_link = 0 nothing drives a link to zero (at the default c_link = 1 every k_ij
    // is pruned on paper-4dg): the design links candidate pairs only, the non-physical
    // DG1–DG4 among them
    let free = PaperSettings {
        c_link: 0.0,
        ..Default::default()
    };
    let mut log = |_: &str, _: f64, _: &str| {};
    let d = paper_design(
        &m,
        &Validated::default(),
        &Validated::new(free).unwrap(),
        &mut log,
    )
    .unwrap();
    let k = d.k_matrix();
    for i in 0..n {
        for j in 0..n {
            if i != j && k[(i, j)] != 0.0 {
                assert!(want[i][j].is_some(), "link {j}->{i}: {k}");
            }
        }
    }
    assert!(k[(0, 3)] != 0.0 && k[(3, 0)] != 0.0, "{k}");
}

/// Without a `communication` block Theorem 3's link variables are the rule of the lines
/// (hard: physical pairs, factor 1; soft: every pair, 1 if physical else the soft factor).
#[test]
fn theorem_3_links_without_candidates_follow_the_lines() {
    use crate::synthesis::graph::testing::{old_rule, without_communication};
    for m in without_communication() {
        let n = m.n_dgs();
        for graph in [Graph::Hard, Graph::Soft] {
            let s = PaperSettings {
                graph,
                soft_factor: 2.5,
                ..Default::default()
            };
            let got: Vec<(usize, usize, f64)> = super::global::link_factors(&m, &s)
                .unwrap()
                .into_iter()
                .enumerate()
                .flat_map(|(i, row)| {
                    row.into_iter()
                        .enumerate()
                        .filter_map(move |(j, f)| f.map(|f| (i, j, f)))
                })
                .collect();
            assert_eq!(got, old_rule(&m, graph, 2.5), "{} {graph:?}", m.name);
            assert!((0..n).all(|i| super::global::link_factors(&m, &s).unwrap()[i][i].is_none()));
        }
    }
}

/// A soft factor that cannot be a candidate's cost (FORMAT.md: > 0) is refused by name, in
/// both modes.
#[test]
fn a_soft_factor_must_be_positive() {
    use crate::synthesis::certified::CertifiedSettings;
    for bad in [0.0, -1.0, f64::INFINITY, f64::NAN] {
        let paper = PaperSettings {
            soft_factor: bad,
            ..Default::default()
        };
        let certified = CertifiedSettings {
            soft_factor: bad,
            ..Default::default()
        };
        for e in [paper.validate(), certified.validate()] {
            let e = e.unwrap_err();
            assert!(e.contains("soft_factor"), "{e}");
        }
    }
}
