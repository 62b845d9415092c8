//! The design file (`dcmg-design/1`, the shared design format): a microgrid and the
//! controller synthesised for it.
//!
//! The designer writes one per synthesised controller and the FMU build reads it. It holds
//! everything needed to rebuild the closed loop without re-solving anything: the microgrid,
//! Theorem 1's equilibrium, the local PI gains, the consensus gains and the certificate.
//! Producers may add fields, so every struct here keeps what it does not know in `extra`
//! and writes it back unchanged.
//!
//! The `secondary` block (the sharing layer's gains, network and certificates) is
//! [`secondary`]'s.
//!
//! * this module — the design's top-level types ([`Design`] and its blocks), [`DesignError`],
//!   the gains as vectors and matrices, [`links_of`];
//! * `file` — parsing and checking a design file, and writing it back;
//! * `fields` — the field-naming reader ([`FieldError`]) every block is read with;
//! * `robust` — the `robust` block (the certified load envelope);
//! * `secondary`, [`limits`] — the `secondary` and `limits` blocks.
//!
//! May use: [`crate::microgrid`].

mod fields;
mod file;
pub mod limits;
mod robust;
mod secondary;

pub use fields::FieldError;
pub use robust::{ConductanceEnvelope, Robust};

pub use secondary::{
    DelayCertificate, LinkLoss, ScaleBox, ScaleBoxCertificate, Secondary, SecondaryCertificate,
    SharingLink,
};

use crate::microgrid::{Microgrid, MicrogridError};
use fields::Fields;
pub use limits::{AntiWindup, AntiWindupMethod, Limits, Region, RegionKind};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
/// The schema tag every design file carries.
pub const SCHEMA: &str = "dcmg-design/1";

/// Fields a consumer does not know, kept verbatim.
pub type Extra = serde_json::Map<String, serde_json::Value>;

/// Theorem 1's equilibrium (paper Lemma 1, Remark 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Equilibrium {
    /// Reference voltages `V_r` in V, one per DG.
    pub v_ref: Vec<f64>,
    /// Sharing index `I_s` (per unit of rated current), 0 ≤ I_s ≤ 1.
    pub i_s: f64,
    /// Equilibrium converter currents `I_tE = I_rated · I_s` in A.
    pub i_t: Vec<f64>,
    /// Equilibrium line currents `Ī_E = R⁻¹ Bᵀ V_r` in A (sign per `from` → `to`).
    pub i_line: Vec<f64>,
    /// Steady-state inputs `u_iS = V_ri + R_ti I_rated,i I_s` in V.
    pub u_s: Vec<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// One DG's local PI controller and its passivity indices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocalGains {
    /// Proportional gain in V/V: `u_iL = kp (V_i − V_ri) + ki ∫ (V_i − V_ri) dt`.
    pub kp: f64,
    /// Integral gain in V/(V·s).
    pub ki: f64,
    /// Current-feedback gain in Ω (a virtual resistance when negative): u_iL gains
    /// `kc (I_ti − I_tE,i)`; absent = 0, the paper's PI.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kc: Option<f64>,
    /// Input-feedforward passivity index ν (IF-OFP(ν, ρ)); `None` where the mode does not use it.
    pub nu: Option<f64>,
    /// Output-feedback passivity index ρ; `None` where the mode does not use it.
    pub rho: Option<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// One line's passivity indices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineIndices {
    pub nu: Option<f64>,
    pub rho: Option<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// The distributed (consensus) layer and the communication topology.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distributed {
    /// `k[i][j]` = k_ij in V: `u_iG = Σ_j k_ij (I_tj/I_rated,j − I_ti/I_rated,i)`; zero diagonal.
    pub k: Vec<Vec<f64>>,
    /// Communication links `[from, to]` (information flows from → to) with non-zero k.
    pub links: Vec<[String; 2]>,
    /// The γ the synthesis optimised (`None` when nothing was optimised).
    pub gamma: Option<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// What was proved about the design, and what was re-computed after synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Certificate {
    /// True only if every bound below is proved without slack and re-checked after synthesis.
    pub holds: bool,
    /// What the performance output z is: `"all"`, `"voltage"`, or a documented other name.
    pub performance_output: String,
    /// Certified bound on the L2 gain from the disturbances to the performance output.
    pub gamma: Option<f64>,
    /// Computed H∞ norm from the disturbances to the performance output.
    pub hinf_performance: Option<f64>,
    /// Certified bound on the L2 gain from the disturbances to all error states.
    pub gamma_all: Option<f64>,
    /// Computed H∞ norm from the disturbances (w_v, w_c per DG, w̄ per line) to all error states.
    pub hinf_norm: Option<f64>,
    /// Largest real part of the closed-loop error-system eigenvalues, in 1/s.
    pub max_real_eig: f64,
    /// Smallest eigenvalue of the certificate matrix at the solution, without any slack.
    pub lmi_min_eig: Option<f64>,
    /// Trace of the slack matrix used (0 when none).
    pub slack_trace: f64,
    #[serde(flatten)]
    pub extra: Extra,
}

/// The solver that produced the design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverInfo {
    pub name: String,
    pub seconds: f64,
    pub status: String,
    #[serde(flatten)]
    pub extra: Extra,
}

/// A whole design file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Design {
    pub schema: String,
    pub microgrid: Microgrid,
    /// Every knob the synthesis used (`graph`, `alpha_v`, `alpha_i`, `p_dg`, `p_line`, …).
    pub settings: serde_json::Map<String, serde_json::Value>,
    pub equilibrium: Equilibrium,
    pub local: Vec<LocalGains>,
    pub lines: Vec<LineIndices>,
    pub distributed: Distributed,
    pub certificate: Certificate,
    pub solver: SolverInfo,
    /// The secondary sharing layer (optional; see the FMU's `layers.secondary`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub secondary: Option<Secondary>,
    /// The certificate over the load envelope (present when the design was made for one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust: Option<Robust>,
    /// What is proved with the converter limits, and the designed anti-windup (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits: Option<Limits>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// Why a design file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    #[error("{file}: cannot read: {message}")]
    Io { file: String, message: String },
    #[error("{file}: malformed design: {message}")]
    Json { file: String, message: String },
    #[error("{file}: schema must be \"{SCHEMA}\", got {got:?}")]
    Schema { file: String, got: String },
    #[error("{0}")]
    Microgrid(#[from] MicrogridError),
    #[error("{file}: {field} {message}")]
    Invalid {
        file: String,
        field: String,
        message: String,
    },
}

impl Design {
    /// The consensus gains as a matrix, `K[(i, j)] = k_ij`.
    pub fn k_matrix(&self) -> DMatrix<f64> {
        let n = self.microgrid.n_dgs();
        DMatrix::from_fn(n, n, |i, j| self.distributed.k[i][j])
    }

    /// Local proportional gains `kP` per DG.
    pub fn kp(&self) -> Vec<f64> {
        self.local.iter().map(|g| g.kp).collect()
    }

    /// Local integral gains `kI` per DG.
    pub fn ki(&self) -> Vec<f64> {
        self.local.iter().map(|g| g.ki).collect()
    }

    /// Local current-feedback gains `kC` per DG (Ω; 0 where absent).
    pub fn kc(&self) -> Vec<f64> {
        self.local.iter().map(|g| g.kc.unwrap_or(0.0)).collect()
    }
}

/// The communication links `[from, to]` of a gain matrix: information flows from DG j to DG i
/// wherever `k[i][j] ≠ 0`.
pub fn links_of(microgrid: &Microgrid, k: &DMatrix<f64>) -> Vec<[String; 2]> {
    let n = microgrid.n_dgs();
    let mut links = Vec::new();
    for i in 0..n {
        for j in 0..n {
            if i != j && k[(i, j)] != 0.0 {
                links.push([microgrid.dgs[j].id.clone(), microgrid.dgs[i].id.clone()]);
            }
        }
    }
    links
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use serde_json::{json, Value};
    use std::path::Path;

    /// A design document for `examples/paper-4dg.json` with placeholder numbers (the parser
    /// checks shapes and finiteness, not the equilibrium), with `secondary` as given.
    pub(super) fn document(secondary: Option<Value>) -> Value {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-4dg.json");
        let m = Microgrid::from_path(&path).unwrap();
        let (n, l) = (m.n_dgs(), m.n_lines());
        let mut doc = json!({
            "schema": SCHEMA,
            "microgrid": serde_json::to_value(&m).unwrap(),
            "settings": {},
            "equilibrium": {"v_ref": vec![48.0; n], "i_s": 0.5, "i_t": vec![1.0; n],
                            "i_line": vec![0.0; l], "u_s": vec![48.0; n]},
            "local": vec![json!({"kp": -1.0, "ki": 10.0, "nu": null, "rho": null}); n],
            "lines": vec![json!({"nu": null, "rho": null}); l],
            "distributed": {"k": vec![vec![0.0; n]; n], "links": [], "gamma": null},
            "certificate": {"holds": false, "performance_output": "voltage", "gamma": null,
                            "hinf_performance": null, "gamma_all": null, "hinf_norm": null,
                            "max_real_eig": -1.0, "lmi_min_eig": null, "slack_trace": 0.0},
            "solver": {"name": "test", "seconds": 0.0, "status": "none"}
        });
        if let Some(block) = secondary {
            doc["secondary"] = block;
        }
        doc
    }

    pub(super) fn parse(doc: &Value) -> Result<Design, DesignError> {
        Design::from_json_str(&doc.to_string(), "d.json")
    }

    /// A `robust` block as DESIGN-FORMAT.md shows it, for the 4 DGs of [`document`].
    fn robust_block() -> Value {
        json!({
            "holds": true,
            "envelope": {"g_lo": [-0.385, -0.337, -0.337, -0.433],
                         "g_hi": [0.365, 0.32, 0.32, 0.411], "source": "default"},
            "fraction": 1.0,
            "method": "scaled bounded-real inequality, diagonal D, Riccati + Cholesky",
            "d": [1.0, 1.2, 0.9, 1.1], "gamma": 9.8, "lmi_min_eig": 1e-6,
            "checked_points": 180, "max_real_eig_checked": -0.9, "hinf_checked_max": 9.1,
            "future_field": 3
        })
    }

    #[test]
    fn a_robust_block_and_kc_round_trip() {
        let mut doc = document(None);
        doc["robust"] = robust_block();
        doc["local"][2]["kc"] = json!(-5.0);
        let d = parse(&doc).unwrap();
        let r = d.robust.as_ref().unwrap();
        assert!(r.holds && r.fraction == 1.0 && r.gamma == Some(9.8));
        assert_eq!(r.certified().g_hi[3], 0.411);
        assert_eq!(r.extra["future_field"], json!(3));
        assert_eq!(d.kc(), vec![0.0, 0.0, -5.0, 0.0]);
        assert_eq!(
            parse(&serde_json::from_str(&d.to_json_pretty()).unwrap()).unwrap(),
            d
        );
        // a design without either writes neither back
        let plain = parse(&document(None)).unwrap();
        let text = plain.to_json_pretty();
        assert!(!text.contains("\"robust\"") && !text.contains("\"kc\""));
    }

    #[test]
    fn malformed_robust_blocks_are_refused_with_the_field_name() {
        type Edit = fn(&mut Value);
        let cases: [(&str, Edit); 8] = [
            ("robust.holds is missing", |b| {
                b.as_object_mut().unwrap().remove("holds");
            }),
            ("robust.gamma has the wrong type", |b| {
                b["gamma"] = json!("9.8")
            }),
            ("robust.envelope.g_lo has the wrong type", |b| {
                b["envelope"]["g_lo"] = json!("low")
            }),
            ("robust.envelope.g_hi must have 4 entries", |b| {
                b["envelope"]["g_hi"] = json!([1.0])
            }),
            ("robust.envelope.g_lo[1] must be <= g_hi[1]", |b| {
                b["envelope"]["g_lo"][1] = json!(1.0)
            }),
            ("robust.fraction must be in [0, 1]", |b| {
                b["fraction"] = json!(1.5)
            }),
            ("robust.d[2] must be finite and > 0", |b| {
                b["d"][2] = json!(0.0)
            }),
            (
                "robust.gamma must be given when robust.holds is true",
                |b| b["gamma"] = json!(null),
            ),
        ];
        for (want, edit) in cases {
            let mut doc = document(None);
            let mut b = robust_block();
            edit(&mut b);
            doc["robust"] = b;
            let e = parse(&doc).expect_err(want).to_string();
            assert!(e.starts_with(&format!("d.json: {want}")), "{want}: {e}");
        }
        let mut doc = document(None);
        doc["local"][1]["kc"] = json!("-5");
        let e = parse(&doc).unwrap_err().to_string();
        assert!(e.starts_with("d.json: local[1].kc is malformed: "), "{e}");
    }
}
