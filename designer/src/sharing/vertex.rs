//! The sharing loop certified over a load scaling (designs without a `robust` block).
//!
//! Uses: [`super::family`], `lmi` (Clarabel), `linalg`. Used by [`super::block`].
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
//! [`crate::linalg::lyapunov`]: the sign iteration on Ac alone, of order n; the
//! Hamiltonian's of [`crate::linalg::riccati`] with R = 0 is of order 2n and, when it has
//! not converged in 12 steps, pays an eigen-decomposition of order 2n to rule out an
//! imaginary-axis eigenvalue, which a Hurwitz Ac cannot have), which often already
//! satisfies the vertex inequalities; otherwise, for at most 30 states, the LMI is solved
//! on Clarabel ([`crate::lmi`], ε = 10⁻⁶ · scale, minimising tr P). By convexity,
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

use super::family::{abscissa, Family};
use crate::lmi::{Lmi, MatExpr};
use dcmg_fmu::design::Design;
use nalgebra::{DMatrix, DVector};

/// The nominal point alone: what a design without a `robust` block is certified for (its
/// primary loop's certificate is about its nominal loads), the requirement of the search.
pub const NOMINAL: ((f64, f64), (f64, f64)) = ((1.0, 1.0), (1.0, 1.0));

/// Load-scale × gain-scale boxes tried by the load-scaling certificate, widest first:
/// `((s₋, s₊), (θ₋, θ₊))`.
pub const BOXES: [((f64, f64), (f64, f64)); 4] = [
    ((0.5, 2.0), (0.5, 2.0)),
    ((0.5, 1.5), (0.5, 1.5)),
    ((0.75, 1.25), (0.75, 1.25)),
    ((0.9, 1.1), (0.9, 1.1)),
];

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
    fam: &Family,
    k: f64,
    k_p: f64,
    load_scale: (f64, f64),
    gain_scale: (f64, f64),
) -> BoxCertificate {
    let y = d.microgrid.load_conductance();
    let nominal = fam.at(&y, k, k_p);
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
            let m = fam.at(&(&y * s), g * k, g * k_p);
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
        let m = fam.at(&(&y * s), g * k, g * k_p);
        DMatrix::from_fn(n, n, |i, j| m[(i, j)] * dscale[j] / dscale[i])
    };
    if let Some(p0) = crate::linalg::lyapunov(&centre, &DMatrix::identity(n, n)) {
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
        // vᵀP + P v = (P v)ᵀ + P v, P symmetric
        let pv_v = crate::linalg::product(&pv, v);
        let neg = -(pv_v.transpose() + &pv_v);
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
