//! The sharing layer with a sampled, delayed exchange: the exact lifted model and the
//! certificate of its delay margin.
//!
//! Uses: [`super::family`] (the design's gains), `linalg`, `certificate` (Riccati +
//! Cholesky), the FMU crate's equations and its matrix exponential (with faer's LU,
//! `linalg::expm`). Used by [`super::search`].
//!
//! # The exchange (FMU-INTERFACE.md, `comm.period`, `comm.delay`)
//!
//! A DG's own per-unit current y_i enters its sharing error continuously; each neighbour's
//! y_j is sampled every T (from t = 0), arrives τ later and is held until the next arrival:
//!
//! ```text
//!   e_i = Σ_j a_ij (y_i − ŷ_j),   z_i' = −k e_i,   V*_ri = V_ri + z_i − k_p e_i,
//!   ŷ_j(t) = y_j(t_m)  for t ∈ [t_m + τ, t_{m+1} + τ),   t_m = m T,
//! ```
//!
//! (before the first arrival, ŷ_j = y_j(0)). ŷ_j is one value per DG (what DG j sends).
//!
//! # The flow between exchange events
//!
//! In the error coordinates of the full loop, `X = [x̃ (3N + L), z (N)]` (the state of
//! `dcmg_fmu::model::equations::secondary_error_system` before its reduction), the
//! rows of that function with e_i = d_i y_i − Σ_j a_ij ŷ_j (d_i = Σ_j a_ij) split into
//!
//! ```text
//!   X' = A_h X + B_h ŷ,      y = S_y X   (y_j = Ĩ_tj / I_rated,j),
//! ```
//!
//! A_h holding the own-value terms and B_h (column j) the neighbour value's:
//! `L_ti Ĩ_ti' += (1 − kP_i) k_p a_ij ŷ_j`, `ṽ_i' −= k_p a_ij ŷ_j`, `z_i' += k a_ij ŷ_j`.
//! With ŷ = y this is the continuous loop: `A_h + B_h S_y` is the unreduced matrix of
//! `secondary_error_system` ([`Flow::continuous`], checked in the tests).
//!
//! # The lifted model
//!
//! Write τ = q T + a, q ∈ ℕ, a ∈ [0, T). Over one period from just after a sampling
//! instant the state is `ξ = [X, ŷ, Q_0, …, Q_q]` with Q_i the sample taken i periods ago
//! (still in flight). During the flow ŷ and the queue are constant:
//! `F = [[A_h, B_h, 0], [0, 0, 0], [0, 0, 0]]`; at t_m + a the oldest sample arrives
//! (J: ŷ ← Q_q); at the period's end a sample is taken (S: Q_i ← Q_{i−1}, Q_0 ← S_y X).
//! So, exactly (linear loads, fixed g),
//!
//! ```text
//!   ξ_{m+1} = M(a) ξ_m,     M(a) = S e^{F(T − a)} J e^{F a}.
//! ```
//!
//! **The drifting mean.** With own values continuous and neighbours' late, Σ_i e_i =
//! Σ_j d_j (y_j − ŷ_j) ≠ 0 while values are in flight: Σ z_i is no longer conserved, and
//! every equilibrium of the continuous loop shifted along the direction ν of a uniform
//! reference shift (all z_i up by the same amount, the other states at the equilibrium
//! that goes with it; ŷ = Q_i = y) is an equilibrium of the exchange too: M ν = ν. The mean
//! reference therefore settles wherever the transient leaves it (a shift of about
//! k Σ_j d_j Δy_j (τ + T/2) / N after a step Δy), and what must be proved is that
//! everything else converges: the quotient by ν. With U an orthonormal basis of ν^⊥,
//! `M = [[1, *], [0, M₂₂]]` in the basis [ν, U] (ν is invariant), `M₂₂ = Uᵀ M U`, and
//! ρ(M₂₂) < 1 means ξ_m → span(ν): convergence to an equilibrium, with exact sharing.
//! ν is computed from the reduced continuous loop: `ν_X = u_σ − T A_r⁻¹ Tᵀ A u_σ`, u_σ the
//! uniform z direction, T = [I 0; 0 Q] with Q the Helmert basis (A_r = TᵀAT is the
//! Hurwitz matrix of `secondary_error_system`).
//!
//! **Stability at one delay** ([`prove_schur`]): P ≻ 0 with `P − M₂₂ᵀ P M₂₂ ≻ 0`,
//! both proved by Cholesky in floating point (on M₂₂ balanced by an exact powers-of-two
//! diagonal similarity). P is the Stein solution `Σ_m (M₂₂ᵀ)^m M₂₂^m` summed by doubling
//! (Smith's iteration), a candidate only: the Cholesky factorisations are the proof.
//!
//! # A delay interval: jitter cells
//!
//! One delay is one point; the certificate covers intervals. Let the arrival happen at
//! a₀ + s_m instead of a₀, with any s_m ∈ [0, ε] in every period (jitter included). The
//! difference is the old value held s_m longer: an input pulse d(t) = w_m on [a₀, a₀ + s_m)
//! with `w_m = ŷ − Q_q = C_w ξ_m` (old minus arriving value, known at the period's start),
//! entering X' through B_h. Exactly,
//!
//! ```text
//!   ξ_{m+1} = M(a₀) ξ_m + 𝔅 d_m,    𝔅 d = S E_X ∫_{a₀}^{a₀+ε} e^{A_h (T − t)} B_h d(t) dt,
//! ```
//!
//! and ‖d_m‖²_{L2} = s_m |w_m|² ≤ ε |w_m|²: the uncertainty w ↦ d has ℓ2 → L2 gain ≤ √ε
//! whatever the s_m. The nominal map d ↦ w is the discrete system (M(a₀), 𝔅, C_w), and
//! since 𝔅𝔅* = S E_X W E_Xᵀ Sᵀ with the Gramian `W = ∫_{T−a₀−ε}^{T−a₀} e^{A_h u} B_h B_hᵀ
//! e^{A_hᵀu} du`, its ℓ2-induced norm is the H∞ norm of (M(a₀), S E_X W^{1/2}, C_w)
//! (lifting: Bamieh & Pearson, IEEE TAC 37(4), 1992; Chen & Francis, *Optimal Sampled-Data
//! Control Systems*, 1995, ch. 10). On the quotient (C_w ν = 0: at an equilibrium ŷ =
//! Q_q), the small-gain theorem gives ℓ2 stability of the jittered loop, hence (a linear
//! time-varying discrete system) uniform exponential stability, if
//!
//! ```text
//!   ‖C_w U (zI − M₂₂)⁻¹ Uᵀ 𝔅‖_∞ < 1/√ε.
//! ```
//!
//! This H∞ bound is proved, not sampled: the bilinear map z = (1 + s)/(1 − s) takes the
//! discrete system to a continuous one with the same H∞ norm, `A_c = K(M − I)`, `B_c =
//! √2 K B`, `C_c = √2 C K`, `D_c = −C K B`, K = (I + M)⁻¹ (G_d(z) = D_c + C_c(sI −
//! A_c)⁻¹B_c); for γ with σ_max(D_c) < γ, R = γ²I − D_cᵀD_c, the bounded-real inequality
//! with feedthrough is `ÃᵀP + PÃ + P B_cR⁻¹B_cᵀ P + C_cᵀ(I + D_cR⁻¹D_cᵀ)C_c ≺ 0`,
//! Ã = A_c + B_cR⁻¹D_cᵀC_c (the Schur complement of the KYP matrix), checked by
//! `certificate::bounded_real` (Riccati candidate, Cholesky proof).
//!
//! The bounded-real inequality with P ≻ 0 also proves M₂₂(a₀) Schur, so a proved cell
//! needs no separate Stein proof. [`certify_delays`] covers [0, τ_cap] period by period:
//! the first period is split into 2 cells, every later one into the cells proved in the
//! period before, and the cells of a period are proved in parallel; a cell whose proof
//! fails is halved (down to 1/1024 of the period); the cover stops at the first piece that
//! cannot be proved (an arrival at a₀ = T before the sampling instant is the same delay as
//! one at a₀ = 0 after it with one more sample in flight, so the cells of consecutive
//! periods join). τ_max is the end of the covered interval: every constant delay in
//! [0, τ_max] is proved, and every delay that jitters within one cell.
//!
//! # What it covers
//!
//! The lifted model is exact for linear loads at a fixed incremental conductance g; the
//! proof is made at given load points (the search uses the nominal point and the box's
//! uniform corners). Between load points it is not a proof, and for loads that keep
//! changing it cannot be one: a load varying at the sampling frequency aliases to a
//! constant error in the sampled values and drives the mean reference (see above) without
//! bound. The continuous exchange (T = 0, τ = 0) is certified over the whole box, for
//! time-varying loads, by [`super::envelope`].

mod cover;
mod proofs;
mod response;

pub use cover::{certify_delays, extend_cover, Cell, DelayCover};
pub use proofs::{gramian, prove_discrete_gain, prove_schur};
pub use response::{band_check, Band, BAND_STEP};

use super::family::gains;
use crate::linalg::expm;
use dcmg_fmu::design::Design;
use dcmg_fmu::model::equations::{
    error_system_with_loads, helmert_basis, int_index, it_index, secondary_error_system,
};
use dcmg_fmu::model::SecondaryGains;
use nalgebra::{DMatrix, DVector};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

/// The flow of the full loop with the neighbours' values as an input (module
/// documentation).
#[derive(Debug, Clone)]
#[allow(non_snake_case)]
pub struct Flow {
    /// A_h: (3N + L + N) square.
    pub A: DMatrix<f64>,
    /// B_h: one column per DG's sent value.
    pub B: DMatrix<f64>,
    /// S_y: the per-unit currents.
    pub S: DMatrix<f64>,
    /// The equilibrium direction ν_X of a uniform reference shift (σ = 1).
    pub nu: DVector<f64>,
    /// The constant-current load step ΔĪ_i (A) of each DG: column i enters C_ti Ṽ_i' as
    /// −ΔĪ_i (the w_v column of the error system with the opposite sign).
    pub E: DMatrix<f64>,
    n: usize,
    memo: Memo,
}

/// The flows and Gramians a [`Flow`] has computed, by the bits of their interval: a delay
/// cover and a screen ask for the same few intervals (the arrival offsets of one period)
/// at every delay, and each costs a matrix exponential of the loop's size. A clone starts
/// empty. Each value is computed once: the cells of a batch, proved side by side, ask for
/// the same flows and Gramians at the same time, and the first asker computes while the
/// others wait for its result.
#[derive(Default)]
struct Memo {
    flows: Slots<u64, Blocks>,
    roots: Slots<(u64, u64), DMatrix<f64>>,
    gramians: Slots<u64, DMatrix<f64>>,
}

/// One memoised value: computed once (`None`: its computation failed).
type Slot<V> = Arc<OnceLock<Option<Arc<V>>>>;

/// The memoised values of one kind, by key.
type Slots<K, V> = Mutex<HashMap<K, Slot<V>>>;

impl Clone for Memo {
    fn clone(&self) -> Self {
        Memo::default()
    }
}

impl std::fmt::Debug for Memo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Memo")
    }
}

/// Entries kept per map of a [`Memo`]: a cover's first pass needs the 9 offsets of its 8
/// cells per period; the halved cells of a hard cover are computed but not kept (at 30 DGs
/// one entry is about 1.3 MB).
const MEMO_CAP: usize = 32;

/// The value of `key` in `map`, computed by `make` (outside the map's lock, once: a second
/// asker waits for the first) when missing, and kept while the map holds fewer than
/// [`MEMO_CAP`] entries.
fn memoised<K: std::hash::Hash + Eq, V>(
    map: &Slots<K, V>,
    key: K,
    make: impl FnOnce() -> Option<V>,
) -> Option<Arc<V>> {
    let slot = {
        let mut kept = map.lock().ok()?;
        match kept.get(&key) {
            Some(slot) => slot.clone(),
            None => {
                let slot = Slot::default();
                if kept.len() < MEMO_CAP {
                    kept.insert(key, slot.clone());
                }
                slot
            }
        }
    };
    slot.get_or_init(|| make().map(Arc::new)).clone()
}

/// Gramian levels kept from one doubling chain ([`proofs::gramian_levels`]): a cover's
/// cells start at half a period and are halved down to 1/1024 of it (`cover::UNITS`), so
/// ten widths T/2 … T/1024 are all a cover can ask for.
const GRAMIAN_LEVELS: usize = 10;

impl Flow {
    /// The flow at incremental conductances `g` (S) with the graph `a` (symmetric weights,
    /// zero diagonal) and gains (k, k_p); `None` when the continuous loop is singular.
    pub fn new(d: &Design, a: &DMatrix<f64>, g: &DVector<f64>, k: f64, k_p: f64) -> Option<Flow> {
        let m = &d.microgrid;
        let n = m.n_dgs();
        let gn = gains(d);
        let sys = error_system_with_loads(m, g, &gn);
        let base = sys.A;
        let ne = base.nrows();
        let nx = ne + n;
        let rated = m.i_rated();
        let mut am = DMatrix::zeros(nx, nx);
        am.view_mut((0, 0), (ne, ne)).copy_from(&base);
        let mut bm = DMatrix::zeros(nx, n);
        for (i, dg) in m.dgs.iter().enumerate() {
            let alpha = 1.0 - gn.kp[i];
            let (it, int, z) = (it_index(i), int_index(i), ne + i);
            let deg: f64 = (0..n).filter(|&j| j != i).map(|j| a[(i, j)]).sum();
            // shift_i = z_i − k_p (d_i y_i − Σ_j a_ij ŷ_j), z_i' = −k (d_i y_i − Σ_j a_ij ŷ_j)
            am[(it, z)] += alpha / dg.l_t;
            am[(int, z)] -= 1.0;
            let own = deg / rated[i];
            am[(it, it)] -= alpha * k_p * own / dg.l_t;
            am[(int, it)] += k_p * own;
            am[(z, it)] -= k * own;
            for j in 0..n {
                let w = if i == j { 0.0 } else { a[(i, j)] };
                if w != 0.0 {
                    bm[(it, j)] += alpha * k_p * w / dg.l_t;
                    bm[(int, j)] -= k_p * w;
                    bm[(z, j)] += k * w;
                }
            }
        }
        let mut sy = DMatrix::zeros(n, nx);
        for j in 0..n {
            sy[(j, it_index(j))] = 1.0 / rated[j];
        }
        // ν_X = u_σ − T A_r⁻¹ Tᵀ A u_σ (module documentation)
        let cont = &am + &bm * &sy;
        let q = helmert_basis(n);
        let mut t = DMatrix::zeros(nx, nx - 1);
        t.view_mut((0, 0), (ne, ne)).fill_with_identity();
        t.view_mut((ne, ne), (n, n - 1)).copy_from(&q);
        let ar = t.transpose() * &cont * &t;
        let mut u = DVector::zeros(nx);
        for i in 0..n {
            u[ne + i] = 1.0 / (n as f64).sqrt();
        }
        let rhs = t.transpose() * (&cont * &u);
        let xr = ar.lu().solve(&rhs)?;
        let nu = &u - &t * xr;
        if nu.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut e = DMatrix::zeros(nx, n);
        for i in 0..n {
            for r in 0..ne {
                e[(r, i)] = -sys.E[(r, 2 * i)];
            }
        }
        Some(Flow {
            A: am,
            B: bm,
            S: sy,
            nu,
            E: e,
            n,
            memo: Memo::default(),
        })
    }

    /// The continuous exchange's matrix `A_h + B_h S_y` (unreduced).
    pub fn continuous(&self) -> DMatrix<f64> {
        &self.A + &self.B * &self.S
    }

    /// Number of DGs.
    pub fn n_dgs(&self) -> usize {
        self.n
    }

    /// Number of states of X.
    pub fn nx(&self) -> usize {
        self.A.nrows()
    }
}

/// The flow over t acting on (X, ŷ): `(e^{A_h t}, Γ(t) B_h)`, Γ(t) = ∫₀ᵗ e^{A_h r} dr.
pub type Blocks = (DMatrix<f64>, DMatrix<f64>);

/// [`Blocks`] over t (one matrix exponential per t and flow, memoised).
pub(crate) fn flow_blocks(f: &Flow, t: f64) -> Option<Arc<Blocks>> {
    memoised(&f.memo.flows, t.to_bits(), || {
        let (nx, n) = (f.nx(), f.n);
        if t == 0.0 {
            // e^0 = I: what the exponential returns for the zero matrix, without its products
            return Some((DMatrix::identity(nx, nx), DMatrix::zeros(nx, n)));
        }
        let mut big = DMatrix::zeros(nx + n, nx + n);
        big.view_mut((0, 0), (nx, nx)).copy_from(&(&f.A * t));
        big.view_mut((0, nx), (nx, n)).copy_from(&(&f.B * t));
        let e = expm(&big)?;
        Some(split_blocks(&e, nx, n))
    })
}

fn split_blocks(e: &DMatrix<f64>, nx: usize, n: usize) -> Blocks {
    (
        e.view((0, 0), (nx, nx)).into_owned(),
        e.view((0, nx), (nx, n)).into_owned(),
    )
}

/// The flow blocks at the offsets `j T / m`, j = 0 … m, of one period (the screens' grid of
/// arrival offsets), from one matrix exponential of the augmented generator
/// `G = [[A_h, B_h], [0, 0]]` over h = T/m: `e^{G h} = [[Φ(h), Γ(h) B_h], [0, I]]` (ŷ is
/// constant during the flow). The lifted map at offset a needs only Φ(T), Γ(T − a) B_h and
/// `Φ(T − a) Γ(a) B_h = Γ(T) B_h − Γ(T − a) B_h` (since Γ(T) = Γ(T − a) + Φ(T − a) Γ(a)), so
/// the grid keeps the thin blocks `Γ(j h) B_h`, by `Γ((j + 1) h) B_h = Γ(h) B_h + Φ(h) Γ(j h)
/// B_h`, and `Φ(T) = Φ(h)^m` by repeated squaring: a few products of order 3N + L + N where
/// the powers of `e^{G h}` took m. It agrees with separate exponentials to rounding (a
/// screen's use; the proofs take [`flow_blocks`]).
pub struct OffsetGrid {
    /// Period T (s) and points per period m.
    pub period: f64,
    pub m: usize,
    /// Φ(T).
    whole: DMatrix<f64>,
    /// Γ(j h) B_h, j = 0 … m.
    inputs: Vec<DMatrix<f64>>,
}

impl OffsetGrid {
    /// The grid of `m` offsets per `period` for the flow `f` (`None` when the exponential
    /// fails or a block is not finite).
    pub fn new(f: &Flow, period: f64, m: usize) -> Option<OffsetGrid> {
        let (nx, n) = (f.nx(), f.n);
        let h = period / m as f64;
        let mut big = DMatrix::zeros(nx + n, nx + n);
        big.view_mut((0, 0), (nx, nx)).copy_from(&(&f.A * h));
        big.view_mut((0, nx), (nx, n)).copy_from(&(&f.B * h));
        let (phi, gamma) = split_blocks(&expm(&big)?, nx, n);
        let mut inputs = Vec::with_capacity(m + 1);
        inputs.push(DMatrix::zeros(nx, n));
        for j in 0..m {
            let next = &gamma + &phi * &inputs[j];
            if !next.iter().all(|x| x.is_finite()) {
                return None;
            }
            inputs.push(next);
        }
        // Φ(h)^m: square Φ(h)^(2^i) and multiply in the set bits of m
        let mut whole: Option<DMatrix<f64>> = None;
        let mut square = phi;
        let mut bits = m;
        while bits > 0 {
            if bits & 1 == 1 {
                whole = Some(match whole {
                    None => square.clone(),
                    Some(w) => &w * &square,
                });
            }
            bits >>= 1;
            if bits > 0 {
                square = &square * &square;
            }
        }
        let whole = whole.unwrap_or_else(|| DMatrix::identity(nx, nx));
        whole.iter().all(|x| x.is_finite()).then_some(OffsetGrid {
            period,
            m,
            whole,
            inputs,
        })
    }

    /// The lifted model with q + 1 samples in flight and arrival offset `j T / m`.
    pub fn lifted(&self, f: &Flow, q: usize, j: usize) -> Lifted {
        let a0 = j as f64 * self.period / self.m as f64;
        let rest = &self.inputs[self.m - j];
        let late = &self.inputs[self.m] - rest;
        Lifted::from_parts(f, q, a0, &self.whole, &late, rest)
    }
}

/// `W^{1/2}` of the Gramian `W = e^{A_h s} W(ε) e^{A_hᵀ s}` over [s, s + ε] (the jitter
/// cell's input, [`cover`]), memoised by (s, ε).
pub(crate) fn gramian_root(f: &Flow, start: f64, width: f64) -> Option<Arc<DMatrix<f64>>> {
    memoised(&f.memo.roots, (start.to_bits(), width.to_bits()), || {
        let w0 = pulse_gramian(f, width)?;
        let phi = &flow_blocks(f, start)?.0;
        let w = phi * &*w0 * phi.transpose();
        crate::linalg::psd_sqrt(&w)
    })
}

/// `W(ε)` of the flow's pulse input B_h, memoised by ε; computing it also keeps the
/// Gramians of ε/2, ε/4, … that its doubling chain passes through ([`GRAMIAN_LEVELS`]),
/// the widths of the halved cells.
fn pulse_gramian(f: &Flow, width: f64) -> Option<Arc<DMatrix<f64>>> {
    memoised(&f.memo.gramians, width.to_bits(), || {
        let mut levels = proofs::gramian_levels(&f.A, &f.B, width, GRAMIAN_LEVELS).into_iter();
        let top = levels.next().flatten();
        if let Ok(mut kept) = f.memo.gramians.lock() {
            let mut w = width;
            for level in levels {
                w *= 0.5; // exact: the chain's level k is the width ε/2^k bit for bit
                if kept.len() >= MEMO_CAP {
                    break;
                }
                kept.entry(w.to_bits())
                    .or_insert_with(|| Arc::new(OnceLock::from(level.map(Arc::new))));
            }
        }
        top
    })
}

/// The lifted model at one arrival offset: layout, map and the quotient.
#[derive(Debug, Clone)]
pub struct Lifted {
    /// Samples in flight beyond the held one: the queue holds q + 1.
    pub q: usize,
    /// Arrival offset a₀ ∈ [0, T) (s).
    pub a0: f64,
    /// M(a₀).
    pub m: DMatrix<f64>,
    /// ν in the lifted coordinates, normalised.
    pub nu: DVector<f64>,
}

impl Lifted {
    /// Dimension of the lifted state.
    pub fn dim(f: &Flow, q: usize) -> usize {
        f.nx() + f.n * (q + 2)
    }

    /// M(a₀) for period T with q + 1 samples in flight: `S e^{F(T − a₀)} J e^{F a₀}` by
    /// its blocks (X' = Φ(T) X + Φ(T − a₀) Γ(a₀) ŷ + Γ(T − a₀) Q_q, ŷ' = Q_q,
    /// Q₀' = S_y X', Q_i' = Q_{i−1}; Φ(T) = Φ(T − a₀) Φ(a₀) taken as one exponential).
    pub fn new(f: &Flow, period: f64, q: usize, a0: f64) -> Option<Lifted> {
        let whole = flow_blocks(f, period)?;
        let first = flow_blocks(f, a0)?;
        let rest = flow_blocks(f, period - a0)?;
        Some(Self::from_blocks(f, q, a0, &whole, &first, &rest))
    }

    /// M(a₀) from the flow blocks over the period (`whole`), over a₀ (`first`) and over
    /// T − a₀ (`rest`), each `[e^{A_h t}, Γ(t) B_h]` ([`flow_blocks`]).
    pub fn from_blocks(
        f: &Flow,
        q: usize,
        a0: f64,
        whole: &Blocks,
        first: &Blocks,
        rest: &Blocks,
    ) -> Lifted {
        Self::from_parts(f, q, a0, &whole.0, &(&rest.0 * &first.1), &rest.1)
    }

    /// M(a₀) from Φ(T) (`phi`), `Φ(T − a₀) Γ(a₀) B_h` (`late`: the held value's effect
    /// until the arrival, carried to the period's end) and `Γ(T − a₀) B_h` (`rest`: the
    /// arriving value's).
    fn from_parts(
        f: &Flow,
        q: usize,
        a0: f64,
        phi: &DMatrix<f64>,
        late: &DMatrix<f64>,
        rest: &DMatrix<f64>,
    ) -> Lifted {
        let (nx, n) = (f.nx(), f.n);
        let dim = Self::dim(f, q);
        let yh = nx; // ŷ block
        let qi = |i: usize| nx + n + i * n; // queue slot i
        let mut m = DMatrix::zeros(dim, dim);
        m.view_mut((0, 0), (nx, nx)).copy_from(phi);
        m.view_mut((0, yh), (nx, n)).copy_from(late);
        m.view_mut((0, qi(q)), (nx, n)).copy_from(rest);
        m.view_mut((yh, qi(q)), (n, n)).fill_with_identity();
        let x_rows = m.rows(0, nx).into_owned();
        m.view_mut((qi(0), 0), (n, dim)).copy_from(&(&f.S * x_rows));
        for i in 1..=q {
            m.view_mut((qi(i), qi(i - 1)), (n, n)).fill_with_identity();
        }
        let mut nu = DVector::zeros(dim);
        nu.rows_mut(0, nx).copy_from(&f.nu);
        let y = &f.S * &f.nu;
        for i in 0..(q + 2) {
            nu.rows_mut(nx + i * n, n).copy_from(&y);
        }
        let nrm = nu.norm();
        Lifted {
            q,
            a0,
            m,
            nu: nu / nrm,
        }
    }

    /// The Householder reflector H with H ν = ±e₁: its columns 2… are the basis U of ν^⊥.
    fn reflector(&self) -> DVector<f64> {
        let mut v = self.nu.clone();
        let s = if v[0] >= 0.0 { 1.0 } else { -1.0 };
        v[0] += s;
        let nrm = v.norm();
        v / nrm
    }

    /// `Uᵀ X U` for a square X (H X H without its first row and column).
    fn quotient_of(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let v = self.reflector();
        let hx = householder_left(&v, x);
        let hxh = householder_left(&v, &hx.transpose()).transpose();
        let k = x.nrows() - 1;
        hxh.view((1, 1), (k, k)).into_owned()
    }

    /// `Uᵀ B` for a block of columns.
    pub(crate) fn quotient_cols(&self, b: &DMatrix<f64>) -> DMatrix<f64> {
        let v = self.reflector();
        let hb = householder_left(&v, b);
        hb.rows(1, b.nrows() - 1).into_owned()
    }

    /// `C U` for a block of rows.
    pub(crate) fn quotient_rows(&self, c: &DMatrix<f64>) -> DMatrix<f64> {
        let v = self.reflector();
        let ch = householder_left(&v, &c.transpose()).transpose();
        ch.columns(1, c.ncols() - 1).into_owned()
    }

    /// M₂₂ = Uᵀ M U.
    pub fn m22(&self) -> DMatrix<f64> {
        self.quotient_of(&self.m)
    }

    /// ρ(M₂₂) (computed, not proved).
    pub fn radius(&self) -> f64 {
        let m = self.m22();
        crate::linalg::eigenvalues(&m)
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max)
    }
}

/// (I − 2 v vᵀ) X for a unit vector v.
fn householder_left(v: &DVector<f64>, x: &DMatrix<f64>) -> DMatrix<f64> {
    let w = x.transpose() * v; // vᵀX as a column
    let mut out = x.clone();
    out.ger(-2.0, v, &w, 1.0);
    out
}

/// The continuous loop of the flow reduced as `secondary_error_system` reduces it (for the
/// tests: it must be that function's matrix).
pub fn reduced_continuous(f: &Flow) -> DMatrix<f64> {
    let n = f.n;
    let nx = f.nx();
    let ne = nx - n;
    let q = helmert_basis(n);
    let mut t = DMatrix::zeros(nx, nx - 1);
    t.view_mut((0, 0), (ne, ne)).fill_with_identity();
    t.view_mut((ne, ne), (n, n - 1)).copy_from(&q);
    t.transpose() * f.continuous() * t
}

/// `secondary_error_system`'s matrix for the same design, graph, loads and gains.
pub fn fmu_reduced(
    d: &Design,
    a: &DMatrix<f64>,
    g: &DVector<f64>,
    k: f64,
    k_p: f64,
) -> DMatrix<f64> {
    let sec = SecondaryGains::uniform(k, k_p, a);
    secondary_error_system(&d.microgrid, g, &gains(d), &sec).A
}

#[cfg(test)]
mod tests;
