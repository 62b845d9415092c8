//! The voltages after a load step with the sampled, delayed exchange: the performance figure
//! of the delay certificate (`secondary.delay.band`).
//!
//! The lifted model of the parent module, extended by the step as a constant input, gives
//! the response to a constant-current load step exactly at every instant (the flow between
//! exchange events is a matrix exponential). By superposition, `Ṽ_i(t) = Σ_j ΔĪ_j r_ij(t)`
//! with r_ij the response to a unit step at DG j. The steps: one DG's load, or every DG's
//! load at once, up or down by s per unit of rating (`ΔĪ_j = ±s I_rated,j`). The response
//! being linear, the largest |Ṽ_i| is s times that of s = 1, and the largest step that
//! keeps every DG in the band [v_min, v_max] is `s* = min_i margin_i / peak_i`, margin_i
//! the distance from V_ri to the nearer edge of the band, capped at what stays within
//! rating (`1 − I_s` up, `I_s` down). The design asks for s* ≥ [`BAND_STEP`] (10 % of
//! rating; the primary loop alone cannot hold the band for every step to full rating on
//! the envelope designs: about 3 V for a 48 V bus with a 2.4 V band on the paper's grids,
//! which the primary certificate's γ bounds, so the figure is about a typical step and what
//! the exchange adds to it). The step happens just after a sampling instant (its first
//! effect on the exchanged values is then a whole period old). The response is evaluated
//! every ≤ 0.25 ms over the first [`FINE_PERIODS`] periods (the primary loop's transient)
//! and at [`POINTS_PER_PERIOD`] instants per period after it, over [`HORIZON`]. This is a
//! computed figure of the exact model at the nominal load and the design's period and
//! delay, not a proof: between the evaluated instants and away from the nominal load it is
//! not claimed.

use super::{Flow, Lifted};
use nalgebra::DMatrix;

/// Instants per sampling period at which the response is evaluated after the first
/// [`FINE_PERIODS`].
pub const POINTS_PER_PERIOD: usize = 8;
/// Periods evaluated every ≤ [`FINE_SPACING`] s.
pub const FINE_PERIODS: usize = 3;
pub const FINE_SPACING: f64 = 2.5e-4;
/// How long the response is followed (s).
pub const HORIZON: f64 = 3.0;
/// The least load step (per unit of rating) that must keep the band.
pub const BAND_STEP: f64 = 0.1;

/// The voltages after a load step (module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// Largest |V_i − V_ri| per unit step (V/pu) over the DGs, the steps and the instants.
    pub peak_per_pu: f64,
    /// The largest step s* (pu of rating) that keeps every DG in the band, within rating.
    pub step_pu: f64,
    /// The smallest distance of a V_ri to the band's edges (V).
    pub margin: f64,
    /// s* ≥ [`BAND_STEP`].
    pub in_band: bool,
    /// The mean reference shift a uniform 1 pu step leaves (V), the drift of the parent
    /// module's documentation.
    pub mean_shift_per_pu: f64,
}

/// The band check at period `period` and delay `tau` (s) for a design whose references are
/// `v_ref` (V), band `[v_min, v_max]` and sharing index `i_s`.
pub fn band_check(
    f: &Flow,
    period: f64,
    tau: f64,
    rated: &[f64],
    i_s: f64,
    v_ref: &[f64],
    band: (f64, f64),
) -> Option<Band> {
    let n = f.n_dgs();
    let nx = f.nx();
    let q = (tau / period + 1e-9).floor() as usize;
    let a0 = (tau - q as f64 * period).max(0.0);
    let l = Lifted::new(f, period, q, a0)?;
    let dim = l.m.nrows();
    // the step as N extra constant states: the flow with E, then the lifted map
    let ext = dim + n;
    let mut m = DMatrix::<f64>::zeros(ext, ext);
    m.view_mut((0, 0), (dim, dim)).copy_from(&l.m);
    m.view_mut((dim, dim), (n, n)).fill_with_identity();
    // the step's contribution over one period: ∫ e^{F(T−t)} E dt through the same jumps;
    // computed as the lifted map of the flow augmented by the step input
    let step_flow = |t: f64| -> Option<(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)> {
        // [X; ŷ; u]' = [[A_h, B_h, E], 0, 0]: the flow blocks of the augmented system
        let mut big = DMatrix::zeros(nx + 2 * n, nx + 2 * n);
        big.view_mut((0, 0), (nx, nx)).copy_from(&(&f.A * t));
        big.view_mut((0, nx), (nx, n)).copy_from(&(&f.B * t));
        big.view_mut((0, nx + n), (nx, n)).copy_from(&(&f.E * t));
        let e = crate::linalg::expm(&big)?;
        Some((
            e.view((0, 0), (nx, nx)).into_owned(),
            e.view((0, nx), (nx, n)).into_owned(),
            e.view((0, nx + n), (nx, n)).into_owned(),
        ))
    };
    // X(t) for t in the period from the period's start state (ext coordinates): before the
    // arrival the flow from 0; after it, the flow from the arrival with ŷ replaced
    let yh = nx;
    let qi = nx + n + q * n;
    let at = |t: f64| -> Option<DMatrix<f64>> {
        // rows of X (nx) as a function of the ext state at the period's start
        let mut out = DMatrix::zeros(nx, ext);
        if t <= a0 {
            let (phi, gam, eu) = step_flow(t)?;
            out.view_mut((0, 0), (nx, nx)).copy_from(&phi);
            out.view_mut((0, yh), (nx, n)).copy_from(&gam);
            out.view_mut((0, dim), (nx, n)).copy_from(&eu);
        } else {
            let (phi0, gam0, eu0) = step_flow(a0)?;
            let (phi1, gam1, eu1) = step_flow(t - a0)?;
            // X(a0) = phi0 X + gam0 ŷ + eu0 u; then ŷ ← Q_q
            out.view_mut((0, 0), (nx, nx)).copy_from(&(&phi1 * &phi0));
            out.view_mut((0, yh), (nx, n)).copy_from(&(&phi1 * &gam0));
            out.view_mut((0, qi), (nx, n)).copy_from(&gam1);
            out.view_mut((0, dim), (nx, n))
                .copy_from(&(&phi1 * &eu0 + &eu1));
        }
        Some(out)
    };
    // the lifted map's step columns: the end-of-period X, then the sampling into Q_0
    let end = at(period)?;
    let mut step_cols = DMatrix::<f64>::zeros(dim, n);
    step_cols
        .view_mut((0, 0), (nx, n))
        .copy_from(&end.view((0, dim), (nx, n)));
    step_cols
        .view_mut((nx + n, 0), (n, n))
        .copy_from(&(&f.S * end.view((0, dim), (nx, n))));
    m.view_mut((0, dim), (dim, n)).copy_from(&step_cols);
    let vrows: Vec<usize> = (0..n).map(dcmg_fmu::model::equations::v_index).collect();
    let voltage_rows = |m: DMatrix<f64>| DMatrix::from_fn(n, ext, |i, c| m[(vrows[i], c)]);
    let instants = |count: usize| -> Option<Vec<DMatrix<f64>>> {
        (1..=count)
            .map(|p| at(period * p as f64 / count as f64).map(voltage_rows))
            .collect()
    };
    let coarse = instants(POINTS_PER_PERIOD)?;
    let fine = instants(((period / FINE_SPACING).ceil() as usize).max(POINTS_PER_PERIOD))?;
    // responses to unit steps at each DG: columns of the ext state
    let mut state = DMatrix::<f64>::zeros(ext, n);
    state.view_mut((dim, 0), (n, n)).fill_with_identity();
    let hi: Vec<f64> = rated.to_vec();
    let margin = v_ref
        .iter()
        .map(|&v| (band.1 - v).min(v - band.0))
        .fold(f64::INFINITY, f64::min);
    let mut peak = 0.0f64;
    // per DG, the largest |Ṽ_i| per unit step
    let mut peak_i = vec![0.0f64; n];
    let periods = (HORIZON / period).ceil() as usize;
    for p in 0..periods {
        let samples = if p < FINE_PERIODS { &fine } else { &coarse };
        for s in samples {
            let x = s * &state; // n × n: r_ij at this instant
            for i in 0..n {
                let mut all = 0.0;
                let mut single = 0.0f64;
                for j in 0..n {
                    all += hi[j] * x[(i, j)];
                    single = single.max((hi[j] * x[(i, j)]).abs());
                }
                let worst = single.max(all.abs());
                peak = peak.max(worst);
                peak_i[i] = peak_i[i].max(worst);
            }
        }
        state = &m * state;
        if !state.iter().all(|v| v.is_finite()) {
            return None;
        }
    }
    // the mean reference shift left by the uniform step to rating (z states' mean)
    let ne = nx - n;
    let mean_shift = (0..n)
        .map(|i| (0..n).map(|j| hi[j] * state[(ne + i, j)]).sum::<f64>())
        .sum::<f64>()
        / n as f64;
    let within_rating = (1.0 - i_s).max(i_s);
    let step = (0..n)
        .map(|i| {
            let mi = (band.1 - v_ref[i]).min(v_ref[i] - band.0);
            if peak_i[i] > 0.0 {
                mi / peak_i[i]
            } else {
                f64::INFINITY
            }
        })
        .fold(f64::INFINITY, f64::min)
        .min(within_rating);
    Some(Band {
        peak_per_pu: peak,
        step_pu: step,
        margin,
        in_band: step >= BAND_STEP,
        mean_shift_per_pu: mean_shift,
    })
}
