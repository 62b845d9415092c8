"""The validation campaign on Dask (campaign/): a real scheduler and two workers on
127.0.0.1, a worker killed in the middle of a task, every key written exactly once and
results identical to a LocalCluster run; a scheduler that cannot import `campaign` stops
the run before any row; re-runs do no work; foreign or corrupt Parquet files are refused
and left alone.

The campaign is tests/python/fixtures/campaign-small.toml (12 microgrids of 2 and 3 DGs,
modes nominal and droop, scenarios of 1.2 s).
"""

from __future__ import annotations

import collections
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import psutil
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from campaign import spec as spec_mod
from campaign import store

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"
SMALL = ROOT / "tests" / "python" / "fixtures" / "campaign-small.toml"
DASK = pathlib.Path(sys.executable).parent / "dask"

pytestmark = pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(PYTHONPATH=str(ROOT), DCMG=str(DCMG), OPENBLAS_NUM_THREADS="1")
    return env


def _spec_copy(tmp: pathlib.Path, output: str = "out") -> pathlib.Path:
    """The small campaign's spec with its output folder inside `tmp`."""
    text = SMALL.read_text().replace('output = "out/campaign-small"', f'output = "{output}"')
    path = tmp / "small.toml"
    path.write_text(text)
    return path


def _campaign(*args: str, cwd: pathlib.Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "campaign", *args], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=600)


def _rows(folder: pathlib.Path) -> list[dict]:
    """Every row of every part, read with pyarrow directly (not through campaign.store)."""
    tables = [pq.read_table(p) for p in sorted(folder.glob("*.parquet"))]
    return pa.concat_tables([t.replace_schema_metadata(None) for t in tables]).to_pylist()


def _rows_done(lines: list[str]) -> int:
    """Rows done in the last progress line (`campaign: K/24 rows, …`) of a run's stderr."""
    done = [ln for ln in lines if "/24 rows" in ln]
    return int(done[-1].split("campaign: ")[1].split("/")[0]) if done else 0


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) and math.isnan(b):
            return True
        if math.isinf(a) or math.isinf(b):
            return a == b
        return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))
    return a == b


class _Cluster:
    """`dask scheduler` and `dask worker` processes (no nanny, one thread each), every
    server on 127.0.0.1 at a free port, started as the README says (the scheduler with the
    repository on PYTHONPATH unless `scheduler_env` says otherwise). A context manager:
    every process it started is stopped on exit, killed if it does not stop."""

    def __init__(self, tmp: pathlib.Path, workers=("wA", "wB"), scheduler_env: dict[str, str] | None = None):
        self.tmp = tmp
        self.workers = workers
        self.scheduler_env = scheduler_env
        self.procs: dict[str, subprocess.Popen] = {}
        self.address = ""

    def __enter__(self) -> "_Cluster":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _start(self, name: str, args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        with open(self.tmp / f"{name}.log", "w") as log:
            proc = subprocess.Popen([str(DASK), *args], cwd=self.tmp, env=env or _env(), stdout=log,
                                    stderr=subprocess.STDOUT)
        self.procs[name] = proc
        return proc

    def start(self) -> None:
        sched_file = self.tmp / "scheduler.json"
        self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                  "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)],
                    env=self.scheduler_env)
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            assert self.procs["scheduler"].poll() is None, (self.tmp / "scheduler.log").read_text()
            time.sleep(0.1)
        self.address = json.loads(sched_file.read_text())["address"]
        assert self.address.startswith("tcp://127.0.0.1:")
        for name in self.workers:
            self._start(name, ["worker", self.address, "--host", "127.0.0.1", "--no-dashboard",
                               "--dashboard-address", "127.0.0.1:0", "--no-nanny", "--nthreads", "1",
                               "--name", name])

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=20)


def _stop(proc: subprocess.Popen) -> None:
    """End a campaign subprocess this test started, if it still runs."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=30)


def _listening_ports_bind_loopback(pids: list[int]) -> bool:
    for pid in pids:
        for conn in psutil.Process(pid).net_connections(kind="inet"):
            if conn.status == psutil.CONN_LISTEN and conn.laddr.ip != "127.0.0.1":
                return False
    return True


def _dcmg_children(proc: psutil.Process) -> list[psutil.Process]:
    """The dcmg processes among `proc`'s children. A child may exit between the listing and
    the look at its name (a dcmg call that just finished): it is not busy, so it is left out."""
    busy = []
    for child in proc.children():
        try:
            if child.name() == "dcmg":
                busy.append(child)
        except psutil.NoSuchProcess:
            pass
    return busy


def test_distributed_campaign_survives_a_killed_worker_and_matches_local(tmp_path):
    """A real `dask scheduler` and two `dask worker` processes; one worker is SIGKILLed
    while it runs a dcmg call of one of its tasks. Every key is written exactly once, by
    the surviving worker where the killed one lost its work, with the values a
    LocalCluster run computes. Bounded: 240 s for the cluster run."""
    spec_path = _spec_copy(tmp_path)
    spec = spec_mod.load(spec_path)
    keys = spec.keys()
    assert len(keys) == 24 and len({(s, n) for s, n, _ in keys}) == 12
    with _Cluster(tmp_path) as cluster:
        proc = subprocess.Popen([sys.executable, "-m", "campaign", "run", str(spec_path), "--scheduler",
                                 cluster.address, "--progress-every", "0"], cwd=tmp_path, env=_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            lines: list[str] = []
            reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
            reader.start()
            victim = psutil.Process(cluster.procs["wA"].pid)
            killed_at = None
            deadline = time.monotonic() + 240
            while proc.poll() is None and time.monotonic() < deadline:
                count = _rows_done(lines)
                busy = _dcmg_children(victim) if killed_at is None else []
                if killed_at is None and count >= 1 and busy:
                    assert _listening_ports_bind_loopback([p.pid for p in cluster.procs.values()])
                    victim.send_signal(signal.SIGKILL)  # in the middle of a dcmg call of one of its tasks
                    killed_at = count
                time.sleep(0.05)
            assert proc.poll() is not None, "the campaign did not finish in 240 s:\n" + "".join(lines)
            reader.join(timeout=10)
            log = "".join(lines)
            assert proc.returncode == 0, log
            assert killed_at is not None and killed_at < 24, f"the worker was not killed mid-way:\n{log}"
        finally:
            _stop(proc)

    rows = _rows(spec.output)
    written = collections.Counter((r["seed"], r["n_dgs"], r["mode"]) for r in rows)
    assert set(written) == set(keys) and set(written.values()) == {1}, "every key exactly once"
    workers = {r["worker"] for r in rows}
    assert workers <= {"wA", "wB"} and "wB" in workers
    assert all(r["status"] == "ok" for r in rows), [(r["seed"], r["n_dgs"], r["mode"], r["error"]) for r in rows]

    # the same spec on an in-process LocalCluster, into another folder
    local = _campaign("run", str(spec_path), "--output", str(tmp_path / "local"), "--workers", "2", cwd=tmp_path)
    assert local.returncode == 0, local.stderr
    local_rows = {(r["seed"], r["n_dgs"], r["mode"]): r for r in _rows(tmp_path / "local")}
    assert sorted(local_rows) == sorted(keys)
    skip = set(store.timing_columns(rows[0]))
    assert {"worker", "time_synthesize_s", "time_task_s"} <= skip
    for r in rows:
        other = local_rows[(r["seed"], r["n_dgs"], r["mode"])]
        diff = {c: (r[c], other[c]) for c in r if c not in skip and not _same(r[c], other[c])}
        assert not diff, (r["seed"], r["n_dgs"], r["mode"], diff)
    assert any(r["steps_sec_spread_end"] is not None for r in rows)  # the secondary layer did run
    # each run that computed rows logged itself: the report's wall time is their sum
    from campaign.runner import read_runs

    for folder, n_workers in ((spec.output, 2), (tmp_path / "local", 2)):
        runs = read_runs(folder)
        assert len(runs) == 1 and runs[0]["outcome"] == "finished", runs
        assert runs[0]["rows"] == 24 and runs[0]["workers"] == n_workers and runs[0]["seconds"] > 0

    # a re-run of the finished campaign does no work and touches no file
    before = {p.name: p.stat().st_mtime_ns for p in spec.output.iterdir()}
    t0 = time.monotonic()
    again = _campaign("run", str(spec_path), "--scheduler", "tcp://127.0.0.1:9", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "nothing to do" in again.stderr and time.monotonic() - t0 < 30
    assert {p.name: p.stat().st_mtime_ns for p in spec.output.iterdir()} == before


def test_a_scheduler_that_cannot_import_campaign_stops_the_run_before_any_row(tmp_path):
    """The scheduler deserialises the task graph, so it must import `campaign` too: a
    `dask scheduler` started without the repository on its path (its workers have it)
    stops `campaign run` with a message naming the scheduler and the fix, before any task
    is submitted: no row, no part, no run logged."""
    spec_path = _spec_copy(tmp_path)
    spec = spec_mod.load(spec_path)
    bare = {k: v for k, v in _env().items() if k != "PYTHONPATH"}
    with _Cluster(tmp_path, workers=("wA",), scheduler_env=bare) as cluster:
        r = _campaign("run", str(spec_path), "--scheduler", cluster.address, cwd=tmp_path)
        assert cluster.procs["wA"].poll() is None  # a worker that could run the tasks was there
    assert r.returncode == 2, r.stderr
    assert f"the scheduler at {cluster.address} cannot run campaign tasks" in r.stderr, r.stderr
    assert "No module named 'campaign'" in r.stderr and "PYTHONPATH" in r.stderr, r.stderr
    assert not list(spec.output.glob("*.parquet")) and not (spec.output / "runs.jsonl").exists()
    assert not (tmp_path / "REPORT.md").exists()


def _small_store_spec(tmp: pathlib.Path) -> spec_mod.Spec:
    return spec_mod.load(_spec_copy(tmp))


@pytest.mark.parametrize("kind", ["foreign", "corrupt", "other-campaign"])
def test_a_foreign_or_corrupt_parquet_file_is_refused_and_left_alone(tmp_path, kind):
    spec_path = _spec_copy(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    bad = out / "results.parquet"
    if kind == "foreign":
        pq.write_table(pa.table({"seed": [1], "n_dgs": [2], "mode": ["nominal"]}), bad)
    elif kind == "corrupt":
        bad.write_bytes(b"PAR1" + os.urandom(200) + b"PAR1")
    else:
        meta = {store.META_KEY: json.dumps({"format": store.FORMAT, "fingerprint": "0123456789abcdef"}).encode()}
        pq.write_table(pa.table({"seed": [1]}).replace_schema_metadata(meta), bad)
    content = bad.read_bytes()
    r = _campaign("run", str(spec_path), "--scheduler", "tcp://127.0.0.1:9", cwd=tmp_path)
    assert r.returncode == 2
    assert str(bad) in r.stderr and "left untouched" in r.stderr, r.stderr
    expected = {"foreign": "not written by a dcmg campaign", "corrupt": "not a readable Parquet file",
                "other-campaign": "other settings"}[kind]
    assert expected in r.stderr, r.stderr
    assert bad.read_bytes() == content
    assert sorted(p.name for p in out.iterdir() if p.name != ".lock") == ["results.parquet"]


def test_store_writes_each_key_once_and_refuses_duplicates(tmp_path):
    spec = _small_store_spec(tmp_path)
    row = {"seed": 1, "n_dgs": 2, "mode": "nominal", "status": "ok", "steps_worst_dev_v": 0.5}
    with store.Store(spec, batch=100) as s:
        assert s.add(dict(row)) and not s.add(dict(row))
    with store.Store(spec) as s:
        assert s.done == {(1, 2, "nominal")}
        assert not s.add(dict(row))
    parts = list(spec.output.glob("*.parquet"))
    assert len(parts) == 1 and not list(spec.output.glob(".incoming-*"))
    (spec.output / "part-copy.parquet").write_bytes(parts[0].read_bytes())
    with pytest.raises(store.StoreError, match="appears twice"):
        with store.Store(spec):
            pass


def _toml(path: pathlib.Path) -> dict:
    import tomllib

    return tomllib.loads(path.read_text())


@pytest.mark.parametrize("change,message", [
    ({"sizes": [1]}, "sizes"),
    ({"modes": ["fancy"]}, "unknown mode 'fancy'"),
    ({"bogus": 1}, "unknown field"),
    ({"check": {"corner": 3}}, "check: unknown field"),
    ({"sizes": [3, 4], "per_size": [2]}, "per_size"),
    ({"per_size": [0]}, "per_size"),
    ({"scenarios": [{"name": "x", "kind": "load_steps", "t_end": 1.0, "times": [0.5, 0.2, 0.9]}]}, "scenarios[0].times"),
    ({"scenarios": [{"name": "r", "kind": "release", "t_end": 1.0, "times": [0.5, 0.9, 1.1]}]}, "scenarios[0].times"),
    ({"scenarios": [{"name": "r", "kind": "release", "t_end": 1.0, "times": [0.2, 0.5, 0.9], "step": 0.0}]},
     "scenarios[0].step must be > 0"),
    ({"scenarios": [{"name": "r", "kind": "sweep", "t_end": 1.0}]}, "'load_steps', 'walk' or 'release'"),
])
def test_bad_specs_are_refused_naming_the_field(tmp_path, change, message):
    with pytest.raises(spec_mod.SpecError) as err:
        spec_mod.from_dict({**_toml(SMALL), **change}, base=tmp_path)
    assert message in str(err.value)


def test_fingerprint_ignores_sizes_but_not_scenarios(tmp_path):
    base = _toml(SMALL)
    a = spec_mod.from_dict(base, base=tmp_path)
    b = spec_mod.from_dict({**base, "sizes": [2, 3, 4], "per_size": 9}, base=tmp_path)
    c = spec_mod.from_dict({**base, "step": 5e-4}, base=tmp_path)
    assert a.fingerprint() == b.fingerprint() != c.fingerprint()
    # a scenario's own step enters only when it is set (the shipped datasets keep theirs)
    scen = base["scenarios"]
    e = spec_mod.from_dict({**base, "scenarios": [{**scen[0], "step": 5e-4}, *scen[1:]]}, base=tmp_path)
    assert a.scenarios[0].step is None and a.fingerprint() != e.fingerprint() and e.scenarios[0].step == 5e-4


def test_per_size_counts_choose_the_keys_size_by_size(tmp_path):
    """One count per size: microgrid k of size N has seed `seed + k`, k < count(N), so a
    spec with larger counts extends the same keys."""
    base = {**_toml(SMALL), "sizes": [3, 5], "seed": 7}
    spec = spec_mod.from_dict({**base, "per_size": [3, 1]}, base=tmp_path)
    grids = sorted({(n, seed) for seed, n, _ in spec.keys()})
    assert grids == [(3, 7), (3, 8), (3, 9), (5, 7)]
    wider = spec_mod.from_dict({**base, "per_size": 3}, base=tmp_path)
    assert set(spec.keys()) < set(wider.keys())
    assert len(spec.keys()) == 4 * len(spec.modes)


def test_a_terminated_run_keeps_its_rows_logs_itself_and_the_rerun_finishes(tmp_path):
    """SIGTERM mid-way (as a batch system stops a job): the rows computed so far are written,
    runs.jsonl records the run as interrupted with those rows, and a re-run computes exactly
    the missing keys."""
    spec_path = _spec_copy(tmp_path)
    spec = spec_mod.load(spec_path)
    from campaign.runner import read_runs

    proc = subprocess.Popen([sys.executable, "-m", "campaign", "run", str(spec_path), "--workers", "1",
                             "--no-report", "--progress-every", "0"], cwd=tmp_path, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        if _rows_done(lines) >= 2:
            proc.send_signal(signal.SIGTERM)
            break
        time.sleep(0.05)
    proc.wait(timeout=120)
    reader.join(timeout=10)
    log = "".join(lines)
    assert proc.returncode == 130 and "stopped" in log, log
    first = _rows(spec.output)
    runs = read_runs(spec.output)
    assert len(runs) == 1 and runs[0]["outcome"] == "interrupted" and runs[0]["rows"] == len(first) >= 2, runs
    again = _campaign("run", str(spec_path), "--workers", "1", "--no-report", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    rows = _rows(spec.output)
    assert sorted((r["seed"], r["n_dgs"], r["mode"]) for r in rows) == sorted(spec.keys())
    runs = read_runs(spec.output)
    assert [r["outcome"] for r in runs] == ["interrupted", "finished"]
    assert runs[1]["rows"] == len(rows) - len(first)


def test_campaign_runs_set_the_converter_limits_of_their_variant(monkeypatch):
    """REPORT.md says which campaign runs have `limits.enabled` (the spec's `limits`,
    default false: the certificates' model): what campaign.scenarios.run hands to the FMU
    says so too, for an ideal and a limited variant, and the limited run records every
    DG's `limit` output."""
    from campaign import scenarios
    from campaign.spec import Variant
    from experiments import fmusim

    seen = {}

    def fake(fmu, t_end, h, record, start=None, **kw):
        seen.update(start=dict(start), record=list(record))
        raise RuntimeError("stop here")

    monkeypatch.setattr(fmusim, "simulate", fake)

    class FakeFmu:
        vars = {"limits.enabled": None}

    spec = spec_mod.load(SMALL)
    assert spec.limits is False and all(sc.limits == (False,) for sc in spec.scenarios)
    design = json.loads((ROOT / "experiments" / "out" / "paper-4dg-certified-hard.design.json").read_text())
    ids = [d["id"] for d in design["microgrid"]["dgs"]]
    for variant in (Variant("steps", False), Variant("steps_lim", False, limits=True)):
        with pytest.raises(RuntimeError, match="stop here"):
            scenarios.run(FakeFmu(), design, spec.scenarios[0], 1, 1, variant, 1e-3)
        assert seen["start"]["limits.enabled"] is variant.limits and seen["start"]["control.mode"] == 1
        assert (set(f"{i}.limit" for i in ids) <= set(seen["record"])) is variant.limits


def test_a_cluster_left_without_workers_stops_the_run_and_keeps_its_rows(tmp_path):
    """A real `dask scheduler` with one `dask worker` (no nanny): the worker is SIGKILLed
    once a row is written, so nobody is left to compute the rest. The run says so within
    its worker grace (3 s here) and exits 2, naming the cause; the rows written before are
    in the folder. Before, such a run waited for ever with no line in its log."""
    spec_path = _spec_copy(tmp_path)
    spec = spec_mod.load(spec_path)
    with _Cluster(tmp_path, workers=("wA",)) as cluster:
        proc = subprocess.Popen([sys.executable, "-m", "campaign", "run", str(spec_path), "--scheduler",
                                 cluster.address, "--progress-every", "1", "--worker-grace", "3"],
                                cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            lines: list[str] = []
            reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
            reader.start()
            deadline = time.monotonic() + 180
            while _rows_done(lines) < 1 and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            assert _rows_done(lines) >= 1, "".join(lines)
            cluster.procs["wA"].send_signal(signal.SIGKILL)
            killed = time.monotonic()
            proc.wait(timeout=90)
            waited = time.monotonic() - killed
            reader.join(timeout=10)
            log = "".join(lines)
        finally:
            _stop(proc)
    assert proc.returncode == 2, log
    assert "no worker has been connected" in log and "rows written so far are kept" in log, log
    assert waited < 60, waited
    assert "since the last row" in log, log  # the progress line went on while nothing finished
    rows = _rows(spec.output)
    assert 1 <= len(rows) < len(spec.keys())
    assert all(r["status"] == "ok" for r in rows)


def _log_event(path: str, *event) -> None:
    """One line `kind n seed mode t` appended to `path` (O_APPEND: the writes of two worker
    threads do not interleave)."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    try:
        os.write(fd, (" ".join(map(str, event)) + "\n").encode())
    finally:
        os.close(fd)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_finished_designs_rows_run_before_the_next_design_starts(tmp_path, monkeypatch, threads):
    """The runner's scheduling on an in-process LocalCluster with fake tasks (a design
    sleeps 0.15 s, a row 0.02 s, each logging when it starts and ends). On one thread the
    rows of a design all end before the next design starts; on two, no more than two
    designs run at once. Either way the designs go larger N first. Before, every design was
    submitted up front and on one worker each design's rows ran only after the next
    design (an hour at N = 30), so a stopped run lost rows whose design was done."""
    from distributed import Client, LocalCluster

    from campaign import runner, tasks

    log = str(tmp_path / "events.log")

    def design_task(n, seed, recipe, radius, spread, check, timeout):
        _log_event(log, "design-start", n, seed, "-", time.monotonic())
        time.sleep(0.15)
        _log_event(log, "design-end", n, seed, "-", time.monotonic())
        return {"n": n, "seed": seed}

    def row_task(design, n, seed, mode, scenarios, step):
        assert design == {"n": n, "seed": seed}
        _log_event(log, "row-start", n, seed, mode.name, time.monotonic())
        time.sleep(0.02)
        _log_event(log, "row-end", n, seed, mode.name, time.monotonic())
        return {"seed": seed, "n_dgs": n, "mode": mode.name, "design": mode.design, "status": "ok"}

    monkeypatch.setattr(tasks, "design_task", design_task)
    monkeypatch.setattr(tasks, "row_task", row_task)
    spec = _small_store_spec(tmp_path)
    todo = spec.keys()
    with LocalCluster(n_workers=1, threads_per_worker=threads, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as client, store.Store(spec) as st:
            summary = runner._submit_and_collect(client, spec, todo, st, open(os.devnull, "w"), 60.0, 60.0)
    assert summary.written == len(todo) and summary.errors == 0
    assert {(r["seed"], r["n_dgs"], r["mode"]) for r in _rows(spec.output)} == set(todo)

    events = [ln.split() for ln in pathlib.Path(log).read_text().splitlines()]
    designs = [(int(e[1]), int(e[2])) for e in events if e[0] == "design-start"]
    assert len(designs) == len(set(designs)) == len({(n, s) for s, n, _ in todo})
    assert [n for n, _ in designs] == sorted((n for n, _ in designs), reverse=True)
    running, most = 0, 0
    for kind, *_ in events:
        running += {"design-start": 1, "design-end": -1}.get(kind, 0)
        most = max(most, running)
    assert most == threads
    if threads == 1:
        for (n, seed), (m, s2) in zip(designs, designs[1:]):
            next_start = next(i for i, e in enumerate(events) if e[0] == "design-start" and e[1:3] == [str(m), str(s2)])
            row_ends = [i for i, e in enumerate(events) if e[0] == "row-end" and e[1:3] == [str(n), str(seed)]]
            assert row_ends and max(row_ends) < next_start, (n, seed, events)
