//! Gains and stability certificate of the secondary sharing layer.
//!
//! Uses: `error`, `linalg`, `freq`, `certificate`, `robust` (the load box), `par`, `rng`,
//! `lmi` (and the FMU crate's model equations and matrix exponential).
//! Used by: `dcmg secondary`.
//!
//! # The loop being certified
//!
//! The FMU's secondary layer (`layers.secondary`, see `dcmg_fmu::model`) is a PI consensus
//! on the per-unit currents y_i = I_ti / I_rated,i over a symmetric 0/1 graph a_ij:
//!
//! ```text
//!   e_i = Σ_j a_ij (y_i − y_j),   z_i' = −k e_i,   V*_ri = V_ri + z_i − k_p e_i
//! ```
//!
//! with V*_ri used everywhere the paper's controller uses V_ri (Eqs. (7), (9), (12)).
//! With every other layer on, the loop linearised at an equilibrium is LTI; in error
//! coordinates it is `dcmg_fmu::model::equations::secondary_error_system`, the paper's
//! error system (Eqs. (27)–(33)) extended by z and restricted to Σ z_i = 0 through the
//! Helmert basis Q of 1^⊥ (Σ z_i is conserved because 1ᵀΛ = 0; its zero eigenvalue only
//! shifts the mean reference and starts at 0, so it is removed, not certified). Its state
//! is `x = [x̃ (3N + L), ζ (N − 1)]`.
//!
//! # The affine family
//!
//! A DG's load enters only the entry `A[V_i, V_i] = −g_i / C_ti`, g_i the incremental
//! conductance at the PCC (`g = Y_L − P_L/V²`, see `robust`); the secondary gains enter
//! linearly (the equations' doc comment) and only in the columns of the converter
//! currents Ĩ_tj. So ([`Family`])
//!
//! ```text
//!   A(g, k, k_p) = A₀₀ + k A_k + k_p A_kp − Σ_i (g_i − g⁰_i)/C_ti · e_{V_i} e_{V_i}ᵀ,
//! ```
//!
//! with A₀₀ the loop at g⁰ and k = k_p = 0, and `A_K = k A_k + k_p A_kp = A_K S_tᵀ S_t`
//! (S_t picks the N states Ĩ_tj). A common scaling θ of the secondary gains,
//! (k, k_p) → (θ k, θ k_p), gives `A(g, θ) = A(g, 0, 0) + θ A_K`.
//!
//! # The envelope certificate (designs with a `robust` block)
//!
//! The design is certified for the incremental-conductance box g_lo ≤ g ≤ g_hi of its
//! `robust` block (`robust.certified_box` if present, else `robust.envelope`; FORMAT.md);
//! the secondary layer is certified for the same box jointly with a gain-scale interval
//! θ ∈ [θ₋, θ₊]. Write `g_i = g_ci + r_i δ_i`, `θ = θ_c + θ_r δ_θ`, |δ| ≤ 1 (centres and
//! radii). Then
//!
//! ```text
//!   A(δ) = A_c + B_p Δ C_q,   Δ = diag(δ_1 … δ_N, δ_θ I_N),
//!   B_p = [−E_v diag(r),  θ_r A_K S_tᵀ],   C_q = [C_v; S_t],
//! ```
//!
//! with A_c = A(g_c, θ_c), E_v's column i = e_{V_i}/C_ti and C_v the voltage rows: the
//! load part is `robust`'s B_p, C_q, and the gain scale is one more (repeated) scalar
//! uncertainty on the channel q_θ = S_t x → p_θ = δ_θ q_θ. The pure robust-stability form
//! of the D-scaled norm-bound certificate (Boyd, El Ghaoui, Feron, Balakrishnan, *LMIs in
//! System and Control Theory*, SIAM 1994, §5.1 and §6.3.2, as in `robust` without its
//! performance channel): if there are P ≻ 0 and `D = diag(d_1 … d_N, d_θ I_N) ≻ 0` with
//!
//! ```text
//!   R(P) = A_cᵀP + PA_c + P B_p D⁻¹ B_pᵀ P + C_qᵀ D C_q ≺ 0,
//! ```
//!
//! then along every trajectory `V' = xᵀ(A_cᵀP + PA_c)x + 2xᵀP B_p p
//! ≤ V' + Σ_i d_i (q_i² − p_i²) + d_θ (|q_θ|² − |p_θ|²) < 0` for x ≠ 0 (each
//! bracket is ≥ 0 because |p_i| = |δ_i q_i| ≤ |q_i| and |p_θ| ≤ |q_θ|; completing the square
//! in p gives R(P)): V = xᵀPx proves exponential stability for every **time-varying**
//! g(t) in the box and θ(t) in its interval at once. R(P) ≺ 0 is the strict bounded-real
//! inequality of `(A_c, B_p D^{-1/2}, D^{1/2} C_q)` at level 1, so it exists iff that
//! system's H∞ norm is below 1 (the small-gain condition of the scaled uncertainty), and it
//! is checked as every certificate of this crate is ([`certificate::bounded_real`]: the
//! stabilising solution of the ε-perturbed Riccati equation, R(P) recomputed, Cholesky of
//! P and of −R(P)). The scaling D (N + 1 numbers) is chosen to minimise the sampled peak
//! `max_ω σ_max(D^{1/2} M(jω) D^{-1/2})`, `M = C_q (jωI − A_c)⁻¹ B_p`, over the frequencies
//! of `robust::frequencies_of` ([`scaling_for`]: Osborne balancing of max_ω |M(jω)|
//! entrywise, then descent along `∂σ/∂(ln d_j) = σ/2 · Σ_{i ∈ j} (|u_i|² − |v_i|²)`, u, v the
//! top singular vectors, on an active set of frequencies that grows by the full set's peak
//! frequency until both peaks agree); a sampled peak ≥ 1 refutes that D (no Riccati is
//! tried). The sampled peak is only a lower bound of the scaled norm: the proof is the
//! Riccati inequality alone.
//!
//! Gain-scale intervals are tried from wide to narrow ([`GAIN_BOXES`], the last is θ ≡ 1)
//! on the whole box; if none holds, the largest homothetic shrink `f` of the box about its
//! nominal point (`robust::LoadBox::shrunk`) that holds with θ ≡ 1 is found by bisection
//! and reported as `fraction` with `holds: false` for the requested box: the block says
//! plainly that the envelope is not certified. Independently, the spectral abscissa is
//! evaluated at the box's corners ([`corner_points`]) × the interval's ends (a check).
//!
//! # The load-scaling certificate (designs without a `robust` block)
//!
//! Every Y_Li is scaled by a common s: `A(s, θ) = A₀ + s A_Y + θ A_K` is affine in (s, θ),
//! so for a box `s ∈ [s₋, s₊]`, `θ ∈ [θ₋, θ₊]` it is a convex combination of the four
//! vertex matrices A_v. Find P = Pᵀ with
//!
//! ```text
//!   P ⪰ I,     A_vᵀ P + P A_v ⪯ −ε I     for the four vertices v
//! ```
//!
//! The first candidate is the Lyapunov matrix of the box's centre (AcᵀP + PAc = −I, by
//! [`crate::linalg::riccati`] with R = 0), which often already satisfies the vertex
//! inequalities; otherwise, for at most 30 states, the LMI is solved on Clarabel
//! ([`crate::lmi`], ε = 10⁻⁶ · scale, minimising tr P). By convexity,
//! `A(s,θ)ᵀ P + P A(s,θ) ≺ 0` on the whole box, so V = xᵀPx proves exponential stability
//! of every load scaling and gain scaling in the box — even when they vary in time
//! (quadratic stability). The solver only proposes P: the certificate **holds** only when
//! Cholesky factorisations of P and of every −(A_vᵀP + PA_v) succeed in floating point
//! after the solve. The state is first scaled, x = D x̂ with D diagonal (voltage, current,
//! integrator and z states of very different magnitude), which keeps the LMI well
//! conditioned; stability is invariant under the similarity D⁻¹AD. A guaranteed decay rate
//! of the Lyapunov function follows: `σ = min_v λmin(−(A_vᵀP + PA_v)) / (2 λmax(P))`.
//!
//! Boxes are tried from wide to narrow ([`BOXES`]); the first whose LMI certifies is
//! recorded. Independently, the spectral abscissa max Re λ(A(s, θ)) is evaluated on a
//! grid of the widest box (a check, not a proof).
//!
//! # Choosing k and k_p
//!
//! Candidates lie on the quarter-decade grid k ∈ 10^{−1 … 4}, k_p ∈ {0} ∪ 10^{−2 … 3}.
//! A pair is *admissible* when its loop has max Re λ ≤ −0.1 1/s at every check point
//! ([`check_loads`]: with an envelope, the box's corners — all of them up to 6 DGs, else 16
//! random ones and both uniform corners — and the nominal point; without one, the load
//! scalings 0.5, 1 and 1.5), so that no slow or unstable mode hides from the step
//! responses. Its merit is the settling time of the nominal loop's response to a uniform
//! constant-current step ΔĪ_i = 0.1 · mean(I_rated) at every DG (entering as −ΔĪ_i in the
//! capacitor equations, i.e. through w_v), computed exactly (x(t) = x∞ + e^{At}(x(0) − x∞),
//! x(0) = 0, steps of 20 ms by one matrix exponential shared by the three steps): the last
//! instant at which the per-unit spread max_i Ĩ_ti/I_rated,i − min_i Ĩ_ti/I_rated,i
//! exceeds 10⁻⁴ or a voltage is more than 1 mV from its new equilibrium (30 s horizon);
//! the worst of three steps (every DG, the first DG only, the last DG only) counts. The
//! run stops before the horizon once every output is within 10⁻³ of its tolerance and
//! ‖x(t) − x∞‖_∞ ≤ 10⁻³ ‖x(0) − x∞‖_∞ (a heuristic, not a proof: leaving a tolerance again
//! would take a transient growth of the remaining deviation by 10³). Among
//! the admissible pairs evaluated, the shortest settling time wins; pairs within 5 % (or
//! 20 ms) of it are ranked by smaller gains (k, then k_p), so no gain is larger than the
//! settling time needs.
//!
//! The search is coarse to fine: the half-decade subgrid first, then repeatedly the
//! quarter-decade neighbours of the best and of the chosen pair, until no new neighbour
//! is left (a local refinement: a pair off the coarse grid far from its best is not
//! evaluated; when no coarse pair is admissible, the whole quarter-decade grid is). Each
//! evaluated pair first has max Re λ ≤ −0.1 1/s checked at the first check point (the
//! uniform corner at g_lo, or the load scaling 0.5) and at the nominal point, else it is
//! dropped before any simulation; the other check points are evaluated lazily, only for
//! the pairs the ranking would choose, in ranking order (which gives the same choice as
//! checking every pair). Pairs are evaluated on all cores (`par::map`).

use crate::certificate::{self, BoundedReal};
use crate::freq::Response;
use crate::lmi::{Lmi, MatExpr};
use crate::robust::LoadBox;
use crate::DesignError;
use dcmg_fmu::design::{Design, ScaleBox, ScaleBoxCertificate, Secondary, SecondaryCertificate};
use dcmg_fmu::microgrid::Microgrid;
use dcmg_fmu::model::equations::{
    error_system_with_loads, it_index, secondary_error_system, v_index, Gains,
};
use dcmg_fmu::model::expm::expm;
use dcmg_fmu::model::SecondaryGains;
use nalgebra::{Complex, DMatrix, DVector};
use std::collections::HashMap;

mod envelope;
mod scale_box;
pub use envelope::{
    certify_envelope, certify_envelope_with_fallback, scaling_for, EnvelopeCertificate,
    EnvelopeStatus,
};
pub use scale_box::{certify_box, BoxCertificate, BoxStatus};

type C64 = Complex<f64>;

/// Load-scale × gain-scale boxes tried by the load-scaling certificate, widest first:
/// `((s₋, s₊), (θ₋, θ₊))`.
pub const BOXES: [((f64, f64), (f64, f64)); 4] = [
    ((0.5, 2.0), (0.5, 2.0)),
    ((0.5, 1.5), (0.5, 1.5)),
    ((0.75, 1.25), (0.75, 1.25)),
    ((0.9, 1.1), (0.9, 1.1)),
];

/// Gain-scale intervals `(θ₋, θ₊)` tried by the envelope certificate, widest first.
pub const GAIN_BOXES: [(f64, f64); 4] = [(0.5, 2.0), (0.75, 1.5), (0.9, 1.1), (1.0, 1.0)];

/// Bisection steps of the envelope certificate's shrink fallback.
const SHRINK_STEPS: usize = 6;

/// Sharing tolerance (pu) of the gain choice's step response.
const SHARE_TOL: f64 = 1e-4;
/// Voltage tolerance (V) of the gain choice's step response (distance to the new equilibrium).
const VOLT_TOL: f64 = 1e-3;
/// Every chosen loop must have max Re λ ≤ −MIN_DECAY (1/s) at every check point, so that no
/// slow mode hides from the step responses.
const MIN_DECAY: f64 = 0.1;
/// Horizon (s) and step (s) of the gain choice's step response.
const HORIZON: f64 = 30.0;
const DT: f64 = 0.02;
/// The step response stops early once every output is within this fraction of its
/// tolerance and the whole state deviation within this fraction of its initial size.
const EXIT_FRACTION: f64 = 1e-3;
/// Envelopes of at most this many DGs have every corner checked; larger ones
/// [`RANDOM_CORNERS`] random corners and both uniform ones.
const ALL_CORNERS_UP_TO: usize = 6;
const RANDOM_CORNERS: usize = 16;

/// The design's PI and consensus gains in the error-system form.
fn gains(d: &Design) -> Gains {
    let n = d.microgrid.n_dgs();
    let k = d.k_matrix();
    Gains {
        kp: d.kp(),
        ki: d.ki(),
        kc: d.kc(),
        k: DMatrix::from_fn(n, n, |i, j| k[(i, j)]),
    }
}
/// The secondary layer's communication graph: every consensus link of the design in either
/// direction, joined by every pair of physical neighbours when those links alone do not
/// connect all DGs (each connected component would conserve its own Σ z_i, i.e. extra zero
/// eigenvalues, and sharing could only be exact within components). The physical graph of
/// a valid microgrid is connected. Returned as (i, j) pairs with i < j; written into the
/// `secondary.links` of the design so the FMU uses exactly this graph.
pub fn graph(d: &Design) -> Vec<(usize, usize)> {
    let m = &d.microgrid;
    let n = m.n_dgs();
    let k = d.k_matrix();
    let mut pairs = Vec::new();
    for i in 0..n {
        for j in (i + 1)..n {
            if k[(i, j)] != 0.0 || k[(j, i)] != 0.0 {
                pairs.push((i, j));
            }
        }
    }
    if !connected(n, &pairs) {
        for (i, j) in m.physical_neighbours() {
            let p = (i.min(j), i.max(j));
            if p.0 != p.1 && !pairs.contains(&p) {
                pairs.push(p);
            }
        }
    }
    pairs
}

/// True when the undirected graph on n vertices with these edges is connected.
fn connected(n: usize, pairs: &[(usize, usize)]) -> bool {
    let mut seen = vec![false; n];
    let mut stack = vec![0usize];
    seen[0] = true;
    while let Some(v) = stack.pop() {
        for &(i, j) in pairs {
            for (a, b) in [(i, j), (j, i)] {
                if a == v && !seen[b] {
                    seen[b] = true;
                    stack.push(b);
                }
            }
        }
    }
    seen.into_iter().all(|s| s)
}

fn adjacency(n: usize, pairs: &[(usize, usize)]) -> DMatrix<f64> {
    let mut a = DMatrix::zeros(n, n);
    for &(i, j) in pairs {
        a[(i, j)] = 1.0;
        a[(j, i)] = 1.0;
    }
    a
}

/// The reduced closed-loop matrix and disturbance matrix at incremental load conductances
/// `g` (S) and secondary gains (k, k_p), assembled by the FMU crate's equations.
pub fn closed_loop_at(
    d: &Design,
    a: &DMatrix<f64>,
    g: &DVector<f64>,
    k: f64,
    k_p: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let sec = SecondaryGains {
        k,
        k_p,
        a: a.clone(),
    };
    let sys = secondary_error_system(&d.microgrid, g, &gains(d), &sec);
    (sys.A, sys.E)
}

/// The reduced closed-loop matrix at load scaling `s` (every Y_Li times s) and secondary
/// gains (k, k_p).
pub fn closed_loop(
    d: &Design,
    a: &DMatrix<f64>,
    s: f64,
    k: f64,
    k_p: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    closed_loop_at(d, a, &(d.microgrid.load_conductance() * s), k, k_p)
}

/// The affine family `A(g, k, k_p)` of the module documentation, assembled once.
#[derive(Debug, Clone)]
pub struct Family {
    a00: DMatrix<f64>,
    ak: DMatrix<f64>,
    akp: DMatrix<f64>,
    /// The conductances (S) A₀₀ was assembled at.
    g0: DVector<f64>,
    /// C_ti (F).
    c_t: Vec<f64>,
    /// The disturbance matrix (independent of loads and gains).
    pub e: DMatrix<f64>,
}

impl Family {
    pub fn new(d: &Design, a: &DMatrix<f64>, g0: &DVector<f64>) -> Family {
        let (a00, e) = closed_loop_at(d, a, g0, 0.0, 0.0);
        let ak = closed_loop_at(d, a, g0, 1.0, 0.0).0 - &a00;
        let akp = closed_loop_at(d, a, g0, 0.0, 1.0).0 - &a00;
        Family {
            a00,
            ak,
            akp,
            g0: g0.clone(),
            c_t: d.microgrid.dgs.iter().map(|dg| dg.c_t).collect(),
            e,
        }
    }

    /// Number of DGs.
    pub fn n_dgs(&self) -> usize {
        self.c_t.len()
    }

    /// `A_K = k A_k + k_p A_kp`.
    pub fn gain_part(&self, k: f64, k_p: f64) -> DMatrix<f64> {
        &self.ak * k + &self.akp * k_p
    }

    /// `A(g, k, k_p)`.
    pub fn at(&self, g: &DVector<f64>, k: f64, k_p: f64) -> DMatrix<f64> {
        let mut m = &self.a00 + self.gain_part(k, k_p);
        for (i, c) in self.c_t.iter().enumerate() {
            m[(v_index(i), v_index(i))] -= (g[i] - self.g0[i]) / c;
        }
        m
    }
}

/// What the loads of the secondary certificate range over.
#[derive(Debug, Clone, PartialEq)]
pub enum Loads {
    /// Every Y_Li scaled by a common factor ([`BOXES`]); designs without a `robust` block.
    Scaling,
    /// The incremental-conductance box of the design's `robust` block and where it came
    /// from (`robust.certified_box` or `robust.envelope`).
    Envelope(LoadBox, &'static str),
}

/// The load model of a design (module documentation).
pub fn loads_of(d: &Design) -> Loads {
    let Some(r) = &d.robust else {
        return Loads::Scaling;
    };
    let (b, source) = match &r.certified_box {
        Some(b) => (b, "robust.certified_box"),
        None => (&r.envelope, "robust.envelope"),
    };
    // the nominal point the box shrinks around, kept inside the box
    let g_nom = d.microgrid.incremental_conductance();
    let g_nominal = (0..b.g_lo.len())
        .map(|i| g_nom[i].clamp(b.g_lo[i].min(b.g_hi[i]), b.g_hi[i].max(b.g_lo[i])))
        .collect();
    Loads::Envelope(
        LoadBox {
            g_lo: b.g_lo.clone(),
            g_hi: b.g_hi.clone(),
            g_nominal,
        },
        source,
    )
}

/// The nominal conductances (S) the step responses are computed at.
fn nominal_loads(d: &Design, loads: &Loads) -> DVector<f64> {
    match loads {
        Loads::Scaling => d.microgrid.load_conductance(),
        Loads::Envelope(b, _) => DVector::from_column_slice(&b.g_nominal),
    }
}

/// Corners of a conductance box: all up to [`ALL_CORNERS_UP_TO`] DGs, else both uniform
/// corners and [`RANDOM_CORNERS`] distinct random ones (a fixed seed).
pub fn corner_points(b: &LoadBox) -> Vec<DVector<f64>> {
    let n = b.len();
    if n <= ALL_CORNERS_UP_TO {
        return (0..1u64 << n).map(|c| b.corner(c)).collect();
    }
    let mut rng = crate::rng::SplitMix64::new(0x5EC0_4DA7 ^ n as u64);
    b.random_corners(RANDOM_CORNERS, &mut rng)
}

/// The conductances (S) at which every chosen pair must be stable with max Re λ ≤ −0.1 1/s.
pub fn check_loads(d: &Design, loads: &Loads) -> Vec<DVector<f64>> {
    match loads {
        Loads::Scaling => [0.5, 1.0, 1.5]
            .iter()
            .map(|s| d.microgrid.load_conductance() * *s)
            .collect(),
        Loads::Envelope(b, _) => {
            let mut pts = corner_points(b);
            pts.push(DVector::from_column_slice(&b.g_nominal));
            pts
        }
    }
}

/// Largest real part of the eigenvalues (1/s).
pub fn abscissa(a: &DMatrix<f64>) -> f64 {
    crate::linalg::max_real_eig(a)
}

/// Settling time (s) of the per-unit sharing spread after a uniform constant-current step
/// (see the module documentation); `f64::INFINITY` if not settled within the horizon.
pub fn sharing_settling_time(m: &Microgrid, a: &DMatrix<f64>, e: &DMatrix<f64>) -> f64 {
    let n = m.n_dgs();
    let rated = m.i_rated();
    let step = 0.1 * rated.mean();
    // the constant-current load enters the capacitor equation as −ΔĪ (the w_v column);
    // the three steps are the columns of W: every DG, the first DG, the last DG
    let mut w = DMatrix::zeros(e.ncols(), 3);
    for i in 0..n {
        w[(2 * i, 0)] = -step;
    }
    w[(0, 1)] = -step;
    w[(2 * (n - 1), 2)] = -step;
    let rhs = e * w;
    let Some(x_inf) = a.clone().lu().solve(&(-rhs)) else {
        return f64::INFINITY;
    };
    let Some(phi) = expm(&(a * DT)) else {
        return f64::INFINITY;
    };
    let spread = |x: &DMatrix<f64>, c: usize| {
        let ys = (0..n).map(|i| x[(it_index(i), c)] / rated[i]);
        let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
            (lo.min(y), hi.max(y))
        });
        hi - lo
    };
    let steps = (HORIZON / DT).round() as usize;
    let mut dev = -x_inf.clone();
    let dev0 = dev.amax();
    let mut next = dev.clone();
    let mut x = dev.clone();
    let mut last_out = 0usize;
    for k in 1..=steps {
        next.gemm(1.0, &phi, &dev, 0.0);
        std::mem::swap(&mut dev, &mut next);
        if !dev.iter().all(|v| v.is_finite()) {
            return f64::INFINITY;
        }
        x.copy_from(&x_inf);
        x += &dev;
        let mut margin = 0.0f64;
        for c in 0..3 {
            let volt = (0..n)
                .map(|i| dev[(v_index(i), c)].abs())
                .fold(0.0, f64::max);
            if spread(&x, c) > SHARE_TOL || volt > VOLT_TOL {
                last_out = k;
            }
            margin = margin.max(volt / VOLT_TOL).max(spread(&dev, c) / SHARE_TOL);
        }
        // early exit (module documentation): outputs at 10⁻³ of their tolerances and the
        // whole state deviation at 10⁻³ of its start
        if margin <= EXIT_FRACTION && dev.amax() <= EXIT_FRACTION * dev0 {
            break;
        }
    }
    if last_out == steps {
        f64::INFINITY
    } else {
        last_out as f64 * DT
    }
}

/// One candidate of the gain search.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub k: f64,
    pub k_p: f64,
    /// Sharing settling time of the nominal loop (s).
    pub settling: f64,
    /// Worst spectral abscissa over the check points (1/s).
    pub abscissa: f64,
}

/// The gain grid's axes in quarter decades: k = 10^{q/4}, q ∈ −4 … 16; k_p = 10^{q/4},
/// q ∈ −8 … 12, and q = −9 stands for k_p = 0.
const K_Q: (i32, i32) = (-4, 16);
const KP_Q: (i32, i32) = (-9, 12);

fn k_of(q: i32) -> f64 {
    10f64.powf(q as f64 / 4.0)
}

fn kp_of(q: i32) -> f64 {
    if q <= KP_Q.0 {
        0.0
    } else {
        10f64.powf(q as f64 / 4.0)
    }
}

/// max Re λ ≤ −MIN_DECAY (false for NaN).
fn decays(abscissa: f64) -> bool {
    abscissa <= -MIN_DECAY
}

/// Nominal evaluation of one pair: `None` when it is dropped (max Re λ above −MIN_DECAY
/// at the nominal point or at the first check point `first`, or not settled within the
/// horizon).
fn evaluate(
    m: &Microgrid,
    fam: &Family,
    nominal: &DVector<f64>,
    first: &DVector<f64>,
    k: f64,
    k_p: f64,
) -> Option<f64> {
    if !decays(abscissa(&fam.at(first, k, k_p))) {
        return None;
    }
    let a = fam.at(nominal, k, k_p);
    if !decays(abscissa(&a)) {
        return None;
    }
    let s = sharing_settling_time(m, &a, &fam.e);
    s.is_finite().then_some(s)
}

/// The check points of the gain choice, evaluated lazily per pair.
struct Checker<'a> {
    fam: &'a Family,
    points: Vec<DVector<f64>>,
    /// The order the points are tried in: a point that refuted a pair moves to the front.
    order: Vec<usize>,
    /// Per pair (grid indices): the worst max Re λ over the points (1/s), or the first
    /// value above −MIN_DECAY found.
    cache: HashMap<(i32, i32), f64>,
}

impl<'a> Checker<'a> {
    fn new(fam: &'a Family, points: Vec<DVector<f64>>) -> Self {
        let order = (0..points.len()).collect();
        Checker {
            fam,
            points,
            order,
            cache: HashMap::new(),
        }
    }

    /// Max Re λ of pair q over the points, four points at a time on the cores, stopping at
    /// the first batch that has one above −MIN_DECAY (NaN counts as +∞).
    fn worst(&mut self, q: (i32, i32)) -> f64 {
        if let Some(&w) = self.cache.get(&q) {
            return w;
        }
        let (k, k_p) = (k_of(q.0), kp_of(q.1));
        let mut worst = f64::NEG_INFINITY;
        let order = self.order.clone();
        for batch in order.chunks(4) {
            let values =
                crate::par::map(batch, |&i| abscissa(&self.fam.at(&self.points[i], k, k_p)));
            let bad = batch
                .iter()
                .zip(&values)
                .find(|(_, &x)| !decays(x))
                .map(|(&i, _)| i);
            for x in values {
                worst = if x.is_nan() {
                    f64::INFINITY
                } else {
                    worst.max(x)
                };
            }
            if let Some(i) = bad {
                self.order.retain(|&j| j != i);
                self.order.insert(0, i);
                break;
            }
        }
        self.cache.insert(q, worst);
        worst
    }

    fn admissible(&self, q: &(i32, i32)) -> bool {
        self.cache.get(q).is_some_and(|&w| w <= -MIN_DECAY)
    }
}

/// The selection rule of the module documentation over the evaluated pairs, checking the
/// points lazily.
fn select(
    evaluated: &HashMap<(i32, i32), Option<f64>>,
    checker: &mut Checker,
) -> Option<((i32, i32), Candidate)> {
    let mut ok: Vec<((i32, i32), f64)> = evaluated
        .iter()
        .filter_map(|(&q, s)| s.map(|s| (q, s)))
        .collect();
    ok.sort_by(|x, y| x.1.total_cmp(&y.1).then(x.0.cmp(&y.0)));
    let mut check = |q: (i32, i32)| checker.worst(q);
    // the fastest admissible pair fixes the window
    let mut best = None;
    for &(q, s) in &ok {
        if check(q) <= -MIN_DECAY {
            best = Some(s);
            break;
        }
    }
    let best = best?;
    let limit = (best * 1.05).max(best + DT);
    let mut window: Vec<((i32, i32), f64)> = ok.into_iter().filter(|&(_, s)| s <= limit).collect();
    window.sort_by_key(|&(q, _)| q);
    for (q, s) in window {
        let w = check(q);
        if w <= -MIN_DECAY {
            return Some((
                q,
                Candidate {
                    k: k_of(q.0),
                    k_p: kp_of(q.1),
                    settling: s,
                    abscissa: w,
                },
            ));
        }
    }
    None
}

/// Search the gain grid coarse to fine (module documentation) and return the chosen pair.
pub fn choose_gains(d: &Design, fam: &Family, loads: &Loads) -> Option<Candidate> {
    let m = &d.microgrid;
    let nominal = nominal_loads(d, loads);
    let points = check_loads(d, loads);
    let mut evaluated: HashMap<(i32, i32), Option<f64>> = HashMap::new();
    let first = points[0].clone();
    let mut checker = Checker::new(fam, points);
    let run = |pairs: Vec<(i32, i32)>, evaluated: &mut HashMap<(i32, i32), Option<f64>>| {
        let values = crate::par::map(&pairs, |&(qk, qp)| {
            evaluate(m, fam, &nominal, &first, k_of(qk), kp_of(qp))
        });
        evaluated.extend(pairs.into_iter().zip(values));
    };
    // half decades (k_p = 0 included)
    let coarse: Vec<(i32, i32)> = (K_Q.0..=K_Q.1)
        .step_by(2)
        .flat_map(|qk| {
            std::iter::once(KP_Q.0)
                .chain((KP_Q.0 + 1..=KP_Q.1).step_by(2))
                .map(move |qp| (qk, qp))
        })
        .collect();
    run(coarse, &mut evaluated);
    let mut chosen = select(&evaluated, &mut checker);
    if chosen.is_none() {
        // nothing admissible on the coarse grid: the whole quarter-decade grid
        let rest: Vec<(i32, i32)> = (K_Q.0..=K_Q.1)
            .flat_map(|qk| (KP_Q.0..=KP_Q.1).map(move |qp| (qk, qp)))
            .filter(|q| !evaluated.contains_key(q))
            .collect();
        run(rest, &mut evaluated);
        chosen = select(&evaluated, &mut checker);
    }
    // refine: the quarter-decade neighbours of the fastest and of the chosen pair
    for _ in 0..20 {
        let Some((q, _)) = &chosen else { break };
        let fastest = evaluated
            .iter()
            .filter(|(q, s)| s.is_some() && checker.admissible(q))
            .min_by(|x, y| x.1.unwrap().total_cmp(&y.1.unwrap()).then(x.0.cmp(y.0)))
            .map(|(q, _)| *q);
        let mut fresh = Vec::new();
        for c in std::iter::once(*q).chain(fastest) {
            for dk in -1..=1 {
                for dp in -1..=1 {
                    let n = (c.0 + dk, c.1 + dp);
                    let inside = (K_Q.0..=K_Q.1).contains(&n.0) && (KP_Q.0..=KP_Q.1).contains(&n.1);
                    if inside && !evaluated.contains_key(&n) && !fresh.contains(&n) {
                        fresh.push(n);
                    }
                }
            }
        }
        if fresh.is_empty() {
            break;
        }
        run(fresh, &mut evaluated);
        chosen = select(&evaluated, &mut checker);
    }
    chosen.map(|(_, c)| c)
}

/// Spectral abscissa on a grid of the widest box: (max over the grid, grid size).
pub fn eigenvalue_grid(d: &Design, fam: &Family, k: f64, k_p: f64) -> (f64, usize) {
    let y = d.microgrid.load_conductance();
    let ((s0, s1), (g0, g1)) = BOXES[0];
    let pts = 7;
    let mut worst = f64::NEG_INFINITY;
    for i in 0..pts {
        let s = s0 + (s1 - s0) * i as f64 / (pts - 1) as f64;
        for j in 0..pts {
            let g = g0 * (g1 / g0).powf(j as f64 / (pts - 1) as f64);
            worst = worst.max(abscissa(&fam.at(&(&y * s), g * k, g * k_p)));
        }
    }
    (worst, pts * pts)
}

/// The primary loop's slowest mode (secondary off), for comparison.
pub fn primary_abscissa(d: &Design) -> f64 {
    let m = &d.microgrid;
    abscissa(&error_system_with_loads(m, &m.load_conductance(), &gains(d)).A)
}

/// Choose the secondary gains for a design and certify them: the design's `secondary`
/// block (DESIGN-FORMAT.md), `{ "k", "k_p", "links", "settling_s", "certificate": {…} }`.
pub fn design(d: &Design) -> Result<Secondary, DesignError> {
    let m = &d.microgrid;
    let n = m.n_dgs();
    if n < 2 {
        return Err(DesignError::Settings(
            "the secondary layer needs at least two DGs".into(),
        ));
    }
    let pairs = graph(d);
    let a = adjacency(n, &pairs);
    let loads = loads_of(d);
    let fam = Family::new(d, &a, &nominal_loads(d, &loads));
    let chosen = choose_gains(d, &fam, &loads).ok_or(DesignError::Infeasible {
        stage: "secondary gains",
        reason: match &loads {
            Loads::Scaling => {
                "no (k, k_p) on the grid is stable at load scalings 0.5, 1, 1.5 and settles".into()
            }
            Loads::Envelope(..) => {
                "no (k, k_p) on the grid is stable at the corners of the load envelope and settles"
                    .into()
            }
        },
    })?;
    let links: Vec<[String; 2]> = pairs
        .iter()
        .map(|&(i, j)| [m.dgs[i].id.clone(), m.dgs[j].id.clone()])
        .collect();
    let nominal = abscissa(&fam.at(&nominal_loads(d, &loads), chosen.k, chosen.k_p));
    let certificate = match &loads {
        Loads::Scaling => scaling_certificate(d, &fam, &chosen, nominal),
        Loads::Envelope(b, source) => envelope_certificate(d, &fam, &chosen, nominal, b, source),
    };
    Ok(Secondary {
        k: chosen.k,
        k_p: chosen.k_p,
        links,
        settling_s: Some(chosen.settling),
        certificate,
        extra: Default::default(),
    })
}

/// The `secondary.certificate` block of a design without a `robust` block.
fn scaling_certificate(
    d: &Design,
    fam: &Family,
    chosen: &Candidate,
    nominal: f64,
) -> SecondaryCertificate {
    let mut boxes = Vec::new();
    let mut certified = None;
    for &(ls, gs) in &BOXES {
        let c = certify_box(d, fam, chosen.k, chosen.k_p, ls, gs);
        let holds = c.holds;
        boxes.push(c);
        if holds {
            certified = boxes.last().cloned();
            break;
        }
    }
    let (grid_max, grid_points) = eigenvalue_grid(d, fam, chosen.k, chosen.k_p);
    let box_block = |c: &BoxCertificate| ScaleBoxCertificate {
        load_scale: [c.load_scale.0, c.load_scale.1],
        gain_scale: [c.gain_scale.0, c.gain_scale.1],
        holds: c.holds,
        p_min_eig: finite(c.p_min_eig),
        lmi_min_eig: finite(c.lmi_min_eig),
        decay_rate: finite(c.decay_rate),
        solver_seconds: c.solver_seconds,
        status: c.status.to_string(),
        extra: Default::default(),
    };
    SecondaryCertificate {
        method: Some("common quadratic Lyapunov matrix over the 4 vertices of a load-scale x gain-scale box (Clarabel LMI, Cholesky re-check), reduced by the conserved sum of z".into()),
        holds: certified.is_some(),
        certified_box: certified.as_ref().map(box_block),
        tried: boxes.iter().map(box_block).collect(),
        max_real_eig: Some(nominal),
        grid_max_real_eig: Some(grid_max),
        grid_points: Some(grid_points as u64),
        grid_box: Some(ScaleBox {
            load_scale: [BOXES[0].0 .0, BOXES[0].0 .1],
            gain_scale: [BOXES[0].1 .0, BOXES[0].1 .1],
            extra: Default::default(),
        }),
        primary_max_real_eig: Some(primary_abscissa(d)),
        extra: Default::default(),
    }
}

/// A conductance box as JSON `{ "g_lo": […], "g_hi": […] }` (S).
fn box_json(b: &LoadBox) -> serde_json::Value {
    serde_json::json!({ "g_lo": b.g_lo, "g_hi": b.g_hi })
}

/// The `secondary.certificate` block of a design with a `robust` block (module
/// documentation; the fields beyond DESIGN-FORMAT.md's are in docs/contract-extensions.md).
fn envelope_certificate(
    d: &Design,
    fam: &Family,
    chosen: &Candidate,
    nominal: f64,
    lbox: &LoadBox,
    source: &str,
) -> SecondaryCertificate {
    let (k, k_p) = (chosen.k, chosen.k_p);
    let (tried, recorded) = certify_envelope_with_fallback(fam, lbox, k, k_p);
    let rec = recorded.map(|i| &tried[i]);
    let whole = rec.is_some_and(|c| c.fraction >= 1.0);
    let attempt = |c: &EnvelopeCertificate| {
        let mut extra = serde_json::Map::new();
        extra.insert("fraction".into(), c.fraction.into());
        extra.insert("envelope".into(), box_json(&c.lbox));
        extra.insert("d".into(), serde_json::json!(c.d));
        extra.insert(
            "sampled_norm".into(),
            serde_json::json!(finite(c.sampled_norm)),
        );
        ScaleBoxCertificate {
            load_scale: [1.0, 1.0],
            gain_scale: [c.gain_scale.0, c.gain_scale.1],
            holds: c.holds,
            p_min_eig: c.check.and_then(|x| finite(x.p_min_eig)),
            lmi_min_eig: c.check.and_then(|x| finite(x.lmi_min_eig)),
            decay_rate: None,
            solver_seconds: 0.0,
            status: c.status.to_string(),
            extra,
        }
    };
    // the a-posteriori check: corners of the recorded (or the whole) box × the interval's ends
    let (check_box, ends) = match rec {
        Some(c) => (c.lbox.clone(), c.gain_scale),
        None => (lbox.clone(), (1.0, 1.0)),
    };
    let mut pts = corner_points(&check_box);
    pts.push(DVector::from_column_slice(&check_box.g_nominal));
    let thetas = if ends.0 == ends.1 {
        vec![ends.0]
    } else {
        vec![ends.0, ends.1]
    };
    let grid: Vec<(DVector<f64>, f64)> = pts
        .iter()
        .flat_map(|g| thetas.iter().map(move |&t| (g.clone(), t)))
        .collect();
    let grid_max = crate::par::map(&grid, |(g, t)| abscissa(&fam.at(g, t * k, t * k_p)))
        .into_iter()
        .fold(f64::NEG_INFINITY, |w, x| {
            if x.is_nan() {
                f64::INFINITY
            } else {
                w.max(x)
            }
        });
    let mut extra = serde_json::Map::new();
    let mut env = box_json(lbox);
    env["source"] = source.into();
    extra.insert("envelope".into(), env);
    extra.insert("fraction".into(), rec.map_or(0.0, |c| c.fraction).into());
    if let Some(c) = rec {
        extra.insert("d".into(), serde_json::json!(c.d));
    }
    extra.insert(
        "grid_method".into(),
        format!(
            "{} corners of the {} box (plus its nominal point) at gain scales {:?}",
            pts.len() - 1,
            if whole {
                "certified"
            } else if rec.is_some() {
                "shrunk"
            } else {
                "requested"
            },
            thetas
        )
        .into(),
    );
    SecondaryCertificate {
        method: Some("D-scaled norm-bound robust stability over the incremental-conductance box x a gain-scale interval (Riccati inequality, Cholesky re-check), reduced by the conserved sum of z".into()),
        holds: whole,
        certified_box: rec.map(attempt),
        tried: tried.iter().map(attempt).collect(),
        max_real_eig: Some(nominal),
        grid_max_real_eig: finite(grid_max),
        grid_points: Some(grid.len() as u64),
        grid_box: None,
        primary_max_real_eig: Some(primary_abscissa(d)),
        extra,
    }
}

/// A figure that may be undefined (NaN when no Lyapunov matrix was found): `null` then.
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

#[cfg(test)]
mod tests;
