//! The sharing layer's loop and the loads it is certified over.
//!
//! Uses: the FMU crate's equations (`secondary_error_system`), `robust` (the load box),
//! `rng`. Used by every other `sharing` module.
//!
//! # The loop being certified
//!
//! The FMU's secondary layer (`layers.secondary`, see `dcmg_fmu::model`) is a PI consensus
//! on the per-unit currents y_i = I_ti / I_rated,i over a symmetric graph a_ij:
//!
//! ```text
//!   e_i = Σ_j a_ij (y_i − y_j),   z_i' = −k e_i,   V*_ri = V_ri + z_i − k_p e_i
//! ```
//!
//! with V*_ri used everywhere the paper's controller uses V_ri (Eqs. (7), (9), (12)).
//! With every other layer on, the loop linearised at an equilibrium is LTI; in error
//! coordinates it is `dcmg_fmu::model::equations::secondary_error_system`, the paper's
//! error system (Eqs. (27)–(33)) extended by z and restricted to Σ z_i = 0 through the
//! Helmert basis Q of 1^⊥ (Σ z_i is conserved because 1ᵀΛ = 0; its zero eigenvalue only
//! shifts the mean reference and starts at 0, so it is removed, not certified). Its state
//! is `x = [x̃ (3N + L), ζ (N − 1)]`. (With a sampled or delayed exchange Σ z_i is no
//! longer conserved: `super::exchange`.)
//!
//! # The affine family
//!
//! A DG's load enters only the entry `A[V_i, V_i] = −g_i / C_ti`, g_i the incremental
//! conductance at the PCC (`g = Y_L − P_L/V²`, see `robust`); the secondary gains enter
//! linearly (the equations' doc comment) and only in the columns of the converter
//! currents Ĩ_tj. So ([`Family`])
//!
//! ```text
//!   A(g, k, k_p) = A₀₀ + k A_k + k_p A_kp − Σ_i (g_i − g⁰_i)/C_ti · e_{V_i} e_{V_i}ᵀ,
//! ```
//!
//! with A₀₀ the loop at g⁰ and k = k_p = 0, and `A_K = k A_k + k_p A_kp = A_K S_tᵀ S_t`
//! (S_t picks the N states Ĩ_tj). A common scaling θ of the secondary gains,
//! (k, k_p) → (θ k, θ k_p), gives `A(g, θ) = A(g, 0, 0) + θ A_K`.
//!
//! # Loads
//!
//! A design with a `robust` block is certified over its incremental-conductance box
//! (`robust.certified_box` if present, else `robust.envelope`; [`Loads::Envelope`]); one
//! without over a common scaling of every Y_L ([`Loads::Scaling`]). The check points of
//! the gain choice are the box's corners (all of them up to 6 DGs, else 16 random ones and
//! both uniform corners) and its nominal point, or the load scalings 0.5, 1 and 1.5.

use crate::robust::LoadBox;
use dcmg_fmu::design::Design;
use dcmg_fmu::model::equations::{error_system_with_loads, secondary_error_system, v_index, Gains};
use dcmg_fmu::model::SecondaryGains;
use nalgebra::{DMatrix, DVector};

/// Envelopes of at most this many DGs have every corner checked; larger ones
/// [`RANDOM_CORNERS`] random corners and both uniform ones.
const ALL_CORNERS_UP_TO: usize = 6;
const RANDOM_CORNERS: usize = 16;

/// The design's PI and consensus gains in the error-system form.
pub fn gains(d: &Design) -> Gains {
    let n = d.microgrid.n_dgs();
    let k = d.k_matrix();
    Gains {
        kp: d.kp(),
        ki: d.ki(),
        kc: d.kc(),
        k: DMatrix::from_fn(n, n, |i, j| k[(i, j)]),
    }
}
/// The reduced closed-loop matrix and disturbance matrix at incremental load conductances
/// `g` (S) and secondary gains (k, k_p), assembled by the FMU crate's equations.
pub fn closed_loop_at(
    d: &Design,
    a: &DMatrix<f64>,
    g: &DVector<f64>,
    k: f64,
    k_p: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let sec = SecondaryGains::uniform(k, k_p, a);
    let sys = secondary_error_system(&d.microgrid, g, &gains(d), &sec);
    (sys.A, sys.E)
}

/// The reduced closed-loop matrix at load scaling `s` (every Y_Li times s) and secondary
/// gains (k, k_p).
pub fn closed_loop(
    d: &Design,
    a: &DMatrix<f64>,
    s: f64,
    k: f64,
    k_p: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    closed_loop_at(d, a, &(d.microgrid.load_conductance() * s), k, k_p)
}

/// The affine family `A(g, k, k_p)` of the module documentation, assembled once.
#[derive(Debug, Clone)]
pub struct Family {
    pub(crate) a00: DMatrix<f64>,
    ak: DMatrix<f64>,
    akp: DMatrix<f64>,
    /// The conductances (S) A₀₀ was assembled at.
    g0: DVector<f64>,
    /// C_ti (F).
    pub(crate) c_t: Vec<f64>,
    /// The disturbance matrix (independent of loads and gains).
    pub e: DMatrix<f64>,
}

impl Family {
    pub fn new(d: &Design, a: &DMatrix<f64>, g0: &DVector<f64>) -> Family {
        let (a00, e) = closed_loop_at(d, a, g0, 0.0, 0.0);
        let ak = closed_loop_at(d, a, g0, 1.0, 0.0).0 - &a00;
        let akp = closed_loop_at(d, a, g0, 0.0, 1.0).0 - &a00;
        Family {
            a00,
            ak,
            akp,
            g0: g0.clone(),
            c_t: d.microgrid.dgs.iter().map(|dg| dg.c_t).collect(),
            e,
        }
    }

    /// Number of DGs.
    pub fn n_dgs(&self) -> usize {
        self.c_t.len()
    }

    /// `A_K = k A_k + k_p A_kp`.
    pub fn gain_part(&self, k: f64, k_p: f64) -> DMatrix<f64> {
        &self.ak * k + &self.akp * k_p
    }

    /// `A(g, k, k_p)`.
    pub fn at(&self, g: &DVector<f64>, k: f64, k_p: f64) -> DMatrix<f64> {
        let mut m = &self.a00 + self.gain_part(k, k_p);
        for (i, c) in self.c_t.iter().enumerate() {
            m[(v_index(i), v_index(i))] -= (g[i] - self.g0[i]) / c;
        }
        m
    }
}

/// What the loads of the secondary certificate range over.
#[derive(Debug, Clone, PartialEq)]
pub enum Loads {
    /// Every Y_Li scaled by a common factor ([`BOXES`]); designs without a `robust` block.
    Scaling,
    /// The incremental-conductance box of the design's `robust` block and where it came
    /// from (`robust.certified_box` or `robust.envelope`).
    Envelope(LoadBox, &'static str),
}

/// The load model of a design (module documentation).
pub fn loads_of(d: &Design) -> Loads {
    let Some(r) = &d.robust else {
        return Loads::Scaling;
    };
    let (b, source) = match &r.certified_box {
        Some(b) => (b, "robust.certified_box"),
        None => (&r.envelope, "robust.envelope"),
    };
    // the nominal point the box shrinks around, kept inside the box
    let g_nom = d.microgrid.incremental_conductance();
    let g_nominal = (0..b.g_lo.len())
        .map(|i| g_nom[i].clamp(b.g_lo[i].min(b.g_hi[i]), b.g_hi[i].max(b.g_lo[i])))
        .collect();
    Loads::Envelope(
        LoadBox {
            g_lo: b.g_lo.clone(),
            g_hi: b.g_hi.clone(),
            g_nominal,
        },
        source,
    )
}

/// The nominal conductances (S) the step responses are computed at.
pub fn nominal_loads(d: &Design, loads: &Loads) -> DVector<f64> {
    match loads {
        Loads::Scaling => d.microgrid.load_conductance(),
        Loads::Envelope(b, _) => DVector::from_column_slice(&b.g_nominal),
    }
}

/// Corners of a conductance box: all up to [`ALL_CORNERS_UP_TO`] DGs, else both uniform
/// corners and [`RANDOM_CORNERS`] distinct random ones (a fixed seed).
pub fn corner_points(b: &LoadBox) -> Vec<DVector<f64>> {
    let n = b.len();
    if n <= ALL_CORNERS_UP_TO {
        return (0..1u64 << n).map(|c| b.corner(c)).collect();
    }
    let mut rng = crate::rng::SplitMix64::new(0x5EC0_4DA7 ^ n as u64);
    b.random_corners(RANDOM_CORNERS, &mut rng)
}

/// The conductances (S) at which every chosen pair must be stable with max Re λ ≤ −0.1 1/s.
pub fn check_loads(d: &Design, loads: &Loads) -> Vec<DVector<f64>> {
    match loads {
        Loads::Scaling => [0.5, 1.0, 1.5]
            .iter()
            .map(|s| d.microgrid.load_conductance() * *s)
            .collect(),
        Loads::Envelope(b, _) => {
            let mut pts = corner_points(b);
            pts.push(DVector::from_column_slice(&b.g_nominal));
            pts
        }
    }
}

/// Largest real part of the eigenvalues (1/s).
pub fn abscissa(a: &DMatrix<f64>) -> f64 {
    crate::linalg::max_real_eig(a)
}

/// The primary loop's slowest mode (secondary off), for comparison.
pub fn primary_abscissa(d: &Design) -> f64 {
    let m = &d.microgrid;
    abscissa(&error_system_with_loads(m, &m.load_conductance(), &gains(d)).A)
}

/// Designs the `sharing` tests start from, made once per test binary.
#[cfg(test)]
pub(crate) mod testing {
    use crate::settings::Validated;
    use crate::synthesis::{Mode, Settings};
    use dcmg_fmu::design::Design;
    use std::sync::OnceLock;

    /// paper-4dg with local PI gains only (no `robust` block: the load-scaling model).
    pub fn local_design() -> Design {
        static D: OnceLock<Design> = OnceLock::new();
        D.get_or_init(|| {
            crate::baseline::local_only(&crate::test_example("paper-4dg"), &Default::default())
                .unwrap()
        })
        .clone()
    }

    /// A design made by `synthesize` in its default (certified, envelope) mode.
    pub fn envelope_design(name: &str) -> Design {
        let settings = Settings {
            equilibrium: Validated::default(),
            mode: Mode::Certified(Validated::default()),
        };
        let d = crate::synthesis::design(&crate::test_example(name), &settings, &mut |_, _, _| {})
            .unwrap();
        assert!(
            d.robust.is_some(),
            "the default mode designs for the envelope"
        );
        d
    }

    /// The adjacency of the microgrid's physical links.
    pub fn physical(d: &Design) -> nalgebra::DMatrix<f64> {
        let m = &d.microgrid;
        m.default_candidates(dcmg_fmu::microgrid::communication::Graph::Hard, 1.0)
            .expect("the physical graph")
            .adjacency()
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{local_design, physical};
    use super::*;
    use dcmg_fmu::model::equations::{helmert_basis, it_index};

    /// A(s, θ) is affine in (s, θ): the midpoint matrix is the mean of the vertices, which is
    /// what lets the vertex LMI cover the whole box.
    #[test]
    fn closed_loop_is_affine_in_load_and_gain_scale() {
        let d = local_design();
        let a = physical(&d);
        let (k, kp) = (3.0, 0.7);
        let mid = closed_loop(&d, &a, 1.0, 1.25 * k, 1.25 * kp).0;
        let mut mean = DMatrix::zeros(mid.nrows(), mid.ncols());
        for s in [0.5, 1.5] {
            for g in [0.5, 2.0] {
                mean += closed_loop(&d, &a, s, g * k, g * kp).0 * 0.25;
            }
        }
        assert!((mid - mean).amax() < 1e-9);
        assert_eq!(helmert_basis(4).ncols(), 3);
    }

    /// The family (assembled once) is the FMU crate's loop at other loads and gains, and the
    /// gain part lives in the converter-current columns only (what the channel S_t needs).
    #[test]
    fn the_family_is_the_assembled_loop() {
        let d = local_design();
        let n = d.microgrid.n_dgs();
        let a = physical(&d);
        let fam = Family::new(&d, &a, &d.microgrid.load_conductance());
        for (g, k, kp) in [
            (DVector::from_vec(vec![-0.3, 0.1, 0.25, 0.0]), 7.0, 0.3),
            (DVector::from_vec(vec![0.4, -0.2, 0.05, 0.33]), 0.2, 11.0),
        ] {
            let want = closed_loop_at(&d, &a, &g, k, kp).0;
            assert!((fam.at(&g, k, kp) - &want).amax() <= 1e-12 * want.amax());
        }
        let ak = fam.gain_part(2.0, 0.5);
        for c in 0..ak.ncols() {
            if !(0..n).any(|j| it_index(j) == c) {
                assert_eq!(ak.column(c).amax(), 0.0, "column {c}");
            }
        }
    }
}
