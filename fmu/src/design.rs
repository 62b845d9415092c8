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
//! May use: [`crate::microgrid`].

pub mod limits;

mod secondary;

pub use secondary::{
    DelayCertificate, LinkLoss, ScaleBox, ScaleBoxCertificate, Secondary, SecondaryCertificate,
    SharingLink,
};

use crate::microgrid::{Microgrid, MicrogridError};
pub use limits::{AntiWindup, AntiWindupMethod, Limits, Region, RegionKind};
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

/// The `robust` block (DESIGN-FORMAT.md): what is proved over the load envelope, the box
/// of incremental load conductances `g_lo ≤ g_i(t) ≤ g_hi` per DG (S).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct Robust {
    /// True only if one common Lyapunov matrix proves stability for every time-varying g(t)
    /// in the certified box and `gamma` bounds the voltage output's L2 gain over all of it.
    pub holds: bool,
    /// The box the design was asked to hold for.
    pub envelope: ConductanceEnvelope,
    /// 1 when the whole requested box is certified; else the largest homothetic shrink of it
    /// around the nominal point that is.
    pub fraction: f64,
    /// The box that is certified when `fraction < 1` (absent: the requested one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certified_box: Option<ConductanceEnvelope>,
    /// How the certificate was obtained (free text).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    /// The diagonal scaling of the certificate, one per DG.
    pub d: Vec<f64>,
    /// The certified bound on the voltage output over the box (`null` when none holds).
    pub gamma: Option<f64>,
    /// Smallest eigenvalue of the certificate's matrix inequality (sign-adjusted: > 0 holds).
    pub lmi_min_eig: Option<f64>,
    /// The a-posteriori check at box corners and interior points.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checked_points: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_real_eig_checked: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hinf_checked_max: Option<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// A box of incremental load conductances per DG (S), and where it came from
/// (`default`, `file`; absent in a certified sub-box).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct ConductanceEnvelope {
    pub g_lo: Vec<f64>,
    pub g_hi: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    #[serde(flatten)]
    pub extra: Extra,
}

impl Robust {
    /// Read a `robust` block; `path` names it in messages (`robust`).
    pub fn from_value(value: serde_json::Value, path: &str) -> Result<Robust, FieldError> {
        let mut f = Fields::of(value, path)?;
        let envelope = f
            .nested("envelope", ConductanceEnvelope::from_value)?
            .ok_or_else(|| FieldError {
                field: f.path("envelope"),
                message: "is missing".to_string(),
            })?;
        Ok(Robust {
            holds: f.required("holds")?,
            envelope,
            fraction: f.required("fraction")?,
            certified_box: f.nested("certified_box", ConductanceEnvelope::from_value)?,
            method: f.optional("method")?,
            d: f.required("d")?,
            gamma: f.optional("gamma")?,
            lmi_min_eig: f.optional("lmi_min_eig")?,
            checked_points: f.optional("checked_points")?,
            max_real_eig_checked: f.optional("max_real_eig_checked")?,
            hinf_checked_max: f.optional("hinf_checked_max")?,
            extra: f.map,
        })
    }

    /// The box the certificate covers (`certified_box`, else the requested envelope).
    pub fn certified(&self) -> &ConductanceEnvelope {
        self.certified_box.as_ref().unwrap_or(&self.envelope)
    }
}

impl ConductanceEnvelope {
    /// Read a conductance box; `path` names it in messages.
    pub fn from_value(
        value: serde_json::Value,
        path: &str,
    ) -> Result<ConductanceEnvelope, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(ConductanceEnvelope {
            g_lo: f.required("g_lo")?,
            g_hi: f.required("g_hi")?,
            source: f.optional("source")?,
            extra: f.map,
        })
    }
}

/// A JSON field that does not have the type its struct needs: `field` is its path
/// (`secondary.certificate.tried[1].status`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} {message}")]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

/// A JSON object read field by field: every refusal names the field's path; what is left
/// is the struct's `extra`.
struct Fields {
    path: String,
    map: Extra,
}

impl Fields {
    fn of(value: serde_json::Value, path: &str) -> Result<Fields, FieldError> {
        match value {
            serde_json::Value::Object(map) => Ok(Fields {
                path: path.to_string(),
                map,
            }),
            other => Err(FieldError {
                field: path.to_string(),
                message: format!("must be an object, got {other}"),
            }),
        }
    }

    fn path(&self, key: &str) -> String {
        format!("{}.{key}", self.path)
    }

    fn parse<T: serde::de::DeserializeOwned>(
        &self,
        key: &str,
        value: serde_json::Value,
    ) -> Result<T, FieldError> {
        serde_json::from_value(value.clone()).map_err(|e| FieldError {
            field: self.path(key),
            message: format!("has the wrong type ({e}), got {value}"),
        })
    }

    /// A field that must be present.
    fn required<T: serde::de::DeserializeOwned>(&mut self, key: &str) -> Result<T, FieldError> {
        match self.map.remove(key) {
            Some(value) => self.parse(key, value),
            None => Err(FieldError {
                field: self.path(key),
                message: "is missing".to_string(),
            }),
        }
    }

    /// A field that may be absent or `null`.
    fn optional<T: serde::de::DeserializeOwned>(
        &mut self,
        key: &str,
    ) -> Result<Option<T>, FieldError> {
        match self.map.remove(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(value) => self.parse(key, value).map(Some),
        }
    }

    /// A nested object (or `null` → `None`), read by its own field-naming parser.
    fn nested<T>(
        &mut self,
        key: &str,
        read: fn(serde_json::Value, &str) -> Result<T, FieldError>,
    ) -> Result<Option<T>, FieldError> {
        match self.map.remove(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(value) => read(value, &self.path(key)).map(Some),
        }
    }

    /// An array whose entries are read by `read` (absent or `null` → `None`).
    fn list<T>(
        &mut self,
        key: &str,
        read: fn(serde_json::Value, &str) -> Result<T, FieldError>,
    ) -> Result<Option<Vec<T>>, FieldError> {
        let path = self.path(key);
        match self.map.remove(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(serde_json::Value::Array(items)) => items
                .into_iter()
                .enumerate()
                .map(|(i, item)| read(item, &format!("{path}[{i}]")))
                .collect::<Result<Vec<T>, _>>()
                .map(Some),
            Some(other) => Err(FieldError {
                field: path,
                message: format!("must be an array, got {other}"),
            }),
        }
    }

    /// An array of nested objects (absent or `null` → empty).
    fn nested_list<T>(
        &mut self,
        key: &str,
        read: fn(serde_json::Value, &str) -> Result<T, FieldError>,
    ) -> Result<Vec<T>, FieldError> {
        self.list(key, read).map(Option::unwrap_or_default)
    }
}

/// `try_from` adapters: serde reads the blocks through the same field-naming parsers.
macro_rules! try_from_value {
    ($($ty:ident => $path:literal),*) => {$(
        impl TryFrom<serde_json::Value> for $ty {
            type Error = FieldError;
            fn try_from(value: serde_json::Value) -> Result<Self, FieldError> {
                $ty::from_value(value, $path)
            }
        }
    )*};
}

try_from_value! {
    Secondary => "secondary",
    LinkLoss => "secondary.n_minus_1[]",
    DelayCertificate => "secondary.delay",
    SecondaryCertificate => "secondary.certificate",
    ScaleBox => "secondary.certificate.grid_box",
    ScaleBoxCertificate => "secondary.certificate.box",
    Robust => "robust",
    ConductanceEnvelope => "robust.envelope"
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
        let microgrid =
            Microgrid::from_json_value(microgrid_value, &format!("{file} (microgrid)"))?;
        // The secondary block is read on its own so that its refusals name their field.
        let mut value = value;
        let secondary = match value.as_object_mut().and_then(|o| o.remove("secondary")) {
            None | Some(serde_json::Value::Null) => None,
            Some(block) => Some(Secondary::from_value(block, "secondary").map_err(|e| {
                DesignError::Invalid {
                    file: file.to_string(),
                    field: e.field,
                    message: e.message,
                }
            })?),
        };
        let robust = match value.as_object_mut().and_then(|o| o.remove("robust")) {
            None | Some(serde_json::Value::Null) => None,
            Some(block) => {
                Some(
                    Robust::from_value(block, "robust").map_err(|e| DesignError::Invalid {
                        file: file.to_string(),
                        field: e.field,
                        message: e.message,
                    })?,
                )
            }
        };
        let limits = match value.as_object_mut().and_then(|o| o.remove("limits")) {
            None | Some(serde_json::Value::Null) => None,
            Some(block) => {
                Some(
                    Limits::from_value(block, "limits").map_err(|e| DesignError::Invalid {
                        file: file.to_string(),
                        field: e.field,
                        message: e.message,
                    })?,
                )
            }
        };
        let mut design: Design = serde_path_to_error::deserialize(value).map_err(|e| {
            let field = e.path().to_string();
            let message = e.into_inner().to_string();
            if field == "." {
                DesignError::Json {
                    file: file.to_string(),
                    message,
                }
            } else {
                DesignError::Invalid {
                    file: file.to_string(),
                    field,
                    message: format!("is malformed: {message}"),
                }
            }
        })?;
        design.microgrid = microgrid;
        design.secondary = secondary;
        design.robust = robust;
        design.limits = limits;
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
            if let Some(kc) = g.kc {
                finite(format!("local[{i}].kc"), &[kc])?;
            }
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
        if let Some(robust) = &self.robust {
            self.check_robust(robust, file)?;
        }
        if let Some(secondary) = &self.secondary {
            self.check_secondary(secondary, file)?;
        }
        if let Some(limits) = &self.limits {
            limits.check(n).map_err(|e| invalid(&e.field, e.message))?;
        }
        Ok(())
    }

    /// The `robust` block: one entry per DG in every box and in `d`, finite values,
    /// `g_lo ≤ g_hi`, `0 ≤ fraction ≤ 1`, `d > 0`, and a bound whenever it holds.
    fn check_robust(&self, r: &Robust, file: &str) -> Result<(), DesignError> {
        let n = self.microgrid.n_dgs();
        let invalid = |field: String, message: String| DesignError::Invalid {
            file: file.to_string(),
            field,
            message,
        };
        let mut boxes = vec![("robust.envelope", &r.envelope)];
        if let Some(b) = &r.certified_box {
            boxes.push(("robust.certified_box", b));
        }
        for (name, b) in boxes {
            for (part, v) in [("g_lo", &b.g_lo), ("g_hi", &b.g_hi)] {
                if v.len() != n {
                    return Err(invalid(
                        format!("{name}.{part}"),
                        format!("must have {n} entries (one per DG), got {}", v.len()),
                    ));
                }
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(invalid(
                        format!("{name}.{part}[{i}]"),
                        format!("must be finite, got {}", v[i]),
                    ));
                }
            }
            if let Some(i) = (0..n).find(|&i| b.g_lo[i] > b.g_hi[i]) {
                return Err(invalid(
                    format!("{name}.g_lo[{i}]"),
                    format!("must be <= g_hi[{i}] ({}), got {}", b.g_hi[i], b.g_lo[i]),
                ));
            }
        }
        if !(r.fraction.is_finite() && (0.0..=1.0).contains(&r.fraction)) {
            return Err(invalid(
                "robust.fraction".into(),
                format!("must be in [0, 1], got {}", r.fraction),
            ));
        }
        if r.d.len() != n {
            return Err(invalid(
                "robust.d".into(),
                format!("must have {n} entries (one per DG), got {}", r.d.len()),
            ));
        }
        if let Some(i) = r.d.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
            return Err(invalid(
                format!("robust.d[{i}]"),
                format!("must be finite and > 0, got {}", r.d[i]),
            ));
        }
        for (field, value) in [
            ("robust.gamma", r.gamma),
            ("robust.lmi_min_eig", r.lmi_min_eig),
            ("robust.max_real_eig_checked", r.max_real_eig_checked),
            ("robust.hinf_checked_max", r.hinf_checked_max),
        ] {
            if let Some(x) = value.filter(|x| !x.is_finite()) {
                return Err(invalid(field.into(), format!("must be finite, got {x}")));
            }
        }
        if r.holds && r.gamma.is_none() {
            return Err(invalid(
                "robust.gamma".into(),
                "must be given when robust.holds is true".into(),
            ));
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
