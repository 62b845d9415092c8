use super::*;
use crate::sharing::family::testing::physical;

fn local_design() -> Design {
    let m = crate::test_example("paper-4dg");
    crate::baseline::local_only(&m, &Default::default()).unwrap()
}

/// With ŷ = y the flow is the FMU crate's continuous secondary loop.
#[test]
fn the_flow_with_current_values_is_the_fmu_loop() {
    let d = local_design();
    let a = physical(&d);
    let g = d.microgrid.load_conductance();
    let f = Flow::new(&d, &a, &g, 3.0, 0.4).unwrap();
    let want = fmu_reduced(&d, &a, &g, 3.0, 0.4);
    let got = reduced_continuous(&f);
    assert!(
        (&got - &want).amax() <= 1e-9 * want.amax(),
        "{}",
        (&got - &want).amax()
    );
    // ν is an equilibrium direction of the continuous loop with a unit mean shift
    let r = f.continuous() * &f.nu;
    assert!(r.amax() <= 1e-9 * f.continuous().amax(), "{}", r.amax());
}

/// The lifted map against a brute-force simulation of the hybrid system: the same
/// state after one period, by fine explicit integration of X' = A_h X + B_h ŷ with the
/// jumps applied by hand.
#[test]
fn the_lifted_map_is_one_period_of_the_hybrid_system() {
    let d = local_design();
    let a = physical(&d);
    let g = d.microgrid.load_conductance();
    let f = Flow::new(&d, &a, &g, 2.0, 0.3).unwrap();
    let (period, q, a0) = (0.004, 1usize, 0.0013);
    let l = Lifted::new(&f, period, q, a0).unwrap();
    let (nx, n) = (f.nx(), f.n_dgs());
    let dim = Lifted::dim(&f, q);
    let mut rng = crate::rng::SplitMix64::new(3);
    let xi0: DVector<f64> = DVector::from_fn(dim, |_, _| rng.unit() - 0.5);
    // brute force: x, ŷ, queue
    let mut x = xi0.rows(0, nx).into_owned();
    let mut yh = xi0.rows(nx, n).into_owned();
    let queue: Vec<DVector<f64>> = (0..=q)
        .map(|i| xi0.rows(nx + n + i * n, n).into_owned())
        .collect();
    let steps = 40_000;
    let h = period / steps as f64;
    let mut arrived = false;
    for s in 0..steps {
        let t = s as f64 * h;
        if !arrived && t >= a0 - 1e-15 {
            yh = queue[q].clone();
            arrived = true;
        }
        // RK4 with ŷ held
        let rhs = |x: &DVector<f64>| &f.A * x + &f.B * &yh;
        let k1 = rhs(&x);
        let k2 = rhs(&(&x + &k1 * (h / 2.0)));
        let k3 = rhs(&(&x + &k2 * (h / 2.0)));
        let k4 = rhs(&(&x + &k3 * h));
        x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    let mut want = DVector::zeros(dim);
    want.rows_mut(0, nx).copy_from(&x);
    want.rows_mut(nx, n).copy_from(&yh);
    want.rows_mut(nx + n, n).copy_from(&(&f.S * &x));
    for i in 1..=q {
        want.rows_mut(nx + n + i * n, n).copy_from(&queue[i - 1]);
    }
    let got = &l.m * &xi0;
    let err = (&got - &want).amax() / want.amax();
    assert!(err < 1e-7, "relative error {err}");
    // ν is a fixed point of the lifted map
    let fixed = &l.m * &l.nu - &l.nu;
    assert!(fixed.amax() < 1e-9, "{}", fixed.amax());
}

/// The Stein proof agrees with the spectral radius, and the discrete gain proof with a
/// frequency sweep: it holds just above the swept peak and never below it.
#[test]
fn discrete_proofs_bracket_computed_values() {
    let mut rng = crate::rng::SplitMix64::new(11);
    let n = 6;
    let raw = DMatrix::from_fn(n, n, |_, _| rng.unit() - 0.5);
    let rho = crate::linalg::eigenvalues(&raw)
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    let stable = &raw * (0.9 / rho);
    let unstable = &raw * (1.05 / rho);
    assert!(prove_schur(&stable));
    assert!(!prove_schur(&unstable));
    // B narrower than C is tall, and B as wide as the state (a Gramian root, as in the
    // delay cover, where the feedthrough's order-n_w matrix is handled through C's side)
    for width in [2, n] {
        let b = DMatrix::from_fn(n, width, |_, _| rng.unit() - 0.5);
        let c = DMatrix::from_fn(3, n, |_, _| rng.unit() - 0.5);
        let mut peak = 0.0f64;
        for k in 0..20_000 {
            let th = std::f64::consts::PI * k as f64 / 19_999.0;
            let z = nalgebra::Complex::new(th.cos(), th.sin());
            let zi = DMatrix::<nalgebra::Complex<f64>>::identity(n, n) * z
                - stable.map(|x| nalgebra::Complex::new(x, 0.0));
            let g = c.map(|x| nalgebra::Complex::new(x, 0.0))
                * zi.try_inverse().unwrap()
                * b.map(|x| nalgebra::Complex::new(x, 0.0));
            peak = peak.max(g.singular_values()[0]);
        }
        assert!(
            prove_discrete_gain(&stable, &b, &c, peak * 1.01)
                .unwrap()
                .holds
        );
        assert!(!prove_discrete_gain(&stable, &b, &c, peak * 0.99).is_some_and(|p| p.holds));
    }
}

/// The Gramian by doubling against a fine quadrature.
#[test]
fn gramian_matches_quadrature() {
    let a = DMatrix::from_row_slice(2, 2, &[-3.0, 1.0, 0.0, -400.0]);
    let b = DMatrix::from_row_slice(2, 1, &[1.0, 2.0]);
    let t = 0.05;
    let w = gramian(&a, &b, t).unwrap();
    let steps = 200_000;
    let h = t / steps as f64;
    let mut want = DMatrix::zeros(2, 2);
    for s in 0..steps {
        let u = (s as f64 + 0.5) * h;
        let e = expm(&(&a * u)).unwrap() * &b;
        want += &e * e.transpose() * h;
    }
    assert!((&w - &want).amax() < 1e-6 * want.amax(), "{w} vs {want}");
}

/// One doubling chain gives the Gramians of the halved widths, bit for bit what the chain
/// of each width computes (the delay cover's memo relies on it), and none of a width the
/// chain does not pass through.
#[test]
fn a_gramian_chain_holds_the_halved_widths_exactly() {
    let a = DMatrix::from_row_slice(3, 3, &[-3.0, 1.0, 0.5, 0.0, -400.0, 20.0, 7.0, -2.0, -90.0]);
    let b = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 2.0, -1.0, 0.3, 4.0]);
    let t = 0.01;
    let levels = super::proofs::gramian_levels(&a, &b, t, 6);
    assert_eq!(levels.len(), 6);
    for (k, level) in levels.iter().enumerate() {
        let alone = gramian(&a, &b, t / 2f64.powi(k as i32)).unwrap();
        assert_eq!(level.as_ref().unwrap(), &alone, "level {k}");
    }
    // a chain of a few steps has no more levels than steps + 1
    let short = super::proofs::gramian_levels(&a, &b, 1e-5, 30);
    assert!(short.len() < 30 && !short.is_empty());
    let last = 1e-5 * 0.5f64.powi(short.len() as i32 - 1);
    assert_eq!(
        short.last().unwrap().as_ref().unwrap(),
        &gramian(&a, &b, last).unwrap()
    );
}

/// A delay of one period is the same exchange whether the value arrives just before the
/// next sample (q = 0, a₀ → T) or at it with one more sample in flight (q = 1, a₀ = 0): the
/// lost links' delay proofs take the second, the cover's cells end on the first. The two
/// lifted maps have the same nonzero spectrum (the larger one adds zeros), so the same
/// spectral radius, at several gains.
#[test]
fn one_period_of_delay_is_one_exchange_in_both_layouts() {
    let d = local_design();
    let a = physical(&d);
    let g = d.microgrid.load_conductance();
    let period = 0.01;
    for (k, k_p) in [(2.0, 0.3), (10.0, 1.0), (40.0, 3.0)] {
        let f = Flow::new(&d, &a, &g, k, k_p).unwrap();
        let late = Lifted::new(&f, period, 0, period * (1.0 - 1e-12))
            .unwrap()
            .radius();
        let queued = Lifted::new(&f, period, 1, 0.0).unwrap().radius();
        assert!((late - queued).abs() <= 1e-9, "k = {k}: {late} vs {queued}");
    }
}

/// The screens' offset grid (powers of one exponential) gives the lifted map of separate
/// exponentials at every offset of the period, to rounding.
#[test]
fn the_offset_grid_is_the_lifted_map_at_its_offsets() {
    let d = local_design();
    let a = physical(&d);
    let g = d.microgrid.load_conductance();
    let f = Flow::new(&d, &a, &g, 2.0, 0.3).unwrap();
    let (period, m) = (0.01, 20);
    let grid = OffsetGrid::new(&f, period, m).unwrap();
    for (q, j) in [(0usize, 0usize), (0, 7), (1, 0), (2, 13), (3, 19)] {
        let a0 = j as f64 * period / m as f64;
        let want = Lifted::new(&f, period, q, a0).unwrap().m;
        let got = grid.lifted(&f, q, j).m;
        let err = (&got - &want).amax();
        assert!(err <= 1e-9 * want.amax(), "q = {q}, j = {j}: {err:e}");
    }
}

/// The cover returns contiguous cells from delay 0, none wider than the period,
/// and at every cell's two ends the lifted loop is stable by its eigenvalues (a necessary
/// condition computed independently of the small-gain proof).
#[test]
fn the_cover_is_contiguous_stable_at_its_cells_ends_and_continues_itself() {
    let d = local_design();
    let a = physical(&d);
    let g = d.microgrid.load_conductance();
    let f = Flow::new(&d, &a, &g, 10.0, 1.0).unwrap();
    let (period, cap) = (0.01, 0.03);
    let cover = certify_delays(&f, period, cap);
    let mut end = 0.0;
    for c in &cover.cells {
        let (lo, hi) = c.delays(period);
        assert!((lo - end).abs() <= 1e-12, "gap at {lo} (covered to {end})");
        assert!(c.width <= period * (1.0 + 1e-12) && c.a0 + c.width <= period * (1.0 + 1e-12));
        for a0 in [c.a0, c.a0 + c.width * (1.0 - 1e-9)] {
            let (q, a0) = if a0 >= period {
                (c.q + 1, 0.0)
            } else {
                (c.q, a0)
            };
            let rho = Lifted::new(&f, period, q, a0).unwrap().radius();
            assert!(rho < 1.0, "cell at {lo} s: rho = {rho}");
        }
        end = hi;
    }
    assert_eq!(cover.tau_max, end.min(cap));
    // a period's cells refine the period's before (it starts from them): each lies in one
    // of them
    for q in 1..=cover.cells.last().unwrap().q {
        let before: Vec<&Cell> = cover.cells.iter().filter(|c| c.q == q - 1).collect();
        for c in cover.cells.iter().filter(|c| c.q == q) {
            assert!(
                before.iter().any(|b| b.a0 <= c.a0 * (1.0 + 1e-12) + 1e-15
                    && c.a0 + c.width <= (b.a0 + b.width) * (1.0 + 1e-12)),
                "cell {c:?} of period {q} crosses the cells of period {}",
                q - 1
            );
        }
    }
    // no piece is proved twice and a later period fails only where it needs a cell the
    // period before did not have: the proofs are the cells plus one failure per halving,
    // (cells of the first period − 2) in it and (cells of period q − cells of period q − 1)
    // in every later one
    let per = |q: usize| cover.cells.iter().filter(|c| c.q == q).count();
    let last = cover.cells.last().unwrap().q;
    assert!(cover.stopped.is_none() && last == 2, "{cover:?}");
    assert_eq!(cover.proofs, cover.cells.len() + per(last) - 2, "{cover:?}");
    // continued from a cover of the first period, it is the same cover
    let same = |a: &DelayCover, b: &DelayCover| {
        a.cells == b.cells && a.tau_max == b.tau_max && a.stopped == b.stopped
    };
    let first = certify_delays(&f, period, period);
    assert!(first.stopped.is_none() && first.cells.len() < cover.cells.len());
    let n_first = first.cells.len();
    let continued = extend_cover(&f, period, cap, first.cells, &|_| {});
    assert!(same(&continued, &cover), "{continued:?}");
    assert_eq!(continued.proofs, cover.proofs - (n_first + per(0) - 2));
    // cells that end off the grid are not used: the cover starts again from 0
    let mut odd = cover.cells[..1].to_vec();
    odd[0].width *= 0.75;
    assert!(same(&extend_cover(&f, period, cap, odd, &|_| {}), &cover));
}
