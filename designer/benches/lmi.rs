//! Criterion benches of the paper-mode LMI stages (assembly through `Lmi`/`MatExpr` plus
//! the Clarabel solve): `cargo bench -p dcmg-designer --bench lmi`.
//!
//! * `line_indices/paper-10dg`: the 24 line-lemma 2×2 LMIs;
//! * `local_design/paper-10dg DG1`: one Theorem 4 LMI (9×9 and 3×3 PSD cones, PI pattern);
//! * `local_designs/paper-10dg`: all ten as one block-diagonal solve (what paper mode runs);
//! * `global_design/paper-4dg`, `global_design/paper-10dg`: Theorem 3's W (one sparse PSD
//!   cone, chordal-decomposed by Clarabel, slack s·I), from the local and line indices
//!   computed once outside the loop;
//! * `assembly/W-shaped affine matrix`: the `MatExpr` block assembly alone at the 10-DG W
//!   size (206×206 with a 30×30 variable block), the part of Theorem 3 that is not Clarabel.

use criterion::{criterion_group, criterion_main, Criterion};
use dcmg_designer::lmi::{Affine, Lmi, MatExpr};
use dcmg_designer::settings::Validated;
use dcmg_designer::synthesis::paper::{self, PaperSettings};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;
use std::hint::black_box;

fn grid(name: &str) -> Microgrid {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    Microgrid::from_path(&root.join(format!("{name}.json"))).expect("shipped microgrid")
}

fn lmi_stages(c: &mut Criterion) {
    let s = Validated::<PaperSettings>::default();
    let m10 = grid("paper-10dg");
    c.bench_function("line_indices/paper-10dg", |b| {
        b.iter(|| black_box(paper::line_indices(&m10, s.nu_line).expect("lines")))
    });
    c.bench_function("local_design/paper-10dg DG1", |b| {
        b.iter(|| black_box(paper::local_design(&m10.dgs[0], s.epsilon).expect("local")))
    });
    c.bench_function("local_designs/paper-10dg", |b| {
        b.iter(|| black_box(paper::local_designs(&m10.dgs, s.epsilon).expect("local")))
    });
    for name in ["paper-4dg", "paper-10dg"] {
        let m = grid(name);
        let lines = paper::line_indices(&m, s.nu_line).expect("lines");
        let local: Vec<(f64, f64)> = paper::local_designs(&m.dgs, s.epsilon)
            .expect("local")
            .0
            .iter()
            .map(|l| (l.nu, l.rho))
            .collect();
        c.bench_function(&format!("global_design/{name}"), |b| {
            b.iter(|| black_box(paper::global_design(&m, &local, &lines, &s).expect("global")))
        });
    }
    let (nq, dim) = (30, 206);
    let constant = DMatrix::from_fn(dim, dim, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
    c.bench_function("assembly/W-shaped affine matrix 206x206", |b| {
        b.iter(|| {
            let mut lmi = Lmi::new();
            let mut q = MatExpr::zeros(nq, nq);
            for i in 0..nq {
                for j in 0..nq {
                    *q.get_mut(i, j) = Affine::var(lmi.scalar());
                }
            }
            let rest = dim - 2 * nq;
            let w = MatExpr::blocks(
                &[nq, rest, nq],
                &[nq, rest, nq],
                &[
                    vec![None, None, Some(q.clone())],
                    vec![None, None, None],
                    vec![
                        Some(q.transpose()),
                        None,
                        Some(q.add(&q.transpose()).scale(-1.0)),
                    ],
                ],
            )
            .add(&MatExpr::from_const(&constant));
            lmi.psd(w);
            black_box(lmi.n_vars())
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(3));
    targets = lmi_stages
}
criterion_main!(benches);
