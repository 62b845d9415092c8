//! The envelope certificate of the secondary layer (see the parent module's documentation):
//! the scaled bounded-real test on one box and gain-scale interval, and its fallback to the
//! largest certified shrink of the box.

use super::*;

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
    pub status: EnvelopeStatus,
}

/// What one attempt of [`certify_envelope`] found (written into the design file as its
/// `Display` text).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EnvelopeStatus {
    /// The loop at the box's centre is not Hurwitz (its max Re λ, 1/s).
    CentreNotHurwitz { max_re: f64 },
    /// jωI − A_c is singular at a sampled frequency.
    Singular,
    /// The sampled scaled norm is ≥ 1: robust stability not shown.
    NotRobustlyStable { sampled_norm: f64 },
    /// The Riccati inequality holds (Cholesky).
    Holds,
    /// A Riccati solution was found but Cholesky did not confirm the inequality.
    NotConfirmed,
    /// No stabilising Riccati solution.
    NoRiccatiSolution,
}

impl std::fmt::Display for EnvelopeStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::CentreNotHurwitz { max_re } => write!(
                f,
                "the loop at the box's centre is not Hurwitz (max Re λ = {max_re:.4e} 1/s)"
            ),
            Self::Singular => write!(f, "jωI − A_c is singular"),
            Self::NotRobustlyStable { sampled_norm } => write!(
                f,
                "sampled scaled norm {sampled_norm:.4} ≥ 1: robust stability not shown"
            ),
            Self::Holds => write!(f, "Riccati inequality holds (Cholesky)"),
            Self::NotConfirmed => write!(f, "Riccati inequality not confirmed by Cholesky"),
            Self::NoRiccatiSolution => write!(f, "no stabilising Riccati solution"),
        }
    }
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
    let out = |d: Vec<f64>, sampled: f64, check: Option<BoundedReal>, status: EnvelopeStatus| {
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
            EnvelopeStatus::CentreNotHurwitz { max_re: re },
        );
    }
    let response = Response::new(&ac, &bp, &cq);
    let freqs = crate::robust::frequencies_of(&eig);
    let ms: Vec<DMatrix<C64>> = crate::par::map(&freqs, |&w| response.transfer(w))
        .into_iter()
        .flatten()
        .collect();
    if ms.len() < freqs.len() {
        return out(Vec::new(), f64::INFINITY, None, EnvelopeStatus::Singular);
    }
    let (d, sampled) = scaling_for(&ms, &groups);
    if sampled.is_nan() || sampled >= 1.0 {
        return out(
            d,
            sampled,
            None,
            EnvelopeStatus::NotRobustlyStable {
                sampled_norm: sampled,
            },
        );
    }
    let sqrt_d: Vec<f64> = groups.iter().map(|&g| d[g].sqrt()).collect();
    let e = DMatrix::from_fn(bp.nrows(), bp.ncols(), |p, c| bp[(p, c)] / sqrt_d[c]);
    let c = DMatrix::from_fn(cq.nrows(), cq.ncols(), |p, q| cq[(p, q)] * sqrt_d[p]);
    let check = certificate::bounded_real(&ac, &(&e * e.transpose()), &(c.transpose() * &c));
    let status = match &check {
        Some(c) if c.holds => EnvelopeStatus::Holds,
        Some(_) => EnvelopeStatus::NotConfirmed,
        None => EnvelopeStatus::NoRiccatiSolution,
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
    // the whole box with θ ≡ 1 is GAIN_BOXES' last try, which failed: not repeated
    let best = crate::robust::largest_certified_shrink(lbox, SHRINK_STEPS, None, |b, f| {
        if f >= 1.0 {
            return None;
        }
        let c = certify_envelope(fam, b, f, k, k_p, (1.0, 1.0));
        let holds = c.holds;
        tried.push(c);
        holds.then(|| tried.len() - 1)
    });
    (tried, best.map(|(_, i)| i))
}
