//! One module per subcommand.

pub mod equilibrium;
pub mod generate;
pub mod package;
pub mod requirements;
pub mod secondary;
pub mod synthesize;

use anyhow::{Context, Result};
use dcmg_fmu::Microgrid;
use std::path::Path;

/// Read and validate a microgrid file; the error is the file's own one-line message.
pub fn load_microgrid(path: &Path) -> Result<Microgrid> {
    Ok(Microgrid::from_path(path)?)
}

/// Write text to a file, or to stdout for `-`.
pub fn write_output(path: &Path, text: &str) -> Result<()> {
    if path == Path::new("-") {
        print!("{text}");
        return Ok(());
    }
    std::fs::write(path, text).with_context(|| format!("{}: cannot write", path.display()))
}
