//! `dcmg secondary`: choose and certify the secondary sharing layer's gains for a design
//! (`dcmg_designer::secondary`) and write the design with its `secondary` block.

use anyhow::Result;
use dcmg_fmu::design::Design;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The design file (dcmg-design/1 JSON).
    design: PathBuf,
    /// Output design file (`-` for stdout).
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let mut design = Design::from_path(&args.design)?;
    let block = dcmg_designer::secondary::design(&design)?;
    eprintln!(
        "secondary layer: k = {}, k_p = {}, sharing settles in {} s (step model), certificate holds: {}",
        block.k,
        block.k_p,
        block.settling_s.unwrap_or(f64::NAN),
        block.certificate.holds
    );
    if let Some(f) = block
        .certificate
        .extra
        .get("fraction")
        .and_then(|f| f.as_f64())
    {
        if f < 1.0 {
            eprintln!(
                "the load envelope is NOT certified for the secondary layer: {}",
                if f > 0.0 {
                    format!("the largest certified shrink of the box is {f:.4} (secondary.certificate.box)")
                } else {
                    "no shrink of the box was certified either".to_string()
                }
            );
        }
    }
    design.secondary = Some(block);
    super::write_output(&args.output, &(design.to_json_pretty() + "\n"))
}
