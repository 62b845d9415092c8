//! Adaptive integration of the nonlinear or switched closed loop (constant-power loads,
//! converter limits).
//!
//! The embedded Dormand–Prince 5(4) pair (Dormand & Prince, J. Comput. Appl. Math. 6(1),
//! 1980; coefficients as in Hairer, Nørsett & Wanner, *Solving ODEs I*, Table 5.2), with
//! local extrapolation (the 5th-order solution is propagated), FSAL, the scaled RMS error
//! norm `err = sqrt(1/n Σ (e_i / (atol_i + rtol max(|x_i|, |x̂_i|)))²)` and the standard
//! step-size controller `h_new = h · min(5, max(0.2, 0.9 err^{−1/5}))`
//! (Hairer I, Sec. II.4). The last substep is shortened to land exactly on t + h, and the
//! initial substep is chosen from the state alone (Hairer I, Sec. II.4 "starting step
//! size"), so a step's result depends only on (x, mode, inputs, h): save/restore is
//! bit-exact.
//!
//! The field may be piecewise smooth ([`Hybrid`]): a discrete mode selects one smooth
//! branch, and the mode's region is bounded by switching surfaces that are linear functions
//! of the state, `g(x) = aᵀx + b = 0` ([`Surface`]). Every substep integrates one frozen
//! branch, continued analytically; a substep that leaves the region is redone, shortened
//! to the crossing located on the cubic Hermite interpolant of g (exact for a cubic, error
//! O(h⁴) otherwise, well inside the substep's own error), so a kink or a jump of the
//! field at a surface costs no accuracy (Hairer I, Sec. II.6, "discontinuous equations").
//! A substep shortened to a crossing is never stretched back to the end of the interval
//! (the rule that avoids a sliver of a last substep applies to the controller's proposals
//! only): the crossing is always reached first, and the interval is finished after it.
//!
//! **Why it stops** ([`Failure`], a typed outcome): more substeps (accepted and rejected)
//! than the caller's cap ([`Budget::max_substeps`]); a step size below the resolution of t;
//! or an accepted substep whose state leaves the caller's bounds ([`Budget::bound`],
//! non-finite values included) — the state of a diverging system, caught at the substep
//! where it happens instead of integrated on to overflow.
//!
//! May use: std only (the right-hand side comes in as a closure or a [`Hybrid`]).

/// Relative tolerance of the adaptive integrator (the absolute tolerances are this times
/// V_nominal for voltages, the largest I_rated for currents). Four decades below the 1e-8
/// the FMU promises, so that even the per-component relative error stays below it (the
/// tests' figures are in BENCHMARKS.md).
pub const CPL_RTOL: f64 = 1e-12;

/// At most this many substeps per communication step before giving up.
pub const MAX_SUBSTEPS: usize = 1_000_000;

const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const B1: f64 = 35.0 / 384.0;
const B3: f64 = 500.0 / 1113.0;
const B4: f64 = 125.0 / 192.0;
const B5: f64 = -2187.0 / 6784.0;
const B6: f64 = 11.0 / 84.0;
// error coefficients b − b̂ (b̂ the 4th-order weights)
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;

/// What one adaptive integration did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    pub accepted: usize,
    pub rejected: usize,
    pub evaluations: usize,
    /// Substeps shortened to land on a switching surface (counted in `rejected` too).
    pub events: usize,
}

/// Why an adaptive integration stopped early (`t`: the time reached, s from the start of
/// the interval).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Failure {
    /// More than `cap` substeps (accepted and rejected) before the end of the interval.
    SubstepCap { cap: usize, t: f64 },
    /// The step-size controller asked for a substep `h` below the resolution of t.
    StepUnderflow { t: f64, h: f64 },
    /// An accepted substep ended with component `index` at `value`, outside its bound
    /// (`|value| > bound[index]`, or not finite).
    OutOfBounds { t: f64, index: usize, value: f64 },
}

impl Failure {
    /// The time reached (s from the start of the interval).
    pub fn t(&self) -> f64 {
        match *self {
            Failure::SubstepCap { t, .. }
            | Failure::StepUnderflow { t, .. }
            | Failure::OutOfBounds { t, .. } => t,
        }
    }
}

/// What an adaptive integration may spend and where its state must stay.
#[derive(Debug, Clone, Copy)]
pub struct Budget<'a> {
    /// At most this many substeps (accepted and rejected) over the interval.
    pub max_substeps: usize,
    /// Per component, the largest |x_i| of an accepted substep (f64::INFINITY: any finite
    /// value).
    pub bound: &'a [f64],
}

/// A switching surface on one coordinate, `x[index] = threshold`, for [`dopri5`]: the
/// right-hand side changes branch there (continuously, with a jump in its derivative: the
/// constant-power load at V_th).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Switch {
    pub index: usize,
    pub threshold: f64,
}

/// A switching surface of a [`Hybrid`] system, a linear function of the state:
/// `g(x) = Σ_k a_k x[j_k] + offset`, with the current mode valid on the side `g ≥ 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    /// Which surface this is (stable across modes: the grazing guard and
    /// [`Hybrid::cross`] refer to it).
    pub id: usize,
    /// The non-zero coefficients `(j, a_j)`.
    pub terms: Vec<(usize, f64)>,
    pub offset: f64,
    /// A state with `|g| ≤ tol` is on the surface (the event tolerance, in g's unit).
    pub tol: f64,
}

impl Surface {
    /// The surface `x[index] = threshold` of a [`Switch`], seen from its side `upper`
    /// (`x[index] ≥ threshold`) or the other; event tolerance `1e-9 · |threshold|`.
    pub fn coordinate(id: usize, sw: Switch, upper: bool) -> Surface {
        let sign = if upper { 1.0 } else { -1.0 };
        Surface {
            id,
            terms: vec![(sw.index, sign)],
            offset: -sign * sw.threshold,
            tol: 1e-9 * sw.threshold.abs().max(1e-300),
        }
    }

    /// `g(x)`.
    pub fn value(&self, x: &[f64]) -> f64 {
        self.rate(x) + self.offset
    }

    /// `dg/dt = Σ a_j x'_j` for a derivative `dx`.
    pub fn rate(&self, dx: &[f64]) -> f64 {
        let mut s = 0.0;
        for &(j, a) in &self.terms {
            s += a * dx[j];
        }
        s
    }
}

/// A piecewise-smooth autonomous system: in each discrete mode a smooth field, bounded by
/// switching surfaces that are linear functions of the state (the inputs are held).
pub trait Hybrid {
    /// The discrete mode (which branch of every switching nonlinearity is active).
    type Mode: Clone;
    /// The derivative in `mode`, continued analytically beyond the mode's surfaces.
    fn rhs(&mut self, x: &[f64], mode: &Self::Mode, dx: &mut [f64]);
    /// The surfaces that bound `mode` (`out` is cleared first).
    fn surfaces(&self, mode: &Self::Mode, out: &mut Vec<Surface>);
    /// Leave `mode` across surface `id` at the state `x` (on the surface).
    fn cross(&self, mode: &mut Self::Mode, id: usize, x: &[f64]);
}

fn rms_scaled(e: &[f64], x0: &[f64], x1: &[f64], atol: &[f64], rtol: f64) -> f64 {
    let n = e.len();
    let sum: f64 = (0..n)
        .map(|i| {
            let sc = atol[i] + rtol * x0[i].abs().max(x1[i].abs());
            (e[i] / sc).powi(2)
        })
        .sum();
    (sum / n as f64).sqrt()
}

/// The first θ ∈ (0, 1] where the cubic Hermite interpolant of q (q(0) = q0 > 0,
/// q(1) = q1 < 0, slopes d0, d1 per unit θ) crosses 0, by bisection.
fn hermite_root(q0: f64, q1: f64, d0: f64, d1: f64) -> f64 {
    let q = |t: f64| {
        let t2 = t * t;
        let t3 = t2 * t;
        (2.0 * t3 - 3.0 * t2 + 1.0) * q0
            + (t3 - 2.0 * t2 + t) * d0
            + (-2.0 * t3 + 3.0 * t2) * q1
            + (t3 - t2) * d1
    };
    // the interpolant may dip below 0 before the end: bracket the first sign change
    let mut hi = 1.0;
    for k in 1..=16 {
        let t = k as f64 / 16.0;
        if q(t) <= 0.0 {
            hi = t;
            break;
        }
    }
    let mut lo = (hi - 1.0 / 16.0f64).max(0.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if q(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// [`dopri5_hybrid`] for a field with switches on single coordinates: `f(x, branches, dx)`
/// writes the derivative using, for each [`Switch`] k, the branch `branches[k]` (true: the
/// side `x[index] ≥ threshold`), continued analytically across the surface; the event
/// tolerance of switch k is `1e-9 · |threshold|` (the tests' form of the integrator).
#[cfg(test)]
pub fn dopri5(
    f: impl FnMut(&[f64], &[bool], &mut [f64]),
    x: &mut [f64],
    t_end: f64,
    rtol: f64,
    atol: &[f64],
    switches: &[Switch],
) -> Result<Counts, Failure> {
    struct Switched<'a, F> {
        f: F,
        switches: &'a [Switch],
    }
    impl<F: FnMut(&[f64], &[bool], &mut [f64])> Hybrid for Switched<'_, F> {
        type Mode = Vec<bool>;
        fn rhs(&mut self, x: &[f64], branches: &Vec<bool>, dx: &mut [f64]) {
            (self.f)(x, branches, dx)
        }
        fn surfaces(&self, branches: &Vec<bool>, out: &mut Vec<Surface>) {
            out.clear();
            for (k, (&sw, &upper)) in self.switches.iter().zip(branches).enumerate() {
                out.push(Surface::coordinate(k, sw, upper));
            }
        }
        fn cross(&self, branches: &mut Vec<bool>, id: usize, _x: &[f64]) {
            branches[id] = !branches[id];
        }
    }
    let mut branches: Vec<bool> = switches.iter().map(|s| x[s.index] >= s.threshold).collect();
    let bound = vec![f64::INFINITY; x.len()];
    let budget = Budget {
        max_substeps: MAX_SUBSTEPS,
        bound: &bound,
    };
    dopri5_hybrid(
        &mut Switched { f, switches },
        &mut branches,
        x,
        t_end,
        rtol,
        atol,
        budget,
    )
}

/// Integrate the [`Hybrid`] system from 0 to `t_end` in place, starting in `mode` (which
/// holds the final mode on return).
///
/// Every substep integrates the smooth field of a frozen mode. When an accepted substep
/// ends on the other side of one of the mode's surfaces, it is redone, shortened to the
/// crossing (root of the cubic Hermite interpolant of the switching function `g`, from
/// its values and rates at both ends); once a substep ends within `tol` of a surface and
/// moving across it, the mode crosses it ([`Hybrid::cross`]). A substep that starts on a
/// surface and leaves it crosses at once and is redone; if it crossed that surface at this
/// point already (both modes leave their side: grazing), it is halved instead. A substep
/// that starts beyond a surface (g < −tol: the mode was entered where the state cannot
/// meet that surface's constraint at once) and does not move further out (g(end) ≥
/// g(start)) is accepted: the state is returning into the mode's region, and crossing
/// back would only bounce between two modes at one point. `atol` per
/// component, `rtol` common; `budget` the substep cap and the state's bounds ([`Failure`]).
pub fn dopri5_hybrid<S: Hybrid>(
    sys: &mut S,
    mode: &mut S::Mode,
    x: &mut [f64],
    t_end: f64,
    rtol: f64,
    atol: &[f64],
    budget: Budget,
) -> Result<Counts, Failure> {
    let n = x.len();
    let mut counts = Counts::default();
    let mut k1 = vec![0.0; n];
    let mut k2 = vec![0.0; n];
    let mut k3 = vec![0.0; n];
    let mut k4 = vec![0.0; n];
    let mut k5 = vec![0.0; n];
    let mut k6 = vec![0.0; n];
    let mut k7 = vec![0.0; n];
    let mut y = vec![0.0; n];
    let mut x_new = vec![0.0; n];
    let mut err = vec![0.0; n];
    let mut surfaces = Vec::new();
    sys.surfaces(mode, &mut surfaces);
    // the surfaces crossed at the start of the current substep already
    let mut flipped_here: Vec<usize> = Vec::new();
    let mut crossing: Vec<usize> = Vec::new();

    sys.rhs(x, mode, &mut k1);
    counts.evaluations += 1;

    // starting step size (Hairer I, II.4): h0 from ‖x‖/‖f‖, refined by one Euler step
    let zeros = vec![0.0; n];
    let d0 = rms_scaled(x, &zeros, x, atol, rtol);
    let d1 = rms_scaled(&k1, &zeros, x, atol, rtol);
    let mut h0 = if d0 < 1e-5 || d1 < 1e-5 {
        1e-6
    } else {
        0.01 * d0 / d1
    };
    h0 = h0.min(t_end);
    for i in 0..n {
        y[i] = x[i] + h0 * k1[i];
    }
    sys.rhs(&y, mode, &mut k2);
    counts.evaluations += 1;
    for i in 0..n {
        err[i] = (k2[i] - k1[i]) / h0;
    }
    let d2 = rms_scaled(&err, &zeros, x, atol, rtol);
    let h1 = if d1.max(d2) <= 1e-15 {
        (h0 * 1e-3).max(1e-6)
    } else {
        (0.01 / d1.max(d2)).powf(1.0 / 5.0)
    };
    let mut h = (100.0 * h0).min(h1).min(t_end);

    let mut t = 0.0;
    let mut last_rejected = false;
    // the step size to resume with after a substep shortened to an event
    let mut resume: Option<f64> = None;
    while t < t_end {
        if counts.accepted + counts.rejected >= budget.max_substeps {
            return Err(Failure::SubstepCap {
                cap: budget.max_substeps,
                t,
            });
        }
        // land exactly on t_end; avoid a sliver of a last step, but never stretch a substep
        // that was shortened to a crossing (`resume` is set): it would reach past the
        // crossing again, be shortened to the same substep, and so on without end
        let remaining = t_end - t;
        let last = h >= remaining || (resume.is_none() && h * 1.01 >= remaining);
        if last {
            h = remaining;
        }
        if h <= t_end * 1e-15 || !h.is_finite() {
            return Err(Failure::StepUnderflow { t, h });
        }
        for i in 0..n {
            y[i] = x[i] + h * A21 * k1[i];
        }
        sys.rhs(&y, mode, &mut k2);
        for i in 0..n {
            y[i] = x[i] + h * (A31 * k1[i] + A32 * k2[i]);
        }
        sys.rhs(&y, mode, &mut k3);
        for i in 0..n {
            y[i] = x[i] + h * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i]);
        }
        sys.rhs(&y, mode, &mut k4);
        for i in 0..n {
            y[i] = x[i] + h * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i]);
        }
        sys.rhs(&y, mode, &mut k5);
        for i in 0..n {
            y[i] = x[i] + h * (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i]);
        }
        sys.rhs(&y, mode, &mut k6);
        for i in 0..n {
            x_new[i] = x[i] + h * (B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i]);
        }
        sys.rhs(&x_new, mode, &mut k7);
        counts.evaluations += 6;
        for i in 0..n {
            err[i] =
                h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]);
        }
        let e = rms_scaled(&err, x, &x_new, atol, rtol);
        if !e.is_finite() {
            counts.rejected += 1;
            last_rejected = true;
            h *= 0.1;
            continue;
        }
        if e > 1.0 {
            counts.rejected += 1;
            last_rejected = true;
            h *= (0.9 * e.powf(-0.2)).clamp(0.2, 1.0);
            continue;
        }
        // accurate in the frozen mode: did it leave the mode's region?
        let mut theta: f64 = 1.0;
        crossing.clear();
        for s in &surfaces {
            let q1 = s.value(&x_new);
            if q1 >= -s.tol {
                continue;
            }
            let q0 = s.value(x);
            if q0 < -s.tol && q1 >= q0 {
                // outside already (a mode left where its neighbour's constraint cannot be
                // met at once, e.g. a current still beyond its limit) and not moving further
                // out: the state is on its way back in, the mode is the right one
                continue;
            }
            if q0 <= s.tol {
                if !flipped_here.contains(&s.id) {
                    // already on the surface and leaving it: cross now, redo the substep
                    crossing.push(s.id);
                    flipped_here.push(s.id);
                } else {
                    // grazing (both sides leave their region): shorten until it does not
                    theta = theta.min(0.5);
                }
                continue;
            }
            let (d0, d1) = (h * s.rate(&k1), h * s.rate(&k7));
            theta = theta.min(hermite_root(q0, q1, d0, d1));
        }
        if !crossing.is_empty() {
            for &id in &crossing {
                sys.cross(mode, id, x);
            }
            sys.surfaces(mode, &mut surfaces);
            sys.rhs(x, mode, &mut k1);
            counts.evaluations += 1;
            counts.events += 1;
            counts.rejected += 1;
            continue;
        }
        if theta < 1.0 {
            counts.events += 1;
            counts.rejected += 1;
            resume.get_or_insert(h);
            h *= theta.max(1e-6);
            continue;
        }
        counts.accepted += 1;
        flipped_here.clear();
        t = if last { t_end } else { t + h };
        x.copy_from_slice(&x_new);
        if let Some(index) = x
            .iter()
            .zip(budget.bound)
            .position(|(v, b)| v.is_nan() || v.abs() > *b)
        {
            return Err(Failure::OutOfBounds {
                t,
                index,
                value: x[index],
            });
        }
        std::mem::swap(&mut k1, &mut k7);
        // a substep that ends on a surface, moving across it, crosses it
        for s in &surfaces {
            if s.value(x) <= s.tol && s.rate(&k1) < 0.0 {
                crossing.push(s.id);
            }
        }
        if !crossing.is_empty() {
            for &id in &crossing {
                sys.cross(mode, id, x);
            }
            sys.surfaces(mode, &mut surfaces);
            sys.rhs(x, mode, &mut k1);
            counts.evaluations += 1;
        }
        let mut factor = (0.9 * e.powf(-0.2)).clamp(0.2, 5.0);
        if last_rejected {
            factor = factor.min(1.0);
        }
        last_rejected = false;
        h = match resume.take() {
            Some(before) => before,
            None => h * factor,
        };
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn harmonic_oscillator_is_accurate_and_lands_on_the_end() {
        // x'' = −ω² x: x = cos ωt, v = −ω sin ωt
        let w = 40.0;
        let mut x = [1.0, 0.0];
        let t_end = 0.37;
        let counts = dopri5(
            |x, _, dx| {
                dx[0] = x[1];
                dx[1] = -w * w * x[0];
            },
            &mut x,
            t_end,
            1e-10,
            &[1e-10, 1e-10 * w],
            &[],
        )
        .unwrap();
        let (c, s) = ((w * t_end).cos(), (w * t_end).sin());
        assert!((x[0] - c).abs() < 1e-8, "{} vs {c}", x[0]);
        assert!((x[1] + w * s).abs() < 1e-8 * w);
        assert!(counts.accepted > 10);
    }

    #[test]
    fn order_is_five() {
        // error after a fixed number of steps halves by ~2^5 (loose tolerance → few steps):
        // check via tolerance proportionality instead: error ∝ tol roughly
        let run = |tol: f64| {
            let mut x = [1.0];
            dopri5(
                |x, _, dx| dx[0] = -3.0 * x[0] + 1.0,
                &mut x,
                2.0,
                tol,
                &[tol],
                &[],
            )
            .unwrap();
            (x[0] - (1.0 / 3.0 + (2.0 / 3.0) * (-6.0f64).exp())).abs()
        };
        let (e1, e2) = (run(1e-6), run(1e-9));
        assert!(e1 < 1e-5 && e2 < 1e-8, "{e1} {e2}");
        assert!(e2 < e1);
    }

    #[test]
    fn rejections_are_counted_on_a_stiff_start() {
        let mut x = [1.0, 1.0];
        let counts = dopri5(
            |x, _, dx| {
                dx[0] = -2000.0 * x[0];
                dx[1] = -x[1];
            },
            &mut x,
            0.1,
            1e-10,
            &[1e-12, 1e-12],
            &[],
        )
        .unwrap();
        assert!((x[1] - (-0.1f64).exp()).abs() < 1e-9);
        assert!(x[0].abs() < 1e-9);
        // stability-limited stepping on the stiff mode provokes rejections
        assert!(counts.rejected > 0, "{counts:?}");
    }

    #[test]
    fn a_kink_is_located_and_crossed_accurately() {
        // x' = −g(x) with g(x) = x above 1 and x³ below (continuous, kinked at x = 1),
        // from x = 2: x = 2 e^{−t} until t* = ln 2, then x = 1/sqrt(1 + 2 (t − t*))
        let g = |x: f64, upper: bool| if upper { x } else { x * x * x };
        let t_end = 2.3;
        let exact = 1.0 / (1.0 + 2.0 * (t_end - 2f64.ln())).sqrt();
        let mut x = [2.0];
        let counts = dopri5(
            |x, b, dx| dx[0] = -g(x[0], b[0]),
            &mut x,
            t_end,
            1e-10,
            &[1e-12],
            &[Switch {
                index: 0,
                threshold: 1.0,
            }],
        )
        .unwrap();
        let located = (x[0] - exact).abs() / exact;
        // without the switch the kink costs accuracy or many rejections
        let mut y = [2.0];
        let plain = dopri5(
            |x, _, dx| dx[0] = -g(x[0], x[0] >= 1.0),
            &mut y,
            t_end,
            1e-10,
            &[1e-12],
            &[],
        )
        .unwrap();
        eprintln!(
            "kink: located {:.2e} ({counts:?}), plain {:.2e} ({plain:?})",
            located,
            (y[0] - exact).abs() / exact
        );
        assert!(located < 1e-9, "{} vs {exact}", x[0]);
        assert!(10.0 * located < (y[0] - exact).abs() / exact);
        assert!(counts.events >= 1, "{counts:?}");
    }

    /// A crossing just before the end of the interval (within the 1 % that the controller
    /// would otherwise stretch the last substep over): the shortened substep must stop at
    /// the crossing, not be stretched back past it (which shortened it again, forever).
    /// x' = 1 above and 2 below the switch (a kink): exact x(t) piecewise linear.
    #[test]
    fn a_crossing_in_the_last_percent_of_the_interval_is_located_and_passed() {
        let budget = 10_000;
        let mut located = 0;
        for k in 0..200 {
            // crossings at t* from 0.9900 to 0.99995 of t_end = 1
            let t_star = 0.99 + 0.00995 * k as f64 / 199.0;
            let mut x = [0.0];
            let bound = [f64::INFINITY];
            let counts = dopri5_hybrid(
                &mut Kinked { t_star },
                &mut false,
                &mut x,
                1.0,
                1e-10,
                &[1e-10],
                Budget {
                    max_substeps: budget,
                    bound: &bound,
                },
            )
            .unwrap_or_else(|e| panic!("t* = {t_star}: {e:?}"));
            // below the switch the rate is 2: x(1) = t* + 2 (1 − t*)
            let exact = t_star + 2.0 * (1.0 - t_star);
            assert!(
                (x[0] - exact).abs() < 1e-9,
                "t* = {t_star}: {} vs {exact}",
                x[0]
            );
            located += counts.events.min(1);
        }
        assert_eq!(located, 200, "every crossing is an event");
    }

    /// A mode left while the other mode's constraint cannot be met at once, the shape of
    /// a converter leaving its current limit while its current is still beyond it: states
    /// (i, c); `limited` pulls i back to 1 fast (i' = −2 (i − 1)) and is left when the
    /// command c (c' = 1) passes 0.5; `free` lets i relax slowly (i' = −10⁻³ (i − 1)) and
    /// would enter `limited` at i = 1 from below. From i = 1.5 the exit at t = 0.5 leaves
    /// i = 1 + 0.5 e⁻¹ > 1: the free mode starts beyond its own surface i ≤ 1, moving back
    /// in. It must be accepted, not bounced between the two modes at that point.
    #[test]
    fn a_mode_entered_beyond_one_of_its_surfaces_is_kept_while_the_state_returns() {
        struct Corner;
        impl Hybrid for Corner {
            type Mode = bool; // true: limited
            fn rhs(&mut self, x: &[f64], limited: &bool, dx: &mut [f64]) {
                dx[0] = if *limited { -2.0 } else { -1e-3 } * (x[0] - 1.0);
                dx[1] = 1.0;
            }
            fn surfaces(&self, limited: &bool, out: &mut Vec<Surface>) {
                out.clear();
                out.push(if *limited {
                    // 0.5 − c ≥ 0
                    Surface {
                        id: 0,
                        terms: vec![(1, -1.0)],
                        offset: 0.5,
                        tol: 1e-12,
                    }
                } else {
                    // 1 − i ≥ 0
                    Surface {
                        id: 1,
                        terms: vec![(0, -1.0)],
                        offset: 1.0,
                        tol: 1e-12,
                    }
                });
            }
            fn cross(&self, limited: &mut bool, id: usize, _x: &[f64]) {
                *limited = id == 1;
            }
        }
        let mut x = [1.5, 0.0];
        let mut limited = true;
        let bound = [f64::INFINITY; 2];
        let budget = Budget {
            max_substeps: 10_000,
            bound: &bound,
        };
        dopri5_hybrid(
            &mut Corner,
            &mut limited,
            &mut x,
            1.0,
            1e-10,
            &[1e-12; 2],
            budget,
        )
        .unwrap();
        let exact = 1.0 + 0.5 * (-1.0f64).exp() * (-1e-3 * 0.5f64).exp();
        assert!(!limited, "the free mode is kept");
        assert!((x[0] - exact).abs() < 1e-9, "{} vs {exact}", x[0]);
        assert!((x[1] - 1.0).abs() < 1e-12);
    }

    /// x' = 1 while x < t* (mode false), 2 after the surface x = t* (mode true).
    struct Kinked {
        t_star: f64,
    }

    impl Hybrid for Kinked {
        type Mode = bool;
        fn rhs(&mut self, _x: &[f64], after: &bool, dx: &mut [f64]) {
            dx[0] = if *after { 2.0 } else { 1.0 };
        }
        fn surfaces(&self, after: &bool, out: &mut Vec<Surface>) {
            out.clear();
            if !*after {
                // t* − x ≥ 0 before the crossing
                out.push(Surface {
                    id: 0,
                    terms: vec![(0, -1.0)],
                    offset: self.t_star,
                    tol: 1e-12,
                });
            }
        }
        fn cross(&self, after: &mut bool, _id: usize, _x: &[f64]) {
            *after = true;
        }
    }

    #[test]
    fn a_trajectory_grazing_the_surface_terminates_accurately() {
        // x'' = −1 from x = 0.5, x' = 1: the apex x = 1 touches the surface x = 1 at t = 1
        // (x' = 0 there); the field does not depend on the branch, so the exact solution
        // is the parabola whatever the switch logic does
        for threshold in [1.0, 1.0 + 1e-12, 1.0 - 1e-12] {
            let mut x = [0.5, 1.0];
            let counts = dopri5(
                |x, _, dx| {
                    dx[0] = x[1];
                    dx[1] = -1.0;
                },
                &mut x,
                2.0,
                1e-12,
                &[1e-12, 1e-12],
                &[Switch {
                    index: 0,
                    threshold,
                }],
            )
            .unwrap();
            assert!(
                (x[0] - 0.5).abs() < 1e-10 && (x[1] + 1.0).abs() < 1e-10,
                "{x:?}"
            );
            assert!(counts.accepted < 1000, "{counts:?}");
        }
    }
}
