//! Common local PI gains that make the *networked* loop decay fast and robustly.
//!
//! Tuning each DG in isolation ignores what dominates the closed loop here: the stiff line
//! network. With K = 0 the error system (`dcmg_fmu::model::equations`) has, besides the
//! fast converter modes, "differential" integrator modes whose rate is roughly
//! `kI / (1 − kP + R_t λ(B R⁻¹ Bᵀ))`: with the line Laplacian's eigenvalues in the hundreds
//! of siemens, an isolated-DG design (such as [`triple_pole_pi`] below) leaves modes at
//! a few hundredths of 1/s — a loop that takes a minute to settle. No PI gain can beat the
//! line-loop modes `−R_l/L_l` (circulating currents), so the reachable decay rate saturates
//! near `min_l R_l/L_l`.
//!
//! Rule. Let `α(kP, kI) = −max Re λ(A(kP, kI, K = 0))` with the same gains at every DG, on
//! the grid `kP ∈ {0.5, 0, −0.25·2^m}`, `kI ∈ {−0.5·2^m}` (factor-2 steps). The *robust* rate
//! `α_r` of a grid point is the smallest α over the point and its eight grid neighbours, so a
//! choice keeps its rate under a factor-2 error in either gain. Among the points with
//! `α_r ≥ (1 − slack) · max α_r` the one with the least effort `|kP| + |kI| / max α_r` (both
//! in V/V) is chosen.
//!
//! For comparison, [`triple_pole_pi`] is the classic isolated-DG tuning. Each DG with its
//! own load and no lines is the third-order loop (paper Eq. (27) with K = 0, lines removed)
//!
//! ```text
//!   C Ṽ' = −Y Ṽ + Ĩ,   L Ĩ' = (kP − 1) Ṽ − R Ĩ + kI ṽ,   ṽ' = Ṽ
//!   ⇒  L C s³ + (L Y + R C) s² + (1 + R Y − kP) s − kI = 0.
//! ```
//!
//! The s² coefficient does not depend on the gains, so the pole sum is fixed at
//! −(L Y + R C)/(L C); the two gains place a triple real pole at p = −(L Y + R C)/(3 L C):
//! `kP = 1 + R Y − 3 p² L C`, `kI = p³ L C` (p < 0, so kI < 0). On the line network these
//! gains leave integrator modes near −0.06 1/s, which is why they are not used.
//!
//! # With a load envelope: current feedback, and a start that holds over the box
//!
//! At light load or with constant-power loads the resistive damping that the PI loop relies
//! on is gone: for one DG at incremental conductance g the loop's characteristic polynomial
//! with current feedback kC (u_iL gains kC Ĩ_t) is
//!
//! ```text
//!   L C s³ + (C (R − kC) + L g) s² + (1 + (R − kC) g − kP) s − kI = 0,
//! ```
//!
//! whose s² coefficient contains no voltage gain: with kC = 0 any g < −R C/L (a
//! constant-power load above R C V²/L, ≈ 25 W for Table I's values) makes it negative, and
//! the loop is unstable for every (kP, kI). A virtual resistance −kC restores it. The start
//! of the envelope search ([`envelope_start`]) is the common triple on the grid
//! `kC ∈ {−1, −2, −4, −8}·Z₀` (Z₀ = mean √(L_t/C_t), the filters' characteristic
//! impedance), `kP ∈ {−2, −8, −32, −128}`, `kI ∈ {−32, −128, −512, −2048, −8192}` that
//! minimises the sampled robust bound γ_env (D = I, [`crate::robust`]) among the points whose
//! nominal loop has a spectral radius within the bandwidth cap and a decay rate of at least
//! half the best one among those (the voltage norm keeps falling as the gains grow, so the
//! cap and the decay rate, not γ, bound the choice).
//!
//! Uses: `linalg`, `par`, `freq`, `robust`. Used by: `synthesis::local`,
//! `synthesis::certified` (and `freq`'s tests, for a stable closed loop).

use crate::freq::Response;
use crate::linalg::{eigenvalues, is_hurwitz, max_real_eig, spectral_abscissa};
use crate::robust::{frequencies_of, sampled_level, LoadBox};
use dcmg_fmu::model::equations::{error_system, error_system_with_loads, voltage_output, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;

/// The chosen common gains and the figures behind the choice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PiChoice {
    /// Proportional gain kP (V/V).
    pub kp: f64,
    /// Integral gain kI (V/(V·s)).
    pub ki: f64,
    /// Decay rate α at the chosen gains (1/s).
    pub decay: f64,
    /// Robust decay rate (worst over the factor-2 neighbourhood, 1/s).
    pub robust_decay: f64,
    /// The best robust decay rate on the grid (1/s).
    pub best_robust_decay: f64,
}

const KP_STEPS: usize = 10;
const KI_STEPS: usize = 15;

fn kp_grid() -> Vec<f64> {
    let mut g = vec![0.5, 0.0];
    g.extend((0..KP_STEPS).map(|m| -0.25 * 2f64.powi(m as i32)));
    g
}

fn ki_grid() -> Vec<f64> {
    (0..KI_STEPS).map(|m| -0.5 * 2f64.powi(m as i32)).collect()
}

/// Decay rate of the networked loop with common gains and no consensus (1/s; −∞ if unstable
/// or not finite).
pub fn decay_rate(microgrid: &Microgrid, kp: f64, ki: f64) -> f64 {
    let n = microgrid.n_dgs();
    let sys = error_system(
        microgrid,
        &Gains {
            kp: vec![kp; n],
            ki: vec![ki; n],
            kc: vec![0.0; n],
            k: DMatrix::zeros(n, n),
        },
    );
    let a = -max_real_eig(&sys.A);
    if a.is_finite() {
        a
    } else {
        f64::NEG_INFINITY
    }
}

/// The triple-pole PI gains `(kP, kI)` of one DG.
pub fn triple_pole_pi(r: f64, l: f64, c: f64, y: f64) -> (f64, f64) {
    let p = -(l * y + r * c) / (3.0 * l * c);
    let kp = 1.0 + r * y - 3.0 * p * p * l * c;
    let ki = p * p * p * l * c;
    (kp, ki)
}

/// Choose common PI gains by the rule of the module documentation.
pub fn robust_common_pi(microgrid: &Microgrid, slack: f64) -> PiChoice {
    let kps = kp_grid();
    let kis = ki_grid();
    let pairs: Vec<(f64, f64)> = kps
        .iter()
        .flat_map(|&kp| kis.iter().map(move |&ki| (kp, ki)))
        .collect();
    let rates = crate::par::map(&pairs, |&(kp, ki)| decay_rate(microgrid, kp, ki));
    let alpha: Vec<Vec<f64>> = rates.chunks(kis.len()).map(|r| r.to_vec()).collect();
    let robust = |a: usize, b: usize| -> f64 {
        let rows = a.saturating_sub(1)..=(a + 1).min(kps.len() - 1);
        let cols = b.saturating_sub(1)..=(b + 1).min(kis.len() - 1);
        alpha[rows]
            .iter()
            .flat_map(|row| row[cols.clone()].iter().copied())
            .fold(f64::INFINITY, f64::min)
    };
    let mut best = f64::NEG_INFINITY;
    for a in 0..kps.len() {
        for b in 0..kis.len() {
            best = best.max(robust(a, b));
        }
    }
    let mut choice: Option<(f64, PiChoice)> = None;
    for a in 0..kps.len() {
        for b in 0..kis.len() {
            let r = robust(a, b);
            if r >= (1.0 - slack) * best {
                let effort = kps[a].abs() + kis[b].abs() / best;
                if choice.is_none_or(|(e, _)| effort < e) {
                    choice = Some((
                        effort,
                        PiChoice {
                            kp: kps[a],
                            ki: kis[b],
                            decay: alpha[a][b],
                            robust_decay: r,
                            best_robust_decay: best,
                        },
                    ));
                }
            }
        }
    }
    choice.expect("the grid's best point always qualifies").1
}

/// The common gains [`envelope_start`] chose and the figures behind the choice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeStart {
    /// Proportional gain kP (V/V).
    pub kp: f64,
    /// Integral gain kI (V/(V·s)).
    pub ki: f64,
    /// Current-feedback gain kC (Ω).
    pub kc: f64,
    /// Decay rate of the nominal loop (1/s).
    pub decay: f64,
    /// Spectral radius of the nominal loop (rad/s).
    pub radius: f64,
    /// Sampled robust bound over the box with D = I.
    pub gamma_env: f64,
}

/// The grid of [`envelope_start`] in units of Z₀ (kC), V/V (kP) and 1/s (kI).
const KC_PER_Z0: [f64; 4] = [-1.0, -2.0, -4.0, -8.0];
const KP_START: [f64; 4] = [-2.0, -8.0, -32.0, -128.0];
const KI_START: [f64; 5] = [-32.0, -128.0, -512.0, -2048.0, -8192.0];

/// Common gains with the same value at every DG and no consensus.
fn common(n: usize, kp: f64, ki: f64, kc: f64) -> Gains {
    Gains {
        kp: vec![kp; n],
        ki: vec![ki; n],
        kc: vec![kc; n],
        k: DMatrix::zeros(n, n),
    }
}

/// Choose the start of the envelope search by the rule of the module documentation;
/// `max_radius` (rad/s) is the bandwidth cap. `None` if no grid point has a finite robust
/// bound over `lbox` (the caller then shrinks the box).
pub fn envelope_start(
    microgrid: &Microgrid,
    lbox: &LoadBox,
    max_radius: f64,
) -> Option<EnvelopeStart> {
    let n = microgrid.n_dgs();
    let z0 = microgrid
        .dgs
        .iter()
        .map(|d| (d.l_t / d.c_t).sqrt())
        .sum::<f64>()
        / n as f64;
    let points: Vec<(f64, f64, f64)> = KC_PER_Z0
        .iter()
        .flat_map(|&c| {
            KP_START
                .iter()
                .flat_map(move |&kp| KI_START.iter().map(move |&ki| (kp, ki, c * z0)))
        })
        .collect();
    // nominal decay rate and spectral radius of every point
    let nominal = crate::par::map(&points, |&(kp, ki, kc)| {
        let eig = eigenvalues(&error_system(microgrid, &common(n, kp, ki, kc)).A);
        let decay = -spectral_abscissa(eig.as_slice());
        let radius = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
        (decay, radius)
    });
    let within: Vec<usize> = (0..points.len())
        .filter(|&k| nominal[k].1 <= max_radius && nominal[k].0 > 0.0)
        .collect();
    let best_decay = within.iter().map(|&k| nominal[k].0).fold(0.0, f64::max);
    let (centre, radius) = (lbox.centre(), lbox.radius());
    let c = voltage_output(microgrid);
    let mut choice: Option<(f64, f64, EnvelopeStart)> = None;
    for k in within {
        let (decay, spectral_radius) = nominal[k];
        if decay < 0.5 * best_decay {
            continue;
        }
        let (kp, ki, kc) = points[k];
        let sys = error_system_with_loads(microgrid, &centre, &common(n, kp, ki, kc));
        let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
        if !is_hurwitz(spectral_abscissa(&eig)) {
            continue;
        }
        let response = Response::new(&sys.A, &sys.E, &c);
        let (gamma_env, _) =
            sampled_level(&response, &radius, &vec![1.0; n], &frequencies_of(&eig));
        if !gamma_env.is_finite() {
            continue;
        }
        let effort = kp.abs() + ki.abs() / best_decay + kc.abs() / z0;
        let better = choice.as_ref().is_none_or(|(g, e, _)| {
            gamma_env < *g * (1.0 - 1e-9) || (gamma_env <= *g * (1.0 + 1e-9) && effort < *e)
        });
        if better {
            choice = Some((
                gamma_env,
                effort,
                EnvelopeStart {
                    kp,
                    ki,
                    kc,
                    decay,
                    radius: spectral_radius,
                    gamma_env,
                },
            ));
        }
    }
    choice.map(|c| c.2)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_example as example;

    #[test]
    fn choice_is_robustly_stable_and_near_the_best() {
        for name in ["paper-4dg", "paper-10dg"] {
            let m = example(name);
            let c = robust_common_pi(&m, 0.1);
            assert!(c.robust_decay >= 0.9 * c.best_robust_decay);
            // factor-2 errors in either gain keep the loop stable with at least the robust rate
            for (fp, fi) in [
                (2.0, 1.0),
                (0.5, 1.0),
                (1.0, 2.0),
                (1.0, 0.5),
                (2.0, 2.0),
                (0.5, 0.5),
            ] {
                let a = decay_rate(&m, c.kp * fp, c.ki * fi);
                assert!(
                    a >= c.robust_decay * (1.0 - 1e-9),
                    "{name}: {a} at ({fp}, {fi})"
                );
            }
        }
    }

    /// The decay rate cannot beat the slowest line-loop mode −R_l/L_l when the grid has a loop
    /// (paper-4dg: DG2–DG3–DG4), and the choice gets within 10 % of that bound.
    #[test]
    fn decay_saturates_at_the_line_loop_mode() {
        let m = example("paper-4dg");
        let bound = m
            .lines
            .iter()
            .map(|l| l.r / l.l)
            .fold(f64::INFINITY, f64::min);
        let c = robust_common_pi(&m, 0.1);
        assert!(c.decay <= bound * (1.0 + 1e-9));
        assert!(c.decay >= 0.9 * bound, "{} vs {bound}", c.decay);
    }

    #[test]
    fn triple_pole_places_the_isolated_poles() {
        let (r, l, c, y) = (0.05, 0.01, 0.0022, 0.2);
        let (kp, ki) = triple_pole_pi(r, l, c, y);
        let p = -(l * y + r * c) / (3.0 * l * c);
        // the characteristic polynomial vanishes at p with multiplicity 3
        let poly =
            |s: f64| l * c * s.powi(3) + (l * y + r * c) * s * s + (1.0 + r * y - kp) * s - ki;
        let d1 = |s: f64| 3.0 * l * c * s * s + 2.0 * (l * y + r * c) * s + (1.0 + r * y - kp);
        assert!(poly(p).abs() < 1e-12 && d1(p).abs() < 1e-12);
    }

    #[test]
    fn isolated_tuning_is_much_slower_on_the_network() {
        let m = example("paper-4dg");
        let d = &m.dgs[0];
        let (kp, ki) = triple_pole_pi(d.r_t, d.l_t, d.c_t, d.load.conductance());
        let c = robust_common_pi(&m, 0.1);
        assert!(decay_rate(&m, kp, ki) < 0.1 * c.decay);
    }

    /// The envelope start is stable over the whole default envelope of the shipped grids
    /// (every corner of the 4-DG box, an independent eigenvalue check), within the cap, and
    /// its current feedback is a virtual resistance.
    #[test]
    fn the_envelope_start_holds_over_the_box() {
        for name in ["paper-4dg", "paper-10dg"] {
            let m = example(name);
            let b = LoadBox::of(&m);
            let cap = 2.0 * std::f64::consts::PI * 500.0;
            let s = envelope_start(&m, &b, cap).expect("a start");
            assert!(
                s.kc < 0.0 && s.radius <= cap && s.decay > 0.0,
                "{name}: {s:?}"
            );
            assert!(s.gamma_env.is_finite());
            let n = m.n_dgs();
            let corners = if n <= 6 { 1u64 << n } else { 16 };
            for k in 0..corners {
                let a = error_system_with_loads(&m, &b.corner(k), &common(n, s.kp, s.ki, s.kc)).A;
                assert!(max_real_eig(&a) < 0.0, "{name}: corner {k}");
            }
        }
    }
}
