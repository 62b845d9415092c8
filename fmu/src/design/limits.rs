//! The design file's `limits` block (DESIGN-FORMAT.md): what a design proves with its
//! converter limits, and the anti-windup it designed.
//!
//! ```text
//!   "limits": { "method": "...", "holds": bool,
//!               "anti_windup": { "method": "back-calculation", "t_aw": [s per DG] },
//!               "region": {...}, "overload_factor": x }
//! ```
//!
//! The FMU reads `anti_windup` (the start values of its `<DG>.T_aw` parameters: the
//! back-calculation's tracking time constants, fmu/src/model/limits.rs); without the
//! block, or without `anti_windup` in it, it uses its own rule ([`default_tracking`],
//! derived in fmu/src/model/limits.rs, (L6)). `method`, `holds`, `region` and
//! `overload_factor` describe the saturation certificate; the FMU keeps them as read.
//!
//! May use: the parent's field reader ([`super::Fields`]) and [`super::Design`].

use super::{Design, Extra, FieldError, Fields};
use serde::{Deserialize, Serialize};

/// ε of the FMU's anti-windup rule (L6): the fraction of an overload's voltage sag by which
/// the voltage may rise after the overload while a converter is still current-limited.
pub const AW_EXIT_FRACTION: f64 = 0.05;

/// Bounds of the rule's tracking time constant T_aw (s): not below the converters' current
/// loop time τ_c (`model::CURRENT_LOOP_TAU`, the same number), at most 1 s.
pub const TRACKING_TAU_MIN: f64 = 5e-4;
pub const TRACKING_TAU_MAX: f64 = 1.0;

/// The FMU's rule (L6), per DG: `T_aw = clamp(ε |1 − kP| / |kI|, τ_c, 1 s)`, ε =
/// [`AW_EXIT_FRACTION`] (kI = 0: the ceiling).
pub fn default_tracking(kp: &[f64], ki: &[f64]) -> Vec<f64> {
    kp.iter()
        .zip(ki)
        .map(|(kp, ki)| {
            let t = AW_EXIT_FRACTION * (1.0 - kp).abs() / ki.abs();
            if t.is_nan() {
                TRACKING_TAU_MAX
            } else {
                t.clamp(TRACKING_TAU_MIN, TRACKING_TAU_MAX)
            }
        })
        .collect()
}

impl Design {
    /// The anti-windup's tracking time constants T_aw,i (s): the design's
    /// `limits.anti_windup.t_aw`, else [`default_tracking`] at the design's local gains.
    pub fn anti_windup_tracking(&self) -> Vec<f64> {
        match self.limits.as_ref().and_then(|l| l.anti_windup.as_ref()) {
            Some(aw) => aw.t_aw.clone(),
            None => default_tracking(&self.kp(), &self.ki()),
        }
    }
}

/// The `limits` block.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct Limits {
    /// How the certificate with the limits was obtained (free text).
    pub method: String,
    /// True only if the certificate with the limits holds.
    pub holds: bool,
    /// The designed anti-windup (absent: the FMU's own rule).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anti_windup: Option<AntiWindup>,
    /// The certified region of the error state (the certificate's; not read by the FMU).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub region: Option<Region>,
    /// The certified overload level: the load, as a multiple of every DG's rating, to and
    /// from which a step from the steady state returns to the equilibrium
    /// (designer/src/saturation.rs, (C9)).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overload_factor: Option<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// The shape of a certified region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RegionKind {
    /// `{x̃ : x̃ᵀ P x̃ ≤ 1}` in the error coordinates of docs/derivation.md §1.
    #[serde(rename = "ellipsoid")]
    Ellipsoid,
}

/// The `limits.region` block: the certified ellipsoid of the error state
/// (designer/src/saturation.rs). Every number but `kind` is optional for readers; the
/// designer writes all of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct Region {
    pub kind: RegionKind,
    /// P (n × n, rows; the error state's order: Ṽ_i (V), Ĩ_ti (A), ṽ_i (V·s) per DG, then
    /// Ĩ_l (A) per line).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p: Option<Vec<Vec<f64>>>,
    /// Per state group (`voltage` V, `current` A, `integrator` V·s, `line_current` A): the
    /// smallest semi-axis of the region's section with that group's subspace (every
    /// other error 0), i.e. 1/√λmax(P_gg): every such error of 2-norm up to it is inside.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_semi_axis: Option<serde_json::Map<String, serde_json::Value>>,
    /// Per state group: the largest |x̃_k| over the region, max_k √(P⁻¹)_kk (same units).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extent: Option<serde_json::Map<String, serde_json::Value>>,
    /// λmin(P) and λmin of −(the decrease LMI) (balanced coordinates), the multipliers' T.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_min_eig: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lmi_min_eig: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_min: Option<f64>,
    /// max_i √(h_i P⁻¹ h_iᵀ) / ū_i over the sector rows and the current rows (≤ 1: inside).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inclusion_max: Option<f64>,
    /// ū_i (V): the command deviation's certified half-range per DG.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_bound: Option<Vec<f64>>,
    /// ī_i (A): the current deviation's certified half-range per DG.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_bound: Option<Vec<f64>>,
    #[serde(flatten)]
    pub extra: Extra,
}

impl Region {
    /// Read a `region` block; `path` names it in messages.
    pub fn from_value(value: serde_json::Value, path: &str) -> Result<Region, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(Region {
            kind: f.required("kind")?,
            p: f.optional("p")?,
            min_semi_axis: f.optional("min_semi_axis")?,
            extent: f.optional("extent")?,
            p_min_eig: f.optional("p_min_eig")?,
            lmi_min_eig: f.optional("lmi_min_eig")?,
            t_min: f.optional("t_min")?,
            inclusion_max: f.optional("inclusion_max")?,
            command_bound: f.optional("command_bound")?,
            current_bound: f.optional("current_bound")?,
            extra: f.map,
        })
    }
}

impl TryFrom<serde_json::Value> for Region {
    type Error = FieldError;
    fn try_from(value: serde_json::Value) -> Result<Self, FieldError> {
        Region::from_value(value, "limits.region")
    }
}

/// The anti-windup's structure (the FMU implements back-calculation only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AntiWindupMethod {
    /// The command excess over the applied voltage, fed back into the integrators with the
    /// tracking time constants `t_aw` (fmu/src/model/limits.rs).
    #[serde(rename = "back-calculation")]
    BackCalculation,
}

/// The `limits.anti_windup` block.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct AntiWindup {
    pub method: AntiWindupMethod,
    /// Tracking time constant T_aw,i of the back-calculation, one per DG (s, > 0).
    pub t_aw: Vec<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

impl Limits {
    /// Read a `limits` block; `path` names it in messages (`limits`).
    pub fn from_value(value: serde_json::Value, path: &str) -> Result<Limits, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(Limits {
            method: f.required("method")?,
            holds: f.required("holds")?,
            anti_windup: f.nested("anti_windup", AntiWindup::from_value)?,
            region: f.nested("region", Region::from_value)?,
            overload_factor: f.optional("overload_factor")?,
            extra: f.map,
        })
    }

    /// One tracking time constant per DG (`n_dgs`), finite and > 0; a finite overload
    /// factor. The refusal names the field.
    pub fn check(&self, n_dgs: usize) -> Result<(), FieldError> {
        if let Some(x) = self.overload_factor.filter(|x| !x.is_finite()) {
            return Err(FieldError {
                field: "limits.overload_factor".into(),
                message: format!("must be finite, got {x}"),
            });
        }
        let Some(aw) = &self.anti_windup else {
            return Ok(());
        };
        if aw.t_aw.len() != n_dgs {
            return Err(FieldError {
                field: "limits.anti_windup.t_aw".into(),
                message: format!(
                    "must have {n_dgs} entries (one per DG), got {}",
                    aw.t_aw.len()
                ),
            });
        }
        match aw.t_aw.iter().position(|t| !(t.is_finite() && *t > 0.0)) {
            Some(i) => Err(FieldError {
                field: format!("limits.anti_windup.t_aw[{i}]"),
                message: format!("must be finite and > 0 (s), got {}", aw.t_aw[i]),
            }),
            None => Ok(()),
        }
    }
}

impl AntiWindup {
    /// Read an `anti_windup` block; `path` names it in messages.
    pub fn from_value(value: serde_json::Value, path: &str) -> Result<AntiWindup, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(AntiWindup {
            method: f.required("method")?,
            t_aw: f.required("t_aw")?,
            extra: f.map,
        })
    }
}

impl TryFrom<serde_json::Value> for Limits {
    type Error = FieldError;
    fn try_from(value: serde_json::Value) -> Result<Self, FieldError> {
        Limits::from_value(value, "limits")
    }
}

impl TryFrom<serde_json::Value> for AntiWindup {
    type Error = FieldError;
    fn try_from(value: serde_json::Value) -> Result<Self, FieldError> {
        AntiWindup::from_value(value, "limits.anti_windup")
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{document, parse};
    use super::*;
    use serde_json::{json, Value};

    /// A `limits` block with a designed anti-windup for the 4 DGs of the test document,
    /// plus a field no consumer knows.
    fn block() -> Value {
        json!({
            "method": "dead-zone sector condition (test)", "holds": true,
            "anti_windup": {"method": "back-calculation", "t_aw": [1e-3, 2e-3, 3e-3, 4e-3],
                            "note": "kept"},
            "region": {"kind": "ellipsoid", "p": [[2.0, 0.0], [0.0, 3.0]], "level": 2.5},
            "overload_factor": 1.4,
            "future_field": [1]
        })
    }

    #[test]
    fn a_designed_anti_windup_round_trips_and_gives_the_tracking_times() {
        let mut doc = document(None);
        doc["limits"] = block();
        let d = parse(&doc).unwrap();
        let l = d.limits.as_ref().unwrap();
        assert!(l.holds && l.overload_factor == Some(1.4));
        let aw = l.anti_windup.as_ref().unwrap();
        assert_eq!(aw.method, AntiWindupMethod::BackCalculation);
        assert_eq!(d.anti_windup_tracking(), vec![1e-3, 2e-3, 3e-3, 4e-3]);
        let written: Value = serde_json::from_str(&d.to_json_pretty()).unwrap();
        assert_eq!(written["limits"], block());
    }

    /// Without a designed anti-windup (no block, or a block without `anti_windup`) the
    /// tracking times are the rule (L6) at the design's gains: kP = −1, kI = 10 in the test
    /// document give 0.05 · 2 / 10 = 0.01 s; kI = 0 the ceiling; a huge kI the floor.
    #[test]
    fn without_a_designed_anti_windup_the_rule_applies() {
        let mut doc = document(None);
        let d = parse(&doc).unwrap();
        assert!(d.limits.is_none());
        for t in d.anti_windup_tracking() {
            assert!((t - 0.01).abs() < 1e-15, "{t}");
        }
        doc["limits"] = json!({"method": "none", "holds": false});
        doc["local"][1]["ki"] = json!(0.0);
        doc["local"][2]["ki"] = json!(-1e9);
        let t = parse(&doc).unwrap().anti_windup_tracking();
        assert_eq!(t[1], TRACKING_TAU_MAX);
        assert_eq!(t[2], TRACKING_TAU_MIN);
        assert!(!parse(&doc)
            .unwrap()
            .to_json_pretty()
            .contains("anti_windup"));
    }

    #[test]
    fn malformed_limits_blocks_are_refused_with_the_field_name() {
        type Edit = fn(&mut Value);
        let cases: [(&str, Edit); 7] = [
            ("limits.holds is missing", |b| {
                b.as_object_mut().unwrap().remove("holds");
            }),
            ("limits.anti_windup.method has the wrong type", |b| {
                b["anti_windup"]["method"] = json!("conditional integration")
            }),
            ("limits.anti_windup.t_aw is missing", |b| {
                b["anti_windup"].as_object_mut().unwrap().remove("t_aw");
            }),
            ("limits.anti_windup.t_aw must have 4 entries", |b| {
                b["anti_windup"]["t_aw"] = json!([1e-3])
            }),
            ("limits.anti_windup.t_aw[2] must be finite and > 0", |b| {
                b["anti_windup"]["t_aw"][2] = json!(0.0)
            }),
            ("limits.overload_factor has the wrong type", |b| {
                b["overload_factor"] = json!("x")
            }),
            ("limits.region.kind has the wrong type", |b| {
                b["region"]["kind"] = json!("box")
            }),
        ];
        for (want, edit) in cases {
            let mut doc = document(None);
            let mut b = block();
            edit(&mut b);
            doc["limits"] = b;
            let e = parse(&doc).unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
    }
}
