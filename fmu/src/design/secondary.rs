//! The design file's `secondary` block (DESIGN-FORMAT.md): the secondary sharing layer's
//! gains, its communication network and the certificates of that network.
//!
//! ```json
//! "secondary": { "k": 1000.0, "k_p": 3.2,
//!   "links": [["DG1", "DG3"], ["DG2", "DG3", 800.0, 2.5]],
//!   "cost": 2.0, "candidates": 6, "settling_s": 0.4,
//!   "n_minus_1": [{ "lost": ["DG1", "DG3"], "holds": true }],
//!   "delay": { "tau_max_s": 0.06, "period_s": 0.01, "method": "...", "holds": true },
//!   "certificate": { "holds": true, "box": {...}, ... } }
//! ```
//!
//! A link is `[a, b]` (undirected: the values flow both ways) with the block's gains, or
//! `[a, b, k, k_p]` with its own (either may be `null`: the block's). The FMU's sharing law
//! with these gains is `fmu/src/model/mod.rs`'s. Every field is read by the field-naming
//! reader of the parent module, so a malformed block is refused with its field's path
//! (`secondary.links[2]`), never replaced by a default; unknown fields are kept in `extra`.
//! [`Design::check_secondary`] adds the rules that need the microgrid: links between two
//! different DGs of it, no pair twice (in either order), finite gains and figures, lost
//! links of `n_minus_1` that are links of the block.
//!
//! May use: the parent's [`Fields`] reader, [`Extra`], [`FieldError`], [`Design`].

use super::{Design, DesignError, Extra, FieldError, Fields};
use serde::ser::SerializeSeq;
use serde::{Deserialize, Serialize};

/// The secondary sharing layer's block (`secondary`: the format names `k`, `k_p`, `links`,
/// `cost`, `candidates`, `settling_s`, `n_minus_1`, `delay` and `certificate`; the rest is
/// listed in docs/contract-extensions.md). Written by `dcmg secondary`, read by the FMU's
/// `layers.secondary`.
///
/// It is read field by field ([`Secondary::from_value`]), so that a malformed block is
/// refused with the name of its field (`secondary.k`), never replaced by a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct Secondary {
    /// Integral consensus gain k in V/(pu·s) of every link that gives none.
    pub k: f64,
    /// Proportional consensus gain k_p in V/pu of every link that gives none.
    pub k_p: f64,
    /// The communication links (undirected; the layer uses each in both directions).
    pub links: Vec<SharingLink>,
    /// The network's total cost (the candidates' costs of its links).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cost: Option<f64>,
    /// The number of candidate links the network was chosen from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub candidates: Option<u64>,
    /// Settling time (s) of the per-unit sharing spread the design reaches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settling_s: Option<f64>,
    /// One certificate per lost link (absent: empty).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub n_minus_1: Vec<LinkLoss>,
    /// The certificate of the sampled, delayed exchange.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<DelayCertificate>,
    /// What was proved about the layer's loop.
    pub certificate: SecondaryCertificate,
    #[serde(flatten)]
    pub extra: Extra,
}

/// One link of the sharing network: DGs `a` and `b` (ids; the file's order) and its own
/// gains where it gives them (`None`: the block's k, k_p). Written `[a, b]` when it has
/// none, else `[a, b, k, k_p]` (`null` for the one it does not give).
#[derive(Debug, Clone, PartialEq)]
pub struct SharingLink {
    pub a: String,
    pub b: String,
    /// Integral gain k_ab (V/(pu·s)).
    pub k: Option<f64>,
    /// Proportional gain kp_ab (V/pu).
    pub k_p: Option<f64>,
}

impl SharingLink {
    /// A link with the block's gains.
    pub fn new(a: &str, b: &str) -> SharingLink {
        SharingLink {
            a: a.to_string(),
            b: b.to_string(),
            k: None,
            k_p: None,
        }
    }

    /// A link with its own gains.
    pub fn with_gains(a: &str, b: &str, k: f64, k_p: f64) -> SharingLink {
        SharingLink {
            a: a.to_string(),
            b: b.to_string(),
            k: Some(k),
            k_p: Some(k_p),
        }
    }

    /// Its gains (k, k_p): its own, else the block's `(k, k_p)`.
    pub fn gains(&self, block_k: f64, block_k_p: f64) -> (f64, f64) {
        (self.k.unwrap_or(block_k), self.k_p.unwrap_or(block_k_p))
    }

    /// Read one entry; `path` names it in messages (`secondary.links[2]`).
    fn from_value(value: serde_json::Value, path: &str) -> Result<SharingLink, FieldError> {
        let gain = |v: &serde_json::Value| match v {
            serde_json::Value::Null => Some(None),
            other => other.as_f64().map(Some),
        };
        let parsed = match value.as_array().map(Vec::as_slice) {
            Some([a, b]) => match (a.as_str(), b.as_str()) {
                (Some(a), Some(b)) => Some(SharingLink::new(a, b)),
                _ => None,
            },
            Some([a, b, k, k_p]) => match (a.as_str(), b.as_str(), gain(k), gain(k_p)) {
                (Some(a), Some(b), Some(k), Some(k_p)) => Some(SharingLink {
                    a: a.to_string(),
                    b: b.to_string(),
                    k,
                    k_p,
                }),
                _ => None,
            },
            _ => None,
        };
        parsed.ok_or_else(|| FieldError {
            field: path.to_string(),
            message: format!(
                "must be [a, b] or [a, b, k, k_p] (two DG ids, gains in V/(pu s) and V/pu or null), got {value}"
            ),
        })
    }
}

impl Serialize for SharingLink {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let own = self.k.is_some() || self.k_p.is_some();
        let mut seq = s.serialize_seq(Some(if own { 4 } else { 2 }))?;
        seq.serialize_element(&self.a)?;
        seq.serialize_element(&self.b)?;
        if own {
            seq.serialize_element(&self.k)?;
            seq.serialize_element(&self.k_p)?;
        }
        seq.end()
    }
}

/// The certificate with one link lost (`n_minus_1` entry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct LinkLoss {
    /// The lost link `[a, b]` (a link of the block, in either order).
    pub lost: [String; 2],
    /// True when the loop without it is certified.
    pub holds: bool,
    #[serde(flatten)]
    pub extra: Extra,
}

/// The sampled, delayed exchange's certificate (`delay`): the neighbours' values sampled
/// and held every `period_s` and received up to `tau_max_s` later.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct DelayCertificate {
    /// The largest certified delay τ_max (s).
    pub tau_max_s: f64,
    /// The sampling period T_c it is certified for (s).
    pub period_s: f64,
    /// How it was proved (free text).
    pub method: String,
    pub holds: bool,
    #[serde(flatten)]
    pub extra: Extra,
}

/// The secondary layer's certificate: a common quadratic Lyapunov matrix over a box of load
/// scalings × gain scalings (see the designer's `secondary` module).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct SecondaryCertificate {
    /// True only if one box below is certified (Cholesky re-checked).
    pub holds: bool,
    /// How the certificate was obtained (free text).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    /// The box that is certified (`null` when none is).
    #[serde(rename = "box")]
    pub certified_box: Option<ScaleBoxCertificate>,
    /// Every box tried, widest first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tried: Vec<ScaleBoxCertificate>,
    /// Largest real part of the nominal loop's eigenvalues (1/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_real_eig: Option<f64>,
    /// Largest real part over a grid of `grid_box` (1/s; a check, not a proof).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_max_real_eig: Option<f64>,
    /// Number of points of that grid.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_points: Option<u64>,
    /// The box the grid covers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_box: Option<ScaleBox>,
    /// Largest real part of the loop without the secondary layer (1/s), for comparison.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub primary_max_real_eig: Option<f64>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// A box of load scalings s (every Y_L scaled by s) × gain scalings g ((k, k_p) scaled by g).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct ScaleBox {
    /// `[s₋, s₊]`.
    pub load_scale: [f64; 2],
    /// `[g₋, g₊]`.
    pub gain_scale: [f64; 2],
    #[serde(flatten)]
    pub extra: Extra,
}

/// The outcome of the common-Lyapunov certificate on one [`ScaleBox`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "serde_json::Value")]
pub struct ScaleBoxCertificate {
    /// `[s₋, s₊]`.
    pub load_scale: [f64; 2],
    /// `[g₋, g₊]`.
    pub gain_scale: [f64; 2],
    pub holds: bool,
    /// λmin of the scaled Lyapunov matrix (`null` when none was found).
    pub p_min_eig: Option<f64>,
    /// Smallest eigenvalue of −(Aᵀ P + P A) over the vertices (`null` when none was found).
    pub lmi_min_eig: Option<f64>,
    /// Guaranteed decay rate of the Lyapunov function (1/s; `null` when none was found).
    pub decay_rate: Option<f64>,
    pub solver_seconds: f64,
    pub status: String,
    #[serde(flatten)]
    pub extra: Extra,
}

impl Secondary {
    /// Read a `secondary` block; `path` names it in messages (`secondary`).
    pub fn from_value(value: serde_json::Value, path: &str) -> Result<Secondary, FieldError> {
        let mut f = Fields::of(value, path)?;
        let k = f.required("k")?;
        let k_p = f.required("k_p")?;
        let links = f
            .list("links", SharingLink::from_value)?
            .ok_or_else(|| FieldError {
                field: f.path("links"),
                message: "is missing".to_string(),
            })?;
        let cost = f.optional("cost")?;
        let candidates = f.optional("candidates")?;
        let settling_s = f.optional("settling_s")?;
        let n_minus_1 = f.nested_list("n_minus_1", LinkLoss::from_value)?;
        let delay = f.nested("delay", DelayCertificate::from_value)?;
        let certificate = f
            .nested("certificate", SecondaryCertificate::from_value)?
            .ok_or_else(|| FieldError {
                field: f.path("certificate"),
                message: "is missing".to_string(),
            })?;
        Ok(Secondary {
            k,
            k_p,
            links,
            cost,
            candidates,
            settling_s,
            n_minus_1,
            delay,
            certificate,
            extra: f.map,
        })
    }
}

impl LinkLoss {
    /// Read an `n_minus_1` entry; `path` names it in messages.
    pub fn from_value(value: serde_json::Value, path: &str) -> Result<LinkLoss, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(LinkLoss {
            lost: f.required("lost")?,
            holds: f.required("holds")?,
            extra: f.map,
        })
    }
}

impl DelayCertificate {
    /// Read a `delay` block; `path` names it in messages.
    pub fn from_value(
        value: serde_json::Value,
        path: &str,
    ) -> Result<DelayCertificate, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(DelayCertificate {
            tau_max_s: f.required("tau_max_s")?,
            period_s: f.required("period_s")?,
            method: f.required("method")?,
            holds: f.required("holds")?,
            extra: f.map,
        })
    }
}

impl SecondaryCertificate {
    /// Read a secondary certificate; `path` names it in messages.
    pub fn from_value(
        value: serde_json::Value,
        path: &str,
    ) -> Result<SecondaryCertificate, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(SecondaryCertificate {
            holds: f.required("holds")?,
            method: f.optional("method")?,
            certified_box: f.nested("box", ScaleBoxCertificate::from_value)?,
            tried: f.nested_list("tried", ScaleBoxCertificate::from_value)?,
            max_real_eig: f.optional("max_real_eig")?,
            grid_max_real_eig: f.optional("grid_max_real_eig")?,
            grid_points: f.optional("grid_points")?,
            grid_box: f.nested("grid_box", ScaleBox::from_value)?,
            primary_max_real_eig: f.optional("primary_max_real_eig")?,
            extra: f.map,
        })
    }
}

impl ScaleBox {
    /// Read a box; `path` names it in messages.
    pub fn from_value(value: serde_json::Value, path: &str) -> Result<ScaleBox, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(ScaleBox {
            load_scale: f.required("load_scale")?,
            gain_scale: f.required("gain_scale")?,
            extra: f.map,
        })
    }
}

impl ScaleBoxCertificate {
    /// Read one box's certificate; `path` names it in messages.
    pub fn from_value(
        value: serde_json::Value,
        path: &str,
    ) -> Result<ScaleBoxCertificate, FieldError> {
        let mut f = Fields::of(value, path)?;
        Ok(ScaleBoxCertificate {
            load_scale: f.required("load_scale")?,
            gain_scale: f.required("gain_scale")?,
            holds: f.required("holds")?,
            p_min_eig: f.optional("p_min_eig")?,
            lmi_min_eig: f.optional("lmi_min_eig")?,
            decay_rate: f.optional("decay_rate")?,
            solver_seconds: f.required("solver_seconds")?,
            status: f.required("status")?,
            extra: f.map,
        })
    }
}

impl Design {
    /// The `secondary` block: finite gains and figures; links between two different DGs of
    /// the microgrid, no pair twice (in either order), finite per-link gains; lost links
    /// that are links of the block; a certified box when the certificate claims to hold.
    pub(super) fn check_secondary(&self, s: &Secondary, file: &str) -> Result<(), DesignError> {
        let invalid = |field: &str, message: String| DesignError::Invalid {
            file: file.to_string(),
            field: field.to_string(),
            message,
        };
        let finite = |field: &str, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(invalid(field, format!("must be finite, got {value}")))
            }
        };
        let non_negative = |field: &str, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be finite and >= 0, got {value}"),
                ))
            }
        };
        finite("secondary.k", s.k)?;
        finite("secondary.k_p", s.k_p)?;
        if let Some(t) = s.settling_s {
            finite("secondary.settling_s", t)?;
        }
        if let Some(c) = s.cost {
            non_negative("secondary.cost", c)?;
        }
        if s.links.is_empty() {
            return Err(invalid(
                "secondary.links",
                "must list at least one link (the layer's communication graph)".to_string(),
            ));
        }
        let m = &self.microgrid;
        let mut pairs: Vec<(usize, usize)> = Vec::with_capacity(s.links.len());
        for (n, link) in s.links.iter().enumerate() {
            let field = format!("secondary.links[{n}]");
            let (a, b) = (&link.a, &link.b);
            let pair = match (m.dg_index(a), m.dg_index(b)) {
                (Some(i), Some(j)) if i != j => (i.min(j), i.max(j)),
                (Some(_), Some(_)) => {
                    return Err(invalid(
                        &field,
                        format!("[{a:?}, {b:?}] links a DG to itself"),
                    ))
                }
                _ => {
                    return Err(invalid(
                        &field,
                        format!("[{a:?}, {b:?}] must name two DGs of the microgrid"),
                    ))
                }
            };
            if let Some(first) = pairs.iter().position(|p| *p == pair) {
                return Err(invalid(
                    &field,
                    format!(
                        "[{a:?}, {b:?}] links the pair of secondary.links[{first}] again (links are undirected)"
                    ),
                ));
            }
            pairs.push(pair);
            for (what, gain) in [("k", link.k), ("k_p", link.k_p)] {
                if let Some(g) = gain.filter(|g| !g.is_finite()) {
                    return Err(invalid(
                        &field,
                        format!("[{a:?}, {b:?}]: its {what} must be finite, got {g}"),
                    ));
                }
            }
        }
        for (n, loss) in s.n_minus_1.iter().enumerate() {
            let [a, b] = &loss.lost;
            let lost = match (m.dg_index(a), m.dg_index(b)) {
                (Some(i), Some(j)) => Some((i.min(j), i.max(j))),
                _ => None,
            };
            if !lost.is_some_and(|p| pairs.contains(&p)) {
                return Err(invalid(
                    &format!("secondary.n_minus_1[{n}].lost"),
                    format!("[{a:?}, {b:?}] must be a link of secondary.links"),
                ));
            }
        }
        if let Some(d) = &s.delay {
            non_negative("secondary.delay.tau_max_s", d.tau_max_s)?;
            non_negative("secondary.delay.period_s", d.period_s)?;
        }
        let c = &s.certificate;
        for (field, value) in [
            ("secondary.certificate.max_real_eig", c.max_real_eig),
            (
                "secondary.certificate.grid_max_real_eig",
                c.grid_max_real_eig,
            ),
            (
                "secondary.certificate.primary_max_real_eig",
                c.primary_max_real_eig,
            ),
        ] {
            if let Some(x) = value {
                finite(field, x)?;
            }
        }
        if c.holds && !c.certified_box.as_ref().is_some_and(|b| b.holds) {
            return Err(invalid(
                "secondary.certificate.box",
                "must be a box that holds when the certificate holds".to_string(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{document, parse};
    use super::*;
    use serde_json::{json, Value};

    /// A block as `dcmg secondary` writes it, a designed network's fields (per-link gains,
    /// cost, N−1 and delay certificates), plus fields no consumer knows.
    fn block() -> Value {
        let cube = |holds: bool| {
            json!({"load_scale": [0.5, 2.0], "gain_scale": [0.5, 2.0], "holds": holds,
                   "p_min_eig": if holds { json!(0.25) } else { Value::Null },
                   "lmi_min_eig": if holds { json!(1e-3) } else { Value::Null },
                   "decay_rate": if holds { json!(0.1) } else { Value::Null },
                   "solver_seconds": 0.0, "status": "centre Lyapunov"})
        };
        json!({
            "k": 3.0, "k_p": 0.25,
            "links": [["DG1", "DG2"], ["DG2", "DG3", 5.0, 0.5], ["DG4", "DG3", null, 0.75]],
            "cost": 3.0, "candidates": 6,
            "settling_s": 4.2, "future_field": {"a": [1, 2]},
            "n_minus_1": [{"lost": ["DG1", "DG2"], "holds": false, "reason": "disconnects DG1"},
                          {"lost": ["DG3", "DG2"], "holds": true}],
            "delay": {"tau_max_s": 0.06, "period_s": 0.01, "method": "lifted", "holds": true,
                      "margin": 1.2},
            "certificate": {
                "method": "test", "holds": true, "box": cube(true), "tried": [cube(false), cube(true)],
                "max_real_eig": -0.5, "grid_max_real_eig": -0.4, "grid_points": 49,
                "grid_box": {"load_scale": [0.5, 2.0], "gain_scale": [0.5, 2.0]},
                "primary_max_real_eig": -0.3, "note": "kept"
            }
        })
    }

    /// The refusal of `doc` with `secondary` changed by `edit`, as text.
    fn refusal(edit: impl FnOnce(&mut Value)) -> String {
        let mut b = block();
        edit(&mut b);
        match parse(&document(Some(b))) {
            Ok(d) => panic!("accepted: {:?}", d.secondary),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_string_gain_is_refused_naming_its_field() {
        let e = refusal(|b| b["k"] = json!("1"));
        assert!(e.starts_with("d.json: secondary.k "), "{e}");
        let e = refusal(|b| b["k_p"] = json!(null));
        assert!(e.starts_with("d.json: secondary.k_p "), "{e}");
    }

    #[test]
    fn malformed_secondary_blocks_are_refused_with_the_field_name() {
        type Edit = fn(&mut Value);
        let cases: [(&str, Edit); 26] = [
            ("secondary.k is missing", |b| {
                b.as_object_mut().unwrap().remove("k");
            }),
            ("secondary.links is missing", |b| {
                b.as_object_mut().unwrap().remove("links");
            }),
            ("secondary.links must be an array", |b| {
                b["links"] = json!("DG1-DG2")
            }),
            ("secondary.links[0] must be [a, b] or [a, b, k, k_p]", |b| {
                b["links"] = json!([["DG1"]])
            }),
            ("secondary.links[1] must be [a, b] or [a, b, k, k_p]", |b| {
                b["links"][1] = json!(["DG2", "DG3", 5.0])
            }),
            ("secondary.links[1] must be [a, b] or [a, b, k, k_p]", |b| {
                b["links"][1] = json!(["DG2", "DG3", "5", 0.5])
            }),
            ("secondary.links[2] must be [a, b] or [a, b, k, k_p]", |b| {
                b["links"][2] = json!(["DG4", 3])
            }),
            ("secondary.links must list at least one link", |b| {
                b["links"] = json!([])
            }),
            (
                "secondary.links[1] [\"DG2\", \"DG9\"] must name two DGs",
                |b| b["links"][1] = json!(["DG2", "DG9"]),
            ),
            (
                "secondary.links[0] [\"DG1\", \"DG1\"] links a DG to itself",
                |b| b["links"][0] = json!(["DG1", "DG1"]),
            ),
            (
                "secondary.links[2] [\"DG2\", \"DG1\"] links the pair of secondary.links[0] again",
                |b| b["links"][2] = json!(["DG2", "DG1"]),
            ),
            (
                "secondary.links[2] [\"DG1\", \"DG2\"] links the pair of secondary.links[0] again",
                |b| b["links"][2] = json!(["DG1", "DG2", 1.0, 1.0]),
            ),
            ("secondary.settling_s has the wrong type", |b| {
                b["settling_s"] = json!("4 s")
            }),
            ("secondary.cost has the wrong type", |b| {
                b["cost"] = json!("3")
            }),
            ("secondary.cost must be finite and >= 0", |b| {
                b["cost"] = json!(-1.0)
            }),
            ("secondary.candidates has the wrong type", |b| {
                b["candidates"] = json!(-6)
            }),
            ("secondary.n_minus_1 must be an array", |b| {
                b["n_minus_1"] = json!({"lost": ["DG1", "DG2"]})
            }),
            ("secondary.n_minus_1[1].holds is missing", |b| {
                b["n_minus_1"][1].as_object_mut().unwrap().remove("holds");
            }),
            ("secondary.n_minus_1[0].lost has the wrong type", |b| {
                b["n_minus_1"][0]["lost"] = json!(["DG1"])
            }),
            (
                "secondary.n_minus_1[1].lost [\"DG1\", \"DG4\"] must be a link of secondary.links",
                |b| b["n_minus_1"][1]["lost"] = json!(["DG1", "DG4"]),
            ),
            ("secondary.delay.tau_max_s is missing", |b| {
                b["delay"].as_object_mut().unwrap().remove("tau_max_s");
            }),
            ("secondary.delay.method has the wrong type", |b| {
                b["delay"]["method"] = json!(1)
            }),
            ("secondary.delay.period_s must be finite and >= 0", |b| {
                b["delay"]["period_s"] = json!(-0.01)
            }),
            ("secondary.certificate is missing", |b| {
                b.as_object_mut().unwrap().remove("certificate");
            }),
            ("secondary.certificate.tried[1].status is missing", |b| {
                b["certificate"]["tried"][1]
                    .as_object_mut()
                    .unwrap()
                    .remove("status");
            }),
            ("secondary.certificate.box must be a box that holds", |b| {
                b["certificate"]["box"] = Value::Null
            }),
        ];
        for (want, edit) in cases {
            let e = refusal(edit);
            assert!(
                e.starts_with(&format!("d.json: {want}")),
                "want {want:?}, got {e:?}"
            );
        }
        let e = refusal(|b| *b = json!([1, 2]));
        assert!(e.starts_with("d.json: secondary must be an object"), "{e}");
    }

    /// Per-link gains that are not finite (JSON has no NaN: a block built in code).
    #[test]
    fn a_non_finite_per_link_gain_is_refused_by_the_check() {
        let mut d = parse(&document(Some(block()))).unwrap();
        let s = d.secondary.as_mut().unwrap();
        s.links[1].k_p = Some(f64::INFINITY);
        let block = d.secondary.clone().unwrap();
        let e = d.check_secondary(&block, "d.json").unwrap_err().to_string();
        assert!(
            e.starts_with("d.json: secondary.links[1] [\"DG2\", \"DG3\"]: its k_p must be finite"),
            "{e}"
        );
    }

    #[test]
    fn a_secondary_block_round_trips_with_its_typed_and_unknown_fields() {
        let d = parse(&document(Some(block()))).unwrap();
        let s = d.secondary.as_ref().unwrap();
        assert_eq!((s.k, s.k_p, s.settling_s), (3.0, 0.25, Some(4.2)));
        assert_eq!(
            s.links,
            vec![
                SharingLink::new("DG1", "DG2"),
                SharingLink::with_gains("DG2", "DG3", 5.0, 0.5),
                SharingLink {
                    a: "DG4".into(),
                    b: "DG3".into(),
                    k: None,
                    k_p: Some(0.75)
                },
            ]
        );
        assert_eq!(s.links[2].gains(s.k, s.k_p), (3.0, 0.75));
        assert_eq!((s.cost, s.candidates), (Some(3.0), Some(6)));
        assert_eq!(s.n_minus_1.len(), 2);
        assert_eq!(s.n_minus_1[0].lost, ["DG1".to_string(), "DG2".to_string()]);
        assert!(!s.n_minus_1[0].holds && s.n_minus_1[1].holds);
        assert_eq!(s.n_minus_1[0].extra["reason"], json!("disconnects DG1"));
        let delay = s.delay.as_ref().unwrap();
        assert_eq!(
            (delay.tau_max_s, delay.period_s, delay.holds),
            (0.06, 0.01, true)
        );
        assert_eq!(delay.method, "lifted");
        assert_eq!(delay.extra["margin"], json!(1.2));
        assert_eq!(s.certificate.tried.len(), 2);
        assert_eq!(s.certificate.tried[0].p_min_eig, None);
        assert_eq!(s.extra["future_field"], json!({"a": [1, 2]}));
        // written back in the same shape: [a, b] and [a, b, k, k_p]
        let written: Value = serde_json::from_str(&d.to_json_pretty()).unwrap();
        assert_eq!(written["secondary"], block());
        // serde's own path (a Design deserialised directly) reads it the same way
        let direct: Design = serde_json::from_value(document(Some(block()))).unwrap();
        assert_eq!(direct, d);
        let e = serde_json::from_value::<Design>(document(Some(json!({"k": "1"})))).unwrap_err();
        assert!(e.to_string().contains("secondary.k "), "{e}");
        // the fields of a block without a designed network stay absent
        let mut plain = block();
        for key in ["cost", "candidates", "n_minus_1", "delay"] {
            plain.as_object_mut().unwrap().remove(key);
        }
        let d = parse(&document(Some(plain.clone()))).unwrap();
        let s = d.secondary.as_ref().unwrap();
        assert!(s.n_minus_1.is_empty() && s.delay.is_none() && s.cost.is_none());
        let written: Value = serde_json::from_str(&d.to_json_pretty()).unwrap();
        assert_eq!(written["secondary"], plain);
    }

    #[test]
    fn an_absent_or_null_secondary_block_is_none() {
        assert_eq!(parse(&document(None)).unwrap().secondary, None);
        assert_eq!(parse(&document(Some(Value::Null))).unwrap().secondary, None);
        let written = parse(&document(None)).unwrap().to_json_pretty();
        assert!(!written.contains("secondary"));
    }
}
