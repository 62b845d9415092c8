//! `dcmg synthesize`: from a microgrid to a design file.

use anyhow::{bail, Result};
use dcmg_designer::baseline;
use dcmg_designer::equilibrium::EquilibriumSettings;
use std::path::PathBuf;

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Analytic local PI gains only (triple-pole placement), no consensus; not certified.
    Local,
}

#[derive(clap::Args)]
pub struct Args {
    /// The microgrid (dcmg/1 JSON).
    microgrid: PathBuf,
    #[arg(long, value_enum, default_value_t = Mode::Local)]
    mode: Mode,
    /// Weight α_V of Theorem 1.
    #[arg(long, default_value_t = 1.0)]
    alpha_v: f64,
    /// Weight α_I of Theorem 1.
    #[arg(long, default_value_t = 0.1)]
    alpha_i: f64,
    /// Write the design even if its certificate does not hold.
    #[arg(long)]
    allow_uncertified: bool,
    /// Output design file.
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let microgrid = super::load_microgrid(&args.microgrid)?;
    let settings = EquilibriumSettings {
        alpha_v: args.alpha_v,
        alpha_i: args.alpha_i,
    };
    let design = match args.mode {
        Mode::Local => baseline::local_only(&microgrid, &settings)?,
    };
    super::write_output(&args.output, &(design.to_json_pretty() + "\n"))?;
    eprintln!(
        "wrote {} design for {} to {} (max Re(eig) = {:.3} 1/s, certificate {})",
        match args.mode {
            Mode::Local => "local-only",
        },
        microgrid.name,
        args.output.display(),
        design.certificate.max_real_eig,
        if design.certificate.holds {
            "holds"
        } else {
            "does not hold"
        }
    );
    if !design.certificate.holds && !args.allow_uncertified {
        bail!(
            "the design's certificate does not hold; pass --allow-uncertified to accept it anyway"
        );
    }
    Ok(())
}
