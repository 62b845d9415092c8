//! The DC operating point the FMU starts in (`init.steady_state`).
//!
//! With the inputs held, the closed loop of the module documentation is
//!
//! ```text
//!   x' = F(x) = A x + c − n(x),      n_{V_i}(x) = P_Li g(V_i) / C_ti   (0 on every other row)
//! ```
//!
//! (A, c from [`Plant::affine`]; g(V) = 1/V for V ≥ V_th, V/V_th² below, as simulated). A
//! steady state is a root of F, except where F cannot decide:
//!
//! * a row of A that is zero with c_r = 0 has no dynamics (z_i with the secondary layer off
//!   or k = 0, δ outside droop mode or with `layers.distributed` off, v_i with `layers.local`
//!   off): the state keeps its start value, `x_r = x0_r`;
//! * with the secondary layer on, the z rows of one connected component C of the graph of
//!   the integral gains k_ij of the links that are up sum to zero (k is symmetric and, with
//!   ŷ = y, Σ_{i∈C} e_i = 0), so Σ_{i∈C} z_i is conserved: the first z row of each
//!   component is replaced by `Σ_{i∈C} z_i = Σ_{i∈C} z0_i`. The steady state is that of
//!   the continuous exchange (`u.y_hat = None`): at rest a sampled or delayed exchange
//!   holds ŷ = y, the same equations.
//!
//! That gives a square system `G(x) = M x − b − n(x) = 0`. Without constant-power loads it
//! is linear: one LU factorisation of M, the solve and one step of iterative refinement
//! with the same factors. With them, Newton's method from the design's equilibrium (V = V_r,
//! I_t = I_tE, I_l = Ī_E, v = 0) with the Jacobian `M − diag(P_Li g'(V_i) / C_ti)` on the V
//! rows, halving a step until the scaled residual decreases; converged when a full step
//! moves no state by more than 1e-12 of its scale (the error after it is its square).
//!
//! Every solve is on the equilibrated system (rows and columns scaled to a largest entry of
//! about 1, Ruiz's iteration), so that extreme but regular plant data (a 50 kΩ converter
//! resistance next to a 50 mΩ one) solve accurately. A singular system (the equilibrated
//! Jacobian at the start point has σ_min < 1e-12 σ_max) has no unique operating point; the error names the
//! mode, the layers, the states along the null direction and the gains that cause it when
//! it can tell (kI = 0 with the local layer on).
//!
//! May use: its siblings [`super::closed_loop`], [`super::equations`] (state indices), the
//! parent's types.

use super::closed_loop::Plant;
use super::equations::{int_index, v_index};
use super::{ControlMode, Inputs, ModelError, Parameters};
use nalgebra::{DMatrix, DVector};

/// Newton iterations at most (constant-power loads).
const MAX_NEWTON: usize = 50;
/// The equilibrated Jacobian is singular when σ_min < SINGULAR · σ_max.
const SINGULAR: f64 = 1e-12;
/// Converged when a full Newton step moves no state by more than this times its scale.
const STEP_TOL: f64 = 1e-12;

/// The steady state of `(p, u)`: `start` gives the states without dynamics and the
/// conserved sums, `guess` the start of Newton's iteration (used only with constant-power
/// loads), `scale` a typical magnitude per state (V, A, V·s). Vectors in the state order.
pub(crate) fn steady_state(
    plant: &Plant,
    p: &Parameters,
    u: &Inputs,
    start: &[f64],
    guess: &[f64],
    scale: &[f64],
) -> Result<Vec<f64>, ModelError> {
    // the continuous exchange's equations (module documentation)
    let continuous;
    let u = if u.y_hat.is_some() {
        continuous = Inputs {
            y_hat: None,
            ..u.clone()
        };
        &continuous
    } else {
        u
    };
    let (a, c) = plant.affine(p, u);
    let ns = a.nrows();
    let (m, b) = square_system(plant, p, u, &a, &c, start);
    let cpl: Vec<usize> = (0..plant.n).filter(|&i| u.load_p[i] != 0.0).collect();
    let v_th2 = p.cpl_v_th * p.cpl_v_th;
    // n(x) and its derivative on the V rows
    let load = |x: &[f64]| -> Vec<(usize, f64, f64)> {
        cpl.iter()
            .map(|&i| {
                let v = x[v_index(i)];
                let (g, dg) = if v >= p.cpl_v_th {
                    (1.0 / v, -1.0 / (v * v))
                } else {
                    (v / v_th2, 1.0 / v_th2)
                };
                let ct = p.plant.c_t[i];
                (v_index(i), u.load_p[i] * g / ct, u.load_p[i] * dg / ct)
            })
            .collect()
    };
    let residual = |x: &[f64]| -> DVector<f64> {
        let mut r = &m * DVector::from_column_slice(x) - &b;
        for (row, n, _) in load(x) {
            r[row] -= n;
        }
        r
    };
    let jacobian = |x: &[f64]| -> DMatrix<f64> {
        let mut j = m.clone();
        for (row, _, dn) in load(x) {
            j[(row, row)] -= dn;
        }
        j
    };
    let mut x: Vec<f64> = if cpl.is_empty() {
        start.to_vec()
    } else {
        guess.to_vec()
    };
    for r in 0..ns {
        if is_unit_row(&m, r) {
            x[r] = start[r];
        }
    }
    let j0 = jacobian(&x);
    let (dr, dc) = equilibrate(&j0);
    check_regular(plant, p, u, &j0, &dr, &dc)?;
    // every solve on the equilibrated system: (Dr J Dc) y = Dr r, x = Dc y
    let scaled = |j: &DMatrix<f64>| DMatrix::from_fn(ns, ns, |r, k| j[(r, k)] * dr[r] * dc[k]);
    let scaled_norm = |r: &DVector<f64>| {
        r.iter()
            .zip(dr.iter())
            .fold(0.0f64, |m, (v, w)| m.max((v * w).abs()))
    };
    let not_converged = |iterations: usize, r: f64| ModelError::NoSteadyState {
        reason: format!(
            "Newton's method from the design's equilibrium did not converge in {iterations} \
             iterations (scaled residual {r:.3e}) with constant-power loads {}: the network \
             may not deliver that power at any voltage",
            cpl.iter()
                .map(|&i| format!("{}.load.P = {} W", plant.dg_ids[i], u.load_p[i]))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    if cpl.is_empty() {
        let lu = scaled(&m).lu();
        for _ in 0..2 {
            let r = residual(&x).component_mul(&dr);
            let dy = lu.solve(&(-r)).ok_or_else(|| singular(plant, p, u, None))?;
            for ((xi, d), c) in x.iter_mut().zip(dy.iter()).zip(dc.iter()) {
                *xi += d * c;
            }
        }
    } else {
        let mut converged = false;
        for _ in 0..MAX_NEWTON {
            let r = residual(&x);
            let norm = scaled_norm(&r);
            let dx = match scaled(&jacobian(&x)).lu().solve(&(-r.component_mul(&dr))) {
                Some(dy) if dy.iter().all(|d| d.is_finite()) => dy.component_mul(&dc),
                _ => return Err(not_converged(MAX_NEWTON, norm)),
            };
            let small = dx.iter().zip(scale).all(|(d, s)| d.abs() <= STEP_TOL * s);
            let mut t = 1.0;
            loop {
                let trial: Vec<f64> = x.iter().zip(dx.iter()).map(|(xi, d)| xi + t * d).collect();
                let better = scaled_norm(&residual(&trial));
                if better <= norm || t < 1e-4 || small {
                    x = trial;
                    break;
                }
                t *= 0.5;
            }
            if small && t == 1.0 {
                converged = true;
                break;
            }
        }
        if !converged {
            let r = scaled_norm(&residual(&x));
            return Err(not_converged(MAX_NEWTON, r));
        }
    }
    if !x.iter().all(|v| v.is_finite()) {
        return Err(singular(plant, p, u, None));
    }
    Ok(x)
}

/// Is row r of M the unit row e_r (a state that keeps its start value)?
fn is_unit_row(m: &DMatrix<f64>, r: usize) -> bool {
    (0..m.ncols()).all(|k| m[(r, k)] == if k == r { 1.0 } else { 0.0 })
}

/// M and b of the module documentation: F's rows where they have dynamics, `x_r = x0_r`
/// where they have none, and the conserved sums of z per component of the secondary graph.
fn square_system(
    plant: &Plant,
    p: &Parameters,
    u: &Inputs,
    a: &DMatrix<f64>,
    c: &DVector<f64>,
    start: &[f64],
) -> (DMatrix<f64>, DVector<f64>) {
    let ns = a.nrows();
    let mut m = a.clone();
    let mut b = -c;
    let frozen: Vec<bool> = (0..ns)
        .map(|r| c[r] == 0.0 && a.row(r).iter().all(|v| *v == 0.0))
        .collect();
    for r in (0..ns).filter(|&r| frozen[r]) {
        m.row_mut(r).fill(0.0);
        m[(r, r)] = 1.0;
        b[r] = start[r];
    }
    if p.mode == ControlMode::Dissipativity && u.layers.secondary {
        let n = plant.n;
        // the integral gains of the links that are up: their graph's components
        let (gains, _) = p.secondary.matrices(n, &u.links_up);
        let mut seen = vec![false; n];
        for first in 0..n {
            if seen[first] || frozen[plant.iz(first)] {
                continue;
            }
            // the connected component of `first` among the DGs whose z has dynamics
            let mut component = vec![first];
            seen[first] = true;
            let mut k = 0;
            while k < component.len() {
                let i = component[k];
                for j in 0..n {
                    if !seen[j] && !frozen[plant.iz(j)] && gains[(i, j)] != 0.0 {
                        seen[j] = true;
                        component.push(j);
                    }
                }
                k += 1;
            }
            let row = plant.iz(first);
            m.row_mut(row).fill(0.0);
            b[row] = 0.0;
            for &i in &component {
                m[(row, plant.iz(i))] = 1.0;
                b[row] += start[plant.iz(i)];
            }
        }
    }
    (m, b)
}

/// Row and column scalings `(Dr, Dc)` that bring every row and column of `Dr J Dc` to a
/// largest entry of about 1 (Ruiz's iteration: divide by the square roots of the row and
/// column maxima until they are within 1e-3 of 1; a zero row or column stays zero).
fn equilibrate(j: &DMatrix<f64>) -> (DVector<f64>, DVector<f64>) {
    let n = j.nrows();
    let mut dr = DVector::from_element(n, 1.0);
    let mut dc = DVector::from_element(n, 1.0);
    for _ in 0..50 {
        let mut done = true;
        for r in 0..n {
            let w = (0..n).fold(0.0f64, |w, k| w.max((j[(r, k)] * dr[r] * dc[k]).abs()));
            if w > 0.0 {
                dr[r] /= w.sqrt();
                done &= (w - 1.0).abs() < 1e-3;
            }
        }
        for k in 0..n {
            let w = (0..n).fold(0.0f64, |w, r| w.max((j[(r, k)] * dr[r] * dc[k]).abs()));
            if w > 0.0 {
                dc[k] /= w.sqrt();
                done &= (w - 1.0).abs() < 1e-3;
            }
        }
        if done {
            break;
        }
    }
    (dr, dc)
}

/// Refuse a Jacobian that is singular after equilibration (module documentation).
fn check_regular(
    plant: &Plant,
    p: &Parameters,
    u: &Inputs,
    j: &DMatrix<f64>,
    dr: &DVector<f64>,
    dc: &DVector<f64>,
) -> Result<(), ModelError> {
    let ns = j.nrows();
    let eq = DMatrix::from_fn(ns, ns, |r, k| j[(r, k)] * dr[r] * dc[k]);
    let svd = eq.svd(false, true);
    let (imin, smin) =
        svd.singular_values
            .iter()
            .enumerate()
            .fold(
                (0, f64::INFINITY),
                |(bi, bs), (i, s)| {
                    if *s < bs {
                        (i, *s)
                    } else {
                        (bi, bs)
                    }
                },
            );
    let smax = svd.singular_values.max();
    if smin.is_finite() && smin >= SINGULAR * smax {
        return Ok(());
    }
    let null = svd
        .v_t
        .as_ref()
        .map(|vt| vt.row(imin).iter().copied().collect::<Vec<f64>>());
    Err(singular(plant, p, u, null.as_deref()))
}

/// The error for a singular system; `null` (scaled coordinates) names the undetermined
/// states when known.
fn singular(plant: &Plant, p: &Parameters, u: &Inputs, null: Option<&[f64]>) -> ModelError {
    let l = u.layers;
    let mode = match p.mode {
        ControlMode::Dissipativity => "control.mode = 1 (dissipativity)",
        ControlMode::Droop => "control.mode = 2 (droop)",
    };
    let on_off = |on: bool| if on { "on" } else { "off" };
    let mut reason = format!(
        "the DC equations are singular with {mode}, layers.steady_state {}, layers.local {}, \
         layers.distributed {}, layers.secondary {}",
        on_off(l.steady_state),
        on_off(l.local),
        on_off(l.distributed),
        on_off(l.secondary)
    );
    if let Some(v) = null {
        let peak = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let states: Vec<usize> = (0..v.len()).filter(|&k| v[k].abs() > 0.2 * peak).collect();
        reason.push_str(&format!(
            ": no unique value of {}",
            states
                .iter()
                .map(|&k| plant.state_name(k))
                .collect::<Vec<_>>()
                .join(", ")
        ));
        let no_integral: Vec<String> = (0..plant.n)
            .filter(|&i| l.local && p.ki[i] == 0.0 && states.contains(&int_index(i)))
            .map(|i| format!("{}.kI = 0", plant.dg_ids[i]))
            .collect();
        if !no_integral.is_empty() {
            reason.push_str(&format!(
                " ({} with layers.local on: that integrator has no steady state)",
                no_integral.join(", ")
            ));
        }
    }
    ModelError::NoSteadyState { reason }
}
