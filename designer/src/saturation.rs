//! The certificate **with** the converter limits: a region of the error state, and an
//! overload level, from which the limited loop returns to its equilibrium.
//!
//! Uses: `lmi`, `linalg`, `error`; the limited loop `dcmg_fmu::model::equations::
//! SaturatedLoop` (the equations the FMU runs, (S1)–(S3) there). Used by: the `synthesize`
//! command (the design file's `limits` block).
//!
//! # The loop
//!
//! About the design's equilibrium, at the nominal loads, without disturbances and with the
//! primary layers only (the secondary sharing layer off, `control.mode` 1, as
//! `SaturatedLoop`), the limited loop is
//!
//! ```text
//!   x' = A x + B ψ,   B = B_aw − B_u,   ψ_i = c̃_i − sat_[lo_i, hi_i](c̃_i),   c̃ = K x      (C1)
//! ```
//!
//! (lo_i = −u_S,i, hi_i = v_in,i − u_S,i) while no converter is current-limited. The
//! current limit is kept out by a state constraint: |Ĩ_ti| ≤ ī_i with
//! ī_i = i_max,i − |I_tE,i| keeps |I_ti| ≤ i_max,i, so by (S3) the mode is free, floor or
//! ceiling and ψ is the dead zone of (C1).
//!
//! # The generalised sector condition (Tarbouriech, Garcia, Gomes da Silva, Queinnec,
//! *Stability and Stabilization of Linear Systems with Saturating Actuators*, 2011, Lemma 1.6)
//!
//! For any G (N × n) and ū_i = min(−lo_i, hi_i) > 0:
//!
//! ```text
//!   |(K − G)_i x| ≤ ū_i   ⇒   ψ_i (ψ_i − G_i x) ≤ 0                                     (C2)
//! ```
//!
//! (c̃_i inside [lo, hi]: ψ_i = 0. c̃_i > hi: ψ_i = c̃_i − hi > 0 and ψ_i − G_i x =
//! (K − G)_i x − hi ≤ ū_i − hi ≤ 0. c̃_i < lo: ψ_i < 0 and ψ_i − G_i x = (K − G)_i x − lo ≥
//! −ū_i − lo ≥ 0.) With V = xᵀPx and a diagonal T ≻ 0, on S(G) = {x : (C2)'s premise ∀i}
//!
//! ```text
//!   V' ≤ V' − 2 ψᵀ T (ψ − G x) = [x; ψ]ᵀ M [x; ψ],
//!   M = [[AᵀP + PA, PB + GᵀT], [BᵀP + TG, −2T]]                                           (C3)
//! ```
//!
//! # The LMIs (solved with Clarabel, [`crate::lmi`])
//!
//! With Q = P⁻¹, S = T⁻¹ (diagonal), Y = G Q, the congruence diag(Q, S) turns M ≺ 0 into
//!
//! ```text
//!   [[AQ + QAᵀ, BS + Yᵀ], [SBᵀ + Y, −2S]] ⪯ −ε I                                         (C4)
//! ```
//!
//! and E(P) = {xᵀPx ≤ 1} ⊂ S(G) ∩ {|Ĩ_t| ≤ ī} into (Schur complements; max over E(P) of
//! h x is √(h Q hᵀ))
//!
//! ```text
//!   [[ū_i², K_i Q − Y_i], [Q K_iᵀ − Y_iᵀ, Q]] ⪰ 0,     Q[Ĩ_ti, Ĩ_ti] ≤ ī_i²                   (C5)
//! ```
//!
//! All in the balanced coordinates z = D⁻¹x ([`linalg::balancing`] of A, powers of two):
//! A ↦ D⁻¹AD, B ↦ D⁻¹B, K ↦ KD, an exact congruence of (C3)–(C5).
//!
//! # What it proves
//!
//! (C3)–(C5) give V' ≤ −λ (|x|² + |ψ|²) on E(P), λ = λmin(−M) > 0, so every sublevel set
//! {V ≤ c ≤ 1} is invariant, no state in it reaches a current limit, and
//!
//! ```text
//!   x(0) ∈ E(P)  ⇒  V(x(t)) ≤ V(x(0)) e^{−λ t / λmax(P)} → 0                             (C6)
//! ```
//!
//! for the limited loop (voltage saturation binding or not, the anti-windup's T_aw as
//! designed). Both converter limits are covered: the voltage saturation by (C2), the current
//! limit by never being reached.
//!
//! # The overload
//!
//! A constant extra load current δ · I_rated,i at every DG (w_v,i = −δ I_rated,i) moves the
//! unlimited loop's equilibrium to δ ξ,
//!
//! ```text
//!   ξ = −A⁻¹ E w₁,   (w₁)_{w_v,i} = −I_rated,i                                              (C7)
//! ```
//!
//! (Ṽ = 0 by the integrators, Ĩ_t = δ I_rated). About x_E + δξ the loop is (C1) with the
//! same A, B, K and the bounds shifted: c̃ ∈ [lo − δKξ, hi − δKξ], I_t = I_tE + δ ξ_It. The
//! bounds are affine in δ, so with
//!
//! ```text
//!   ū_i = min_{δ' ∈ {0, δ}} min(u_S,i + δ'(Kξ)_i, v_in,i − u_S,i − δ'(Kξ)_i),
//!   ī_i = min_{δ' ∈ {0, δ}} (i_max,i − |I_tE,i + δ' ξ_It,i|)                                (C8)
//! ```
//!
//! one (P, G, T) certifies the loop at every load level δ' ∈ [0, δ]. A step from the
//! nominal steady state to level δ' starts at −δ'ξ about the loaded equilibrium; the release
//! from the loaded steady state starts at +δ'ξ about the nominal one: both in E(P) iff
//! δ'² ξᵀPξ ≤ 1. The certified step is δ_c = min(δ, 1/√(ξᵀPξ)) and
//!
//! ```text
//!   overload_factor = I_s + δ_c                                                             (C9)
//! ```
//!
//! the DGs' load at the loaded equilibrium as a multiple of their rating. The SDP maximises
//! it: minimise t with [[t, ξᵀ], [ξ, Q]] ⪰ 0 (t ≥ ξᵀPξ), δ by bisection on δ ≤ 1/√t(δ).
//!
//! # One cone for (C5) and the objective
//!
//! The N cones of (C5) and the objective's each hold all of Q, and Clarabel's KKT system
//! carries one dense block per cone. They are posed as one: with H = [KQ − Y; ξᵀ]
//! ((N+1) × n) and Λ a free symmetric (N+1) × (N+1) variable,
//!
//! ```text
//!   [[Λ, H], [Hᵀ, Q]] ⪰ 0,    Λ_ii ≤ ū_i² (i ≤ N),    minimise t = Λ_{N+1,N+1}             (C5'')
//! ```
//!
//! which is (C5) with t ≥ ξᵀPξ exactly: (C5'') is Λ ⪰ H Q⁻¹ Hᵀ, whose diagonal is the
//! rows' h Q⁻¹ hᵀ; conversely Λ = H Q⁻¹ Hᵀ satisfies it when every row does. On paper-4dg
//! a solve takes 0.34 s instead of 1.5 s, the same optimum to the solver's tolerance. At 10
//! DGs (n = 54) it is still an SDP in a 54 × 54 matrix, and Clarabel's KKT system carries a
//! dense block per PSD cone: its default factorisation (QDLDL, entry by entry) took 700 s
//! per solve on paper-10dg, its supernodal `faer` factorisation (BLAS-3 blocks) takes the
//! whole certificate to 3.5 min (5 solves, 2 loaded cores; overload factor 1.058, the
//! result re-checks). paper-4dg: the same certificate either way (overload factor 1.08011
//! against 1.08011, to the solver's tolerance). The certificate stays opt-in
//! (`--limits-certificate`): the SDP grows with the whole loop.
//!
//! # The re-check (no solver)
//!
//! [`recheck`] takes P, G, T and proves, in the balanced coordinates: P ≻ 0 and −M ≻ 0 by
//! Cholesky ([`linalg::is_positive_definite`]), T > 0, and every row of (C5) by the exact
//! bound √(h P⁻¹ hᵀ) ≤ bound (P⁻¹ by P's Cholesky factor). The solver's P is scaled up by
//! the worst inclusion ratio when it misses (C5) by rounding (P, T ↦ ρP, ρT keeps (C3),
//! homogeneous in (P, T)), and only the re-checked numbers are reported.
//!
//! # What it does not cover
//!
//! Disturbances (w = 0), the secondary sharing layer, the droop mode, loads other than the
//! nominal ones plus the constant-current step of (C7): a constant-power load enters through
//! its linearisation (the error system's incremental conductance), so with constant-power
//! loads the certificate is about that linearisation and `holds` is false.

use crate::error::DesignError;
use crate::linalg;
use crate::lmi::{Affine, Lmi, MatExpr, SolveOptions};
use dcmg_fmu::design::{AntiWindup, AntiWindupMethod, Design, Limits, Region, RegionKind};
use dcmg_fmu::model::equations::{it_index, SaturatedLoop};
use dcmg_fmu::model::ConverterLimits;
use nalgebra::{DMatrix, DVector};
use serde_json::{json, Map, Value};

const STAGE: &str = "saturation";

/// The matrices of (C1) and the bounds of (C8) at one load margin δ.
#[derive(Debug, Clone)]
#[allow(non_snake_case)]
pub struct Problem {
    pub A: DMatrix<f64>,
    /// B = B_aw − B_u (n × N).
    pub B: DMatrix<f64>,
    /// K (N × n).
    pub K: DMatrix<f64>,
    /// ξ of (C7): the equilibrium shift per unit of rating.
    pub xi: DVector<f64>,
    /// Rows of Ĩ_ti in the state (one per DG).
    pub current_rows: Vec<usize>,
    /// (C8) at δ = 0: [lo, hi] of c̃ and I_tE, i_max per DG.
    pub command_range: Vec<[f64; 2]>,
    pub i_eq: Vec<f64>,
    pub i_max: Vec<f64>,
    /// I_s.
    pub sharing_index: f64,
}

impl Problem {
    /// The problem of `design` with its converter limits and anti-windup.
    pub fn of(design: &Design) -> Result<Problem, DesignError> {
        let m = &design.microgrid;
        let limits = ConverterLimits::from_design(design);
        let sat = SaturatedLoop::new(design, &m.incremental_conductance(), &limits);
        let a = sat.linear.A.clone();
        let n = m.n_dgs();
        let mut w1 = DVector::zeros(sat.linear.n_disturbances());
        for (i, ir) in m.i_rated().iter().enumerate() {
            w1[2 * i] = -ir;
        }
        let rhs = -(&sat.linear.E * w1);
        let xi = a
            .clone()
            .lu()
            .solve(&rhs)
            .ok_or_else(|| DesignError::Infeasible {
                stage: STAGE,
                reason: "the error system's A is singular: no equilibrium shift under a load step"
                    .into(),
            })?;
        Ok(Problem {
            B: &sat.anti_windup - &sat.input,
            K: sat.command.clone(),
            xi,
            current_rows: (0..n).map(it_index).collect(),
            command_range: sat.command_bounds.clone(),
            i_eq: sat.i_eq.clone(),
            i_max: sat.i_max.clone(),
            sharing_index: design.equilibrium.i_s,
            A: a,
        })
    }

    /// (C8): ū_i and ī_i valid for every load level in [0, δ].
    pub fn bounds(&self, delta: f64) -> (Vec<f64>, Vec<f64>) {
        let kxi = &self.K * &self.xi;
        let mut u = Vec::new();
        let mut c = Vec::new();
        for i in 0..self.K.nrows() {
            let [lo, hi] = self.command_range[i];
            let at = |d: f64| (-(lo - d * kxi[i])).min(hi - d * kxi[i]);
            u.push(at(0.0).min(at(delta)));
            let xi_i = self.xi[self.current_rows[i]];
            let cur = |d: f64| self.i_max[i] - (self.i_eq[i] + d * xi_i).abs();
            c.push(cur(0.0).min(cur(delta)));
        }
        (u, c)
    }
}

/// A certificate (P, G, T) of (C3)–(C5) in the error coordinates, with its bounds.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub p: DMatrix<f64>,
    pub g: DMatrix<f64>,
    pub t: Vec<f64>,
    pub command_bound: Vec<f64>,
    pub current_bound: Vec<f64>,
    /// δ of (C8) the bounds were computed for.
    pub delta: f64,
}

/// What [`recheck`] proved.
#[derive(Debug, Clone, PartialEq)]
pub struct Recheck {
    pub p_min_eig: f64,
    /// λmin(−M) of (C3), balanced coordinates.
    pub lmi_min_eig: f64,
    pub t_min: f64,
    /// max over the rows of (C5) of √(h P⁻¹ hᵀ) / bound.
    pub inclusion_max: f64,
    /// Cholesky of P and of −M succeeded, T > 0 and `inclusion_max` ≤ 1.
    pub holds: bool,
}

/// The balanced problem: D and the scaled A, B, K.
fn balanced(pr: &Problem) -> (DVector<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let d = DVector::from_vec(linalg::balancing(&pr.A));
    let n = d.len();
    let a = DMatrix::from_fn(n, n, |i, j| pr.A[(i, j)] * d[j] / d[i]);
    let b = DMatrix::from_fn(n, pr.B.ncols(), |i, j| pr.B[(i, j)] / d[i]);
    let k = DMatrix::from_fn(pr.K.nrows(), n, |i, j| pr.K[(i, j)] * d[j]);
    (d, a, b, k)
}

/// The matrix M of (C3) in the balanced coordinates (P_z = DPD, G_z = GD).
fn decrease_matrix(pr: &Problem, c: &Candidate) -> DMatrix<f64> {
    let (d, a, b, _) = balanced(pr);
    let (n, m) = (pr.A.nrows(), pr.B.ncols());
    let pz = DMatrix::from_fn(n, n, |i, j| c.p[(i, j)] * d[i] * d[j]);
    let gz = DMatrix::from_fn(m, n, |i, j| c.g[(i, j)] * d[j]);
    let t = DMatrix::from_diagonal(&DVector::from_column_slice(&c.t));
    let mut out = DMatrix::zeros(n + m, n + m);
    out.view_mut((0, 0), (n, n))
        .copy_from(&(a.transpose() * &pz + &pz * &a));
    let off = &pz * &b + gz.transpose() * &t;
    out.view_mut((0, n), (n, m)).copy_from(&off);
    out.view_mut((n, 0), (m, n)).copy_from(&off.transpose());
    out.view_mut((n, n), (m, m)).copy_from(&(t * -2.0));
    out
}

/// The rows h of (C5) with their bounds: K_i − G_i ↔ ū_i, e_{Ĩ_ti} ↔ ī_i.
fn inclusion_rows(pr: &Problem, c: &Candidate) -> Vec<(DVector<f64>, f64)> {
    let n = pr.A.nrows();
    let mut rows = Vec::new();
    for i in 0..pr.K.nrows() {
        rows.push(((pr.K.row(i) - c.g.row(i)).transpose(), c.command_bound[i]));
        let mut e = DVector::zeros(n);
        e[pr.current_rows[i]] = 1.0;
        rows.push((e, c.current_bound[i]));
    }
    rows
}

/// max over the rows of √(h P⁻¹ hᵀ)/bound (∞ when P has no Cholesky factor), in balanced
/// coordinates: h P⁻¹ hᵀ = (hD) (DPD)⁻¹ (hD)ᵀ.
fn inclusion_ratio(pr: &Problem, c: &Candidate) -> f64 {
    let (d, ..) = balanced(pr);
    let n = d.len();
    let pz = DMatrix::from_fn(n, n, |i, j| c.p[(i, j)] * d[i] * d[j]);
    let Some(chol) = pz.clone().cholesky() else {
        return f64::INFINITY;
    };
    inclusion_rows(pr, c)
        .into_iter()
        .map(|(h, bound)| {
            let hz = h.component_mul(&d);
            let y = chol
                .l()
                .solve_lower_triangular(&hz)
                .unwrap_or_else(|| hz * f64::NAN);
            let r = y.norm() / bound;
            if r.is_nan() || bound <= 0.0 {
                f64::INFINITY
            } else {
                r
            }
        })
        .fold(0.0, f64::max)
}

/// The re-check of a candidate without the solver (see the module doc).
pub fn recheck(pr: &Problem, c: &Candidate) -> Recheck {
    let (d, ..) = balanced(pr);
    let n = d.len();
    let pz = DMatrix::from_fn(n, n, |i, j| c.p[(i, j)] * d[i] * d[j]);
    let neg = -decrease_matrix(pr, c);
    let t_min = c.t.iter().copied().fold(f64::INFINITY, f64::min);
    let inclusion_max = inclusion_ratio(pr, c);
    Recheck {
        p_min_eig: linalg::min_eig(&c.p),
        lmi_min_eig: linalg::min_eig(&neg),
        t_min,
        inclusion_max,
        holds: linalg::is_positive_definite(&pz)
            && linalg::is_positive_definite(&neg)
            && t_min > 0.0
            && inclusion_max <= 1.0,
    }
}

/// Solve (C4), (C5) with the objective of (C9) at the load margin δ; the candidate is
/// scaled onto (C5) (module doc, the re-check). Returns it with t = ξᵀPξ.
pub fn solve(pr: &Problem, delta: f64) -> Result<Candidate, DesignError> {
    let (d, a, b, k) = balanced(pr);
    let (n, m) = (pr.A.nrows(), pr.B.ncols());
    let (command_bound, current_bound) = pr.bounds(delta);
    if let Some(i) = (0..m).find(|&i| !(command_bound[i] > 0.0 && current_bound[i] > 0.0)) {
        return Err(DesignError::Infeasible {
            stage: STAGE,
            reason: format!(
                "DG {i}: no room between the equilibrium and the limits at the load step {delta:.3} pu (command {:.3e} V, current {:.3e} A)",
                command_bound[i], current_bound[i]
            ),
        });
    }
    let mut lmi = Lmi::new();
    let q = lmi.symmetric(n);
    let s: Vec<_> = (0..m).map(|_| lmi.scalar()).collect();
    let y = lmi.matrix(m, n);
    let mut smat = MatExpr::zeros(m, m);
    for (i, v) in s.iter().enumerate() {
        *smat.get_mut(i, i) = Affine::var(*v);
    }
    // scale of the strictness margin: (C4)'s blocks are of the size |A| |Q|, Q ~ ū²/|K|²
    let q_scale = (0..m)
        .map(|i| (command_bound[i] / k.row(i).norm()).powi(2))
        .fold(f64::INFINITY, f64::min);
    let eps = 1e-7 * a.norm() * q_scale / (n as f64).sqrt();
    let aq = MatExpr::left_mul(&a, &q);
    let bs = MatExpr::left_mul(&b, &smat);
    let mut c4 = MatExpr::blocks(
        &[n, m],
        &[n, m],
        &[
            vec![Some(aq.add(&aq.transpose())), Some(bs.add(&y.transpose()))],
            vec![Some(bs.transpose().add(&y)), Some(smat.scale(-2.0))],
        ],
    )
    .scale(-1.0);
    for i in 0..n + m {
        c4.get_mut(i, i).constant -= eps;
    }
    lmi.psd(c4);
    for v in &s {
        lmi.nonneg(Affine::var(*v).add(&Affine::constant(-eps)));
    }
    for (&r, &c) in pr.current_rows.iter().zip(&current_bound) {
        let bound = (c / d[r]).powi(2);
        lmi.nonneg(Affine::constant(bound).add(&q.get(r, r).scale(-1.0)));
    }
    // (C5) and t ≥ ξᵀPξ as one cone (C5''): H = [KQ − Y; ξᵀ], Λ free symmetric with
    // Λ_ii ≤ ū_i² (i < N) and Λ_NN = t
    let lam = lmi.symmetric(m + 1);
    for (i, u) in command_bound.iter().enumerate() {
        lmi.nonneg(Affine::constant(u.powi(2)).add(&lam.get(i, i).scale(-1.0)));
    }
    let xi = DMatrix::from_fn(n, 1, |i, _| pr.xi[i] / d[i]);
    let h = MatExpr::blocks(
        &[m, 1],
        &[n],
        &[
            vec![Some(MatExpr::left_mul(&k, &q).add(&y.scale(-1.0)))],
            vec![Some(MatExpr::from_const(&xi.transpose()))],
        ],
    );
    lmi.psd(MatExpr::blocks(
        &[m + 1, n],
        &[m + 1, n],
        &[
            vec![Some(lam.clone()), Some(h.clone())],
            vec![Some(h.transpose()), Some(q.clone())],
        ],
    ));
    lmi.minimize(lam.get(m, m), 1.0);
    let sol = lmi.solve_stage(STAGE, &SolveOptions::new(1e-7, 200).kkt("faer"), || {
        format!("the sector LMIs (C4), (C5) at the load step {delta:.3} pu")
    })?;
    let qz = q.eval(&sol.x);
    let yz = y.eval(&sol.x);
    let pz = linalg::inverse_and_log_det(&qz)
        .map(|(inv, _)| inv)
        .ok_or_else(|| DesignError::Solver {
            stage: STAGE,
            message: "the solver's Q is not invertible".into(),
        })?;
    let pz = (&pz + pz.transpose()) * 0.5;
    let gz = &yz * &pz;
    let mut cand = Candidate {
        p: DMatrix::from_fn(n, n, |i, j| pz[(i, j)] / (d[i] * d[j])),
        g: DMatrix::from_fn(m, n, |i, j| gz[(i, j)] / d[j]),
        t: s.iter().map(|v| 1.0 / sol.x[v.0]).collect(),
        command_bound,
        current_bound,
        delta,
    };
    let rho = inclusion_ratio(pr, &cand).powi(2);
    if rho > 1.0 && rho.is_finite() {
        let f = rho * (1.0 + 1e-12);
        cand.p *= f;
        cand.t.iter_mut().for_each(|t| *t *= f);
    }
    Ok(cand)
}

/// The certified step δ_c = min(δ, 1/√(ξᵀPξ)) of (C9).
pub fn certified_step(pr: &Problem, c: &Candidate) -> f64 {
    let v = (pr.xi.transpose() * &c.p * &pr.xi)[(0, 0)];
    c.delta.min(1.0 / v.sqrt())
}

/// The certificate of a design.
#[derive(Debug, Clone)]
pub struct Certificate {
    pub problem: Problem,
    pub candidate: Candidate,
    pub check: Recheck,
    /// δ_c of (C9) (per unit of rating).
    pub step: f64,
    /// Why `holds` is false although the re-check passed (constant-power loads), if so.
    pub caveat: Option<String>,
}

impl Certificate {
    pub fn holds(&self) -> bool {
        self.check.holds && self.caveat.is_none()
    }
}

/// Certify `design` with its limits: bisection on the load margin δ (C8)–(C9), `iterations`
/// solves at most after the first.
pub fn certify(design: &Design, iterations: usize) -> Result<Certificate, DesignError> {
    certify_with_progress(design, iterations, &mut |_| {})
}

/// [`certify`], reporting each solve (its load margin δ, what it gave and how long it took)
/// to `progress`: at 10 DGs one solve takes most of a minute.
pub fn certify_with_progress(
    design: &Design,
    iterations: usize,
    progress: &mut dyn FnMut(&str),
) -> Result<Certificate, DesignError> {
    let t0 = std::time::Instant::now();
    let pr = Problem::of(design)?;
    // the current limit caps δ: I_tE + δ I_rated ≤ i_max
    let cap = (0..pr.i_max.len())
        .map(|i| {
            let xi_i = pr.xi[pr.current_rows[i]];
            if xi_i > 0.0 {
                (pr.i_max[i] - pr.i_eq[i]) / xi_i
            } else {
                f64::INFINITY
            }
        })
        .fold(f64::INFINITY, f64::min)
        .min(10.0);
    let reach = |c: &Candidate| 1.0 / (pr.xi.transpose() * &c.p * &pr.xi)[(0, 0)].sqrt();
    let total = iterations + 1;
    let first = solve(&pr, 0.0)?;
    progress(&format!(
        "solve 1 of {total} (delta = 0): reach {:.4} pu ({:.1} s)",
        reach(&first),
        t0.elapsed().as_secs_f64()
    ));
    let (mut lo, mut hi) = (0.0, reach(&first).min(0.999 * cap));
    let mut best = (0.0, first);
    for k in 0..iterations {
        let delta = 0.5 * (lo + hi);
        let Ok(c) = solve(&pr, delta) else {
            progress(&format!(
                "solve {} of {total} (delta = {delta:.4} pu): no solution ({:.1} s)",
                k + 2,
                t0.elapsed().as_secs_f64()
            ));
            hi = delta;
            continue;
        };
        let r = reach(&c);
        progress(&format!(
            "solve {} of {total} (delta = {delta:.4} pu): reach {r:.4} pu ({:.1} s)",
            k + 2,
            t0.elapsed().as_secs_f64()
        ));
        let step = r.min(delta);
        if recheck(&pr, &c).holds && step > best.0 {
            best = (step, c);
        }
        if r >= delta {
            lo = delta;
        } else {
            hi = delta;
        }
    }
    let (step, candidate) = best;
    let check = recheck(&pr, &candidate);
    let has_cpl = design.microgrid.dgs.iter().any(|d| d.load.p != 0.0);
    Ok(Certificate {
        step: certified_step(&pr, &candidate).max(0.0).min(step.max(0.0)),
        caveat: has_cpl.then(|| {
            "constant-power loads enter through their linearisation at the nominal voltage: not proved for the nonlinear load".to_string()
        }),
        problem: pr,
        candidate,
        check,
    })
}

/// Per state group: the smallest semi-axis of E(P)'s section, 1/√λmax(P_gg), and the
/// extent max_k √(P⁻¹)_kk.
fn groups(design: &Design, p: &DMatrix<f64>) -> (Map<String, Value>, Map<String, Value>) {
    let n = design.microgrid.n_dgs();
    let ns = p.nrows();
    let q = linalg::inverse_and_log_det(p).map(|(inv, _)| inv);
    let sets: [(&str, Vec<usize>); 4] = [
        ("voltage_v", (0..n).map(|i| 3 * i).collect()),
        ("current_a", (0..n).map(|i| 3 * i + 1).collect()),
        ("integrator_vs", (0..n).map(|i| 3 * i + 2).collect()),
        ("line_current_a", (3 * n..ns).collect()),
    ];
    let (mut semi, mut extent) = (Map::new(), Map::new());
    for (name, idx) in sets {
        if idx.is_empty() {
            continue;
        }
        let sub = DMatrix::from_fn(idx.len(), idx.len(), |a, b| p[(idx[a], idx[b])]);
        let lmax = linalg::symmetric_eigenvalues(&sub)
            .and_then(|e| e.last().copied())
            .unwrap_or(f64::NAN);
        semi.insert(name.into(), json!(1.0 / lmax.sqrt()));
        let ext = q
            .as_ref()
            .map(|q| idx.iter().map(|&k| q[(k, k)].sqrt()).fold(0.0, f64::max))
            .unwrap_or(f64::NAN);
        extent.insert(name.into(), json!(ext));
    }
    (semi, extent)
}

/// The design file's `limits` block (DESIGN-FORMAT.md) of a certificate, with the
/// anti-windup it certified (the design's tracking times).
pub fn limits_block(design: &Design, cert: &Certificate) -> Limits {
    let c = &cert.candidate;
    let (semi, extent) = groups(design, &c.p);
    let mut method = "generalised sector condition for the command dead zone with the back-calculation anti-windup (Tarbouriech et al. 2011, Lemma 1.6), Clarabel, re-checked by Cholesky and the exact ellipsoid bounds; the current limit as a state constraint never reached from the region; nominal loads, primary layers (secondary off), w = 0; overload = a constant-current load step at every DG".to_string();
    if let Some(cv) = &cert.caveat {
        method.push_str("; ");
        method.push_str(cv);
    }
    let mut extra = Map::new();
    extra.insert("load_step_pu".into(), json!(cert.step));
    extra.insert("load_margin_pu".into(), json!(c.delta));
    Limits {
        method,
        holds: cert.holds(),
        anti_windup: Some(AntiWindup {
            method: AntiWindupMethod::BackCalculation,
            t_aw: design.anti_windup_tracking(),
            extra: Default::default(),
        }),
        region: Some(Region {
            kind: RegionKind::Ellipsoid,
            p: Some(
                (0..c.p.nrows())
                    .map(|i| c.p.row(i).iter().copied().collect())
                    .collect(),
            ),
            min_semi_axis: Some(semi),
            extent: Some(extent),
            p_min_eig: Some(cert.check.p_min_eig),
            lmi_min_eig: Some(cert.check.lmi_min_eig),
            t_min: Some(cert.check.t_min),
            inclusion_max: Some(cert.check.inclusion_max),
            command_bound: Some(c.command_bound.clone()),
            current_bound: Some(c.current_bound.clone()),
            extra,
        }),
        overload_factor: Some(cert.problem.sharing_index + cert.step),
        extra: Default::default(),
    }
}

/// Bisection steps of [`certify`] that `synthesize` spends on the load margin.
pub const BISECTION_STEPS: usize = 4;

/// The `limits` block `synthesize` writes: the certificate's, or, when the LMIs cannot be
/// solved, a block that says so (`holds` false, no region) with the anti-windup kept.
pub fn design_block(design: &Design) -> Limits {
    design_block_with_progress(design, &mut |_| {})
}

/// [`design_block`], reporting each solve ([`certify_with_progress`]).
pub fn design_block_with_progress(design: &Design, progress: &mut dyn FnMut(&str)) -> Limits {
    match certify_with_progress(design, BISECTION_STEPS, progress) {
        Ok(cert) => limits_block(design, &cert),
        Err(e) => Limits {
            method: format!("generalised sector condition (no certificate: {e})"),
            holds: false,
            anti_windup: Some(AntiWindup {
                method: AntiWindupMethod::BackCalculation,
                t_aw: design.anti_windup_tracking(),
                extra: Default::default(),
            }),
            region: None,
            overload_factor: None,
            extra: Default::default(),
        },
    }
}

#[cfg(test)]
#[path = "saturation_tests.rs"]
mod tests;
