"""The validation campaign on Dask (campaign/): a real scheduler and two workers on
127.0.0.1, a worker killed in the middle of a task, results identical to a LocalCluster
run; re-runs do no work; foreign or corrupt Parquet files are refused and left alone.

The campaign is tests/python/fixtures/campaign-small.toml (12 microgrids of 2 and 3 DGs,
modes nominal and droop, scenarios of 1.2 s).
"""

from __future__ import annotations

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
    """`dask scheduler` and two `dask worker` processes (no nanny, one thread each), every
    server on 127.0.0.1 at a free port."""

    def __init__(self, tmp: pathlib.Path):
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        self.address = ""

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "w")
        proc = subprocess.Popen([str(DASK), *args], cwd=self.tmp, env=_env(), stdout=log, stderr=subprocess.STDOUT)
        self.procs[name] = proc
        return proc

    def start(self) -> None:
        sched_file = self.tmp / "scheduler.json"
        self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                  "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)])
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        self.address = json.loads(sched_file.read_text())["address"]
        assert self.address.startswith("tcp://127.0.0.1:")
        for name in ("wA", "wB"):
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


def _listening_ports_bind_loopback(pids: list[int]) -> bool:
    for pid in pids:
        for conn in psutil.Process(pid).net_connections(kind="inet"):
            if conn.status == psutil.CONN_LISTEN and conn.laddr.ip != "127.0.0.1":
                return False
    return True


def test_distributed_campaign_survives_a_killed_worker_and_matches_local(tmp_path):
    spec_path = _spec_copy(tmp_path)
    spec = spec_mod.load(spec_path)
    keys = spec.keys()
    assert len(keys) == 24 and len({(s, n) for s, n, _ in keys}) == 12
    cluster = _Cluster(tmp_path)
    cluster.start()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "campaign", "run", str(spec_path), "--scheduler",
                                 cluster.address, "--progress-every", "0"], cwd=tmp_path, env=_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
        reader.start()
        victim = psutil.Process(cluster.procs["wA"].pid)
        killed_at = None
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            count = _rows_done(lines)
            busy = [c for c in victim.children() if c.name() == "dcmg"]
            if killed_at is None and count >= 1 and busy:
                assert _listening_ports_bind_loopback([p.pid for p in cluster.procs.values()])
                victim.send_signal(signal.SIGKILL)  # in the middle of a dcmg call of one of its tasks
                killed_at = count
            time.sleep(0.05)
        proc.wait(timeout=60)
        reader.join(timeout=10)
        log = "".join(lines)
        assert proc.returncode == 0, log
        assert killed_at is not None and killed_at < 24, f"the worker was not killed mid-way:\n{log}"
    finally:
        cluster.stop()

    rows = _rows(spec.output)
    got = [(r["seed"], r["n_dgs"], r["mode"]) for r in rows]
    assert sorted(got) == sorted(keys), "every key exactly once"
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


def test_envelope_mode_records_a_clear_error_row_without_an_envelope_designer(tmp_path):
    from campaign import dcmgbin, runner

    if dcmgbin.supports("synthesize", "--envelope"):
        pytest.skip("this dcmg has --envelope: test_envelope_mode_rechecks_the_robust_block applies")
    spec = spec_mod.from_dict({**_toml(SMALL), "modes": ["envelope"]}, base=tmp_path)
    row = runner.run_one(spec, 3, 1, "envelope")
    assert row["status"] == "error" and row["stage"] == "synthesize"
    assert "--envelope" in row["error"] and "no envelope design was attempted" in row["error"]
    assert row.get("cert_holds") is None and not any(k.endswith("_worst_dev_v") for k in row)


def test_envelope_mode_rechecks_the_robust_block(tmp_path):
    from campaign import dcmgbin, runner

    if not dcmgbin.supports("synthesize", "--envelope"):
        pytest.skip("this dcmg has no --envelope option yet")
    spec = spec_mod.from_dict({**_toml(SMALL), "modes": ["envelope"]}, base=tmp_path)
    row = runner.run_one(spec, 3, 1, "envelope")
    assert row["status"] == "ok", row["error"]
    assert row["robust_present"] and row["box_points"] >= 4
    assert row["steps_worst_dev_v"] is not None and row["walk_worst_dev_v"] is not None
    if row["robust_holds"]:  # what a holding robust certificate implies at every frozen point of its box
        assert row["box_confirms"], row["recheck_notes"]
        assert row["box_abscissa_max"] < 0 and row["box_hinf_max"] <= row["robust_gamma"] * (1 + 1e-9)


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


def test_campaign_runs_are_on_ideal_converters(monkeypatch):
    """REPORT.md says every campaign run has `limits.enabled = false` (the certificates'
    model): what campaign.scenarios.run hands to the FMU says so too."""
    from campaign import scenarios
    from experiments import run as xp

    seen = {}

    def fake(fmu, t_end, h, record, start=None, **kw):
        seen.update(start)
        raise RuntimeError("stop here")

    monkeypatch.setattr(xp, "simulate_fmu", fake)

    class FakeFmu:
        vars = {"limits.enabled": None}

    spec = spec_mod.load(SMALL)
    design = json.loads((ROOT / "experiments" / "out" / "paper-4dg-certified-hard.design.json").read_text())
    with pytest.raises(RuntimeError, match="stop here"):
        scenarios.run(FakeFmu(), design, spec.scenarios[0], 1, 1, False, 1e-3)
    assert seen["limits.enabled"] is False and seen["control.mode"] == 1
