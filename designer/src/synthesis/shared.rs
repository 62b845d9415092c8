//! What every synthesis mode shares: the progress callback, the equilibrium stage, the
//! design file's `settings` map, its `certificate` block from a verification, its `solver`
//! block, and the assembly of the design file.
//!
//! Uses: `error`, `settings`, `certificate` (its result types), `verify`, `equilibrium`.
//! Used by: `synthesis::local`, `synthesis::paper`, `synthesis::certified`.
//!
//! Stages (each reported to the progress callback with its wall-clock time):
//! `equilibrium` (Theorem 1), `lines` (line passivity indices, paper mode), `local`
//! (PI gains), `global` (consensus gains and topology), `verification` (eigenvalues,
//! H∞ norms, Riccati certificates; see [`crate::verify`]).

use crate::certificate::{GainCertificate, HinfNorm};
use crate::equilibrium::{self, EquilibriumSettings, EquilibriumSolution};
use crate::error::DesignError;
use crate::settings::Validated;
use crate::verify::{Output, Verification};
use dcmg_fmu::design::{
    self, Certificate, Design, Distributed, Extra, LineIndices, LocalGains, SolverInfo,
};
use dcmg_fmu::model::equations::Gains;
use dcmg_fmu::Microgrid;
use serde::Serialize;
use serde_json::{json, Map, Value};
use std::time::Instant;

/// A progress report: stage name, seconds it took, one-line detail.
pub type Progress<'a> = &'a mut dyn FnMut(&str, f64, &str);

/// The `equilibrium` stage: Theorem 1, reported to `progress`.
pub fn equilibrium_stage(
    microgrid: &Microgrid,
    settings: &Validated<EquilibriumSettings>,
    progress: Progress,
) -> Result<EquilibriumSolution, DesignError> {
    let t = Instant::now();
    let eq = equilibrium::solve(microgrid, settings)?;
    progress(
        "equilibrium",
        t.elapsed().as_secs_f64(),
        &format!("Theorem 1 QP {} (I_s = {:.4})", eq.status, eq.i_s),
    );
    Ok(eq)
}

/// The design file's `settings`: the mode, Theorem 1's weights and the mode's knobs (a
/// struct or a JSON object, whose fields become keys).
pub fn settings_map(
    mode: &str,
    equilibrium: &EquilibriumSettings,
    knobs: &impl Serialize,
) -> Map<String, Value> {
    let mut s = Map::new();
    s.insert("mode".into(), json!(mode));
    s.insert("alpha_v".into(), json!(equilibrium.alpha_v));
    s.insert("alpha_i".into(), json!(equilibrium.alpha_i));
    if let Value::Object(m) = serde_json::to_value(knobs).expect("settings serialise") {
        s.extend(m);
    }
    s
}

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

/// The design file's `solver` block: what ran, the wall-clock seconds since `start`, and
/// the outcome.
pub fn solver_info(name: &str, start: Instant, status: &str) -> SolverInfo {
    SolverInfo {
        name: name.into(),
        seconds: start.elapsed().as_secs_f64(),
        status: status.into(),
        extra: Default::default(),
    }
}

/// The parts every design shares.
#[allow(clippy::too_many_arguments)]
pub fn assemble(
    microgrid: &Microgrid,
    settings: Map<String, Value>,
    eq: &equilibrium::EquilibriumSolution,
    gains: &Gains,
    local_indices: Option<&[(f64, f64)]>,
    line_indices: Option<&[(f64, f64)]>,
    gamma: Option<f64>,
    certificate: Certificate,
    solver: SolverInfo,
) -> Design {
    let n = microgrid.n_dgs();
    // kc is written only where the design uses current feedback (absent = the paper's PI)
    let current_feedback = gains.kc.iter().any(|&kc| kc != 0.0);
    Design {
        schema: design::SCHEMA.to_string(),
        microgrid: microgrid.clone(),
        settings,
        equilibrium: eq.to_block(),
        local: (0..n)
            .map(|i| LocalGains {
                kp: gains.kp[i],
                ki: gains.ki[i],
                kc: current_feedback.then(|| gains.kc[i]),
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
        robust: None,
        limits: None,
        extra: Default::default(),
    }
}
