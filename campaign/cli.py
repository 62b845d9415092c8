"""Command line: `python -m campaign run|report|one|bench …` (see `--help` of each)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys

from . import spec as spec_mod
from .store import StoreError


def _stop(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _run(args: argparse.Namespace) -> int:
    from . import runner

    # SIGTERM (and SIGINT, which a shell ignores in background jobs) stop a run cleanly: the
    # rows computed so far are written and the run is logged as interrupted (runner.run)
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    spec = spec_mod.load(args.spec)
    if args.output:
        spec = dataclasses.replace(spec, output=__import__("pathlib").Path(args.output).resolve())
    summary = runner.run(spec, scheduler=args.scheduler, workers=args.workers, progress_every_s=args.progress_every,
                         worker_grace_s=args.worker_grace)
    print(f"campaign: {summary.written} rows written ({summary.errors} errors), {summary.skipped} skipped, "
          f"{summary.seconds:.1f} s, output {spec.output}", file=sys.stderr)
    if spec.report is not None and not args.no_report and args.output is None:
        from . import report

        report.write(spec)
    return 0


def _one(args: argparse.Namespace) -> int:
    from . import report, runner

    spec = spec_mod.load(args.spec)
    row = runner.run_one(spec, args.dgs, args.seed, args.mode)
    clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
    print(json.dumps(clean, indent=1, default=str))
    found = report.failures(spec, row)
    for what in found:
        print(f"campaign: failure: {what}", file=sys.stderr)
    return 1 if found else 0


def _report(args: argparse.Namespace) -> int:
    from . import report

    spec = spec_mod.load(args.spec)
    path = report.write(spec)
    print(f"campaign: wrote {path}", file=sys.stderr)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from . import bench

    return bench.main(args)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m campaign", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="compute the missing rows of a campaign, then write its report")
    p.add_argument("spec", help="campaign spec (TOML)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://host:port), whose "
                   "scheduler and workers import this repository's `campaign` (campaign/README.md); "
                   "default: a LocalCluster on this machine")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--output", help="output folder instead of the spec's (then no report is written)")
    p.add_argument("--no-report", action="store_true", help="do not write the spec's report")
    p.add_argument("--progress-every", type=float, default=2.0, help="seconds between progress lines off a terminal "
                   "(also while no row finishes; 0: one line per finished row)")
    p.add_argument("--worker-grace", type=float, default=300.0, help="seconds without any worker connected after "
                   "which the run stops (exit 2; the rows written so far are kept)")
    p.set_defaults(func=_run)
    p = sub.add_parser("report", help="regenerate the spec's report (Markdown + figures) from its dataset")
    p.add_argument("spec")
    p.set_defaults(func=_report)
    p = sub.add_parser("one", help="compute one key in this process (no Dask, nothing written) and print its row")
    p.add_argument("spec")
    p.add_argument("--dgs", type=int, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--mode", required=True)
    p.set_defaults(func=_one)
    p = sub.add_parser("bench", help="campaign throughput with 1 and 2 workers, scheduler overhead per task")
    p.add_argument("--spec", default=None, help="spec of the throughput runs (default: campaign/bench.toml)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--tasks", type=int, default=2000, help="no-op tasks for the overhead measurement")
    p.set_defaults(func=_bench)
    args = parser.parse_args(argv)
    from .runner import NoWorkersError, SetupError

    try:
        return args.func(args)
    except (spec_mod.SpecError, StoreError, SetupError, NoWorkersError) as exc:
        print(f"campaign: error: {exc}", file=sys.stderr)
        return 2
    except (OSError, TimeoutError) as exc:  # e.g. no scheduler at --scheduler
        print(f"campaign: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"campaign: stopped ({exc or 'interrupt'}); the rows computed so far are kept, "
              "a re-run computes the rest", file=sys.stderr)
        return 130
