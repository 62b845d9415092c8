//! `dcmg generate`: a random microgrid in the style of the paper's test systems.

use anyhow::Result;
use dcmg_designer::generate::{generate, GenerateOptions};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Number of DGs.
    #[arg(long)]
    dgs: usize,
    /// Exact number of lines (spanning tree plus shortest pairs); default: random geometric graph.
    #[arg(long)]
    lines: Option<usize>,
    /// Connectivity radius of the random geometric graph in the unit square (ignored with --lines).
    #[arg(long, default_value_t = 0.6)]
    radius: f64,
    /// Seed of the random draw; the same seed gives the same file.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Relative parameter variation around the paper's Table I means.
    #[arg(long, default_value_t = 0.2)]
    spread: f64,
    /// Name written into the file (default: generated-<N>dg-<L>l-seed<S>).
    #[arg(long)]
    name: Option<String>,
    /// Output file (`-` for stdout).
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let options = GenerateOptions {
        dgs: args.dgs,
        lines: args.lines,
        radius: args.radius,
        seed: args.seed,
        spread: args.spread,
        name: args.name,
    };
    let microgrid = generate(&options)?;
    super::write_output(&args.output, &(microgrid.to_json_pretty() + "\n"))?;
    if args.output.as_os_str() != "-" {
        eprintln!(
            "wrote {} ({}) to {}",
            microgrid.name,
            microgrid,
            args.output.display()
        );
    }
    Ok(())
}
