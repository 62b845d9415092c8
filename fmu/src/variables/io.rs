//! The table's inputs (loads, disturbances, the layer switches and, through
//! [`super::comm`], the links of the sharing network) and its outputs (voltages,
//! currents, limits, sharing spread, `envelope.inside`), in value-reference order.
//!
//! May use: the parent's builder and shapes, [`super::comm`], [`crate::design`],
//! [`crate::model::Inputs`] (the layers' start values).

use super::builder::{
    Builder, INPUT_BOOLEAN, INPUT_REAL, OUTPUT_BOOLEAN, OUTPUT_INTEGER, OUTPUT_REAL,
};
use super::comm;
use super::types::{Layer, Slot, Start, Unit};
use crate::design::Design;

/// The inputs: per DG its loads and disturbances, per line its disturbance, the layer
/// switches, then the links of the sharing network (`dg`, `line`: the name parts).
pub(super) fn push_inputs(b: &mut Builder, design: &Design, dg: &[String], line: &[String]) {
    let m = &design.microgrid;
    let real = |x: f64| Some(Start::Real(x));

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
            format!("constant-current load of {id} (negative = a current injected into the bus)"),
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
    comm::push_link_inputs(b, design, dg);
}

/// The outputs: per DG, per line, then the microgrid's (`dg`, `line`: the name parts).
pub(super) fn push_outputs(b: &mut Builder, design: &Design, dg: &[String], line: &[String]) {
    let m = &design.microgrid;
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
}
