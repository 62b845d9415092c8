//! The FMU's variables: ONE table, built from a design, that drives get/set dispatch
//! ([`crate::instance`]), `modelDescription.xml` (crate `dcmg-modeldesc`) and the HTML
//! documentation of the packaged FMU.
//!
//! The names, units and causalities are those of the shared FMU interface contract.
//!
//! May use: [`crate::design`] (and, through it, the microgrid).
//! Ids come from the microgrid file; an id that is not an FMI identifier
//! (`[A-Za-z_][A-Za-z0-9_]*`) is quoted as an FMI 2.0 structured-name `Q-name`
//! (FMI 2.0.4 §2.2.9, `variableNamingConvention="structured"`), e.g. `'DG-1'.V`.
//!
//! Value references are the variables' positions in the table: they are unique across all
//! types, dense, and stable for a given design.
//!
//! The table also fixes the GUID: [`guid`] is a 128-bit FNV-1a hash of the table's
//! interface (every name, reference, type, causality, variability, initial, unit, start)
//! and of the design file's canonical JSON, written as a UUID. Any change of interface or
//! design gives a different GUID, and the binary refuses an FMU whose GUID it does not
//! recompute from its own `resources/design.json`.
//!
//! * `types` — the vocabulary: types, causalities, units, start values, slots, one
//!   [`Variable`];
//! * `names` — structured names ([`name_part`]) and [`VariablesError`];
//! * `builder` — the builder that numbers the variables, and the shared shapes;
//! * `io`, `parameters`, `comm` — the table's sections, in value-reference order;
//! * `fingerprint` — the interface text, FNV-1a and the [`guid`];
//! * this module — the table itself: [`VariableTable::from_design`] and the lookups.

mod builder;
mod comm;
mod fingerprint;
mod io;
mod names;
mod parameters;
mod types;

pub use fingerprint::{fnv1a_128, fnv1a_64, guid};
pub use names::{name_part, VariablesError};
pub use types::{
    format_real, BaseExponents, Causality, Initial, Layer, Slot, Start, Unit, VarType, Variability,
    Variable, CONTROL_MODE_ITEMS,
};

use crate::design::Design;
use builder::Builder;

/// The variable table of one design.
#[derive(Debug, Clone, PartialEq)]
pub struct VariableTable {
    variables: Vec<Variable>,
}

impl VariableTable {
    /// Every variable of the FMU interface for this design, plus the calculated parameters
    /// `<DG>.u_S` and, as locals, the integrator states `<DG>.v`, the secondary layer's
    /// reference shifts `<DG>.z`, the held neighbour values `<DG>.y_hat` and the droop
    /// baseline's shift `droop.delta`.
    pub fn from_design(design: &Design) -> Result<Self, VariablesError> {
        let m = &design.microgrid;
        let dg: Vec<String> = m
            .dgs
            .iter()
            .map(|d| name_part(&d.id))
            .collect::<Result<_, _>>()?;
        let line: Vec<String> = m
            .lines
            .iter()
            .map(|l| name_part(&l.id))
            .collect::<Result<_, _>>()?;
        let mut b = Builder {
            variables: Vec::new(),
        };
        io::push_inputs(&mut b, design, &dg, &line);
        io::push_outputs(&mut b, design, &dg, &line);
        parameters::push_parameters(&mut b, design, &dg, &line);
        parameters::push_locals(&mut b, design, &dg);

        let mut names: Vec<&str> = b.variables.iter().map(|v| v.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(VariablesError::Duplicate {
                name: w[0].to_string(),
            });
        }
        Ok(VariableTable {
            variables: b.variables,
        })
    }

    /// Every variable, in value-reference order.
    pub fn variables(&self) -> &[Variable] {
        &self.variables
    }

    /// The variable with value reference `vr`.
    pub fn get(&self, vr: u32) -> Option<&Variable> {
        self.variables.get(usize::try_from(vr).ok()?)
    }

    /// The variable called `name`.
    pub fn by_name(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }

    /// The variable bound to `slot`.
    pub fn by_slot(&self, slot: Slot) -> Option<&Variable> {
        self.variables.iter().find(|v| v.slot == slot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifiers_pass_and_others_are_quoted() {
        assert_eq!(name_part("DG1").unwrap(), "DG1");
        assert_eq!(name_part("_a9").unwrap(), "_a9");
        assert_eq!(name_part("DG-1").unwrap(), "'DG-1'");
        assert_eq!(name_part("1st").unwrap(), "'1st'");
        assert_eq!(name_part("it's").unwrap(), "'it\\'s'");
        assert!(matches!(
            name_part("Ω"),
            Err(VariablesError::Unrepresentable { ch: 'Ω', .. })
        ));
    }

    #[test]
    fn fnv_matches_published_vectors() {
        // FNV-1a test vectors (Fowler/Noll/Vo reference): "" and "a".
        assert_eq!(fnv1a_64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a_64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a_128(b""), 0x6c62272e07bb014262b821756295c58d);
        assert_eq!(fnv1a_128(b"a"), 0xd228cb696f1a8caf78912b704e4a8964);
    }

    #[test]
    fn units_have_consistent_exponents() {
        // V = W / A, Ohm = V / A, S = 1 / Ohm, H = Ohm s, F = s / Ohm.
        let sub = |a: BaseExponents, b: BaseExponents| {
            [a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3]]
        };
        let add = |a: BaseExponents, b: BaseExponents| {
            [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]]
        };
        assert_eq!(Unit::V.base(), sub(Unit::W.base(), Unit::A.base()));
        assert_eq!(Unit::Ohm.base(), sub(Unit::V.base(), Unit::A.base()));
        assert_eq!(Unit::S.base(), sub(Unit::One.base(), Unit::Ohm.base()));
        assert_eq!(Unit::H.base(), add(Unit::Ohm.base(), Unit::Second.base()));
        assert_eq!(Unit::F.base(), sub(Unit::Second.base(), Unit::Ohm.base()));
        assert_eq!(
            Unit::VoltSecond.base(),
            add(Unit::V.base(), Unit::Second.base())
        );
    }
}
