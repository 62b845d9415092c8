//! Random test microgrids in the style of the paper's Sec. VI.
//!
//! * DGs are placed uniformly in the unit square.
//! * Without a line count, the lines are a random geometric graph: every pair of DGs closer
//!   than `radius` is joined (the paper uses a connectivity parameter of 0.6). Positions are
//!   re-drawn until the graph is connected.
//! * With a line count L, the lines are the minimum spanning tree of the complete geometric
//!   graph (so the grid is connected) plus the shortest remaining pairs, up to L lines. This is
//!   how the benchmarks keep the paper's 10-DG density (2.4 lines per DG) at 100 DGs, where a
//!   radius of 0.6 would give thousands of lines.
//! * Every parameter is drawn uniformly within ±`spread` (default 20 %) of the paper's
//!   Table I mean: R_t = 50 mΩ, L_t = 10 mH, C_t = 2.2 mF, R_L = 5 Ω, Ī_L = 3 A, R_l = 20 mΩ,
//!   L_l = 10 mH; DG i's rating varies around Table I's rating of DG (i mod 4) + 1
//!   (800, 700, 700, 900 W). V_nominal = 48 V with a ±5 % band, as the shipped files.
//!
//! The random numbers come from [`crate::rng::SplitMix64`], so that the same seed gives the
//! same file on every machine and with every version of every dependency.
//!
//! Uses: `rng`. Used by: `dcmg generate`, the benchmarks and tests.

use crate::rng::SplitMix64;
use dcmg_fmu::microgrid::{
    Dg, Line, Load, Microgrid, DEFAULT_I_MAX_PER_I_RATED, DEFAULT_V_IN_PER_V_NOMINAL, SCHEMA,
};

/// Knobs of the generator.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateOptions {
    pub dgs: usize,
    /// Exact number of lines; `None` = random geometric graph with `radius`.
    pub lines: Option<usize>,
    /// Connectivity radius of the random geometric graph (unit square).
    pub radius: f64,
    pub seed: u64,
    /// Relative half-width of the uniform parameter variation (0.2 = ±20 %).
    pub spread: f64,
    pub name: Option<String>,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            dgs: 4,
            lines: None,
            radius: 0.6,
            seed: 1,
            spread: 0.2,
            name: None,
        }
    }
}

/// Uniform within ±`spread` of `mean`, rounded to 6 significant digits as the shipped files.
fn around(rng: &mut SplitMix64, mean: f64, spread: f64) -> f64 {
    round6(mean * (1.0 + spread * (2.0 * rng.unit() - 1.0)))
}

fn round6(x: f64) -> f64 {
    if x == 0.0 {
        return 0.0;
    }
    let digits = 5 - x.abs().log10().floor() as i32;
    let scale = 10f64.powi(digits);
    (x * scale).round() / scale
}

/// Nominal voltage of every generated microgrid (V), as the shipped files.
const V_NOMINAL: f64 = 48.0;
const TABLE_I_RATINGS: [f64; 4] = [800.0, 700.0, 700.0, 900.0];
const MAX_DRAWS: usize = 10_000;

/// Why no microgrid could be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GenerateError {
    #[error("--dgs must be at least 2, got {0}")]
    TooFewDgs(usize),
    #[error("--lines {lines} cannot connect {dgs} DGs: at least {} lines are needed", dgs - 1)]
    TooFewLines { dgs: usize, lines: usize },
    #[error("--lines {lines} exceeds the {max} pairs that {dgs} DGs have")]
    TooManyLines {
        dgs: usize,
        lines: usize,
        max: usize,
    },
    #[error("--radius must be in (0, 1.5], got {0}")]
    BadRadius(f64),
    #[error("--spread must be in [0, 1), got {0}")]
    BadSpread(f64),
    #[error("no connected random geometric graph of {dgs} DGs with radius {radius} in {MAX_DRAWS} draws; use a larger --radius or give --lines")]
    NotConnected { dgs: usize, radius: f64 },
}

fn distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

fn connected(n: usize, edges: &[(usize, usize)]) -> bool {
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut components = n;
    for &(a, b) in edges {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra] = rb;
            components -= 1;
        }
    }
    components == 1
}

/// All pairs `(i, j)`, `i < j`, sorted by distance (ties by index, so the order is total).
fn pairs_by_distance(points: &[(f64, f64)]) -> Vec<(f64, usize, usize)> {
    let n = points.len();
    let mut pairs = Vec::with_capacity(n * (n - 1) / 2);
    for i in 0..n {
        for j in i + 1..n {
            pairs.push((distance(points[i], points[j]), i, j));
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    pairs
}

/// Minimum spanning tree (Kruskal) plus the shortest other pairs, `count` edges in all.
fn tree_plus_shortest(points: &[(f64, f64)], count: usize) -> Vec<(usize, usize)> {
    let n = points.len();
    let pairs = pairs_by_distance(points);
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut chosen = vec![false; pairs.len()];
    let mut edges = Vec::with_capacity(count);
    for (k, &(_, i, j)) in pairs.iter().enumerate() {
        let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
        if ri != rj {
            parent[ri] = rj;
            chosen[k] = true;
            edges.push((i, j));
        }
    }
    for (k, &(_, i, j)) in pairs.iter().enumerate() {
        if edges.len() >= count {
            break;
        }
        if !chosen[k] {
            edges.push((i, j));
        }
    }
    edges
}

/// Draw a microgrid. The same options give the same microgrid.
pub fn generate(options: &GenerateOptions) -> Result<Microgrid, GenerateError> {
    let n = options.dgs;
    if n < 2 {
        return Err(GenerateError::TooFewDgs(n));
    }
    if !(options.spread.is_finite() && (0.0..1.0).contains(&options.spread)) {
        return Err(GenerateError::BadSpread(options.spread));
    }
    let max_pairs = n * (n - 1) / 2;
    match options.lines {
        Some(l) if l < n - 1 => return Err(GenerateError::TooFewLines { dgs: n, lines: l }),
        Some(l) if l > max_pairs => {
            return Err(GenerateError::TooManyLines {
                dgs: n,
                lines: l,
                max: max_pairs,
            })
        }
        None if !(options.radius > 0.0 && options.radius <= 1.5) => {
            return Err(GenerateError::BadRadius(options.radius))
        }
        _ => {}
    }
    let mut rng = SplitMix64::new(options.seed);
    let draw_points = |rng: &mut SplitMix64| -> Vec<(f64, f64)> {
        (0..n).map(|_| (rng.unit(), rng.unit())).collect()
    };

    let edges = match options.lines {
        Some(count) => tree_plus_shortest(&draw_points(&mut rng), count),
        None => {
            let mut found = None;
            for _ in 0..MAX_DRAWS {
                let points = draw_points(&mut rng);
                let edges: Vec<(usize, usize)> = pairs_by_distance(&points)
                    .into_iter()
                    .filter(|p| p.0 <= options.radius)
                    .map(|p| (p.1, p.2))
                    .collect();
                if connected(n, &edges) {
                    found = Some(edges);
                    break;
                }
            }
            found.ok_or(GenerateError::NotConnected {
                dgs: n,
                radius: options.radius,
            })?
        }
    };

    let s = options.spread;
    let dgs: Vec<Dg> = (0..n)
        .map(|i| {
            let p_rated = around(&mut rng, TABLE_I_RATINGS[i % 4], s);
            Dg {
                id: format!("DG{}", i + 1),
                p_rated,
                r_t: around(&mut rng, 0.05, s),
                l_t: around(&mut rng, 0.01, s),
                c_t: around(&mut rng, 0.0022, s),
                load: Load {
                    r: Some(around(&mut rng, 5.0, s)),
                    i: around(&mut rng, 3.0, s),
                    p: 0.0,
                },
                // the converter limits at FORMAT.md's defaults, written out: the paper's 120 V
                // input at 48 V, and 1.5 times the rated current
                v_in: Some(round6(DEFAULT_V_IN_PER_V_NOMINAL * V_NOMINAL)),
                i_max: Some(round6(DEFAULT_I_MAX_PER_I_RATED * p_rated / V_NOMINAL)),
                envelope: None,
            }
        })
        .collect();
    // lines in index order of their ends, so files read naturally
    let mut edges = edges;
    edges.sort_unstable();
    let lines: Vec<Line> = edges
        .iter()
        .enumerate()
        .map(|(l, &(i, j))| Line {
            id: format!("L{}", l + 1),
            from: dgs[i].id.clone(),
            to: dgs[j].id.clone(),
            r: around(&mut rng, 0.02, s),
            l: around(&mut rng, 0.01, s),
        })
        .collect();
    let name = options
        .name
        .clone()
        .unwrap_or_else(|| format!("generated-{n}dg-{}l-seed{}", lines.len(), options.seed));
    let microgrid = Microgrid {
        schema: SCHEMA.to_string(),
        name,
        v_nominal: V_NOMINAL,
        v_min: 45.6,
        v_max: 50.4,
        dgs,
        lines,
        communication: None,
    };
    microgrid
        .validate("generated")
        .expect("the generator only makes valid microgrids");
    Ok(microgrid)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_file_other_seed_other_file() {
        let o = GenerateOptions {
            dgs: 10,
            ..Default::default()
        };
        let a = generate(&o).unwrap().to_json_pretty();
        let b = generate(&o).unwrap().to_json_pretty();
        assert_eq!(a, b);
        let c = generate(&GenerateOptions { seed: 2, ..o })
            .unwrap()
            .to_json_pretty();
        assert_ne!(a, c);
    }

    #[test]
    fn exact_line_count_is_connected_and_exact() {
        for (dgs, lines) in [(10, 24), (100, 240), (5, 4), (5, 10)] {
            let m = generate(&GenerateOptions {
                dgs,
                lines: Some(lines),
                seed: 7,
                ..Default::default()
            })
            .unwrap();
            assert_eq!(m.n_lines(), lines);
            assert_eq!(m.physical_neighbours().len(), lines, "no parallel lines");
        }
    }

    #[test]
    fn parameters_stay_within_the_spread() {
        let m = generate(&GenerateOptions {
            dgs: 40,
            lines: Some(80),
            seed: 3,
            ..Default::default()
        })
        .unwrap();
        let within =
            |x: f64, mean: f64| x >= mean * 0.8 * (1.0 - 1e-5) && x <= mean * 1.2 * (1.0 + 1e-5);
        for (i, d) in m.dgs.iter().enumerate() {
            assert!(within(d.p_rated, TABLE_I_RATINGS[i % 4]));
            assert!(within(d.r_t, 0.05) && within(d.l_t, 0.01) && within(d.c_t, 0.0022));
            assert!(within(d.load.r.unwrap(), 5.0) && within(d.load.i, 3.0));
        }
        for l in &m.lines {
            assert!(within(l.r, 0.02) && within(l.l, 0.01));
        }
    }

    #[test]
    fn radius_graph_is_connected() {
        let m = generate(&GenerateOptions {
            dgs: 12,
            seed: 11,
            ..Default::default()
        })
        .unwrap();
        assert!(m.n_lines() >= 11);
    }

    #[test]
    fn impossible_requests_are_refused() {
        assert_eq!(
            generate(&GenerateOptions {
                dgs: 1,
                ..Default::default()
            }),
            Err(GenerateError::TooFewDgs(1))
        );
        assert!(generate(&GenerateOptions {
            dgs: 5,
            lines: Some(3),
            ..Default::default()
        })
        .is_err());
        assert!(generate(&GenerateOptions {
            dgs: 5,
            lines: Some(11),
            ..Default::default()
        })
        .is_err());
        assert!(generate(&GenerateOptions {
            dgs: 5,
            radius: -1.0,
            ..Default::default()
        })
        .is_err());
        let e = generate(&GenerateOptions {
            dgs: 30,
            radius: 0.01,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("larger --radius"));
    }

    #[test]
    fn rounding_keeps_six_digits() {
        assert_eq!(round6(0.00261345123), 0.00261345);
        assert_eq!(round6(712.3574), 712.357);
    }
}
