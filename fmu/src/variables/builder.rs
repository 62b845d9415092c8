//! The table's builder: it pushes variables with consecutive value references (so that
//! references are dense and stable for a design), and the shapes (type, causality,
//! variability, initial) the sections of the table share.
//!
//! May use: the parent's [`super::types`].

use super::types::{Causality, Initial, Slot, Start, Unit, VarType, Variability, Variable};

/// Builder state: pushes variables with consecutive value references.
pub(super) struct Builder {
    pub(super) variables: Vec<Variable>,
}

/// What every variable needs besides its name, slot and description.
#[derive(Clone, Copy)]
pub(super) struct Shape {
    pub(super) var_type: VarType,
    pub(super) causality: Causality,
    pub(super) variability: Variability,
    pub(super) initial: Option<Initial>,
}

pub(super) const INPUT_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Input,
    variability: Variability::Continuous,
    initial: None,
};
pub(super) const INPUT_BOOLEAN: Shape = Shape {
    var_type: VarType::Boolean,
    causality: Causality::Input,
    variability: Variability::Discrete,
    initial: None,
};
pub(super) const OUTPUT_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Output,
    variability: Variability::Continuous,
    initial: Some(Initial::Calculated),
};
pub(super) const OUTPUT_INTEGER: Shape = Shape {
    var_type: VarType::Integer,
    causality: Causality::Output,
    variability: Variability::Discrete,
    initial: Some(Initial::Calculated),
};
pub(super) const OUTPUT_BOOLEAN: Shape = Shape {
    var_type: VarType::Boolean,
    causality: Causality::Output,
    variability: Variability::Discrete,
    initial: Some(Initial::Calculated),
};
pub(super) const FIXED_BOOLEAN: Shape = Shape {
    var_type: VarType::Boolean,
    causality: Causality::Parameter,
    variability: Variability::Fixed,
    initial: Some(Initial::Exact),
};
pub(super) const TUNABLE_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Parameter,
    variability: Variability::Tunable,
    initial: Some(Initial::Exact),
};
pub(super) const FIXED_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Parameter,
    variability: Variability::Fixed,
    initial: Some(Initial::Exact),
};
pub(super) const CALCULATED_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::CalculatedParameter,
    variability: Variability::Tunable,
    initial: Some(Initial::Calculated),
};
pub(super) const LOCAL_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Local,
    variability: Variability::Continuous,
    initial: Some(Initial::Calculated),
};

impl Builder {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn push(
        &mut self,
        name: String,
        shape: Shape,
        unit: Option<Unit>,
        start: Option<Start>,
        min: Option<f64>,
        description: String,
        slot: Slot,
    ) {
        let value_reference =
            u32::try_from(self.variables.len()).expect("fewer than 2^32 variables");
        self.variables.push(Variable {
            name,
            value_reference,
            var_type: shape.var_type,
            causality: shape.causality,
            variability: shape.variability,
            initial: shape.initial,
            unit,
            start,
            min,
            max: None,
            description,
            slot,
        });
    }

    /// Declare an upper bound (`max`) on the variable pushed last.
    pub(super) fn max_of_last(&mut self, max: f64) {
        if let Some(v) = self.variables.last_mut() {
            v.max = Some(max);
        }
    }
}
