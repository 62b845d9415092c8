//! `dcmg equilibrium`: Theorem 1 for one microgrid, as a table or as the design file's block.

use anyhow::Result;
use dcmg_designer::equilibrium::{solve, EquilibriumSettings};
use dcmg_designer::settings::Validated;
use std::fmt::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The microgrid (dcmg/1 JSON).
    microgrid: PathBuf,
    /// Weight α_V on ‖V_r − V_nominal‖² (1/V²).
    #[arg(long, default_value_t = 1.0)]
    alpha_v: f64,
    /// Weight α_I on the sharing index I_s.
    #[arg(long, default_value_t = 0.1)]
    alpha_i: f64,
    /// Print the design file's `equilibrium` block (V_r, I_s, I_t, line currents, u_S) as
    /// JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let microgrid = super::load_microgrid(&args.microgrid)?;
    let settings = Validated::new(EquilibriumSettings {
        alpha_v: args.alpha_v,
        alpha_i: args.alpha_i,
    })?;
    let solution = solve(&microgrid, &settings)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&solution.to_block())?);
        return Ok(());
    }
    let rated = microgrid.i_rated();
    let mut out = String::new();
    writeln!(out, "{microgrid}")?;
    writeln!(
        out,
        "Theorem 1 (alpha_V = {}, alpha_I = {}): I_s = {:.6} (solver {}, {} iterations, {:.1} ms)",
        settings.alpha_v,
        settings.alpha_i,
        solution.i_s,
        solution.status,
        solution.iterations,
        solution.seconds * 1e3
    )?;
    writeln!(
        out,
        "{:<10} {:>10} {:>10} {:>10} {:>8} {:>10}",
        "DG", "V_r [V]", "I_t [A]", "I_rated [A]", "I_t [pu]", "u_S [V]"
    )?;
    for (i, dg) in microgrid.dgs.iter().enumerate() {
        writeln!(
            out,
            "{:<10} {:>10.5} {:>10.5} {:>11.5} {:>8.5} {:>10.5}",
            dg.id,
            solution.v_ref[i],
            solution.i_t[i],
            rated[i],
            solution.i_t[i] / rated[i],
            solution.u_s[i]
        )?;
    }
    writeln!(
        out,
        "{:<10} {:>10} {:>6} {:>6}",
        "line", "I [A]", "from", "to"
    )?;
    for (l, line) in microgrid.lines.iter().enumerate() {
        writeln!(
            out,
            "{:<10} {:>10.5} {:>6} {:>6}",
            line.id, solution.i_line[l], line.from, line.to
        )?;
    }
    writeln!(
        out,
        "Lemma 1 residual (KCL, Ohm, converter loop, sharing): {:.2e}",
        solution.lemma1_residual(&microgrid)
    )?;
    print!("{out}");
    Ok(())
}
