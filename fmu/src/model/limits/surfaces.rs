//! The switching surfaces of the limit modes ([`LimitModel::surfaces`]) and the mode
//! changes across them ([`LimitModel::cross`]): the entries and exits of the module
//! documentation's table ([`super`]), as linear functions of the state.
//!
//! May use: the parent's types.

use super::{saturation, Band, DgMode, LimitMode, LimitModel, EVENT_TOL, HEADROOM_BAND};
use crate::model::equations::{it_index, v_index};
use crate::model::integrate::Surface;

/// The geometric switching surfaces of one DG (surface id = 12 · DG + kind).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// c = 0 (free ↔ below).
    CommandZero = 0,
    /// c = v_in (free ↔ above).
    CommandTop = 1,
    /// I = i_max (→ high).
    CurrentTop = 2,
    /// I = −i_max (→ low).
    CurrentBottom = 3,
    /// c = u^+ (high → free).
    HighCommand = 4,
    /// v_in = u^+ (high → free).
    HighSupply = 5,
    /// u^+ − R_c (I − i_max) = 0 (high ↔ high, floor).
    HighFloor = 6,
    /// c = u^− (low → free).
    LowCommand = 7,
    /// u^− = 0 (low → free).
    LowZero = 8,
    /// u^− − R_c (I + i_max) = v_in (low ↔ low, ceiling).
    LowCeiling = 9,
    /// I = (1 − ε) i_max (clear ↔ top band).
    BandTop = 10,
    /// I = −(1 − ε) i_max (clear ↔ bottom band).
    BandBottom = 11,
}

const KINDS: usize = 12;

impl Kind {
    fn from_index(k: usize) -> Option<Kind> {
        use Kind::*;
        [
            CommandZero,
            CommandTop,
            CurrentTop,
            CurrentBottom,
            HighCommand,
            HighSupply,
            HighFloor,
            LowCommand,
            LowZero,
            LowCeiling,
            BandTop,
            BandBottom,
        ]
        .get(k)
        .copied()
    }
}

impl LimitModel {
    /// The switching surfaces bounding `mode`, ids `id0 + 12 · DG + kind`.
    pub fn surfaces(&self, mode: &LimitMode, id0: usize, out: &mut Vec<Surface>) {
        let conv = &self.conv;
        for (i, &band) in mode.band.iter().enumerate() {
            let edge = (1.0 - HEADROOM_BAND) * conv.i_max[i];
            let it = it_index(i);
            let tol = EVENT_TOL * conv.i_max[i];
            let surface = |kind: Kind, sign: f64| Surface {
                id: id0 + KINDS * i + kind as usize,
                terms: vec![(it, sign)],
                offset: edge,
                tol,
            };
            match band {
                // edge ∓ I ≥ 0
                Band::Clear => {
                    out.push(surface(Kind::BandTop, -1.0));
                    out.push(surface(Kind::BandBottom, 1.0));
                }
                // I − edge ≥ 0, −I − edge ≥ 0
                Band::Top => out.push(Surface {
                    offset: -edge,
                    ..surface(Kind::BandTop, 1.0)
                }),
                Band::Bottom => out.push(Surface {
                    offset: -edge,
                    ..surface(Kind::BandBottom, -1.0)
                }),
            }
        }
        for (i, &dg_mode) in mode.dg.iter().enumerate() {
            let (v_in, i_max) = (conv.v_in[i], conv.i_max[i]);
            let (tol_v, tol_i) = (EVENT_TOL * v_in, EVENT_TOL * i_max);
            let (iv, it) = (v_index(i), it_index(i));
            let kappa = &self.command[i];
            let k0 = self.command0[i];
            let scaled = |sign: f64| kappa.iter().map(|&(j, a)| (j, sign * a)).collect();
            // s κ − s e_V (sparse, with V's coefficient merged)
            let minus_v = |sign: f64| {
                let mut t: Vec<(usize, f64)> = kappa.iter().map(|&(j, a)| (j, sign * a)).collect();
                match t.iter_mut().find(|(j, _)| *j == iv) {
                    Some(e) => e.1 -= sign,
                    None => t.push((iv, -sign)),
                }
                t
            };
            let r_imax = conv.r_t[i] * i_max;
            let w = conv.w_c[i];
            let surface = |kind: Kind, terms: Vec<(usize, f64)>, offset: f64, tol: f64| Surface {
                id: id0 + KINDS * i + kind as usize,
                terms,
                offset,
                tol,
            };
            let current_top = || surface(Kind::CurrentTop, vec![(it, -1.0)], i_max, tol_i);
            let current_bottom = || surface(Kind::CurrentBottom, vec![(it, 1.0)], i_max, tol_i);
            match dg_mode {
                DgMode::Free => {
                    out.push(surface(Kind::CommandZero, scaled(1.0), k0, tol_v));
                    out.push(surface(Kind::CommandTop, scaled(-1.0), v_in - k0, tol_v));
                    out.push(current_top());
                    out.push(current_bottom());
                }
                DgMode::Above => {
                    out.push(surface(Kind::CommandTop, scaled(1.0), k0 - v_in, tol_v));
                    out.push(current_top());
                    out.push(current_bottom());
                }
                DgMode::Below => {
                    out.push(surface(Kind::CommandZero, scaled(-1.0), -k0, tol_v));
                    out.push(current_top());
                    out.push(current_bottom());
                }
                DgMode::High | DgMode::HighFloor => {
                    // c − u^+ ≥ 0 and v_in − u^+ ≥ 0, u^+ = V + R i_max − w_c
                    out.push(surface(
                        Kind::HighCommand,
                        minus_v(1.0),
                        k0 - r_imax + w,
                        tol_v,
                    ));
                    out.push(surface(
                        Kind::HighSupply,
                        vec![(iv, -1.0)],
                        v_in - r_imax + w,
                        tol_v,
                    ));
                    // u^+ − R_c (I − i_max) ≥ 0 (high) or ≤ 0 (floor)
                    let s = if dg_mode == DgMode::High { 1.0 } else { -1.0 };
                    let rc = conv.r_c[i];
                    out.push(surface(
                        Kind::HighFloor,
                        vec![(iv, s), (it, -s * rc)],
                        s * (r_imax - w + rc * i_max),
                        tol_v,
                    ));
                }
                DgMode::Low | DgMode::LowCeiling => {
                    // u^− − c ≥ 0 and u^− ≥ 0, u^− = V − R i_max − w_c
                    out.push(surface(
                        Kind::LowCommand,
                        minus_v(-1.0),
                        -r_imax - w - k0,
                        tol_v,
                    ));
                    out.push(surface(Kind::LowZero, vec![(iv, 1.0)], -r_imax - w, tol_v));
                    // v_in − (u^− − R_c (I + i_max)) ≥ 0 (low) or ≤ 0 (ceiling)
                    let s = if dg_mode == DgMode::Low { 1.0 } else { -1.0 };
                    let rc = conv.r_c[i];
                    out.push(surface(
                        Kind::LowCeiling,
                        vec![(iv, -s), (it, s * rc)],
                        s * (v_in + r_imax + w + rc * i_max),
                        tol_v,
                    ));
                }
            }
        }
    }

    /// Leave `mode` across surface `id` (relative to the ids of [`LimitModel::surfaces`])
    /// at x. A surface that does not bound the DG's current mode changes nothing.
    pub fn cross(&self, mode: &mut LimitMode, id: usize, x: &[f64]) {
        let (i, kind) = (id / KINDS, Kind::from_index(id % KINDS));
        let (Some(dg_mode), Some(kind)) = (mode.dg.get(i).copied(), kind) else {
            return;
        };
        if matches!(kind, Kind::BandTop | Kind::BandBottom) {
            if let Some(band) = mode.band.get_mut(i) {
                *band = match (*band, kind) {
                    (Band::Clear, Kind::BandTop) => Band::Top,
                    (Band::Clear, _) => Band::Bottom,
                    _ => Band::Clear,
                };
            }
            return;
        }
        let c = self.command(i, x);
        let conv = &self.conv;
        let v_in = conv.v_in[i];
        let free_side = matches!(dg_mode, DgMode::Free | DgMode::Above | DgMode::Below);
        let high = matches!(dg_mode, DgMode::High | DgMode::HighFloor);
        let low = matches!(dg_mode, DgMode::Low | DgMode::LowCeiling);
        let limit_side = |sign: f64| {
            let d = x[it_index(i)] - sign * conv.i_max[i];
            conv.holding(i, x, sign) - conv.r_c[i] * d
        };
        mode.dg[i] = match kind {
            Kind::CommandZero => match dg_mode {
                DgMode::Free => DgMode::Below,
                DgMode::Below => DgMode::Free,
                other => other,
            },
            Kind::CommandTop => match dg_mode {
                DgMode::Free => DgMode::Above,
                DgMode::Above => DgMode::Free,
                other => other,
            },
            Kind::CurrentTop if free_side => {
                if limit_side(1.0) < 0.0 {
                    DgMode::HighFloor
                } else {
                    DgMode::High
                }
            }
            Kind::CurrentBottom if free_side => {
                if limit_side(-1.0) > v_in {
                    DgMode::LowCeiling
                } else {
                    DgMode::Low
                }
            }
            Kind::HighCommand | Kind::HighSupply if high => saturation(c, v_in),
            Kind::HighFloor => match dg_mode {
                DgMode::High => DgMode::HighFloor,
                DgMode::HighFloor => DgMode::High,
                other => other,
            },
            Kind::LowCommand | Kind::LowZero if low => saturation(c, v_in),
            Kind::LowCeiling => match dg_mode {
                DgMode::Low => DgMode::LowCeiling,
                DgMode::LowCeiling => DgMode::Low,
                other => other,
            },
            _ => dg_mode,
        };
    }
}
