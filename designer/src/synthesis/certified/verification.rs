//! The envelope certificate of the final gains: the robust bound proved on the requested
//! box or on the largest homothetic shrink of it that holds, and its point checks.

use crate::linalg::eigenvalues;
use crate::robust::{self, LoadBox, RobustCertificate};
use dcmg_fmu::model::equations::{error_system_with_loads, voltage_output, Gains};
use dcmg_fmu::Microgrid;

/// The outcome of [`certify_envelope`]: the box the bound is proved on and the checks.
#[derive(Debug, Clone)]
pub struct EnvelopeOutcome {
    /// The box the design was asked to hold for.
    pub requested: LoadBox,
    /// Where it came from: `file` (the microgrid's `envelope` entries) or `default`.
    pub source: &'static str,
    /// The largest homothetic shrink of `requested` about the nominal point that is
    /// certified (1 = all of it; else the largest shrink with a moderate bound; 0 = none).
    pub fraction: f64,
    /// The cap on the bound of a shrunk box (`MODERATE_FACTOR · γ_v`; +∞ if γ_v is not
    /// known).
    pub gamma_cap: f64,
    /// Why the whole box is not certified (when `fraction < 1`).
    pub whole_box_failure: Option<String>,
    /// The certificate on `requested.shrunk(fraction)` (with fraction 0: the whole box's
    /// failed try), or why there is none.
    pub certificate: Result<RobustCertificate, String>,
    /// The a-posteriori check at corners and interior points of the certified box.
    pub checks: robust::PointChecks,
}

impl EnvelopeOutcome {
    /// The whole requested box is certified.
    pub fn holds_fully(&self) -> bool {
        self.fraction >= 1.0 && self.holds()
    }

    /// A certificate holds (on the whole box or on the shrink `fraction`).
    pub fn holds(&self) -> bool {
        self.certificate.as_ref().is_ok_and(|c| c.holds())
    }

    /// The certified box.
    pub fn certified_box(&self) -> LoadBox {
        self.requested.shrunk(self.fraction)
    }
}

/// Relative tolerance of the exact robust bound's iteration.
pub(super) const ROBUST_TOL: f64 = 1e-7;

/// Bisection steps of the largest certified shrink of the envelope (resolution 2⁻¹⁰).
pub(super) const FRACTION_STEPS: usize = 10;

/// A shrink of the envelope counts as certified only with a *moderate* bound:
/// `γ_env ≤ MODERATE_FACTOR · γ_v`, γ_v the certified voltage gain of the same gains at
/// the nominal loads (the limit of the bound as the box shrinks onto the nominal point, see
/// [`certify_envelope`]). Near the edge of certifiability the bound grows without limit
/// (γ_env of several hundred where the sampled worst case over the box is below 10), and a
/// larger box with such a bound says less than a smaller one with a bound near γ_v.
/// Designs certified over the whole envelope have γ_env/γ_v ≈ 1.4–1.6 (paper-4dg,
/// paper-10dg, 100 DGs); the whole box itself is accepted with any bound (it is what was
/// asked for).
pub const MODERATE_FACTOR: f64 = 4.0;

/// The robust certificate of `gains` with scaling `d` on the box `b`, or why there is none.
pub(super) fn certify_box(
    microgrid: &Microgrid,
    gains: &Gains,
    d: &[f64],
    b: &LoadBox,
) -> Result<RobustCertificate, String> {
    let sys = error_system_with_loads(microgrid, &b.centre(), gains);
    let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
    let cv = voltage_output(microgrid);
    let r = b.radius();
    let bound = robust::robust_bound(&sys.A, &sys.E, &cv, &r, d, &eig, ROBUST_TOL)
        .map_err(|e| e.to_string())?;
    Ok(robust::certify(&sys.A, &sys.E, &cv, &r, d, bound))
}

/// `file` (the microgrid's `envelope` entries) or `default`.
fn source_of(microgrid: &Microgrid) -> &'static str {
    if microgrid.conductance_box().default {
        "default"
    } else {
        "file"
    }
}

/// [`certify_envelope`] on the whole requested box only: its outcome if the certificate
/// holds there (a whole box needs no cap), else the whole box's certificate or why there is
/// none, for [`certify_envelope`] to go on from without computing it again.
pub(super) fn certify_whole_envelope(
    microgrid: &Microgrid,
    gains: &Gains,
    d: &[f64],
    known: f64,
    seed: u64,
) -> Result<EnvelopeOutcome, Result<RobustCertificate, String>> {
    let requested = LoadBox::of(microgrid);
    let known = if known > 0.0 { known } else { 1.0 };
    let scaled: Vec<f64> = d.iter().map(|x| x / known).collect();
    let whole = certify_box(microgrid, gains, &scaled, &requested);
    if !whole.as_ref().is_ok_and(|c| c.holds()) {
        return Err(whole);
    }
    // (the box `certify_envelope` checks: `shrunk(1)` may differ from it in the last bit)
    let checks = robust::check_points(microgrid, gains, &requested.shrunk(1.0), seed);
    Ok(EnvelopeOutcome {
        requested,
        source: source_of(microgrid),
        fraction: 1.0,
        gamma_cap: f64::INFINITY,
        whole_box_failure: None,
        certificate: whole,
        checks,
    })
}

/// Prove the robust bound of `gains` on the requested envelope, or on the largest
/// homothetic shrink of it about the nominal point on which it holds with a moderate bound
/// (`γ_env ≤ gamma_cap`, see [`MODERATE_FACTOR`]; [`robust::largest_certified_shrink`]:
/// the whole box, then the shrink `known` the search ran on, then [`FRACTION_STEPS`]
/// bisection steps), then check it at corners and interior points
/// ([`robust::check_points`]).
///
/// The scaling: `d` is the search's, optimised on the box shrunk by `known`; on the box
/// shrunk by f it is `d · f/known`. The uncertainty channel's terms of the Riccati
/// inequality scale as `B_p D⁻¹ B_pᵀ ∝ f²/t` and `C_qᵀ D C_q ∝ t` under `r → f r`,
/// `D → t D`, so `t ∝ f` keeps their balance, and the bound tends to the nominal gain γ_v
/// as f → 0 (with a fixed D it would tend to `‖(I + D)^{1/2} G‖∞`).
///
/// `whole`: the whole box's certificate if already computed ([`certify_whole_envelope`]).
pub(super) fn certify_envelope(
    microgrid: &Microgrid,
    gains: &Gains,
    d: &[f64],
    known: f64,
    gamma_cap: f64,
    seed: u64,
    whole: Option<Result<RobustCertificate, String>>,
) -> EnvelopeOutcome {
    let requested = LoadBox::of(microgrid);
    let source = source_of(microgrid);
    let known = if known > 0.0 { known } else { 1.0 };
    let mut whole = whole;
    let found =
        robust::largest_certified_shrink(&requested, FRACTION_STEPS, Some(known), |b, f| {
            let c = match (&whole, f >= 1.0) {
                (Some(c), true) => c.clone(),
                _ => {
                    let scaled: Vec<f64> = d.iter().map(|x| x * f / known).collect();
                    certify_box(microgrid, gains, &scaled, b)
                }
            };
            let moderate = f >= 1.0 || c.as_ref().is_ok_and(|c| c.gamma <= gamma_cap);
            if f >= 1.0 {
                whole = Some(c.clone());
            }
            c.ok().filter(|c| c.holds() && moderate)
        });
    let whole = whole.expect("the whole box is tried first");
    let whole_box_failure = match &whole {
        Ok(c) if c.holds() => None,
        Ok(c) => Some(format!(
            "the Riccati check fails at gamma_env = {:.6} (lambda_min(P) = {:.3e}, lambda_min(-R(P)) = {:.3e})",
            c.gamma, c.check.p_min_eig, c.check.lmi_min_eig
        )),
        Err(why) => Some(why.clone()),
    };
    let (fraction, certificate) = match found {
        Some((f, c)) => (f, Ok(c)),
        None => (0.0, whole),
    };
    let checks = robust::check_points(microgrid, gains, &requested.shrunk(fraction), seed);
    EnvelopeOutcome {
        requested,
        source,
        fraction,
        gamma_cap,
        whole_box_failure,
        certificate,
        checks,
    }
}
