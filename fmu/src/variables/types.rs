//! The vocabulary of the variable table: FMI base types, causality, variability and
//! `initial`, the interface's units with their SI exponents, start values (and the one
//! text form of a Real, [`format_real`]), the layer switches, the [`Slot`] a variable is
//! bound to in the instance, one [`Variable`], and the items of `control.mode`.
//!
//! May use: std only.

use std::fmt;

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
