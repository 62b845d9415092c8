//! The matrix exponential and the exact zero-order-hold step.
//!
//! `exp(M)` by the scaling-and-squaring method with the [13/13] Padé approximant (Higham,
//! "The scaling and squaring method for the matrix exponential revisited", SIAM J. Matrix
//! Anal. Appl. 26(4), 2005, Algorithm 2.3): with `s = max(0, ⌈log2(‖M‖₁/θ₁₃)⌉)`,
//! `θ₁₃ = 5.371920351148152`, `exp(M) = r₁₃(M/2^s)^(2^s)` where `r₁₃ = q(M)⁻¹ p(M)`,
//! `p(M) = U + V`, `q(M) = V − U` with U the odd and V the even part of the numerator. Its
//! backward error is below the unit roundoff for every `M` (Higham's Theorem).
//!
//! The ZOH step of `x' = A x + c` over h (c constant) is
//! `x(h) = Φ x(0) + Γ c` with `Φ = e^{Ah}`, `Γ = ∫₀ʰ e^{As} ds`, both read off
//! `exp([[A h, I h], [0, 0]]) = [[Φ, Γ], [0, I]]` (Van Loan, IEEE TAC 23(3), 1978), which
//! needs no inverse of A (A is singular whenever an integrator is held).
//!
//! May use: nalgebra only.

use nalgebra::DMatrix;

/// The [13/13] Padé numerator coefficients b_0 … b_13 (Higham 2005, Table 2.3's m = 13).
const B13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];

/// θ₁₃ of Higham 2005: the largest ‖M‖₁ for which r₁₃ has backward error ≤ 2⁻⁵³.
const THETA13: f64 = 5.371920351148152;

/// `exp(m)`, or `None` if m is not square, not finite, or the Padé denominator is singular
/// (which cannot happen for finite m after scaling; kept as an error, not a panic).
pub fn expm(m: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    expm_with(m, &|q, p| q.lu().solve(p))
}

/// A linear solver `solve(a, b) = a⁻¹ b` (`None`: a is singular); a is handed over, so a
/// solver that factorises in place needs no copy.
pub type Solver = dyn Fn(DMatrix<f64>, &DMatrix<f64>) -> Option<DMatrix<f64>>;

/// [`expm`] with the Padé denominator's system `q(M) r = p(M)` solved by `solve(q, p)`
/// (`None`: singular): a caller with a blocked LU of its own (the designer, on matrices
/// of order 10³) passes it; [`expm`] uses nalgebra's.
pub fn expm_with(m: &DMatrix<f64>, solve: &Solver) -> Option<DMatrix<f64>> {
    let n = m.nrows();
    if m.ncols() != n || m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    if n == 0 {
        return Some(m.clone());
    }
    let norm = one_norm(m);
    let s = if norm > THETA13 {
        (norm / THETA13).log2().ceil().max(0.0) as i32
    } else {
        0
    };
    let a = m * 2f64.powi(-s);
    let id = DMatrix::<f64>::identity(n, n);
    let a2 = &a * &a;
    let a4 = &a2 * &a2;
    let a6 = &a2 * &a4;
    let b = &B13;
    let u_inner = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9])
        + &a6 * b[7]
        + &a4 * b[5]
        + &a2 * b[3]
        + &id * b[1];
    let u = &a * u_inner;
    let v = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8])
        + &a6 * b[6]
        + &a4 * b[4]
        + &a2 * b[2]
        + &id * b[0];
    let p = &v + &u;
    let q = &v - &u;
    let mut r = solve(q, &p)?;
    for _ in 0..s {
        r = &r * &r;
    }
    if r.iter().all(|v| v.is_finite()) {
        Some(r)
    } else {
        None
    }
}

/// The induced 1-norm (largest absolute column sum).
pub fn one_norm(m: &DMatrix<f64>) -> f64 {
    m.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// The exact ZOH step matrix `[Φ | Γ]` (n × 2n) of `x' = A x + c` over h: the next state is
/// `[Φ | Γ] · [x; c]`. `None` if the exponential overflows or A is not finite.
#[allow(non_snake_case)]
pub fn zoh_step_matrix(A: &DMatrix<f64>, h: f64) -> Option<DMatrix<f64>> {
    let n = A.nrows();
    let mut m = DMatrix::zeros(2 * n, 2 * n);
    m.view_mut((0, 0), (n, n)).copy_from(&(A * h));
    for i in 0..n {
        m[(i, n + i)] = h;
    }
    let e = expm(&m)?;
    Some(e.view((0, 0), (n, 2 * n)).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// exp by a plain Taylor series of M/2^k (k large, many terms), squared back: a
    /// different algorithm from Padé, good to ~1e-14 on the moderate norms used here.
    fn taylor_expm(m: &DMatrix<f64>) -> DMatrix<f64> {
        let n = m.nrows();
        // few squarings: each one doubles the rounding error
        let k = (one_norm(m) / 0.5).log2().ceil().max(0.0) as i32;
        let a = m / 2f64.powi(k);
        let mut term = DMatrix::<f64>::identity(n, n);
        let mut sum = term.clone();
        for j in 1..30 {
            term = &term * &a / j as f64;
            sum += &term;
        }
        for _ in 0..k {
            sum = &sum * &sum;
        }
        sum
    }

    fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).amax() / b.amax()
    }

    #[test]
    fn scalar_and_diagonal_match_exp() {
        for x in [-30.0, -1.0, -1e-8, 0.0, 1e-3, 0.7, 5.0, 12.0] {
            let e = expm(&DMatrix::from_element(1, 1, x)).unwrap();
            let err = (e[(0, 0)] - f64::exp(x)).abs() / f64::exp(x);
            // relative condition of exp at x is |x|; Padé's cancellation at x < 0 adds ~40u
            assert!(err <= 1e-13, "x = {x}: {err:e}");
        }
        let d = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![-3.0, 0.5, 2.0]));
        let e = expm(&d).unwrap();
        for (i, x) in [-3.0f64, 0.5, 2.0].iter().enumerate() {
            assert!((e[(i, i)] - x.exp()).abs() < 1e-14 * x.exp());
        }
    }

    #[test]
    fn rotation_and_nilpotent_are_exact() {
        // exp([[0, w], [-w, 0]]) = rotation by w
        let w = 7.3;
        let m = DMatrix::from_row_slice(2, 2, &[0.0, w, -w, 0.0]);
        let e = expm(&m).unwrap();
        let want = DMatrix::from_row_slice(2, 2, &[w.cos(), w.sin(), -w.sin(), w.cos()]);
        assert!(rel(&e, &want) < 1e-14, "{}", rel(&e, &want));
        // nilpotent: exp(N) = I + N + N²/2
        let m = DMatrix::from_row_slice(3, 3, &[0.0, 2.0, 3.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0]);
        let want = DMatrix::<f64>::identity(3, 3) + &m + &m * &m / 2.0;
        assert!(rel(&expm(&m).unwrap(), &want) < 1e-15);
    }

    #[test]
    fn random_matrices_agree_with_taylor_and_nalgebra() {
        // a fixed pseudo-random sequence (LCG) so the test is reproducible
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        for (n, scale) in [(3, 0.1), (6, 1.0), (10, 3.0), (12, 8.0)] {
            let m = DMatrix::from_fn(n, n, |_, _| scale * next());
            let e = expm(&m).unwrap();
            let t = taylor_expm(&m);
            assert!(rel(&e, &t) < 1e-12, "n {n} scale {scale}: {}", rel(&e, &t));
            assert!(rel(&e, &m.exp()) < 1e-12);
            // e^{M} e^{-M} = I
            let inv = expm(&(-&m)).unwrap();
            let id = DMatrix::<f64>::identity(n, n);
            let bound = 1e-14 * n as f64 * e.amax() * inv.amax();
            assert!((&e * &inv - id).amax() < bound);
        }
    }

    #[test]
    fn zoh_matches_closed_form_scalar() {
        // x' = a x + c: x(h) = e^{ah} x0 + (e^{ah} − 1)/a c; also a = 0 (pure integrator)
        for a in [-50.0, -0.3, 0.0, 2.0] {
            let h = 0.013;
            let s = zoh_step_matrix(&DMatrix::from_element(1, 1, a), h).unwrap();
            let phi = f64::exp(a * h);
            let gamma = if a == 0.0 { h } else { (phi - 1.0) / a };
            assert!(
                (s[(0, 0)] - phi).abs() < 1e-15,
                "a {a}: {}",
                s[(0, 0)] - phi
            );
            let err = (s[(0, 1)] - gamma).abs() / gamma;
            assert!(err < 1e-14, "a {a}: {err:e}");
        }
    }

    #[test]
    fn bad_matrices_are_refused() {
        let mut m = DMatrix::from_element(2, 2, 1.0);
        m[(0, 1)] = f64::NAN;
        assert!(expm(&m).is_none());
        assert!(expm(&DMatrix::from_element(2, 3, 1.0)).is_none());
        // overflow → None, not inf
        assert!(expm(&DMatrix::from_element(2, 2, 1e4)).is_none());
    }
}
