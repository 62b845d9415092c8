//! Degenerate microgrids through every design mode.
//!
//! The inputs are the files of `tests/fixtures/degenerate/` (each a variation of
//! `examples/paper-4dg.json`; their `name` says what is degenerate). A microgrid the format
//! forbids (one DG, a zero inductance) must be refused by the parser with one line naming
//! the element and field. Every other one goes through `local`, `paper` and `certified`
//! synthesis; each mode must, without panicking and within a time limit, either
//!
//! * fail with one single-line [`DesignError`] naming its stage (`equilibrium`, `lines`,
//!   `local`, `global`), or
//! * return a design whose claims are true, checked here from the file: the design file
//!   parses back (the FMU would load it); the equilibrium satisfies the steady-state
//!   equations (KCL at every DG `I_t = Y V + I_L + B i`, Ohm on every line `R i = Bᵀ V`,
//!   proportional sharing `I_t = I_s I_rated`, `V` in the band) up to a relative 1e-6; the
//!   reported `max_real_eig` equals (relative 1e-6) the spectral abscissa of the error
//!   system rebuilt from the file's gains; and if `certificate.holds`, that abscissa is
//!   negative and every reported H∞ value is finite and below its γ.
//!
//! The abscissa is computed by nalgebra's QR iteration, not the designer's faer Schur
//! form, on the matrix balanced by the designer's own `linalg::balance` (without balancing
//! no QR iteration is accurate on the 1 nH grids). The balancing is thus shared with the
//! designer; the check that shares nothing with it is numpy's `eigvals` (LAPACK's own
//! balancing and QR) on the error system rebuilt in Python, in
//! `tests/python/test_reliability_designer.py`.
//!
//! Physically impossible demands (loads above the total rating, a voltage band of zero or
//! 2 µV width while sharing needs about 13 mV across the lines) must fail at the
//! `equilibrium` stage.

use dcmg_designer::linalg::balance;
use dcmg_designer::settings::Validated;
use dcmg_designer::synthesis::{self, Settings};
use dcmg_designer::DesignError;
use dcmg_fmu::design::Design;
use dcmg_fmu::model::equations::{error_system, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::{DMatrix, DVector};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

const STAGES: [&str; 4] = ["equilibrium", "lines", "local", "global"];
/// Per mode and microgrid: a guard against a hanging stage, far above a normal run.
const TIME_LIMIT: Duration = Duration::from_secs(60);

fn path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/degenerate")
        .join(format!("{name}.json"))
}

fn load(name: &str) -> Microgrid {
    Microgrid::from_path(&path(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[derive(Debug, Clone, Copy)]
enum Mode {
    Local,
    Paper,
    Certified,
}

fn synthesize(microgrid: &Microgrid, mode: Mode) -> Result<Design, DesignError> {
    let mut quiet = |_: &str, _: f64, _: &str| {};
    let mode = match mode {
        Mode::Local => synthesis::Mode::Local,
        Mode::Paper => synthesis::Mode::Paper(Validated::default()),
        Mode::Certified => synthesis::Mode::Certified(Validated::default()),
    };
    let settings = Settings {
        equilibrium: Validated::default(),
        mode,
    };
    synthesis::design(microgrid, &settings, &mut quiet)
}

/// The outcome of one mode: a design, a design error, or a panic / time-out (as text).
enum Outcome {
    Design(Box<Design>),
    Refused(DesignError),
    Broken(String),
}

fn run(microgrid: &Microgrid, mode: Mode) -> (Outcome, f64) {
    let (tx, rx) = mpsc::channel();
    let mg = microgrid.clone();
    let start = Instant::now();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(|| synthesize(&mg, mode));
        let _ = tx.send(r);
    });
    let outcome = match rx.recv_timeout(TIME_LIMIT) {
        Ok(Ok(Ok(d))) => Outcome::Design(Box::new(d)),
        Ok(Ok(Err(e))) => Outcome::Refused(e),
        Ok(Err(panic)) => Outcome::Broken(format!(
            "panicked: {}",
            panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default()
        )),
        Err(_) => Outcome::Broken(format!("no answer within {TIME_LIMIT:?}")),
    };
    (outcome, start.elapsed().as_secs_f64())
}

/// `max Re λ(A)` by nalgebra's eigenvalues of the balanced matrix (see the module
/// documentation); NaN for a non-finite matrix.
fn spectral_abscissa(a: &DMatrix<f64>) -> f64 {
    if a.iter().any(|x| !x.is_finite()) {
        return f64::NAN;
    }
    balance(a)
        .complex_eigenvalues()
        .iter()
        .map(|z| z.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

fn close(a: f64, b: f64, rel: f64, scale: f64) -> bool {
    (a - b).abs() <= rel * scale.max(a.abs()).max(b.abs())
}

/// Every claim of `d` that can be checked from the file, independently of the designer.
fn truthful(microgrid: &Microgrid, d: &Design) -> Result<(), String> {
    let text = d.to_json_pretty();
    let back = Design::from_json_str(&text, "design.json")
        .map_err(|e| format!("the written design does not parse back: {e}"))?;
    let n = microgrid.n_dgs();
    // Equilibrium: the plant's steady state (KCL, Ohm, sharing, band).
    let e = &back.equilibrium;
    let v = DVector::from_column_slice(&e.v_ref);
    let it = DVector::from_column_slice(&e.i_t);
    let il = DVector::from_column_slice(&e.i_line);
    if v.len() != n || it.len() != n || il.len() != microgrid.n_lines() {
        return Err("equilibrium vectors have the wrong lengths".into());
    }
    if !(v
        .iter()
        .chain(it.iter())
        .chain(il.iter())
        .all(|x| x.is_finite())
        && e.i_s.is_finite())
    {
        return Err("equilibrium has non-finite entries".into());
    }
    let b = microgrid.incidence();
    let rated = microgrid.i_rated();
    let current_scale = rated.amax().max(it.amax());
    let kcl =
        &it - microgrid.load_conductance().component_mul(&v) - microgrid.load_current() - &b * &il;
    let r_line = DVector::from_iterator(microgrid.n_lines(), microgrid.lines.iter().map(|l| l.r));
    let ohm = r_line.component_mul(&il) - b.transpose() * &v;
    let sharing = &it - &rated * e.i_s;
    let (vmin, vmax, vn) = (microgrid.v_min, microgrid.v_max, microgrid.v_nominal);
    let tol = 1e-6;
    if kcl.amax() > tol * current_scale {
        return Err(format!("equilibrium violates KCL by {:.3e} A", kcl.amax()));
    }
    if ohm.amax() > tol * vn {
        return Err(format!(
            "equilibrium violates the line law by {:.3e} V",
            ohm.amax()
        ));
    }
    if sharing.amax() > tol * current_scale {
        return Err(format!(
            "I_t is not I_s I_rated: off by {:.3e} A",
            sharing.amax()
        ));
    }
    if v.iter()
        .any(|x| *x < vmin - tol * vn || *x > vmax + tol * vn)
    {
        return Err(format!("V_r {v:?} leaves the band [{vmin}, {vmax}]"));
    }
    // Closed loop rebuilt from the file's gains.
    let gains = Gains {
        kp: back.kp(),
        ki: back.ki(),
        kc: back.kc(),
        k: back.k_matrix(),
    };
    if gains
        .kp
        .iter()
        .chain(&gains.ki)
        .chain(gains.k.iter())
        .any(|x| !x.is_finite())
    {
        return Err("non-finite gains".into());
    }
    let abscissa = spectral_abscissa(&error_system(microgrid, &gains).A);
    let c = &back.certificate;
    let scale = error_system(microgrid, &gains).A.amax();
    if !(abscissa.is_finite() && close(c.max_real_eig, abscissa, 1e-6, 1e-9 * scale)) {
        return Err(format!(
            "max_real_eig {} but the rebuilt loop has {abscissa}",
            c.max_real_eig
        ));
    }
    if c.holds {
        if abscissa >= 0.0 {
            return Err(format!("certificate holds but max Re(eig) = {abscissa}"));
        }
        for (name, h, g) in [
            ("performance", c.hinf_performance, c.gamma),
            ("all states", c.hinf_norm, c.gamma_all),
        ] {
            if let Some(h) = h {
                if !h.is_finite() {
                    return Err(format!("certificate holds with H-inf {name} = {h}"));
                }
                if let Some(g) = g {
                    if !(g.is_finite() && h <= g * (1.0 + 1e-6)) {
                        return Err(format!(
                            "certificate holds with {name} H-inf {h} > gamma {g}"
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

fn clear(e: &DesignError) -> Result<(), String> {
    let text = e.to_string();
    if text.trim().is_empty() || text.contains('\n') {
        return Err(format!("not one line: {text:?}"));
    }
    match e {
        DesignError::Infeasible { stage, .. } | DesignError::Solver { stage, .. }
            if STAGES.contains(stage) =>
        {
            Ok(())
        }
        other => Err(format!("no known stage in {other:?}")),
    }
}

/// Run every mode on fixture `name`; `must_fail_at`: the stage physics forces.
fn check(name: &str, must_fail_at: Option<&str>) {
    let microgrid = load(name);
    let mut problems = Vec::new();
    for mode in [Mode::Local, Mode::Paper, Mode::Certified] {
        let (outcome, seconds) = run(&microgrid, mode);
        let verdict = match &outcome {
            Outcome::Design(d) => match (must_fail_at, truthful(&microgrid, d)) {
                (Some(stage), _) => Err(format!("a design although {stage} must fail")),
                (None, r) => r.map(|_| {
                    format!(
                        "design, certificate {}, max Re(eig) {:.3e}",
                        if d.certificate.holds {
                            "holds"
                        } else {
                            "does not hold"
                        },
                        d.certificate.max_real_eig
                    )
                }),
            },
            Outcome::Refused(e) => clear(e).and_then(|_| match (must_fail_at, e) {
                (
                    Some(want),
                    DesignError::Infeasible { stage, .. } | DesignError::Solver { stage, .. },
                ) if *stage != want => Err(format!("failed at {stage}, not {want}: {e}")),
                _ => Ok(format!("refused: {e}")),
            }),
            Outcome::Broken(why) => Err(why.clone()),
        };
        match verdict {
            Ok(v) => eprintln!("{name} {mode:?} ({seconds:.2} s): {v}"),
            Err(p) => {
                eprintln!("{name} {mode:?} ({seconds:.2} s): PROBLEM {p}");
                problems.push(format!("{mode:?}: {p}"));
            }
        }
    }
    assert!(problems.is_empty(), "{name}: {problems:#?}");
}

#[test]
fn forbidden_microgrids_are_refused_with_one_line_naming_the_field() {
    for (name, expect) in [
        ("one-dg", "dgs must list at least 2 DGs"),
        ("zero-line-inductance", "L1.l must be > 0"),
        ("zero-converter-inductance", "DG2.l_t must be > 0"),
    ] {
        let e = Microgrid::from_path(&path(name))
            .expect_err(name)
            .to_string();
        assert!(!e.contains('\n'), "{name}: {e:?}");
        assert!(e.contains(expect), "{name}: {e:?} does not say {expect:?}");
    }
}

#[test]
fn parallel_lines() {
    check("parallel-lines", None);
}

/// 1 nH inductances put entries of 1e19 next to 1e-2 in A; the designer's eigenvalues are
/// computed on the balanced matrix, so its max_real_eig agrees with nalgebra's (and with
/// numpy's in the Python test).
#[test]
fn tiny_inductances_everywhere() {
    check("tiny-inductances", None);
}

#[test]
fn one_tiny_inductance() {
    check("one-tiny-inductance", None);
}

#[test]
fn ratings_a_million_times_apart() {
    check("extreme-ratings", None);
}

#[test]
fn impedances_a_million_times_off() {
    check("extreme-impedances", None);
}

#[test]
fn loads_beyond_the_total_rating() {
    check("overload", Some("equilibrium"));
}

#[test]
fn one_load_beyond_its_dg_but_within_the_total_rating() {
    check("overload-one-dg", None);
}

#[test]
fn a_band_of_zero_width() {
    check("band-zero", Some("equilibrium"));
}

#[test]
fn a_band_of_two_microvolts() {
    // Sharing needs about 13 mV of voltage difference across the lines.
    check("band-1e-6", Some("equilibrium"));
}

#[test]
fn no_impedance_loads() {
    check("no-impedance-loads", None);
}

#[test]
fn no_loads_at_all() {
    check("no-loads", None);
}
