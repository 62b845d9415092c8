//! From a microgrid to a design file: the stages, their timings, and the `certificate` block.
//!
//! Stages (each reported to a progress callback with its wall-clock time):
//! `equilibrium` (Theorem 1), `lines` (line passivity indices, paper mode), `local`
//! (PI gains), `global` (consensus gains and topology), `verification` (eigenvalues,
//! H∞ norms, Riccati certificates; see [`crate::verify`]).

use crate::certified::{self, CertifiedSettings};
use crate::equilibrium::{self, EquilibriumSettings};
use crate::verify::{Output, Verification};
use crate::DesignError;
use dcmg_fmu::design::{
    self, Certificate, Design, Distributed, Extra, LineIndices, LocalGains, SolverInfo,
};
use dcmg_fmu::model::equations::Gains;
use dcmg_fmu::Microgrid;
use serde_json::{json, Value};
use std::time::Instant;

/// A progress report: stage name, seconds it took, one-line detail.
pub type Progress<'a> = &'a mut dyn FnMut(&str, f64, &str);

fn num(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

/// The `certificate` block from a verification.
pub fn certificate_block(
    v: &Verification,
    output: Output,
    holds: bool,
    lmi_min_eig: Option<f64>,
    slack_trace: f64,
    mut extra: Extra,
) -> Certificate {
    let (gamma, hinf_performance) = match &v.performance {
        Some((h, c)) => {
            extra.insert("performance_certificate".into(), gain_json(h, c));
            (Some(c.gamma), Some(h.value()))
        }
        None => (None, None),
    };
    let (gamma_all, hinf_norm) = match &v.all {
        Some((h, c)) => {
            extra.insert("all_states_certificate".into(), gain_json(h, c));
            (Some(c.gamma), Some(h.value()))
        }
        None => (None, None),
    };
    if let Some(d) = &v.decay {
        extra.insert(
            "decay_certificate".into(),
            json!({
                "sigma": num(d.sigma),
                "holds": d.holds,
                "p_min_eig": num(d.p_min_eig),
                "lmi_min_eig": num(d.lmi_min_eig),
            }),
        );
    }
    if let Some(e) = &v.error {
        extra.insert("error".into(), json!(e));
    }
    Certificate {
        holds,
        performance_output: output.name().into(),
        gamma,
        hinf_performance,
        gamma_all,
        hinf_norm,
        max_real_eig: v.max_real_eig,
        lmi_min_eig,
        slack_trace,
        extra,
    }
}

fn gain_json(h: &crate::certificate::HinfNorm, c: &crate::certificate::GainCertificate) -> Value {
    json!({
        "method": "Riccati (sign function) at gamma = (1+delta) hinf, Cholesky of P and of -(A'P+PA+PEE'P/gamma^2+C'C)",
        "hinf_lower": num(h.lower),
        "hinf_upper": num(h.upper),
        "peak_omega": num(h.omega),
        "gamma": num(c.gamma),
        "delta": num(c.delta),
        "p_min_eig": num(c.p_min_eig),
        "lmi_min_eig": num(c.lmi_min_eig),
        "relative_margin": num(c.relative_margin),
        "holds": c.holds,
    })
}

/// The parts every design shares.
#[allow(clippy::too_many_arguments)]
pub fn assemble(
    microgrid: &Microgrid,
    settings: serde_json::Map<String, Value>,
    eq: &equilibrium::EquilibriumSolution,
    gains: &Gains,
    local_indices: Option<&[(f64, f64)]>,
    line_indices: Option<&[(f64, f64)]>,
    gamma: Option<f64>,
    certificate: Certificate,
    solver: SolverInfo,
) -> Design {
    let n = microgrid.n_dgs();
    Design {
        schema: design::SCHEMA.to_string(),
        microgrid: microgrid.clone(),
        settings,
        equilibrium: eq.to_block(),
        local: (0..n)
            .map(|i| LocalGains {
                kp: gains.kp[i],
                ki: gains.ki[i],
                nu: local_indices.map(|x| x[i].0),
                rho: local_indices.map(|x| x[i].1),
                extra: Default::default(),
            })
            .collect(),
        lines: (0..microgrid.n_lines())
            .map(|l| LineIndices {
                nu: line_indices.map(|x| x[l].0),
                rho: line_indices.map(|x| x[l].1),
                extra: Default::default(),
            })
            .collect(),
        distributed: Distributed {
            k: (0..n)
                .map(|i| (0..n).map(|j| gains.k[(i, j)]).collect())
                .collect(),
            links: design::links_of(microgrid, &gains.k),
            gamma,
            extra: Default::default(),
        },
        certificate,
        solver,
        secondary: None,
        extra: Default::default(),
    }
}

/// `certified` mode: equilibrium, structured H∞ search, certificate.
pub fn certified_design(
    microgrid: &Microgrid,
    eq_settings: &EquilibriumSettings,
    settings: &CertifiedSettings,
    progress: Progress,
) -> Result<Design, DesignError> {
    settings.validate().map_err(DesignError::Settings)?;
    let t = Instant::now();
    let eq = equilibrium::solve(microgrid, eq_settings)?;
    progress(
        "equilibrium",
        t.elapsed().as_secs_f64(),
        &format!("Theorem 1 QP {} (I_s = {:.4})", eq.status, eq.i_s),
    );
    progress(
        "lines",
        0.0,
        "not used (certified mode needs no line indices)",
    );
    let r = certified::synthesize(microgrid, settings)?;
    progress(
        "local",
        0.0,
        &format!(
            "start: triple-pole PI gains with K = 0 (gamma_v = {:.4}, decay rate {:.4} 1/s); {}",
            r.gamma_start,
            r.decay_start,
            if settings.retune_local {
                "re-tuned jointly in the global search"
            } else {
                "kept fixed"
            }
        ),
    );
    progress(
        "global",
        r.search_seconds,
        &format!(
            "structured H-inf search: {} iterations, gamma_v {:.4} (K = 0 start) -> {:.4}, {} links kept of {}",
            r.iterations,
            r.gamma_start,
            r.verification
                .performance
                .as_ref()
                .map(|p| p.0.value())
                .unwrap_or(f64::NAN),
            design::links_of(microgrid, &r.gains.k).len(),
            r.links_before_pruning
        ),
    );
    let holds = r.holds();
    progress(
        "verification",
        r.verify_seconds,
        &format!(
            "Hamiltonian H-inf, Riccati + Cholesky certificates: {}",
            if holds { "hold" } else { "DO NOT hold" }
        ),
    );
    let mut s = serde_json::Map::new();
    s.insert("mode".into(), json!("certified"));
    s.insert("alpha_v".into(), json!(eq_settings.alpha_v));
    s.insert("alpha_i".into(), json!(eq_settings.alpha_i));
    if let Value::Object(m) = serde_json::to_value(settings).expect("settings serialise") {
        s.extend(m);
    }
    s.insert("hinf_tol".into(), json!(crate::verify::HINF_TOL));
    s.insert("performance_output".into(), json!("voltage"));
    let mut extra = Extra::new();
    extra.insert("gamma_start".into(), num(r.gamma_start));
    extra.insert("all_states_reference_k0".into(), num(r.all_reference));
    extra.insert(
        "all_states_within_reference".into(),
        json!(r.all_within_reference),
    );
    extra.insert("decay_rate_floor".into(), num(r.decay_floor));
    extra.insert("decay_rate_start".into(), num(r.decay_start));
    let lmi = r.verification.performance.as_ref().map(|p| p.1.lmi_min_eig);
    let cert = certificate_block(&r.verification, Output::Voltage, holds, lmi, 0.0, extra);
    let gamma = cert.gamma;
    let solver = SolverInfo {
        name: "clarabel (equilibrium) + structured H-inf search + Riccati certificate".into(),
        seconds: t.elapsed().as_secs_f64(),
        status: if holds { "Certified" } else { "NotCertified" }.into(),
        extra: Default::default(),
    };
    Ok(assemble(
        microgrid, s, &eq, &r.gains, None, None, gamma, cert, solver,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Designs written by both modes parse back through the FMU's own reader.
    #[test]
    fn designs_round_trip_through_the_fmu_reader() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-4dg.json");
        let m = Microgrid::from_path(&path).unwrap();
        let mut stages = Vec::new();
        let mut log = |s: &str, _: f64, _: &str| stages.push(s.to_string());
        let c = certified_design(
            &m,
            &EquilibriumSettings::default(),
            &CertifiedSettings::default(),
            &mut log,
        )
        .unwrap();
        let p = crate::paper::paper_design(
            &m,
            &EquilibriumSettings::default(),
            &crate::paper::PaperSettings::default(),
            &mut log,
        )
        .unwrap();
        for d in [c, p] {
            let again = Design::from_json_str(&d.to_json_pretty(), "test").unwrap();
            assert_eq!(again, d);
            assert!(d.settings.contains_key("mode") && d.settings.contains_key("graph"));
        }
        for s in ["equilibrium", "lines", "local", "global", "verification"] {
            assert!(stages.iter().any(|x| x.contains(s)), "{s}: {stages:?}");
        }
    }
}
