//! The certified design file: the equilibrium, the search's result, its certificates and
//! the `robust` block.

use super::verification::EnvelopeOutcome;
use super::{synthesize, CertifiedSettings, OtherSearch};
use crate::equilibrium::EquilibriumSettings;
use crate::error::DesignError;
use crate::robust::LoadBox;
use crate::settings::Validated;
use crate::synthesis::shared::{self, num, Progress};
use crate::verify::{self, Output};
use dcmg_fmu::design::{self, ConductanceEnvelope, Design, Extra, Robust};
use dcmg_fmu::Microgrid;
use serde_json::json;
use std::time::Instant;

/// The design file's `robust` block of an envelope outcome.
fn robust_block(e: &EnvelopeOutcome) -> Robust {
    let envelope = |b: &LoadBox, source: Option<&str>| ConductanceEnvelope {
        g_lo: b.g_lo.clone(),
        g_hi: b.g_hi.clone(),
        source: source.map(str::to_string),
        extra: Default::default(),
    };
    let mut extra = Extra::new();
    extra.insert("g_nominal".into(), json!(e.requested.g_nominal));
    extra.insert("check_method".into(), json!(e.checks.method));
    if e.fraction < 1.0 {
        // the bound a shrunk box had to meet (MODERATE_FACTOR x the nominal gain) and why
        // the whole box is not certified
        extra.insert("moderate_gamma_cap".into(), num(e.gamma_cap));
        if let Some(why) = &e.whole_box_failure {
            extra.insert("whole_envelope".into(), json!(why));
        }
    }
    match &e.certificate {
        Ok(c) => {
            extra.insert(
                "bound".into(),
                json!({
                    "lower": num(c.bound.lower),
                    "upper": num(c.bound.upper),
                    "peak_omega": num(c.bound.omega),
                    "iterations": c.bound.iterations,
                }),
            );
            extra.insert("delta".into(), num(c.delta));
            extra.insert("p_min_eig".into(), num(c.check.p_min_eig));
            extra.insert("relative_margin".into(), num(c.check.relative_margin));
        }
        Err(why) => {
            extra.insert("error".into(), json!(why));
        }
    }
    let cert = e.certificate.as_ref().ok();
    Robust {
        holds: e.holds(),
        envelope: envelope(&e.requested, Some(e.source)),
        fraction: e.fraction,
        certified_box: (e.fraction < 1.0).then(|| envelope(&e.certified_box(), None)),
        method: Some(
            "scaled bounded-real inequality (norm-bound LDI, diagonal D): Riccati at gamma = (1+delta) gamma_env(D), Cholesky of P and of -R(P)".into(),
        ),
        d: cert.map_or_else(|| vec![1.0; e.requested.len()], |c| c.d.clone()),
        gamma: cert.filter(|c| c.holds()).map(|c| c.gamma),
        lmi_min_eig: cert.map(|c| c.check.lmi_min_eig).filter(|x| x.is_finite()),
        checked_points: Some(e.checks.points as u64),
        max_real_eig_checked: Some(e.checks.max_real_eig).filter(|x| x.is_finite()),
        hinf_checked_max: Some(e.checks.hinf_max).filter(|x| x.is_finite()),
        extra,
    }
}

/// What the search not kept did (`attempt`), for the local stage's line.
fn other_search_note(kept_limit: f64, o: &OtherSearch) -> String {
    let what = match &o.error {
        Some(e) => format!("failed ({e})"),
        None => format!(
            "reached {:.1} % of the envelope ({:.1} s)",
            100.0 * o.search_fraction,
            o.seconds
        ),
    };
    if kept_limit > o.kc_limit_per_z0 {
        format!(
            "; the start's |kC| <= {kept_limit} Z0: a first search within {} Z0 {what}",
            o.kc_limit_per_z0
        )
    } else {
        format!(
            "; the first search did not reach the whole envelope, a second with the start's |kC| <= {} Z0 {what} and was not kept",
            o.kc_limit_per_z0
        )
    }
}

/// `certified` mode: equilibrium, structured H∞ search, certificates.
pub fn certified_design(
    microgrid: &Microgrid,
    eq_settings: &Validated<EquilibriumSettings>,
    settings: &Validated<CertifiedSettings>,
    progress: Progress,
) -> Result<Design, DesignError> {
    let t = Instant::now();
    let eq = shared::equilibrium_stage(microgrid, eq_settings, progress)?;
    progress(
        "lines",
        0.0,
        "not used (certified mode needs no line indices)",
    );
    let r = synthesize(microgrid, settings)?;
    let envelope = r.envelope.is_some();
    let objective = if envelope { "gamma_env" } else { "gamma_v" };
    progress(
        "local",
        r.start_seconds,
        &format!(
            "start: common {} with K = 0 ({objective} = {:.4}, decay rate {:.4} 1/s); {}{}",
            if envelope {
                let grid = r.envelope_start.map_or(String::new(), |s| {
                    let [c, p, i] = s.grid;
                    format!(
                        " (start grid of {} points: kC {:.3}..{:.3} Ohm, kP {}..{}, kI {}..{})",
                        s.points, c.0, c.1, p.0, p.1, i.0, i.1
                    )
                });
                format!(
                    "(kP, kI, kC) = ({:.4}, {:.4}, {:.4} Ohm) over {:.1} % of the load envelope{grid}{}",
                    r.start[0],
                    r.start[1],
                    r.start[2],
                    100.0 * r.start_fraction,
                    if r.search_fraction > r.start_fraction {
                        format!(", the search's box grown to {:.1} %", 100.0 * r.search_fraction)
                    } else {
                        String::new()
                    }
                )
            } else {
                "networked PI gains".to_string()
            },
            r.gamma_start,
            r.decay_start,
            if settings.retune_local {
                "re-tuned jointly in the global search"
            } else {
                "kept fixed"
            },
            r.other_search
                .as_ref()
                .map_or(String::new(), |o| other_search_note(r.kc_limit_per_z0, o))
        ),
    );
    let reached = match &r.envelope {
        Some(e) => e.certificate.as_ref().map_or(f64::NAN, |c| c.bound.lower),
        None => r
            .verification
            .performance
            .as_ref()
            .map_or(f64::NAN, |p| p.0.value()),
    };
    progress(
        "global",
        r.search_seconds - r.start_seconds,
        &format!(
            "structured H-inf search: {} iterations, {objective} {:.4} (start) -> {:.4}, {} links kept of {}",
            r.iterations,
            r.gamma_start,
            reached,
            design::links_of(microgrid, &r.gains.k).len(),
            r.links_before_pruning
        ),
    );
    let nominal_holds = r.nominal_holds();
    if let Some(e) = &r.envelope {
        progress(
            "envelope",
            r.envelope_seconds,
            &format!(
                "scaled bounded-real certificate over {:.1} % of the load envelope ({}): {}; checked at {} points: max Re(eig) {:.4} 1/s, max H-inf {:.4}",
                100.0 * e.fraction,
                e.source,
                match &e.certificate {
                    Ok(c) if c.holds() => format!("gamma_env <= {:.4}", c.gamma),
                    Ok(_) => "the Riccati check fails".to_string(),
                    Err(why) => why.clone(),
                },
                e.checks.points,
                e.checks.max_real_eig,
                e.checks.hinf_max
            ),
        );
    }
    progress(
        "verification",
        r.verify_seconds,
        &format!(
            "Hamiltonian H-inf, Riccati + Cholesky certificates at the nominal loads: {}",
            if nominal_holds { "hold" } else { "DO NOT hold" }
        ),
    );
    let mut s = shared::settings_map("certified", eq_settings, settings);
    s.insert("hinf_tol".into(), json!(verify::HINF_TOL));
    s.insert("performance_output".into(), json!("voltage"));
    let mut extra = Extra::new();
    extra.insert("objective".into(), json!(objective));
    extra.insert("gamma_start".into(), num(r.gamma_start));
    extra.insert("all_states_reference_k0".into(), num(r.all_reference));
    extra.insert(
        "all_states_within_reference".into(),
        json!(r.all_within_reference),
    );
    extra.insert("decay_rate_floor".into(), num(r.decay_floor));
    extra.insert("decay_rate_start".into(), num(r.decay_start));
    if let Some(o) = &r.other_search {
        // only where a second search ran (`attempt`): the other designs' files are as before
        extra.insert("start_kc_limit_per_z0".into(), num(r.kc_limit_per_z0));
        extra.insert("search_fraction".into(), num(r.search_fraction));
        extra.insert(
            "other_search".into(),
            json!({
                "kc_limit_per_z0": num(o.kc_limit_per_z0),
                "search_fraction": num(o.search_fraction),
                "seconds": num(o.seconds),
                "error": o.error,
            }),
        );
    }
    let failures = r.failures();
    if !failures.is_empty() {
        extra.insert("failures".into(), json!(failures));
    }
    let lmi = r.verification.performance.as_ref().map(|p| p.1.lmi_min_eig);
    let cert = shared::certificate_block(
        &r.verification,
        Output::Voltage,
        nominal_holds,
        lmi,
        0.0,
        extra,
    );
    // DESIGN-FORMAT.md: in certified mode distributed.gamma is certificate.gamma (the
    // robust bound is robust.gamma)
    let gamma = cert.gamma;
    let holds = r.holds();
    let solver = shared::solver_info(
        "clarabel (equilibrium) + structured H-inf search + Riccati certificate",
        t,
        if holds { "Certified" } else { "NotCertified" },
    );
    let mut d = shared::assemble(microgrid, s, &eq, &r.gains, None, None, gamma, cert, solver);
    d.robust = r.envelope.as_ref().map(robust_block);
    Ok(d)
}
