//! The common-Lyapunov certificate of the secondary layer over a load-scale × gain-scale
//! box (see the parent module's documentation): the centre's Lyapunov matrix or the vertex
//! LMI, re-checked by Cholesky at every vertex.

use super::*;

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
    pub status: BoxStatus,
}

/// How [`certify_box`] ended (written into the design file as its `Display` text).
#[derive(Debug, Clone, PartialEq)]
pub enum BoxStatus {
    /// A vertex of the box is not Hurwitz (no common Lyapunov matrix can exist).
    VertexNotHurwitz,
    /// The centre's Lyapunov equation had no solution (and the LMI is too large to try).
    CentreLyapunovFailed,
    /// The LMI solver failed (its message).
    SolverFailed(String),
    /// The candidate was the centre's Lyapunov matrix.
    CentreLyapunov,
    /// The candidate came from the vertex LMI (the solver's status).
    Lmi(clarabel::solver::SolverStatus),
}

impl std::fmt::Display for BoxStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::VertexNotHurwitz => write!(f, "a vertex is not Hurwitz"),
            Self::CentreLyapunovFailed => write!(f, "centre Lyapunov equation failed"),
            Self::SolverFailed(e) => write!(f, "{e}"),
            Self::CentreLyapunov => write!(f, "centre Lyapunov"),
            Self::Lmi(s) => write!(f, "LMI {s:?}"),
        }
    }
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
    let fail = |status: BoxStatus, secs: f64| BoxCertificate {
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
        return fail(BoxStatus::VertexNotHurwitz, 0.0);
    }
    // First candidate: the Lyapunov matrix of the box's centre, AcᵀP + PAc = −I (cheap);
    // it is a proof for the whole box if the vertex checks pass. Otherwise the LMI.
    let centre = {
        let s = 0.5 * (load_scale.0 + load_scale.1);
        let g = 0.5 * (gain_scale.0 + gain_scale.1);
        let m = fam.at(&(&y * s), g * k, g * k_p);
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
            BoxStatus::CentreLyapunov,
        );
        if c.holds || n > MAX_LMI_STATES {
            return c;
        }
    } else if n > MAX_LMI_STATES {
        return fail(BoxStatus::CentreLyapunovFailed, 0.0);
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
        Err(e) => return fail(BoxStatus::SolverFailed(e), 0.0),
    };
    let pv = p.eval(&sol.x);
    check(
        &vertices,
        &pv,
        load_scale,
        gain_scale,
        sol.seconds,
        BoxStatus::Lmi(sol.status),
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
    status: BoxStatus,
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
