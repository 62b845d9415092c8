//! The proofs the delay certificate is made of: a matrix is Schur (Stein matrix) and a
//! discrete system's H∞ norm is below a level (bilinear map, bounded-real Riccati with
//! feedthrough), each ending in Cholesky factorisations; and the finite-horizon Gramian of
//! the late-arrival pulse (and the Gramians of the shorter pulses its doubling chain
//! passes through). The maths is in the parent module's documentation.

use crate::certificate::{self, BoundedReal};
use crate::linalg::expm;
use crate::linalg::{balancing, is_positive_definite, product, product_tn};
use nalgebra::DMatrix;

/// Prove ρ(m) < 1 by a Stein matrix and Cholesky (module documentation): true when P ≻ 0
/// and `P − mᵀ P m ≻ 0` (m balanced) both factorise.
pub fn prove_schur(m: &DMatrix<f64>) -> bool {
    let n = m.nrows();
    let d = balancing(m);
    let mb = DMatrix::from_fn(n, n, |i, j| m[(i, j)] * d[j] / d[i]);
    // Smith's doubling: P_{2k} = P_k + (Mᵏ)ᵀ P_k Mᵏ, from P_1 = I
    let mut p = DMatrix::<f64>::identity(n, n);
    let mut mk = mb.clone();
    for _ in 0..40 {
        let add = product_tn(&mk, &product(&p, &mk));
        let size = add.amax();
        p += &add;
        if !p.iter().all(|x| x.is_finite()) {
            return false;
        }
        if size <= 1e-15 * p.amax() {
            break;
        }
        mk = product(&mk, &mk);
    }
    let p = (&p + p.transpose()) * 0.5;
    let gap = &p - product_tn(&mb, &product(&p, &mb));
    is_positive_definite(&p) && is_positive_definite(&gap)
}

/// Prove `‖C (zI − M)⁻¹ B‖_∞ < γ` through the bilinear map and the bounded-real
/// inequality with feedthrough (module documentation); `None` when it could not be tried
/// (I + M singular, σ_max(D_c) ≥ γ or the Riccati solver failed).
///
/// With K = (I + M)⁻¹: `A_c = K(M − I) = I − 2K`, `B_c = √2 K B`, `C_c = √2 C K`,
/// `D_c = −C K B`. B is wide here (a Gramian root: as many columns as the flow has states)
/// and C short (one row per DG), so the order-n_w matrix `R = γ²I − D_cᵀD_c` is never
/// formed: with `S = γ²I − D_c D_cᵀ` (order n_y; its Cholesky factorisation is the test
/// σ_max(D_c) < γ), `R⁻¹ D_cᵀ = D_cᵀ S⁻¹` and `R⁻¹ = γ⁻²(I + D_cᵀ S⁻¹ D_c)`, so
///
/// ```text
///   Ã  = A_c + B_c D_cᵀ S⁻¹ C_c,
///   R̃  = B_c R⁻¹ B_cᵀ = γ⁻² (B_c B_cᵀ + E S⁻¹ Eᵀ),   E = B_c D_cᵀ,
///   Q̃  = C_cᵀ (I + D_c D_cᵀ S⁻¹) C_c,
/// ```
///
/// the data of `certificate::bounded_real` (exact identities: the push-through identity and
/// Woodbury's).
#[allow(non_snake_case)]
pub fn prove_discrete_gain(
    M: &DMatrix<f64>,
    B: &DMatrix<f64>,
    C: &DMatrix<f64>,
    gamma: f64,
) -> Option<BoundedReal> {
    let n = M.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let k = crate::linalg::inverse_and_log_det(&(&id + M))?.0;
    let s2 = std::f64::consts::SQRT_2;
    let ac = &id - &k * 2.0;
    let kb = &k * B;
    let bc = &kb * s2;
    let cc = C * &k * s2;
    let dc = -(C * &kb);
    let ny = C.nrows();
    let g2 = gamma * gamma;
    let ddt = &dc * dc.transpose();
    let s = DMatrix::<f64>::identity(ny, ny) * g2 - &ddt;
    let s_inv = s.cholesky()?.inverse();
    let e = &bc * dc.transpose();
    let at = &ac + &e * (&s_inv * &cc);
    let rr = (&bc * bc.transpose() + &e * &s_inv * e.transpose()) / g2;
    let qq = cc.transpose() * (DMatrix::<f64>::identity(ny, ny) + &ddt * &s_inv) * &cc;
    let rr = (&rr + rr.transpose()) * 0.5;
    let qq = (&qq + qq.transpose()) * 0.5;
    certificate::bounded_real(&at, &rr, &qq)
}

/// `W(t) = ∫₀ᵗ e^{Au} B Bᵀ e^{Aᵀu} du` by doubling from a short interval (every step forward
/// in time, so stiff stable modes cannot overflow): `W(2t) = W(t) + e^{At} W(t) e^{Aᵀt}`.
#[allow(non_snake_case)]
pub fn gramian(A: &DMatrix<f64>, B: &DMatrix<f64>, t: f64) -> Option<DMatrix<f64>> {
    gramian_levels(A, B, t, 1).into_iter().next().flatten()
}

/// `[W(t), W(t/2), …]`: the first `levels` Gramians `W(t/2^k)` that the doubling chain of
/// [`gramian`]`(A, B, t)` passes through on its way to W(t) (fewer when the chain is
/// shorter; `None` where not finite, none at all when the exponential fails). Each is bit
/// for bit what `gramian(A, B, t/2^k)` returns: halving t halves the chain's first interval
/// h exactly (the same h is reached after one halving less) and drops the chain's last
/// doubling. A delay cover's cells have widths T/2, T/4, … of one period, so one chain
/// gives every width's Gramian (at 50 DGs one chain costs ~10 s).
#[allow(non_snake_case)]
pub fn gramian_levels(
    A: &DMatrix<f64>,
    B: &DMatrix<f64>,
    t: f64,
    levels: usize,
) -> Vec<Option<DMatrix<f64>>> {
    const MAX_STEPS: u32 = 60;
    let n = A.nrows();
    let norm = A.amax() * n as f64;
    let mut steps = 0u32;
    let mut h = t;
    while h * norm > 0.05 && steps < MAX_STEPS {
        h *= 0.5;
        steps += 1;
    }
    // at the cap, a shorter interval's chain would halve further: only W(t) is its own
    let levels = if steps == MAX_STEPS {
        1
    } else {
        levels.min(steps as usize + 1)
    };
    // on [0, h]: Van Loan's block exponential, well conditioned for ‖A‖h small
    let mut big = DMatrix::zeros(2 * n, 2 * n);
    big.view_mut((0, 0), (n, n)).copy_from(&(-A * h));
    big.view_mut((0, n), (n, n))
        .copy_from(&(B * B.transpose() * h));
    big.view_mut((n, n), (n, n)).copy_from(&(A.transpose() * h));
    let Some(e) = expm(&big) else {
        return Vec::new();
    };
    let f22 = e.view((n, n), (n, n)).into_owned();
    let f12 = e.view((0, n), (n, n)).into_owned();
    let mut w = f22.transpose() * f12;
    let mut phi = f22.transpose();
    // W(h 2^j) after j doublings; level k is j = steps − k
    let symmetric = |w: &DMatrix<f64>| {
        let w = (w + w.transpose()) * 0.5;
        w.iter().all(|x| x.is_finite()).then_some(w)
    };
    let mut out = Vec::with_capacity(levels);
    for j in 0..=steps {
        if (steps - j) < levels as u32 {
            out.push(symmetric(&w));
        }
        if j < steps {
            w = &w + &phi * &w * phi.transpose();
            phi = &phi * &phi;
        }
    }
    out.reverse();
    out
}
