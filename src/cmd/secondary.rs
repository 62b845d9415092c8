//! `dcmg secondary`: design the secondary sharing layer of a design — its communication
//! network, gains and certificates (`dcmg_designer::sharing`) — and write the design with
//! its `secondary` block. Exits non-zero when a certificate or requirement does not hold
//! unless `--allow-partial`.

use anyhow::{bail, Result};
use dcmg_designer::sharing::{self, Options};
use dcmg_fmu::design::{Design, Secondary};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The design file (dcmg-design/1 JSON).
    design: PathBuf,
    /// Output design file (`-` for stdout).
    #[arg(short, long)]
    output: PathBuf,
    /// Write the design and exit 0 even when the sharing layer is not certified over the
    /// whole load box, or misses a requirement (N-1, delay, settling).
    #[arg(long)]
    allow_partial: bool,
    #[command(flatten)]
    requirements: super::requirements::RequirementArgs,
}

/// What keeps a sharing layer from being accepted (empty: accepted).
pub fn refusals(s: &Secondary) -> Vec<String> {
    let mut out = Vec::new();
    if !s.certificate.holds {
        out.push(
            match s.certificate.extra.get("fraction").and_then(|f| f.as_f64()) {
                Some(f) if f > 0.0 && f < 1.0 => format!(
                    "the sharing layer is certified on {:.1} % of the load envelope only",
                    100.0 * f
                ),
                _ => "the sharing layer's certificate does not hold".to_string(),
            },
        );
    }
    if let Some(f) = s.extra.get("failures").and_then(|v| v.as_array()) {
        out.extend(f.iter().filter_map(|x| x.as_str().map(String::from)));
    }
    out
}

/// One summary line per fact a user wants: network, gains, certificates.
pub fn summary(s: &Secondary) -> String {
    let n1 = if s.n_minus_1.is_empty() {
        "not required".to_string()
    } else {
        format!(
            "{} of {} lost links certified",
            s.n_minus_1.iter().filter(|e| e.holds).count(),
            s.n_minus_1.len()
        )
    };
    let delay = match &s.delay {
        None => "not designed".to_string(),
        Some(d) => format!(
            "sampled every {} ms, every delay up to {:.1} ms proved at every load point{} ({})",
            1e3 * d.period_s,
            1e3 * d.tau_max_s,
            match d.extra.get("nominal_tau_max_s").and_then(|v| v.as_f64()) {
                Some(t) => format!(", up to {:.1} ms at the nominal load", 1e3 * t),
                None => String::new(),
            },
            if d.holds {
                "meets the requirement"
            } else {
                "BELOW the requirement"
            }
        ),
    };
    let unattainable: String = s
        .extra
        .get("unattainable")
        .and_then(|v| v.as_array())
        .into_iter()
        .flatten()
        .filter_map(|u| u.get("reason").and_then(|r| r.as_str()))
        .map(|r| format!("  not attainable with these candidates: {r}\n"))
        .collect();
    format!(
        "  sharing network: {} links of {} candidates, cost {}\n  gains: k = {:.4} V/(pu s), k_p = {:.4} V/pu, sharing settles in {:.3} s\n  continuous exchange over the loads: {}\n  N-1: {n1}\n  delay: {delay}\n{unattainable}",
        s.links.len(),
        s.candidates.map_or("?".into(), |x| x.to_string()),
        s.cost.map_or("?".into(), |x| format!("{x:.3}")),
        s.k,
        s.k_p,
        s.settling_s.unwrap_or(f64::NAN),
        if s.certificate.holds { "HOLDS" } else { "does NOT hold" },
    )
}

pub fn run(args: Args) -> Result<()> {
    let mut design = Design::from_path(&args.design)?;
    args.requirements.apply(&mut design.microgrid)?;
    let opts = Options::of(&design);
    let mut progress = |stage: &str, seconds: f64, detail: &str| {
        eprintln!("[{stage:>12}] {seconds:8.3} s  {detail}");
    };
    let block = sharing::design(&design, &opts, &mut progress)?;
    eprint!("{}", summary(&block));
    let refused = refusals(&block);
    design.secondary = Some(block);
    super::write_output(&args.output, &(design.to_json_pretty() + "\n"))?;
    if !refused.is_empty() {
        eprintln!("warning: {}", refused.join("\n  "));
        if !args.allow_partial {
            bail!(
                "{} (the design was written; pass --allow-partial to accept it anyway)",
                refused[0]
            );
        }
    }
    Ok(())
}
