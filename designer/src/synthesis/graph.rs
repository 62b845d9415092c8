//! Which DGs may talk, for both layers: the microgrid's candidate links, and the directed
//! consensus pairs of the primary loop they allow.
//!
//! Uses: the FMU crate's [`Graph`] and [`CommGraph`] (`Microgrid::candidates`), `error`.
//! Used by: `synthesis::paper` (Theorem 3's link variables and their L1 costs),
//! `synthesis::certified` (θ's k_ij and their L1 costs), `sharing` (the candidates its
//! network is chosen from), the CLI.
//!
//! # Candidates (microgrids/FORMAT.md, `communication.candidates`)
//!
//! The candidates are undirected links {i, j}, i ≠ j, with a cost c_{ij} > 0: the
//! microgrid's `communication.candidates` when it lists them (in its order), else
//! FORMAT.md's default for the [`Graph`] (`--graph`): `hard`, every pair joined by a line
//! at cost 1; `soft`, every pair, at cost 1 if joined by a line and `soft_factor` otherwise.
//!
//! # Consensus pairs of the primary loop
//!
//! The consensus term of DG i, u_iG = Σ_j k_ij (Ĩ_tj/P_nj − Ĩ_ti/P_ni) (paper Eq. (12)), has
//! one gain per *ordered* pair (i listens to j). A candidate {i, j} of cost c allows both
//! (i, j) and (j, i), each with the L1 cost factor c: the link penalty is
//! Σ_{(i,j) allowed} c_{ij} |k_ij| (certified mode, on θ's k entries) and
//! c_link Σ_{(i,j) allowed} c_{ij} |Q_I[i,j]| (paper mode, Theorem 3); every other k_ij is
//! structurally 0. With no `communication` block this is the old rule: hard, the physical
//! pairs at factor 1; soft, every pair, factor 1 if physical and `soft_factor` otherwise.

use crate::error::DesignError;
use dcmg_fmu::microgrid::communication::CommGraph;
pub use dcmg_fmu::microgrid::communication::Graph;
use dcmg_fmu::Microgrid;

/// The candidate links of `microgrid` (module documentation); an invalid candidate (e.g. a
/// soft factor that is not finite and > 0) is a settings error naming
/// `communication.candidates`.
pub fn candidates(
    microgrid: &Microgrid,
    graph: Graph,
    soft_factor: f64,
) -> Result<CommGraph, DesignError> {
    microgrid
        .candidates(graph, soft_factor)
        .map_err(|e| DesignError::Settings(format!("communication.candidates: {e}")))
}

/// The directed pairs `(i, j, c)` the candidates allow (module documentation): both
/// directions of every candidate link with its cost, in lexicographic order of `(i, j)`.
pub fn consensus_pairs(candidates: &CommGraph) -> Vec<(usize, usize, f64)> {
    let mut pairs: Vec<(usize, usize, f64)> = candidates
        .links()
        .iter()
        .flat_map(|l| [(l.i, l.j, l.cost), (l.j, l.i, l.cost)])
        .collect();
    pairs.sort_unstable_by_key(|&(i, j, _)| (i, j));
    pairs
}

/// The L1 cost factor of every ordered pair, `None` where no candidate joins it (an n × n
/// table of [`consensus_pairs`]; the diagonal is `None`).
pub fn pair_factors(candidates: &CommGraph) -> Vec<Vec<Option<f64>>> {
    let n = candidates.n_nodes();
    let mut table = vec![vec![None; n]; n];
    for (i, j, c) in consensus_pairs(candidates) {
        table[i][j] = Some(c);
    }
    table
}

/// Fixtures and the independent rules the primary designs' tests compare with.
#[cfg(test)]
pub(crate) mod testing {
    use super::Graph;
    use dcmg_fmu::microgrid::{Candidate, Communication, Line};
    use dcmg_fmu::Microgrid;

    /// paper-4dg (lines DG1–DG3, DG2–DG3, DG3–DG4, DG2–DG4) with explicit candidates: a
    /// ring DG1–DG3–DG2–DG4–DG1 with distinct costs, listed in mixed order and direction. It
    /// has the non-physical pair DG1–DG4 and omits the physical pair DG3–DG4.
    pub fn four_dg_with_candidates() -> Microgrid {
        let mut m = crate::test_example("paper-4dg");
        let c = |a: &str, b: &str, cost: f64| Candidate {
            a: a.into(),
            b: b.into(),
            cost,
        };
        m.communication = Some(Communication {
            candidates: Some(vec![
                c("DG3", "DG2", 0.5),
                c("DG1", "DG3", 2.0),
                c("DG4", "DG1", 4.0),
                c("DG2", "DG4", 1.5),
            ]),
            ..Communication::default()
        });
        m.validate("test").expect("valid candidates");
        m
    }

    /// The candidates of [`four_dg_with_candidates`] as the directed pairs they must allow,
    /// written out by hand: both directions of each, its cost the factor, sorted.
    pub fn four_dg_expected_pairs() -> Vec<(usize, usize, f64)> {
        let (dg1, dg2, dg3, dg4) = (0, 1, 2, 3);
        let mut want = vec![
            (dg3, dg2, 0.5),
            (dg2, dg3, 0.5),
            (dg1, dg3, 2.0),
            (dg3, dg1, 2.0),
            (dg4, dg1, 4.0),
            (dg1, dg4, 4.0),
            (dg2, dg4, 1.5),
            (dg4, dg2, 1.5),
        ];
        want.sort_by_key(|&(i, j, _)| (i, j));
        want
    }

    /// The rule before the candidates were shared, from the microgrid's `lines` (not its
    /// helpers): hard, every ordered pair joined by a line at factor 1; soft, every ordered
    /// pair of distinct DGs, 1 if joined by a line else `soft_factor`. Sorted by (i, j).
    pub fn old_rule(m: &Microgrid, graph: Graph, soft_factor: f64) -> Vec<(usize, usize, f64)> {
        let ids: Vec<&str> = m.dgs.iter().map(|d| d.id.as_str()).collect();
        let index = |id: &str| ids.iter().position(|&x| x == id).unwrap();
        let joined = |i: usize, j: usize| {
            m.lines.iter().any(|l: &Line| {
                let (a, b) = (index(&l.from), index(&l.to));
                (a, b) == (i, j) || (a, b) == (j, i)
            })
        };
        let mut out = Vec::new();
        for i in 0..ids.len() {
            for j in 0..ids.len() {
                if i == j {
                    continue;
                }
                match (graph, joined(i, j)) {
                    (_, true) => out.push((i, j, 1.0)),
                    (Graph::Soft, false) => out.push((i, j, soft_factor)),
                    (Graph::Hard, false) => {}
                }
            }
        }
        out
    }

    /// Microgrids without a `communication` block: the shipped examples and paper-4dg with
    /// a second, reversed line DG3 → DG1 (a pair joined twice is one pair).
    pub fn without_communication() -> Vec<Microgrid> {
        let mut out: Vec<Microgrid> = ["paper-4dg", "paper-4dg-varied", "paper-10dg"]
            .into_iter()
            .map(crate::test_example)
            .collect();
        let mut parallel = crate::test_example("paper-4dg");
        let first = parallel.lines[0].clone();
        assert_eq!((first.from.as_str(), first.to.as_str()), ("DG1", "DG3"));
        parallel.lines.push(Line {
            id: "L1b".into(),
            from: first.to.clone(),
            to: first.from.clone(),
            ..first
        });
        parallel.validate("test").expect("a parallel line is valid");
        out.push(parallel);
        assert!(out.iter().all(|m| m.communication.is_none()));
        out
    }
}
