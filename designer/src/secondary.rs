//! Gains and stability certificate of the secondary sharing layer.
//!
//! Uses: `error`, `lmi` (and the FMU crate's model equations and matrix exponential).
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
//! With every other layer on and no constant-power load the closed loop is LTI; in error
//! coordinates it is `dcmg_fmu::model::equations::secondary_error_system`, the paper's
//! error system (Eqs. (27)–(33)) extended by z and restricted to Σ z_i = 0 through the
//! Helmert basis Q of 1^⊥ (Σ z_i is conserved because 1ᵀΛ = 0; its zero eigenvalue only
//! shifts the mean reference and starts at 0, so it is removed, not certified). Its state
//! is `x = [x̃ (3N + L), ζ (N − 1)]` and its matrix is
//!
//! ```text
//!   A(s, g) = A₀ + s A_Y + g A_K
//! ```
//!
//! affine in the load scaling s (every Y_Li = s · Y_Li of the design; Ī_L and the
//! disturbances do not enter A) and in a common scaling g of the two secondary gains
//! (k, k_p) → (g k, g k_p): Y_L enters only the diagonal entries −Y_Li / C_ti, and k, k_p
//! enter linearly (the equations' doc comment). Hence for a box
//! `s ∈ [s₋, s₊]`, `g ∈ [g₋, g₊]`, A(s, g) is a convex combination of the four vertex
//! matrices A_v.
//!
//! # Certificate: a common quadratic Lyapunov function over the box
//!
//! Find P = Pᵀ with
//!
//! ```text
//!   P ⪰ I,     A_vᵀ P + P A_v ⪯ −ε I     for the four vertices v
//! ```
//!
//! The first candidate is the Lyapunov matrix of the box's centre (AcᵀP + PAc = −I, by
//! [`crate::linalg::riccati`] with R = 0), which often already satisfies the vertex
//! inequalities; otherwise, for at most 30 states, the LMI is solved on Clarabel
//! ([`crate::lmi`], ε = 10⁻⁶ · scale, minimising tr P). By convexity,
//! `A(s,g)ᵀ P + P A(s,g) ≺ 0` on the whole box, so V = xᵀPx proves exponential stability
//! of every load scaling and gain scaling in the box — even when they vary in time
//! (quadratic stability). The solver only proposes P: the certificate **holds** only when
//! Cholesky factorisations of P and of every −(A_vᵀP + PA_v) succeed in floating point
//! after the solve. The state is first scaled, x = D x̂ with D diagonal (voltage, current,
//! integrator and z states of very different magnitude), which keeps the LMI well
//! conditioned; stability is invariant under the similarity D⁻¹AD. A guaranteed decay rate
//! of the Lyapunov function follows: `σ = min_v λmin(−(A_vᵀP + PA_v)) / (2 λmax(P))`.
//!
//! Boxes are tried from wide to narrow ([`BOXES`]); the first whose LMI certifies is
//! recorded. Independently, the spectral abscissa max Re λ(A(s, g)) is evaluated on a
//! grid of the widest box (a check, not a proof).
//!
//! # Choosing k and k_p
//!
//! A grid of k ∈ 10^{−1 … 4} and k_p ∈ {0} ∪ 10^{−2 … 3} (quarter decades). For each pair,
//! the loop must be Hurwitz at the load scalings 0.5, 1 and 1.5; then the nominal loop's
//! response to a uniform constant-current step ΔĪ_i = 0.1 · mean(I_rated) at every DG
//! (entering as −ΔĪ_i in the capacitor equations, i.e. through w_v) is computed exactly
//! (x(t) = x∞ + e^{At}(x(0) − x∞), x(0) = 0, steps of 20 ms by one matrix exponential),
//! and its settling time is the last instant at which the per-unit spread
//! max_i Ĩ_ti/I_rated,i − min_i Ĩ_ti/I_rated,i exceeds 10⁻⁴ or a voltage is more than 1 mV
//! from its new equilibrium (30 s horizon); the worst of three steps (every DG, the first
//! DG only, the last DG only) counts. Pairs whose slowest mode is slower than −0.1 1/s at
//! any of the three load scalings are rejected (a slow mode a step does not excite could
//! otherwise pass). The pair with the shortest settling time is chosen; pairs
//! within 5 % (or 20 ms) of it are ranked by smaller gains (k, then k_p), so no gain is
//! larger than the settling time needs.

use crate::lmi::{Lmi, MatExpr};
use crate::DesignError;
use dcmg_fmu::design::{Design, ScaleBox, ScaleBoxCertificate, Secondary, SecondaryCertificate};
use dcmg_fmu::microgrid::Microgrid;
use dcmg_fmu::model::equations::{
    error_system_with_loads, it_index, secondary_error_system, Gains,
};
use dcmg_fmu::model::expm::expm;
use dcmg_fmu::model::SecondaryGains;
use nalgebra::{DMatrix, DVector};

/// Load-scale × gain-scale boxes tried by the certificate, widest first:
/// `((s₋, s₊), (g₋, g₊))`.
pub const BOXES: [((f64, f64), (f64, f64)); 4] = [
    ((0.5, 2.0), (0.5, 2.0)),
    ((0.5, 1.5), (0.5, 1.5)),
    ((0.75, 1.25), (0.75, 1.25)),
    ((0.9, 1.1), (0.9, 1.1)),
];

/// Sharing tolerance (pu) of the gain choice's step response.
const SHARE_TOL: f64 = 1e-4;
/// Voltage tolerance (V) of the gain choice's step response (distance to the new equilibrium).
const VOLT_TOL: f64 = 1e-3;
/// Every chosen loop must have max Re λ ≤ −MIN_DECAY at the load scalings 0.5, 1, 1.5, so
/// that no slow mode hides from the step responses.
const MIN_DECAY: f64 = 0.1;
/// Horizon (s) and step (s) of the gain choice's step response.
const HORIZON: f64 = 30.0;
const DT: f64 = 0.02;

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

/// The reduced closed-loop matrix at load scaling `s` and secondary gains (k, k_p).
pub fn closed_loop(
    d: &Design,
    a: &DMatrix<f64>,
    s: f64,
    k: f64,
    k_p: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let m = &d.microgrid;
    let y: DVector<f64> = m.load_conductance() * s;
    let sec = SecondaryGains {
        k,
        k_p,
        a: a.clone(),
    };
    let sys = secondary_error_system(m, &y, &gains(d), &sec);
    (sys.A, sys.E)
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
    // the constant-current load enters the capacitor equation as −ΔĪ (the w_v column)
    let mut worst = 0.0f64;
    for pattern in 0..3 {
        let mut w = DVector::zeros(e.ncols());
        for i in 0..n {
            let on = match pattern {
                0 => true,
                1 => i == 0,
                _ => i == n - 1,
            };
            if on {
                w[2 * i] = -step;
            }
        }
        worst = worst.max(settling_of_step(m, a, e, &w));
    }
    worst
}

fn settling_of_step(m: &Microgrid, a: &DMatrix<f64>, e: &DMatrix<f64>, w: &DVector<f64>) -> f64 {
    let n = m.n_dgs();
    let rated = m.i_rated();
    let rhs = e * w;
    let Some(x_inf) = a.clone().lu().solve(&(-rhs)) else {
        return f64::INFINITY;
    };
    let Some(phi) = expm(&(a * DT)) else {
        return f64::INFINITY;
    };
    let spread = |x: &DVector<f64>| {
        let ys = (0..n).map(|i| x[it_index(i)] / rated[i]);
        let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
            (lo.min(y), hi.max(y))
        });
        hi - lo
    };
    let steps = (HORIZON / DT).round() as usize;
    let mut dev = -x_inf.clone();
    let mut last_out = 0usize;
    for k in 1..=steps {
        dev = &phi * dev;
        if !dev.iter().all(|v| v.is_finite()) {
            return f64::INFINITY;
        }
        let volt = (0..n).map(|i| dev[3 * i].abs()).fold(0.0, f64::max);
        if spread(&(&x_inf + &dev)) > SHARE_TOL || volt > VOLT_TOL {
            last_out = k;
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
    /// Worst spectral abscissa over the load scalings 0.5, 1, 1.5 (1/s).
    pub abscissa: f64,
}

/// Search the gain grid (module documentation) and return the chosen pair.
pub fn choose_gains(d: &Design, a: &DMatrix<f64>) -> Option<Candidate> {
    let decades = |lo: i32, hi: i32| -> Vec<f64> {
        (4 * lo..=4 * hi)
            .map(|q| 10f64.powf(q as f64 / 4.0))
            .collect()
    };
    let ks = decades(-1, 4);
    let mut kps = vec![0.0];
    kps.extend(decades(-2, 3));
    let mut found: Vec<Candidate> = Vec::new();
    for &k in &ks {
        for &k_p in &kps {
            let worst = [0.5, 1.0, 1.5]
                .iter()
                .map(|&s| abscissa(&closed_loop(d, a, s, k, k_p).0))
                .fold(f64::NEG_INFINITY, f64::max);
            if worst > -MIN_DECAY || !worst.is_finite() {
                continue;
            }
            let (am, em) = closed_loop(d, a, 1.0, k, k_p);
            let settling = sharing_settling_time(&d.microgrid, &am, &em);
            if settling.is_finite() {
                found.push(Candidate {
                    k,
                    k_p,
                    settling,
                    abscissa: worst,
                });
            }
        }
    }
    let best = found
        .iter()
        .map(|c| c.settling)
        .fold(f64::INFINITY, f64::min);
    found
        .into_iter()
        .filter(|c| c.settling <= (best * 1.05).max(best + DT))
        .min_by(|x, y| {
            (x.k, x.k_p)
                .partial_cmp(&(y.k, y.k_p))
                .unwrap_or(std::cmp::Ordering::Equal)
        })
}

/// The outcome of the common-Lyapunov certificate on one box.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxCertificate {
    pub load_scale: (f64, f64),
    pub gain_scale: (f64, f64),
    pub holds: bool,
    /// λmin(P̂) of the scaled Lyapunov matrix.
    pub p_min_eig: f64,
    /// min over vertices of λmin(−(Âᵀ P̂ + P̂ Â)).
    pub lmi_min_eig: f64,
    /// Guaranteed decay rate of V = x̂ᵀ P̂ x̂ (1/s), see the module documentation.
    pub decay_rate: f64,
    pub solver_seconds: f64,
    pub status: String,
}

/// Diagonal state scaling D (x = D x̂): the reciprocal row norms of the nominal matrix,
/// so that every row of D⁻¹AD has comparable size.
fn scaling(a: &DMatrix<f64>) -> DVector<f64> {
    let n = a.nrows();
    let mut d = DVector::from_element(n, 1.0);
    // a few sweeps of symmetric (row/column) balancing in the 2-norm
    for _ in 0..10 {
        let scaled = DMatrix::from_fn(n, n, |i, j| a[(i, j)] * d[j] / d[i]);
        for i in 0..n {
            let r: f64 = (0..n)
                .filter(|&j| j != i)
                .map(|j| scaled[(i, j)].powi(2))
                .sum::<f64>()
                .sqrt();
            let c: f64 = (0..n)
                .filter(|&j| j != i)
                .map(|j| scaled[(j, i)].powi(2))
                .sum::<f64>()
                .sqrt();
            if r > 0.0 && c > 0.0 {
                d[i] *= (r / c).sqrt();
            }
        }
    }
    d
}

/// Try to certify the box with a common Lyapunov matrix.
pub fn certify_box(
    d: &Design,
    a: &DMatrix<f64>,
    k: f64,
    k_p: f64,
    load_scale: (f64, f64),
    gain_scale: (f64, f64),
) -> BoxCertificate {
    let nominal = closed_loop(d, a, 1.0, k, k_p).0;
    let dscale = scaling(&nominal);
    let n = nominal.nrows();
    let vertices: Vec<DMatrix<f64>> = [load_scale.0, load_scale.1]
        .iter()
        .flat_map(|&s| {
            [gain_scale.0, gain_scale.1]
                .into_iter()
                .map(move |g| (s, g))
        })
        .map(|(s, g)| {
            let m = closed_loop(d, a, s, g * k, g * k_p).0;
            DMatrix::from_fn(n, n, |i, j| m[(i, j)] * dscale[j] / dscale[i])
        })
        .collect();
    let fail = |status: String, secs: f64| BoxCertificate {
        load_scale,
        gain_scale,
        holds: false,
        p_min_eig: f64::NAN,
        lmi_min_eig: f64::NAN,
        decay_rate: f64::NAN,
        solver_seconds: secs,
        status,
    };
    if vertices.iter().any(|v| abscissa(v) >= 0.0) {
        return fail("a vertex is not Hurwitz".into(), 0.0);
    }
    // First candidate: the Lyapunov matrix of the box's centre, AcᵀP + PAc = −I (cheap);
    // it is a proof for the whole box if the vertex checks pass. Otherwise the LMI.
    let centre = {
        let s = 0.5 * (load_scale.0 + load_scale.1);
        let g = 0.5 * (gain_scale.0 + gain_scale.1);
        let m = closed_loop(d, a, s, g * k, g * k_p).0;
        DMatrix::from_fn(n, n, |i, j| m[(i, j)] * dscale[j] / dscale[i])
    };
    if let Some(p0) =
        crate::linalg::riccati(&centre, &DMatrix::zeros(n, n), &DMatrix::identity(n, n))
    {
        let c = check(
            &vertices,
            &p0,
            load_scale,
            gain_scale,
            0.0,
            "centre Lyapunov".into(),
        );
        if c.holds || n > MAX_LMI_STATES {
            return c;
        }
    } else if n > MAX_LMI_STATES {
        return fail("centre Lyapunov equation failed".into(), 0.0);
    }
    let scale = vertices.iter().map(|v| v.amax()).fold(0.0, f64::max);
    let eps = 1e-6 * scale;
    let mut lmi = Lmi::new();
    let p = lmi.symmetric(n);
    let id = DMatrix::<f64>::identity(n, n);
    lmi.psd(p.add(&MatExpr::from_const(&(-&id))));
    for v in &vertices {
        let pa = MatExpr::right_mul(&p, v);
        let lyap = pa
            .transpose()
            .add(&pa)
            .add(&MatExpr::from_const(&(&id * eps)));
        lmi.psd(lyap.scale(-1.0));
    }
    // keep P as small as possible (well conditioned)
    let mut tr = crate::lmi::Affine::constant(0.0);
    for i in 0..n {
        tr = tr.add(p.get(i, i));
    }
    lmi.minimize(&tr, 1.0 / n as f64);
    let sol = match lmi.solve(1e-8, 200) {
        Ok(s) => s,
        Err(e) => return fail(e, 0.0),
    };
    let pv = p.eval(&sol.x);
    check(
        &vertices,
        &pv,
        load_scale,
        gain_scale,
        sol.seconds,
        format!("LMI {:?}", sol.status),
    )
}

/// Largest state dimension for which the vertex LMI is attempted (Clarabel's SDP cost
/// grows quickly; above it only the centre Lyapunov matrix is tried).
const MAX_LMI_STATES: usize = 30;

/// Cholesky checks of a proposed Lyapunov matrix at every vertex.
fn check(
    vertices: &[DMatrix<f64>],
    pv: &DMatrix<f64>,
    load_scale: (f64, f64),
    gain_scale: (f64, f64),
    solver_seconds: f64,
    status: String,
) -> BoxCertificate {
    let pv = (pv + pv.transpose()) * 0.5;
    let p_min = crate::linalg::min_eig(&pv);
    let p_max = pv.symmetric_eigenvalues().max();
    let mut lmi_min = f64::INFINITY;
    let mut holds = crate::linalg::is_positive_definite(&pv);
    for v in vertices {
        let neg = -(v.transpose() * &pv + &pv * v);
        lmi_min = lmi_min.min(crate::linalg::min_eig(&neg));
        holds &= crate::linalg::is_positive_definite(&neg);
    }
    holds &= lmi_min > 0.0 && p_min > 0.0;
    BoxCertificate {
        load_scale,
        gain_scale,
        holds,
        p_min_eig: p_min,
        lmi_min_eig: lmi_min,
        decay_rate: lmi_min / (2.0 * p_max),
        solver_seconds,
        status,
    }
}

/// Spectral abscissa on a grid of the widest box: (max over the grid, grid size).
pub fn eigenvalue_grid(d: &Design, a: &DMatrix<f64>, k: f64, k_p: f64) -> (f64, usize) {
    let ((s0, s1), (g0, g1)) = BOXES[0];
    let pts = 7;
    let mut worst = f64::NEG_INFINITY;
    for i in 0..pts {
        let s = s0 + (s1 - s0) * i as f64 / (pts - 1) as f64;
        for j in 0..pts {
            let g = g0 * (g1 / g0).powf(j as f64 / (pts - 1) as f64);
            worst = worst.max(abscissa(&closed_loop(d, a, s, g * k, g * k_p).0));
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
    let chosen = choose_gains(d, &a).ok_or(DesignError::Infeasible {
        stage: "secondary gains",
        reason: "no (k, k_p) on the grid is stable at load scalings 0.5, 1, 1.5 and settles".into(),
    })?;
    let mut boxes = Vec::new();
    let mut certified = None;
    for &(ls, gs) in &BOXES {
        let c = certify_box(d, &a, chosen.k, chosen.k_p, ls, gs);
        let holds = c.holds;
        boxes.push(c);
        if holds {
            certified = boxes.last().cloned();
            break;
        }
    }
    let (grid_max, grid_points) = eigenvalue_grid(d, &a, chosen.k, chosen.k_p);
    let nominal = abscissa(&closed_loop(d, &a, 1.0, chosen.k, chosen.k_p).0);
    let box_block = |c: &BoxCertificate| ScaleBoxCertificate {
        load_scale: [c.load_scale.0, c.load_scale.1],
        gain_scale: [c.gain_scale.0, c.gain_scale.1],
        holds: c.holds,
        p_min_eig: finite(c.p_min_eig),
        lmi_min_eig: finite(c.lmi_min_eig),
        decay_rate: finite(c.decay_rate),
        solver_seconds: c.solver_seconds,
        status: c.status.clone(),
        extra: Default::default(),
    };
    let links: Vec<[String; 2]> = pairs
        .iter()
        .map(|&(i, j)| [m.dgs[i].id.clone(), m.dgs[j].id.clone()])
        .collect();
    Ok(Secondary {
        k: chosen.k,
        k_p: chosen.k_p,
        links,
        settling_s: Some(chosen.settling),
        certificate: SecondaryCertificate {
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
        },
        extra: Default::default(),
    })
}

/// A figure that may be undefined (NaN when no Lyapunov matrix was found): `null` then.
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dcmg_fmu::model::equations::helmert_basis;

    fn local_design() -> Design {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-4dg.json");
        let m = Microgrid::from_path(&path).unwrap();
        crate::baseline::local_only(&m, &Default::default()).unwrap()
    }

    /// A(s, g) is affine in (s, g): the midpoint matrix is the mean of the vertices, which is
    /// what lets the vertex LMI cover the whole box.
    #[test]
    fn closed_loop_is_affine_in_load_and_gain_scale() {
        let d = local_design();
        let a = adjacency(d.microgrid.n_dgs(), &graph(&d));
        let (k, kp) = (3.0, 0.7);
        let mid = closed_loop(&d, &a, 1.0, 1.25 * k, 1.25 * kp).0;
        let mut mean = DMatrix::zeros(mid.nrows(), mid.ncols());
        for s in [0.5, 1.5] {
            for g in [0.5, 2.0] {
                mean += closed_loop(&d, &a, s, g * k, g * kp).0 * 0.25;
            }
        }
        assert!((mid - mean).amax() < 1e-9);
        assert_eq!(helmert_basis(4).ncols(), 3);
    }

    /// The certificate's claim re-checked independently: the box certified for the chosen
    /// gains has Hurwitz matrices at random interior points.
    #[test]
    fn chosen_gains_are_certified_and_interior_points_are_stable() {
        let d = local_design();
        let block = design(&d).unwrap();
        let (k, kp) = (block.k, block.k_p);
        let cert = &block.certificate;
        assert!(cert.holds, "{cert:?}");
        let b = cert.certified_box.as_ref().unwrap();
        let (s, g) = (b.load_scale, b.gain_scale);
        let a = adjacency(d.microgrid.n_dgs(), &graph(&d));
        for t in [0.13, 0.5, 0.91] {
            let ss = s[0] + t * (s[1] - s[0]);
            let gg = g[0] + (1.0 - t) * (g[1] - g[0]);
            assert!(abscissa(&closed_loop(&d, &a, ss, gg * k, gg * kp).0) < 0.0);
        }
        assert!(block.settling_s.unwrap() < 30.0);
    }
}
