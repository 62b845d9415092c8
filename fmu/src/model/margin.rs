//! The certificate that no converter limit binds anywhere within an exact step.
//!
//! With every DG free ([`super::limits`]) the closed loop is the unlimited `x' = A x + c`,
//! and its exact ZOH step `x(h) = Φ x(0) + Γ c` is the limited model's step too, provided
//! the trajectory stays inside the free region over the whole step, not only at its ends
//! (u and I_t oscillate within a step). The region is `g_m(x) = r_mᵀ x + b_m ≥ 0`, four
//! bounds per DG: `c_i ≥ 0`, `v_in − c_i ≥ 0`, `i_max − I_ti ≥ 0`, `I_ti + i_max ≥ 0`
//! (c_i the unlimited command; the rows r_m are ±κ_i and ±e_{I_ti}).
//!
//! **The intra-step excursion.** Since `x'(t) = e^{At} x'(0)`, `x(t) − x(0) = Γ(t) x'(0)`
//! with `Γ(t) = ∫₀ᵗ e^{As} ds`, and with the step's own increment `Δx = x(h) − x(0) =
//! Γ(h) x'(0)`:
//!
//! ```text
//!   x(t) − x(0) = M(t) Δx,     M(t) = Γ(t) Γ(h)⁻¹ = Γ(h)⁻¹ Γ(t)     (t ∈ [0, h], M(h) = I)
//!   |g_m(x(t)) − g_m(x(0))| ≤ Σ_j S_mj |Δx_j| ≤ G_m ν,
//!   S_mj ≥ sup_t |(r_mᵀ M(t))_j|,   G_m = max_j S_mj s_j,   ν = Σ_j |Δx_j| / s_j
//! ```
//!
//! (`s_j` the natural scale of state j: V_nominal for voltages, the largest I_rated for
//! currents, ...). S is computed once per step matrix (cached with it): `r_mᵀ M(t) =
//! (r_mᵀ Γ(h)⁻¹) Γ(t)` on Q = [`SUBSTEPS`] sub-times `t_q = q h / Q` by the recurrence
//! `Γ(t + τ) = Γ(t) + Φ(t) Γ(τ)`, `Φ(t + τ) = Φ(t) Φ(τ)` from one more exact ZOH matrix at
//! τ = h/Q; between sub-times the supremum is bounded by the largest sampled value plus the
//! largest change between neighbouring samples. (The recurrence must return `r_m` at t = h;
//! if it misses by more than 1e-6 the certificate is never given.)
//!
//! **The check per step** (`SAFETY` = 2 on the bound): the step is exact iff every bound
//! keeps `g_m(x(0)) > SAFETY · G_m ν`. It is carried as a *budget*
//! `β = min_m g_m(x(0)) / G_m`: a certified step leaves `β − SAFETY ν` for the next one
//! (`g_m(x(h)) ≥ g_m(x(0)) − G_m ν`), so a held step costs one pass over Δx (ν) and one
//! comparison; the margins are recomputed exactly (sparse rows, O(N · degree)) only when
//! the budget runs out, and then the tighter `g_m(x(0)) > SAFETY Σ_j S_mj |Δx_j|` is tried
//! before the step is given to the adaptive integrator with the limits.
//!
//! May use: [`super::expm`], nalgebra.

use super::expm::zoh_step_matrix;
use nalgebra::DMatrix;

/// Sub-times per step at which the excursion matrix M(t) is sampled.
pub const SUBSTEPS: usize = 16;

/// Factor on the excursion bound.
const SAFETY: f64 = 2.0;

/// What the certificate needs of one step matrix (A, h): the bound rows and their
/// excursion coefficients.
#[derive(Debug)]
pub(crate) struct FreeBounds {
    /// The command rows κ_i (sparse).
    command: Vec<Vec<(usize, f64)>>,
    /// Indices of I_ti.
    current: Vec<usize>,
    /// 1 / G per function (`inv_g[i]` for DG i's command, `inv_g[n + i]` for its
    /// current); +∞ where G = 0 (the function cannot move within the step).
    inv_g: Vec<f64>,
    /// S (2N × n), rows as `g`.
    s: DMatrix<f64>,
    /// 1 / s_j.
    inv_scale: Vec<f64>,
}

impl FreeBounds {
    /// The coefficients for `x' = A x + c` over h (`gamma` = Γ(h)), command rows `command`,
    /// current indices `current`, state scales `scale`. `None` when they cannot be trusted
    /// (Γ(h) singular, the sub-step exponential overflows, the recurrence misses Γ(h)):
    /// then no step is certified.
    pub fn new(
        a: &DMatrix<f64>,
        gamma: &DMatrix<f64>,
        h: f64,
        command: Vec<Vec<(usize, f64)>>,
        current: Vec<usize>,
        scale: &[f64],
    ) -> Option<FreeBounds> {
        let n = a.nrows();
        let nd = command.len();
        let mut rows = DMatrix::zeros(2 * nd, n);
        for (i, row) in command.iter().enumerate() {
            for &(j, v) in row {
                rows[(i, j)] = v;
            }
            rows[(nd + i, current[i])] = 1.0;
        }
        // P = R Γ(h)⁻¹, i.e. Γ(h)ᵀ Pᵀ = Rᵀ
        let p = gamma.transpose().lu().solve(&rows.transpose())?.transpose();
        let sub = zoh_step_matrix(a, h / SUBSTEPS as f64)?;
        let (phi_tau, gamma_tau) = (sub.columns(0, n), sub.columns(n, n));
        let mut u = DMatrix::<f64>::zeros(2 * nd, n); // P Γ(t)
        let mut v = p; // P Φ(t)
        let mut peak = DMatrix::<f64>::zeros(2 * nd, n);
        let mut jump = DMatrix::<f64>::zeros(2 * nd, n);
        for _ in 0..SUBSTEPS {
            let next = &u + &v * gamma_tau;
            v = &v * phi_tau;
            for ((pk, jp), (a1, a0)) in peak
                .iter_mut()
                .zip(jump.iter_mut())
                .zip(next.iter().zip(u.iter()))
            {
                *pk = pk.max(a1.abs());
                *jp = jp.max((a1 - a0).abs());
            }
            u = next;
        }
        let miss = (&u - &rows).amax() / rows.amax().max(1e-300);
        if miss.is_nan() || miss > 1e-6 {
            return None;
        }
        let s = peak + jump;
        let inv_g = (0..2 * nd)
            .map(|m| 1.0 / (0..n).map(|j| s[(m, j)] * scale[j]).fold(0.0, f64::max))
            .collect();
        Some(FreeBounds {
            command,
            current,
            inv_g,
            s,
            inv_scale: scale.iter().map(|v| 1.0 / v).collect(),
        })
    }

    /// `g_m(x)` for the four bounds of every DG, with offsets b_m from
    /// [`super::limits::free_offsets`].
    fn margins(&self, x: &[f64], offsets: &[f64], out: &mut [f64; 4], i: usize) {
        let mut c = 0.0;
        for &(j, a) in &self.command[i] {
            c += a * x[j];
        }
        let it = x[self.current[i]];
        let b = &offsets[4 * i..4 * i + 4];
        *out = [c + b[0], b[1] - c, b[2] - it, it + b[3]];
    }

    /// The budget β = min_m g_m(x) / G_m at x (≤ 0: some bound is reached).
    pub fn budget(&self, x: &[f64], offsets: &[f64]) -> f64 {
        let nd = self.command.len();
        let mut beta = f64::INFINITY;
        let mut g = [0.0; 4];
        for i in 0..nd {
            self.margins(x, offsets, &mut g, i);
            for (k, &gm) in g.iter().enumerate() {
                let inv = if k < 2 {
                    self.inv_g[i]
                } else {
                    self.inv_g[nd + i]
                };
                // G = 0: +∞ while the bound holds, −∞ once it is reached
                let ratio = if gm > 0.0 {
                    gm * inv
                } else {
                    f64::NEG_INFINITY
                };
                beta = beta.min(ratio);
            }
        }
        beta
    }

    /// ν = Σ_j |x1_j − x0_j| / s_j (in four interleaved partial sums, which vectorise).
    pub fn increment(&self, x0: &[f64], x1: &[f64]) -> f64 {
        let n = x0.len().min(x1.len()).min(self.inv_scale.len());
        let (x0, x1, w) = (&x0[..n], &x1[..n], &self.inv_scale[..n]);
        let mut lanes = [0.0; 4];
        let (a4, b4, w4) = (x0.chunks_exact(4), x1.chunks_exact(4), w.chunks_exact(4));
        let tail: f64 = a4
            .remainder()
            .iter()
            .zip(b4.remainder())
            .zip(w4.remainder())
            .map(|((a, b), w)| (b - a).abs() * w)
            .sum();
        for ((a, b), w) in a4.zip(b4).zip(w4) {
            for k in 0..4 {
                lanes[k] += (b[k] - a[k]).abs() * w[k];
            }
        }
        (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + tail
    }

    /// Is the exact step x0 → x1 inside the free region all along? `budget` is the budget
    /// at x0 if known; returns the budget at x1 (0 when only the per-entry bound held), or
    /// `None` if a limit may bind within the step.
    pub fn certify(
        &self,
        x0: &[f64],
        x1: &[f64],
        offsets: &[f64],
        budget: Option<f64>,
    ) -> Option<f64> {
        let nu = self.increment(x0, x1);
        if let Some(b) = budget {
            if SAFETY * nu < b {
                return Some(b - SAFETY * nu);
            }
        }
        let b = self.budget(x0, offsets);
        if SAFETY * nu < b {
            return Some(b - SAFETY * nu);
        }
        if b <= 0.0 {
            return None;
        }
        // the per-entry bound, function by function
        let nd = self.command.len();
        let mut g = [0.0; 4];
        for i in 0..nd {
            self.margins(x0, offsets, &mut g, i);
            for (row, pair) in [(i, &g[..2]), (nd + i, &g[2..])] {
                let excursion: f64 = (0..x0.len())
                    .map(|j| self.s[(row, j)] * (x1[j] - x0[j]).abs())
                    .sum();
                if pair.iter().any(|&gm| gm <= SAFETY * excursion) {
                    return None;
                }
            }
        }
        Some(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ν over 4-wide lanes and a remainder equals the plain weighted sum.
    #[test]
    fn the_increment_is_the_weighted_one_norm_for_every_length() {
        for n in 1..12 {
            let a = DMatrix::from_fn(n, n, |i, j| if i == j { -1.0 - i as f64 } else { 0.1 });
            let gamma = zoh_step_matrix(&a, 1e-3)
                .unwrap()
                .columns(n, n)
                .into_owned();
            let scale: Vec<f64> = (0..n).map(|j| 1.0 + j as f64).collect();
            let bounds =
                FreeBounds::new(&a, &gamma, 1e-3, vec![vec![(0, 1.0)]], vec![n - 1], &scale)
                    .unwrap();
            let x0: Vec<f64> = (0..n).map(|j| (j as f64).sin()).collect();
            let x1: Vec<f64> = (0..n).map(|j| (j as f64 * 1.7).cos()).collect();
            let plain: f64 = (0..n).map(|j| (x1[j] - x0[j]).abs() / scale[j]).sum();
            let got = bounds.increment(&x0, &x1);
            assert!(
                (got - plain).abs() <= 1e-15 * plain,
                "n = {n}: {got} vs {plain}"
            );
        }
    }
}
