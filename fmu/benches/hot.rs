//! Criterion benches of the model's hot paths: `cargo bench -p dcmg-fmu --bench hot`.
//!
//! Per shipped microgrid (paper-4dg, paper-10dg), h = 1 ms, the parameters of
//! `common::parameters` (triple-pole PI, 40 V/pu consensus on physical neighbours):
//! * `cached_step`: one exact step with the step matrix already cached, through
//!   `Simulator::step` (parameters and inputs validated, cache key compared);
//! * `held_step`: the same step through `Simulator::step_again`, what fmi2DoStep runs while
//!   nothing was set since the last step (the FMU's steady-state cost, without the shell);
//! * `zoh_matrix`: the matrix-exponential build `zoh_step_matrix(A, h)` of the
//!   augmented system [[A, I], [0, 0]] (what a cache miss costs);
//! * `first_step`: a fresh `Simulator` and its first step (cache miss: build + step).

mod common;

use common::parameters;
use criterion::{criterion_group, criterion_main, Criterion};
use dcmg_fmu::model::expm::zoh_step_matrix;
use dcmg_fmu::model::{Inputs, Simulator, State};
use dcmg_fmu::Microgrid;
use std::hint::black_box;

fn setup(name: &str) -> (Microgrid, dcmg_fmu::model::Parameters, Inputs, State) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    let m = Microgrid::from_path(&root.join(format!("{name}.json"))).expect("shipped microgrid");
    let p = parameters(&m);
    let u = Inputs::from_microgrid(&m);
    let mut state = State::zeros(m.n_dgs(), m.n_lines());
    state.v = vec![m.v_nominal; m.n_dgs()];
    state.i_t = m.i_rated().iter().map(|i| 0.7 * i).collect();
    (m, p, u, state)
}

fn hot_paths(c: &mut Criterion) {
    let h = 1e-3;
    for name in ["paper-4dg", "paper-10dg"] {
        let (m, p, u, state0) = setup(name);
        let mut sim = Simulator::new(&m);
        let mut state = state0.clone();
        sim.step(&mut state, &p, &u, h).expect("step");
        c.bench_function(&format!("cached_step/{name}"), |b| {
            b.iter(|| black_box(sim.step(&mut state, &p, &u, h).expect("step")))
        });
        c.bench_function(&format!("held_step/{name}"), |b| {
            b.iter(|| {
                let stats = sim.step_again(&mut state, h).expect("held").expect("step");
                black_box(stats)
            })
        });
        let (a, _) = sim.linear_part(&p, &u).expect("shapes");
        c.bench_function(
            &format!("zoh_matrix/{name} ({}x{})", a.nrows(), a.ncols()),
            |b| b.iter(|| black_box(zoh_step_matrix(black_box(&a), h).expect("finite"))),
        );
        c.bench_function(&format!("first_step/{name}"), |b| {
            b.iter(|| {
                let mut sim = Simulator::new(&m);
                let mut s = state0.clone();
                black_box(sim.step(&mut s, &p, &u, h).expect("step"))
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(3));
    targets = hot_paths
}
criterion_main!(benches);
