//! The sharing layer's communication network: candidate links with their costs, and the
//! graph facts the search needs (connectivity, bridges, Laplacian spectrum).
//!
//! Uses: the FMU crate's [`CommGraph`]. Used by the other `sharing` modules.
//!
//! # Candidates (microgrids/FORMAT.md, `communication`)
//!
//! A link is an unordered pair {i, j} of distinct DGs with a cost c > 0; values flow both
//! ways. The candidates are `crate::synthesis::graph::candidates`, the same the primary
//! loop's consensus pairs come from: the file's `communication.candidates` when it lists
//! them, else every pair joined by a line at cost 1 for a hard graph, and every pair for a
//! soft graph, at cost 1 if joined by a line and the soft factor otherwise.
//!
//! # Resilience
//!
//! "N−1" asks that the network stay connected when any one link is lost, i.e. that it have
//! no *bridge* (a link whose removal disconnects it): a 2-edge-connected graph. Bridges are
//! found by one depth-first search (Tarjan 1974: a tree edge (u, v) is a bridge iff
//! low(v) > disc(u), where low(v) is the smallest discovery time reachable from v's subtree
//! by one back edge). A link that is a bridge of the *candidate* graph cannot be protected
//! by any choice among the candidates: the search keeps it and names it.
//!
//! # The first graph
//!
//! [`reverse_delete`]: visit the candidates from the most expensive (ties: the link between
//! the best-connected DGs first, then the larger index pair) and drop each one whose removal
//! leaves the graph connected and creates no new bridge. What is left is a minimal graph of
//! that kind (no link can be dropped without losing connectivity or N−1), typically N to
//! 1.5 N links, far cheaper than all candidates; the certificates then decide whether links
//! must be added back ([`super::search`]). Which minimal graph comes out depends on the
//! order; when it has more than the search's 1.5 N links, [`reverse_delete_within`] tries
//! further orders and keeps the cheapest.

use dcmg_fmu::microgrid::communication::{CommGraph, CommLink};
use nalgebra::DMatrix;

/// The network type: the FMU crate's [`CommGraph`] (the microgrid's candidates and the
/// designed network are the same type).
pub type Network = CommGraph;
/// One undirected link `i < j` with its cost.
pub type Link = CommLink;

/// The link between `a` and `b` (in either order) with `cost`.
pub fn link(a: usize, b: usize, cost: f64) -> Link {
    CommLink {
        i: a.min(b),
        j: a.max(b),
        cost,
    }
}

/// A network of `n` DGs with these links (distinct pairs of distinct DGs, costs > 0: the
/// callers build them so; a violation is a bug here, not an input error).
pub fn network(n: usize, links: impl IntoIterator<Item = Link>) -> Network {
    CommGraph::new(n, links.into_iter().map(|l| (l.i, l.j, l.cost)))
        .expect("a network of distinct pairs with positive costs")
}

/// What the search needs of a network beyond [`CommGraph`]'s own methods.
pub trait NetworkFacts {
    /// True when every DG is reachable from every other.
    fn connected(&self) -> bool;
    /// Total cost.
    fn cost(&self) -> f64;
    /// The network with one more link.
    fn with_link(&self, l: Link) -> Network;
    /// Degrees of the DGs.
    fn degrees(&self) -> Vec<usize>;
    /// Indices of the bridges (module documentation).
    fn bridges(&self) -> Vec<usize>;
    /// Algebraic connectivity λ₂ of the 0/1 Laplacian (0 for a disconnected network).
    fn algebraic_connectivity(&self) -> f64;
}

impl NetworkFacts for CommGraph {
    fn connected(&self) -> bool {
        self.is_connected()
    }

    fn cost(&self) -> f64 {
        self.total_cost()
    }

    fn with_link(&self, l: Link) -> Network {
        network(self.n_nodes(), self.links().iter().copied().chain([l]))
    }

    fn degrees(&self) -> Vec<usize> {
        let mut d = vec![0; self.n_nodes()];
        for l in self.links() {
            d[l.i] += 1;
            d[l.j] += 1;
        }
        d
    }

    fn bridges(&self) -> Vec<usize> {
        let n = self.n_nodes();
        let mut adj = vec![Vec::new(); n];
        for (k, l) in self.links().iter().enumerate() {
            adj[l.i].push((l.j, k));
            adj[l.j].push((l.i, k));
        }
        let mut disc = vec![usize::MAX; n];
        let mut low = vec![0usize; n];
        let mut out = Vec::new();
        let mut time = 0usize;
        for root in 0..n {
            if disc[root] != usize::MAX {
                continue;
            }
            // (vertex, link it was entered by, next neighbour position): iterative, so deep
            // graphs cannot overflow the stack
            let mut stack: Vec<(usize, usize, usize)> = vec![(root, usize::MAX, 0)];
            disc[root] = time;
            low[root] = time;
            time += 1;
            while let Some(&mut (v, via, ref mut pos)) = stack.last_mut() {
                if *pos < adj[v].len() {
                    let (w, k) = adj[v][*pos];
                    *pos += 1;
                    if k == via {
                        continue;
                    }
                    if disc[w] == usize::MAX {
                        disc[w] = time;
                        low[w] = time;
                        time += 1;
                        stack.push((w, k, 0));
                    } else {
                        low[v] = low[v].min(disc[w]);
                    }
                } else {
                    stack.pop();
                    if let Some(&(u, _, _)) = stack.last() {
                        low[u] = low[u].min(low[v]);
                        if low[v] > disc[u] {
                            out.push(via);
                        }
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }

    fn algebraic_connectivity(&self) -> f64 {
        let n = self.n_nodes();
        if n < 2 {
            return 0.0;
        }
        let a = self.adjacency();
        let l = DMatrix::from_fn(
            n,
            n,
            |i, j| {
                if i == j {
                    a.row(i).sum()
                } else {
                    -a[(i, j)]
                }
            },
        );
        let mut ev: Vec<f64> = l.symmetric_eigenvalues().iter().copied().collect();
        ev.sort_by(f64::total_cmp);
        ev[1].max(0.0)
    }
}

/// The first graph of the module documentation: from `candidates`, drop links from the most
/// expensive on while the graph stays connected and gains no bridge.
pub fn reverse_delete(candidates: &Network) -> Network {
    drop_while(candidates, true, &default_order(candidates))
}

/// Further visiting orders [`reverse_delete_within`] tries.
pub const FIRST_GRAPH_ORDERS: usize = 32;

/// [`reverse_delete`], trying harder when its graph has more than `budget` links: the same
/// drop rule in [`FIRST_GRAPH_ORDERS`] further orders (still from the most expensive link
/// on, equal costs in a seeded random order), keeping the cheapest graph, then the one with
/// the fewest links (the default order's on a tie). Every order gives a minimal graph, but
/// a minimal graph can have many more links than the fewest possible (finding those is
/// NP-hard: N links means a Hamiltonian cycle among the candidates), and which minimal
/// graph comes out depends on the order: the default one left 32 of 141 candidate links on
/// a 20-DG campaign grid (seed 15), above the search's 1.5 N. Within the budget the default
/// order's graph is kept as it is.
pub fn reverse_delete_within(candidates: &Network, budget: usize) -> Network {
    let mut best = reverse_delete(candidates);
    if best.len() <= budget {
        return best;
    }
    let mut rng = crate::rng::SplitMix64::new(0x5eed_0f0d_e500);
    for _ in 0..FIRST_GRAPH_ORDERS {
        let mut keyed: Vec<(f64, Link)> = candidates
            .links()
            .iter()
            .map(|&l| (rng.unit(), l))
            .collect();
        keyed.sort_by(|(kx, x), (ky, y)| y.cost.total_cmp(&x.cost).then(kx.total_cmp(ky)));
        let order: Vec<Link> = keyed.into_iter().map(|(_, l)| l).collect();
        let g = drop_while(candidates, true, &order);
        let better = g
            .cost()
            .total_cmp(&best.cost())
            .then(g.len().cmp(&best.len()));
        if better == std::cmp::Ordering::Less {
            best = g;
        }
    }
    best
}

/// As [`reverse_delete`], keeping connectivity only (resilience `none`): a spanning tree of
/// the cheapest links.
pub fn reverse_delete_connected(candidates: &Network) -> Network {
    drop_while(candidates, false, &default_order(candidates))
}

/// The module documentation's order: the most expensive first, ties the link between the
/// best-connected DGs first, then the larger index pair.
fn default_order(candidates: &Network) -> Vec<Link> {
    let degree = candidates.degrees();
    let mut order: Vec<Link> = candidates.links().to_vec();
    order.sort_by(|x, y| {
        y.cost
            .total_cmp(&x.cost)
            .then((degree[y.i] + degree[y.j]).cmp(&(degree[x.i] + degree[x.j])))
            .then((y.i, y.j).cmp(&(x.i, x.j)))
    });
    order
}

fn drop_while(candidates: &Network, bridgeless: bool, order: &[Link]) -> Network {
    let mut net = candidates.clone();
    let mut allowed_bridges = net.bridges().len();
    for link in order {
        let Some(k) = net.position(link.i, link.j) else {
            continue;
        };
        let trial = net.without(k);
        if trial.connected() && (!bridgeless || trial.bridges().len() <= allowed_bridges) {
            net = trial;
            allowed_bridges = net.bridges().len();
        }
    }
    net
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(n: usize) -> Network {
        network(n, (0..n).map(|i| link(i, (i + 1) % n, 1.0)))
    }

    /// Number of connected components (union-find).
    fn components(net: &Network) -> usize {
        let mut parent: Vec<usize> = (0..net.n_nodes()).collect();
        fn root(p: &mut [usize], mut v: usize) -> usize {
            while p[v] != v {
                v = p[v];
            }
            v
        }
        for l in net.links() {
            let (a, b) = (root(&mut parent, l.i), root(&mut parent, l.j));
            parent[a] = b;
        }
        (0..net.n_nodes())
            .filter(|&v| root(&mut parent, v) == v)
            .count()
    }

    /// Bridges by brute force: a link is a bridge iff the network without it has more
    /// connected components.
    fn brute_bridges(net: &Network) -> Vec<usize> {
        let c = components(net);
        (0..net.len())
            .filter(|&k| components(&net.without(k)) > c)
            .collect()
    }

    #[test]
    fn bridges_agree_with_brute_force_on_random_graphs() {
        let mut rng = crate::rng::SplitMix64::new(7);
        for trial in 0..200 {
            let n = 2 + (trial % 9);
            let mut links = Vec::new();
            for i in 0..n {
                for j in (i + 1)..n {
                    if rng.unit() < 0.35 {
                        links.push(link(i, j, 1.0));
                    }
                }
            }
            let net = network(n, links);
            assert_eq!(net.bridges(), brute_bridges(&net), "{net:?}");
        }
    }

    #[test]
    fn a_ring_has_no_bridge_and_a_path_is_all_bridges() {
        assert!(ring(6).bridges().is_empty());
        let path = network(5, (0..4).map(|i| link(i, i + 1, 1.0)));
        assert_eq!(path.bridges(), vec![0, 1, 2, 3]);
        // λ₂ of the 6-ring is 2 (1 − cos(2π/6)) = 1
        assert!((ring(6).algebraic_connectivity() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reverse_delete_of_a_complete_graph_is_minimal_and_resilient() {
        let n = 7;
        let all = network(
            n,
            (0..n).flat_map(|i| ((i + 1)..n).map(move |j| link(i, j, 1.0 + (i * j) as f64))),
        );
        let g = reverse_delete(&all);
        assert!(g.connected() && g.bridges().is_empty());
        assert!(g.len() >= n && g.len() < all.len());
        // minimal: no link can go without creating a bridge or disconnecting
        for k in 0..g.len() {
            let t = g.without(k);
            assert!(
                !t.connected() || !t.bridges().is_empty(),
                "link {k} of {g:?}"
            );
        }
    }

    /// Whether `g` is a minimal graph of the drop rule among `candidates`: connected, no
    /// bridges but the candidates' own, and no link can go without breaking one of them.
    fn is_minimal_resilient(g: &Network, candidates: &Network) -> bool {
        let allowed = candidates.bridges().len();
        g.connected()
            && g.bridges().len() <= allowed
            && (0..g.len()).all(|k| {
                let t = g.without(k);
                !t.connected() || t.bridges().len() > g.bridges().len()
            })
    }

    /// The campaign's 20-DG grid of seed 15 (141 lines, the default campaign's generator
    /// settings): the default order left 32 links, above 1.5 N = 30; the further orders
    /// find a minimal graph within it. Within a budget the default order's graph is kept,
    /// and on random dense grids the result is never costlier than the default order's and
    /// always minimal and resilient.
    #[test]
    fn further_orders_find_a_smaller_first_graph_on_a_dense_grid() {
        let lines_graph = |dgs: usize, seed: u64| {
            let m = crate::generate::generate(&crate::generate::GenerateOptions {
                dgs,
                lines: None,
                radius: 0.6,
                seed,
                spread: 0.2,
                name: None,
            })
            .unwrap();
            crate::synthesis::graph::candidates(&m, crate::synthesis::graph::Graph::Hard, 3.0)
                .unwrap()
        };
        let c = lines_graph(20, 15);
        assert_eq!(c.len(), 141);
        let default = reverse_delete(&c);
        assert_eq!(default.len(), 32);
        let better = reverse_delete_within(&c, 30);
        assert!(better.len() <= 30, "{} links", better.len());
        assert!(is_minimal_resilient(&better, &c));
        assert_eq!(reverse_delete_within(&c, 32), default);
        for (n, seed) in [(12, 3), (15, 4), (25, 2), (30, 1)] {
            let c = lines_graph(n, seed);
            let d = reverse_delete(&c);
            let g = reverse_delete_within(&c, n);
            assert!(is_minimal_resilient(&g, &c), "{n} DGs seed {seed}");
            assert!(g.cost() <= d.cost(), "{n} DGs seed {seed}");
        }
    }

    #[test]
    fn a_candidate_bridge_is_kept() {
        // a triangle 0-1-2 with a pendant 3 on 0: the pendant link is a bridge of the
        // candidates and survives; the triangle stays whole
        let c = network(
            4,
            [
                link(0, 1, 1.0),
                link(1, 2, 1.0),
                link(0, 2, 1.0),
                link(0, 3, 1.0),
            ],
        );
        let g = reverse_delete(&c);
        assert_eq!(g.len(), 4);
        assert_eq!(g.bridges().len(), 1);
    }
}
