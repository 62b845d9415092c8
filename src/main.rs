//! `dcmg`: design a controlled DC microgrid and ship it as an FMI 2.0 co-simulation FMU.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod blas;
mod cmd;

mod build_info {
    include!(concat!(env!("OUT_DIR"), "/build_info.rs"));
}

#[derive(Parser)]
#[command(
    name = "dcmg",
    version,
    about = "Design a controlled DC microgrid and ship it as an FMI 2.0 co-simulation FMU"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Draw a random microgrid (paper Sec. VI style) and write it as a dcmg/1 file.
    Generate(cmd::generate::Args),
    /// Solve Theorem 1 (reference voltages and sharing index) and print the equilibrium.
    Equilibrium(cmd::equilibrium::Args),
    /// Synthesise the controller and write a design file (dcmg-design/1).
    Synthesize(cmd::synthesize::Args),
    /// Package a design file as an FMI 2.0 co-simulation FMU (<name>.fmu).
    Package(cmd::package::Args),
    /// Choose and certify the secondary sharing layer's gains; write the design with them.
    Secondary(cmd::secondary::Args),
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Generate(args) => cmd::generate::run(args),
        Command::Equilibrium(args) => cmd::equilibrium::run(args),
        Command::Synthesize(args) => cmd::synthesize::run(args),
        Command::Package(args) => cmd::package::run(args),
        Command::Secondary(args) => cmd::secondary::run(args),
    }
}

fn main() -> ExitCode {
    blas::single_threaded();
    let _ = build_info::PROFILE;
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
