//! `certified` mode: structured H∞ synthesis of the paper's controller, then a certificate —
//! over the microgrid's load envelope (the default) or at its nominal loads only.
//!
//! Uses: `error`, `settings`, `rng`, `par`, `linalg`, `freq`, `verify`, `robust`,
//! `equilibrium`, `tuning`, `synthesis::graph`, `synthesis::shared`. Used by: `synthesis`.
//!
//! **Over the envelope** (`envelope = auto`): the local layer gains the current feedback
//! kC_i (u_iL = kP_i Ṽ_i + kI_i ṽ_i + kC_i Ĩ_ti; see `tuning` for why the PI alone cannot
//! hold at light or constant-power load), θ also holds kC_i and the diagonal scaling
//! ln d_i of [`crate::robust`], and the objective's first term is the robust level
//! `γ_env(θ, D) = sup_ω γ*(ω)` over the box instead of the nominal norm: the search
//! minimises the bound it will certify. Its gradient at a peak is that of
//! [`crate::robust::level_gradient`], mapped through θ as below (∂A[I_ti, I_ti]/∂kC_i =
//! 1/L_ti). Constraints: the nominal loop's decay floor as below, its spectral radius
//! within `2π · max_bandwidth_hz` (an averaged converter model holds well below the
//! switching frequency, and without a cap the voltage norm keeps falling as the gains
//! grow), and robust stability at every sampled frequency (γ* finite). The start is
//! [`crate::tuning::envelope_start`] with D = I; if no grid point holds over the whole box,
//! the search runs on the largest of the boxes shrunk by 1/2, 1/4, … about the nominal
//! point that its start holds on. After the search, [`certify_envelope`] proves the bound
//! on the requested box, or else on the largest homothetic shrink of it on which the bound
//! is *moderate*, γ_env ≤ [`verification::MODERATE_FACTOR`] · γ_v with γ_v the design's
//! certified nominal gain (`robust.fraction`; the edge of certifiability itself comes with
//! bounds of several hundred), and checks it at corners and interior points.
//!
//! The controller keeps the paper's structure: PI loops `u_iL = kP_i Ṽ_i + kI_i ṽ_i`
//! (paper Eq. (10)) and consensus on per-unit currents
//! `u_iG = Σ_j k_ij (Ĩ_tj/P_nj − Ĩ_ti/P_ni)` (Eq. (12)), which is a weighted Laplacian row
//! (`K_I P_n 1 = 0`, it vanishes at proportional sharing) for any k_ij. The decision
//! vector θ holds kP_i, kI_i and k_ij for the directed pairs the microgrid's candidate links
//! allow (`synthesis::graph`: both directions of every candidate {i, j}, L1 factor c_ij its
//! cost; without `communication.candidates`, `--graph hard`: DGs joined by a line, c = 1;
//! `--graph soft`: every ordered pair, non-physical ones at c = `soft_factor`).
//!
//! **Objective** (non-smooth): `F(θ) = ‖T_{w→Ṽ}(θ)‖∞ + λ Σ_ij c_ij |θ_ij|`, with
//! `λ = link_weight · γ_0` (γ_0 the K = 0 value). The H∞ norm is the peak of
//! `σ_max(G(jω))` over a frequency set (0, the imaginary parts of A's 24 least damped
//! oscillatory eigenvalues, a 32-point log grid, evaluated on the reduced system of
//! [`crate::freq`] in parallel, then a golden-section refinement around the up to three
//! best sampled maxima within 5 % of the best); its gradient at the peak is
//! `∂σ/∂A_pq = Re(conj(b_p) a_q)` with `a = (jωI − A)⁻¹ E v`, `b = (jωI − A)⁻ᴴ Cᵀ u`
//! (u, v the top singular vectors), and A is affine in θ. The L1 term is handled by a
//! proximal step (soft thresholding), which sets unneeded links exactly to zero.
//!
//! **Constraints** kept along the way by rejecting steps (the start is feasible):
//! `max Re λ(A) ≤ −(1+10⁻²) σ_floor` with `σ_floor = decay_fraction · σ_0` (σ_0 the decay
//! rate of the start), and (nominal designs) the all-states norm at its sampled frequencies
//! not above the K = 0 value of the start (it peaks at ω = 0 and its DC value does not
//! depend on k); the design then requires the computed all-states norm within
//! `all_gain_tolerance` of that value (its certified bound may sit a few per cent above the
//! norm on large grids, so the bound is not what is compared).
//!
//! **Steps** of [`synthesize`]: the parametrisation θ ↦ gains (`Structure::new`), the start
//! point and what it fixes (γ_0, σ_floor, the all-states cap, λ: `Search::start`), one
//! proximal-gradient run from θ_0 and one from each of a few random consensus gains
//! (`Search::descend`, `Search::restarts`), pruning of links below
//! `prune_relative · max|k|` (`prune`). Over an envelope, a search whose final gains are
//! not feasible over the whole requested box is run once more from a start allowed a
//! larger virtual resistance (|kC| ≤ 32 Z₀ instead of 8 Z₀), and the search whose box is
//! larger is kept ([`attempt`]: a design whose first search reaches the whole box is the
//! single search's). Then [`crate::verify`] computes the exact norms
//! (Hamiltonian iteration) and the Riccati bounded-real certificates of the final gains,
//! and the reported γ is the certified bound. [`certified_design`] wraps it with the
//! equilibrium into a design file.
//!
//! **Files** (one named step each): [`structure`] (θ ↦ gains), [`objective`] (the
//! objective's value and gradient at θ: the nominal σ peak or the robust level), [`start`]
//! (the start point and the search problem it fixes), [`descent`] (the proximal-gradient
//! runs, restarts and pruning), [`continuation`] (growing a shrunk box), [`attempt`] (one
//! search from start to final θ, and the second with the wider kC limit), [`verification`]
//! (the envelope certificate and its point checks), [`design`] (the design file).

mod attempt;
mod continuation;
mod descent;
pub mod design;
mod objective;
mod start;
mod structure;
#[cfg(test)]
mod tests;
pub mod verification;

pub use design::certified_design;
pub use verification::EnvelopeOutcome;

use super::graph::Graph;
use crate::certificate;
use crate::error::DesignError;
use crate::settings::{Validate, Validated};
use crate::verify::{self, Output, Verification};
pub use attempt::OtherSearch;
use attempt::Run;
use dcmg_fmu::model::equations::Gains;
use dcmg_fmu::Microgrid;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use verification::certify_envelope;

/// Which loads a certified design holds for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Envelope {
    /// The microgrid's load envelope: its file's `envelope` entries, else FORMAT.md's
    /// default (from no load to rated loading).
    Auto,
    /// The file's nominal loads only (no current feedback; the pre-envelope design).
    None,
}

/// Knobs of the certified synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CertifiedSettings {
    /// The loads the design must hold for.
    pub envelope: Envelope,
    /// Envelope designs: the nominal closed loop's spectral radius stays within
    /// `2π · max_bandwidth_hz` (rad/s).
    pub max_bandwidth_hz: f64,
    pub graph: Graph,
    /// The primary consensus term u_iG is designed (the paper's co-design). Off: K = 0 and
    /// no links, the sharing layer's network being the only communication (`dcmg
    /// synthesize` with the sharing layer; on paper-10dg the 26 consensus links moved
    /// γ_env by 1e-4).
    #[serde(default = "consensus_default")]
    pub consensus: bool,
    /// L1 weight per unit of scaled gain, relative to the K = 0 norm γ_0.
    pub link_weight: f64,
    /// Cost of a non-physical candidate link (soft graph, no `communication.candidates`;
    /// FORMAT.md: > 0).
    pub soft_factor: f64,
    /// The decay-rate floor as a fraction of the start's decay rate.
    pub decay_fraction: f64,
    /// Relative tolerance of the all-states norm against its K = 0 value.
    pub all_gain_tolerance: f64,
    /// Re-tune the local PI gains in the same search.
    pub retune_local: bool,
    /// Proximal-gradient iterations per start.
    pub iterations: usize,
    /// Random restarts (besides the start at k = 0); none without consensus links, where a
    /// restart would repeat the first run.
    pub restarts: usize,
    /// Links with |k| below this fraction of the largest are pruned.
    pub prune_relative: f64,
    /// Seed of the restarts.
    pub seed: u64,
}

fn consensus_default() -> bool {
    true
}

impl Default for CertifiedSettings {
    fn default() -> Self {
        Self {
            envelope: Envelope::Auto,
            max_bandwidth_hz: 500.0,
            graph: Graph::Hard,
            consensus: true,
            link_weight: 0.01,
            soft_factor: 3.0,
            decay_fraction: 0.9,
            all_gain_tolerance: 2e-3,
            retune_local: true,
            iterations: 120,
            restarts: 1,
            prune_relative: 1e-3,
            seed: 1,
        }
    }
}

impl Validate for CertifiedSettings {
    fn validate(&self) -> Result<(), String> {
        let pos = |v: f64, name: &str| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be finite and ≥ 0, got {v}"))
            }
        };
        pos(self.link_weight, "link_weight")?;
        pos(self.all_gain_tolerance, "all_gain_tolerance")?;
        pos(self.prune_relative, "prune_relative")?;
        if !(self.max_bandwidth_hz.is_finite() && self.max_bandwidth_hz > 0.0) {
            return Err(format!(
                "max_bandwidth_hz must be finite and > 0, got {}",
                self.max_bandwidth_hz
            ));
        }
        // a candidate link's cost (FORMAT.md)
        if !(self.soft_factor.is_finite() && self.soft_factor > 0.0) {
            return Err(format!(
                "soft_factor must be finite and > 0 (a candidate link's cost), got {}",
                self.soft_factor
            ));
        }
        if !(self.decay_fraction.is_finite() && (0.0..1.0).contains(&self.decay_fraction)) {
            return Err(format!(
                "decay_fraction must be in [0, 1), got {}",
                self.decay_fraction
            ));
        }
        Ok(())
    }
}

/// The synthesis result, before it becomes a design file.
#[derive(Debug, Clone)]
pub struct CertifiedResult {
    pub gains: Gains,
    pub verification: Verification,
    /// The objective's norm term at the start (γ_0: the nominal voltage norm, or the robust
    /// level over the envelope).
    pub gamma_start: f64,
    /// The all-states norm of the start's local gains with K = 0 (the nominal designs' cap).
    pub all_reference: f64,
    /// The decay-rate floor σ_floor (1/s).
    pub decay_floor: f64,
    /// Decay rate of the start.
    pub decay_start: f64,
    /// Search iterations used over all starts.
    pub iterations: usize,
    pub links_before_pruning: usize,
    /// Whether the computed all-states norm stays within tolerance of the K = 0 value.
    pub all_within_reference: bool,
    /// That tolerance (relative).
    pub all_gain_tolerance: f64,
    /// The envelope certificate (envelope designs).
    pub envelope: Option<EnvelopeOutcome>,
    /// The shrink of the envelope the search ran on in the end (1 = all of it).
    pub search_fraction: f64,
    /// The shrink of the envelope the search started on.
    pub start_fraction: f64,
    /// Over an envelope: why the nominal-only search ran instead (no robustly stable start).
    pub envelope_fallback: Option<String>,
    /// The scaling D the search ended with (all ones for nominal designs).
    pub scaling: Vec<f64>,
    /// The common start gains (kP, kI, kC).
    pub start: [f64; 3],
    /// Over an envelope: the start grid's choice and extent.
    pub envelope_start: Option<crate::tuning::EnvelopeStart>,
    /// Wall-clock seconds of the start (the envelope start's grid, γ₀, the references).
    pub start_seconds: f64,
    /// Wall-clock seconds of the search and of the verification.
    pub search_seconds: f64,
    pub verify_seconds: f64,
    /// Wall time of the envelope certificate and its point checks (s).
    pub envelope_seconds: f64,
    /// The start's limit on the virtual resistance |kC| of the kept search (units of Z₀).
    pub kc_limit_per_z0: f64,
    /// Over an envelope: the other search, when the first could not reach the whole box
    /// (`attempt`).
    pub other_search: Option<OtherSearch>,
}

impl CertifiedResult {
    /// The nominal certificate: both gain certificates and the decay floor, and (nominal
    /// designs) the all-states norm within tolerance of its K = 0 value.
    pub fn nominal_holds(&self) -> bool {
        self.verification.holds() && (self.envelope.is_some() || self.all_within_reference)
    }

    /// Everything the `certified` mode promises: the nominal certificate and, over an
    /// envelope, the robust certificate on all of it.
    pub fn holds(&self) -> bool {
        self.nominal_holds() && self.envelope.as_ref().is_none_or(|e| e.holds_fully())
    }

    /// Every promise that does not hold, with its numbers (empty when [`Self::holds`]).
    pub fn failures(&self) -> Vec<String> {
        let v = &self.verification;
        let mut out = Vec::new();
        if let Some(e) = &v.error {
            out.push(format!("verification: {e}"));
        }
        if let Some(why) = &self.envelope_fallback {
            out.push(format!("envelope search: {why}"));
        }
        let gain =
            |name: &str, p: &Option<(certificate::HinfNorm, certificate::GainCertificate)>| {
                match p {
                Some((h, c)) if !c.holds => Some(format!(
                    "{name}: no Riccati certificate for gamma up to {:.6} (H-inf {:.6}, +{:.0e}): lambda_min(P) = {:.3e}, lambda_min(-R(P)) = {:.3e}",
                    c.gamma, h.value(), c.delta, c.p_min_eig, c.lmi_min_eig
                )),
                _ => None,
            }
            };
        out.extend(gain("voltage-gain certificate", &v.performance));
        out.extend(gain("all-states certificate", &v.all));
        if let Some(d) = &v.decay {
            if !d.holds {
                out.push(format!(
                    "decay floor: max Re(eig) = {:.6} 1/s is not below -{:.6} 1/s (short by {:.3e} 1/s)",
                    v.max_real_eig,
                    d.sigma,
                    v.max_real_eig + d.sigma
                ));
            }
        }
        if self.envelope.is_none() && !self.all_within_reference {
            if let Some((h, _)) = &v.all {
                out.push(format!(
                    "all-states norm {:.6} exceeds its K = 0 value {:.6} by {:.3} % (allowed {:.3} %)",
                    h.value(),
                    self.all_reference,
                    100.0 * (h.value() / self.all_reference - 1.0),
                    100.0 * self.all_gain_tolerance
                ));
            }
        }
        if let Some(e) = &self.envelope {
            match &e.certificate {
                Err(why) => out.push(format!(
                    "envelope certificate: none over {:.1} % of the envelope: {why}",
                    100.0 * e.fraction
                )),
                Ok(c) if !c.holds() => out.push(format!(
                    "envelope certificate: the Riccati check fails at gamma_env = {:.6} (lambda_min(P) = {:.3e}, lambda_min(-R(P)) = {:.3e})",
                    c.gamma, c.check.p_min_eig, c.check.lmi_min_eig
                )),
                Ok(c) if e.fraction < 1.0 => out.push(format!(
                    "envelope certificate: holds on {:.1} % of the envelope only (the largest box shrunk about the nominal loads with a moderate bound, gamma_env = {:.6} <= {:.6} = {} x the nominal gain; the whole envelope: {})",
                    100.0 * e.fraction,
                    c.gamma,
                    e.gamma_cap,
                    verification::MODERATE_FACTOR,
                    e.whole_box_failure.as_deref().unwrap_or("not certified")
                )),
                Ok(_) => {}
            }
        }
        out
    }
}

/// Run the structured H∞ search and verify the result: start point, restarts of the
/// proximal-gradient descent, pruning, then [`verify::verify`] of the final gains (exact
/// norms, Riccati and decay certificates), the all-states norm against its reference, and
/// over an envelope [`certify_envelope`].
pub fn synthesize(
    microgrid: &Microgrid,
    settings: &Validated<CertifiedSettings>,
) -> Result<CertifiedResult, DesignError> {
    let (run, other_search) = attempt::best_run(microgrid, settings)?;
    let Run {
        search,
        theta,
        iterations,
        links_before_pruning,
        start_fraction,
        search_fraction,
        start_seconds,
        seconds: search_seconds,
    } = run;
    let gains = search.structure.gains(&theta);
    let scaling = search.structure.scaling_of(&theta);
    let wants_envelope = search.envelope.is_some() || search.fallback.is_some();
    // The verification and the envelope certificate run side by side (each leaves a core
    // idle in its dense eigen-decompositions and Riccati solutions); the verification's
    // parts share the cores the envelope leaves (`verify_beside`). The envelope needs the
    // verified nominal gain only as the moderate cap of a *shrunk* box (the whole box is
    // accepted with any bound): the whole box is tried first, beside the verification, and
    // only when it does not hold is the largest shrink with a moderate bound searched, with
    // the cap, so the outcome is the same as run one after the other.
    let (verification, verify_seconds, whole) = std::thread::scope(|scope| {
        let envelope = wants_envelope.then(|| {
            scope.spawn(|| {
                let t = Instant::now();
                let e = verification::certify_whole_envelope(
                    microgrid,
                    &gains,
                    &scaling,
                    search_fraction,
                    settings.seed,
                );
                (e, t.elapsed().as_secs_f64())
            })
        });
        let t = Instant::now();
        let v = verify::verify_beside(
            microgrid,
            &gains,
            Output::Voltage,
            Some(search.decay_floor),
            usize::from(wants_envelope),
        );
        let seconds = t.elapsed().as_secs_f64();
        let e = envelope.map(crate::par::join);
        (v, seconds, e)
    });
    // the computed norm, not its certified bound (which may sit a few % above it)
    let all_within_reference = verification.all.as_ref().is_some_and(|(h, _)| {
        h.value() <= (1.0 + settings.all_gain_tolerance) * search.all_reference
    });
    // the moderate cap of a shrunk box: relative to the certified nominal gain
    let gamma_v = verification
        .performance
        .as_ref()
        .map_or(
            f64::INFINITY,
            |(h, c)| if c.holds { c.gamma } else { h.value() },
        );
    let cap = verification::MODERATE_FACTOR * gamma_v;
    let (envelope, envelope_seconds) = match whole {
        None => (None, 0.0),
        Some((Ok(mut e), seconds)) => {
            e.gamma_cap = cap;
            (Some(e), seconds)
        }
        Some((Err(whole), seconds)) => {
            let t = Instant::now();
            let e = certify_envelope(
                microgrid,
                &gains,
                &scaling,
                search_fraction,
                cap,
                settings.seed,
                Some(whole),
            );
            (Some(e), seconds + t.elapsed().as_secs_f64())
        }
    };
    Ok(CertifiedResult {
        gains,
        verification,
        gamma_start: search.gamma_start,
        all_reference: search.all_reference,
        decay_floor: search.decay_floor,
        decay_start: search.decay_start,
        iterations,
        links_before_pruning,
        all_within_reference,
        all_gain_tolerance: settings.all_gain_tolerance,
        envelope,
        search_fraction,
        start_fraction,
        envelope_fallback: search.fallback.clone(),
        scaling,
        start: [
            search.structure.kp0[0],
            search.structure.ki0[0],
            search.structure.kc0[0],
        ],
        envelope_start: search.envelope_start,
        start_seconds,
        search_seconds,
        verify_seconds,
        envelope_seconds,
        kc_limit_per_z0: search.kc_limit_per_z0,
        other_search,
    })
}
