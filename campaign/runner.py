"""Run a campaign on Dask distributed: a LocalCluster by default, or an existing cluster.

For every key (seed, N, mode) not yet in the output folder, the client submits the
design task of (N, seed, the mode's design recipe) — once, shared by the modes that use
the same recipe — and the mode's row task depending on it (campaign.tasks). Dask moves
the design's bytes to the row task; a worker that dies loses its tasks and results, and
the scheduler re-runs them elsewhere (a design whose result was lost is recomputed from
its lineage). The client is the only writer of rows (campaign.store): it writes each
row when its future completes, once. A row task that raises (a bug, or Dask's
KilledWorker after a task has killed `distributed.scheduler.allowed-failures` workers)
is recorded as an error row with stage `dask`; a scheduler that cannot import the
`campaign` package (it deserialises the task graph, whose functions and arguments are
campaign objects) and a worker without the `dcmg` binary or the Python packages are
set-up problems: checked on the scheduler (`scheduler_preflight`, run there with
`Client.run_on_scheduler`) and on every worker (`preflight`) before anything is
submitted, they stop the run (SetupError) and are never recorded as rows. A cluster
that loses every worker for good stops the run after `worker_grace_s` (NoWorkersError),
the rows written so far kept.

Designs go in larger N first (the longest tasks start first), at most one per worker
thread in flight; row tasks have the higher priority, so that a finished design is
simulated and released before the next design starts (`_submit_and_collect`).

May use: campaign.tasks, campaign.store, campaign.progress, distributed.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import logging
import os
import pathlib
import secrets
import sys
import time
from typing import Any, Iterator, TextIO

from . import dcmgbin, tasks
from .progress import Progress
from .spec import Spec
from .store import Store


class SetupError(RuntimeError):
    """The scheduler or a worker cannot run campaign tasks (missing packages, no dcmg binary)."""


class NoWorkersError(RuntimeError):
    """Rows are still to compute but no worker has been connected to the scheduler for
    `worker_grace_s` seconds (every worker died or was stopped, and none came back)."""


#: Seconds between the run's looks at the scheduler's worker list while it waits.
WORKER_POLL_S = 2.0


@dataclasses.dataclass
class RunSummary:
    """What a run did: rows written now, rows skipped as already done, error rows, wall time (s)."""

    total: int
    skipped: int
    written: int
    errors: int
    seconds: float
    workers: int


def preflight() -> dict[str, str]:
    """Run on every worker: the dcmg binary and version, and the simulation imports."""
    from . import scenarios  # noqa: F401 - fmpy and experiments/ must import

    return {"dcmg": str(dcmgbin.locate()), "version": dcmgbin.version(), "python": sys.executable}


def scheduler_preflight() -> dict[str, str]:
    """Run on the scheduler: the modules of the task graph's functions and arguments
    (campaign.tasks, campaign.spec) import there. The scheduler runs no task, so it needs
    neither the dcmg binary nor fmpy."""
    from . import spec, tasks  # noqa: F401 - what unpickling the task graph imports

    return {"python": sys.executable, "version": sys.version.split()[0]}


SCHEDULER_HELP = ("the scheduler deserialises the task graph, so it needs this repository's `campaign` package "
                  "importable: start `dask scheduler` with PYTHONPATH=/path/to/repo and the venv of "
                  "tests/python/requirements.txt (campaign/README.md, \"Where it runs\")")


def check_cluster(client: Any) -> dict[str, Any]:
    """`scheduler_preflight` on the scheduler, then `preflight` on every worker; SetupError
    naming the first that fails (nothing has been submitted then). Returns the workers'
    answers."""
    try:
        client.run_on_scheduler(scheduler_preflight)
    except Exception as exc:  # noqa: BLE001 - whatever the scheduler raises, it cannot run the campaign
        raise SetupError(f"the scheduler at {client.scheduler.address} cannot run campaign tasks: "
                         f"{type(exc).__name__}: {exc}; {SCHEDULER_HELP}") from exc
    client.wait_for_workers(1, timeout=120)
    checks = client.run(preflight, on_error="return")
    bad = {w: r for w, r in checks.items() if isinstance(r, BaseException)}
    if bad:
        raise SetupError("workers cannot run campaign tasks: " + "; ".join(f"{w}: {r}" for w, r in bad.items()))
    return checks


@contextlib.contextmanager
def client_for(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A distributed Client: of the cluster at `scheduler`, or of a new LocalCluster of
    `workers` single-threaded worker processes on 127.0.0.1 (default: one per core). Every
    server binds 127.0.0.1 on a free port, the scheduler's HTTP endpoint (health checks;
    the dashboard itself needs bokeh, which is not installed) included."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, timeout=30) as client:
            yield client
        return
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    n = workers or os.cpu_count() or 1
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", scheduler_port=0, silence_logs=logging.ERROR) as cluster:
        with Client(cluster) as client:
            yield client


def _error_row(key: tuple[int, int, str], design: str, exc: BaseException) -> dict[str, Any]:
    seed, n, mode = key
    return {"seed": seed, "n_dgs": n, "mode": mode, "design": design, "status": "error", "stage": "dask",
            "error": f"{type(exc).__name__}: {exc}"[:2000]}


def run(spec: Spec, scheduler: str | None = None, workers: int | None = None,
        stream: TextIO | None = None, progress_every_s: float = 2.0,
        worker_grace_s: float = 300.0) -> RunSummary:
    """Compute every missing row of `spec` and append it to `spec.output` (module doc).
    Raises NoWorkersError when no worker has been connected for `worker_grace_s` seconds
    while rows are missing (the rows written so far are kept; a re-run computes the rest)."""
    stream = stream or sys.stderr
    started = time.monotonic()
    with Store(spec) as store:
        keys = spec.keys()
        todo = [k for k in keys if k not in store.done]
        if not todo:
            stream.write(f"campaign: all {len(keys)} rows of {spec.output} are done; nothing to do\n")
            return RunSummary(len(keys), len(keys), 0, 0, time.monotonic() - started, 0)
        if len(todo) < len(keys):
            stream.write(f"campaign: {len(keys) - len(todo)} of {len(keys)} rows already done, skipping them\n")
        with client_for(scheduler, workers) as client:
            checks = check_cluster(client)
            stream.write(f"campaign: {len(todo)} rows on {len(checks)} workers "
                         f"({', '.join(sorted({r['version'] for r in checks.values()}))})\n")
            begun, wall = time.time(), time.monotonic()
            outcome = "interrupted"
            try:
                summary = _submit_and_collect(client, spec, todo, store, stream, progress_every_s,
                                              worker_grace_s)
                outcome = "finished"
            finally:
                store.flush()
                log_run(spec.output, {"started": begun, "seconds": time.monotonic() - wall,
                                      "workers": len(checks), "rows": store.written, "outcome": outcome,
                                      "scheduler": scheduler or "LocalCluster"})
            summary.workers = len(checks)
        summary.skipped = len(keys) - len(todo)
        summary.total = len(keys)
    summary.seconds = time.monotonic() - started
    return summary


def _plan(spec: Spec, todo: list[tuple[int, int, str]]) -> list[tuple[tuple[int, int, str], Any, list[Any]]]:
    """The missing keys grouped by design: (design key (N, seed, recipe), recipe, [(row key,
    mode)]), larger N first (the longest tasks start first), then by seed."""
    plan: dict[tuple[int, int, str], tuple[Any, list[Any]]] = {}
    for key in todo:
        seed, n, mode_name = key
        mode = spec.mode(mode_name)
        recipe = spec.designs[mode.design]
        plan.setdefault((n, seed, recipe.name), (recipe, []))[1].append((key, mode))
    return [(dkey, recipe, rows) for dkey, (recipe, rows) in sorted(plan.items(), key=lambda kv: (-kv[0][0], kv[0][1]))]


def _threads(client: Any) -> int:
    """Worker threads the scheduler has now (0 without workers, or when it cannot be asked)."""
    try:
        return sum(client.nthreads().values())
    except Exception:  # noqa: BLE001 - a scheduler that does not answer has no threads for us
        return 0


def _submit_and_collect(client: Any, spec: Spec, todo: list[tuple[int, int, str]], store: Store,
                        stream: TextIO, progress_every_s: float, worker_grace_s: float) -> RunSummary:
    """Submit the rows' tasks and write each row as it comes.

    Designs are submitted a few at a time: at most one per worker thread is in flight
    (submitted and not finished), each with its row tasks; when one finishes, the next
    design of the plan goes in. Submitting every design up front let a worker queue the
    next design before the scheduler had made the finished design's rows ready, so on one
    worker each row waited a whole design (up to an hour at N = 30) and a run stopped
    early lost rows whose design was done. Now the finished design's rows (higher
    priority) are on the worker before the next design is submitted. Workers that join
    later are used at the next look at the worker list.

    While no result is ready the progress line is repeated (`Progress.tick`: rows of a
    large grid take most of an hour) and the scheduler's workers are counted every
    WORKER_POLL_S: a cluster left without workers for `worker_grace_s` ends the run with
    NoWorkersError instead of waiting for ever (a LocalCluster's nanny replaces a dead
    worker within seconds; workers frozen past the scheduler's timeout, by a suspended
    machine or SIGSTOP, are dropped for good)."""
    from distributed import as_completed

    token = secrets.token_hex(3)
    queue = collections.deque(_plan(spec, todo))
    rows: dict[Any, tuple[tuple[int, int, str], str]] = {}
    in_flight: set[str] = set()  # keys of the designs submitted and not finished
    ac = as_completed()

    def top_up(threads: int) -> None:
        while queue and len(in_flight) < max(1, threads):
            (n, seed, _), recipe, keys = queue.popleft()
            design = client.submit(
                tasks.design_task, n, seed, recipe, spec.radius, spread=spec.spread, check=dict(spec.check),
                timeout=spec.synthesize_timeout, key=f"design-{recipe.name}-n{n}-s{seed}-{token}", priority=n)
            in_flight.add(design.key)
            ac.add(design)
            for key, mode in keys:
                fut = client.submit(tasks.row_task, design, n, seed, mode, list(spec.scenarios), spec.step,
                                    key=f"row-{mode.name}-n{n}-s{seed}-{token}", priority=1000 + n)
                rows[fut] = (key, recipe.name)
                ac.add(fut)

    top_up(_threads(client))
    progress = Progress(len(todo), len(spec.modes), stream, every_s=progress_every_s)
    progress.show(force=True)
    errors = 0
    polled = seen = time.monotonic()
    while not ac.is_empty() or queue:
        if not ac.has_ready():
            store.tick()
            progress.tick()
            now = time.monotonic()
            if now - polled >= WORKER_POLL_S:
                polled = now
                threads = _threads(client)
                if threads:
                    seen = now
                    top_up(threads)
                elif now - seen >= worker_grace_s:
                    raise NoWorkersError(
                        f"no worker has been connected to the scheduler for {now - seen:.0f} s with "
                        f"{len(rows) + sum(len(k) for _, _, k in queue)} rows still to compute; the rows "
                        "written so far are kept, a re-run (with workers) computes the rest")
            time.sleep(0.1)
            continue
        for fut in ac.next_batch(block=False):
            if fut.key in in_flight:
                # a design: its row tasks hold it on the scheduler; its failure is theirs to report
                in_flight.discard(fut.key)
                fut.release()
                continue
            key, design = rows.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - Dask failures become error rows
                row = _error_row(key, design, exc)
            fut.release()
            if store.add(row):
                is_error = row.get("status") == "error"
                errors += int(is_error)
                progress.update(error=is_error)
        top_up(_threads(client))
    store.flush()
    progress.finish()
    return RunSummary(total=0, skipped=0, written=store.written, errors=errors, seconds=0.0, workers=0)


RUNS_LOG = "runs.jsonl"


def log_run(folder: pathlib.Path | str, record: dict[str, Any]) -> None:
    """Append one run's record (start as Unix time, wall seconds, workers, rows written,
    finished or interrupted) to the folder's `runs.jsonl`: a campaign computed over several
    runs states its wall time as their sum (campaign.report)."""
    with open(pathlib.Path(folder) / RUNS_LOG, "a") as f:
        f.write(json.dumps(record) + "\n")


def read_runs(folder: pathlib.Path | str) -> list[dict[str, Any]]:
    """The records of `log_run` (none for a folder without a log; a torn last line is skipped)."""
    path = pathlib.Path(folder) / RUNS_LOG
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def run_one(spec: Spec, n: int, seed: int, mode_name: str) -> dict[str, Any]:
    """The row of one key, computed in this process without Dask and without writing it
    (to reproduce a failure)."""
    mode = spec.mode(mode_name)
    recipe = spec.designs[mode.design]
    design = tasks.design_task(n, seed, recipe, spec.radius, spread=spec.spread, check=dict(spec.check),
                               timeout=spec.synthesize_timeout)
    return tasks.row_task(design, n, seed, mode, list(spec.scenarios), spec.step)
