//! From a microgrid to a design file: the three synthesis modes behind one entry,
//! [`design`].
//!
//! Uses: `error`, `settings`, `equilibrium` and the submodules below. Used by: the CLI
//! (`dcmg synthesize`) and the designer's integration tests.
//!
//! As a solver library keeps its settings, its solver and its result apart, so does this:
//! [`Settings`] (Theorem 1's weights and one [`Mode`] with that mode's knobs) goes in, the
//! mode's module runs its stages and reports each to a [`Progress`] callback, and a
//! [`Design`] comes out whose `certificate.holds` is the status.
//!
//! * [`local`] — common PI gains tuned on the networked loop, no consensus (uncertified).
//! * [`paper`] — the paper's pipeline: line lemma, Theorem 4 local synthesis, Theorem 3
//!   co-design of consensus gains and topology.
//! * [`certified`] — structured H∞ search over PI and consensus gains with an L1 link
//!   penalty, pruning, then the Riccati and Lyapunov certificates.
//!
//! The modes share [`graph`] (which DGs may talk: the microgrid's candidate links, the same
//! the sharing layer's network is chosen from) and [`shared`] (the progress callback,
//! the equilibrium stage, the design file's `settings`, `certificate` and `solver` blocks
//! and its assembly); no mode uses another.

pub mod certified;
pub mod graph;
pub mod local;
pub mod paper;
pub mod shared;

pub use graph::Graph;
pub use shared::Progress;

use crate::equilibrium::EquilibriumSettings;
use crate::error::DesignError;
use crate::settings::Validated;
use certified::CertifiedSettings;
use dcmg_fmu::design::Design;
use dcmg_fmu::Microgrid;
use paper::PaperSettings;

/// The synthesis mode and its knobs.
#[derive(Debug, Clone, PartialEq)]
pub enum Mode {
    /// Common PI gains tuned on the networked loop, no consensus; not certified.
    Local,
    /// The paper's pipeline (Sec. V–VI).
    Paper(Validated<PaperSettings>),
    /// Structured H∞ search, then a Riccati bounded-real certificate.
    Certified(Validated<CertifiedSettings>),
}

/// Everything a synthesis needs besides the microgrid; valid by construction, since each
/// part is [`Validated`].
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Theorem 1's weights (every mode starts from the equilibrium).
    pub equilibrium: Validated<EquilibriumSettings>,
    pub mode: Mode,
}

/// Synthesise a design in the chosen mode; `progress` hears of each stage (the `local`
/// mode reports none).
pub fn design(
    microgrid: &Microgrid,
    settings: &Settings,
    progress: Progress,
) -> Result<Design, DesignError> {
    match &settings.mode {
        Mode::Local => local::local_only(microgrid, &settings.equilibrium),
        Mode::Paper(s) => paper::paper_design(microgrid, &settings.equilibrium, s, progress),
        Mode::Certified(s) => {
            certified::certified_design(microgrid, &settings.equilibrium, s, progress)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::Validate;

    /// Designs written by both modes parse back through the FMU's own reader.
    #[test]
    fn designs_round_trip_through_the_fmu_reader() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-4dg.json");
        let m = Microgrid::from_path(&path).unwrap();
        let mut stages = Vec::new();
        let mut log = |s: &str, _: f64, _: &str| stages.push(s.to_string());
        let run = |mode: Mode, log: Progress| {
            let settings = Settings {
                equilibrium: Validated::default(),
                mode,
            };
            design(&m, &settings, log).unwrap()
        };
        let c = run(Mode::Certified(Validated::default()), &mut log);
        let p = run(Mode::Paper(Validated::default()), &mut log);
        for d in [c, p] {
            let again = Design::from_json_str(&d.to_json_pretty(), "test").unwrap();
            assert_eq!(again, d);
            assert!(d.settings.contains_key("mode") && d.settings.contains_key("graph"));
        }
        for s in ["equilibrium", "lines", "local", "global", "verification"] {
            assert!(stages.iter().any(|x| x.contains(s)), "{s}: {stages:?}");
        }
    }

    /// Every default is valid (what `Validated::default` relies on), and a bad knob is
    /// refused with its name.
    #[test]
    fn default_settings_are_valid() {
        assert!(EquilibriumSettings::default().validate().is_ok());
        assert!(PaperSettings::default().validate().is_ok());
        assert!(CertifiedSettings::default().validate().is_ok());
        let bad = CertifiedSettings {
            decay_fraction: 1.0,
            ..Default::default()
        };
        let e = Validated::new(bad).unwrap_err().to_string();
        assert!(e.starts_with("settings: decay_fraction"), "{e}");
    }
}
