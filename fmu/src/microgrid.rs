//! The microgrid description (`dcmg/1`, the shared microgrid format).
//!
//! A microgrid is N distributed generators (DGs) — buck converters with an RLC output filter
//! and a ZIP load at their point of common coupling (PCC) — and L RL power lines between them
//! (paper, Sec. III, Eqs. (1)–(5)).
//!
//! Conventions of the format:
//! * **Incidence** `B ∈ ℝ^{N×L}`: `B[i][l] = +1` if line `l` leaves DG `i` (`from`), `−1` if it
//!   enters (`to`), else 0. The line current is positive from `from` to `to`, so the net current
//!   a DG injects into the network is `I_i = Σ_l B_il I_l` (paper Eq. (2)) and the voltage that
//!   drives line `l` is `ū_l = Σ_i B_il V_i` (paper Eq. (3)).
//! * **Per-unit current**: `I_rated,i = p_rated,i / v_nominal`, per-unit `I_ti / I_rated,i`.
//!   This is the paper's `P_n` expressed in amperes.
//!
//! Parsing rejects unknown fields; [`Microgrid::validate`] checks every rule of the format and
//! reports the first violation as `file: element.field must be …, got …`.
//!
//! The optional `communication` block and the network type [`CommGraph`] are
//! [`communication`]'s.
//!
//! May use: nalgebra, serde (no other module of the crate).

pub mod communication;

pub use communication::{
    Candidate, CommGraph, CommLink, Communication, Graph, GraphError, Resilience,
};

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fmt;
use std::path::Path;

/// The schema tag every microgrid file carries.
pub const SCHEMA: &str = "dcmg/1";

/// Default converter input voltage per volt of `v_nominal` (FORMAT.md: `v_in = 2.5 · v_nominal`,
/// the paper's 120 V converters at 48 V).
pub const DEFAULT_V_IN_PER_V_NOMINAL: f64 = 2.5;

/// Default converter current limit per ampere of rated current (FORMAT.md:
/// `i_max = 1.5 · I_rated`).
pub const DEFAULT_I_MAX_PER_I_RATED: f64 = 1.5;

/// One ZIP load at a DG's PCC (paper Eq. (4)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Load {
    /// Constant-impedance part `R_L = 1/Y_L` in Ω; `None` (JSON `null`) means no impedance load.
    pub r: Option<f64>,
    /// Constant-current part `Ī_L` in A.
    pub i: f64,
    /// Constant-power part `P_L` in W (the synthesis assumes 0; the simulation honours it).
    pub p: f64,
}

impl Load {
    /// Conductance `Y_L = 1/R_L` in S (0 when there is no impedance load).
    pub fn conductance(&self) -> f64 {
        self.r.map_or(0.0, |r| 1.0 / r)
    }
}

/// One distributed generator (paper Eq. (1)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dg {
    pub id: String,
    /// Power rating in W.
    pub p_rated: f64,
    /// Converter internal resistance `R_t` in Ω.
    pub r_t: f64,
    /// Converter internal inductance `L_t` in H.
    pub l_t: f64,
    /// Filter capacitance `C_t` in F.
    pub c_t: f64,
    pub load: Load,
    /// Converter input voltage `v_in` in V: a buck converter commands `0 ≤ u_i ≤ v_in`
    /// (absent: [`Microgrid::v_in`]'s default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v_in: Option<f64>,
    /// Converter current limit `i_max` in A, `|I_ti| ≤ i_max` (absent: [`Microgrid::i_max`]'s
    /// default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub i_max: Option<f64>,
    /// The loads the design must hold for (absent: [`Microgrid::load_envelope`]'s default,
    /// from no load to rated loading).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub envelope: Option<LoadEnvelope>,
}

/// The range of one DG's loads in operation (FORMAT.md "Load envelope"): the
/// constant-impedance conductance `y = [lo, hi]` in S and the constant-power load
/// `p = [lo, hi]` in W. Constant-current loads do not change stability and are not bounded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadEnvelope {
    /// Bounds of the load conductance Y_L (S).
    pub y: [f64; 2],
    /// Bounds of the constant-power load P_L (W).
    pub p: [f64; 2],
}

/// The incremental-conductance box of a microgrid's load envelope: for every DG,
/// `g_lo ≤ g_i ≤ g_hi` (S) with `g_i = Y_Li − P_Li / V²` and V in `[v_min, v_max]`
/// (FORMAT.md): `g_lo = y_lo − p_hi / v_min²`, `g_hi = y_hi − p_lo / v_max²`.
#[derive(Debug, Clone, PartialEq)]
pub struct ConductanceBox {
    pub g_lo: Vec<f64>,
    pub g_hi: Vec<f64>,
    /// True when every DG's envelope is the default one (no `envelope` in the file).
    pub default: bool,
}

/// One RL power line (paper Eq. (3)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Line {
    pub id: String,
    /// DG id at the end the positive current leaves.
    pub from: String,
    /// DG id at the end the positive current enters.
    pub to: String,
    /// Resistance in Ω.
    pub r: f64,
    /// Inductance in H.
    pub l: f64,
}

/// A whole `dcmg/1` document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Microgrid {
    pub schema: String,
    pub name: String,
    /// Desired reference voltage `V̄_r` of every DG, in V.
    pub v_nominal: f64,
    /// Lower end of the admissible PCC voltage band, in V.
    pub v_min: f64,
    /// Upper end of the admissible PCC voltage band, in V.
    pub v_max: f64,
    pub dgs: Vec<Dg>,
    pub lines: Vec<Line>,
    /// What the sharing layer's network may use and must survive (FORMAT.md; absent:
    /// [`Microgrid::communication`]'s defaults).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub communication: Option<Communication>,
}

/// Why a microgrid file was refused. Every variant names the file it came from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MicrogridError {
    #[error("{file}: cannot read: {message}")]
    Io { file: String, message: String },
    #[error("{file}: malformed JSON: {message}")]
    Json { file: String, message: String },
    #[error("{file}: {element}: {message}")]
    Shape {
        file: String,
        element: String,
        message: String,
    },
    #[error("{file}: {element}.{field} {rule}, got {got}")]
    Invalid {
        file: String,
        element: String,
        field: String,
        rule: String,
        got: String,
    },
    #[error("{file}: the physical graph is not connected: {} are not reachable from {first}", unreachable.join(", "))]
    Disconnected {
        file: String,
        first: String,
        unreachable: Vec<String>,
    },
}

/// The top level with the element arrays kept raw, so that each DG and line can be
/// deserialised on its own and its errors can name it.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMicrogrid {
    schema: String,
    name: String,
    v_nominal: f64,
    v_min: f64,
    v_max: f64,
    dgs: Vec<serde_json::Value>,
    lines: Vec<serde_json::Value>,
    #[serde(default)]
    communication: Option<serde_json::Value>,
}

/// A label for array element `index` of `kind` (`DG3` when it has a string id, else `dgs[2]`).
fn element_label(value: &serde_json::Value, kind: &str, index: usize) -> String {
    match value.get("id").and_then(|v| v.as_str()) {
        Some(id) if !id.is_empty() => printable(id),
        _ => format!("{kind}[{index}]"),
    }
}

/// An id as it may appear in a one-line message: verbatim, or quoted and escaped when it
/// holds control characters.
fn printable(id: &str) -> String {
    if id.chars().any(|c| c.is_control()) {
        format!("{id:?}")
    } else {
        id.to_string()
    }
}

fn parse_elements<T: for<'de> Deserialize<'de>>(
    file: &str,
    kind: &str,
    raw: Vec<serde_json::Value>,
) -> Result<Vec<T>, MicrogridError> {
    raw.into_iter()
        .enumerate()
        .map(|(index, value)| {
            let element = element_label(&value, kind, index);
            serde_json::from_value(value).map_err(|e| MicrogridError::Shape {
                file: file.to_string(),
                element,
                message: e.to_string(),
            })
        })
        .collect()
}

/// A check `value > 0` (or `≥ 0`) on one field, with the rule in its message.
struct Check<'a> {
    file: &'a str,
}

impl Check<'_> {
    fn fail(&self, element: &str, field: &str, rule: &str, got: String) -> MicrogridError {
        MicrogridError::Invalid {
            file: self.file.to_string(),
            element: element.to_string(),
            field: field.to_string(),
            rule: rule.to_string(),
            got,
        }
    }

    fn positive(&self, element: &str, field: &str, value: f64) -> Result<(), MicrogridError> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.fail(element, field, "must be > 0", value.to_string()))
        }
    }

    fn non_negative(&self, element: &str, field: &str, value: f64) -> Result<(), MicrogridError> {
        if value.is_finite() && value >= 0.0 {
            Ok(())
        } else {
            Err(self.fail(element, field, "must be >= 0", value.to_string()))
        }
    }
}

impl Check<'_> {
    /// `[lo, hi]` with `0 ≤ lo ≤ hi`, both finite, and the nominal value inside.
    fn envelope(
        &self,
        element: &str,
        field: &str,
        bounds: [f64; 2],
        nominal: f64,
    ) -> Result<(), MicrogridError> {
        let [lo, hi] = bounds;
        for (k, v) in [lo, hi].into_iter().enumerate() {
            if !(v.is_finite() && v >= 0.0) {
                return Err(self.fail(
                    element,
                    &format!("{field}[{k}]"),
                    "must be finite and >= 0",
                    v.to_string(),
                ));
            }
        }
        if lo > hi {
            return Err(self.fail(
                element,
                field,
                "must have lo <= hi",
                format!("[{lo}, {hi}]"),
            ));
        }
        if !(lo..=hi).contains(&nominal) {
            return Err(self.fail(
                element,
                field,
                &format!("must contain the nominal load ({nominal})"),
                format!("[{lo}, {hi}]"),
            ));
        }
        Ok(())
    }
}

impl Microgrid {
    /// Parse and validate a `dcmg/1` document. `file` names the source in error messages.
    pub fn from_json_str(text: &str, file: &str) -> Result<Self, MicrogridError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| MicrogridError::Json {
                file: file.to_string(),
                message: e.to_string(),
            })?;
        Self::from_json_value(value, file)
    }

    /// Validate an already parsed JSON value (e.g. the `microgrid` block of a design file).
    pub fn from_json_value(value: serde_json::Value, file: &str) -> Result<Self, MicrogridError> {
        if let Some(schema) = value.get("schema") {
            if schema != SCHEMA {
                return Err(MicrogridError::Invalid {
                    file: file.to_string(),
                    element: "microgrid".to_string(),
                    field: "schema".to_string(),
                    rule: format!("must be \"{SCHEMA}\""),
                    got: schema.to_string(),
                });
            }
        }
        let raw: RawMicrogrid =
            serde_json::from_value(value).map_err(|e| MicrogridError::Shape {
                file: file.to_string(),
                element: "microgrid".to_string(),
                message: e.to_string(),
            })?;
        let microgrid = Microgrid {
            schema: raw.schema,
            name: raw.name,
            v_nominal: raw.v_nominal,
            v_min: raw.v_min,
            v_max: raw.v_max,
            dgs: parse_elements(file, "dgs", raw.dgs)?,
            lines: parse_elements(file, "lines", raw.lines)?,
            communication: match raw.communication {
                None | Some(serde_json::Value::Null) => None,
                Some(block) => Some(communication::parse(block, file)?),
            },
        };
        microgrid.validate(file)?;
        Ok(microgrid)
    }

    /// Read, parse and validate a microgrid file.
    pub fn from_path(path: &Path) -> Result<Self, MicrogridError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| MicrogridError::Io {
            file: file.clone(),
            message: e.to_string(),
        })?;
        Self::from_json_str(&text, &file)
    }

    /// Check every rule of the `dcmg/1` format; the first violation is returned.
    pub fn validate(&self, file: &str) -> Result<(), MicrogridError> {
        let check = Check { file };
        let grid = "microgrid";
        if self.schema != SCHEMA {
            return Err(check.fail(
                grid,
                "schema",
                &format!("must be \"{SCHEMA}\""),
                format!("{:?}", self.schema),
            ));
        }
        if self.name.trim().is_empty() {
            return Err(check.fail(
                grid,
                "name",
                "must not be empty",
                format!("{:?}", self.name),
            ));
        }
        check.positive(grid, "v_nominal", self.v_nominal)?;
        check.positive(grid, "v_min", self.v_min)?;
        if self.v_min > self.v_nominal {
            return Err(check.fail(
                grid,
                "v_min",
                &format!("must be <= v_nominal ({})", self.v_nominal),
                self.v_min.to_string(),
            ));
        }
        if !(self.v_max.is_finite() && self.v_nominal <= self.v_max) {
            return Err(check.fail(
                grid,
                "v_max",
                &format!("must be >= v_nominal ({})", self.v_nominal),
                self.v_max.to_string(),
            ));
        }
        if self.dgs.len() < 2 {
            return Err(check.fail(
                grid,
                "dgs",
                "must list at least 2 DGs",
                self.dgs.len().to_string(),
            ));
        }
        if self.lines.is_empty() {
            return Err(check.fail(grid, "lines", "must list at least 1 line", "0".to_string()));
        }

        // Ids: one namespace for DGs and lines, because the FMU's variable names
        // (`<DG>.V`, `<line>.I`) must not collide.
        let mut seen: HashMap<&str, &str> = HashMap::new();
        let all_ids = self
            .dgs
            .iter()
            .map(|d| (d.id.as_str(), "DG"))
            .chain(self.lines.iter().map(|l| (l.id.as_str(), "line")));
        for (index, (id, kind)) in all_ids.enumerate() {
            let element = if id.is_empty() {
                format!("element {index}")
            } else {
                printable(id)
            };
            if id.trim().is_empty() || id.chars().any(|c| c.is_control()) {
                return Err(check.fail(
                    &element,
                    "id",
                    "must be a non-empty name without control characters",
                    format!("{id:?}"),
                ));
            }
            if let Some(previous) = seen.insert(id, kind) {
                return Err(check.fail(
                    &element,
                    "id",
                    &format!("must be unique (already used by a {previous})"),
                    format!("{id:?}"),
                ));
            }
        }

        for dg in &self.dgs {
            let id = dg.id.as_str();
            check.positive(id, "p_rated", dg.p_rated)?;
            check.positive(id, "r_t", dg.r_t)?;
            check.positive(id, "l_t", dg.l_t)?;
            check.positive(id, "c_t", dg.c_t)?;
            if let Some(r) = dg.load.r {
                check.positive(id, "load.r", r)?;
            }
            check.non_negative(id, "load.i", dg.load.i)?;
            check.non_negative(id, "load.p", dg.load.p)?;
            if let Some(v_in) = dg.v_in {
                if !(v_in.is_finite() && v_in > self.v_max) {
                    return Err(check.fail(
                        id,
                        "v_in",
                        &format!("must be finite and > v_max ({})", self.v_max),
                        v_in.to_string(),
                    ));
                }
            }
            if let Some(i_max) = dg.i_max {
                check.positive(id, "i_max", i_max)?;
            }
            if let Some(env) = &dg.envelope {
                check.envelope(id, "envelope.y", env.y, dg.load.conductance())?;
                check.envelope(id, "envelope.p", env.p, dg.load.p)?;
            }
        }
        let dg_ids: HashMap<&str, usize> = self
            .dgs
            .iter()
            .enumerate()
            .map(|(i, d)| (d.id.as_str(), i))
            .collect();
        for line in &self.lines {
            let id = line.id.as_str();
            for (field, end) in [("from", &line.from), ("to", &line.to)] {
                if !dg_ids.contains_key(end.as_str()) {
                    return Err(check.fail(
                        id,
                        field,
                        "must name an existing DG",
                        format!("{end:?}"),
                    ));
                }
            }
            if line.from == line.to {
                return Err(check.fail(
                    id,
                    "to",
                    &format!("must differ from `from` ({:?})", line.from),
                    format!("{:?}", line.to),
                ));
            }
            check.positive(id, "r", line.r)?;
            check.positive(id, "l", line.l)?;
        }

        let unreachable = self.unreachable_from_first();
        if !unreachable.is_empty() {
            return Err(MicrogridError::Disconnected {
                file: file.to_string(),
                first: self.dgs[0].id.clone(),
                unreachable,
            });
        }
        if let Some(c) = &self.communication {
            communication::check(c, self, file)?;
        }
        Ok(())
    }

    /// DG ids not reachable from the first DG over the lines (empty when connected).
    fn unreachable_from_first(&self) -> Vec<String> {
        let n = self.dgs.len();
        let mut adjacency = vec![Vec::new(); n];
        for (a, b) in self.line_ends() {
            adjacency[a].push(b);
            adjacency[b].push(a);
        }
        let mut reached = vec![false; n];
        let mut stack = vec![0];
        reached[0] = true;
        while let Some(i) = stack.pop() {
            for &j in &adjacency[i] {
                if !reached[j] {
                    reached[j] = true;
                    stack.push(j);
                }
            }
        }
        self.dgs
            .iter()
            .zip(reached)
            .filter(|(_, r)| !r)
            .map(|(d, _)| d.id.clone())
            .collect()
    }

    /// Number of DGs, N.
    pub fn n_dgs(&self) -> usize {
        self.dgs.len()
    }

    /// Number of lines, L.
    pub fn n_lines(&self) -> usize {
        self.lines.len()
    }

    /// Index of a DG by id.
    pub fn dg_index(&self, id: &str) -> Option<usize> {
        self.dgs.iter().position(|d| d.id == id)
    }

    /// `(from, to)` DG indices of every line. Only valid on a validated microgrid.
    pub fn line_ends(&self) -> Vec<(usize, usize)> {
        self.lines
            .iter()
            .map(|l| {
                let from = self
                    .dg_index(&l.from)
                    .expect("validated: `from` names a DG");
                let to = self.dg_index(&l.to).expect("validated: `to` names a DG");
                (from, to)
            })
            .collect()
    }

    /// The incidence matrix `B ∈ ℝ^{N×L}` (see the module documentation for the sign).
    pub fn incidence(&self) -> DMatrix<f64> {
        let mut b = DMatrix::zeros(self.n_dgs(), self.n_lines());
        for (l, (from, to)) in self.line_ends().into_iter().enumerate() {
            b[(from, l)] += 1.0;
            b[(to, l)] -= 1.0;
        }
        b
    }

    /// Rated currents `I_rated,i = p_rated,i / v_nominal` in A (the paper's `P_n`).
    pub fn i_rated(&self) -> DVector<f64> {
        DVector::from_iterator(
            self.n_dgs(),
            self.dgs.iter().map(|d| d.p_rated / self.v_nominal),
        )
    }

    /// Load conductances `Y_L,i` in S.
    pub fn load_conductance(&self) -> DVector<f64> {
        DVector::from_iterator(self.n_dgs(), self.dgs.iter().map(|d| d.load.conductance()))
    }

    /// Incremental load conductances at the nominal voltage, `Y_L,i − P_L,i / v_nominal²`
    /// in S: the linearisation of the ZIP load the error system uses (a constant-power load
    /// P draws `P/V`, whose derivative is `−P/V²`; constant-current loads do not enter).
    pub fn incremental_conductance(&self) -> DVector<f64> {
        let v2 = self.v_nominal * self.v_nominal;
        DVector::from_iterator(
            self.n_dgs(),
            self.dgs
                .iter()
                .map(|d| d.load.conductance() - d.load.p / v2),
        )
    }

    /// Constant-current loads `Ī_L,i` in A.
    pub fn load_current(&self) -> DVector<f64> {
        DVector::from_iterator(self.n_dgs(), self.dgs.iter().map(|d| d.load.i))
    }

    /// Converter input voltage of DG `i` in V (FORMAT.md default `2.5 · v_nominal`).
    pub fn v_in(&self, i: usize) -> f64 {
        self.dgs[i]
            .v_in
            .unwrap_or(DEFAULT_V_IN_PER_V_NOMINAL * self.v_nominal)
    }

    /// Converter current limit of DG `i` in A (FORMAT.md default `1.5 · I_rated,i`).
    pub fn i_max(&self, i: usize) -> f64 {
        let dg = &self.dgs[i];
        dg.i_max
            .unwrap_or(DEFAULT_I_MAX_PER_I_RATED * dg.p_rated / self.v_nominal)
    }

    /// The load envelope of DG `i`: the file's, or the default of FORMAT.md, from no load to
    /// rated loading: `y = [0, max(Y_L, I_rated / v_min)]`, `p = [0, max(P_L, p_rated)]`.
    pub fn load_envelope(&self, i: usize) -> LoadEnvelope {
        let dg = &self.dgs[i];
        dg.envelope.unwrap_or_else(|| {
            let i_rated = dg.p_rated / self.v_nominal;
            LoadEnvelope {
                y: [0.0, dg.load.conductance().max(i_rated / self.v_min)],
                p: [0.0, dg.load.p.max(dg.p_rated)],
            }
        })
    }

    /// The incremental-conductance box of the load envelope (see [`ConductanceBox`]).
    pub fn conductance_box(&self) -> ConductanceBox {
        let (v_lo2, v_hi2) = (self.v_min * self.v_min, self.v_max * self.v_max);
        let (g_lo, g_hi) = (0..self.n_dgs())
            .map(|i| {
                let e = self.load_envelope(i);
                (e.y[0] - e.p[1] / v_lo2, e.y[1] - e.p[0] / v_hi2)
            })
            .unzip();
        ConductanceBox {
            g_lo,
            g_hi,
            default: self.dgs.iter().all(|d| d.envelope.is_none()),
        }
    }

    /// The weighted Laplacian of the line network, `B R⁻¹ Bᵀ` in S.
    pub fn line_laplacian(&self) -> DMatrix<f64> {
        let b = self.incidence();
        let r_inv = DVector::from_iterator(self.n_lines(), self.lines.iter().map(|l| 1.0 / l.r));
        &b * DMatrix::from_diagonal(&r_inv) * b.transpose()
    }

    /// Pairs `(i, j)`, `i < j`, of DGs joined by at least one line.
    pub fn physical_neighbours(&self) -> Vec<(usize, usize)> {
        let mut pairs: Vec<(usize, usize)> = self
            .line_ends()
            .into_iter()
            .map(|(a, b)| (a.min(b), a.max(b)))
            .collect();
        pairs.sort_unstable();
        pairs.dedup();
        pairs
    }

    /// The document as pretty JSON (what the design file embeds).
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).expect("a microgrid always serialises")
    }
}

impl fmt::Display for Microgrid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} DGs, {} lines, V_nominal {} V (band {}..{} V)",
            self.name,
            self.n_dgs(),
            self.n_lines(),
            self.v_nominal,
            self.v_min,
            self.v_max
        )
    }
}

#[cfg(test)]
mod tests;
