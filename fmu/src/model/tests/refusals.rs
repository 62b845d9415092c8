//! Tests of the refusals: bad values are refused naming the variable and leave the state
//! alone, wrong shapes give errors or NaN outputs, never a panic.
//!
//! Uses: the shared set-up of [`super`].

use super::*;

#[test]
fn bad_values_are_refused_with_the_variable_name_and_leave_the_state_alone() {
    let Case {
        d, mut sim, p, u, ..
    } = case("paper-4dg.json", 40.0);
    let x0 = perturbed(&d);
    let mut s = x0.clone();
    let expect =
        |sim: &mut Simulator, s: &mut State, p: &Parameters, u: &Inputs, h: f64, want: &str| {
            let e = sim.step(s, p, u, h).unwrap_err();
            assert!(e.to_string().contains(want), "{e} should name {want}");
            e
        };
    for h in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            expect(&mut sim, &mut s, &p, &u, h, "step"),
            ModelError::BadStep { .. }
        ));
    }
    let mut bad = u.clone();
    bad.load_y[1] = -0.1;
    assert!(matches!(
        expect(&mut sim, &mut s, &p, &bad, 1e-3, "DG2.load.Y"),
        ModelError::Negative { .. }
    ));
    let mut bad = u.clone();
    bad.load_i[2] = f64::NAN;
    assert!(matches!(
        expect(&mut sim, &mut s, &p, &bad, 1e-3, "DG3.load.I"),
        ModelError::NonFinite { .. }
    ));
    let mut bad = u.clone();
    bad.load_p[3] = f64::NAN;
    expect(&mut sim, &mut s, &p, &bad, 1e-3, "DG4.load.P");
    let mut bad = u.clone();
    bad.w_line[0] = f64::INFINITY;
    expect(&mut sim, &mut s, &p, &bad, 1e-3, "L1.w");
    let mut bad = u.clone();
    bad.w_c.pop();
    assert!(matches!(
        expect(&mut sim, &mut s, &p, &bad, 1e-3, "w_c"),
        ModelError::BadLength {
            expected: 4,
            got: 3,
            ..
        }
    ));
    let mut bp = p.clone();
    bp.kp[0] = f64::NAN;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "DG1.kP");
    let mut bp = p.clone();
    bp.k[(0, 2)] = f64::NEG_INFINITY;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "DG1.k.DG3");
    let mut bp = p.clone();
    bp.cpl_v_th = 0.0;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "cpl.V_th");
    let mut bp = p.clone();
    bp.secondary.links[0].k = f64::NAN;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "secondary.links[0].k");
    let mut bp = p.clone();
    bp.secondary.links[1].j = bp.secondary.links[1].i;
    expect(&mut sim, &mut s, &bp, &u, 1e-3, "secondary.links[1]");
    let mut bs = s.clone();
    bs.i_line[2] = f64::NAN;
    expect(&mut sim, &mut bs, &p, &u, 1e-3, "L3.I");
    assert_eq!(s, x0, "a refused step must not touch the state");
    // an unstable loop over a long step overflows: an error, not a panic or an inf state
    let mut bp = p.clone();
    bp.kp = vec![50.0; 4];
    let e = expect(&mut sim, &mut s, &bp, &u, 1e3, "overflow");
    assert!(matches!(e, ModelError::Diverged { .. }));
    let mut cpl = u.clone();
    cpl.load_p = vec![100.0; 4];
    let e = sim.step(&mut s, &bp, &cpl, 1e3).unwrap_err();
    assert!(matches!(e, ModelError::Diverged { .. }), "{e}");
    assert_eq!(s, x0);
    // and the simulator is still usable
    sim.step(&mut s, &p, &u, 1e-3).unwrap();
}

#[test]
fn wrong_shapes_give_errors_or_nan_outputs_never_a_panic() {
    let Case { sim, p, u, .. } = case("paper-4dg.json", 40.0);
    let s = State::zeros(3, 4);
    let out = sim.outputs(&s, &p, &u);
    assert!(out.v.iter().all(|v| v.is_nan()) && out.v_avg.is_nan());
    assert_eq!(out.v.len(), 4);
    assert!(sim.derivative(&[0.0; 5], &p, &u).is_err());
    let mut bp = p.clone();
    bp.k = DMatrix::zeros(3, 3);
    assert!(sim.linear_part(&bp, &u).is_err());
    assert!(sim.check(&State::zeros(4, 4), &bp, &u).is_err());
}
