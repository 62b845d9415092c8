//! The proofs the delay certificate is made of: a matrix is Schur (Stein matrix) and a
//! discrete system's H∞ norm is below a level (bilinear map, bounded-real Riccati with
//! feedthrough), each ending in Cholesky factorisations; and the finite-horizon Gramian of
//! the late-arrival pulse. The maths is in the parent module's documentation.

use crate::certificate::{self, BoundedReal};
use crate::linalg::{balancing, is_positive_definite, min_eig};
use dcmg_fmu::model::expm::expm;
use nalgebra::DMatrix;

/// The proof that ρ(M₂₂) < 1 at one delay (module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilityProof {
    /// λmin of the (balanced) P.
    pub p_min_eig: f64,
    /// λmin of P − M₂₂ᵀ P M₂₂ (balanced).
    pub lmi_min_eig: f64,
    pub holds: bool,
}

/// Prove ρ(m) < 1 by a Stein matrix and Cholesky (module documentation).
pub fn prove_schur(m: &DMatrix<f64>) -> StabilityProof {
    let fail = StabilityProof {
        p_min_eig: f64::NAN,
        lmi_min_eig: f64::NAN,
        holds: false,
    };
    let n = m.nrows();
    let d = balancing(m);
    let mb = DMatrix::from_fn(n, n, |i, j| m[(i, j)] * d[j] / d[i]);
    // Smith's doubling: P_{2k} = P_k + (Mᵏ)ᵀ P_k Mᵏ, from P_1 = I
    let mut p = DMatrix::<f64>::identity(n, n);
    let mut mk = mb.clone();
    for _ in 0..40 {
        let add = mk.transpose() * &p * &mk;
        let size = add.amax();
        p += &add;
        if !p.iter().all(|x| x.is_finite()) {
            return fail;
        }
        if size <= 1e-15 * p.amax() {
            break;
        }
        mk = &mk * &mk;
    }
    let p = (&p + p.transpose()) * 0.5;
    let gap = &p - mb.transpose() * &p * &mb;
    let gap = (&gap + gap.transpose()) * 0.5;
    StabilityProof {
        p_min_eig: min_eig(&p),
        lmi_min_eig: min_eig(&gap),
        holds: is_positive_definite(&p) && is_positive_definite(&gap),
    }
}

/// Prove `‖C (zI − M)⁻¹ B‖_∞ < γ` through the bilinear map and the bounded-real
/// inequality with feedthrough (module documentation); `None` when it could not be tried
/// (I + M singular, σ_max(D_c) ≥ γ or the Riccati solver failed).
#[allow(non_snake_case)]
pub fn prove_discrete_gain(
    M: &DMatrix<f64>,
    B: &DMatrix<f64>,
    C: &DMatrix<f64>,
    gamma: f64,
) -> Option<BoundedReal> {
    let n = M.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let k = (&id + M).try_inverse()?;
    let ac = &k * (M - &id);
    let s2 = std::f64::consts::SQRT_2;
    let bc = &k * B * s2;
    let cc = C * &k * s2;
    let dc = -(C * &k * B);
    let ny = C.nrows();
    let nw = B.ncols();
    let r = DMatrix::<f64>::identity(nw, nw) * (gamma * gamma) - dc.transpose() * &dc;
    let r_inv = r.clone().cholesky()?.inverse();
    let at = &ac + &bc * &r_inv * dc.transpose() * &cc;
    let rr = &bc * &r_inv * bc.transpose();
    let qq =
        cc.transpose() * (DMatrix::<f64>::identity(ny, ny) + &dc * &r_inv * dc.transpose()) * &cc;
    let rr = (&rr + rr.transpose()) * 0.5;
    let qq = (&qq + qq.transpose()) * 0.5;
    certificate::bounded_real(&at, &rr, &qq)
}

/// `W(t) = ∫₀ᵗ e^{Au} B Bᵀ e^{Aᵀu} du` by doubling from a short interval (every step forward
/// in time, so stiff stable modes cannot overflow): `W(2t) = W(t) + e^{At} W(t) e^{Aᵀt}`.
#[allow(non_snake_case)]
pub fn gramian(A: &DMatrix<f64>, B: &DMatrix<f64>, t: f64) -> Option<DMatrix<f64>> {
    let n = A.nrows();
    let norm = A.amax() * n as f64;
    let mut steps = 0u32;
    let mut h = t;
    while h * norm > 0.05 && steps < 60 {
        h *= 0.5;
        steps += 1;
    }
    // on [0, h]: Van Loan's block exponential, well conditioned for ‖A‖h small
    let mut big = DMatrix::zeros(2 * n, 2 * n);
    big.view_mut((0, 0), (n, n)).copy_from(&(-A * h));
    big.view_mut((0, n), (n, n))
        .copy_from(&(B * B.transpose() * h));
    big.view_mut((n, n), (n, n)).copy_from(&(A.transpose() * h));
    let e = expm(&big)?;
    let f22 = e.view((n, n), (n, n)).into_owned();
    let f12 = e.view((0, n), (n, n)).into_owned();
    let mut w = f22.transpose() * f12;
    let mut phi = f22.transpose();
    for _ in 0..steps {
        w = &w + &phi * &w * phi.transpose();
        phi = &phi * &phi;
    }
    let w = (&w + w.transpose()) * 0.5;
    w.iter().all(|x| x.is_finite()).then_some(w)
}

/// A symmetric positive semidefinite square root (eigenvalues below 0 clipped).
pub(crate) fn psd_sqrt(w: &DMatrix<f64>) -> DMatrix<f64> {
    let e = w.clone().symmetric_eigen();
    let s = e.eigenvalues.map(|x| x.max(0.0).sqrt());
    &e.eigenvectors * DMatrix::from_diagonal(&s) * e.eigenvectors.transpose()
}
