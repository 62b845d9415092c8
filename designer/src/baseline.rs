//! A local-only baseline design: Theorem 1's equilibrium, common PI gains tuned on the
//! networked loop ([`crate::tuning`]), no consensus. Not the paper's synthesis: a usable,
//! uncertified loop (the `certificate` block says so) and the start of `certified` mode.
//!
//! For comparison, [`triple_pole_pi`] is the classic isolated-DG tuning. Each DG with its
//! own load and no lines is the third-order loop (paper Eq. (27) with K = 0, lines removed)
//!
//! ```text
//!   C Ṽ' = −Y Ṽ + Ĩ,   L Ĩ' = (kP − 1) Ṽ − R Ĩ + kI ṽ,   ṽ' = Ṽ
//!   ⇒  L C s³ + (L Y + R C) s² + (1 + R Y − kP) s − kI = 0.
//! ```
//!
//! The s² coefficient does not depend on the gains, so the pole sum is fixed at
//! −(L Y + R C)/(L C); the two gains place a triple real pole at p = −(L Y + R C)/(3 L C):
//! `kP = 1 + R Y − 3 p² L C`, `kI = p³ L C` (p < 0, so kI < 0). On the line network these
//! gains leave integrator modes near −0.06 1/s (see `tuning`), which is why they are not used.

use crate::equilibrium::{self, EquilibriumSettings};
use crate::DesignError;
use dcmg_fmu::design::{
    self, Certificate, Design, Distributed, LineIndices, LocalGains, SolverInfo,
};
use dcmg_fmu::model::equations::{error_system, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;
use std::time::Instant;

/// The triple-pole PI gains `(kP, kI)` of one DG.
pub fn triple_pole_pi(r: f64, l: f64, c: f64, y: f64) -> (f64, f64) {
    let p = -(l * y + r * c) / (3.0 * l * c);
    let kp = 1.0 + r * y - 3.0 * p * p * l * c;
    let ki = p * p * p * l * c;
    (kp, ki)
}

/// Build the local-only design.
pub fn local_only(
    microgrid: &Microgrid,
    settings: &EquilibriumSettings,
) -> Result<Design, DesignError> {
    let start = Instant::now();
    let eq = equilibrium::solve(microgrid, settings)?;
    let n = microgrid.n_dgs();
    let pi = crate::tuning::robust_common_pi(microgrid, 0.1);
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
    let max_real_eig = crate::linalg::max_real_eig(&sys.A);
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
    fn triple_pole_places_the_isolated_poles() {
        let (r, l, c, y) = (0.05, 0.01, 0.0022, 0.2);
        let (kp, ki) = triple_pole_pi(r, l, c, y);
        let p = -(l * y + r * c) / (3.0 * l * c);
        // the characteristic polynomial vanishes at p with multiplicity 3
        let poly =
            |s: f64| l * c * s.powi(3) + (l * y + r * c) * s * s + (1.0 + r * y - kp) * s - ki;
        let d1 = |s: f64| 3.0 * l * c * s * s + 2.0 * (l * y + r * c) * s + (1.0 + r * y - kp);
        assert!(poly(p).abs() < 1e-12 && d1(p).abs() < 1e-12);
    }

    #[test]
    fn baseline_on_shipped_grids_is_stable() {
        for name in ["paper-4dg", "paper-4dg-varied", "paper-10dg"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(format!("../examples/{name}.json"));
            let m = Microgrid::from_path(&path).unwrap();
            let d = local_only(&m, &EquilibriumSettings::default()).unwrap();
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
