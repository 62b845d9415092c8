//! The table's parameters (references and gains, `control.mode`, the CPL threshold, the
//! converter limits and anti-windup, initial values, `init.steady_state`, through
//! [`super::comm`] the exchange's timing, and the plant data), then its calculated
//! parameters and locals, in value-reference order.
//!
//! May use: the parent's builder and shapes, [`super::comm`], [`crate::design`] (with its
//! anti-windup constants).

use super::builder::{
    Builder, Shape, CALCULATED_REAL, FIXED_BOOLEAN, FIXED_REAL, LOCAL_REAL, TUNABLE_REAL,
};
use super::comm;
use super::types::{
    format_real, Causality, Initial, Slot, Start, Unit, VarType, Variability, CONTROL_MODE_ITEMS,
};
use crate::design::limits::{AW_EXIT_FRACTION, TRACKING_TAU_MAX, TRACKING_TAU_MIN};
use crate::design::Design;

/// The parameters, tunable and fixed (`dg`, `line`: the name parts).
pub(super) fn push_parameters(b: &mut Builder, design: &Design, dg: &[String], line: &[String]) {
    let m = &design.microgrid;
    let real = |x: f64| Some(Start::Real(x));
    let t_aw = design.anti_windup_tracking();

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
    comm::push_timing(b);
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
}

/// The calculated parameters `<DG>.u_S` and the locals: integrators `<DG>.v`, shifts
/// `<DG>.z`, held values `<DG>.y_hat`, the droop shift `droop.delta` (`dg`: the name parts).
pub(super) fn push_locals(b: &mut Builder, design: &Design, dg: &[String]) {
    let m = &design.microgrid;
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
    comm::push_held(b, design, dg);
    b.push(
        "droop.delta".into(),
        LOCAL_REAL,
        Some(Unit::V),
        None,
        None,
        "common voltage shift of the droop baseline's secondary restoration".into(),
        Slot::DroopShift,
    );
}
