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

use crate::design::limits::{AW_EXIT_FRACTION, TRACKING_TAU_MAX, TRACKING_TAU_MIN};
use crate::design::Design;
use std::fmt;

mod comm;

/// FMI base type of a variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VarType {
    Real,
    Integer,
    Boolean,
    String,
}

impl VarType {
    pub fn as_str(self) -> &'static str {
        match self {
            VarType::Real => "Real",
            VarType::Integer => "Integer",
            VarType::Boolean => "Boolean",
            VarType::String => "String",
        }
    }
}

/// FMI 2.0 `causality`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Causality {
    Parameter,
    CalculatedParameter,
    Input,
    Output,
    Local,
}

impl Causality {
    pub fn as_str(self) -> &'static str {
        match self {
            Causality::Parameter => "parameter",
            Causality::CalculatedParameter => "calculatedParameter",
            Causality::Input => "input",
            Causality::Output => "output",
            Causality::Local => "local",
        }
    }
}

/// FMI 2.0 `variability`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Variability {
    Fixed,
    Tunable,
    Discrete,
    Continuous,
}

impl Variability {
    pub fn as_str(self) -> &'static str {
        match self {
            Variability::Fixed => "fixed",
            Variability::Tunable => "tunable",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        }
    }
}

/// FMI 2.0 `initial` (absent for inputs, as the standard requires).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Initial {
    Exact,
    Calculated,
}

impl Initial {
    pub fn as_str(self) -> &'static str {
        match self {
            Initial::Exact => "exact",
            Initial::Calculated => "calculated",
        }
    }
}

/// The units of the interface with their SI base-unit exponents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Unit {
    V,
    A,
    S,
    W,
    Ohm,
    H,
    F,
    Second,
    One,
    /// 1/s (the integral gain kI, V/(V·s)).
    PerSecond,
    /// V·s (the PI integrator state ∫(V − V_r) dt).
    VoltSecond,
}

/// Exponents of the SI base units `(kg, m, s, A)` (K, mol, cd are never used).
pub type BaseExponents = [i8; 4];

impl Unit {
    /// Every unit, in the order `UnitDefinitions` lists them.
    pub const ALL: [Unit; 11] = [
        Unit::V,
        Unit::A,
        Unit::S,
        Unit::W,
        Unit::Ohm,
        Unit::H,
        Unit::F,
        Unit::Second,
        Unit::One,
        Unit::PerSecond,
        Unit::VoltSecond,
    ];

    /// The unit's name in `modelDescription.xml`.
    pub fn name(self) -> &'static str {
        match self {
            Unit::V => "V",
            Unit::A => "A",
            Unit::S => "S",
            Unit::W => "W",
            Unit::Ohm => "Ohm",
            Unit::H => "H",
            Unit::F => "F",
            Unit::Second => "s",
            Unit::One => "1",
            Unit::PerSecond => "1/s",
            Unit::VoltSecond => "V.s",
        }
    }

    /// SI exponents `(kg, m, s, A)`: V = kg·m²·s⁻³·A⁻¹, S = Ω⁻¹, W = kg·m²·s⁻³,
    /// Ω = kg·m²·s⁻³·A⁻², H = kg·m²·s⁻²·A⁻², F = kg⁻¹·m⁻²·s⁴·A².
    pub fn base(self) -> BaseExponents {
        match self {
            Unit::V => [1, 2, -3, -1],
            Unit::A => [0, 0, 0, 1],
            Unit::S => [-1, -2, 3, 2],
            Unit::W => [1, 2, -3, 0],
            Unit::Ohm => [1, 2, -3, -2],
            Unit::H => [1, 2, -2, -2],
            Unit::F => [-1, -2, 4, 2],
            Unit::Second => [0, 0, 1, 0],
            Unit::One => [0, 0, 0, 0],
            Unit::PerSecond => [0, 0, -1, 0],
            Unit::VoltSecond => [1, 2, -2, -1],
        }
    }
}

/// A start value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Start {
    Real(f64),
    Integer(i32),
    Boolean(bool),
}

impl fmt::Display for Start {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Start::Real(x) => write!(f, "{}", format_real(*x)),
            Start::Integer(i) => write!(f, "{i}"),
            Start::Boolean(b) => write!(f, "{b}"),
        }
    }
}

/// A Real as modelDescription.xml and the GUID write it: shortest text that reads back to
/// the same bits (Rust's `Display`, or exponent form for very small/large magnitudes).
pub fn format_real(x: f64) -> String {
    if x != 0.0 && (x.abs() < 1e-4 || x.abs() >= 1e15) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// The layer switches (Boolean inputs `layers.*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Layer {
    SteadyState,
    Local,
    Distributed,
    Secondary,
}

/// What a variable is bound to in the instance. Indices are DG indices `i`, `j` or line
/// indices `l` of the microgrid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Slot {
    // Inputs.
    LoadY(usize),
    LoadI(usize),
    LoadP(usize),
    Wv(usize),
    Wc(usize),
    WLine(usize),
    Layer(Layer),
    /// `comm.<a>.<b>.up`: link k of the design's `secondary.links` carries values.
    LinkUp(usize),
    // Outputs.
    V(usize),
    It(usize),
    Ipu(usize),
    U(usize),
    ILine(usize),
    VAvg,
    IpuSpread,
    /// Which converter limit binds (Integer output `<DG>.limit`).
    Limit(usize),
    // Parameters.
    VRef(usize),
    Kp(usize),
    Ki(usize),
    Kc(usize),
    /// k_ij: DG i listens to DG j.
    K(usize, usize),
    Is,
    Mode,
    CplVth,
    V0(usize),
    It0(usize),
    I0(usize),
    /// `limits.enabled`: converter limits on (Boolean parameter).
    LimitsEnabled,
    /// Converter input voltage v_in,i.
    VIn(usize),
    /// Converter current limit i_max,i.
    IMax(usize),
    /// The anti-windup's tracking time constant T_aw,i.
    TAw(usize),
    /// `init.steady_state`: start in the steady state (true) or from V0, I_t0, I0.
    SteadyStart,
    /// `comm.period`: the sharing layer's sampling period (s).
    CommPeriod,
    /// `comm.delay`: the sharing layer's exchange delay (s).
    CommDelay,
    /// `envelope.inside`: the load inputs lie in the design's certified envelope.
    EnvelopeInside,
    /// Plant data: converter resistance, inductance, filter capacitance of DG i.
    Rt(usize),
    Lt(usize),
    Ct(usize),
    /// Plant data: resistance and inductance of line l.
    LineR(usize),
    LineL(usize),
    // Calculated parameters and locals.
    /// u_iS = V_ri + R_ti I_rated,i I_s.
    US(usize),
    /// The PI integrator state v_i.
    Integrator(usize),
    /// The secondary sharing layer's reference shift z_i.
    SecondaryShift(usize),
    /// ŷ_i: DG i's per-unit current as its neighbours hold it (the exchange).
    HeldCurrent(usize),
    /// The droop baseline's common secondary voltage shift δ.
    DroopShift,
}

/// One scalar variable.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub value_reference: u32,
    pub var_type: VarType,
    pub causality: Causality,
    pub variability: Variability,
    pub initial: Option<Initial>,
    pub unit: Option<Unit>,
    pub start: Option<Start>,
    /// Declared lower bound (`min`), also enforced by the setter.
    pub min: Option<f64>,
    /// Declared upper bound (`max`), also enforced by the setter.
    pub max: Option<f64>,
    pub description: String,
    pub slot: Slot,
}

impl Variable {
    /// May the importer set this variable at all (FMI 2.0: inputs and parameters)?
    pub fn is_settable(&self) -> bool {
        matches!(self.causality, Causality::Input | Causality::Parameter)
    }
}

/// The values of the Integer parameter `control.mode`: (name, value, description). An
/// Integer, not an Enumeration: libcosim and Ecos cannot set Enumerations.
pub const CONTROL_MODE_ITEMS: [(&str, i32, &str); 2] = [
    (
        "dissipativity",
        1,
        "the paper's controller u = u_S + u_L + u_G",
    ),
    (
        "droop",
        2,
        "the droop baseline with secondary average-voltage restoration",
    ),
];

/// Why the table cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VariablesError {
    #[error("id {id:?} cannot be written as an FMI structured name (character {ch:?} is not allowed even in a quoted name)")]
    Unrepresentable { id: String, ch: char },
    #[error("two variables are both called {name:?}")]
    Duplicate { name: String },
}

/// An id as one part of a structured name: itself if it is an FMI identifier, else a
/// quoted `Q-name` with `'`, `"`, `?` and `\` escaped.
pub fn name_part(id: &str) -> Result<String, VariablesError> {
    let mut chars = id.chars();
    let is_identifier = matches!(chars.next(), Some(c) if c == '_' || c.is_ascii_alphabetic())
        && chars.all(|c| c == '_' || c.is_ascii_alphanumeric());
    if is_identifier {
        return Ok(id.to_string());
    }
    const Q_PUNCT: &str = "!#$%&()*+,-./:;<>=?@[]^{}|~ ";
    let mut quoted = String::with_capacity(id.len() + 2);
    quoted.push('\'');
    for ch in id.chars() {
        match ch {
            '\'' | '"' | '?' | '\\' => {
                quoted.push('\\');
                quoted.push(ch);
            }
            c if c == '_' || c.is_ascii_alphanumeric() || Q_PUNCT.contains(c) => quoted.push(c),
            c => {
                return Err(VariablesError::Unrepresentable {
                    id: id.to_string(),
                    ch: c,
                })
            }
        }
    }
    quoted.push('\'');
    Ok(quoted)
}

/// The variable table of one design.
#[derive(Debug, Clone, PartialEq)]
pub struct VariableTable {
    variables: Vec<Variable>,
}

/// Builder state: pushes variables with consecutive value references.
struct Builder {
    variables: Vec<Variable>,
}

/// What every variable needs besides its name, slot and description.
#[derive(Clone, Copy)]
struct Shape {
    var_type: VarType,
    causality: Causality,
    variability: Variability,
    initial: Option<Initial>,
}

const INPUT_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Input,
    variability: Variability::Continuous,
    initial: None,
};
const INPUT_BOOLEAN: Shape = Shape {
    var_type: VarType::Boolean,
    causality: Causality::Input,
    variability: Variability::Discrete,
    initial: None,
};
const OUTPUT_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Output,
    variability: Variability::Continuous,
    initial: Some(Initial::Calculated),
};
const OUTPUT_INTEGER: Shape = Shape {
    var_type: VarType::Integer,
    causality: Causality::Output,
    variability: Variability::Discrete,
    initial: Some(Initial::Calculated),
};
const OUTPUT_BOOLEAN: Shape = Shape {
    var_type: VarType::Boolean,
    causality: Causality::Output,
    variability: Variability::Discrete,
    initial: Some(Initial::Calculated),
};
const FIXED_BOOLEAN: Shape = Shape {
    var_type: VarType::Boolean,
    causality: Causality::Parameter,
    variability: Variability::Fixed,
    initial: Some(Initial::Exact),
};
const TUNABLE_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Parameter,
    variability: Variability::Tunable,
    initial: Some(Initial::Exact),
};
const FIXED_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Parameter,
    variability: Variability::Fixed,
    initial: Some(Initial::Exact),
};
const CALCULATED_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::CalculatedParameter,
    variability: Variability::Tunable,
    initial: Some(Initial::Calculated),
};
const LOCAL_REAL: Shape = Shape {
    var_type: VarType::Real,
    causality: Causality::Local,
    variability: Variability::Continuous,
    initial: Some(Initial::Calculated),
};

impl Builder {
    #[allow(clippy::too_many_arguments)]
    fn push(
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
    fn max_of_last(&mut self, max: f64) {
        if let Some(v) = self.variables.last_mut() {
            v.max = Some(max);
        }
    }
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
        let real = |x: f64| Some(Start::Real(x));
        let t_aw = design.anti_windup_tracking();

        // Inputs.
        for (i, d) in m.dgs.iter().enumerate() {
            let id = &d.id;
            b.push(
                format!("{}.load.Y", dg[i]),
                INPUT_REAL,
                Some(Unit::S),
                real(d.load.conductance()),
                None,
                format!("constant-impedance load conductance Y_L of {id} (a negative value is set to 0 with a warning)"),
                Slot::LoadY(i),
            );
            b.push(
                format!("{}.load.I", dg[i]),
                INPUT_REAL,
                Some(Unit::A),
                real(d.load.i),
                None,
                format!(
                    "constant-current load of {id} (negative = a current injected into the bus)"
                ),
                Slot::LoadI(i),
            );
            b.push(
                format!("{}.load.P", dg[i]),
                INPUT_REAL,
                Some(Unit::W),
                real(d.load.p),
                None,
                format!("constant-power load of {id} (simulated exactly, nonlinear; negative = a constant-power source)"),
                Slot::LoadP(i),
            );
            b.push(
                format!("{}.w_v", dg[i]),
                INPUT_REAL,
                Some(Unit::A),
                real(0.0),
                None,
                format!("disturbance current into the filter capacitor of {id} (w_v)"),
                Slot::Wv(i),
            );
            b.push(
                format!("{}.w_c", dg[i]),
                INPUT_REAL,
                Some(Unit::V),
                real(0.0),
                None,
                format!("disturbance voltage in the converter loop of {id} (w_c)"),
                Slot::Wc(i),
            );
        }
        for (l, ln) in m.lines.iter().enumerate() {
            b.push(
                format!("{}.w", line[l]),
                INPUT_REAL,
                Some(Unit::V),
                real(0.0),
                None,
                format!("disturbance voltage of line {} (w̄)", ln.id),
                Slot::WLine(l),
            );
        }
        let defaults = crate::model::Inputs::from_design(design).layers;
        for (name, layer, start, what) in [
            (
                "layers.steady_state",
                Layer::SteadyState,
                defaults.steady_state,
                "steady-state input u_S on/off for all DGs",
            ),
            (
                "layers.local",
                Layer::Local,
                defaults.local,
                "local PI layer on/off (its integrator holds while off)",
            ),
            (
                "layers.distributed",
                Layer::Distributed,
                defaults.distributed,
                "distributed consensus layer on/off",
            ),
            (
                "layers.secondary",
                Layer::Secondary,
                defaults.secondary,
                "secondary sharing restoration on/off (off = the paper's controller); starts on when the design carries a secondary block whose certificate holds",
            ),
        ] {
            b.push(
                name.to_string(),
                INPUT_BOOLEAN,
                None,
                Some(Start::Boolean(start)),
                None,
                what.to_string(),
                Slot::Layer(layer),
            );
        }
        comm::push_link_inputs(&mut b, design, &dg);

        // Outputs.
        for (i, d) in m.dgs.iter().enumerate() {
            let id = &d.id;
            for (suffix, unit, what, slot) in [
                ("V", Unit::V, "PCC voltage", Slot::V(i)),
                ("I_t", Unit::A, "converter current", Slot::It(i)),
                (
                    "I_pu",
                    Unit::One,
                    "per-unit converter current I_t / I_rated",
                    Slot::Ipu(i),
                ),
                (
                    "u",
                    Unit::V,
                    "converter voltage u = V_t (after the limits)",
                    Slot::U(i),
                ),
            ] {
                b.push(
                    format!("{}.{suffix}", dg[i]),
                    OUTPUT_REAL,
                    Some(unit),
                    None,
                    None,
                    format!("{what} of {id}"),
                    slot,
                );
            }
            b.push(
                format!("{}.limit", dg[i]),
                OUTPUT_INTEGER,
                None,
                None,
                None,
                format!(
                    "converter limit of {id}: 0 free, 1 voltage command saturated at 0 or v_in, 2 current-limited"
                ),
                Slot::Limit(i),
            );
        }
        for (l, ln) in m.lines.iter().enumerate() {
            b.push(
                format!("{}.I", line[l]),
                OUTPUT_REAL,
                Some(Unit::A),
                None,
                None,
                format!(
                    "current of line {} (positive from {} to {})",
                    ln.id, ln.from, ln.to
                ),
                Slot::ILine(l),
            );
        }
        b.push(
            "V_avg".into(),
            OUTPUT_REAL,
            Some(Unit::V),
            None,
            None,
            "mean of the DG voltages".into(),
            Slot::VAvg,
        );
        b.push(
            "I_pu_spread".into(),
            OUTPUT_REAL,
            Some(Unit::One),
            None,
            None,
            "max - min of the per-unit currents (0 = perfect sharing)".into(),
            Slot::IpuSpread,
        );
        b.push(
            "envelope.inside".into(),
            OUTPUT_BOOLEAN,
            None,
            None,
            None,
            "true while every DG's load inputs lie inside the design's certified load envelope (robust.certified_box, else robust.envelope: P >= 0, Y - P/v_min^2 >= g_lo, Y - P/v_max^2 <= g_hi; always true without a robust block); evaluated at exitInitializationMode and for the inputs held over each fmi2DoStep, crossings logged (logEnvelope)".into(),
            Slot::EnvelopeInside,
        );

        // Parameters.
        for (i, d) in m.dgs.iter().enumerate() {
            let id = &d.id;
            b.push(
                format!("{}.V_ref", dg[i]),
                TUNABLE_REAL,
                Some(Unit::V),
                real(design.equilibrium.v_ref[i]),
                Some(0.0),
                format!("reference voltage V_r of {id}"),
                Slot::VRef(i),
            );
            b.push(
                format!("{}.kP", dg[i]),
                TUNABLE_REAL,
                Some(Unit::One),
                real(design.local[i].kp),
                None,
                format!("local PI proportional gain of {id} (V/V)"),
                Slot::Kp(i),
            );
            b.push(
                format!("{}.kI", dg[i]),
                TUNABLE_REAL,
                Some(Unit::PerSecond),
                real(design.local[i].ki),
                None,
                format!("local PI integral gain of {id} (V/(V s))"),
                Slot::Ki(i),
            );
            b.push(
                format!("{}.kC", dg[i]),
                TUNABLE_REAL,
                Some(Unit::Ohm),
                real(design.local[i].kc.unwrap_or(0.0)),
                None,
                format!(
                    "current feedback of the local layer of {id}: kC (I_t - I_tE), I_tE = I_rated I_s (Ohm)"
                ),
                Slot::Kc(i),
            );
            for (j, other) in m.dgs.iter().enumerate() {
                let k = design.distributed.k[i][j];
                if i != j && k != 0.0 {
                    b.push(
                        format!("{}.k.{}", dg[i], dg[j]),
                        TUNABLE_REAL,
                        Some(Unit::V),
                        real(k),
                        None,
                        format!("consensus gain k_ij: {id} listens to {}", other.id),
                        Slot::K(i, j),
                    );
                }
            }
        }
        b.push(
            "I_s".into(),
            TUNABLE_REAL,
            Some(Unit::One),
            real(design.equilibrium.i_s),
            None,
            "sharing index I_s used in u_S".into(),
            Slot::Is,
        );
        let (first, last) = (CONTROL_MODE_ITEMS[0].1, CONTROL_MODE_ITEMS[1].1);
        b.push(
            "control.mode".into(),
            Shape {
                var_type: VarType::Integer,
                causality: Causality::Parameter,
                variability: Variability::Tunable,
                initial: Some(Initial::Exact),
            },
            None,
            Some(Start::Integer(first)),
            Some(f64::from(first)),
            format!(
                "control law: {}",
                CONTROL_MODE_ITEMS
                    .iter()
                    .map(|(name, value, what)| format!("{value} = {name} ({what})"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Slot::Mode,
        );
        b.max_of_last(f64::from(last));
        b.push(
            "cpl.V_th".into(),
            FIXED_REAL,
            Some(Unit::V),
            real(0.7 * m.v_nominal),
            Some(0.0),
            "below this voltage a constant-power load draws I = P V / V_th^2".into(),
            Slot::CplVth,
        );
        b.push(
            "limits.enabled".into(),
            FIXED_BOOLEAN,
            None,
            Some(Start::Boolean(true)),
            None,
            "converter limits on (false: ideal converters, the paper's model)".into(),
            Slot::LimitsEnabled,
        );
        for (i, d) in m.dgs.iter().enumerate() {
            b.push(
                format!("{}.v_in", dg[i]),
                FIXED_REAL,
                Some(Unit::V),
                real(m.v_in(i)),
                Some(0.0),
                format!("converter input voltage of {}: 0 <= u <= v_in (> 0)", d.id),
                Slot::VIn(i),
            );
            b.push(
                format!("{}.i_max", dg[i]),
                FIXED_REAL,
                Some(Unit::A),
                real(m.i_max(i)),
                Some(0.0),
                format!("converter current limit of {}: |I_t| <= i_max (> 0)", d.id),
                Slot::IMax(i),
            );
            b.push(
                format!("{}.T_aw", dg[i]),
                TUNABLE_REAL,
                Some(Unit::Second),
                real(t_aw[i]),
                Some(0.0),
                format!(
                    "anti-windup of {}: while a limit binds, the command excess e = c - u is fed back into the integrator, v' = V - V_r - e / (kI T_aw) (> 0; start: the design's limits.anti_windup, else {} |1 - kP| / |kI| within [{}, {}] s)",
                    d.id,
                    format_real(AW_EXIT_FRACTION),
                    format_real(TRACKING_TAU_MIN),
                    format_real(TRACKING_TAU_MAX)
                ),
                Slot::TAw(i),
            );
        }
        for (i, d) in m.dgs.iter().enumerate() {
            b.push(
                format!("{}.V0", dg[i]),
                FIXED_REAL,
                Some(Unit::V),
                real(0.0),
                None,
                format!(
                    "initial PCC voltage of {} (with init.steady_state = false)",
                    d.id
                ),
                Slot::V0(i),
            );
            b.push(
                format!("{}.I_t0", dg[i]),
                FIXED_REAL,
                Some(Unit::A),
                real(0.0),
                None,
                format!(
                    "initial converter current of {} (with init.steady_state = false)",
                    d.id
                ),
                Slot::It0(i),
            );
        }
        for (l, ln) in m.lines.iter().enumerate() {
            b.push(
                format!("{}.I0", line[l]),
                FIXED_REAL,
                Some(Unit::A),
                real(0.0),
                None,
                format!(
                    "initial current of line {} (with init.steady_state = false)",
                    ln.id
                ),
                Slot::I0(l),
            );
        }

        b.push(
            "init.steady_state".into(),
            Shape {
                var_type: VarType::Boolean,
                causality: Causality::Parameter,
                variability: Variability::Fixed,
                initial: Some(Initial::Exact),
            },
            None,
            Some(Start::Boolean(true)),
            None,
            "start in the steady state (DC operating point) of the inputs and parameters in effect when initialization ends, so that outputs are flat under constant inputs; false = start from V0, I_t0, I0 (integrators and shifts at 0)".into(),
            Slot::SteadyStart,
        );
        comm::push_timing(&mut b);
        let plant_note = "plant data, fixed: the simulated plant may differ from the design's model; the certificates cover the design's value";
        for (i, d) in m.dgs.iter().enumerate() {
            for (suffix, unit, value, what, slot) in [
                (
                    "R_t",
                    Unit::Ohm,
                    d.r_t,
                    "converter internal resistance",
                    Slot::Rt(i),
                ),
                ("L_t", Unit::H, d.l_t, "converter inductance", Slot::Lt(i)),
                ("C_t", Unit::F, d.c_t, "filter capacitance", Slot::Ct(i)),
            ] {
                b.push(
                    format!("{}.{suffix}", dg[i]),
                    FIXED_REAL,
                    Some(unit),
                    real(value),
                    Some(0.0),
                    format!("{what} of {} ({plant_note} {value}, > 0)", d.id),
                    slot,
                );
            }
        }
        for (l, ln) in m.lines.iter().enumerate() {
            for (suffix, unit, value, what, slot) in [
                ("R", Unit::Ohm, ln.r, "resistance", Slot::LineR(l)),
                ("L", Unit::H, ln.l, "inductance", Slot::LineL(l)),
            ] {
                b.push(
                    format!("{}.{suffix}", line[l]),
                    FIXED_REAL,
                    Some(unit),
                    real(value),
                    Some(0.0),
                    format!("{what} of line {} ({plant_note} {value}, > 0)", ln.id),
                    slot,
                );
            }
        }

        // Calculated parameters and locals.
        for (i, d) in m.dgs.iter().enumerate() {
            b.push(
                format!("{}.u_S", dg[i]),
                CALCULATED_REAL,
                Some(Unit::V),
                None,
                None,
                format!(
                    "steady-state input u_S = V_r + R_t I_rated I_s of {} (V_r without the secondary shift)",
                    d.id
                ),
                Slot::US(i),
            );
        }
        for (i, d) in m.dgs.iter().enumerate() {
            b.push(
                format!("{}.v", dg[i]),
                LOCAL_REAL,
                Some(Unit::VoltSecond),
                None,
                None,
                format!("PI integrator state of {} (integral of V - V_r)", d.id),
                Slot::Integrator(i),
            );
        }
        for (i, d) in m.dgs.iter().enumerate() {
            b.push(
                format!("{}.z", dg[i]),
                LOCAL_REAL,
                Some(Unit::V),
                None,
                None,
                format!("reference shift of {} by the secondary sharing layer", d.id),
                Slot::SecondaryShift(i),
            );
        }
        comm::push_held(&mut b, design, &dg);
        b.push(
            "droop.delta".into(),
            LOCAL_REAL,
            Some(Unit::V),
            None,
            None,
            "common voltage shift of the droop baseline's secondary restoration".into(),
            Slot::DroopShift,
        );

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

    /// The interface as text, one line per variable (what the GUID fingerprints).
    pub fn fingerprint_text(&self) -> String {
        let mut text = String::new();
        for v in &self.variables {
            text.push_str(&format!(
                "{}|{}|{}|{}|{}|{}|{}|{}|{}|{}\n",
                v.name,
                v.value_reference,
                v.var_type.as_str(),
                v.causality.as_str(),
                v.variability.as_str(),
                v.initial.map_or("", Initial::as_str),
                v.unit.map_or("", Unit::name),
                v.start.map(|s| s.to_string()).unwrap_or_default(),
                v.min.map(format_real).unwrap_or_default(),
                v.max.map(format_real).unwrap_or_default(),
            ));
        }
        text
    }
}

/// 128-bit FNV-1a (Fowler–Noll–Vo) of `bytes`.
pub fn fnv1a_128(bytes: &[u8]) -> u128 {
    const OFFSET: u128 = 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d;
    const PRIME: u128 = 0x0000_0000_0100_0000_0000_0000_0000_013b;
    bytes
        .iter()
        .fold(OFFSET, |h, &b| (h ^ u128::from(b)).wrapping_mul(PRIME))
}

/// 64-bit FNV-1a of `bytes` (the checksum of serialized FMU states).
pub fn fnv1a_64(bytes: &[u8]) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    bytes
        .iter()
        .fold(OFFSET, |h, &b| (h ^ u64::from(b)).wrapping_mul(PRIME))
}

/// The GUID of an FMU built from `design`: FNV-1a-128 of the interface version, the
/// variable table and the design's canonical JSON, written as a UUID (version nibble 8,
/// "custom", RFC 9562; variant 10).
pub fn guid(table: &VariableTable, design: &Design) -> String {
    let mut text = format!("dcmg-fmu {} interface\n", env!("CARGO_PKG_VERSION"));
    text.push_str(&table.fingerprint_text());
    text.push_str("design\n");
    text.push_str(&design.to_json_pretty());
    let h = fnv1a_128(text.as_bytes());
    let h = (h & !(0xf_u128 << 76)) | (0x8_u128 << 76);
    let h = (h & !(0x3_u128 << 62)) | (0x2_u128 << 62);
    let hex = format!("{h:032x}");
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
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
