//! The sharing layer's communication network: candidate links with their costs, and the
//! graph facts the search needs (connectivity, bridges, Laplacian spectrum).
//!
//! Uses: the microgrid (its lines and its optional `communication` block). Used by the
//! other `sharing` modules.
//!
//! # Candidates (microgrids/FORMAT.md, `communication`)
//!
//! A link is an unordered pair {i, j} of distinct DGs with a cost c > 0; values flow both
//! ways. The candidates are the file's `communication.candidates` when it lists them, else
//! every pair joined by a line at cost 1 for a hard graph, and every pair for a soft graph,
//! at cost 1 if joined by a line and the soft factor otherwise.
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
//! must be added back ([`super::search`]).

use dcmg_fmu::microgrid::Microgrid;
use nalgebra::DMatrix;

/// One undirected link between DGs `i < j` with its cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Link {
    pub i: usize,
    pub j: usize,
    pub cost: f64,
}

impl Link {
    /// The link between `a` and `b` (in either order) with `cost`.
    pub fn new(a: usize, b: usize, cost: f64) -> Link {
        Link {
            i: a.min(b),
            j: a.max(b),
            cost,
        }
    }

    /// True when the link joins `a` and `b` (in either order).
    pub fn joins(&self, a: usize, b: usize) -> bool {
        (self.i, self.j) == (a.min(b), a.max(b))
    }
}

/// Whether non-physical pairs may communicate (the `--graph` option).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraphKind {
    /// Only DGs joined by a line.
    Hard,
    /// Every pair; a non-physical link costs the soft factor.
    Soft,
}

/// A set of links on `n` DGs.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    pub n: usize,
    pub links: Vec<Link>,
}

impl Network {
    /// The network with these links (duplicates are the caller's concern).
    pub fn new(n: usize, links: Vec<Link>) -> Network {
        Network { n, links }
    }

    /// The default candidates of FORMAT.md for a hard or soft graph.
    pub fn default_candidates(m: &Microgrid, kind: GraphKind, soft_factor: f64) -> Network {
        let n = m.n_dgs();
        let physical = physical_pairs(m);
        let links = match kind {
            GraphKind::Hard => physical
                .iter()
                .map(|&(i, j)| Link::new(i, j, 1.0))
                .collect(),
            GraphKind::Soft => (0..n)
                .flat_map(|i| ((i + 1)..n).map(move |j| (i, j)))
                .map(|(i, j)| {
                    let cost = if physical.contains(&(i, j)) {
                        1.0
                    } else {
                        soft_factor
                    };
                    Link::new(i, j, cost)
                })
                .collect(),
        };
        Network { n, links }
    }

    /// Number of links.
    pub fn len(&self) -> usize {
        self.links.len()
    }

    /// True when there are no links.
    pub fn is_empty(&self) -> bool {
        self.links.is_empty()
    }

    /// Total cost.
    pub fn cost(&self) -> f64 {
        self.links.iter().map(|l| l.cost).sum()
    }

    /// The network without link `k`.
    pub fn without(&self, k: usize) -> Network {
        let mut links = self.links.clone();
        links.remove(k);
        Network { n: self.n, links }
    }

    /// The symmetric 0/1 adjacency matrix.
    pub fn adjacency(&self) -> DMatrix<f64> {
        let mut a = DMatrix::zeros(self.n, self.n);
        for l in &self.links {
            a[(l.i, l.j)] = 1.0;
            a[(l.j, l.i)] = 1.0;
        }
        a
    }

    /// Degrees of the DGs.
    pub fn degrees(&self) -> Vec<usize> {
        let mut d = vec![0; self.n];
        for l in &self.links {
            d[l.i] += 1;
            d[l.j] += 1;
        }
        d
    }

    /// True when every DG is reachable from every other.
    pub fn connected(&self) -> bool {
        if self.n == 0 {
            return true;
        }
        let adj = self.neighbours();
        let mut seen = vec![false; self.n];
        let mut stack = vec![0usize];
        seen[0] = true;
        while let Some(v) = stack.pop() {
            for &(w, _) in &adj[v] {
                if !seen[w] {
                    seen[w] = true;
                    stack.push(w);
                }
            }
        }
        seen.into_iter().all(|s| s)
    }

    /// Per DG, its neighbours and the index of the link to each.
    fn neighbours(&self) -> Vec<Vec<(usize, usize)>> {
        let mut adj = vec![Vec::new(); self.n];
        for (k, l) in self.links.iter().enumerate() {
            adj[l.i].push((l.j, k));
            adj[l.j].push((l.i, k));
        }
        adj
    }

    /// Indices (into `links`) of the bridges: links whose loss disconnects the network
    /// (module documentation). Iterative depth-first search, so deep graphs cannot overflow
    /// the stack.
    pub fn bridges(&self) -> Vec<usize> {
        let adj = self.neighbours();
        let n = self.n;
        let mut disc = vec![usize::MAX; n];
        let mut low = vec![0usize; n];
        let mut out = Vec::new();
        let mut time = 0usize;
        for root in 0..n {
            if disc[root] != usize::MAX {
                continue;
            }
            // (vertex, link it was entered by, next neighbour position)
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

    /// Algebraic connectivity λ₂ of the 0/1 Laplacian (0 for a disconnected network).
    pub fn algebraic_connectivity(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let a = self.adjacency();
        let l = DMatrix::from_fn(self.n, self.n, |i, j| {
            if i == j {
                a.row(i).sum()
            } else {
                -a[(i, j)]
            }
        });
        let mut ev: Vec<f64> = l.symmetric_eigenvalues().iter().copied().collect();
        ev.sort_by(f64::total_cmp);
        ev[1].max(0.0)
    }
}

/// Pairs (i < j) of DGs joined by at least one line.
pub fn physical_pairs(m: &Microgrid) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = m
        .line_ends()
        .into_iter()
        .filter(|(i, j)| i != j)
        .map(|(i, j)| (i.min(j), i.max(j)))
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// The first graph of the module documentation: from `candidates`, drop links from the most
/// expensive on while the graph stays connected and gains no bridge.
pub fn reverse_delete(candidates: &Network) -> Network {
    drop_while(candidates, true)
}

/// As [`reverse_delete`], keeping connectivity only (resilience `none`): a spanning tree of
/// the cheapest links.
pub fn reverse_delete_connected(candidates: &Network) -> Network {
    drop_while(candidates, false)
}

fn drop_while(candidates: &Network, bridgeless: bool) -> Network {
    let mut net = candidates.clone();
    let degree = candidates.degrees();
    let mut order: Vec<Link> = candidates.links.clone();
    order.sort_by(|x, y| {
        y.cost
            .total_cmp(&x.cost)
            .then((degree[y.i] + degree[y.j]).cmp(&(degree[x.i] + degree[x.j])))
            .then((y.i, y.j).cmp(&(x.i, x.j)))
    });
    let mut allowed_bridges = net.bridges().len();
    for link in order {
        let Some(k) = net.links.iter().position(|l| l.joins(link.i, link.j)) else {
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
        Network::new(n, (0..n).map(|i| Link::new(i, (i + 1) % n, 1.0)).collect())
    }

    /// Number of connected components (union-find).
    fn components(net: &Network) -> usize {
        let mut parent: Vec<usize> = (0..net.n).collect();
        fn root(p: &mut [usize], mut v: usize) -> usize {
            while p[v] != v {
                v = p[v];
            }
            v
        }
        for l in &net.links {
            let (a, b) = (root(&mut parent, l.i), root(&mut parent, l.j));
            parent[a] = b;
        }
        (0..net.n).filter(|&v| root(&mut parent, v) == v).count()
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
                        links.push(Link::new(i, j, 1.0));
                    }
                }
            }
            let net = Network::new(n, links);
            assert_eq!(net.bridges(), brute_bridges(&net), "{net:?}");
        }
    }

    #[test]
    fn a_ring_has_no_bridge_and_a_path_is_all_bridges() {
        assert!(ring(6).bridges().is_empty());
        let path = Network::new(5, (0..4).map(|i| Link::new(i, i + 1, 1.0)).collect());
        assert_eq!(path.bridges(), vec![0, 1, 2, 3]);
        // λ₂ of the 6-ring is 2 (1 − cos(2π/6)) = 1
        assert!((ring(6).algebraic_connectivity() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reverse_delete_of_a_complete_graph_is_minimal_and_resilient() {
        let n = 7;
        let all = Network::new(
            n,
            (0..n)
                .flat_map(|i| ((i + 1)..n).map(move |j| Link::new(i, j, 1.0 + (i * j) as f64)))
                .collect(),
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

    #[test]
    fn a_candidate_bridge_is_kept() {
        // a triangle 0-1-2 with a pendant 3 on 0: the pendant link is a bridge of the
        // candidates and survives; the triangle stays whole
        let c = Network::new(
            4,
            vec![
                Link::new(0, 1, 1.0),
                Link::new(1, 2, 1.0),
                Link::new(0, 2, 1.0),
                Link::new(0, 3, 1.0),
            ],
        );
        let g = reverse_delete(&c);
        assert_eq!(g.len(), 4);
        assert_eq!(g.bridges().len(), 1);
    }
}
