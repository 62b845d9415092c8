//! The sharing layer's block of the design file (DESIGN-FORMAT.md `secondary`): the
//! chosen network, its gains, the continuous loop's certificate over the loads, one
//! certificate per lost link and the delay cover.
//!
//! Uses: the other `sharing` modules. Used by [`super::design`]. The fields beyond
//! DESIGN-FORMAT.md's are listed in docs/contract-extensions.md.

use super::envelope::{certify_envelope_with_fallback, EnvelopeCertificate};
use super::exchange::DelayCover;
use super::family::{abscissa, corner_points, primary_abscissa, Family};
use super::gains::Candidate;
use super::network::Network;
use super::search::{LoopCertificate, Loss, Requirements};
use super::vertex::{certify_box, eigenvalue_grid, BoxCertificate, BOXES, NOMINAL};
use crate::robust::LoadBox;
use dcmg_fmu::design::{Design, ScaleBox, ScaleBoxCertificate, SecondaryCertificate};
use nalgebra::DVector;
use serde_json::{json, Value};

/// The `secondary.certificate` block of a design without a `robust` block: the boxes of
/// [`BOXES`] widest first, then the nominal point alone ([`NOMINAL`], the requirement: the
/// primary loop of such a design is certified for its nominal loads only); `box` is the
/// first that holds.
pub fn scaling_certificate(
    d: &Design,
    fam: &Family,
    chosen: &Candidate,
    nominal: f64,
) -> SecondaryCertificate {
    let mut boxes = Vec::new();
    let mut certified = None;
    for &(ls, gs) in &BOXES {
        let c = certify_box(d, fam, chosen.k, chosen.k_p, ls, gs);
        let holds = c.holds;
        boxes.push(c);
        if holds {
            certified = boxes.last().cloned();
            break;
        }
    }
    // the requirement is the nominal point (the search's test, `search::certify_loop`);
    // the widest box that holds is recorded beyond it
    if certified.is_none() {
        let (ls, gs) = NOMINAL;
        let c = certify_box(d, fam, chosen.k, chosen.k_p, ls, gs);
        if c.holds {
            certified = Some(c.clone());
        }
        boxes.push(c);
    }
    let whole = certified.is_some();
    let (grid_max, grid_points) = eigenvalue_grid(d, fam, chosen.k, chosen.k_p);
    let box_block = |c: &BoxCertificate| ScaleBoxCertificate {
        load_scale: [c.load_scale.0, c.load_scale.1],
        gain_scale: [c.gain_scale.0, c.gain_scale.1],
        holds: c.holds,
        p_min_eig: finite(c.p_min_eig),
        lmi_min_eig: finite(c.lmi_min_eig),
        decay_rate: finite(c.decay_rate),
        solver_seconds: c.solver_seconds,
        status: c.status.clone(),
        extra: Default::default(),
    };
    SecondaryCertificate {
        method: Some("common quadratic Lyapunov matrix over the 4 vertices of a load-scale x gain-scale box (Clarabel LMI, Cholesky re-check), reduced by the conserved sum of z".into()),
        holds: whole,
        certified_box: certified.as_ref().map(box_block),
        tried: boxes.iter().map(box_block).collect(),
        max_real_eig: Some(nominal),
        grid_max_real_eig: Some(grid_max),
        grid_points: Some(grid_points as u64),
        grid_box: Some(ScaleBox {
            load_scale: [BOXES[0].0 .0, BOXES[0].0 .1],
            gain_scale: [BOXES[0].1 .0, BOXES[0].1 .1],
            extra: Default::default(),
        }),
        primary_max_real_eig: Some(primary_abscissa(d)),
        extra: Default::default(),
    }
}

/// A conductance box as JSON `{ "g_lo": […], "g_hi": […] }` (S).
fn box_json(b: &LoadBox) -> serde_json::Value {
    serde_json::json!({ "g_lo": b.g_lo, "g_hi": b.g_hi })
}

/// The `secondary.certificate` block of a design with a `robust` block (module
/// documentation; the fields beyond DESIGN-FORMAT.md's are in docs/contract-extensions.md).
pub fn envelope_certificate(
    d: &Design,
    fam: &Family,
    chosen: &Candidate,
    nominal: f64,
    lbox: &LoadBox,
    source: &str,
) -> SecondaryCertificate {
    let (k, k_p) = (chosen.k, chosen.k_p);
    let (tried, recorded) = certify_envelope_with_fallback(fam, lbox, k, k_p);
    let rec = recorded.map(|i| &tried[i]);
    let whole = rec.is_some_and(|c| c.fraction >= 1.0);
    let attempt = |c: &EnvelopeCertificate| {
        let mut extra = serde_json::Map::new();
        extra.insert("fraction".into(), c.fraction.into());
        extra.insert("envelope".into(), box_json(&c.lbox));
        extra.insert("d".into(), serde_json::json!(c.d));
        extra.insert(
            "sampled_norm".into(),
            serde_json::json!(finite(c.sampled_norm)),
        );
        ScaleBoxCertificate {
            load_scale: [1.0, 1.0],
            gain_scale: [c.gain_scale.0, c.gain_scale.1],
            holds: c.holds,
            p_min_eig: c.check.and_then(|x| finite(x.p_min_eig)),
            lmi_min_eig: c.check.and_then(|x| finite(x.lmi_min_eig)),
            decay_rate: None,
            solver_seconds: 0.0,
            status: c.status.clone(),
            extra,
        }
    };
    // the a-posteriori check: corners of the recorded (or the whole) box × the interval's ends
    let (check_box, ends) = match rec {
        Some(c) => (c.lbox.clone(), c.gain_scale),
        None => (lbox.clone(), (1.0, 1.0)),
    };
    let mut pts = corner_points(&check_box);
    pts.push(DVector::from_column_slice(&check_box.g_nominal));
    let thetas = if ends.0 == ends.1 {
        vec![ends.0]
    } else {
        vec![ends.0, ends.1]
    };
    let grid: Vec<(DVector<f64>, f64)> = pts
        .iter()
        .flat_map(|g| thetas.iter().map(move |&t| (g.clone(), t)))
        .collect();
    let grid_max = crate::par::map(&grid, |(g, t)| abscissa(&fam.at(g, t * k, t * k_p)))
        .into_iter()
        .fold(f64::NEG_INFINITY, |w, x| {
            if x.is_nan() {
                f64::INFINITY
            } else {
                w.max(x)
            }
        });
    let mut extra = serde_json::Map::new();
    let mut env = box_json(lbox);
    env["source"] = source.into();
    extra.insert("envelope".into(), env);
    extra.insert("fraction".into(), rec.map_or(0.0, |c| c.fraction).into());
    if let Some(c) = rec {
        extra.insert("d".into(), serde_json::json!(c.d));
    }
    extra.insert(
        "grid_method".into(),
        format!(
            "{} corners of the {} box (plus its nominal point) at gain scales {:?}",
            pts.len() - 1,
            if whole {
                "certified"
            } else if rec.is_some() {
                "shrunk"
            } else {
                "requested"
            },
            thetas
        )
        .into(),
    );
    SecondaryCertificate {
        method: Some("D-scaled norm-bound robust stability over the incremental-conductance box x a gain-scale interval (Riccati inequality, Cholesky re-check), reduced by the conserved sum of z".into()),
        holds: whole,
        certified_box: rec.map(attempt),
        tried: tried.iter().map(attempt).collect(),
        max_real_eig: Some(nominal),
        grid_max_real_eig: finite(grid_max),
        grid_points: Some(grid.len() as u64),
        grid_box: None,
        primary_max_real_eig: Some(primary_abscissa(d)),
        extra,
    }
}

/// A figure that may be undefined (NaN when no Lyapunov matrix was found): `null` then.
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The ids of a link.
fn ids(d: &Design, net: &Network, k: usize) -> [String; 2] {
    let l = net.links()[k];
    [
        d.microgrid.dgs[l.i].id.clone(),
        d.microgrid.dgs[l.j].id.clone(),
    ]
}

/// The smallest λmin of a loop certificate's matrix inequality (`None` when it was not
/// tried), and its sampled scaled norm (envelope only).
fn loop_numbers(c: &LoopCertificate) -> (Option<f64>, Option<f64>) {
    match c {
        LoopCertificate::Envelope(e) => (
            e.check.and_then(|x| finite(x.lmi_min_eig)),
            finite(e.sampled_norm),
        ),
        LoopCertificate::Scaling(b) => (finite(b.lmi_min_eig), None),
    }
}

/// The `secondary.n_minus_1` entries: one per link of `net`.
pub fn n_minus_1_json(d: &Design, net: &Network, losses: &[Loss], delay_s: f64) -> Value {
    Value::Array(
        losses
            .iter()
            .map(|l| {
                let (lmi, sampled) = l.certificate.as_ref().map_or((None, None), loop_numbers);
                json!({
                    "lost": ids(d, net, l.link),
                    "holds": l.holds(),
                    "connected": l.connected,
                    "unprotectable": l.unprotectable,
                    "loop_holds": l.certificate.as_ref().is_some_and(|c| c.holds()),
                    "lmi_min_eig": lmi,
                    "sampled_norm": sampled,
                    "delay_points_s": [0.0, delay_s],
                    "delay_points_hold": l.delay,
                })
            })
            .collect(),
    )
}

/// The `secondary.delay` block: the covers at the delay load points.
pub fn delay_json(
    req: &Requirements,
    covers: &[(DVector<f64>, DelayCover)],
    band: Option<&super::exchange::Band>,
) -> Value {
    // τ_max: what every load point's cover reaches (the nominal one is covered further,
    // `nominal_tau_max_s`); every load point must reach the required delay
    let tau_max = covers
        .iter()
        .map(|(_, c)| c.tau_max)
        .reduce(f64::min)
        .unwrap_or(0.0);
    let every_point = covers
        .iter()
        .all(|(_, c)| c.tau_max >= req.delay_s * (1.0 - 1e-9));
    let min_of = |f: &dyn Fn(&super::exchange::Cell) -> f64| {
        covers
            .iter()
            .flat_map(|(_, c)| c.cells.iter().map(f))
            .fold(f64::INFINITY, f64::min)
    };
    json!({
        "period_s": req.delay_s,
        "tau_max_s": tau_max,
        "required_s": req.delay_s,
        "holds": every_point && !covers.is_empty() && band.is_some_and(|b| b.in_band),
        "band": band.map(|b| json!({
            "step": "one DG's, or every DG's, constant-current load up or down by step_pu of its rating, just after a sampling instant",
            "method": "exact lifted step responses at the nominal load, every 0.25 ms over 3 periods then 8 instants per period, 3 s (computed, not proved)",
            "period_s": req.delay_s,
            "delay_s": req.delay_s,
            "peak_per_pu_v": b.peak_per_pu,
            "step_pu": b.step_pu,
            "required_step_pu": super::exchange::BAND_STEP,
            "margin_v": b.margin,
            "in_band": b.in_band,
            "mean_shift_per_pu_v": b.mean_shift_per_pu,
        })),
        "method": "exact lifted sampled-data model (one sampling period, samples in flight as states), \
    stability on the quotient by the equilibrium family of a uniform reference shift (Stein matrix, Cholesky), \
    delay intervals covered by jitter cells (discrete small gain of the late-arrival pulse, bilinear map, \
    bounded-real Riccati inequality with feedthrough, Cholesky); constant loads at the listed points",
        "cells": covers.iter().map(|(_, c)| c.cells.len()).sum::<usize>(),
        "lmi_min_eig": finite(min_of(&|c| c.gain.lmi_min_eig)),
        "p_min_eig": finite(min_of(&|c| c.gain.p_min_eig)),
        "loads": covers.iter().map(|(g, c)| json!({
            "g": g.as_slice(),
            "tau_max_s": c.tau_max,
            "stopped": c.stopped,
        })).collect::<Vec<_>>(),
        "nominal_tau_max_s": covers.first().map(|(_, c)| c.tau_max),
    })
}

/// The loop certificate block for the chosen network: the load-scaling or the envelope one.
pub fn certificate_block(
    d: &Design,
    fam: &Family,
    chosen: &Candidate,
    nominal: f64,
    lbox: Option<(&LoadBox, &str)>,
) -> SecondaryCertificate {
    match lbox {
        None => scaling_certificate(d, fam, chosen, nominal),
        Some((b, source)) => envelope_certificate(d, fam, chosen, nominal, b, source),
    }
}
