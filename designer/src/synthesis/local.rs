//! `local` mode: Theorem 1's equilibrium, common PI gains tuned on the networked loop
//! ([`crate::tuning::robust_common_pi`]), no consensus. Not the paper's synthesis: a
//! usable, uncertified loop (the `certificate` block says so), and the gains `certified`
//! mode starts from.
//!
//! Uses: `error`, `settings`, `linalg`, `equilibrium`, `tuning`, `synthesis::shared`.
//! Used by: `synthesis` (and, re-exported as `crate::baseline`, the FMU crates' tests).

use super::shared;
use crate::equilibrium::{self, EquilibriumSettings};
use crate::error::DesignError;
use crate::linalg::max_real_eig;
use crate::settings::Validated;
use crate::tuning::robust_common_pi;
use dcmg_fmu::design::{Certificate, Design};
use dcmg_fmu::model::equations::{error_system, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;
use serde_json::json;
use std::time::Instant;

/// Build the local-only design.
pub fn local_only(
    microgrid: &Microgrid,
    settings: &Validated<EquilibriumSettings>,
) -> Result<Design, DesignError> {
    let start = Instant::now();
    let eq = equilibrium::solve(microgrid, settings)?;
    let n = microgrid.n_dgs();
    let pi = robust_common_pi(microgrid, 0.1);
    let gains = Gains {
        kp: vec![pi.kp; n],
        ki: vec![pi.ki; n],
        kc: vec![0.0; n],
        k: DMatrix::zeros(n, n),
    };
    let max_real_eig = max_real_eig(&error_system(microgrid, &gains).A);
    let knobs = json!({
        "graph": "none",
        "local_rule": "common PI gains with the best factor-2-robust decay rate of the networked loop (K = 0), designer/src/tuning.rs",
    });
    let certificate = Certificate {
        holds: false,
        performance_output: "voltage".into(),
        gamma: None,
        hinf_performance: None,
        gamma_all: None,
        hinf_norm: None,
        max_real_eig,
        lmi_min_eig: None,
        slack_trace: 0.0,
        extra: Default::default(),
    };
    let solver = shared::solver_info("clarabel", start, &eq.status);
    Ok(shared::assemble(
        microgrid,
        shared::settings_map("local", settings, &knobs),
        &eq,
        &gains,
        None,
        None,
        None,
        certificate,
        solver,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baseline_on_shipped_grids_is_stable() {
        for name in ["paper-4dg", "paper-4dg-varied", "paper-10dg"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(format!("../examples/{name}.json"));
            let m = Microgrid::from_path(&path).unwrap();
            let d = local_only(&m, &Validated::default()).unwrap();
            assert!(
                d.certificate.max_real_eig < 0.0,
                "{name}: {}",
                d.certificate.max_real_eig
            );
            let text = d.to_json_pretty();
            let again = Design::from_json_str(&text, name).unwrap();
            assert_eq!(again, d);
        }
    }
}
