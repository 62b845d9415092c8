//! Riccati and Lyapunov equations by the matrix sign function.
//!
//! [`riccati`]: the stabilising solution of `AᵀP + PA + P R P + Q = 0` from the matrix
//! sign of the [`hamiltonian`] `H = [A R; −Q −Aᵀ]`: Newton's iteration
//! `Z ← (c Z + (c Z)⁻¹)/2` with determinant scaling `c = |det Z|^(−1/2n)` (first ten
//! steps, 2n the order of H) gives `S = sign(H)`, and `(S + I)[I; P] = 0`, i.e.
//! `[S₁₂; S₂₂ + I] P = −[S₁₁ + I; S₂₁]`, is solved by Householder-QR least squares.
//! The iteration runs on the symmetric `W = J Z`, `J = [0 I; −I 0]` ([`hamiltonian_sign`]),
//! whose symmetric inverses cost about two thirds of an LU inverse of Z.
//! No sign exists when H has an eigenvalue on the imaginary axis (an infeasible equation):
//! [`try_riccati`] says so ([`SignFailure::ImaginaryAxis`]) after [`SIGN_AXIS_CHECK`] steps
//! without convergence instead of iterating on. With R = 0 it is the Lyapunov equation
//! `AᵀP + PA + Q = 0`, which [`lyapunov`] solves by the same iteration on blocks of order n.
//!
//! Every result is a candidate only: the callers (`certificate`) prove their inequalities
//! with it by Cholesky.

use super::{
    finite, inverse_and_log_det, least_squares, symmetric_inverse_and_log_det, try_eigenvalues,
};
use nalgebra::{Complex, DMatrix};

/// The Hamiltonian matrix `[A R; −Q −Aᵀ]` (A, R, Q square of the same order).
pub fn hamiltonian(a: &DMatrix<f64>, r: &DMatrix<f64>, q: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let mut h = DMatrix::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(a);
    h.view_mut((0, n), (n, n)).copy_from(r);
    h.view_mut((n, 0), (n, n)).copy_from(&(-q));
    h.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));
    h
}

/// Iterations after which a matrix-sign iteration that has not come within 10⁻⁶ (relative
/// step) of convergence is abandoned: with determinant scaling a matrix whose eigenvalues
/// keep off the imaginary axis converges in 10–15 (a 1080-state Hamiltonian of a 100-DG
/// grid: 13-20); one with imaginary-axis eigenvalues (an infeasible Riccati equation)
/// wanders with relative steps near 1 for as long as it is allowed to.
const SIGN_STALL: usize = 40;

/// The iteration at which a sign iteration not yet within 10⁻⁶ of convergence looks at the
/// eigenvalues of its matrix ([`has_imaginary_axis_eigenvalue`]) and stops if one lies on
/// the imaginary axis, where no sign exists and the iteration could only wander on to
/// [`SIGN_STALL`]. One eigen-decomposition costs about four Newton steps; the failing
/// Riccati solves of a 20-DG sharing design's delay cover (every ε of a cell too wide to
/// prove) took 28 % of its CPU time at 41 steps each.
const SIGN_AXIS_CHECK: usize = 12;

/// Whether the eigenvalue `z` of a matrix of largest entry `scale` lies on the imaginary
/// axis up to rounding: `|Re z| ≤ 10⁻¹⁰ max(scale, |z|)` (the test of the H∞ level-set
/// iteration, `certificate::imaginary_frequencies`).
pub fn on_imaginary_axis(z: Complex<f64>, scale: f64) -> bool {
    z.re.abs() <= 1e-10 * scale.max(z.norm())
}

/// Whether a real square matrix has an eigenvalue on the imaginary axis
/// ([`on_imaginary_axis`]); false if its eigenvalues cannot be computed.
pub fn has_imaginary_axis_eigenvalue(h: &DMatrix<f64>) -> bool {
    let scale = h.amax();
    try_eigenvalues(h).is_some_and(|ev| ev.into_iter().any(|z| on_imaginary_axis(z, scale)))
}

/// Why [`try_riccati`] found no solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignFailure {
    /// The Hamiltonian has an eigenvalue on the imaginary axis (checked after
    /// [`SIGN_AXIS_CHECK`] steps without convergence, or when a step breaks down): there is
    /// no stabilising solution.
    ImaginaryAxis,
    /// The iteration did not converge, a step was singular or a result not finite.
    NotConverged,
}

/// The sign of the Hamiltonian `H = [A R; −Q −Aᵀ]` by the scaled Newton iteration, carried
/// out on the symmetric `W = J Z` (`J = [0 I; −I 0]`, module documentation): returns
/// `W∞ = J sign(H)`.
///
/// Every Newton iterate of a Hamiltonian is Hamiltonian (Z⁻¹ is), so `W_k = J Z_k` is
/// symmetric, and with `Z⁻¹ = W⁻¹ J` the step `Z ← (c Z + (c Z)⁻¹)/2` is
/// `W ← (c W + c⁻¹ J W⁻¹ J)/2`, where `J X J = [−X₂₂ X₂₁; X₁₂ −X₁₁]` for
/// `X = [X₁₁ X₁₂; X₂₁ X₂₂]`; `|det Z| = |det W|`. The symmetric inverse
/// ([`super::symmetric_inverse_and_log_det`]) costs about two thirds of an LU inverse (Byers,
/// "Solving the algebraic Riccati equation with the matrix sign function", Linear Algebra
/// Appl. 85, 1987). In exact arithmetic the iterates are those of the unstructured
/// iteration; `W₀ = J H = [−Q −Aᵀ; −A −R]`.
fn hamiltonian_sign(
    a: &DMatrix<f64>,
    r: &DMatrix<f64>,
    q: &DMatrix<f64>,
) -> Result<DMatrix<f64>, SignFailure> {
    // The result only seeds a candidate P that is then checked by Cholesky, so an
    // iterate that stagnates at a small step is accepted too.
    let n = a.nrows();
    let m = 2 * n;
    // a step that breaks down (singular or not finite) says why by H's eigenvalues: an
    // imaginary one is mapped onto 0 by some Newton step, where the inverse fails
    let axis = || has_imaginary_axis_eigenvalue(&hamiltonian(a, r, q));
    let broke_down = || {
        if axis() {
            SignFailure::ImaginaryAxis
        } else {
            SignFailure::NotConverged
        }
    };
    let mut w = DMatrix::zeros(m, m);
    w.view_mut((0, 0), (n, n)).copy_from(&(-q));
    w.view_mut((0, n), (n, n)).copy_from(&(-a.transpose()));
    w.view_mut((n, 0), (n, n)).copy_from(&(-a));
    w.view_mut((n, n), (n, n)).copy_from(&(-r));
    let mut w = (&w + w.transpose()) * 0.5;
    let mut best_diff = f64::INFINITY;
    for it in 0..100 {
        if it == SIGN_AXIS_CHECK && best_diff > 1e-6 && axis() {
            return Err(SignFailure::ImaginaryAxis);
        }
        let (x, logdet) = symmetric_inverse_and_log_det(&w).ok_or_else(broke_down)?;
        // determinant scaling c = |det Z|^(−1/2n), only in the first iterations
        let c = if it < 10 {
            (-logdet / m as f64).exp()
        } else {
            1.0
        };
        // next = (c W + c⁻¹ J X J)/2
        let next = DMatrix::from_fn(m, m, |i, j| {
            let jxj = match (i < n, j < n) {
                (true, true) => -x[(i + n, j + n)],
                (true, false) => x[(i + n, j - n)],
                (false, true) => x[(i - n, j + n)],
                (false, false) => -x[(i - n, j - n)],
            };
            0.5 * (c * w[(i, j)] + jxj / c)
        });
        let diff = (&next - &w).amax();
        let size = next.amax();
        w = next;
        if !size.is_finite() {
            return Err(broke_down());
        }
        let rel = diff / size;
        if rel <= 1e-13 && it > 2 {
            return Ok(w);
        }
        if it > 12 && rel >= 0.5 * best_diff && rel <= 1e-7 {
            return Ok(w);
        }
        best_diff = best_diff.min(rel);
        if it >= SIGN_STALL && best_diff > 1e-6 {
            // eigenvalues within rounding of the imaginary axis: no sign exists
            return Err(SignFailure::NotConverged);
        }
    }
    if best_diff <= 1e-7 {
        return Ok(w);
    }
    Err(SignFailure::NotConverged)
}

/// Stabilising solution of `AᵀP + PA + P R P + Q = 0` (R, Q symmetric) by the matrix sign
/// function of the Hamiltonian `[A R; −Q −Aᵀ]`; `None` if the sign iteration does not
/// converge or the result is not finite.
pub fn riccati(a: &DMatrix<f64>, r: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    try_riccati(a, r, q).ok()
}

/// [`riccati`], saying why there is no solution.
pub fn try_riccati(
    a: &DMatrix<f64>,
    r: &DMatrix<f64>,
    q: &DMatrix<f64>,
) -> Result<DMatrix<f64>, SignFailure> {
    let n = a.nrows();
    // S = sign(H) = −J W∞: S₁₁ = −W₂₁, S₁₂ = −W₂₂, S₂₁ = W₁₁, S₂₂ = W₁₂
    let w = hamiltonian_sign(a, r, q)?;
    // (S + I)[I; P] = 0  ⇔  [S12; S22 + I] P = −[S11 + I; S21]
    //                    ⇔  [−W22; W12 + I] P = [W21 − I; −W11]
    let id = DMatrix::<f64>::identity(n, n);
    let mut lhs = DMatrix::zeros(2 * n, n);
    let mut rhs = DMatrix::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n))
        .copy_from(&(-w.view((n, n), (n, n))));
    lhs.view_mut((n, 0), (n, n))
        .copy_from(&(w.view((0, n), (n, n)) + &id));
    rhs.view_mut((0, 0), (n, n))
        .copy_from(&(w.view((n, 0), (n, n)) - &id));
    rhs.view_mut((n, 0), (n, n))
        .copy_from(&(-w.view((0, 0), (n, n))));
    let p = least_squares(&lhs, &rhs).ok_or(SignFailure::NotConverged)?;
    let p = (&p + p.transpose()) * 0.5;
    if p.iter().any(|x| !x.is_finite()) {
        return Err(SignFailure::NotConverged);
    }
    Ok(p)
}

/// The solution P of the Lyapunov equation `AᵀP + PA + Q = 0` for a Hurwitz A, by the sign
/// iteration on A alone: the Newton iteration `Z ← (cZ + (cZ)⁻¹)/2` of [`riccati`] on the
/// block-triangular `Z = [A_k 0; −Q_k −A_kᵀ]` (R = 0) keeps its form, since
/// `Z⁻¹ = [A_k⁻¹ 0; −A_k⁻ᵀ Q_k A_k⁻¹ −A_k⁻ᵀ]`, so it is
/// `A_{k+1} = (c A_k + (c A_k)⁻¹)/2`, `Q_{k+1} = (c Q_k + c⁻¹ A_k⁻ᵀ Q_k A_k⁻¹)/2` with
/// `c = |det A_k|^(−1/n)` (first ten steps). For A Hurwitz `A_k → sign(A) = −I` and
/// `sign(H) = [−I 0; −Q_∞ I]`, whose `(S + I)[I; P] = 0` gives `P = Q_∞/2`: one inversion of
/// order n per step instead of order 2n. `None` if the iteration does not converge, A_k
/// does not tend to −I (A not Hurwitz) or the result is not finite.
pub fn lyapunov(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let (mut ak, mut qk) = (a.clone(), q.clone());
    let mut best_diff = f64::INFINITY;
    for it in 0..100 {
        let (inv, logdet) = inverse_and_log_det(&ak)?;
        let c = if it < 10 {
            (-logdet / n as f64).exp()
        } else {
            1.0
        };
        let next = (&ak * c + &inv / c) * 0.5;
        qk = (&qk * c + super::product_tn(&inv, &super::product(&qk, &inv)) / c) * 0.5;
        let diff = (&next - &ak).amax() / next.amax();
        ak = next;
        if !diff.is_finite() {
            return None;
        }
        let converged =
            (diff <= 1e-13 && it > 2) || (it > 12 && diff >= 0.5 * best_diff && diff <= 1e-7);
        best_diff = best_diff.min(diff);
        if converged {
            let minus_identity = (&ak + DMatrix::identity(n, n)).amax() <= 1e-6;
            let p = &qk * 0.5;
            let p = (&p + p.transpose()) * 0.5;
            return (minus_identity && finite(&p)).then_some(p);
        }
        if it >= SIGN_STALL && best_diff > 1e-6 {
            return None;
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::super::max_real_eig;
    use super::super::tests::pseudo_random;
    use super::*;
    #[test]
    fn riccati_residual_is_small() {
        // the second-order resonance 1/(s² + 2ζs + 1) at ζ = 0.3
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, -2.0 * 0.3]);
        let e = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let r = &e * e.transpose() / 4.0;
        let q = c.transpose() * &c;
        let p = riccati(&a, &r, &q).unwrap();
        let res = a.transpose() * &p + &p * &a + &p * &r * &p + &q;
        assert!(res.amax() < 1e-10, "{res}");
        // stabilising: A + R P Hurwitz
        assert!(max_real_eig(&(&a + &r * &p)) < 0.0);
    }

    /// Below the H∞ norm the Hamiltonian has imaginary eigenvalues: the sign iteration says
    /// so by [`SignFailure::ImaginaryAxis`], above it the solution exists (a lightly damped
    /// random system, Re λ = −0.05, at levels on both sides of its norm); the eigenvalue
    /// test sees the axis and nothing off it.
    #[test]
    fn a_riccati_equation_without_solution_is_refused_by_its_imaginary_eigenvalues() {
        let n = 10;
        let m = pseudo_random(n, n, 31);
        let a = &m - m.transpose() - DMatrix::identity(n, n) * 0.05;
        let e = pseudo_random(n, 1, 32);
        let c = pseudo_random(1, n, 33);
        let q = c.transpose() * &c;
        let (mut refused, mut solved) = (0, 0);
        for gamma in [0.05, 0.2, 1.0, 5.0, 25.0] {
            let r = &e * e.transpose() / (gamma * gamma);
            let axis = has_imaginary_axis_eigenvalue(&hamiltonian(&a, &r, &q));
            match try_riccati(&a, &r, &q) {
                Err(why) => {
                    assert!(axis && why == SignFailure::ImaginaryAxis, "γ = {gamma}");
                    refused += 1;
                }
                Ok(p) => {
                    assert!(!axis, "γ = {gamma}");
                    let res = a.transpose() * &p + &p * &a + &p * &r * &p + &q;
                    assert!(res.amax() < 1e-9 * p.amax(), "γ = {gamma}");
                    solved += 1;
                }
            }
        }
        assert!(
            refused > 0 && solved > 0,
            "{refused} refused, {solved} solved"
        );
        // a rotation has its eigenvalues ±j exactly on the axis; a slightly damped one not
        let rot = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, 0.0]);
        assert!(has_imaginary_axis_eigenvalue(&rot));
        assert!(!has_imaginary_axis_eigenvalue(
            &(rot - DMatrix::identity(2, 2) * 1e-6)
        ));
    }

    /// The Lyapunov solution satisfies its equation (residual relative to ‖Q‖) and agrees
    /// with the Riccati route at R = 0; an unstable A is refused.
    #[test]
    fn lyapunov_solves_its_equation() {
        let n = 9;
        let a = pseudo_random(n, n, 21) - DMatrix::identity(n, n) * 3.0;
        assert!(max_real_eig(&a) < 0.0);
        let b = pseudo_random(n, n, 22);
        let q = &b * b.transpose() + DMatrix::identity(n, n);
        let p = lyapunov(&a, &q).unwrap();
        let res = a.transpose() * &p + &p * &a + &q;
        assert!(res.amax() < 1e-10 * q.amax(), "{res}");
        let r = riccati(&a, &DMatrix::zeros(n, n), &q).unwrap();
        assert!((&p - r).amax() < 1e-9 * p.amax());
        assert!(lyapunov(&(a + DMatrix::identity(n, n) * 10.0), &q).is_none());
    }
}
