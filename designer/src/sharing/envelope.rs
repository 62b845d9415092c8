//! The sharing loop certified over the load envelope (designs with a `robust` block).
//!
//! Uses: [`super::family`], `certificate` (Riccati + Cholesky), `freq`, `robust`
//! (frequency sets, the load box), `par`. Used by [`super::search`] (the chosen graph, each
//! N−1 graph) and [`super::block`].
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

use super::family::Family;
use crate::certificate::{self, BoundedReal};
use crate::freq::Response;
use crate::robust::LoadBox;
use dcmg_fmu::model::equations::{it_index, v_index};
use nalgebra::{Complex, DMatrix, DVector};

type C64 = Complex<f64>;

/// Gain-scale intervals `(θ₋, θ₊)` tried by the envelope certificate, widest first.
pub const GAIN_BOXES: [(f64, f64); 4] = [(0.5, 2.0), (0.75, 1.5), (0.9, 1.1), (1.0, 1.0)];

/// Bisection steps of the envelope certificate's shrink fallback.
const SHRINK_STEPS: usize = 6;

/// The outcome of the envelope certificate on one (shrunk) box and gain-scale interval.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvelopeCertificate {
    /// The conductance box (S) this attempt is about.
    pub lbox: LoadBox,
    /// Its shrink factor relative to the design's box (1: the whole box).
    pub fraction: f64,
    /// `(θ₋, θ₊)`.
    pub gain_scale: (f64, f64),
    /// The scaling, one d_i per DG, then d_θ (absent when θ₋ = θ₊).
    pub d: Vec<f64>,
    /// Sampled peak of σ_max(D^{1/2} M(jω) D^{-1/2}) (a lower bound of the scaled norm;
    /// ≥ 1 refutes the scaling).
    pub sampled_norm: f64,
    /// The Riccati inequality's checks (`None` when it was not tried).
    pub check: Option<BoundedReal>,
    pub holds: bool,
    pub status: String,
}

/// The uncertainty channel `(B_p, C_q)` of the module documentation at gain scales of
/// radius θ_r, and the group (scaling index) of each channel.
fn channel(
    fam: &Family,
    r: &[f64],
    k: f64,
    k_p: f64,
    theta_r: f64,
) -> (DMatrix<f64>, DMatrix<f64>, Vec<usize>) {
    let n = fam.n_dgs();
    let ns = fam.a00.nrows();
    let with_gain = theta_r > 0.0;
    let m = if with_gain { 2 * n } else { n };
    let mut bp = DMatrix::zeros(ns, m);
    let mut cq = DMatrix::zeros(m, ns);
    let mut groups = Vec::with_capacity(m);
    for i in 0..n {
        bp[(v_index(i), i)] = -r[i] / fam.c_t[i];
        cq[(i, v_index(i))] = 1.0;
        groups.push(i);
    }
    if with_gain {
        let ak = fam.gain_part(k, k_p);
        for j in 0..n {
            bp.column_mut(n + j)
                .copy_from(&(ak.column(it_index(j)) * theta_r));
            cq[(n + j, it_index(j))] = 1.0;
            groups.push(n);
        }
    }
    (bp, cq, groups)
}

/// Largest singular value with its singular vectors.
fn top_singular(m: &DMatrix<C64>) -> Option<(f64, DVector<C64>, DVector<C64>)> {
    let svd = m.clone().svd(true, true);
    let (i, s) = svd
        .singular_values
        .iter()
        .enumerate()
        .max_by(|x, y| x.1.total_cmp(y.1))?;
    let u = svd.u?.column(i).into_owned();
    let v = svd.v_t?.row(i).adjoint();
    Some((*s, u, v))
}

fn scaled(m: &DMatrix<C64>, d: &[f64], groups: &[usize]) -> DMatrix<C64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |a, b| {
        m[(a, b)] * (d[groups[a]] / d[groups[b]]).sqrt()
    })
}

/// The scaling D of the module documentation for the sampled responses `ms`: Osborne
/// balancing of the entrywise maximum, then descent on the peak over an active set of
/// frequencies that grows by the full set's peak frequency until both agree. Returns the
/// scaling per group and the peak over all of `ms` it reaches.
pub fn scaling_for(ms: &[DMatrix<C64>], groups: &[usize]) -> (Vec<f64>, f64) {
    let ng = groups.iter().max().map_or(0, |g| g + 1);
    let m = groups.len();
    let envelope = DMatrix::from_fn(m, m, |a, b| {
        ms.iter().map(|x| x[(a, b)].norm()).fold(0.0, f64::max)
    });
    let mut d = vec![1.0; ng];
    for _ in 0..20 {
        for j in 0..ng {
            let (mut row, mut col) = (0.0, 0.0);
            for a in 0..m {
                for b in 0..m {
                    if groups[a] == groups[b] {
                        continue;
                    }
                    let x = envelope[(a, b)].powi(2) * d[groups[a]] / d[groups[b]];
                    if groups[a] == j {
                        row += x;
                    }
                    if groups[b] == j {
                        col += x;
                    }
                }
            }
            if row > 0.0 && col > 0.0 {
                d[j] *= (col / row).sqrt();
            }
        }
    }
    // value and the softmax-weighted gradient in ln d over the responses `set`
    let peak = |d: &[f64], set: &[usize]| -> (f64, Vec<f64>) {
        let tops: Vec<_> = crate::par::map(set, |&i| top_singular(&scaled(&ms[i], d, groups)))
            .into_iter()
            .flatten()
            .collect();
        let smax = tops.iter().map(|t| t.0).fold(0.0, f64::max);
        let mut grad = vec![0.0; ng];
        if smax > 0.0 {
            let wsum: f64 = tops.iter().map(|t| (t.0 / smax).powi(40)).sum();
            for (s, u, v) in &tops {
                let w = (s / smax).powi(40) / wsum;
                for a in 0..m {
                    grad[groups[a]] += w * 0.5 * s * (u[a].norm_sqr() - v[a].norm_sqr());
                }
            }
        }
        (smax, grad)
    };
    let sigmas = |d: &[f64]| -> Vec<f64> {
        crate::par::map(ms, |x| {
            top_singular(&scaled(x, d, groups)).map_or(f64::INFINITY, |t| t.0)
        })
    };
    // the descent runs on an active set of frequencies (the 8 largest at the start); the
    // frequency where the full set peaks joins it until the active peak is the full one
    let mut order: Vec<usize> = (0..ms.len()).collect();
    let start = sigmas(&d);
    order.sort_by(|&x, &y| start[y].total_cmp(&start[x]));
    let mut active: Vec<usize> = order.into_iter().take(8).collect();
    let mut value = f64::INFINITY;
    for _ in 0..6 {
        let (mut v_act, mut grad) = peak(&d, &active);
        let mut step = 0.5;
        for _ in 0..40 {
            let norm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
            if norm == 0.0 || step < 1e-3 {
                break;
            }
            let trial: Vec<f64> = d
                .iter()
                .zip(&grad)
                .map(|(di, g)| di * (-step * g / norm).exp())
                .collect();
            let (v, g) = peak(&trial, &active);
            if v < v_act {
                (d, v_act, grad) = (trial, v, g);
                step *= 1.5;
            } else {
                step *= 0.5;
            }
        }
        let all = sigmas(&d);
        let (i, &full) = all
            .iter()
            .enumerate()
            .max_by(|x, y| x.1.total_cmp(y.1))
            .expect("at least one frequency");
        value = full;
        if full <= v_act * (1.0 + 1e-3) || active.contains(&i) {
            break;
        }
        active.push(i);
    }
    // normalise (only ratios matter): the largest d is 1
    let top = d.iter().copied().fold(0.0, f64::max);
    (d.iter().map(|x| x / top).collect(), value)
}

/// The envelope certificate of the module documentation for one box and interval.
pub fn certify_envelope(
    fam: &Family,
    lbox: &LoadBox,
    fraction: f64,
    k: f64,
    k_p: f64,
    gain_scale: (f64, f64),
) -> EnvelopeCertificate {
    let theta_c = 0.5 * (gain_scale.0 + gain_scale.1);
    let theta_r = 0.5 * (gain_scale.1 - gain_scale.0);
    let r = lbox.radius();
    let ac = fam.at(&lbox.centre(), theta_c * k, theta_c * k_p);
    let (bp, cq, groups) = channel(fam, &r, theta_c * k, theta_c * k_p, theta_r / theta_c);
    let out = |d: Vec<f64>, sampled: f64, check: Option<BoundedReal>, status: String| {
        EnvelopeCertificate {
            lbox: lbox.clone(),
            fraction,
            gain_scale,
            holds: check.is_some_and(|c| c.holds),
            d,
            sampled_norm: sampled,
            check,
            status,
        }
    };
    let eig: Vec<C64> = crate::linalg::eigenvalues(&ac).iter().copied().collect();
    let re = crate::linalg::spectral_abscissa(&eig);
    if re.is_nan() || re >= 0.0 {
        return out(
            Vec::new(),
            f64::INFINITY,
            None,
            format!("the loop at the box's centre is not Hurwitz (max Re λ = {re:.4e} 1/s)"),
        );
    }
    let response = Response::new(&ac, &bp, &cq);
    let freqs = crate::robust::frequencies_of(&eig);
    let ms: Vec<DMatrix<C64>> = crate::par::map(&freqs, |&w| response.transfer(w))
        .into_iter()
        .flatten()
        .collect();
    if ms.len() < freqs.len() {
        return out(
            Vec::new(),
            f64::INFINITY,
            None,
            "jωI − A_c is singular".into(),
        );
    }
    let (d, sampled) = scaling_for(&ms, &groups);
    if sampled.is_nan() || sampled >= 1.0 {
        return out(
            d,
            sampled,
            None,
            format!("sampled scaled norm {sampled:.4} ≥ 1: robust stability not shown"),
        );
    }
    let sqrt_d: Vec<f64> = groups.iter().map(|&g| d[g].sqrt()).collect();
    let e = DMatrix::from_fn(bp.nrows(), bp.ncols(), |p, c| bp[(p, c)] / sqrt_d[c]);
    let c = DMatrix::from_fn(cq.nrows(), cq.ncols(), |p, q| cq[(p, q)] * sqrt_d[p]);
    let check = certificate::bounded_real(&ac, &(&e * e.transpose()), &(c.transpose() * &c));
    let status = match &check {
        Some(c) if c.holds => "Riccati inequality holds (Cholesky)".to_string(),
        Some(_) => "Riccati inequality not confirmed by Cholesky".to_string(),
        None => "no stabilising Riccati solution".to_string(),
    };
    out(d, sampled, check, status)
}

/// The envelope certificate with its fallback: gain-scale intervals from wide to narrow on
/// the whole box, then the largest shrink of the box with θ ≡ 1. Returns every attempt
/// (in order) and the index of the one recorded as certified (the whole box) or, when
/// none holds on the whole box, the largest shrink that holds.
pub fn certify_envelope_with_fallback(
    fam: &Family,
    lbox: &LoadBox,
    k: f64,
    k_p: f64,
) -> (Vec<EnvelopeCertificate>, Option<usize>) {
    let mut tried = Vec::new();
    for &gs in &GAIN_BOXES {
        let c = certify_envelope(fam, lbox, 1.0, k, k_p, gs);
        let holds = c.holds;
        tried.push(c);
        if holds {
            return (tried.clone(), Some(tried.len() - 1));
        }
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    let mut best = None;
    for _ in 0..SHRINK_STEPS {
        let f = 0.5 * (lo + hi);
        let c = certify_envelope(fam, &lbox.shrunk(f), f, k, k_p, (1.0, 1.0));
        let holds = c.holds;
        tried.push(c);
        if holds {
            best = Some(tried.len() - 1);
            lo = f;
        } else {
            hi = f;
        }
    }
    (tried, best)
}

#[cfg(test)]
mod tests {
    use super::super::family::testing::{envelope_design, physical};
    use super::super::family::{abscissa, closed_loop_at, loads_of, Family, Loads};
    use super::*;
    use dcmg_fmu::design::Design;

    /// Corners of the box and gain-scale ends, by the FMU crate's assembly: (number of
    /// points, worst max Re λ).
    fn corners_abscissa(
        d: &Design,
        lbox: &LoadBox,
        k: f64,
        kp: f64,
        gs: (f64, f64),
    ) -> (usize, f64) {
        let a = physical(d);
        let n = lbox.len();
        let mut pts: Vec<DVector<f64>> = if n <= 8 {
            (0..1u64 << n).map(|c| lbox.corner(c)).collect()
        } else {
            let mut s = 99u64;
            (0..24)
                .map(|_| {
                    let t: Vec<f64> = (0..n)
                        .map(|_| {
                            s = s
                                .wrapping_mul(6364136223846793005)
                                .wrapping_add(1442695040888963407);
                            ((s >> 33) & 1) as f64
                        })
                        .collect();
                    lbox.point(&t)
                })
                .collect()
        };
        pts.push(lbox.centre());
        let worst = pts
            .iter()
            .flat_map(|g| {
                [gs.0, gs.1].map(|t| abscissa(&closed_loop_at(d, &a, g, t * k, t * kp).0))
            })
            .fold(f64::NEG_INFINITY, |w, x| {
                if x.is_nan() {
                    f64::INFINITY
                } else {
                    w.max(x)
                }
            });
        (pts.len() * 2, worst)
    }

    /// The envelope certificate on paper-4dg's physical graph, re-checked at every corner.
    #[test]
    fn envelope_certificate_holds_and_corners_confirm() {
        let d = envelope_design("paper-4dg");
        let Loads::Envelope(lbox, _) = loads_of(&d) else {
            panic!("a robust block")
        };
        let a = physical(&d);
        let fam = Family::new(&d, &a, &DVector::from_column_slice(&lbox.g_nominal));
        let (k, kp) = (3.16, 0.56);
        let (tried, rec) = certify_envelope_with_fallback(&fam, &lbox, k, kp);
        let c = &tried[rec.expect("certified")];
        assert!(c.holds && c.fraction == 1.0, "{c:?}");
        let (points, worst) = corners_abscissa(&d, &lbox, k, kp, c.gain_scale);
        assert!(worst < 0.0, "max Re λ {worst} over {points} corner points");
    }

    /// A box far beyond the envelope (its radius ×40 about the nominal point, so the
    /// corners include strongly negative conductances) is never claimed: no attempt on it
    /// holds, and if a shrink does, the corners of that shrink are Hurwitz.
    #[test]
    fn a_huge_box_is_reported_as_not_certified() {
        let d = envelope_design("paper-4dg");
        let Loads::Envelope(lbox, _) = loads_of(&d) else {
            panic!("a robust block")
        };
        let big = |edge: f64, nom: f64| nom + 40.0 * (edge - nom);
        let huge = LoadBox {
            g_lo: (0..4)
                .map(|i| big(lbox.g_lo[i], lbox.g_nominal[i]))
                .collect(),
            g_hi: (0..4)
                .map(|i| big(lbox.g_hi[i], lbox.g_nominal[i]))
                .collect(),
            g_nominal: lbox.g_nominal.clone(),
        };
        let a = physical(&d);
        let fam = Family::new(&d, &a, &DVector::from_column_slice(&huge.g_nominal));
        let (k, kp) = (3.16, 0.56);
        // the huge box is genuinely not stable at some corner
        let (_, worst) = corners_abscissa(&d, &huge, k, kp, (1.0, 1.0));
        assert!(worst >= 0.0, "{worst}");
        let (tried, rec) = certify_envelope_with_fallback(&fam, &huge, k, kp);
        assert!(
            tried.iter().filter(|c| c.fraction >= 1.0).all(|c| !c.holds),
            "{tried:?}"
        );
        if let Some(i) = rec {
            let c = &tried[i];
            assert!(c.fraction < 1.0 && c.holds);
            let (_, w) = corners_abscissa(&d, &c.lbox, k, kp, (1.0, 1.0));
            assert!(w < 0.0, "shrink {} certified but max Re λ {w}", c.fraction);
        }
    }
}
