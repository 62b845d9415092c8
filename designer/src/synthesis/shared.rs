//! What every synthesis mode shares: the progress callback, the design file's
//! `certificate` block from a verification, and the assembly of the design file.
//!
//! Uses: `equilibrium`, `certificate` (its result types), `verify`. Used by:
//! `synthesis::local`, `synthesis::paper`, `synthesis::certified`.
//!
//! Stages (each reported to the progress callback with its wall-clock time):
//! `equilibrium` (Theorem 1), `lines` (line passivity indices, paper mode), `local`
//! (PI gains), `global` (consensus gains and topology), `verification` (eigenvalues,
//! H∞ norms, Riccati certificates; see [`crate::verify`]).

use crate::certificate::{GainCertificate, HinfNorm};
use crate::equilibrium;
use crate::verify::{Output, Verification};
use dcmg_fmu::design::{
    self, Certificate, Design, Distributed, Extra, LineIndices, LocalGains, SolverInfo,
};
use dcmg_fmu::model::equations::Gains;
use dcmg_fmu::Microgrid;
use serde_json::{json, Value};

/// A progress report: stage name, seconds it took, one-line detail.
pub type Progress<'a> = &'a mut dyn FnMut(&str, f64, &str);

/// A finite number, or `null`.
pub(super) fn num(x: f64) -> Value {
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

fn gain_json(h: &HinfNorm, c: &GainCertificate) -> Value {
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
