//! `--delay-s`, `--settle-s`, `--resilience`: what the sharing layer's network must meet,
//! given on the command line instead of (or over) the microgrid file's `communication`
//! block (microgrids/FORMAT.md). An override is written into the design's microgrid, so the
//! design file says what its sharing layer was designed for, and checked by the same rules
//! as the file's own values.

use anyhow::{Context, Result};
use dcmg_fmu::microgrid::communication::Resilience;
use dcmg_fmu::Microgrid;

/// `communication.resilience` on the command line.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResilienceArg {
    /// Certified with any one link lost.
    #[value(name = "n-1")]
    N1,
    /// No loss needs to be survived.
    None,
}

/// The overrides (each `None`: the microgrid's value, or FORMAT.md's default).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RequirementArgs {
    /// Delay, and sampling period, of the exchanged values the sharing layer must tolerate
    /// (s; overrides the microgrid's `communication.delay_s`, default 0.01)
    #[arg(long, value_name = "SECONDS")]
    pub delay_s: Option<f64>,
    /// Sharing settling time the sharing layer must reach (s; overrides
    /// `communication.settle_s`, default 1)
    #[arg(long, value_name = "SECONDS")]
    pub settle_s: Option<f64>,
    /// What the network must survive (overrides `communication.resilience`, default n-1)
    #[arg(long, value_enum)]
    pub resilience: Option<ResilienceArg>,
}

impl RequirementArgs {
    /// Write the overrides into `m`'s `communication` block (created with FORMAT.md's
    /// defaults when the file has none) and check the block; nothing changes without one.
    pub fn apply(&self, m: &mut Microgrid) -> Result<()> {
        if self.delay_s.is_none() && self.settle_s.is_none() && self.resilience.is_none() {
            return Ok(());
        }
        let mut c = m.communication();
        if let Some(d) = self.delay_s {
            c.delay_s = d;
        }
        if let Some(s) = self.settle_s {
            c.settle_s = s;
        }
        if let Some(r) = self.resilience {
            c.resilience = match r {
                ResilienceArg::N1 => Resilience::N1,
                ResilienceArg::None => Resilience::None,
            };
        }
        m.communication = Some(c);
        m.validate("the command line (--delay-s, --settle-s, --resilience)")
            .context("a sharing-layer requirement given on the command line is invalid")
    }
}
