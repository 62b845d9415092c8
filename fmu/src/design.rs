//! The design file (`dcmg-design/1`, see `DESIGN-FORMAT.md` of the shared contracts).
//!
//! The designer writes one per synthesised controller and the FMU build reads it. It holds
//! everything needed to rebuild the closed loop without re-solving anything: the microgrid,
//! Theorem 1's equilibrium, the local PI gains, the consensus gains and the certificate.
//! Producers may add fields, so every struct here keeps what it does not know in `extra`
//! and writes it back unchanged.

use crate::microgrid::{Microgrid, MicrogridError};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use std::path::Path;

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
    pub secondary: Option<serde_json::Value>,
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
    /// Parse a design file and check that it fits its microgrid (lengths, finiteness,
    /// zero diagonal of k, links consistent with k).
    pub fn from_json_str(text: &str, file: &str) -> Result<Self, DesignError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| DesignError::Json {
                file: file.to_string(),
                message: e.to_string(),
            })?;
        let schema = value.get("schema").and_then(|s| s.as_str()).unwrap_or("");
        if schema != SCHEMA {
            return Err(DesignError::Schema {
                file: file.to_string(),
                got: schema.to_string(),
            });
        }
        // The embedded microgrid is validated with its own, element-naming messages.
        let microgrid_value = value
            .get("microgrid")
            .cloned()
            .unwrap_or(serde_json::Value::Null);
        Microgrid::from_json_value(microgrid_value, &format!("{file} (microgrid)"))?;
        let design: Design = serde_json::from_value(value).map_err(|e| DesignError::Json {
            file: file.to_string(),
            message: e.to_string(),
        })?;
        design.check(file)?;
        Ok(design)
    }

    /// Read and parse a design file.
    pub fn from_path(path: &Path) -> Result<Self, DesignError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| DesignError::Io {
            file: file.clone(),
            message: e.to_string(),
        })?;
        Self::from_json_str(&text, &file)
    }

    /// The design as pretty JSON.
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).expect("a design always serialises")
    }

    fn check(&self, file: &str) -> Result<(), DesignError> {
        let n = self.microgrid.n_dgs();
        let l = self.microgrid.n_lines();
        let invalid = |field: &str, message: String| DesignError::Invalid {
            file: file.to_string(),
            field: field.to_string(),
            message,
        };
        let lengths: [(&str, usize, usize); 7] = [
            ("equilibrium.v_ref", self.equilibrium.v_ref.len(), n),
            ("equilibrium.i_t", self.equilibrium.i_t.len(), n),
            ("equilibrium.u_s", self.equilibrium.u_s.len(), n),
            ("equilibrium.i_line", self.equilibrium.i_line.len(), l),
            ("local", self.local.len(), n),
            ("lines", self.lines.len(), l),
            ("distributed.k", self.distributed.k.len(), n),
        ];
        for (field, got, want) in lengths {
            if got != want {
                return Err(invalid(
                    field,
                    format!(
                        "must have {want} entries (one per {}), got {got}",
                        if want == l && field.contains("line") {
                            "line"
                        } else {
                            "DG"
                        }
                    ),
                ));
            }
        }
        let finite = |field: String, values: &[f64]| -> Result<(), DesignError> {
            match values.iter().position(|v| !v.is_finite()) {
                Some(i) => Err(invalid(
                    &format!("{field}[{i}]"),
                    format!("must be finite, got {}", values[i]),
                )),
                None => Ok(()),
            }
        };
        finite("equilibrium.v_ref".into(), &self.equilibrium.v_ref)?;
        finite("equilibrium.i_t".into(), &self.equilibrium.i_t)?;
        finite("equilibrium.u_s".into(), &self.equilibrium.u_s)?;
        finite("equilibrium.i_line".into(), &self.equilibrium.i_line)?;
        finite("equilibrium.i_s".into(), &[self.equilibrium.i_s])?;
        for (i, g) in self.local.iter().enumerate() {
            finite(format!("local[{i}].kp/ki"), &[g.kp, g.ki])?;
        }
        for (i, row) in self.distributed.k.iter().enumerate() {
            if row.len() != n {
                return Err(invalid(
                    &format!("distributed.k[{i}]"),
                    format!("must have {n} entries, got {}", row.len()),
                ));
            }
            finite(format!("distributed.k[{i}]"), row)?;
            if row[i] != 0.0 {
                return Err(invalid(
                    &format!("distributed.k[{i}][{i}]"),
                    format!("must be 0 (no self-link), got {}", row[i]),
                ));
            }
        }
        for [from, to] in &self.distributed.links {
            let (Some(j), Some(i)) = (self.microgrid.dg_index(from), self.microgrid.dg_index(to))
            else {
                return Err(invalid(
                    "distributed.links",
                    format!("[{from:?}, {to:?}] must name two DGs of the microgrid"),
                ));
            };
            if self.distributed.k[i][j] == 0.0 {
                return Err(invalid(
                    "distributed.links",
                    format!("[{from:?}, {to:?}] has k[{i}][{j}] = 0"),
                ));
            }
        }
        Ok(())
    }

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
