//! Whether the FMU's load inputs lie inside the load envelope the design certifies.
//!
//! The design's `robust` block (DESIGN-FORMAT.md) proves stability and an H∞ bound for
//! every time-varying incremental load conductance in a box `g_lo,i ≤ g_i(t) ≤ g_hi,i` (S)
//! per DG: the linearisation of the ZIP load `I_L(V) = Y V + Ī + P/V` at a bus voltage V is
//! `g = Y − P/V²` (the constant-current part does not enter; microgrids/FORMAT.md, "load
//! envelope"). The box covers constant-power loads P ≥ 0 only. For P ≥ 0, g is increasing
//! in V, so over the admissible band `V ∈ [v_min, v_max]` it ranges over
//! `[Y − P/v_min², Y − P/v_max²]`, and the inputs (Y, P) of DG i are inside iff
//!
//! ```text
//!   P_i ≥ 0,   Y_i − P_i / v_min² ≥ g_lo,i,   Y_i − P_i / v_max² ≤ g_hi,i.
//! ```
//!
//! The box is the design's `robust.certified_box` when present, else `robust.envelope`.
//!
//! May use: [`crate::design`].

use crate::design::Design;

/// The certified box of a design and the voltage band its loads are linearised over.
#[derive(Debug, Clone, PartialEq)]
pub struct Envelope {
    /// Lower bounds g_lo,i (S), one per DG.
    pub g_lo: Vec<f64>,
    /// Upper bounds g_hi,i (S), one per DG.
    pub g_hi: Vec<f64>,
    /// The admissible band's lower end v_min (V).
    pub v_min: f64,
    /// The admissible band's upper end v_max (V).
    pub v_max: f64,
}

impl Envelope {
    /// The design's certified box; `None` without a `robust` block (then every input is
    /// inside).
    pub fn from_design(d: &Design) -> Option<Envelope> {
        let b = d.robust.as_ref()?.certified();
        Some(Envelope {
            g_lo: b.g_lo.clone(),
            g_hi: b.g_hi.clone(),
            v_min: d.microgrid.v_min,
            v_max: d.microgrid.v_max,
        })
    }

    /// The range `[Y − P/v_min², Y − P/v_max²]` (S) of the incremental conductance over the
    /// band (its ends in this order also when P < 0).
    pub fn conductance_range(&self, y_s: f64, p_w: f64) -> (f64, f64) {
        (
            y_s - p_w / (self.v_min * self.v_min),
            y_s - p_w / (self.v_max * self.v_max),
        )
    }

    /// Are the inputs `y_s` (S) and `p_w` (W) of DG `i` inside the box?
    pub fn contains(&self, i: usize, y_s: f64, p_w: f64) -> bool {
        let (lo, hi) = self.conductance_range(y_s, p_w);
        p_w >= 0.0 && lo >= self.g_lo[i] && hi <= self.g_hi[i]
    }

    /// Are every DG's inputs inside the box? (No allocation: the per-step check.)
    pub fn all_inside(&self, load_y_s: &[f64], load_p_w: &[f64]) -> bool {
        (0..self.g_lo.len()).all(|i| self.contains(i, load_y_s[i], load_p_w[i]))
    }

    /// The DGs whose inputs lie outside the box, in DG order.
    pub fn outside(&self, load_y_s: &[f64], load_p_w: &[f64]) -> Vec<usize> {
        (0..self.g_lo.len())
            .filter(|&i| !self.contains(i, load_y_s[i], load_p_w[i]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn envelope() -> Envelope {
        Envelope {
            g_lo: vec![-0.25, -0.5],
            g_hi: vec![0.5, 0.25],
            v_min: 40.0,
            v_max: 50.0,
        }
    }

    /// The edges of the rule, computed by hand in dyadic numbers: at Y = 0.25 S,
    /// P = 800 W gives g(v_min) = 0.25 − 800/1600 = −0.25 (on the edge of DG 0), a watt
    /// more is below it; P < 0 is outside whatever g; for DG 1, g(v_max) = Y − P/2500 must
    /// stay ≤ 0.25.
    #[test]
    fn the_box_test_follows_the_rule_at_its_edges() {
        let e = envelope();
        assert!(e.contains(0, 0.25, 800.0));
        assert!(!e.contains(0, 0.25, 801.0));
        assert!(e.contains(0, 0.25, 0.0));
        assert!(!e.contains(0, 0.25, -1e-9));
        assert!(e.contains(1, 0.25, 0.0));
        assert!(!e.contains(1, 0.25 + 1e-9, 0.0));
        assert!(e.contains(1, 0.5, 625.0));
        assert!(!e.contains(1, 0.5 + 1e-9, 625.0));
        assert_eq!(
            e.conductance_range(0.5, 625.0),
            (0.5 - 625.0 / 1600.0, 0.25)
        );
        assert_eq!(e.outside(&[0.25, 0.5], &[801.0, 0.0]), vec![0, 1]);
        assert_eq!(
            e.outside(&[0.25, 0.125], &[100.0, 10.0]),
            Vec::<usize>::new()
        );
        assert!(e.all_inside(&[0.25, 0.125], &[100.0, 10.0]));
        assert!(!e.all_inside(&[0.25, 0.5], &[0.0, 0.0]));
    }
}
