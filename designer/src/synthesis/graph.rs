//! Which DGs may talk: the communication graph both co-design modes choose links from.
//!
//! Uses: nothing of this crate. Used by: `synthesis::paper`, `synthesis::certified`, the
//! CLI.
//!
//! On the `hard` graph only DGs joined by a line (physical neighbours) may be linked; on
//! the `soft` graph every ordered pair may, a non-physical link costing `soft_factor` times
//! a physical one in the L1 link penalty.

use serde::{Deserialize, Serialize};

/// Which communication links may be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Graph {
    /// Only DGs joined by a line talk.
    Hard,
    /// Any pair may talk; non-physical pairs are penalised more.
    Soft,
}

impl Graph {
    pub fn name(self) -> &'static str {
        match self {
            Graph::Hard => "hard",
            Graph::Soft => "soft",
        }
    }

    /// The L1 cost factor of a link between two distinct DGs: 1 for physical neighbours,
    /// `soft_factor` for any other pair on the soft graph, `None` where the graph forbids
    /// the link.
    pub fn link_factor(self, physical: bool, soft_factor: f64) -> Option<f64> {
        match (self, physical) {
            (_, true) => Some(1.0),
            (Graph::Soft, false) => Some(soft_factor),
            (Graph::Hard, false) => None,
        }
    }
}

/// Whether DGs `i` and `j` are joined by a line; `physical` is
/// `Microgrid::physical_neighbours` (pairs `(min, max)`).
pub fn is_physical(physical: &[(usize, usize)], i: usize, j: usize) -> bool {
    physical.contains(&(i.min(j), i.max(j)))
}
