//! Tests of the robust bound, its certificate and the load box.

use super::*;
use crate::test_example as example;
use dcmg_fmu::model::equations::{error_system_with_loads, voltage_output, Gains};

/// The paper-4dg loop with common gains kP = −100, kI = −3000 and current feedback
/// kC = −5 Ω, no consensus, at incremental conductances g.
fn loop_at(m: &Microgrid, g: &DVector<f64>) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let n = m.n_dgs();
    let gains = Gains {
        kp: vec![-100.0; n],
        ki: vec![-3000.0; n],
        kc: vec![-5.0; n],
        k: DMatrix::zeros(n, n),
    };
    let sys = error_system_with_loads(m, g, &gains);
    (sys.A, sys.E, voltage_output(m))
}

fn to_c(m: &DMatrix<f64>) -> DMatrix<C64> {
    m.map(|x| C64::new(x, 0.0))
}

/// G(jω) by a plain dense solve.
fn transfer(a: &DMatrix<f64>, e: &DMatrix<f64>, c: &DMatrix<f64>, w: f64) -> DMatrix<C64> {
    let n = a.nrows();
    let mut z = to_c(&(-a));
    for i in 0..n {
        z[(i, i)] += C64::new(0.0, w);
    }
    let x = ComplexLu::new(z).unwrap().solve(&to_c(e)).unwrap();
    to_c(c) * x
}

/// σ_max of the augmented system Σ_γ at one frequency, written out as a matrix:
/// `[D^{1/2}; I] G [J D^{-1/2}, I/γ]` with J the w_v columns times −r.
fn augmented_sigma(g: &DMatrix<C64>, r: &[f64], d: &[f64], gamma: f64) -> f64 {
    let (p, m) = (g.nrows(), g.ncols());
    let n = r.len();
    let mut right = DMatrix::<C64>::zeros(m, n + m);
    for i in 0..n {
        right[(wv(i), i)] = C64::new(-r[i] / d[i].sqrt(), 0.0);
    }
    for j in 0..m {
        right[(j, n + j)] = C64::new(1.0 / gamma, 0.0);
    }
    let mut left = DMatrix::<C64>::zeros(2 * p, p);
    for i in 0..p {
        left[(i, i)] = C64::new(d[i].sqrt(), 0.0);
        left[(p + i, i)] = C64::new(1.0, 0.0);
    }
    (left * g * right).singular_values().max()
}

fn setup() -> (Microgrid, LoadBox, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let m = example("paper-4dg");
    let b = LoadBox::of(&m);
    let (a, e, c) = loop_at(&m, &b.centre());
    (m, b, a, e, c)
}

#[test]
fn the_level_is_the_smallest_gamma_the_augmented_system_allows() {
    let (_, b, a, e, c) = setup();
    let r = b.radius();
    let d = [0.5, 0.7, 1.3, 0.9];
    for w in [0.0, 3.0, 37.0, 400.0] {
        let g = transfer(&a, &e, &c, w);
        let lv = level(&g, &r, &d, false).unwrap();
        let s = lv.gamma();
        assert!(augmented_sigma(&g, &r, &d, s * (1.0 + 1e-6)) < 1.0, "{w}");
        assert!(augmented_sigma(&g, &r, &d, s * (1.0 - 1e-6)) > 1.0, "{w}");
    }
    // a radius so large that no γ works: the level says so
    let g = transfer(&a, &e, &c, 37.0);
    let huge: Vec<f64> = r.iter().map(|x| 1e3 * x).collect();
    assert!(level(&g, &huge, &d, false).is_none());
}

#[test]
fn the_gradient_matches_finite_differences() {
    let (_, b, a, e, c) = setup();
    let r = b.radius();
    let d = vec![0.5, 0.7, 1.3, 0.9];
    let w = 37.0;
    let value = |a: &DMatrix<f64>, d: &[f64]| {
        level(&transfer(a, &e, &c, w), &r, d, false)
            .unwrap()
            .gamma()
    };
    let g = transfer(&a, &e, &c, w);
    let lv = level(&g, &r, &d, true).unwrap();
    let grad = level_gradient(&a, &e, &c, w, &g, &r, &d, &lv).unwrap();
    // central differences with a step relative to the entry; the error allowed is the
    // truncation O(h²) plus the rounding of γ* (≈ 1e-15 γ*) amplified by 1/h
    for (p, q) in [(1, 0), (1, 1), (1, 4), (0, 12), (4, 5)] {
        let h = 1e-4 * a[(p, q)].abs().max(1.0);
        let (mut ap, mut am) = (a.clone(), a.clone());
        ap[(p, q)] += h;
        am[(p, q)] -= h;
        let fd = (value(&ap, &d) - value(&am, &d)) / (2.0 * h);
        let an = grad.d_a(p, q);
        let tol = 1e-5 * an.abs() + 1e-13 / h;
        assert!((an - fd).abs() <= tol, "A[{p},{q}]: {an} vs {fd}");
    }
    for i in 0..4 {
        let h: f64 = 1e-5;
        let (mut dp, mut dm) = (d.clone(), d.clone());
        dp[i] *= h.exp();
        dm[i] *= (-h).exp();
        let fd = (value(&a, &dp) - value(&a, &dm)) / (2.0 * h);
        let an = grad.log_d[i];
        assert!(
            (an - fd).abs() <= 1e-5 * an.abs() + 1e-10,
            "ln d[{i}]: {an} vs {fd}"
        );
    }
}

#[test]
fn the_bound_brackets_a_dense_sweep_and_its_certificate_is_tight() {
    let (_, b, a, e, c) = setup();
    let r = b.radius();
    let d = vec![1.0; 4];
    let eig: Vec<C64> = eigenvalues(&a).iter().copied().collect();
    let bound = robust_bound(&a, &e, &c, &r, &d, &eig, 1e-7).unwrap();
    let sweep = freq::log_grid(1e-2, 1e5, 3000)
        .into_iter()
        .chain([0.0])
        .map(|w| {
            level(&transfer(&a, &e, &c, w), &r, &d, false)
                .unwrap()
                .gamma()
        })
        .fold(0.0, f64::max);
    assert!(sweep <= bound.upper, "{sweep} > {bound:?}");
    assert!(bound.lower >= (1.0 - 1e-4) * sweep, "{sweep} vs {bound:?}");
    let cert = certify(&a, &e, &c, &r, &d, bound);
    assert!(cert.holds(), "{cert:?}");
    assert!(cert.gamma <= 1.001 * bound.upper);
    // below the bound no P can exist: the Riccati route (which tries up to 5 % above
    // the given bound) must not claim it
    let below = RobustBound {
        upper: 0.9 * bound.lower,
        ..bound
    };
    let wrong = certify(&a, &e, &c, &r, &d, below);
    assert!(!wrong.holds(), "{bound:?} {wrong:?}");
}

/// What the certificate claims, checked on its own terms at every corner of the box and
/// at random interior points: a Hurwitz loop whose voltage H∞ norm is at most γ.
#[test]
fn the_certificate_covers_every_corner() {
    let (m, b, a, e, c) = setup();
    let r = b.radius();
    let d = vec![1.0; 4];
    let eig: Vec<C64> = eigenvalues(&a).iter().copied().collect();
    let bound = robust_bound(&a, &e, &c, &r, &d, &eig, 1e-7).unwrap();
    let cert = certify(&a, &e, &c, &r, &d, bound);
    assert!(cert.holds());
    let mut points: Vec<DVector<f64>> = (0..16).map(|k| b.corner(k)).collect();
    let mut s = 5u64;
    for _ in 0..8 {
        let t: Vec<f64> = (0..4)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64
            })
            .collect();
        points.push(b.point(&t));
    }
    for g in &points {
        let (ag, eg, cg) = loop_at(&m, g);
        let h = certificate::hinf_norm(&ag, &eg, &cg, 1e-7).unwrap();
        assert!(
            h.value() <= cert.gamma,
            "{g}: {} > {}",
            h.value(),
            cert.gamma
        );
    }
}

/// Brute force over every pair of DGs and every combination of their bounds, for box
/// sizes 1–40: some corner of the set has it; every point is a corner; the count is
/// 2 + 2⌈log₂ N⌉ (N ≥ 3).
#[test]
fn pairwise_corners_cover_every_pair_of_bounds() {
    for n in 1..=40usize {
        let b = LoadBox {
            g_lo: (0..n).map(|i| -(i as f64) - 1.0).collect(),
            g_hi: (0..n).map(|i| i as f64 + 1.0).collect(),
            g_nominal: vec![0.0; n],
        };
        let corners = b.pairwise_corners();
        for c in &corners {
            assert!((0..n).all(|i| c[i] == b.g_lo[i] || c[i] == b.g_hi[i]));
        }
        for i in 0..n {
            for j in 0..n {
                for (hi_i, hi_j) in [(false, false), (false, true), (true, false), (true, true)] {
                    if i == j && hi_i != hi_j {
                        continue;
                    }
                    let at = |k: usize, hi: bool| if hi { b.g_hi[k] } else { b.g_lo[k] };
                    assert!(
                        corners
                            .iter()
                            .any(|c| c[i] == at(i, hi_i) && c[j] == at(j, hi_j)),
                        "N = {n}: DG{i} {hi_i}, DG{j} {hi_j}"
                    );
                }
            }
        }
        if n >= 3 {
            let bits = (n as f64).log2().ceil() as usize;
            assert_eq!(corners.len(), 2 + 2 * bits, "N = {n}");
        }
    }
}

/// With a monotone test (holds iff f ≤ f*) the bisection ends within 2^-steps of f*
/// from below, tries the whole box first and the guess second, each once; the whole box
/// returns 1 at once and a test that never holds returns None.
#[test]
fn the_largest_shrink_brackets_the_edge() {
    let b = LoadBox::of(&example("paper-4dg"));
    for (edge, guess) in [
        (0.3, None),
        (0.77, Some(0.5)),
        (0.05, Some(0.9)),
        (0.999, Some(0.2)),
    ] {
        let mut tried = Vec::new();
        let (f, g) = largest_certified_shrink(&b, 10, guess, |bx, f| {
            tried.push(f);
            assert_eq!(bx, &b.shrunk(f));
            (f <= edge).then_some(2.0 * f)
        })
        .unwrap();
        assert!(f <= edge && edge - f <= 1.0 / 1024.0, "{edge}: {f}");
        assert_eq!(g, 2.0 * f);
        assert_eq!(tried[0], 1.0);
        if let Some(x) = guess {
            assert_eq!(tried[1], x);
        }
        assert_eq!(tried.len(), 1 + guess.is_some() as usize + 10);
        let mut sorted = tried.clone();
        sorted.dedup();
        assert_eq!(
            sorted.len(),
            tried.len(),
            "a fraction tried twice: {tried:?}"
        );
    }
    assert_eq!(
        largest_certified_shrink(&b, 10, None, |_, _| Some(())),
        Some((1.0, ()))
    );
    let mut count = 0;
    assert!(largest_certified_shrink(&b, 6, Some(0.5), |_, _| {
        count += 1;
        None::<()>
    })
    .is_none());
    assert_eq!(count, 8);
}

#[test]
fn shrinking_moves_the_box_onto_the_nominal_point() {
    let m = example("paper-4dg");
    let b = LoadBox::of(&m);
    assert_eq!(b.shrunk(1.0), b);
    let p = b.shrunk(0.0);
    for i in 0..4 {
        assert!((p.g_lo[i] - b.g_nominal[i]).abs() < 1e-15);
        assert!((p.g_hi[i] - b.g_nominal[i]).abs() < 1e-15);
        assert!(b.g_lo[i] <= b.g_nominal[i] && b.g_nominal[i] <= b.g_hi[i]);
    }
}
