//! The parametrisation θ ↦ gains (and, over an envelope, the scaling D) of the certified
//! search, and the chain rule from ∂f/∂A to ∂f/∂θ.
//!
//! Uses: `synthesis::graph` (the consensus pairs the candidates allow, with their L1
//! factors c_ij), `error`. Used by the other `certified` modules.

use super::CertifiedSettings;
use crate::error::DesignError;
use crate::synthesis::graph::{candidates, consensus_pairs};
use dcmg_fmu::model::equations::{int_index, it_index, v_index, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;

/// The parametrisation θ ↦ gains (and, over an envelope, the scaling D).
///
/// θ = [kP_i/kP_scale,i, kI_i/kI_scale,i, (kC_i/kC_scale,i) | k_ij/k_scale | (ln d_i)]: the
/// local block when the local gains are re-tuned (kC only with current feedback), the links
/// the candidates allow in the order of `pairs`, and the scaling's logarithms over an
/// envelope.
pub(super) struct Structure {
    pub(super) n: usize,
    /// Allowed directed pairs (i listens to j) with their L1 cost factor c_ij
    /// ([`consensus_pairs`] of the candidates; none without consensus).
    pub(super) pairs: Vec<(usize, usize, f64)>,
    pub(super) kp_scale: Vec<f64>,
    pub(super) ki_scale: Vec<f64>,
    pub(super) kc_scale: Vec<f64>,
    pub(super) k_scale: f64,
    pub(super) retune_local: bool,
    /// kC is a decision variable (envelope designs re-tuning the local gains).
    pub(super) current_feedback: bool,
    /// θ ends with ln d (envelope designs).
    pub(super) scaling: bool,
    pub(super) kp0: Vec<f64>,
    pub(super) ki0: Vec<f64>,
    pub(super) kc0: Vec<f64>,
    pub(super) l_t: Vec<f64>,
    pub(super) rated: Vec<f64>,
}

impl Structure {
    /// The parametrisation around the start gains `(kp0, ki0, kc0)`; `envelope` adds kC (if
    /// the local gains are re-tuned) and ln d. Fails only on invalid candidates.
    pub(super) fn new(
        microgrid: &Microgrid,
        settings: &CertifiedSettings,
        (kp0, ki0, kc0): (Vec<f64>, Vec<f64>, Vec<f64>),
        envelope: bool,
    ) -> Result<Self, DesignError> {
        let n = microgrid.n_dgs();
        let rated: Vec<f64> = microgrid.i_rated().iter().copied().collect();
        let pairs = if settings.consensus {
            consensus_pairs(&candidates(
                microgrid,
                settings.graph,
                settings.soft_factor,
            )?)
        } else {
            Vec::new()
        };
        // k_ij / (P_nj L_ti) comparable with R_ti / L_ti when k ≈ R_t P_n: scale k by
        // the mean of R_t · I_rated · 10 (one unit of θ is a strong link).
        let k_scale = 10.0
            * microgrid
                .dgs
                .iter()
                .zip(&rated)
                .map(|(d, r)| d.r_t * r)
                .sum::<f64>()
            / n as f64;
        Ok(Self {
            n,
            pairs,
            kp_scale: kp0.iter().map(|k| k.abs().max(0.1)).collect(),
            ki_scale: ki0.iter().map(|k| k.abs().max(0.1)).collect(),
            kc_scale: kc0.iter().map(|k| k.abs().max(0.1)).collect(),
            k_scale,
            retune_local: settings.retune_local,
            current_feedback: envelope && settings.retune_local,
            scaling: envelope,
            kp0,
            ki0,
            kc0,
            l_t: microgrid.dgs.iter().map(|d| d.l_t).collect(),
            rated,
        })
    }

    /// θ of the start gains with K = 0 and D = I.
    pub(super) fn start_theta(&self) -> Vec<f64> {
        let n = self.n;
        let mut theta0 = vec![0.0; self.scales().end];
        if self.retune_local {
            for i in 0..n {
                theta0[i] = self.kp0[i] / self.kp_scale[i];
                theta0[n + i] = self.ki0[i] / self.ki_scale[i];
                if self.current_feedback {
                    theta0[2 * n + i] = self.kc0[i] / self.kc_scale[i];
                }
            }
        }
        theta0
    }

    /// The indices of θ's link entries (those the L1 term and the pruning act on).
    pub(super) fn links(&self) -> std::ops::Range<usize> {
        self.n_local()..self.n_local() + self.pairs.len()
    }

    /// The indices of θ's ln d entries (empty for nominal designs).
    pub(super) fn scales(&self) -> std::ops::Range<usize> {
        let start = self.links().end;
        start..start + if self.scaling { self.n } else { 0 }
    }

    pub(super) fn n_local(&self) -> usize {
        match (self.retune_local, self.current_feedback) {
            (false, _) => 0,
            (true, false) => 2 * self.n,
            (true, true) => 3 * self.n,
        }
    }

    pub(super) fn gains(&self, theta: &[f64]) -> Gains {
        let n = self.n;
        let (kp, ki) = if self.retune_local {
            (
                (0..n).map(|i| theta[i] * self.kp_scale[i]).collect(),
                (0..n).map(|i| theta[n + i] * self.ki_scale[i]).collect(),
            )
        } else {
            (self.kp0.clone(), self.ki0.clone())
        };
        let kc = if self.current_feedback {
            (0..n)
                .map(|i| theta[2 * n + i] * self.kc_scale[i])
                .collect()
        } else {
            self.kc0.clone()
        };
        let mut k = DMatrix::zeros(n, n);
        let off = self.n_local();
        for (p, &(i, j, _)) in self.pairs.iter().enumerate() {
            k[(i, j)] = theta[off + p] * self.k_scale;
        }
        Gains { kp, ki, kc, k }
    }

    /// The scaling d = exp(ln d) (all ones for nominal designs).
    pub(super) fn scaling_of(&self, theta: &[f64]) -> Vec<f64> {
        if self.scaling {
            theta[self.scales()].iter().map(|x| x.exp()).collect()
        } else {
            vec![1.0; self.n]
        }
    }

    /// ∂f/∂θ from the matrix gradient `g_pq = ∂f/∂A_pq` (given as a closure) and, over an
    /// envelope, `∂f/∂(ln d_i)`.
    pub(super) fn gradient(
        &self,
        g: impl Fn(usize, usize) -> f64,
        log_d: Option<&[f64]>,
    ) -> Vec<f64> {
        let n = self.n;
        let mut out = Vec::with_capacity(self.scales().end);
        if self.retune_local {
            for i in 0..n {
                out.push(g(it_index(i), v_index(i)) * self.kp_scale[i] / self.l_t[i]);
            }
            for i in 0..n {
                out.push(g(it_index(i), int_index(i)) * self.ki_scale[i] / self.l_t[i]);
            }
            if self.current_feedback {
                for i in 0..n {
                    out.push(g(it_index(i), it_index(i)) * self.kc_scale[i] / self.l_t[i]);
                }
            }
        }
        for &(i, j, _) in &self.pairs {
            let d = g(it_index(i), it_index(j)) / (self.rated[j] * self.l_t[i])
                - g(it_index(i), it_index(i)) / (self.rated[i] * self.l_t[i]);
            out.push(d * self.k_scale);
        }
        if self.scaling {
            out.extend_from_slice(log_d.expect("a scaling gradient over an envelope"));
        }
        out
    }
}
