//! `local` mode: Theorem 1's equilibrium, common PI gains tuned on the networked loop
//! ([`crate::tuning::robust_common_pi`]), no consensus. Not the paper's synthesis: a
//! usable, uncertified loop (the `certificate` block says so) and the start of `certified`
//! mode.
//!
//! Uses: `equilibrium`, `tuning`, `linalg`. Used by: `synthesis`
//! (also re-exported as `baseline`, the name the FMU crates' tests call it by).

use crate::equilibrium::{self, EquilibriumSettings};
use crate::error::DesignError;
use crate::linalg::max_real_eig;
use crate::settings::Validated;
use crate::tuning::robust_common_pi;
use dcmg_fmu::design::{
    self, Certificate, Design, Distributed, LineIndices, LocalGains, SolverInfo,
};
use dcmg_fmu::model::equations::{error_system, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;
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
    let (kp, ki) = (vec![pi.kp; n], vec![pi.ki; n]);
    let k = DMatrix::zeros(n, n);
    let sys = error_system(
        microgrid,
        &Gains {
            kp: kp.clone(),
            ki: ki.clone(),
            k: k.clone(),
        },
    );
    let max_real_eig = max_real_eig(&sys.A);
    let mut settings_map = serde_json::Map::new();
    settings_map.insert("mode".into(), "local".into());
    settings_map.insert("graph".into(), "none".into());
    settings_map.insert("alpha_v".into(), settings.alpha_v.into());
    settings_map.insert("alpha_i".into(), settings.alpha_i.into());
    settings_map.insert(
        "local_rule".into(),
        "common PI gains with the best factor-2-robust decay rate of the networked loop (K = 0), designer/src/tuning.rs".into(),
    );
    Ok(Design {
        schema: design::SCHEMA.to_string(),
        microgrid: microgrid.clone(),
        settings: settings_map,
        equilibrium: eq.to_block(),
        local: kp
            .iter()
            .zip(&ki)
            .map(|(&kp, &ki)| LocalGains {
                kp,
                ki,
                nu: None,
                rho: None,
                extra: Default::default(),
            })
            .collect(),
        lines: (0..microgrid.n_lines())
            .map(|_| LineIndices {
                nu: None,
                rho: None,
                extra: Default::default(),
            })
            .collect(),
        distributed: Distributed {
            k: vec![vec![0.0; n]; n],
            links: design::links_of(microgrid, &k),
            gamma: None,
            extra: Default::default(),
        },
        certificate: Certificate {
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
        },
        solver: SolverInfo {
            name: "clarabel".into(),
            seconds: start.elapsed().as_secs_f64(),
            status: eq.status.clone(),
            extra: Default::default(),
        },
        secondary: None,
        extra: Default::default(),
    })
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
