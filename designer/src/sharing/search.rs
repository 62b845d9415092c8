//! The communication network of the sharing layer, chosen with its certificates as arbiter.
//!
//! Uses: [`super::network`], [`super::family`], [`super::gains`], [`super::envelope`],
//! [`super::vertex`], [`super::exchange`]. Used by [`super::design`].
//!
//! # What a network must satisfy (microgrids/FORMAT.md, `communication`)
//!
//! For the design's loads (the `robust` box, or a load scaling without one):
//!
//! 1. the sharing loop is certified (the continuous exchange, [`super::envelope`] or
//!    [`super::vertex`]), with gains that settle the sharing within `settle_s`
//!    ([`super::gains`]);
//! 2. **N−1** (`resilience: "n-1"`): with any one link lost the network stays connected
//!    and the loop, with the same gains, is still certified — except for the links that
//!    are bridges of the *candidate* graph, which no choice can protect (they are named);
//! 3. **delay and sampling**: the exchange sampled every T = `delay_s` and delivered up to
//!    `delay_s` later is proved stable ([`super::exchange`], the cover [0, delay_s]) at the
//!    nominal load and the box's two uniform corners, and after a load step within rating
//!    the voltages stay in the band (the exact response at the nominal load, computed:
//!    `super::exchange::band_check`).
//!
//! # The search
//!
//! Start from [`super::network::reverse_delete_within`] of the candidates (a minimal
//! connected graph with no avoidable bridge, from further visiting orders when the first
//! one leaves more than 1.5 N links; with `resilience: "none"`, a minimal connected one),
//! choose its gains, and test 1–3. While a test fails, add back the candidate link with the
//! largest gain of algebraic connectivity λ₂ per unit cost (λ₂ bounds how fast consensus
//! on the graph can be, and more λ₂ per cost is the cheapest way to speed up sharing and
//! to give every lost link a detour) and test again. The first network that passes is the
//! design; if none does, the one that failed least is returned with its failures stated,
//! evaluated in full: fewest failed requirements other than the settling target (a
//! performance target, where the others are proofs), then meeting that target, then
//! cheapest, then fastest settling. The gains are chosen anew for each
//! network. The N−1 certificates, the costliest test, come last and stop at the first
//! failure (a failing network is not worth its remaining certificates; the ones not
//! evaluated count as one failed test in the ranking).
//!
//! A settling target can be out of reach of the candidates themselves: on a grid whose
//! lines form long chains (a hard graph of a tree-like grid) even the network of every
//! candidate has no admissible gain pair ([`super::gains`]: decay ≥ 0.1 1/s at every check
//! point, and the sampled screen at 0 … 2 × `delay_s`) that settles within `settle_s`.
//! Or the smallest admissible pair that settles in time on it fails another test (the
//! delay cover, the band, the loop certificate): settling and the exchange's delay pull
//! the gains apart. More links than all the candidates there are not, so the search
//! records which of the two it found ([`SearchResult::settle_unattainable`]) and the
//! design names the miss with that evidence, as it names a bridge of the candidates,
//! instead of counting it as a failure: the network written is the one that failed least,
//! its other tests all passed or stated. (The conflict is found for that one pair, the
//! smallest; a larger one that settles in time and passes every test is not searched
//! for.)

use super::envelope::{certify_envelope, EnvelopeCertificate};
use super::exchange::{
    band_check, extend_cover, prove_schur, Band, Cell, DelayCover, Flow, Lifted, OffsetGrid,
};
use super::family::{abscissa, nominal_loads, Family, Loads};
use super::gains::{choose_gains, Choice};
use super::network::{reverse_delete_within, Network, NetworkFacts};
use super::vertex::{certify_box, BoxCertificate};
use crate::robust::LoadBox;
use dcmg_fmu::design::Design;
use nalgebra::DVector;

/// What the network must satisfy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Requirements {
    /// Stay certified with any one link lost.
    pub n_minus_1: bool,
    /// Sampling period and delay the exchange must tolerate (s).
    pub delay_s: f64,
    /// Sharing settling time to reach (s).
    pub settle_s: f64,
}

impl Default for Requirements {
    fn default() -> Self {
        Requirements {
            n_minus_1: true,
            delay_s: 0.01,
            settle_s: 1.0,
        }
    }
}

/// The certificate of the continuous loop on one network.
#[derive(Debug, Clone, PartialEq)]
pub enum LoopCertificate {
    /// Over the load envelope (θ ≡ 1, the whole box).
    Envelope(EnvelopeCertificate),
    /// Over a load scaling box.
    Scaling(BoxCertificate),
}

impl LoopCertificate {
    pub fn holds(&self) -> bool {
        match self {
            LoopCertificate::Envelope(c) => c.holds,
            LoopCertificate::Scaling(c) => c.holds,
        }
    }
}

/// The certificate of the loop with gains (k, k_p) over the design's loads, θ ≡ 1.
pub fn certify_loop(d: &Design, fam: &Family, loads: &Loads, k: f64, k_p: f64) -> LoopCertificate {
    match loads {
        Loads::Envelope(b, _) => {
            LoopCertificate::Envelope(certify_envelope(fam, b, 1.0, k, k_p, (1.0, 1.0)))
        }
        Loads::Scaling => {
            let (ls, gs) = super::vertex::NOMINAL;
            LoopCertificate::Scaling(certify_box(d, fam, k, k_p, ls, gs))
        }
    }
}

/// One lost link's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Loss {
    /// Index of the lost link in the network.
    pub link: usize,
    /// The rest stays connected.
    pub connected: bool,
    /// The link is a bridge of the candidates (no network could survive its loss).
    pub unprotectable: bool,
    /// The certificate without it (`None` when disconnected).
    pub certificate: Option<LoopCertificate>,
    /// The pointwise delay proofs ([`delay_points`]) at the nominal load without it
    /// (`None` when disconnected or its loop is not certified).
    pub delay: Option<bool>,
}

impl Loss {
    pub fn holds(&self) -> bool {
        self.connected
            && self.certificate.as_ref().is_some_and(|c| c.holds())
            && self.delay == Some(true)
    }
}

/// A network with its gains and every test of the module documentation.
#[derive(Debug, Clone)]
pub struct Evaluation {
    pub network: Network,
    pub choice: Option<Choice>,
    pub certificate: Option<LoopCertificate>,
    pub losses: Vec<Loss>,
    /// Delay covers [0, delay_s] at the load points of [`delay_loads`].
    pub delays: Vec<DelayCover>,
    /// The voltages after a load step within rating, exchange at (delay_s, delay_s).
    pub band: Option<Band>,
    /// Lost links whose certificates were not computed: a quick evaluation
    /// ([`evaluate`] with `full` false) stops at the first failed test.
    pub losses_skipped: usize,
}

impl Evaluation {
    /// The tests that failed, as text (empty: all passed).
    pub fn failures(&self, req: &Requirements) -> Vec<String> {
        let mut out = Vec::new();
        if self.choice.is_none() {
            out.push("no stable gain pair on the grid".to_string());
        }
        out.extend(self.settling_failure(req));
        if !self.certificate.as_ref().is_some_and(|c| c.holds()) {
            out.push("the loop is not certified over the loads".to_string());
        }
        if req.n_minus_1 {
            for l in &self.losses {
                if !l.unprotectable && !l.holds() {
                    out.push(format!("not certified without link {}", l.link));
                }
            }
            if self.losses_skipped > 0 {
                out.push(format!(
                    "N-1: {} lost link(s) not evaluated after a failed test",
                    self.losses_skipped
                ));
            }
        }
        for c in &self.delays {
            if let Some(why) = &c.stopped {
                out.push(format!("delay {} s: {why}", req.delay_s));
            }
        }
        match &self.band {
            Some(b) if !b.in_band => out.push(format!(
                "only load steps up to {:.3} pu keep the voltages in the band ({:.3} V/pu, margin {:.3} V; {} pu required)",
                b.step_pu, b.peak_per_pu, b.margin, super::exchange::BAND_STEP
            )),
            None if self.choice.is_some() => {
                out.push("the load-step response could not be computed".to_string())
            }
            _ => {}
        }
        out
    }

    /// The settling test's failure, as [`Evaluation::failures`] states it (`None`: the gains
    /// settle within `settle_s`, or there are none).
    pub fn settling_failure(&self, req: &Requirements) -> Option<String> {
        match &self.choice {
            Some(c) if !c.meets_target => Some(format!(
                "sharing settles in {:.3} s > settle_s = {} s",
                c.candidate.settling, req.settle_s
            )),
            _ => None,
        }
    }
}

/// The load points of the delay proofs: nominal, then both uniform corners of the box.
pub fn delay_loads(d: &Design, loads: &Loads) -> Vec<DVector<f64>> {
    let mut out = vec![nominal_loads(d, loads)];
    if let Loads::Envelope(b, _) = loads {
        let n = b.len();
        out.push(b.point(&vec![0.0; n]));
        out.push(b.point(&vec![1.0; n]));
    }
    out
}

/// Delays (in units of `delay_s`) at which [`sampled_screen`] computes the lifted spectral
/// radius at every load point.
pub const SCREEN_DELAYS: [f64; 4] = [0.0, 0.5, 1.0, 2.0];

/// The delay margin the search aims for, in units of `delay_s` (module documentation).
pub const ASPIRATION: f64 = 5.0;

/// Points per sampling period of the fine screen up to the aspiration.
const FINE_POINTS_PER_PERIOD: usize = 20;

/// The sampled exchange's screen of a gain pair (a necessary condition, computed, not
/// proved; sampling period `delay_s`): ρ(M₂₂) < 1 at [`SCREEN_DELAYS`] × `delay_s` at
/// every load point of [`delay_loads`], and, with `aspire`, also on a grid of
/// [`FINE_POINTS_PER_PERIOD`] points per period up to [`ASPIRATION`] × `delay_s` at every
/// one of them (instability windows a period wide or less exist — 0.3 ms wide at
/// paper-10dg's lower corner with k = 10, k_p = 1.78, which a grid at the nominal load
/// alone let through —: the proof, not this screen, decides). Every delay is a grid point
/// q T + j T/m (m = [`FINE_POINTS_PER_PERIOD`]; the [`SCREEN_DELAYS`] are on it), so the
/// flows come from one matrix exponential per load point ([`OffsetGrid`]); the points are
/// tried in batches, the coarse ones first, and the screen stops at the first failure.
pub fn sampled_screen(
    d: &Design,
    net: &Network,
    loads: &Loads,
    k: f64,
    k_p: f64,
    delay_s: f64,
    aspire: bool,
) -> bool {
    let a = net.adjacency();
    let m = FINE_POINTS_PER_PERIOD;
    let grid_point = |t: f64| {
        let units = (t * m as f64).round() as usize;
        (units / m, units % m)
    };
    let flows: Option<Vec<(Flow, OffsetGrid)>> = delay_loads(d, loads)
        .iter()
        .map(|g| {
            let f = Flow::new(d, &a, g, k, k_p)?;
            let grid = OffsetGrid::new(&f, delay_s, m)?;
            Some((f, grid))
        })
        .collect();
    let Some(flows) = flows else {
        return false;
    };
    // (load point, q, j): the coarse delays at every load point, then the fine grid
    let mut points: Vec<(usize, (usize, usize))> = (0..flows.len())
        .flat_map(|i| SCREEN_DELAYS.iter().map(move |&t| (i, grid_point(t))))
        .collect();
    if aspire {
        let last = (ASPIRATION * m as f64).round() as usize;
        for u in 1..=last {
            for i in 0..flows.len() {
                points.push((i, (u / m, u % m)));
            }
        }
    }
    points.chunks(SCREEN_BATCH).all(|batch| {
        crate::par::map(batch, |&(i, (q, j))| {
            let (f, grid) = &flows[i];
            grid.lifted(f, q, j).radius() < 1.0 - 1e-9
        })
        .into_iter()
        .all(|ok| ok)
    })
}

/// Screen points per batch (the screen stops after a batch with a failure).
const SCREEN_BATCH: usize = 8;

/// Pointwise proofs (Stein matrix, Cholesky) of the sampled exchange at delays 0 and
/// `delay_s` (sampling period `delay_s`) at the load `g`. The delay of one period is taken
/// as the arrival at the sampling instant with one more sample in flight (q = 1, a₀ = 0:
/// the same exchange as q = 0, a₀ = T, [`super::exchange`]), so both proofs share the flow
/// over the period and need one matrix exponential between them.
pub fn delay_points(
    d: &Design,
    net: &Network,
    g: &DVector<f64>,
    k: f64,
    k_p: f64,
    delay_s: f64,
) -> bool {
    let Some(f) = Flow::new(d, &net.adjacency(), g, k, k_p) else {
        return false;
    };
    [0usize, 1]
        .iter()
        .all(|&q| Lifted::new(&f, delay_s, q, 0.0).is_some_and(|l| prove_schur(&l.m22())))
}

/// The load-step band check ([`band_check`]) at load g, period and delay `delay_s`.
pub fn band_of(
    d: &Design,
    net: &Network,
    g: &DVector<f64>,
    k: f64,
    k_p: f64,
    delay_s: f64,
) -> Option<Band> {
    let f = Flow::new(d, &net.adjacency(), g, k, k_p)?;
    let m = &d.microgrid;
    let rated: Vec<f64> = m.i_rated().iter().copied().collect();
    band_check(
        &f,
        delay_s,
        delay_s,
        &rated,
        d.equilibrium.i_s,
        &d.equilibrium.v_ref,
        (m.v_min, m.v_max),
    )
}

/// The delay cover of the network `a` with gains (k, k_p) at load g up to `cap`, continued
/// from the cells `proved` of a shorter cover of the same loop ([`extend_cover`], which
/// tells `progress` of every period it gets past).
#[allow(clippy::too_many_arguments)]
pub fn delay_cover(
    d: &Design,
    net: &Network,
    g: &DVector<f64>,
    (k, k_p): (f64, f64),
    period: f64,
    cap: f64,
    proved: Vec<Cell>,
    progress: &(dyn Fn(f64) + Sync),
) -> DelayCover {
    match Flow::new(d, &net.adjacency(), g, k, k_p) {
        Some(f) => extend_cover(&f, period, cap, proved, progress),
        None => DelayCover {
            period,
            tau_max: 0.0,
            cells: Vec::new(),
            stopped: Some("the continuous loop is singular".into()),
            proofs: 0,
        },
    }
}

/// Lost links per batch of a quick evaluation (two per core on this 2-core target; the
/// batch is proved in parallel, and the evaluation stops after a batch with a failure).
const LOSS_BATCH: usize = 4;

/// Evaluate one network (module documentation); `bridges` are the candidates' bridges as
/// (i, j) pairs. The N−1 certificates, the costliest test (one loop certificate and two
/// delay proofs per link), come last. With `full` false they are skipped when an earlier
/// test failed and stop after the first batch with a failed loss ([`Evaluation::losses_skipped`]
/// counts the rest): a network that passes is always evaluated in full. `progress` gets a
/// line after each test (they take minutes each at 30 DGs).
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    d: &Design,
    loads: &Loads,
    net: &Network,
    req: &Requirements,
    bridges: &[(usize, usize)],
    aspire: bool,
    full: bool,
    progress: &mut dyn FnMut(&str),
) -> Evaluation {
    let t0 = std::time::Instant::now();
    let mut tell = |what: String| {
        progress(&format!(
            "  {} links: {what} ({:.1} s)",
            net.len(),
            t0.elapsed().as_secs_f64()
        ))
    };
    let fam = Family::new(d, &net.adjacency(), &nominal_loads(d, loads));
    let screen = |k: f64, k_p: f64| sampled_screen(d, net, loads, k, k_p, req.delay_s, aspire);
    let choice = choose_gains(d, &fam, loads, req.settle_s, &screen);
    tell(match &choice {
        Some(c) => format!(
            "gains k = {:.4}, k_p = {:.4} chosen{}",
            c.candidate.k,
            c.candidate.k_p,
            if c.meets_target {
                ""
            } else {
                " (settling target missed)"
            }
        ),
        None => "no admissible gains".into(),
    });
    let Some(c) = choice.clone() else {
        return Evaluation {
            network: net.clone(),
            choice,
            certificate: None,
            losses: Vec::new(),
            delays: Vec::new(),
            band: None,
            losses_skipped: 0,
        };
    };
    let (k, k_p) = (c.candidate.k, c.candidate.k_p);
    let certificate = Some(certify_loop(d, &fam, loads, k, k_p));
    tell(format!(
        "loop certificate over the loads {}",
        if certificate.as_ref().is_some_and(|c| c.holds()) {
            "holds"
        } else {
            "does not hold"
        }
    ));
    let delays: Vec<DelayCover> = delay_loads(d, loads)
        .iter()
        .map(|g| {
            delay_cover(
                d,
                net,
                g,
                (k, k_p),
                req.delay_s,
                req.delay_s,
                Vec::new(),
                &|_| {},
            )
        })
        .collect();
    tell(format!(
        "delays up to {} ms covered at {} of {} load points",
        1e3 * req.delay_s,
        delays.iter().filter(|c| c.stopped.is_none()).count(),
        delays.len()
    ));
    let nominal = nominal_loads(d, loads);
    let band = band_of(d, net, &nominal, k, k_p, req.delay_s);
    // the evaluation without its N−1 certificates, which come last
    let mut eval = Evaluation {
        network: net.clone(),
        choice,
        certificate,
        losses: Vec::new(),
        delays,
        band,
        losses_skipped: 0,
    };
    let earlier_pass = eval
        .failures(&Requirements {
            n_minus_1: false,
            ..*req
        })
        .is_empty();
    let loss = |kk: &usize| {
        let kk = *kk;
        let rest = net.without(kk);
        let l = net.links()[kk];
        let unprotectable = bridges.contains(&(l.i, l.j));
        if !rest.connected() {
            return Loss {
                link: kk,
                connected: false,
                unprotectable,
                certificate: None,
                delay: None,
            };
        }
        let fam = Family::new(d, &rest.adjacency(), &nominal);
        let cert = certify_loop(d, &fam, loads, k, k_p);
        let delay = cert
            .holds()
            .then(|| delay_points(d, &rest, &nominal, k, k_p, req.delay_s));
        Loss {
            link: kk,
            connected: true,
            unprotectable,
            certificate: Some(cert),
            delay,
        }
    };
    let idx: Vec<usize> = if req.n_minus_1 {
        (0..net.len()).collect()
    } else {
        Vec::new()
    };
    let losses = &mut eval.losses;
    if full || earlier_pass {
        for batch in idx.chunks(LOSS_BATCH) {
            let part = crate::par::map(batch, loss);
            let failed = part.iter().any(|l| !l.unprotectable && !l.holds());
            losses.extend(part);
            tell(format!(
                "N-1: {} of {} lost links tried, {} certified",
                losses.len(),
                idx.len(),
                losses.iter().filter(|l| l.holds()).count()
            ));
            if failed && !full {
                break;
            }
        }
    }
    eval.losses_skipped = idx.len() - eval.losses.len();
    eval
}

/// The outcome of [`search`].
#[derive(Debug, Clone)]
pub struct SearchResult {
    pub chosen: Evaluation,
    /// Every network tried, in order (link count, cost, number of failed tests).
    pub tried: Vec<(usize, f64, usize)>,
    /// Links of the candidates that are bridges (i, j).
    pub bridges: Vec<(usize, usize)>,
    /// When no network passed and even the network of every candidate link misses
    /// `settle_s`: why (module documentation), a limit of the candidates named like a
    /// bridge.
    pub settle_unattainable: Option<Unattainable>,
}

/// Why the network of every candidate link cannot meet `settle_s` (module documentation).
#[derive(Debug, Clone, PartialEq)]
pub enum Unattainable {
    /// No admissible gain pair settles within `settle_s`; the fastest settles in this (s).
    Fastest(f64),
    /// The smallest admissible pair that settles in time (k, k_p, settling time in s)
    /// fails these tests other than N−1.
    Conflict {
        k: f64,
        k_p: f64,
        settling: f64,
        fails: Vec<String>,
    },
}

/// The network search of the module documentation. `progress` gets one line per network.
pub fn search(
    d: &Design,
    loads: &Loads,
    candidates: &Network,
    req: &Requirements,
    progress: &mut dyn FnMut(&str),
) -> SearchResult {
    let bridges: Vec<(usize, usize)> = candidates
        .bridges()
        .into_iter()
        .map(|k| (candidates.links()[k].i, candidates.links()[k].j))
        .collect();
    // at most this many links for the aspiration (module documentation)
    let aspire_links = (1.5 * candidates.n_nodes() as f64).floor() as usize;
    let first = if req.n_minus_1 {
        reverse_delete_within(candidates, aspire_links)
    } else {
        super::network::reverse_delete_connected(candidates)
    };
    let mut tried = Vec::new();
    let mut best: Option<(bool, Evaluation)> = None;
    // the whole candidate network without the aspiration: its gains and failures
    let mut whole: Option<(Choice, Vec<String>)> = None;
    for aspire in [true, false] {
        let mut net = first.clone();
        loop {
            if aspire && net.len() > aspire_links {
                break;
            }
            let start = std::time::Instant::now();
            let eval = evaluate(d, loads, &net, req, &bridges, aspire, false, progress);
            let fails = eval.failures(req);
            progress(&format!(
                "{} links, cost {:.3}{}: {}{} ({:.1} s)",
                net.len(),
                net.cost(),
                if aspire {
                    format!(", aiming at {} x the delay", ASPIRATION)
                } else {
                    String::new()
                },
                match &eval.choice {
                    Some(c) => format!(
                        "k = {:.4}, k_p = {:.4}, settles in {:.2} s; ",
                        c.candidate.k, c.candidate.k_p, c.candidate.settling
                    ),
                    None => String::new(),
                },
                if fails.is_empty() {
                    "every test passes".to_string()
                } else {
                    format!("{} test(s) fail: {}", fails.len(), fails.join("; "))
                },
                start.elapsed().as_secs_f64()
            ));
            tried.push((net.len(), net.cost(), fails.len()));
            if !aspire && net.len() == candidates.len() {
                // its failures other than N−1 (a lost link is not a conflict with settling)
                let others = eval.failures(&Requirements {
                    n_minus_1: false,
                    ..*req
                });
                whole = eval.choice.clone().map(|c| (c, others));
            }
            let key = rank(&eval, req);
            let better = best.as_ref().is_none_or(|(_, b)| key < rank(b, req));
            let passed = fails.is_empty();
            if better {
                best = Some((aspire, eval));
            }
            if passed {
                return SearchResult {
                    chosen: best.expect("just set").1,
                    tried,
                    bridges,
                    settle_unattainable: None,
                };
            }
            // add the candidate with the largest λ₂ gain per unit cost
            let base = net.algebraic_connectivity();
            let mut pick: Option<(f64, super::network::Link)> = None;
            for l in candidates.links() {
                if net.contains(l.i, l.j) {
                    continue;
                }
                let t = net.with_link(*l);
                let gain = (t.algebraic_connectivity() - base) / l.cost;
                if pick.as_ref().is_none_or(|(g, _)| gain > *g) {
                    pick = Some((gain, *l));
                }
            }
            let Some((_, l)) = pick else { break };
            net = net.with_link(l);
        }
    }
    // no network passed: the least-failing one, evaluated in full for its record
    let (aspire, quick) = best.expect("at least one network evaluated");
    let chosen = if quick.losses_skipped > 0 {
        evaluate(
            d,
            loads,
            &quick.network,
            req,
            &bridges,
            aspire,
            true,
            progress,
        )
    } else {
        quick
    };
    SearchResult {
        chosen,
        tried,
        bridges,
        settle_unattainable: whole.and_then(|(c, fails)| unattainable(&c, &fails)),
    }
}

/// The ranking of the networks that fail (smallest first): the failed requirements other
/// than the settling target, the settling target, the cost, the settling time.
fn rank(e: &Evaluation, req: &Requirements) -> (usize, bool, f64, f64) {
    let settle = e.settling_failure(req).is_some();
    (
        e.failures(req).len() - usize::from(settle),
        settle,
        e.network.cost(),
        e.choice
            .as_ref()
            .map_or(f64::INFINITY, |c| c.candidate.settling),
    )
}

/// [`Unattainable`] from the whole candidate network's choice and its failed tests other
/// than N−1 ([`Evaluation::failures`] without the N−1 requirement; `None`: it settles in
/// time and nothing else fails, so a network can meet `settle_s`).
fn unattainable(c: &Choice, others: &[String]) -> Option<Unattainable> {
    if !c.meets_target {
        return Some(Unattainable::Fastest(c.candidate.settling));
    }
    (!others.is_empty()).then(|| Unattainable::Conflict {
        k: c.candidate.k,
        k_p: c.candidate.k_p,
        settling: c.candidate.settling,
        fails: others.to_vec(),
    })
}

/// The spectral abscissa of the chosen loop at the nominal load (1/s).
pub fn nominal_abscissa(d: &Design, loads: &Loads, net: &Network, k: f64, k_p: f64) -> f64 {
    let g = nominal_loads(d, loads);
    let fam = Family::new(d, &net.adjacency(), &g);
    abscissa(&fam.at(&g, k, k_p))
}

/// The box a `Loads` certifies (for the block writer).
pub fn load_box(loads: &Loads) -> Option<&LoadBox> {
    match loads {
        Loads::Envelope(b, _) => Some(b),
        Loads::Scaling => None,
    }
}

#[cfg(test)]
mod tests {
    use super::super::gains::Candidate;
    use super::*;

    fn choice(meets_target: bool) -> Choice {
        Choice {
            candidate: Candidate {
                k: 100.0,
                k_p: 3.0,
                settling: if meets_target { 0.9 } else { 1.4 },
                abscissa: -1.0,
            },
            meets_target,
        }
    }

    #[test]
    fn a_settling_target_is_unattainable_only_by_what_the_whole_network_shows() {
        // too slow even with every candidate: the fastest settling time is the evidence
        assert_eq!(
            unattainable(&choice(false), &["sharing settles …".into()]),
            Some(Unattainable::Fastest(1.4))
        );
        // settles in time and nothing but N−1 fails (not passed here): a network could
        // still meet everything
        assert_eq!(unattainable(&choice(true), &[]), None);
        // settles in time but the delay cover fails: the conflict is named with its test
        let delay = "delay 0.01 s: no jitter cell proved".to_string();
        match unattainable(&choice(true), std::slice::from_ref(&delay)) {
            Some(Unattainable::Conflict { fails, k, .. }) => {
                assert_eq!(fails, vec![delay]);
                assert_eq!(k, 100.0);
            }
            other => panic!("{other:?}"),
        }
    }
}
