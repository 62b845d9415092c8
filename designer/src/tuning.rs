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
//! of the envelope search ([`envelope_start`]) is the common triple on a grid of factor-2
//! (kC) and factor-4 (kP, kI) steps that minimises the sampled robust bound γ_env (D = I,
//! [`crate::robust`]) among the points whose nominal loop has a spectral radius within the
//! bandwidth cap and a decay rate of at least half the best one among those (the voltage
//! norm keeps falling as the gains grow, so the cap and the decay rate, not γ, bound the
//! choice).
//!
//! The grid *grows* while the best point sits on its edge: it starts at
//! `kC ∈ −{1, 2, 4, 8}·Z₀` (Z₀ = mean √(L_t/C_t), the filters' characteristic impedance),
//! `kP ∈ −{2, 8, 32, 128}`, `kI ∈ −{32, 128, 512, 2048, 8192}`; whenever the chosen point
//! has an extreme value of an axis, that axis gets one more value past it (and the new
//! points are evaluated: their nominal loops, and the robust bound of those that pass the
//! filters), until the choice is inside the grid on every axis. Points past the cap never
//! win, so the cap stops the growth towards large gains; the axes are limited to
//! `kC ∈ −Z₀·[2⁻⁴, 2³]` (the virtual resistance stays within 8 Z₀, [`KC_LIMIT_PER_Z0`]),
//! `kP ∈ −[2⁻⁵, 2¹³]`, `kI ∈ −[2⁻¹, 2²¹]` 1/s. A fixed grid left the
//! start on its edge (kI = −8192 1/s on paper-4dg, paper-10dg and every generated grid
//! tried; on a 30-DG, 260-line grid it then held over 63 % of the envelope only, and the
//! search never recovered).
//!
//! The kC limit is an argument: `synthesis::certified` asks for 8 Z₀ first and, only when
//! the search from that start cannot reach gains that hold over the whole envelope, for
//! [`KC_WIDE_LIMIT_PER_Z0`] = 32 Z₀. On the dense 50-DG, 833-line grid of the default
//! campaign (seed 3) the start sat at −8 Z₀ on 25 % of the box and the search reached
//! 78.9 % of it (certified 72.6 %, γ_env 7.2); allowed 32 Z₀ it starts at −16 Z₀, inside
//! the grid, and the search covers the whole envelope (γ_env 0.738).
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
    /// The best nominal decay rate among the grid points within the cap (1/s); points
    /// slower than half of it are not considered.
    pub best_decay: f64,
    /// Grid points considered (their nominal loops evaluated by this call or found in the
    /// [`StartCache`]).
    pub points: usize,
    /// The grid searched in the end: the (most negative, least negative) values of kC (Ω),
    /// kP (V/V) and kI (1/s).
    pub grid: [(f64, f64); 3],
}

/// One axis of the start grid: the values `unit · step^k` for k ∈ `lo..=hi`, which may
/// grow to `min..=max`.
#[derive(Debug, Clone, Copy)]
struct Axis {
    unit: f64,
    step: f64,
    lo: i32,
    hi: i32,
    min: i32,
    max: i32,
}

impl Axis {
    fn value(&self, k: i32) -> f64 {
        self.unit * self.step.powi(k)
    }

    /// (most negative, least negative) value.
    fn range(&self) -> (f64, f64) {
        (self.value(self.hi), self.value(self.lo))
    }
}

/// The largest virtual resistance of the start, |kC| ≤ 8 Z₀ (the filter damped with
/// ζ = |kC|/(2 Z₀) ≤ 4; the initial grid's extreme). Past it the start's γ_env still falls
/// on paper-10dg (−16 Z₀: 0.52 against 0.72), but the envelope certificate of the sharing
/// layer of the time (before `sharing`, whose gains and network are designed) then held on
/// 98.4 % of its box only. The wider [`KC_WIDE_LIMIT_PER_Z0`] is asked for only when this
/// one falls short, and the sharing design that follows certifies or refuses its result
/// like any other (N = 50 seed 3 of the default campaign starts at −16 Z₀).
pub const KC_LIMIT_PER_Z0: f64 = 8.0;

/// The wider limit of the start's virtual resistance, |kC| ≤ 32 Z₀ (ζ ≤ 16), asked for
/// when the search from a start within [`KC_LIMIT_PER_Z0`] does not reach the whole
/// envelope (`synthesis::certified`).
pub const KC_WIDE_LIMIT_PER_Z0: f64 = 32.0;

/// The start grid, kC (in units of Z₀), kP (V/V) and kI (1/s): the initial values and the
/// limits the grid may grow to (see the module documentation), |kC| ≤ `kc_limit_per_z0` Z₀
/// (a power of 2).
fn start_axes(z0: f64, kc_limit_per_z0: f64) -> [Axis; 3] {
    // the initial values k = 0..=hi, within the limit
    let axis = |unit: f64, step: f64, hi: i32, min: i32, max: i32| Axis {
        unit,
        step,
        lo: 0.min(max),
        hi: hi.min(max),
        min,
        max,
    };
    [
        axis(-z0, 2.0, 3, -4, kc_limit_per_z0.log2().floor() as i32),
        axis(-2.0, 4.0, 3, -3, 6),
        axis(-32.0, 4.0, 4, -3, 8),
    ]
}

/// Common gains with the same value at every DG and no consensus.
fn common(n: usize, kp: f64, ki: f64, kc: f64) -> Gains {
    Gains {
        kp: vec![kp; n],
        ki: vec![ki; n],
        kc: vec![kc; n],
        k: DMatrix::zeros(n, n),
    }
}

/// What [`envelope_start`] knows of one grid point: the nominal loop's decay rate and
/// spectral radius, and (once asked) the sampled robust bound (+∞ if not robustly stable).
#[derive(Debug, Clone, Copy)]
struct Point {
    decay: f64,
    radius: f64,
    gamma: Option<f64>,
}

/// The nominal loops (decay rate, spectral radius) of the start grid's points evaluated so
/// far, by grid index: they do not depend on the box, so a caller that tries
/// [`envelope_start_with`] on several shrinks of a box computes each once.
#[derive(Debug, Clone, Default)]
pub struct StartCache {
    nominal: std::collections::BTreeMap<[i32; 3], (f64, f64)>,
}

/// Choose the start of the envelope search by the rule of the module documentation;
/// `max_radius` (rad/s) is the bandwidth cap, |kC| ≤ [`KC_LIMIT_PER_Z0`] Z₀. `None` if no
/// grid point has a finite robust bound over `lbox` (the caller then shrinks the box).
pub fn envelope_start(
    microgrid: &Microgrid,
    lbox: &LoadBox,
    max_radius: f64,
) -> Option<EnvelopeStart> {
    envelope_start_with(
        microgrid,
        lbox,
        max_radius,
        KC_LIMIT_PER_Z0,
        &mut StartCache::default(),
    )
}

/// [`envelope_start`] with |kC| ≤ `kc_limit_per_z0` Z₀ (a power of 2 from 2⁻⁴),
/// reusing (and filling) the nominal loops of `cache` (a grid index means the same gains
/// under every limit).
pub fn envelope_start_with(
    microgrid: &Microgrid,
    lbox: &LoadBox,
    max_radius: f64,
    kc_limit_per_z0: f64,
    cache: &mut StartCache,
) -> Option<EnvelopeStart> {
    use std::collections::BTreeMap;
    let n = microgrid.n_dgs();
    let z0 = microgrid
        .dgs
        .iter()
        .map(|d| (d.l_t / d.c_t).sqrt())
        .sum::<f64>()
        / n as f64;
    let mut axes = start_axes(z0, kc_limit_per_z0);
    // grid index (kC, kP, kI) -> gains (kP, kI, kC)
    let gains_of = |axes: &[Axis; 3], k: [i32; 3]| {
        (
            axes[1].value(k[1]),
            axes[2].value(k[2]),
            axes[0].value(k[0]),
        )
    };
    let (centre, radius) = (lbox.centre(), lbox.radius());
    let c = voltage_output(microgrid);
    let within = |p: &Point| p.radius <= max_radius && p.decay > 0.0;
    let mut known: BTreeMap<[i32; 3], Point> = BTreeMap::new();
    loop {
        // the nominal decay rate and spectral radius of every grid point not yet known
        let new: Vec<[i32; 3]> = (axes[0].lo..=axes[0].hi)
            .flat_map(|a| {
                (axes[1].lo..=axes[1].hi)
                    .flat_map(move |b| (axes[2].lo..=axes[2].hi).map(move |c| [a, b, c]))
            })
            .filter(|k| !known.contains_key(k))
            .collect();
        let missing: Vec<[i32; 3]> = new
            .iter()
            .copied()
            .filter(|k| !cache.nominal.contains_key(k))
            .collect();
        let nominal = crate::par::map(&missing, |&k| {
            let (kp, ki, kc) = gains_of(&axes, k);
            let eig = eigenvalues(&error_system(microgrid, &common(n, kp, ki, kc)).A);
            let decay = -spectral_abscissa(eig.as_slice());
            let radius = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
            (decay, radius)
        });
        cache.nominal.extend(missing.into_iter().zip(nominal));
        known.extend(new.into_iter().map(|k| {
            let (decay, radius) = cache.nominal[&k];
            (
                k,
                Point {
                    decay,
                    radius,
                    gamma: None,
                },
            )
        }));
        let best_decay = known
            .values()
            .filter(|p| within(p))
            .map(|p| p.decay)
            .fold(0.0, f64::max);
        // the sampled robust bound of every point fast enough (computed once per point, the
        // new ones on all cores: each needs a dense eigen-decomposition of the loop)
        let fast = |p: &Point| within(p) && p.decay >= 0.5 * best_decay;
        let todo: Vec<[i32; 3]> = known
            .iter()
            .filter(|(_, p)| fast(p) && p.gamma.is_none())
            .map(|(k, _)| *k)
            .collect();
        let levels = crate::par::map(&todo, |k| {
            let (kp, ki, kc) = gains_of(&axes, *k);
            let sys = error_system_with_loads(microgrid, &centre, &common(n, kp, ki, kc));
            let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
            if !is_hurwitz(spectral_abscissa(&eig)) {
                return f64::INFINITY;
            }
            let response = Response::new(&sys.A, &sys.E, &c);
            sampled_level(&response, &radius, &vec![1.0; n], &frequencies_of(&eig)).0
        });
        for (k, g) in todo.iter().zip(levels) {
            known.get_mut(k).expect("a known point").gamma = Some(g);
        }
        let mut choice: Option<(f64, f64, [i32; 3])> = None;
        for (k, p) in known.iter() {
            if !fast(p) {
                continue;
            }
            let (kp, ki, kc) = gains_of(&axes, *k);
            let gamma_env = p.gamma.expect("computed above");
            if !gamma_env.is_finite() {
                continue;
            }
            let effort = kp.abs() + ki.abs() / best_decay + kc.abs() / z0;
            let better = choice.as_ref().is_none_or(|(g, e, _)| {
                gamma_env < *g * (1.0 - 1e-9) || (gamma_env <= *g * (1.0 + 1e-9) && effort < *e)
            });
            if better {
                choice = Some((gamma_env, effort, *k));
            }
        }
        let (gamma_env, _, k) = choice?;
        // the best point on an edge of the grid: grow the grid one step past that edge
        // (a grown layer without a better point leaves the best inside, which ends it)
        let mut grown = false;
        for (axis, &ka) in axes.iter_mut().zip(&k) {
            if ka == axis.lo && axis.lo > axis.min {
                axis.lo -= 1;
                grown = true;
            }
            if ka == axis.hi && axis.hi < axis.max {
                axis.hi += 1;
                grown = true;
            }
        }
        if !grown {
            let p = known[&k];
            let (kp, ki, kc) = gains_of(&axes, k);
            return Some(EnvelopeStart {
                kp,
                ki,
                kc,
                decay: p.decay,
                radius: p.radius,
                gamma_env,
                best_decay,
                points: known.len(),
                grid: [axes[0].range(), axes[1].range(), axes[2].range()],
            });
        }
    }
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

    /// The corners a test of the whole box checks: all of them up to 6 DGs, else the
    /// pairwise covering set (every pair of DGs at all four combinations of bounds) and 16
    /// random ones; every DG is at both of its bounds in some corner.
    fn test_corners(b: &LoadBox) -> Vec<nalgebra::DVector<f64>> {
        let n = b.len();
        let corners: Vec<_> = if n <= 6 {
            (0..1u64 << n).map(|k| b.corner(k)).collect()
        } else {
            let mut rng = crate::rng::SplitMix64::new(7);
            let mut c = b.pairwise_corners();
            c.extend(b.random_corners(16, &mut rng));
            c
        };
        for i in 0..n {
            assert!(
                corners.iter().any(|g| g[i] == b.g_lo[i]),
                "DG{} at g_lo",
                i + 1
            );
            assert!(
                corners.iter().any(|g| g[i] == b.g_hi[i]),
                "DG{} at g_hi",
                i + 1
            );
        }
        corners
    }

    /// A cache filled on one box gives the same start on another as a fresh search (the
    /// nominal loops do not depend on the box), and it is what fills it.
    #[test]
    fn the_start_cache_changes_nothing_but_the_work() {
        let m = example("paper-4dg");
        let b = LoadBox::of(&m);
        let cap = 2.0 * std::f64::consts::PI * 500.0;
        let mut cache = StartCache::default();
        let whole = envelope_start_with(&m, &b, cap, KC_LIMIT_PER_Z0, &mut cache).expect("a start");
        assert_eq!(cache.nominal.len(), whole.points);
        assert_eq!(Some(whole), envelope_start(&m, &b, cap));
        for f in [0.5, 0.25] {
            let shrunk = b.shrunk(f);
            let cached = envelope_start_with(&m, &shrunk, cap, KC_LIMIT_PER_Z0, &mut cache);
            assert_eq!(cached, envelope_start(&m, &shrunk, cap), "fraction {f}");
        }
    }

    /// The envelope start is stable over the whole default envelope of the shipped grids
    /// (at corners that vary every DG, an independent eigenvalue check), within the cap,
    /// and its current feedback is a virtual resistance.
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
            for (k, g) in test_corners(&b).iter().enumerate() {
                let a = error_system_with_loads(&m, g, &common(n, s.kp, s.ki, s.kc)).A;
                assert!(max_real_eig(&a) < 0.0, "{name}: corner {k}");
            }
        }
    }

    /// The grown grid leaves the start at a local minimum of the rule: each grid neighbour
    /// one step away along an axis (kC ×2, ×½; kP and kI ×4, ×¼; kC not past its limit),
    /// evaluated here from the error system, is outside the cap, slower than half the best
    /// decay rate, or has a sampled γ_env no lower; and the start is inside the grid it
    /// reports (or at the kC limit).
    #[test]
    fn the_envelope_start_is_not_on_an_edge() {
        for name in ["paper-4dg", "paper-10dg"] {
            let m = example(name);
            let n = m.n_dgs();
            let b = LoadBox::of(&m);
            let cap = 2.0 * std::f64::consts::PI * 500.0;
            let s = envelope_start(&m, &b, cap).expect("a start");
            let [c, p, i] = s.grid;
            let z0 = m.dgs.iter().map(|d| (d.l_t / d.c_t).sqrt()).sum::<f64>() / n as f64;
            let kc_limit = -KC_LIMIT_PER_Z0 * z0;
            let at_limit = |v: f64| (v - kc_limit).abs() <= 1e-9 * kc_limit.abs();
            for (v, (most, least)) in [(s.kc, c), (s.kp, p), (s.ki, i)] {
                assert!(
                    (most < v || at_limit(v)) && v < least,
                    "{name}: {v} on the edge of {most}..{least}"
                );
            }
            let cv = voltage_output(&m);
            let gamma = |kp: f64, ki: f64, kc: f64| -> Option<f64> {
                let gains = common(n, kp, ki, kc);
                let eig = eigenvalues(&error_system(&m, &gains).A);
                let radius = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
                let decay = -spectral_abscissa(eig.as_slice());
                if radius > cap || decay < 0.5 * s.best_decay {
                    return None;
                }
                let sys = error_system_with_loads(&m, &b.centre(), &gains);
                let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
                let r = Response::new(&sys.A, &sys.E, &cv);
                Some(sampled_level(&r, &b.radius(), &vec![1.0; n], &frequencies_of(&eig)).0)
            };
            for (kp, ki, kc) in [
                (s.kp, s.ki, 2.0 * s.kc),
                (s.kp, s.ki, 0.5 * s.kc),
                (4.0 * s.kp, s.ki, s.kc),
                (0.25 * s.kp, s.ki, s.kc),
                (s.kp, 4.0 * s.ki, s.kc),
                (s.kp, 0.25 * s.ki, s.kc),
            ] {
                if kc < kc_limit * (1.0 + 1e-9) {
                    continue;
                }
                if let Some(g) = gamma(kp, ki, kc) {
                    assert!(
                        g >= s.gamma_env * (1.0 - 1e-9),
                        "{name}: ({kp}, {ki}, {kc}) has {g} < {}",
                        s.gamma_env
                    );
                }
            }
        }
    }
}
