//! Tests of the paper's pipeline.

use super::local::dg_matrices;
use super::*;
use crate::lmi::{Affine, Lmi, MatExpr};
use crate::settings::Validate;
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
