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
    /// certified (1 = all of it; 0 = none, then `certificate` is the nominal point's try).
    pub fraction: f64,
    /// The certificate on `requested.shrunk(fraction)`, or why there is none.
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

/// The robust certificate of `gains` with scaling `d` on the box `lbox.shrunk(f)`, or why
/// there is none.
pub(super) fn certify_box(
    microgrid: &Microgrid,
    gains: &Gains,
    d: &[f64],
    lbox: &LoadBox,
    f: f64,
) -> Result<RobustCertificate, String> {
    let b = lbox.shrunk(f);
    let sys = error_system_with_loads(microgrid, &b.centre(), gains);
    let eig: Vec<_> = eigenvalues(&sys.A).iter().copied().collect();
    let cv = voltage_output(microgrid);
    let r = b.radius();
    let bound = robust::robust_bound(&sys.A, &sys.E, &cv, &r, d, &eig, ROBUST_TOL)
        .map_err(|e| e.to_string())?;
    Ok(robust::certify(&sys.A, &sys.E, &cv, &r, d, bound))
}

/// Prove the robust bound of `gains` (scaling `d`) on the requested envelope, or on the
/// largest homothetic shrink of it about the nominal point that holds (bisection from the
/// shrink `known` the search ran on, [`FRACTION_STEPS`] steps), then check it at corners and
/// interior points ([`robust::check_points`]).
pub(super) fn certify_envelope(
    microgrid: &Microgrid,
    gains: &Gains,
    d: &[f64],
    known: f64,
    seed: u64,
) -> EnvelopeOutcome {
    let requested = LoadBox::of(microgrid);
    let source = if microgrid.conductance_box().default {
        "default"
    } else {
        "file"
    };
    let holds = |f: f64| {
        let c = certify_box(microgrid, gains, d, &requested, f);
        let ok = c.as_ref().is_ok_and(|c| c.holds());
        (ok, c)
    };
    let (mut fraction, mut certificate) = (1.0, holds(1.0).1);
    if !certificate.as_ref().is_ok_and(|c| c.holds()) {
        // bisection on [lo, hi]: lo holds (or is 0), hi does not
        let (mut lo, mut hi) = (0.0, 1.0);
        let mut best: Option<(f64, Result<RobustCertificate, String>)> = None;
        if known < 1.0 {
            let (ok, c) = holds(known);
            if ok {
                lo = known;
                best = Some((known, c));
            } else {
                hi = known;
            }
        }
        for _ in 0..FRACTION_STEPS {
            let mid = 0.5 * (lo + hi);
            let (ok, c) = holds(mid);
            if ok {
                lo = mid;
                best = Some((mid, c));
            } else {
                hi = mid;
            }
        }
        match best {
            Some((f, c)) => (fraction, certificate) = (f, c),
            None => fraction = 0.0,
        }
    }
    let checks = robust::check_points(microgrid, gains, &requested.shrunk(fraction), seed);
    EnvelopeOutcome {
        requested,
        source,
        fraction,
        certificate,
        checks,
    }
}
