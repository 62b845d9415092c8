//! The cached exact step ([`StepMatrix`]): `x(h) = Φ x(0) + Γ c` laid out by panels of
//! rows, and the SIMD panel kernel ([`PanelProduct`]) of its per-step mat-vec.
//!
//! May use: `pulp` (run-time SIMD dispatch), the no-limit certificate's
//! [`FreeBounds`] (stored with the matrix).

use crate::model::margin::FreeBounds;
use nalgebra::DMatrix;
use std::sync::OnceLock;

/// Rows per panel of the exact step's mat-vec kernel ([`StepMatrix::apply`]).
const PANEL: usize = 8;

/// A cached exact step: what `x(h) = Φ x(0) + Γ c` needs, laid out for the per-step product.
///
/// The step is one dense mat-vec, so its layout is chosen for it: Φ is stored by panels of
/// [`PANEL`] rows, column after column (`panels[p·k + j][r] = Φ[p·PANEL + r, j]`, zero rows
/// padding the last panel), and the kernel keeps the panel's PANEL sums in registers while
/// it walks the columns once: per column one broadcast of x_j and PANEL/4 AVX2 fused
/// multiply-adds (PANEL/2 SSE2 multiplies and adds on a CPU without AVX2/FMA; the choice is
/// made at run time by `pulp`, see [`PanelProduct`]), no reduction across lanes, and for
/// every row the same order of additions as the column-by-column product
/// `Γc + Σ_j Φ[·, j] x_j` it replaces.
///
/// The states whose dynamics are identically zero (the secondary shifts z with the layer
/// off, δ outside droop mode) give unit rows of Φ and zero columns above them: with
/// `k` the size of the leading block that remains, rows `k..n` are `x_i + (Γc)_i` and
/// the product is `k × k` (paper-10dg: 54 of 65 states, 69 % of the multiply-adds).
#[derive(Debug)]
pub(super) struct StepMatrix {
    /// Γ = ∫₀ʰ e^{As} ds (n × n), for the forced response Γ c when c changes.
    pub(super) gamma: DMatrix<f64>,
    /// Size of the leading block of Φ that is not the identity (see above).
    pub(super) k: usize,
    /// `Φ[..k, ..k]` by panels (see above): ⌈k / PANEL⌉ · k columns of PANEL rows.
    panels: Vec<[f64; PANEL]>,
    /// The instruction set [`StepMatrix::apply`] runs on, detected once when built.
    arch: pulp::Arch,
    /// The no-limit certificate's coefficients ([`crate::model::margin`]), built on the first step
    /// with the limits on (`None` inside: no step is certified).
    pub(super) free: OnceLock<Option<FreeBounds>>,
}

impl StepMatrix {
    /// From `[Φ | Γ]` (n × 2n, [`zoh_step_matrix`]).
    pub(super) fn new(m: &DMatrix<f64>) -> StepMatrix {
        let n = m.nrows();
        let phi = m.columns(0, n);
        let mut k = n;
        while k > 0 {
            let i = k - 1;
            let unit_row = (0..n).all(|j| phi[(i, j)] == if j == i { 1.0 } else { 0.0 });
            let zero_column = (0..i).all(|r| phi[(r, i)] == 0.0);
            if !(unit_row && zero_column) {
                break;
            }
            k = i;
        }
        let mut panels = vec![[0.0; PANEL]; k.div_ceil(PANEL) * k];
        for (p, panel) in panels.chunks_mut(k.max(1)).enumerate() {
            for (j, col) in panel.iter_mut().enumerate() {
                for (r, v) in col.iter_mut().enumerate() {
                    let i = p * PANEL + r;
                    if i < k {
                        *v = phi[(i, j)];
                    }
                }
            }
        }
        StepMatrix {
            gamma: m.columns(n, n).into_owned(),
            k,
            panels,
            arch: pulp::Arch::new(),
            free: OnceLock::new(),
        }
    }

    /// Length of the vectors [`StepMatrix::apply`] takes as `gc` and `y`: n, or the k rows
    /// of the panels if more (the padding rows of the last panel; their entries are junk).
    pub(super) fn padded_len(&self) -> usize {
        self.gamma.nrows().max(self.k.div_ceil(PANEL) * PANEL)
    }

    /// `y[..n] = Φ x + gc[..n]` for x of length n and `gc`, `y` of [`StepMatrix::padded_len`]
    /// (whole panels in and out: fixed-size moves, no bounds per row).
    pub(super) fn apply(&self, x: &[f64], gc: &[f64], y: &mut [f64]) {
        let (n, k) = (self.gamma.nrows(), self.k);
        debug_assert!(x.len() == n && gc.len() == self.padded_len() && y.len() == gc.len());
        if k > 0 {
            let product = PanelProduct {
                panels: &self.panels,
                x: &x[..k],
                gc,
                y: &mut *y,
            };
            self.arch.dispatch(product);
        }
        for ((yi, xi), gi) in y[k..n].iter_mut().zip(&x[k..]).zip(&gc[k..n]) {
            *yi = gi + xi;
        }
    }
}

/// The panel product of [`StepMatrix::apply`], `y[..k'] = Φ[..k, ..k] x + gc[..k']` over
/// whole panels (k' = ⌈k / PANEL⌉ · PANEL), as a [`pulp::WithSimd`] operation: `with_simd`
/// is inlined into the function pulp compiled for the detected instruction set, so LLVM
/// vectorises the same loop for it.
///
/// * SIMD instruction set (x86-64-v3: AVX2 + FMA): `acc_r ← fma(Φ_rj, x_j, acc_r)`, one
///   rounding per multiply-add, PANEL/4 fused 256-bit operations per column;
/// * baseline (`S::IS_SCALAR`, no FMA in hardware, where `f64::mul_add` would be a libm call):
///   `acc_r ← acc_r + Φ_rj x_j`, PANEL/2 SSE2 multiplies and adds per column.
///
/// Both sum every row in the same order (Γc, then j = 0, 1, …); they differ only in the
/// rounding of the products.
struct PanelProduct<'a> {
    panels: &'a [[f64; PANEL]],
    x: &'a [f64],
    gc: &'a [f64],
    y: &'a mut [f64],
}

impl PanelProduct<'_> {
    #[inline(always)]
    fn run<const FUSED: bool>(self) {
        let k = self.x.len();
        let n_panels = self.panels.len() / k;
        // GROUP panels at a time: their accumulators are independent, so the multiply-adds
        // of one column overlap instead of waiting on each other's latency; each row still
        // sums Γc first, then j = 0, 1, … (the same result bit for bit)
        let mut p = 0;
        while p + GROUP <= n_panels {
            let mut acc = [[0.0; PANEL]; GROUP];
            for (q, a) in acc.iter_mut().enumerate() {
                a.copy_from_slice(&self.gc[(p + q) * PANEL..(p + q + 1) * PANEL]);
            }
            let cols: [&[[f64; PANEL]]; GROUP] =
                std::array::from_fn(|q| &self.panels[(p + q) * k..(p + q + 1) * k]);
            for (j, &xj) in self.x.iter().enumerate() {
                for (a, c) in acc.iter_mut().zip(&cols) {
                    let col = &c[j];
                    for r in 0..PANEL {
                        a[r] = if FUSED {
                            col[r].mul_add(xj, a[r])
                        } else {
                            a[r] + col[r] * xj
                        };
                    }
                }
            }
            for (q, a) in acc.iter().enumerate() {
                self.y[(p + q) * PANEL..(p + q + 1) * PANEL].copy_from_slice(a);
            }
            p += GROUP;
        }
        for p in p..n_panels {
            let panel = &self.panels[p * k..(p + 1) * k];
            let mut acc = [0.0; PANEL];
            acc.copy_from_slice(&self.gc[p * PANEL..(p + 1) * PANEL]);
            for (col, &xj) in panel.iter().zip(self.x) {
                for r in 0..PANEL {
                    acc[r] = if FUSED {
                        col[r].mul_add(xj, acc[r])
                    } else {
                        acc[r] + col[r] * xj
                    };
                }
            }
            self.y[p * PANEL..(p + 1) * PANEL].copy_from_slice(&acc);
        }
    }
}

/// Panels processed together by [`PanelProduct::run`] (4 × 2 ymm accumulators with AVX2).
const GROUP: usize = 4;

impl pulp::WithSimd for PanelProduct<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        if S::IS_SCALAR {
            self.run::<false>()
        } else {
            self.run::<true>()
        }
    }
}

#[cfg(test)]
mod kernel_tests {
    use super::{PanelProduct, StepMatrix, PANEL};
    use nalgebra::{DMatrix, DVector};
    use pulp::WithSimd;

    /// Deterministic entries in (-1, 1) (a 64-bit LCG; no test-only dependency).
    fn entries(seed: u64, count: usize) -> Vec<f64> {
        let mut s = seed;
        (0..count)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    /// The dispatched kernel (AVX2 + FMA where the CPU has it) and the baseline one (forced
    /// through `pulp::Scalar`) against nalgebra's product, for k from 1 to beyond a few
    /// panels (partial last panels included): each within rounding of the plain product.
    #[test]
    fn dispatched_and_baseline_kernels_match_the_plain_product() {
        for n in [1, 3, PANEL - 1, PANEL, PANEL + 1, 21, 54] {
            let m = DMatrix::from_vec(n, 2 * n, entries(n as u64, 2 * n * n));
            let sm = StepMatrix::new(&m);
            assert_eq!(sm.k, n, "a random Φ has no identity tail");
            let x = entries(1000 + n as u64, n);
            let mut gc = entries(2000 + n as u64, sm.padded_len());
            gc[n..].fill(0.0);
            let phi = m.columns(0, n).into_owned();
            let want = &phi * DVector::from_column_slice(&x) + DVector::from_column_slice(&gc[..n]);
            let scale = (&phi.abs() * DVector::from_column_slice(&x).abs()).max() + 1.0;
            let mut dispatched = vec![0.0; sm.padded_len()];
            sm.apply(&x, &gc, &mut dispatched);
            let mut baseline = vec![0.0; sm.padded_len()];
            PanelProduct {
                panels: &sm.panels,
                x: &x,
                gc: &gc,
                y: &mut baseline,
            }
            .with_simd(pulp::Scalar::new());
            for (name, y) in [("dispatched", &dispatched), ("baseline", &baseline)] {
                let err = (0..n).map(|i| (y[i] - want[i]).abs()).fold(0.0, f64::max) / scale;
                assert!(err < 1e-14, "{name}, n = {n}: {err:e}");
            }
        }
    }
}
