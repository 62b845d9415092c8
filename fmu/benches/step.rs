//! A criterion-free micro benchmark of the model core's step:
//! `cargo bench -p dcmg-fmu --bench step`.
//!
//! Per shipped microgrid, with the converter limits off (the ideal converters) and on: the
//! first exact step (matrix exponential of the augmented system; with the limits also the
//! no-limit certificate's coefficients), a cached exact step (one mat-vec), a held step
//! (`step_again`, what fmi2DoStep runs while nothing was set), and a step with
//! constant-power loads (adaptive Dormand–Prince), all at h = 1 ms, with triple-pole local
//! PI gains and consensus gains of 40 V/pu on every physical neighbour pair.
//! `DCMG_STEP_LIMITS=off` (or `on`) runs only that half.

mod common;

use common::parameters;
use dcmg_fmu::model::{Inputs, Simulator, State};
use dcmg_fmu::Microgrid;
use std::hint::black_box;
use std::time::{Duration, Instant};

fn per_step(total: Duration, steps: usize) -> String {
    format!("{:>9.2} µs", total.as_secs_f64() * 1e6 / steps as f64)
}

fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    for name in ["paper-4dg.json", "paper-10dg.json"] {
        let m = Microgrid::from_path(&root.join(name)).expect("shipped microgrid");
        for limits in [false, true] {
            if std::env::var("DCMG_STEP_LIMITS")
                .is_ok_and(|v| v != if limits { "on" } else { "off" })
            {
                continue;
            }
            let mut p = parameters(&m);
            p.limits.enabled = limits;
            let mut u = Inputs::from_microgrid(&m);
            let mut state = State::zeros(m.n_dgs(), m.n_lines());
            state.v = vec![m.v_nominal; m.n_dgs()];
            state.i_t = m.i_rated().iter().map(|i| 0.7 * i).collect();
            let h = 1e-3;

            let mut sim = Simulator::new(&m);
            let t0 = Instant::now();
            sim.step(&mut state, &p, &u, h).expect("step");
            let first = t0.elapsed();

            let steps = 20_000;
            let t0 = Instant::now();
            for _ in 0..steps {
                black_box(sim.step(&mut state, &p, &u, h).expect("step"));
            }
            let cached = t0.elapsed();

            let t0 = Instant::now();
            for _ in 0..steps {
                black_box(sim.step_again(&mut state, h).expect("held").expect("step"));
            }
            let held = t0.elapsed();

            u.load_p = vec![100.0; m.n_dgs()];
            let cpl_steps = 2_000;
            let mut substeps = 0;
            let t0 = Instant::now();
            for _ in 0..cpl_steps {
                substeps += black_box(sim.step(&mut state, &p, &u, h).expect("step")).substeps;
            }
            let cpl = t0.elapsed();

            println!(
                "{name:<16} limits {:<3} {:>3} states | first exact step {} | cached exact step {} | held step {} | CPL step {} ({:.1} substeps)",
                if limits { "on" } else { "off" },
                sim.n_states(),
                per_step(first, 1),
                per_step(cached, steps),
                per_step(held, steps),
                per_step(cpl, cpl_steps),
                substeps as f64 / cpl_steps as f64
            );
        }
    }
}
