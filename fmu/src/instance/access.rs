//! Reading and writing the model's variables by value reference: the one place where an FMI
//! get/set meets the model's fields.
//!
//! The value reference selects a [`Variable`] of the [`VariableTable`], the variable's
//! [`Slot`] selects the field. [`Kind`] is one FMI variable type (`Real`, `Integer`,
//! `Boolean`) as get/set transfer it, so that one generic `get` and one generic `set` serve
//! all three. A set call is checked completely (type, causality and variability for the
//! phase, finiteness, declared `min`) before any value changes, so a refused call leaves the
//! instance as it was.
//!
//! May use: the instance's [`Data`] and [`Instance`], [`super::phase`], [`super::error`],
//! `crate::model` (inputs, parameters, outputs), `crate::variables` (the table and slots).

use super::error::FmiError;
use super::phase::{Function, Phase};
use super::{Data, Instance};
use crate::model::{ControlMode, Layers, Outputs, State};
use crate::variables::{
    format_real, Causality, Layer, Slot, VarType, Variability, Variable, CONTROL_MODE_ITEMS,
};
use std::fmt;

/// A value of `fmi2GetBoolean`/`fmi2SetBoolean` (C `int`).
pub type CBool = i32;

/// A value to store, checked against its variable before anything changes.
pub enum NewValue {
    Real(f64),
    Int(i32),
    Bool(bool),
}

/// One FMI variable type as `fmi2Get*`/`fmi2Set*` transfer it.
pub trait Kind {
    /// The value as the C API passes it.
    type Value: Copy + fmt::Debug;
    /// The declared type of the variables it reaches.
    const TYPE: VarType;
    /// The getter and the setter.
    const GET: Function;
    const SET: Function;
    /// The value of the variable in `slot` (`now`: computed for the slots that need it).
    fn read(instance: &Instance, slot: Slot, now: &Option<Now>) -> Self::Value;
    /// The value to check and store.
    fn new_value(value: Self::Value) -> NewValue;
}

/// The three kinds: `name: value type, declared type, getter, setter, read, store`.
macro_rules! kinds {
    ($($(#[$doc:meta])* $name:ident: $value:ty, $ty:ident, $get:ident, $set:ident,
       |$i:ident, $slot:ident, $out:ident| $read:expr, |$v:ident| $new:expr;)*) => {$(
        $(#[$doc])*
        #[derive(Debug)]
        pub enum $name {}

        impl Kind for $name {
            type Value = $value;
            const TYPE: VarType = VarType::$ty;
            const GET: Function = Function::$get;
            const SET: Function = Function::$set;
            fn read($i: &Instance, $slot: Slot, $out: &Option<Now>) -> $value {
                $read
            }
            fn new_value($v: $value) -> NewValue {
                $new
            }
        }
    )*};
}

kinds! {
    /// `fmi2Real` variables.
    Real: f64, Real, GetReal, SetReal, |i, slot, out| i.read_real(slot, out), |v| NewValue::Real(v);
    /// `fmi2Integer` variables (`control.mode`, the `<DG>.limit` outputs).
    Integer: i32, Integer, GetInteger, SetInteger, |i, slot, out| i.read_integer(slot, out),
        |v| NewValue::Int(v);
    /// `fmi2Boolean` variables (the layer switches; any non-zero value sets true).
    Boolean: CBool, Boolean, GetBoolean, SetBoolean, |i, slot, _out| i.read_boolean(slot),
        |v| NewValue::Bool(v != 0);
}

/// The continuous state and the outputs at the instant of a get, computed once per call
/// (before initialization ends, the state is the start state: a steady-state solve).
pub struct Now {
    state: State,
    outputs: Outputs,
}

/// Does reading `slot` need [`Now`]?
fn needs_now(slot: Slot) -> bool {
    matches!(
        slot,
        Slot::V(_)
            | Slot::It(_)
            | Slot::Ipu(_)
            | Slot::U(_)
            | Slot::ILine(_)
            | Slot::VAvg
            | Slot::IpuSpread
            | Slot::Integrator(_)
            | Slot::SecondaryShift(_)
            | Slot::DroopShift
            | Slot::Limit(_)
            | Slot::HeldCurrent(_)
    )
}

/// The value of `control.mode` for a mode.
pub(super) fn mode_value(mode: ControlMode) -> i32 {
    match mode {
        ControlMode::Dissipativity => CONTROL_MODE_ITEMS[0].1,
        ControlMode::Droop => CONTROL_MODE_ITEMS[1].1,
    }
}

/// The mode of a `control.mode` value (checked against the items before).
pub(super) fn mode_from_value(v: i32) -> ControlMode {
    if v == CONTROL_MODE_ITEMS[1].1 {
        ControlMode::Droop
    } else {
        ControlMode::Dissipativity
    }
}

impl Instance {
    /// `fmi2GetReal`, `fmi2GetInteger`, `fmi2GetBoolean`: `values[k]` = the variable of
    /// `vrs[k]`.
    pub fn get<K: Kind>(&mut self, vrs: &[u32], values: &mut [K::Value]) -> Result<(), FmiError> {
        self.check_phase(K::GET)?;
        let wants_now = vrs
            .iter()
            .any(|vr| self.table.get(*vr).is_some_and(|v| needs_now(v.slot)));
        let now = wants_now.then(|| self.now());
        for (vr, value) in vrs.iter().zip(values.iter_mut()) {
            let slot = self.lookup(K::GET, *vr, K::TYPE)?.slot;
            *value = K::read(self, slot, &now);
        }
        Ok(())
    }

    /// `fmi2SetReal`, `fmi2SetInteger`, `fmi2SetBoolean`: every value is checked, then they
    /// are all stored (all or nothing). A negative `<DG>.load.Y` is stored as 0 with
    /// fmi2Warning, logged once each time the input goes negative. The held step survives
    /// a call that changes no stored value (an importer that sets every input every step).
    pub fn set<K: Kind>(&mut self, vrs: &[u32], values: &[K::Value]) -> Result<(), FmiError> {
        self.check_phase(K::SET)?;
        let mut checked = Vec::with_capacity(vrs.len());
        for (vr, value) in vrs.iter().zip(values) {
            let var = self.lookup(K::SET, *vr, K::TYPE)?;
            let value = K::new_value(*value);
            self.check_settable(K::SET, var)?;
            check_value(var, &value)?;
            self.check_converter_limit(var, &value)?;
            checked.push((var.slot, value));
        }
        let mut changed = false;
        for (slot, value) in checked {
            let value = match (slot, value) {
                (Slot::LoadY(i), NewValue::Real(y)) => NewValue::Real(self.conductance(i, y)),
                (_, value) => value,
            };
            changed |= store(&mut self.data, slot, value);
        }
        if changed {
            self.held = false;
        }
        Ok(())
    }

    /// The conductance stored for a `load.Y` of `y` (S) set on DG i: `y`, or 0 with a warning
    /// when `y` is negative (a negative conductance would be a source that grows with the
    /// voltage; injections are negative `load.I` or `load.P`).
    fn conductance(&mut self, i: usize, y: f64) -> f64 {
        let negative = y < 0.0;
        let first = negative && !self.data.negative_y[i];
        self.data.negative_y[i] = negative;
        if !negative {
            return y;
        }
        let name = self
            .table
            .by_slot(Slot::LoadY(i))
            .map_or_else(|| format!("load.Y of DG {i}"), |v| v.name.clone());
        self.warn(first, || {
            format!(
                "{name} = {} S is negative: set to 0 (logged once until it is >= 0 again; \
                 an injection is a negative load.I or load.P)",
                format_real(y)
            )
        });
        0.0
    }

    /// `fmi2GetString`: there are no String variables, so any reference is unknown.
    pub fn get_string(&mut self, vrs: &[u32]) -> Result<Vec<&'static str>, FmiError> {
        self.check_phase(Function::GetString)?;
        for vr in vrs {
            self.lookup(Function::GetString, *vr, VarType::String)?;
        }
        Ok(Vec::new())
    }

    /// `fmi2SetString`: there are no String variables.
    pub fn set_string(&mut self, vrs: &[u32]) -> Result<(), FmiError> {
        self.check_phase(Function::SetString)?;
        for vr in vrs {
            self.lookup(Function::SetString, *vr, VarType::String)?;
        }
        Ok(())
    }

    /// The variable of `vr`, if its type is `requested`.
    fn lookup(
        &self,
        function: Function,
        vr: u32,
        requested: VarType,
    ) -> Result<&Variable, FmiError> {
        let var = self.table.get(vr).ok_or(FmiError::UnknownValueReference {
            function: function.name(),
            vr,
        })?;
        if var.var_type != requested {
            return Err(FmiError::WrongType {
                function: function.name(),
                vr,
                name: var.name.clone(),
                declared: var.var_type.as_str(),
                requested: requested.as_str(),
            });
        }
        Ok(var)
    }

    /// The continuous state and outputs now.
    fn now(&self) -> Now {
        let state = self.current_state();
        let outputs = self
            .sim
            .outputs(&state, &self.data.params, &self.data.inputs);
        Now { state, outputs }
    }

    fn read_real(&self, slot: Slot, now: &Option<Now>) -> f64 {
        let d = &self.data;
        if needs_now(slot) && now.is_none() {
            return self.read_real(slot, &Some(self.now()));
        }
        let now = || {
            now.as_ref()
                .expect("computed above for the slots that need it")
        };
        let o = || &now().outputs;
        match slot {
            Slot::LoadY(i) => d.inputs.load_y[i],
            Slot::LoadI(i) => d.inputs.load_i[i],
            Slot::LoadP(i) => d.inputs.load_p[i],
            Slot::Wv(i) => d.inputs.w_v[i],
            Slot::Wc(i) => d.inputs.w_c[i],
            Slot::WLine(l) => d.inputs.w_line[l],
            Slot::V(i) => o().v[i],
            Slot::It(i) => o().i_t[i],
            Slot::Ipu(i) => o().i_pu[i],
            Slot::U(i) => o().u[i],
            Slot::ILine(l) => o().i_line[l],
            Slot::VAvg => o().v_avg,
            Slot::IpuSpread => o().i_pu_spread,
            Slot::VRef(i) => d.params.v_ref[i],
            Slot::Kp(i) => d.params.kp[i],
            Slot::Ki(i) => d.params.ki[i],
            Slot::Kc(i) => d.params.kc[i],
            Slot::K(i, j) => d.params.k[(i, j)],
            Slot::Is => d.params.i_s,
            Slot::CplVth => d.params.cpl_v_th,
            Slot::V0(i) => d.init.v0[i],
            Slot::It0(i) => d.init.it0[i],
            Slot::I0(l) => d.init.i0[l],
            Slot::VIn(i) => d.params.limits.v_in[i],
            Slot::IMax(i) => d.params.limits.i_max[i],
            Slot::TAw(i) => d.params.limits.t_aw[i],
            Slot::Rt(i) => d.params.plant.r_t[i],
            Slot::Lt(i) => d.params.plant.l_t[i],
            Slot::Ct(i) => d.params.plant.c_t[i],
            Slot::LineR(l) => d.params.plant.line_r[l],
            Slot::LineL(l) => d.params.plant.line_l[l],
            Slot::US(i) => {
                let dg = &self.design.microgrid.dgs[i];
                let i_rated = dg.p_rated / self.design.microgrid.v_nominal;
                d.params.v_ref[i] + dg.r_t * i_rated * d.params.i_s
            }
            Slot::Integrator(i) => now().state.v_int[i],
            Slot::SecondaryShift(i) => now().state.z[i],
            Slot::HeldCurrent(i) => d.inputs.y_hat.as_ref().map_or(o().i_pu[i], |v| v[i]),
            Slot::CommPeriod => d.params.exchange.period,
            Slot::CommDelay => d.params.exchange.delay,
            Slot::DroopShift => now().state.delta,
            Slot::Layer(_)
            | Slot::LinkUp(_)
            | Slot::Mode
            | Slot::Limit(_)
            | Slot::LimitsEnabled
            | Slot::SteadyStart
            | Slot::EnvelopeInside => f64::NAN,
        }
    }

    fn read_integer(&self, slot: Slot, now: &Option<Now>) -> i32 {
        match slot {
            Slot::Mode => mode_value(self.data.params.mode),
            Slot::Limit(i) => match now {
                Some(n) => n.outputs.limit[i],
                None => self.now().outputs.limit[i],
            },
            _ => 0,
        }
    }

    fn read_boolean(&self, slot: Slot) -> CBool {
        let layers = self.data.inputs.layers;
        CBool::from(match slot {
            Slot::Layer(Layer::SteadyState) => layers.steady_state,
            Slot::Layer(Layer::Local) => layers.local,
            Slot::Layer(Layer::Distributed) => layers.distributed,
            Slot::Layer(Layer::Secondary) => layers.secondary,
            Slot::LinkUp(k) => self.data.inputs.links_up.get(k).copied().unwrap_or(true),
            Slot::LimitsEnabled => self.data.params.limits.enabled,
            Slot::SteadyStart => self.data.init.steady_state,
            Slot::EnvelopeInside => match self.data.phase {
                Phase::Instantiated | Phase::InitializationMode => self.envelope_inside_now(),
                _ => self.data.envelope_inside,
            },
            _ => false,
        })
    }

    /// May `var` be set in the current phase (FMI 2.0.4 Table 3/§4.2.4)?
    fn check_settable(&self, function: Function, var: &Variable) -> Result<(), FmiError> {
        let refuse = |reason: String| FmiError::NotSettable {
            function: function.name(),
            name: var.name.clone(),
            reason,
        };
        if !var.is_settable() {
            return Err(refuse(format!(
                "(causality {}: only inputs and parameters can be set)",
                var.causality.as_str()
            )));
        }
        if self.data.phase == Phase::StepComplete
            && var.causality == Causality::Parameter
            && var.variability == Variability::Fixed
        {
            return Err(refuse(
                "after fmi2ExitInitializationMode (variability fixed)".to_string(),
            ));
        }
        Ok(())
    }
}

impl Instance {
    /// A converter limit must leave room for the design's equilibrium (Theorem 1 refuses
    /// designs that need more): `<DG>.v_in ≥ u_iS`, `<DG>.i_max ≥ I_tiE`.
    fn check_converter_limit(&self, var: &Variable, value: &NewValue) -> Result<(), FmiError> {
        let eq = &self.design.equilibrium;
        let (needed, what) = match (var.slot, value) {
            (Slot::VIn(i), NewValue::Real(x)) if *x < eq.u_s[i] => (eq.u_s[i], "u_S"),
            (Slot::IMax(i), NewValue::Real(x)) if *x < eq.i_t[i] => (eq.i_t[i], "I_t"),
            _ => return Ok(()),
        };
        let NewValue::Real(x) = *value else {
            return Ok(());
        };
        Err(FmiError::BelowMin {
            name: format!(
                "{} (the design's equilibrium needs {what} = {needed})",
                var.name
            ),
            min: needed,
            value: x,
        })
    }
}

/// Is `value` acceptable for `var` (finite, within its `min` and `max`)?
fn check_value(var: &Variable, value: &NewValue) -> Result<(), FmiError> {
    match *value {
        NewValue::Real(x) => {
            if !x.is_finite() {
                return Err(FmiError::NonFinite {
                    name: var.name.clone(),
                    value: x,
                });
            }
            let positive = matches!(
                var.slot,
                Slot::VRef(_)
                    | Slot::CplVth
                    | Slot::Rt(_)
                    | Slot::Lt(_)
                    | Slot::Ct(_)
                    | Slot::LineR(_)
                    | Slot::LineL(_)
            );
            if positive && x <= 0.0 {
                return Err(FmiError::NotPositive {
                    name: var.name.clone(),
                    value: x,
                });
            }
            if let Some(min) = var.min {
                if x < min {
                    return Err(FmiError::BelowMin {
                        name: var.name.clone(),
                        min,
                        value: x,
                    });
                }
            }
            if matches!(var.slot, Slot::VIn(_) | Slot::IMax(_) | Slot::TAw(_)) && x <= 0.0 {
                return Err(FmiError::BelowMin {
                    name: format!("{} (strictly)", var.name),
                    min: 0.0,
                    value: x,
                });
            }
        }
        NewValue::Int(v) => {
            let x = f64::from(v);
            if var.min.is_some_and(|min| x < min) || var.max.is_some_and(|max| x > max) {
                let allowed = if var.slot == Slot::Mode {
                    CONTROL_MODE_ITEMS
                        .iter()
                        .map(|(n, v, _)| format!("{v} ({n})"))
                        .collect::<Vec<_>>()
                        .join(", ")
                } else {
                    format!("{:?} … {:?}", var.min, var.max)
                };
                return Err(FmiError::BadChoice {
                    name: var.name.clone(),
                    allowed,
                    value: v,
                });
            }
        }
        NewValue::Bool(_) => {}
    }
    Ok(())
}

/// Store a checked value in its slot; true if the stored value changed (bit for bit).
fn store(d: &mut Data, slot: Slot, value: NewValue) -> bool {
    match value {
        NewValue::Real(x) => real_slot(d, slot).is_some_and(|r| {
            let changed = r.to_bits() != x.to_bits();
            *r = x;
            changed
        }),
        NewValue::Int(v) if slot == Slot::Mode => {
            let mode = mode_from_value(v);
            let changed = d.params.mode != mode;
            d.params.mode = mode;
            changed
        }
        NewValue::Bool(b) => {
            let layers: &mut Layers = &mut d.inputs.layers;
            let target = match slot {
                Slot::LinkUp(k) => match d.inputs.links_up.get_mut(k) {
                    Some(up) => up,
                    None => return false,
                },
                Slot::Layer(Layer::SteadyState) => &mut layers.steady_state,
                Slot::Layer(Layer::Local) => &mut layers.local,
                Slot::Layer(Layer::Distributed) => &mut layers.distributed,
                Slot::Layer(Layer::Secondary) => &mut layers.secondary,
                Slot::SteadyStart => &mut d.init.steady_state,
                Slot::LimitsEnabled => &mut d.params.limits.enabled,
                // Unreachable: `lookup` refuses every other Boolean slot.
                _ => return false,
            };
            let changed = *target != b;
            *target = b;
            changed
        }
        // Unreachable: `lookup` refuses every other Integer slot.
        NewValue::Int(_) => false,
    }
}

/// The field of a settable Real slot (`None`: not a settable Real; `check_settable`
/// refuses those before anything is stored).
fn real_slot(d: &mut Data, slot: Slot) -> Option<&mut f64> {
    Some(match slot {
        Slot::LoadY(i) => &mut d.inputs.load_y[i],
        Slot::LoadI(i) => &mut d.inputs.load_i[i],
        Slot::LoadP(i) => &mut d.inputs.load_p[i],
        Slot::Wv(i) => &mut d.inputs.w_v[i],
        Slot::Wc(i) => &mut d.inputs.w_c[i],
        Slot::WLine(l) => &mut d.inputs.w_line[l],
        Slot::VRef(i) => &mut d.params.v_ref[i],
        Slot::Kp(i) => &mut d.params.kp[i],
        Slot::Ki(i) => &mut d.params.ki[i],
        Slot::Kc(i) => &mut d.params.kc[i],
        Slot::K(i, j) => &mut d.params.k[(i, j)],
        Slot::Is => &mut d.params.i_s,
        Slot::CplVth => &mut d.params.cpl_v_th,
        Slot::V0(i) => &mut d.init.v0[i],
        Slot::It0(i) => &mut d.init.it0[i],
        Slot::I0(l) => &mut d.init.i0[l],
        Slot::Rt(i) => &mut d.params.plant.r_t[i],
        Slot::Lt(i) => &mut d.params.plant.l_t[i],
        Slot::Ct(i) => &mut d.params.plant.c_t[i],
        Slot::LineR(l) => &mut d.params.plant.line_r[l],
        Slot::LineL(l) => &mut d.params.plant.line_l[l],
        Slot::VIn(i) => &mut d.params.limits.v_in[i],
        Slot::IMax(i) => &mut d.params.limits.i_max[i],
        Slot::TAw(i) => &mut d.params.limits.t_aw[i],
        Slot::CommPeriod => &mut d.params.exchange.period,
        Slot::CommDelay => &mut d.params.exchange.delay,
        _ => return None,
    })
}
