//! The design file as text: parsing (the embedded microgrid with its own messages, the
//! `secondary`, `robust` and `limits` blocks through the field-naming reader, the rest
//! through serde with the field's path), the checks that tie the design to its
//! microgrid, and the pretty JSON it is written as.
//!
//! May use: the parent's types and blocks, [`crate::microgrid`].

use super::{
    ConductanceEnvelope, DelayCertificate, Design, DesignError, FieldError, Limits, LinkLoss,
    Robust, ScaleBox, ScaleBoxCertificate, Secondary, SecondaryCertificate, SCHEMA,
};
use crate::microgrid::Microgrid;
use std::path::Path;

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
}
