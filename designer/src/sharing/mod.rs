//! The secondary sharing layer and its communication network: which links to build, the
//! gains, and what is proved about them.
//!
//! Uses: `synthesis::graph` (the candidate links, the same the primary loop's consensus
//! pairs come from). Used by: `dcmg secondary` and `dcmg synthesize` (the `secondary` block
//! of DESIGN-FORMAT.md). The FMU's `layers.secondary` runs it (`dcmg_fmu::model`).
//!
//! The modules, in dependency order, each with its maths at its top:
//! * [`network`] — candidate links, costs, bridges, the first (minimal, N−1) graph;
//! * [`family`] — the loop `A(g, k, k_p)` over the design's loads;
//! * [`gains`] — the smallest (k, k_p) that settle the sharing within `settle_s`;
//! * [`envelope`] / [`vertex`] — the continuous loop certified over the load box (D-scaled
//!   Riccati inequality) or over a load scaling (common Lyapunov matrix, vertex LMI);
//! * [`exchange`] — the sampled, delayed exchange: the exact lifted model and the proof
//!   of every delay in [0, τ_max];
//! * [`search`] — the network: add links to the minimal graph until every test passes;
//! * [`block`] — the design file's block.
//!
//! [`design`] runs them: candidates (`crate::synthesis::graph::candidates`: the microgrid's
//! `communication` block, else FORMAT.md's defaults for the design's graph), the search,
//! then the records of the chosen network: its loop certificate with the gain-scale
//! intervals tried widest first, one entry per lost link, and the delay cover from 0 up to
//! the aspiration ([`search::ASPIRATION`] × `delay_s`, at most [`TAU_CAP`]) at the nominal
//! load and at the box's uniform corners; `tau_max_s` is the smallest of the three covers'
//! ends.

pub mod network;

pub mod family;

pub mod gains;

pub mod envelope;
pub mod vertex;

pub mod exchange;

pub mod search;

pub mod block;

use crate::synthesis::graph::{candidates, Graph};
use crate::DesignError;
use dcmg_fmu::design::{Design, Secondary, SharingLink};
use dcmg_fmu::microgrid::communication::Resilience;
use family::{abscissa, loads_of, nominal_loads, Family, Loads};
use network::{Network, NetworkFacts};
use search::{delay_cover, delay_loads, search, Requirements, Unattainable};
use serde::Deserialize;
use serde_json::json;

/// The delay cover of the chosen network stops here (s): a margin beyond is not needed by
/// any exchange this tool designs for, and the lifted state grows with every sample in
/// flight.
pub const TAU_CAP: f64 = 0.1;

/// What [`design`] needs besides the design.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// The default candidates' graph (FORMAT.md; unused when the microgrid lists its own).
    pub graph: Graph,
    pub soft_factor: f64,
    /// Candidates (`None`: [`candidates`] of the microgrid, `graph` and `soft_factor`: the
    /// same the primary loop's consensus pairs come from).
    pub candidates: Option<Network>,
    pub requirements: Requirements,
}

impl Options {
    /// The options a design file implies: its `settings.graph` and `settings.soft_factor`
    /// (hard and 3 when absent) and the requirements of its microgrid's `communication`
    /// block (FORMAT.md; its defaults when absent).
    pub fn of(d: &Design) -> Options {
        let graph = d
            .settings
            .get("graph")
            .and_then(|v| Graph::deserialize(v).ok())
            .unwrap_or(Graph::Hard);
        let soft_factor = d
            .settings
            .get("soft_factor")
            .and_then(|v| v.as_f64())
            .unwrap_or(3.0);
        let c = d.microgrid.communication();
        Options {
            graph,
            soft_factor,
            candidates: None,
            requirements: Requirements {
                n_minus_1: c.resilience == Resilience::N1,
                delay_s: c.delay_s,
                settle_s: c.settle_s,
            },
        }
    }
}

/// Design the sharing layer of `d`: the network, the gains and their certificates.
/// `progress(stage, seconds, detail)` gets one line per stage and per network tried.
pub fn design(
    d: &Design,
    opts: &Options,
    progress: &mut (dyn FnMut(&str, f64, &str) + Send),
) -> Result<Secondary, DesignError> {
    let m = &d.microgrid;
    let n = m.n_dgs();
    if n < 2 {
        return Err(DesignError::Settings(
            "the secondary layer needs at least two DGs".into(),
        ));
    }
    let t0 = std::time::Instant::now();
    let req = opts.requirements;
    let candidates = match &opts.candidates {
        Some(c) => c.clone(),
        None => candidates(m, opts.graph, opts.soft_factor)?,
    };
    if req.delay_s <= 0.0 {
        return Err(DesignError::Settings(
            "communication.delay_s must be > 0 for the sharing layer's design (it is the exchange's sampling period)".into(),
        ));
    }
    if !candidates.connected() {
        return Err(DesignError::Infeasible {
            stage: "sharing network",
            reason: "the candidate links do not connect every DG".into(),
        });
    }
    let loads = loads_of(d);
    let result = search(d, &loads, &candidates, &req, &mut |line| {
        progress("network", t0.elapsed().as_secs_f64(), line)
    });
    let eval = &result.chosen;
    let net = &eval.network;
    let Some(choice) = &eval.choice else {
        return Err(DesignError::Infeasible {
            stage: "secondary gains",
            reason: match &loads {
                Loads::Scaling => {
                    "no (k, k_p) on the grid is stable at load scalings 0.5, 1, 1.5".into()
                }
                Loads::Envelope(..) => {
                    "no (k, k_p) on the grid is stable at the corners of the load envelope".into()
                }
            },
        });
    };
    let c = &choice.candidate;
    for (i, j) in &result.bridges {
        progress(
            "n-1",
            t0.elapsed().as_secs_f64(),
            &format!(
                "link {}-{} is a bridge of the candidate links: no network of them survives its loss",
                m.dgs[*i].id, m.dgs[*j].id
            ),
        );
    }
    // the records of the chosen network
    let g0 = nominal_loads(d, &loads);
    let fam = Family::new(d, &net.adjacency(), &g0);
    let nominal = abscissa(&fam.at(&g0, c.k, c.k_p));
    let lbox = match &loads {
        Loads::Envelope(b, source) => Some((b, *source)),
        Loads::Scaling => None,
    };
    let certificate = block::certificate_block(d, &fam, c, nominal, lbox);
    progress(
        "certificate",
        t0.elapsed().as_secs_f64(),
        &format!(
            "continuous exchange over the loads: {}",
            if certificate.holds {
                "HOLDS"
            } else {
                "does NOT hold"
            }
        ),
    );
    // every load point up to the aspiration (within TAU_CAP): τ_max is what all of them
    // reach, the nominal load's own cover is recorded beside it
    let cap = (search::ASPIRATION * req.delay_s)
        .min(TAU_CAP)
        .max(req.delay_s);
    // the search's covers to delay_s (same network, gains and load points) are continued
    // (1-based index, load, cells already proved)
    let points: Vec<(usize, nalgebra::DVector<f64>, Vec<exchange::Cell>)> = delay_loads(d, &loads)
        .into_iter()
        .enumerate()
        .map(|(i, g)| {
            let proved = eval.delays.get(i).filter(|c| c.stopped.is_none());
            (i + 1, g, proved.map_or_else(Vec::new, |c| c.cells.clone()))
        })
        .collect();
    // one line per period proved at each load point (the covers run side by side)
    let progress = std::sync::Mutex::new(progress);
    let covers: Vec<_> = crate::par::map(&points, |(which, g, proved)| {
        let tell = |tau: f64| {
            if let Ok(mut p) = progress.lock() {
                p(
                    "delay",
                    t0.elapsed().as_secs_f64(),
                    &format!(
                        "load point {which} of {}: every delay up to {:.1} ms proved (aiming at {:.1} ms)",
                        points.len(),
                        1e3 * tau,
                        1e3 * cap
                    ),
                );
            }
        };
        let cover = delay_cover(
            d,
            net,
            g,
            (c.k, c.k_p),
            req.delay_s,
            cap,
            proved.clone(),
            &tell,
        );
        (g.clone(), cover)
    });
    let progress = progress.into_inner().unwrap_or_else(|e| e.into_inner());
    let delay = block::delay_json(&req, &covers, eval.band.as_ref());
    progress(
        "delay",
        t0.elapsed().as_secs_f64(),
        &format!(
            "sampled every {} ms: every delay up to tau_max = {:.1} ms proved at all {} load points, \
             up to {:.1} ms at the nominal one ({})",
            1e3 * req.delay_s,
            1e3 * delay["tau_max_s"].as_f64().unwrap_or(0.0),
            covers.len(),
            1e3 * delay["nominal_tau_max_s"].as_f64().unwrap_or(0.0),
            if delay["holds"].as_bool() == Some(true) {
                "meets the required delay"
            } else {
                "BELOW the required delay"
            }
        ),
    );
    let links: Vec<SharingLink> = net
        .links()
        .iter()
        .map(|l| SharingLink::new(&m.dgs[l.i].id, &m.dgs[l.j].id))
        .collect();
    fn typed<T: serde::de::DeserializeOwned>(
        what: &str,
        v: serde_json::Value,
    ) -> Result<T, DesignError> {
        serde_json::from_value(v).map_err(|e| DesignError::Settings(format!("{what}: {e}")))
    }
    let n_minus_1: Vec<dcmg_fmu::design::LinkLoss> = if req.n_minus_1 {
        typed(
            "secondary.n_minus_1",
            block::n_minus_1_json(d, net, &eval.losses, req.delay_s),
        )?
    } else {
        Vec::new()
    };
    let delay: dcmg_fmu::design::DelayCertificate = typed("secondary.delay", delay)?;
    let mut extra = serde_json::Map::new();
    extra.insert("graph".into(), json!(opts.graph.name()));
    extra.insert(
        "requirements".into(),
        json!({
            "resilience": if req.n_minus_1 { "n-1" } else { "none" },
            "delay_s": req.delay_s,
            "settle_s": req.settle_s,
        }),
    );
    extra.insert(
        "unprotectable".into(),
        json!(result
            .bridges
            .iter()
            .map(|&(i, j)| [m.dgs[i].id.clone(), m.dgs[j].id.clone()])
            .collect::<Vec<_>>()),
    );
    extra.insert(
        "networks_tried".into(),
        json!(result
            .tried
            .iter()
            .map(
                |(links, cost, fails)| json!({"links": links, "cost": cost, "failed_tests": fails})
            )
            .collect::<Vec<_>>()),
    );
    // a settling target no network of the candidates can meet is named, not a failure
    let mut failures = eval.failures(&req);
    let miss = eval.settling_failure(&req);
    if let (Some(why), Some(miss)) = (&result.settle_unattainable, &miss) {
        failures.retain(|f| f != miss);
        let (reason, fastest) = match why {
            Unattainable::Fastest(t) => (
                format!(
                    "with every candidate link the fastest admissible gains settle in {t:.3} s > settle_s = {} s: \
                     no network of these candidates meets settle_s",
                    req.settle_s
                ),
                json!(t),
            ),
            Unattainable::Conflict { k, k_p, settling, fails } => (
                format!(
                    "with every candidate link the smallest admissible gains that settle within settle_s = {} s \
                     (k = {k:.4}, k_p = {k_p:.4}, {settling:.3} s) fail: {}",
                    req.settle_s,
                    fails.join("; ")
                ),
                json!(null),
            ),
        };
        let reason = format!(
            "{reason}; the design keeps the other requirements and settles in {:.3} s",
            c.settling
        );
        progress("settling", t0.elapsed().as_secs_f64(), &reason);
        extra.insert(
            "unattainable".into(),
            json!([{ "requirement": "settle_s", "fastest_s": fastest, "reason": reason }]),
        );
    }
    extra.insert("failures".into(), json!(failures));
    Ok(Secondary {
        k: c.k,
        k_p: c.k_p,
        links,
        cost: Some(net.cost()),
        candidates: Some(candidates.len() as u64),
        settling_s: Some(c.settling),
        n_minus_1,
        delay: Some(delay),
        certificate,
        extra,
    })
}

#[cfg(test)]
mod tests;
