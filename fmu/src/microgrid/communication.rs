//! The optional top-level `communication` block of a microgrid file (FORMAT.md,
//! "Communication") and [`CommGraph`], the one undirected network type of the sharing
//! layer: the candidate links a design may choose from, and the chosen network.
//!
//! ```json
//! "communication": { "candidates": [["DG1", "DG2", 1.0], ...], "resilience": "n-1",
//!                    "delay_s": 0.01, "settle_s": 1.0 }
//! ```
//!
//! Every field is optional (defaults: the candidates of [`Graph`], `n-1`, 10 ms,
//! 1 s). Each rule of FORMAT.md is refused by name (`communication.candidates[2]`): a pair
//! listed twice in either order, an id that names no DG, a DG paired with itself, a cost
//! that is not finite and > 0, a negative `delay_s`, a `settle_s` that is not > 0, an
//! unknown field. An empty `candidates` list is refused too (it can carry no network; omit
//! the field for the default).
//!
//! May use: the parent's error type and [`Microgrid`]; nalgebra, serde.

use super::{Microgrid, MicrogridError};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Default `delay_s`: the delay, and sampling period, the designed exchange must tolerate (s).
pub const DEFAULT_DELAY_S: f64 = 0.01;
/// Default `settle_s`: the sharing settling time the design must reach (s).
pub const DEFAULT_SETTLE_S: f64 = 1.0;

/// What the designed network must survive (`resilience`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Resilience {
    /// `"n-1"` (default): certified with any one link lost.
    #[default]
    #[serde(rename = "n-1")]
    N1,
    /// `"none"`: no loss needs to be survived.
    #[serde(rename = "none")]
    None,
}

impl Resilience {
    /// The name in the file.
    pub fn name(self) -> &'static str {
        match self {
            Resilience::N1 => "n-1",
            Resilience::None => "none",
        }
    }
}

/// One candidate link: an unordered pair of distinct DG ids and its cost (> 0), written
/// `[a, b, cost]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(into = "(String, String, f64)", from = "(String, String, f64)")]
pub struct Candidate {
    pub a: String,
    pub b: String,
    pub cost: f64,
}

impl From<Candidate> for (String, String, f64) {
    fn from(c: Candidate) -> Self {
        (c.a, c.b, c.cost)
    }
}

impl From<(String, String, f64)> for Candidate {
    fn from((a, b, cost): (String, String, f64)) -> Self {
        Candidate { a, b, cost }
    }
}

/// The `communication` block, with the defaults of FORMAT.md filled in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Communication {
    /// The pairs that may be linked (`None`: the defaults of [`Graph`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub candidates: Option<Vec<Candidate>>,
    pub resilience: Resilience,
    /// Delay, and sampling period, of the exchanged values to tolerate (s, ≥ 0).
    pub delay_s: f64,
    /// Sharing settling time to reach (s, > 0).
    pub settle_s: f64,
}

impl Default for Communication {
    fn default() -> Self {
        Communication {
            candidates: None,
            resilience: Resilience::N1,
            delay_s: DEFAULT_DELAY_S,
            settle_s: DEFAULT_SETTLE_S,
        }
    }
}

/// Which pairs are candidates when the file lists none (FORMAT.md): the `hard` graph (every
/// pair of DGs joined by a line, cost 1) or the `soft` one (every pair: cost 1 if joined by
/// a line, else the soft factor). The one hard/soft choice of the toolchain: the CLI's
/// `--graph`, the design file's `settings.graph` and the default candidates of both of the
/// designer's layers (the primary consensus pairs and the sharing network).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Graph {
    /// Only DGs joined by a line may be linked.
    Hard,
    /// Any pair may be linked; a pair not joined by a line costs the soft factor.
    Soft,
}

impl Graph {
    /// The name in files and on the command line (`hard`, `soft`).
    pub fn name(self) -> &'static str {
        match self {
            Graph::Hard => "hard",
            Graph::Soft => "soft",
        }
    }
}

/// One undirected link of a [`CommGraph`]: DGs `i < j` (indices into `microgrid.dgs`) and
/// its cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommLink {
    pub i: usize,
    pub j: usize,
    pub cost: f64,
}

/// Why a [`CommGraph`] cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraphError {
    #[error("link {k} joins DG {i} to itself")]
    SelfLoop { k: usize, i: usize },
    #[error("link {k} names DG {i}, the graph has {n}")]
    OutOfRange { k: usize, i: usize, n: usize },
    #[error("link {k} joins DGs {i} and {j} again (first as link {first})")]
    Duplicate {
        k: usize,
        i: usize,
        j: usize,
        first: usize,
    },
    #[error("link {k} has cost {cost}, must be finite and > 0")]
    BadCost { k: usize, cost: f64 },
}

/// An undirected graph on the N DGs of a microgrid: links `i < j` with a cost each, in a
/// fixed order (the file's, for candidates). The sharing layer's network and its candidate
/// set are both this type.
#[derive(Debug, Clone, PartialEq)]
pub struct CommGraph {
    n: usize,
    links: Vec<CommLink>,
}

impl CommGraph {
    /// A graph on `n` nodes with the links `(a, b, cost)` in this order (each stored with
    /// i = min, j = max); refused: a self-loop, a node ≥ n, a pair twice, a cost that is not
    /// finite and > 0.
    pub fn new(
        n: usize,
        links: impl IntoIterator<Item = (usize, usize, f64)>,
    ) -> Result<CommGraph, GraphError> {
        let mut graph = CommGraph {
            n,
            links: Vec::new(),
        };
        for (k, (a, b, cost)) in links.into_iter().enumerate() {
            if let Some(&i) = [a, b].iter().find(|&&x| x >= n) {
                return Err(GraphError::OutOfRange { k, i, n });
            }
            if a == b {
                return Err(GraphError::SelfLoop { k, i: a });
            }
            if !(cost.is_finite() && cost > 0.0) {
                return Err(GraphError::BadCost { k, cost });
            }
            let (i, j) = (a.min(b), a.max(b));
            if let Some(first) = graph.position(i, j) {
                return Err(GraphError::Duplicate { k, i, j, first });
            }
            graph.links.push(CommLink { i, j, cost });
        }
        Ok(graph)
    }

    /// Number of nodes (DGs).
    pub fn n_nodes(&self) -> usize {
        self.n
    }

    /// The links, in order.
    pub fn links(&self) -> &[CommLink] {
        &self.links
    }

    /// Number of links.
    pub fn len(&self) -> usize {
        self.links.len()
    }

    pub fn is_empty(&self) -> bool {
        self.links.is_empty()
    }

    /// The pairs `(i, j)`, `i < j`, in order.
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        self.links.iter().map(|l| (l.i, l.j)).collect()
    }

    /// Position of the link between `a` and `b` (either order).
    pub fn position(&self, a: usize, b: usize) -> Option<usize> {
        let (i, j) = (a.min(b), a.max(b));
        self.links.iter().position(|l| l.i == i && l.j == j)
    }

    pub fn contains(&self, a: usize, b: usize) -> bool {
        self.position(a, b).is_some()
    }

    /// Sum of the links' costs.
    pub fn total_cost(&self) -> f64 {
        self.links.iter().map(|l| l.cost).sum()
    }

    /// The symmetric 0/1 adjacency matrix (zero diagonal).
    pub fn adjacency(&self) -> DMatrix<f64> {
        let mut a = DMatrix::zeros(self.n, self.n);
        for l in &self.links {
            a[(l.i, l.j)] = 1.0;
            a[(l.j, l.i)] = 1.0;
        }
        a
    }

    /// The Laplacian `Σ_k w_k (e_i − e_j)(e_i − e_j)ᵀ` of the links weighted by `weights`
    /// (one per link, in order).
    pub fn laplacian(&self, weights: &[f64]) -> DMatrix<f64> {
        assert_eq!(weights.len(), self.links.len(), "one weight per link");
        let mut m = DMatrix::zeros(self.n, self.n);
        for (l, w) in self.links.iter().zip(weights) {
            m[(l.i, l.i)] += w;
            m[(l.j, l.j)] += w;
            m[(l.i, l.j)] -= w;
            m[(l.j, l.i)] -= w;
        }
        m
    }

    /// The neighbours of node `i`, in link order.
    pub fn neighbours(&self, i: usize) -> Vec<usize> {
        self.links
            .iter()
            .filter_map(|l| match (l.i == i, l.j == i) {
                (true, _) => Some(l.j),
                (_, true) => Some(l.i),
                _ => None,
            })
            .collect()
    }

    /// The connected component of every node, numbered 0, 1, … in order of their smallest
    /// node.
    pub fn components(&self) -> Vec<usize> {
        let mut label = vec![usize::MAX; self.n];
        let mut next = 0;
        for start in 0..self.n {
            if label[start] != usize::MAX {
                continue;
            }
            label[start] = next;
            let mut stack = vec![start];
            while let Some(v) = stack.pop() {
                for w in self.neighbours(v) {
                    if label[w] == usize::MAX {
                        label[w] = next;
                        stack.push(w);
                    }
                }
            }
            next += 1;
        }
        label
    }

    /// True when every node is reachable from every other (a graph on 0 or 1 node is).
    pub fn is_connected(&self) -> bool {
        self.components().iter().all(|&c| c == 0)
    }

    /// The graph with link `k` removed (the others in order).
    pub fn without(&self, k: usize) -> CommGraph {
        let mut g = self.clone();
        g.links.remove(k);
        g
    }

    /// The graph of the links `keep` (positions, in the given order).
    pub fn subgraph(&self, keep: &[usize]) -> CommGraph {
        CommGraph {
            n: self.n,
            links: keep.iter().map(|&k| self.links[k]).collect(),
        }
    }
}

/// Read the `communication` block of `file`: its shape (an object of the four fields,
/// candidates `[a, b, cost]`, a known `resilience`, numbers); the rules on the values are
/// [`check`]'s, run by [`Microgrid::validate`].
pub(super) fn parse(value: serde_json::Value, file: &str) -> Result<Communication, MicrogridError> {
    let fail = |field: &str, rule: &str, got: String| invalid(file, field, rule, got);
    let serde_json::Value::Object(map) = value else {
        return Err(MicrogridError::Shape {
            file: file.to_string(),
            element: ELEMENT.to_string(),
            message: format!("must be an object, got {value}"),
        });
    };
    if let Some(key) = map.keys().find(|k| !FIELDS.contains(&k.as_str())) {
        return Err(fail(
            key,
            &format!("is not a field of the block ({})", FIELDS.join(", ")),
            map[key].to_string(),
        ));
    }
    let mut c = Communication::default();
    let number = |key: &str| -> Result<Option<f64>, MicrogridError> {
        match map.get(key) {
            None => Ok(None),
            Some(v) => v
                .as_f64()
                .map(Some)
                .ok_or_else(|| fail(key, "must be a number", v.to_string())),
        }
    };
    if let Some(d) = number("delay_s")? {
        c.delay_s = d;
    }
    if let Some(s) = number("settle_s")? {
        c.settle_s = s;
    }
    if let Some(r) = map.get("resilience") {
        c.resilience = match r.as_str() {
            Some("n-1") => Resilience::N1,
            Some("none") => Resilience::None,
            _ => {
                return Err(fail(
                    "resilience",
                    "must be \"n-1\" or \"none\"",
                    r.to_string(),
                ))
            }
        };
    }
    if let Some(list) = map.get("candidates") {
        let serde_json::Value::Array(items) = list else {
            return Err(fail(
                "candidates",
                "must be an array of [a, b, cost]",
                list.to_string(),
            ));
        };
        let mut out = Vec::with_capacity(items.len());
        for (k, item) in items.iter().enumerate() {
            let parsed = match item.as_array().map(Vec::as_slice) {
                Some([a, b, cost]) => match (a.as_str(), b.as_str(), cost.as_f64()) {
                    (Some(a), Some(b), Some(cost)) => Some(Candidate {
                        a: a.to_string(),
                        b: b.to_string(),
                        cost,
                    }),
                    _ => None,
                },
                _ => None,
            };
            out.push(parsed.ok_or_else(|| {
                fail(
                    &format!("candidates[{k}]"),
                    "must be [a, b, cost] (two DG ids and a number)",
                    item.to_string(),
                )
            })?);
        }
        c.candidates = Some(out);
    }
    Ok(c)
}

const ELEMENT: &str = "communication";
const FIELDS: [&str; 4] = ["candidates", "resilience", "delay_s", "settle_s"];

fn invalid(file: &str, field: &str, rule: &str, got: String) -> MicrogridError {
    MicrogridError::Invalid {
        file: file.to_string(),
        element: ELEMENT.to_string(),
        field: field.to_string(),
        rule: rule.to_string(),
        got,
    }
}

/// The rules of FORMAT.md on the block's values (the module documentation), for a
/// microgrid whose DG ids are valid.
pub(super) fn check(c: &Communication, m: &Microgrid, file: &str) -> Result<(), MicrogridError> {
    let fail = |field: &str, rule: &str, got: String| invalid(file, field, rule, got);
    if !(c.delay_s.is_finite() && c.delay_s >= 0.0) {
        return Err(fail(
            "delay_s",
            "must be finite and >= 0",
            c.delay_s.to_string(),
        ));
    }
    if !(c.settle_s.is_finite() && c.settle_s > 0.0) {
        return Err(fail(
            "settle_s",
            "must be finite and > 0",
            c.settle_s.to_string(),
        ));
    }
    let Some(list) = &c.candidates else {
        return Ok(());
    };
    if list.is_empty() {
        return Err(fail(
            "candidates",
            "must list at least one pair (omit it for the default candidates)",
            "[]".to_string(),
        ));
    }
    let mut seen: Vec<(usize, usize)> = Vec::with_capacity(list.len());
    for (k, cand) in list.iter().enumerate() {
        let field = format!("candidates[{k}]");
        let shown = || format!("[{:?}, {:?}, {}]", cand.a, cand.b, cand.cost);
        let (Some(i), Some(j)) = (m.dg_index(&cand.a), m.dg_index(&cand.b)) else {
            return Err(fail(&field, "must name two DGs of the microgrid", shown()));
        };
        if i == j {
            return Err(fail(&field, "must join two different DGs", shown()));
        }
        if !(cand.cost.is_finite() && cand.cost > 0.0) {
            return Err(fail(
                &field,
                "must have a cost that is finite and > 0",
                shown(),
            ));
        }
        let pair = (i.min(j), i.max(j));
        if let Some(first) = seen.iter().position(|p| *p == pair) {
            return Err(fail(
                &field,
                &format!("must not list a pair again (candidates[{first}], in either order)"),
                shown(),
            ));
        }
        seen.push(pair);
    }
    Ok(())
}

impl Microgrid {
    /// The `communication` block, or its defaults (FORMAT.md) when the file has none.
    pub fn communication(&self) -> Communication {
        self.communication.clone().unwrap_or_default()
    }

    /// The default candidates of FORMAT.md (the file's `candidates` are not consulted):
    /// `Hard`, every pair of DGs joined by a line at cost 1; `Soft`, every pair, cost 1 if
    /// joined by a line and `soft_factor` (> 0; unused on the hard graph) otherwise. Pairs
    /// `i < j` in lexicographic order.
    pub fn default_candidates(
        &self,
        graph: Graph,
        soft_factor: f64,
    ) -> Result<CommGraph, GraphError> {
        let physical = self.physical_neighbours();
        let n = self.n_dgs();
        let links: Vec<(usize, usize, f64)> = match graph {
            Graph::Hard => physical.iter().map(|&(i, j)| (i, j, 1.0)).collect(),
            Graph::Soft => (0..n)
                .flat_map(|i| ((i + 1)..n).map(move |j| (i, j)))
                .map(|(i, j)| {
                    let cost = if physical.contains(&(i, j)) {
                        1.0
                    } else {
                        soft_factor
                    };
                    (i, j, cost)
                })
                .collect(),
        };
        CommGraph::new(n, links)
    }

    /// The candidate links a design chooses from: the file's `communication.candidates`
    /// (in the file's order), else [`Microgrid::default_candidates`] of `graph` and
    /// `soft_factor`.
    pub fn candidates(&self, graph: Graph, soft_factor: f64) -> Result<CommGraph, GraphError> {
        match self
            .communication
            .as_ref()
            .and_then(|c| c.candidates.as_ref())
        {
            Some(list) => CommGraph::new(
                self.n_dgs(),
                list.iter().map(|c| {
                    let index = |id: &str| self.dg_index(id).unwrap_or(usize::MAX);
                    (index(&c.a), index(&c.b), c.cost)
                }),
            ),
            None => self.default_candidates(graph, soft_factor),
        }
    }
}
