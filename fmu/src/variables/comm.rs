//! The variables of the sharing layer's communication network (FMU-INTERFACE.md): the
//! Boolean inputs `comm.<DGa>.<DGb>.up`, one per link of the design's `secondary.links` (a,
//! b in the file's order; none without a `secondary` block), the fixed parameters
//! `comm.period` and `comm.delay`, and the locals `<DG>.y_hat` (the exchange of
//! `crate::model::exchange`).
//!
//! May use: the parent's builder and shapes, [`crate::design`].

use super::builder::{Builder, Shape, FIXED_REAL, INPUT_BOOLEAN, LOCAL_REAL};
use super::{Slot, Start, Unit};
use crate::design::Design;

/// `comm.<a>.<b>.up` for every link of the design's `secondary` block (`dg`: the DGs'
/// name parts).
pub(super) fn push_link_inputs(b: &mut Builder, design: &Design, dg: &[String]) {
    let Some(block) = &design.secondary else {
        return;
    };
    let m = &design.microgrid;
    for (k, link) in block.links.iter().enumerate() {
        let (Some(i), Some(j)) = (m.dg_index(&link.a), m.dg_index(&link.b)) else {
            continue; // the design's checks refuse such a link
        };
        b.push(
            format!("comm.{}.{}.up", dg[i], dg[j]),
            INPUT_BOOLEAN,
            None,
            Some(Start::Boolean(true)),
            None,
            format!(
                "communication link {}-{} of the secondary sharing layer (secondary.links[{k}]) up; false: it carries nothing in either direction, the layer runs on the links still up",
                link.a, link.b
            ),
            Slot::LinkUp(k),
        );
    }
}

/// `comm.period` and `comm.delay`.
pub(super) fn push_timing(b: &mut Builder) {
    const TIMING: Shape = FIXED_REAL;
    b.push(
        "comm.period".into(),
        TIMING,
        Some(Unit::Second),
        Some(Start::Real(0.0)),
        Some(0.0),
        "sampling period of the sharing layer's exchange (0 = continuous): each neighbour's per-unit current is sampled every comm.period from the start time and held until the next arrives; a DG's own enters continuously".into(),
        Slot::CommPeriod,
    );
    b.push(
        "comm.delay".into(),
        TIMING,
        Some(Unit::Second),
        Some(Start::Real(0.0)),
        Some(0.0),
        "delay of the sharing layer's exchange (0 = none): a sample arrives comm.delay after it is taken; with comm.period = 0 a continuous pure delay".into(),
        Slot::CommDelay,
    );
}

/// `<DG>.y_hat` per DG.
pub(super) fn push_held(b: &mut Builder, design: &Design, dg: &[String]) {
    for (i, d) in design.microgrid.dgs.iter().enumerate() {
        b.push(
            format!("{}.y_hat", dg[i]),
            LOCAL_REAL,
            Some(Unit::One),
            None,
            None,
            format!(
                "per-unit current of {} as its neighbours hold it (the sharing layer's exchange; = I_pu with the continuous exchange)",
                d.id
            ),
            Slot::HeldCurrent(i),
        );
    }
}
