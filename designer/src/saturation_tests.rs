//! Properties of the certificate with the limits: it re-checks, the limited loop
//! (`SaturatedLoop`, the FMU's equations) integrated from the region's boundary returns with
//! V decreasing, and a region larger than the certified one is refused by the re-check.

use super::*;
use dcmg_fmu::model::equations::ConverterMode;
use std::sync::OnceLock;

/// paper-4dg with local gains, its certificate (one solve at δ = 0 plus two bisection steps).
fn certified() -> &'static (Design, Certificate) {
    static C: OnceLock<(Design, Certificate)> = OnceLock::new();
    C.get_or_init(|| {
        let d = crate::sharing::family::testing::local_design();
        let c = certify(&d, 2).unwrap();
        (d, c)
    })
}

fn v_of(p: &DMatrix<f64>, x: &DVector<f64>) -> f64 {
    (x.transpose() * p * x)[(0, 0)]
}

#[test]
fn the_certificate_re_checks_and_reports_an_overload_above_the_nominal_load() {
    let (d, c) = certified();
    assert!(c.check.holds && c.holds(), "{:?}", c.check);
    assert!(c.check.inclusion_max <= 1.0 && c.check.lmi_min_eig > 0.0);
    // the step is certified: δ_c² ξᵀPξ ≤ 1 and the bounds were taken at δ ≥ δ_c
    let v = v_of(&c.candidate.p, &(&c.problem.xi * c.step));
    assert!(
        v <= 1.0 + 1e-9 && c.step <= c.candidate.delta + 1e-12,
        "{v}"
    );
    assert!(c.step > 0.0);
    let block = limits_block(d, c);
    assert!(block.holds);
    assert_eq!(block.overload_factor, Some(d.equilibrium.i_s + c.step));
    // the current at the loaded equilibrium stays below i_max (C8)
    for i in 0..d.microgrid.n_dgs() {
        let it = d.equilibrium.i_t[i] + c.step * d.microgrid.i_rated()[i];
        assert!(it < d.microgrid.i_max(i), "DG {i}: {it}");
    }
}

#[test]
fn a_region_larger_than_the_certified_one_is_refused() {
    let (_, c) = certified();
    let mut big = c.candidate.clone();
    big.p *= 0.5; // the ellipsoid √2 times larger in every direction
    let r = recheck(&c.problem, &big);
    assert!(!r.holds && r.inclusion_max > 1.4, "{r:?}");
    // and a decrease condition broken by the multipliers' sign is refused too
    let mut bad = c.candidate.clone();
    bad.t[0] = -bad.t[0];
    assert!(!recheck(&c.problem, &bad).holds);
}

/// RK4 of the limited loop (S2) with the FMU's mode rule, w = 0, from x0; returns the
/// V-values at every step and whether a command saturated on the way.
fn simulate(
    sat: &SaturatedLoop,
    p: &DMatrix<f64>,
    x0: &DVector<f64>,
    h: f64,
    steps: usize,
) -> (Vec<f64>, bool) {
    let n = sat.command.nrows();
    let w = vec![0.0; sat.linear.n_disturbances()];
    let mut saturated = false;
    let mut f = |x: &DVector<f64>| {
        let modes: Vec<ConverterMode> = (0..n).map(|i| sat.mode_of(i, x.as_slice(), 0.0)).collect();
        assert!(
            modes
                .iter()
                .all(|m| !matches!(m, ConverterMode::High | ConverterMode::Low)),
            "a current limit was reached from the certified region"
        );
        saturated |= modes.iter().any(|m| *m != ConverterMode::Free);
        sat.field(x.as_slice(), &w, &modes)
    };
    let mut x = x0.clone();
    let mut vs = vec![v_of(p, &x)];
    for _ in 0..steps {
        let k1 = f(&x);
        let k2 = f(&(&x + &k1 * (h / 2.0)));
        let k3 = f(&(&x + &k2 * (h / 2.0)));
        let k4 = f(&(&x + &k3 * h));
        x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        vs.push(v_of(p, &x));
    }
    (vs, saturated)
}

/// From boundary points of E(P) — random directions, the directions of the largest command
/// excursions K_i x and of the largest current excursions — the limited loop's V decreases
/// (up to the integrator's error) and falls well below 1, and no current limit is reached.
#[test]
fn the_limited_loop_returns_from_the_boundary_of_the_region() {
    let (d, c) = certified();
    let sat = SaturatedLoop::new(
        d,
        &d.microgrid.incremental_conductance(),
        &ConverterLimits::from_design(d),
    );
    let p = &c.candidate.p;
    let q = linalg::inverse_and_log_det(p).unwrap().0;
    let n = p.nrows();
    let mut dirs: Vec<DVector<f64>> = Vec::new();
    for i in 0..sat.command.nrows() {
        dirs.push(&q * sat.command.row(i).transpose());
        let mut e = DVector::zeros(n);
        e[it_index(i)] = 1.0;
        dirs.push(&q * e);
    }
    let mut rng = crate::rng::SplitMix64::new(7);
    for _ in 0..6 {
        dirs.push(DVector::from_fn(n, |_, _| rng.unit() - 0.5));
    }
    let mut any_saturated = false;
    for (k, dir) in dirs.iter().enumerate() {
        for sign in [1.0, -1.0] {
            let x0 = dir * (sign / v_of(p, dir).sqrt());
            let (vs, saturated) = simulate(&sat, p, &x0, 2e-6, 25_000);
            any_saturated |= saturated;
            assert!((vs[0] - 1.0).abs() < 1e-9);
            for w in vs.windows(2) {
                assert!(
                    w[1] <= w[0] * (1.0 + 1e-9),
                    "direction {k}: V rose {} -> {}",
                    w[0],
                    w[1]
                );
            }
            assert!(
                *vs.last().unwrap() < 0.9,
                "direction {k}: V(0.05 s) = {}",
                vs.last().unwrap()
            );
        }
    }
    // the region reaches beyond the command's range: the dead zone binds on the way
    assert!(
        any_saturated,
        "no start point saturated a command: the test would not test (C2)"
    );
}
