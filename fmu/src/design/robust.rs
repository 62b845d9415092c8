//! The design file's `robust` block (DESIGN-FORMAT.md): what is proved over the load
//! envelope, the boxes of incremental load conductances per DG, and the checks that need
//! the microgrid ([`Design::check_robust`]).
//!
//! May use: the parent's field reader ([`super::Fields`]) and [`super::Design`].

use super::{Design, DesignError, Extra, FieldError, Fields};
use serde::{Deserialize, Serialize};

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

impl Design {
    /// The `robust` block: one entry per DG in every box and in `d`, finite values,
    /// `g_lo ≤ g_hi`, `0 ≤ fraction ≤ 1`, `d > 0`, and a bound whenever it holds.
    pub(super) fn check_robust(&self, r: &Robust, file: &str) -> Result<(), DesignError> {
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
}
