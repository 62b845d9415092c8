"""Benchmarks of the campaign machinery: throughput and the scheduler's cost per task.

* Throughput: the campaign of `campaign/bench.toml` (or `--spec`) run from scratch on a
  LocalCluster of 1, then 2, … worker processes (one thread each), into a temporary
  folder; reported as microgrids per minute of wall time (every mode of a microgrid
  done), with the summed task times per stage.
* Scheduler overhead: `--tasks` no-op tasks (`_noop`) submitted with `client.map` and
  gathered; (wall time) / (tasks) is the per-task cost of scheduling, transfer and
  bookkeeping when the work itself is nothing.

Run: `.venv/bin/python -m campaign bench` (prints Markdown rows).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import tempfile
import time

import pyarrow.parquet as pq

from . import runner
from . import spec as spec_mod

HERE = pathlib.Path(__file__).resolve().parent


def _noop(x: int) -> int:
    return x


def overhead_ms(workers: int, tasks: int) -> float:
    """Wall time per no-op task (ms) on a LocalCluster of `workers` processes."""
    with runner.client_for(None, workers) as client:
        client.wait_for_workers(workers, timeout=120)
        client.gather(client.map(_noop, range(50), pure=False))  # warm up
        t0 = time.perf_counter()
        client.gather(client.map(_noop, range(tasks), pure=False))
        return (time.perf_counter() - t0) / tasks * 1e3


def throughput(spec: spec_mod.Spec, workers: int) -> dict[str, float]:
    """Microgrids per minute of a fresh run of `spec` on `workers` processes, and the mean
    worker seconds per microgrid in each stage."""
    with tempfile.TemporaryDirectory(prefix="dcmg-bench-") as tmp:
        s = dataclasses.replace(spec, output=pathlib.Path(tmp) / "out", report=None)
        summary = runner.run(s, workers=workers, stream=sys.stderr, progress_every_s=30.0)
        rows = pq.read_table(s.output).to_pylist()
    grids = len({(r["seed"], r["n_dgs"]) for r in rows})
    design_rows = {(r["seed"], r["n_dgs"], r["design"]): r for r in rows}.values()

    def mean(col, rs):
        vals = [r[col] for r in rs if r.get(col) is not None]
        return sum(vals) / max(1, grids)

    return {
        "workers": workers, "grids": grids, "rows": len(rows), "wall_s": summary.seconds,
        "grids_per_min": grids / summary.seconds * 60.0,
        "synthesize_s": mean("time_synthesize_s", design_rows), "secondary_s": mean("time_secondary_s", design_rows),
        "recheck_s": mean("time_recheck_s", design_rows), "simulate_s": mean("time_simulate_s", rows),
    }


def main(args: argparse.Namespace) -> int:
    spec = spec_mod.load(args.spec or HERE / "bench.toml")
    print("| workers | no-op tasks | scheduler overhead per task [ms] |")
    print("|---|---|---|")
    for w in args.workers:
        print(f"| {w} | {args.tasks} | {overhead_ms(w, args.tasks):.2f} |", flush=True)
    print()
    print("| workers | microgrids | rows | wall [s] | microgrids/min | per microgrid: synthesize / secondary / "
          "re-check / simulate [worker s] |")
    print("|---|---|---|---|---|---|")
    for w in args.workers:
        r = throughput(spec, w)
        print(f"| {w} | {r['grids']} | {r['rows']} | {r['wall_s']:.1f} | {r['grids_per_min']:.2f} | "
              f"{r['synthesize_s']:.2f} / {r['secondary_s']:.2f} / {r['recheck_s']:.2f} / {r['simulate_s']:.2f} |",
              flush=True)
    return 0
