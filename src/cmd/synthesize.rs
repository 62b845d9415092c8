//! `dcmg synthesize`: from a microgrid to a design file.

use anyhow::{bail, Result};
use dcmg_designer::equilibrium::EquilibriumSettings;
use dcmg_designer::settings::Validated;
use dcmg_designer::synthesis::certified::{CertifiedSettings, Envelope};
use dcmg_designer::synthesis::paper::PaperSettings;
use dcmg_designer::synthesis::{self, Graph};
use dcmg_fmu::design::Design;
use std::path::PathBuf;

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Local PI gains only (common gains tuned on the networked loop), no consensus; not certified.
    Local,
    /// The paper's pipeline: line indices, Theorem 4 local synthesis, Theorem 3 co-design.
    Paper,
    /// Structured H∞ search of the local (PI + current feedback) and consensus gains with an
    /// L1 link penalty over the load envelope, then Riccati certificates (no slack).
    Certified,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EnvelopeArg {
    /// The microgrid's load envelope: its file's `envelope` entries, else from no load to
    /// rated loading (FORMAT.md).
    Auto,
    /// The file's nominal loads only (PI without current feedback).
    None,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SecondaryArg {
    /// Design the secondary sharing layer and its communication network (the `secondary`
    /// block; the FMU starts with it on when its certificate holds).
    Auto,
    /// The paper's controller only (no `secondary` block).
    None,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ConsensusArg {
    /// Off when the sharing layer is designed (its network is then the only
    /// communication), on with `--secondary none`.
    Auto,
    /// Co-design the primary consensus gains and links (the paper's u_iG).
    On,
    /// No primary consensus links (K = 0).
    Off,
}

/// The library's `Graph`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GraphArg {
    /// Only DGs joined by a line may communicate (cost 1).
    Hard,
    /// Any pair may communicate; a link between DGs not joined by a line costs
    /// --soft-factor.
    Soft,
}

#[derive(clap::Args)]
pub struct Args {
    /// The microgrid (dcmg/1 JSON).
    microgrid: PathBuf,
    #[arg(long, value_enum, default_value_t = Mode::Certified)]
    mode: Mode,
    /// Certified: the loads the design must hold for.
    #[arg(long, value_enum, default_value_t = EnvelopeArg::Auto)]
    envelope: EnvelopeArg,
    /// Certified, envelope: bandwidth cap in Hz (the nominal loop's spectral radius ≤ 2π·this).
    #[arg(long, default_value_t = CertifiedSettings::default().max_bandwidth_hz)]
    max_bandwidth: f64,
    /// The candidate communication links of both layers (the primary consensus pairs and
    /// the sharing network) when the microgrid lists no `communication.candidates`.
    #[arg(long, value_enum, default_value_t = GraphArg::Hard)]
    graph: GraphArg,
    /// Weight α_V of Theorem 1.
    #[arg(long, default_value_t = 1.0)]
    alpha_v: f64,
    /// Weight α_I of Theorem 1.
    #[arg(long, default_value_t = 0.1)]
    alpha_i: f64,
    /// Certified: L1 link weight (relative to the K = 0 norm, per unit of scaled gain).
    #[arg(long, default_value_t = CertifiedSettings::default().link_weight)]
    link_weight: f64,
    /// Soft graph: cost of a non-physical candidate link, > 0 (both modes, both layers).
    #[arg(long, default_value_t = CertifiedSettings::default().soft_factor)]
    soft_factor: f64,
    /// Certified: decay-rate floor as a fraction of the start's decay rate.
    #[arg(long, default_value_t = CertifiedSettings::default().decay_fraction)]
    decay_fraction: f64,
    /// Certified: allowed relative excess of the all-states bound over its K = 0 value.
    #[arg(long, default_value_t = CertifiedSettings::default().all_gain_tolerance)]
    all_gain_tolerance: f64,
    /// Certified: keep the start local gains (search only the consensus gains).
    #[arg(long)]
    fixed_local: bool,
    /// Certified: search iterations per start.
    #[arg(long, default_value_t = CertifiedSettings::default().iterations)]
    iterations: usize,
    /// Certified: random restarts of the consensus gains (none without consensus links).
    #[arg(long, default_value_t = CertifiedSettings::default().restarts)]
    restarts: usize,
    /// Certified: seed of the restarts.
    #[arg(long, default_value_t = CertifiedSettings::default().seed)]
    seed: u64,
    /// Paper: design parameter p_i of every DG.
    #[arg(long, default_value_t = PaperSettings::default().p_dg)]
    p_dg: f64,
    /// Paper: design parameter p̄_l of every line.
    #[arg(long, default_value_t = PaperSettings::default().p_line)]
    p_line: f64,
    /// Paper: the line index ν̄_l (< 0; the printed 0 makes W singular).
    #[arg(long, default_value_t = PaperSettings::default().nu_line)]
    nu_line: f64,
    /// Paper: weight c_1 of γ̃.
    #[arg(long, default_value_t = PaperSettings::default().c1)]
    c1: f64,
    /// Paper: link cost c_ij of a physical link.
    #[arg(long, default_value_t = PaperSettings::default().c_link)]
    c_link: f64,
    /// Paper: slack penalty α.
    #[arg(long, default_value_t = PaperSettings::default().alpha)]
    alpha: f64,
    /// Paper: slack bound η on tr(s_W).
    #[arg(long, default_value_t = PaperSettings::default().eta)]
    eta: f64,
    /// Paper: upper bound γ̄ on γ̃ = γ².
    #[arg(long, default_value_t = PaperSettings::default().gamma_bar)]
    gamma_bar: f64,
    /// The secondary sharing layer: designed with its network (`auto`) or left out.
    #[arg(long, value_enum, default_value_t = SecondaryArg::Auto)]
    secondary: SecondaryArg,
    /// The sharing layer's requirements, over the microgrid's `communication` block.
    #[command(flatten)]
    requirements: super::requirements::RequirementArgs,
    /// Certify the loop with the converter limits too (the design file's `limits` block:
    /// generalised sector condition with the anti-windup, docs/derivation.md §6). Opt-in
    /// for its cost: about 2 s at 4 DGs, 3.5 min at 10 DGs (2 loaded cores); it grows with
    /// the whole loop. `scripts/run.sh` asks for it on the shipped grids.
    #[arg(long)]
    limits_certificate: bool,
    /// Certified mode: the primary consensus term u_iG over its own links. With integral
    /// voltage control it cannot move the DC sharing (the secondary layer restores it), and
    /// its gains change the certified bounds by ~1e-4 on the paper's grids, so by default
    /// (`auto`) it is left out when the sharing layer is designed.
    #[arg(long, value_enum, default_value_t = ConsensusArg::Auto)]
    primary_consensus: ConsensusArg,
    /// Write the design even if its certificate does not hold.
    #[arg(long)]
    allow_uncertified: bool,
    /// Accept an envelope certificate that holds on a shrink of the load envelope only.
    #[arg(long)]
    allow_partial: bool,
    /// Output design file.
    #[arg(short, long)]
    output: PathBuf,
}

fn summary(d: &Design) -> String {
    let mut s = String::new();
    s.push_str("  DG        kP           kI           kC [Ohm]     nu          rho\n");
    let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4e}"));
    for (dg, g) in d.microgrid.dgs.iter().zip(&d.local) {
        s.push_str(&format!(
            "  {:<6} {:>11.4e}  {:>11.4e}  {:>11.4e}  {:>11}  {:>11}\n",
            dg.id,
            g.kp,
            g.ki,
            g.kc.unwrap_or(0.0),
            f(g.nu),
            f(g.rho)
        ));
    }
    let k = d.k_matrix();
    let links: Vec<String> = d
        .distributed
        .links
        .iter()
        .map(|[a, b]| {
            let (j, i) = (
                d.microgrid.dg_index(a).unwrap_or(0),
                d.microgrid.dg_index(b).unwrap_or(0),
            );
            format!("{a}->{b} ({:.3e})", k[(i, j)])
        })
        .collect();
    s.push_str(&format!(
        "  links ({}): {}\n",
        links.len(),
        if links.is_empty() {
            "none".to_string()
        } else {
            links.join(", ")
        }
    ));
    let c = &d.certificate;
    s.push_str(&format!(
        "  performance output {:?}: gamma = {}  vs  H-inf = {}\n",
        c.performance_output,
        f(c.gamma),
        f(c.hinf_performance)
    ));
    s.push_str(&format!(
        "  all error states:        gamma = {}  vs  H-inf = {}\n",
        f(c.gamma_all),
        f(c.hinf_norm)
    ));
    s.push_str(&format!(
        "  max Re(eig) = {:.4e} 1/s, lmi_min_eig = {}, slack trace = {:.3e}, certificate {}\n",
        c.max_real_eig,
        f(c.lmi_min_eig),
        c.slack_trace,
        if c.holds { "HOLDS" } else { "does NOT hold" }
    ));
    if let Some(r) = &d.robust {
        s.push_str(&format!(
            "  load envelope ({}): gamma_env = {} over {:.1} % of it, checked at {} points (max Re(eig) {}, max H-inf {}), certificate {}\n",
            r.envelope.source.as_deref().unwrap_or("?"),
            f(r.gamma),
            100.0 * r.fraction,
            r.checked_points.unwrap_or(0),
            f(r.max_real_eig_checked),
            f(r.hinf_checked_max),
            if r.holds { "HOLDS" } else { "does NOT hold" }
        ));
    }
    if let Some(l) = &d.limits {
        let r = l.region.as_ref();
        let semi = |k: &str| {
            r.and_then(|r| r.min_semi_axis.as_ref())
                .and_then(|m| m.get(k))
                .and_then(|v| v.as_f64())
        };
        s.push_str(&format!(
            "  converter limits: overload factor {} x rating, voltage-error radius {} V, current-error radius {} A, certificate {}\n",
            f(l.overload_factor),
            f(semi("voltage_v")),
            f(semi("current_a")),
            if l.holds { "HOLDS" } else { "does NOT hold" }
        ));
    }
    s
}

/// What keeps `d` from being accepted (empty: accepted): the nominal certificate, and the
/// envelope certificate on the whole envelope (on part of it with `allow_partial`).
fn refusals(d: &Design, allow_partial: bool) -> Vec<String> {
    let mut out = Vec::new();
    let named = || -> Vec<String> {
        d.certificate
            .extra
            .get("failures")
            .and_then(|v| v.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    };
    if !d.certificate.holds {
        out.push("the nominal certificate does not hold".to_string());
    }
    if let Some(r) = &d.robust {
        if !r.holds {
            out.push("the envelope certificate does not hold".to_string());
        } else if r.fraction <= 0.0 {
            out.push(
                "the envelope certificate does not hold on any shrink of the load envelope (at the nominal loads only)"
                    .to_string(),
            );
        } else if r.fraction < 1.0 && !allow_partial {
            out.push(format!(
                "the envelope certificate holds on {:.1} % of the load envelope only (pass --allow-partial to accept that)",
                100.0 * r.fraction
            ));
        }
    }
    if !out.is_empty() {
        out.extend(named().into_iter().map(|x| format!("  {x}")));
    }
    out
}

pub fn run(args: Args) -> Result<()> {
    let mut microgrid = super::load_microgrid(&args.microgrid)?;
    args.requirements.apply(&mut microgrid)?;
    let settings = EquilibriumSettings {
        alpha_v: args.alpha_v,
        alpha_i: args.alpha_i,
    };
    let graph = match args.graph {
        GraphArg::Hard => Graph::Hard,
        GraphArg::Soft => Graph::Soft,
    };
    let start = std::time::Instant::now();
    let mut progress = |stage: &str, seconds: f64, detail: &str| {
        eprintln!("[{stage:>12}] {seconds:8.3} s  {detail}");
    };
    let mode = match args.mode {
        Mode::Local => synthesis::Mode::Local,
        Mode::Certified => synthesis::Mode::Certified(Validated::new(CertifiedSettings {
            envelope: match args.envelope {
                EnvelopeArg::Auto => Envelope::Auto,
                EnvelopeArg::None => Envelope::None,
            },
            max_bandwidth_hz: args.max_bandwidth,
            graph,
            consensus: match args.primary_consensus {
                ConsensusArg::Auto => args.secondary == SecondaryArg::None,
                ConsensusArg::On => true,
                ConsensusArg::Off => false,
            },
            link_weight: args.link_weight,
            soft_factor: args.soft_factor,
            decay_fraction: args.decay_fraction,
            all_gain_tolerance: args.all_gain_tolerance,
            retune_local: !args.fixed_local,
            iterations: args.iterations,
            restarts: args.restarts,
            seed: args.seed,
            ..CertifiedSettings::default()
        })?),
        Mode::Paper => synthesis::Mode::Paper(Validated::new(PaperSettings {
            graph,
            p_dg: args.p_dg,
            p_line: args.p_line,
            nu_line: args.nu_line,
            c1: args.c1,
            c_link: args.c_link,
            soft_factor: args.soft_factor,
            alpha: args.alpha,
            eta: args.eta,
            gamma_bar: args.gamma_bar,
            ..PaperSettings::default()
        })?),
    };
    let settings = synthesis::Settings {
        equilibrium: Validated::new(settings)?,
        mode,
    };
    let mut design = synthesis::design(&microgrid, &settings, &mut progress)?;
    if args.limits_certificate {
        let t_limits = std::time::Instant::now();
        design.limits = Some(dcmg_designer::saturation::design_block_with_progress(
            &design,
            &mut |line| progress("limits", t_limits.elapsed().as_secs_f64(), line),
        ));
        progress(
            "limits",
            t_limits.elapsed().as_secs_f64(),
            "the certificate with the converter limits",
        );
    }
    let mut refused_secondary = Vec::new();
    let mut sharing_error = None;
    if args.secondary == SecondaryArg::Auto {
        let mut opts = dcmg_designer::sharing::Options::of(&design);
        opts.graph = graph;
        opts.soft_factor = args.soft_factor;
        // a primary loop the layer cannot be designed on (e.g. an uncertified paper-mode
        // design) still gets its design file; the reason is one of the refusals
        match dcmg_designer::sharing::design(&design, &opts, &mut progress) {
            Ok(block) => {
                refused_secondary = super::secondary::refusals(&block);
                design.secondary = Some(block);
            }
            Err(e) => sharing_error = Some(format!(
                "the sharing layer could not be designed on this primary loop ({e}); the design has no `secondary` block"
            )),
        }
    }
    super::write_output(&args.output, &(design.to_json_pretty() + "\n"))?;
    eprint!("{}", summary(&design));
    if let Some(s) = &design.secondary {
        eprint!("{}", super::secondary::summary(s));
    }
    eprintln!(
        "wrote {} design for {} to {} in {:.2} s",
        match args.mode {
            Mode::Local => "local-only",
            Mode::Paper => "paper",
            Mode::Certified => "certified",
        },
        microgrid.name,
        args.output.display(),
        start.elapsed().as_secs_f64()
    );
    let mut refused = refusals(&design, args.allow_partial);
    if !args.allow_partial {
        refused.extend(refused_secondary);
    }
    refused.extend(sharing_error);
    if !refused.is_empty() {
        eprintln!("warning: {}", refused.join("\n"));
        if !args.allow_uncertified {
            bail!(
                "{} (the design was written; pass --allow-uncertified to accept it anyway)",
                refused[0]
            );
        }
    }
    Ok(())
}
