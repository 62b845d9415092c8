//! The start of the search: the start gains and what they fix (γ₀, σ₀, σ_floor, the
//! all-states reference and cap, λ), and over an envelope the box the search runs on.

use super::objective::{evaluate, evaluate_envelope, EnvelopeObjective};
use super::structure::Structure;
use super::{CertifiedSettings, Envelope};
use crate::error::DesignError;
use crate::linalg::is_hurwitz;
use crate::robust::LoadBox;
use crate::verify;
use dcmg_fmu::model::equations::voltage_output;
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;

/// The search problem: the parametrisation, its start point θ₀ and the constraints and
/// weights derived from the start.
pub(super) struct Search<'a> {
    pub(super) microgrid: &'a Microgrid,
    pub(super) structure: Structure,
    /// The output matrix of the objective's z = Ṽ.
    pub(super) c: DMatrix<f64>,
    /// Over an envelope: the box and the cap.
    pub(super) envelope: Option<EnvelopeObjective>,
    /// Over an envelope: the requested box (the search's box is a shrink of it).
    pub(super) requested: Option<LoadBox>,
    /// Over an envelope with no robustly stable start: why the nominal-only search ran.
    pub(super) fallback: Option<String>,
    /// θ of the start: the start gains, K = 0, D = I.
    pub(super) theta0: Vec<f64>,
    /// γ₀, the objective's norm term at the start.
    pub(super) gamma_start: f64,
    /// Decay rate σ₀ of the start (1/s).
    pub(super) decay_start: f64,
    /// The decay-rate floor σ_floor (1/s).
    pub(super) decay_floor: f64,
    /// The all-states norm of the start's local gains with K = 0.
    pub(super) all_reference: f64,
    /// The cap on the all-states estimate along the search (nominal designs).
    pub(super) all_cap: f64,
    /// The L1 weight λ.
    pub(super) lambda: f64,
    /// Over an envelope: the start [`crate::tuning::envelope_start`] chose.
    pub(super) envelope_start: Option<crate::tuning::EnvelopeStart>,
    /// The start's limit on the virtual resistance |kC| (in units of Z₀).
    pub(super) kc_limit_per_z0: f64,
}

impl<'a> Search<'a> {
    /// The start point and what follows from it (γ₀, σ₀, σ_floor, the all-states reference
    /// and cap, λ). Nominal designs: common PI gains tuned on the networked loop (see
    /// `tuning`; an isolated-DG tuning leaves modes near −0.06 1/s that the decay floor would
    /// then protect), no consensus. Envelope designs: [`crate::tuning::envelope_start`] on
    /// the requested box, or on the largest of its shrinks by 1/2, 1/4, … it holds on, with
    /// |kC| ≤ `kc_limit_per_z0` Z₀.
    pub(super) fn start(
        microgrid: &'a Microgrid,
        settings: &CertifiedSettings,
        kc_limit_per_z0: f64,
    ) -> Result<Self, DesignError> {
        let n = microgrid.n_dgs();
        let c = voltage_output(microgrid);
        let nominal = || {
            let pi = crate::tuning::robust_common_pi(microgrid, 0.1);
            let gains = (vec![pi.kp; n], vec![pi.ki; n], vec![0.0; n]);
            Structure::new(microgrid, settings, gains, false)
        };
        let mut fallback = None;
        let mut envelope_start = None;
        let (structure, envelope) = match settings.envelope {
            Envelope::None => (nominal()?, None),
            Envelope::Auto => {
                let requested = LoadBox::of(microgrid);
                let max_radius = 2.0 * std::f64::consts::PI * settings.max_bandwidth_hz;
                let mut fraction = 1.0;
                // the grid's nominal loops do not depend on the box: computed once
                let mut cache = crate::tuning::StartCache::default();
                let start = loop {
                    let lbox = requested.shrunk(fraction);
                    if let Some(s) = crate::tuning::envelope_start_with(
                        microgrid,
                        &lbox,
                        max_radius,
                        kc_limit_per_z0,
                        &mut cache,
                    ) {
                        break Some(s);
                    }
                    fraction *= 0.5;
                    if fraction < 1.0 / 64.0 {
                        break None;
                    }
                };
                match start {
                    Some(start) => {
                        envelope_start = Some(start);
                        let gains = (vec![start.kp; n], vec![start.ki; n], vec![start.kc; n]);
                        let env = EnvelopeObjective::new(
                            &requested.shrunk(fraction),
                            fraction,
                            max_radius,
                        );
                        (
                            Structure::new(microgrid, settings, gains, true)?,
                            Some((env, requested)),
                        )
                    }
                    // the nominal-only search, and the envelope certificate tried on its
                    // result (the largest certified shrink, possibly none)
                    None => {
                        fallback = Some(format!(
                            "no common (kP, kI, kC) of the start grid (tuning.rs) is robustly stable over even 1/64 of the load envelope within the bandwidth cap of {} Hz: the nominal-only search ran instead",
                            settings.max_bandwidth_hz
                        ));
                        (nominal()?, None)
                    }
                }
            }
        };
        let (envelope, requested) = match envelope {
            Some((e, r)) => (Some(e), Some(r)),
            None => (None, None),
        };
        let theta0 = structure.start_theta();
        let evaluated = match &envelope {
            None => evaluate(microgrid, &structure, &theta0, &c),
            Some(env) => evaluate_envelope(microgrid, &structure, &theta0, &c, env),
        };
        let max_re = evaluated.nominal(microgrid, &structure, &theta0).max_re;
        if !evaluated.sigma.is_finite() || !is_hurwitz(max_re) {
            return Err(DesignError::Infeasible {
                stage: "local",
                reason: format!(
                    "the start gains (see tuning.rs) are not a stable loop (max Re λ = {max_re:.4e} 1/s{})",
                    if is_hurwitz(max_re) {
                        ", and not robustly stable over the search's box"
                    } else {
                        ""
                    }
                ),
            });
        }
        let gamma_start = evaluated.sigma;
        let decay_start = -max_re;
        let decay_floor = settings.decay_fraction * decay_start;
        let all_reference = verify::all_states_norm_without_consensus(
            microgrid,
            &structure.kp0,
            &structure.ki0,
            &structure.kc0,
        );
        // the cap: the K = 0 value of the start, with half the tolerance kept for the
        // certificate; envelope designs have none (their objective is the robust level)
        let all_cap = if envelope.is_some() {
            f64::INFINITY
        } else {
            all_reference * (1.0 + 0.3 * settings.all_gain_tolerance)
        };
        let lambda = settings.link_weight * gamma_start;
        Ok(Self {
            microgrid,
            structure,
            c,
            envelope,
            requested,
            theta0,
            gamma_start,
            decay_start,
            decay_floor,
            all_reference,
            all_cap,
            lambda,
            fallback,
            envelope_start,
            kc_limit_per_z0,
        })
    }
}
