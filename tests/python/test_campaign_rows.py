"""Campaign rows beyond the happy path: envelope designs through Dask, a discard produced
and counted, runs with the converters' limits on, a failing `dcmg secondary`, the
sharing-network columns, a report of a dataset whose every row failed, older datasets
without the columns added since, and no import-time effects.

Each campaign here is tiny (N = 2 and 3, scenarios of 1.2 s) and built from
tests/python/fixtures/campaign-small.toml.
"""

from __future__ import annotations

import io
import json
import math
import os
import pathlib
import re
import subprocess
import sys
import tomllib

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from campaign import report, runner, store
from campaign import spec as spec_mod
from campaign.tasks import generate_args

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"
SMALL = ROOT / "tests" / "python" / "fixtures" / "campaign-small.toml"
ABSURD = 100.0  # the FMU discards a step that leaves |I| <= ABSURD x the largest rated current

needs_dcmg = pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")


def _small(tmp: pathlib.Path, **change) -> spec_mod.Spec:
    raw = {**tomllib.loads(SMALL.read_text()), "output": "out", "report": "REPORT.md", **change}
    return spec_mod.from_dict(raw, base=tmp, source=tmp / "small.toml")


def _rows(folder: pathlib.Path) -> list[dict]:
    """Every row of every part, read with pyarrow directly (not through campaign.store)."""
    tables = [pq.read_table(p) for p in sorted(folder.glob("*.parquet"))]
    return pa.concat_tables([t.replace_schema_metadata(None) for t in tables]).to_pylist()


# an overload that no converter may carry: +OVERLOAD A per DG at the first event
OVERLOAD = 1e4
SCENARIOS = [
    {"name": "steps", "kind": "load_steps", "times": [0.3, 0.6, 0.9], "t_end": 1.2, "secondary": [False, True]},
    {"name": "overload", "kind": "load_steps", "times": [0.3, 0.6, 0.9], "t_end": 1.2, "added_current": OVERLOAD,
     "secondary": [False]},
    {"name": "walk", "kind": "walk", "first": 0.3, "hold": 0.3, "t_end": 1.2, "secondary": [False],
     "limits": [False, True]},
    {"name": "release", "kind": "release", "times": [0.3, 0.6, 0.9], "t_end": 1.2, "added_current": 3.0,
     "y_factor": 2.0, "step": 5e-4, "secondary": [False], "limits": [False, True]},
]


@needs_dcmg
def test_envelope_rows_through_dask_count_a_forced_discard_and_the_limits_walk(tmp_path, monkeypatch):
    """Envelope designs computed on a LocalCluster (the distributed path of `campaign
    run`): the robust block is re-checked over its box; a +10 kA per DG step on ideal
    converters — beyond the physical region the FMU allows (|I| ≤ 100 × the largest rated
    current, checked here from the grid) — must be an fmi2Discard, counted in its run,
    its row and the report; the limits-on walk records how often a converter limits; the
    release runs at its own step, and no limited release beats the least deviation any
    controller of those converters reaches (its bound, experiments/release_bound.py)."""
    monkeypatch.setenv("DCMG", str(DCMG))
    spec = _small(tmp_path, sizes=[2, 3], per_size=1, modes=["envelope"], scenarios=SCENARIOS)
    summary = runner.run(spec, workers=2, stream=io.StringIO())
    assert summary.written == 2 and summary.errors == 0
    rows = _rows(spec.output)
    assert sorted((r["seed"], r["n_dgs"], r["mode"]) for r in rows) == [(1, 2, "envelope"), (1, 3, "envelope")]
    names = set(rows[0])
    assert {"walk_lim_limited_fraction", "walk_lim_limited_max"} <= names
    assert not {"walk_limited_fraction", "steps_limited_fraction", "overload_limited_fraction"} & names
    assert {"release_release_dev_v", "release_lim_release_bound_v"} <= names and "release_release_bound_v" not in names
    for r in rows:
        assert r["status"] == "ok", r["error"]
        assert r["robust_present"] and r["box_points"] >= 4
        if r["robust_holds"]:  # what a holding robust certificate implies at every frozen point of its box
            assert r["box_confirms"], r["recheck_notes"]
            assert r["box_abscissa_max"] < 0 and r["box_hinf_max"] <= r["robust_gamma"] * (1 + 1e-9)
        gen = generate_args(r["n_dgs"], r["seed"], spec.radius, spec.spread)
        grid = json.loads(subprocess.run([str(DCMG), *gen, "-o", "-"], capture_output=True, text=True,
                                         check=True).stdout)
        i_rated = max(d["p_rated"] for d in grid["dgs"]) / grid["v_nominal"]
        assert OVERLOAD > ABSURD * i_rated  # so the overload must leave the physical region
        assert r["overload_discards"] == 1 and math.isnan(r["overload_worst_dev_v"])
        assert r["discards"] == sum(r[f"{v}_discards"] for v in ("steps", "steps_sec", "overload", "walk", "walk_lim",
                                                                  "release", "release_lim"))
        assert r["release_discards"] == r["release_lim_discards"] == 0
        dev, lim, bound = r["release_release_dev_v"], r["release_lim_release_dev_v"], r["release_lim_release_bound_v"]
        assert bound is not None and 0 < bound <= lim * (1 + 1e-3), (dev, lim, bound)
        assert r["release_lim_limited_max"] >= 1  # +3 A per DG and Y_L x 2 do limit these converters
        assert 0 <= r["release_lim_release_band_s"] <= 0.3
        assert r["steps_worst_dev_v"] is not None and r["walk_lim_worst_dev_v"] is not None
        frac, most = r["walk_lim_limited_fraction"], r["walk_lim_limited_max"]
        assert 0.0 <= frac <= 1.0 and 0 <= most <= r["n_dgs"] and (frac > 0) == (most > 0)

    md = report.write(spec).read_text()
    sim = {m.group(1): m.group(2) for m in re.finditer(r"^\| envelope \| (\w+) \| .* \| (\d+) \|$", md, re.M)}
    assert sim["overload"] == "2" and sim["steps"] == "0", md
    assert len(re.findall(r"mode `envelope` \| fmi2Discard \(diverged step\) in overload", md)) == 2, md
    assert "### Converter limits" in md and "`walk_lim`, `release_lim` have the converters' limits on" in md
    assert re.search(r"^\| envelope \| walk_lim \| 2 \| [^|]+ \| \d of 2 \| \d \| 0 \|$", md, re.M), md
    assert "### The release (`release`)" in md
    assert len(re.findall(r"^\| envelope \| release_lim \| [23] \| 1 \| ", md, re.M)) == 2, md


def test_limit_metrics_of_a_known_trajectory():
    """limited_fraction and limited_max over the points at or after the first event, from
    `<DG>.limit` (0 free, 1 voltage-saturated, 2 current-limited), counted by hand."""
    from campaign.scenarios import limit_metrics
    from experiments.fmusim import Event

    t = np.arange(10) * 0.1
    res = {"t": t,
           "DG1.limit": np.array([2, 2, 0, 0, 1, 1, 0, 0, 0, 0]),   # limited before the event is not counted
           "DG2.limit": np.array([0, 0, 0, 2, 2, 0, 0, 0, 0, 2])}
    # points t >= 0.2: 8; with a DG limited: t = 0.3, 0.4, 0.5, 0.9 -> 4; both at once at t = 0.4
    assert limit_metrics(res, ["DG1", "DG2"], [Event(0.2, {}), Event(0.7, {})]) == (0.5, 2)
    assert limit_metrics({**res, "DG2.limit": np.zeros(10)}, ["DG1", "DG2"], [Event(0.6, {})]) == (0.0, 0)


def test_release_metrics_of_a_known_trajectory():
    """after_release (experiments/release_bound.py), which the release rows use: the
    largest deviation from the release instant on (the sag at the release counts), the
    time back in the band for good, counted by hand."""
    from experiments.release_bound import after_release

    t = np.arange(10) * 0.1
    V = np.array([[48.0, 44.0, 44.0, 45.0, 46.0, 47.0, 51.0, 48.0, 48.0, 48.0],
                  [48.0, 48.0, 48.0, 49.0, 49.5, 48.0, 48.0, 48.0, 48.0, 48.0]])
    a = after_release(t, V, [48.0, 48.0], 0.2, 0.9, 45.6, 50.4, 0.1)
    # from t = 0.2: deviations 4, 3, 2, 1, 3, 0, 0, 0 -> 4 at the release instant; last out of
    # band at t = 0.6 (51 V), so back in band 0.6 - 0.2 + one step
    assert a["max_dev"] == 4.0 and a["t_peak"] == 0.0
    assert math.isclose(a["back_in_band"], 0.5)
    # from t = 0.4: 2, 1.5, 3 (51 V at 0.6), 0, ... and never out of [45, 52]
    b = after_release(t, V, [48.0, 48.0], 0.4, 0.9, 45.0, 52.0, 0.1)
    assert b["max_dev"] == 3.0 and math.isclose(b["t_peak"], 0.2) and b["back_in_band"] == 0.0


def _failing_secondary(tmp: pathlib.Path) -> pathlib.Path:
    """A `dcmg` whose `secondary` command fails as an uncertified one does (stderr, exit 1)."""
    exe = tmp / "dcmg"
    exe.write_text(f"""#!/bin/sh
if [ "$1" = secondary ]; then
  echo "secondary: certificate does not hold over the load box (fraction 0.42)" >&2
  exit 1
fi
exec {DCMG} "$@"
""")
    exe.chmod(0o755)
    return exe


@needs_dcmg
def test_a_failing_secondary_fails_the_stage_of_the_rows_that_use_it(tmp_path, monkeypatch):
    """`dcmg secondary` exits non-zero: the nominal row's stage `secondary` failed with its
    stderr as the error and no run with the layer; the runs without it (and the droop
    row, which does not use the layer) are still simulated from the primary design. The
    report lists the failure once, with a command that reproduces it."""
    monkeypatch.setenv("DCMG", str(_failing_secondary(tmp_path)))
    spec = _small(tmp_path)
    nominal = runner.run_one(spec, 2, 1, "nominal")
    assert (nominal["status"], nominal["stage"]) == ("error", "secondary")
    assert "certificate does not hold over the load box" in nominal["error"]
    assert nominal["secondary_error"] == nominal["error"] and nominal.get("secondary_holds") is None
    assert nominal["steps_worst_dev_v"] is not None and nominal.get("steps_sec_worst_dev_v") is None
    droop = runner.run_one(spec, 2, 1, "droop")
    assert droop["status"] == "ok" and droop["steps_worst_dev_v"] is not None
    assert "certificate does not hold" in droop["secondary_error"]
    found = report.design_failures(nominal)
    assert [w for w, _ in found] == [f"dcmg secondary: {nominal['error']}"]
    assert found[0][1].endswith("--allow-uncertified -o d.json && dcmg secondary d.json -o d2.json")
    assert report.run_failures(nominal, report.variants(spec)) == []  # listed with the design, once


def test_network_columns_follow_design_format():
    """The sharing network's columns from a design's `secondary` block (DESIGN-FORMAT.md):
    the link count, candidates, cost, N−1 = every single-link loss certified, τ_max;
    None for a field the design does not record."""
    from campaign.tasks import network_fields

    sec = {"k": 1.0, "k_p": 0.5, "links": [["DG1", "DG2"], ["DG2", "DG3"], ["DG1", "DG3", 2.0, 0.1]],
           "candidates": 6, "cost": 3.5, "certificate": {"holds": True},
           "n_minus_1": [{"lost": ["DG1", "DG2"], "holds": True}, {"lost": ["DG2", "DG3"], "holds": True},
                         {"lost": ["DG1", "DG3"], "holds": True}],
           "delay": {"tau_max_s": 0.057, "period_s": 0.01, "method": "lifted", "holds": True}}
    assert network_fields({"secondary": sec}) == {
        "sec_links": 3, "sec_candidates": 6, "sec_cost": 3.5, "sec_n_minus_1": True, "sec_tau_max_s": 0.057}
    one_lost = dict(sec, n_minus_1=[*sec["n_minus_1"][:2], {"lost": ["DG1", "DG3"], "holds": False}])
    assert network_fields({"secondary": one_lost})["sec_n_minus_1"] is False
    old = {"k": 1.0, "k_p": 0.5, "links": [["DG1", "DG2"]], "certificate": {"holds": True}}
    assert network_fields({"secondary": old}) == {
        "sec_links": 1, "sec_candidates": None, "sec_cost": None, "sec_n_minus_1": None, "sec_tau_max_s": None}
    assert network_fields({}) == {}


def test_report_of_a_dataset_whose_every_row_failed_says_what_it_cannot_plot(tmp_path):
    """Every row an error (a set-up problem caught too late, a failed generate): the report
    is written, names each figure it could not draw and why, links no missing figure, and
    lists every failure."""
    spec = _small(tmp_path)
    with store.Store(spec) as s:
        for seed, n, mode in spec.keys():
            s.add({"seed": seed, "n_dgs": n, "mode": mode, "design": spec.mode(mode).design, "status": "error",
                   "stage": "dask" if mode == "droop" else "generate", "error": "ModuleNotFoundError: campaign",
                   "reproduce": f"dcmg generate --dgs {n} --seed {seed} -o g.json"})
    md = report.write(spec).read_text()
    skipped = [c for c, _ in re.findall(r"\*([^*]+): not plotted — ([^*]+)\*", md)]
    assert len(skipped) == 5 and not any(c.startswith("Designed, certified") for c in skipped), md  # 0 % is a value
    for link in re.findall(r"\]\(([^)]+\.png)\)", md):
        assert (tmp_path / link).is_file(), link
    assert f"{len(spec.keys())} failures" in md


def test_report_of_partly_failed_rows_plots_what_it_has(tmp_path):
    """One good row among failed ones: every figure that has a value is drawn."""
    spec = _small(tmp_path)
    with store.Store(spec) as s:
        s.add({"seed": 1, "n_dgs": 2, "mode": "nominal", "design": "nominal", "status": "ok", "cert_holds": True,
               "cert_gamma": 2.0, "recheck_hinf_performance": 1.5, "recheck_confirms": True,
               "time_synthesize_s": 0.3, "steps_worst_dev_v": 0.4, "steps_settling_s": 0.01, "steps_spread_end": 0.0,
               "steps_discards": 0})
        s.add({"seed": 1, "n_dgs": 2, "mode": "droop", "design": "nominal", "status": "error", "stage": "dask",
               "error": "KilledWorker"})
    md = report.write(spec).read_text()
    skipped = re.findall(r"\*([^*]+): not plotted — ([^*]+)\*", md)
    # no spread_end > 0 to put on a log scale; everything else has a value
    assert [c for c, _ in skipped] == ["Per-unit current spread at phase ends per mode and run (log scale)"], skipped
    assert len(re.findall(r"!\[[^]]+\]\(figures/small-\w+\.png\)", md)) == 5


def test_the_shipped_datasets_stay_readable_with_the_columns_added_since(tmp_path):
    """The shipped specs' fingerprints are those their datasets were written with, and the
    parts, written before the sharing-network columns existed, read with those as null.
    A part missing any other column is refused."""
    for name in ("default", "provisional"):
        spec = spec_mod.load(ROOT / "campaign" / f"{name}.toml")
        parts = sorted(spec.output.glob("*.parquet"))
        for part in parts:
            meta = json.loads(pq.read_schema(part).metadata[store.META_KEY])
            assert spec.fingerprint() == meta["fingerprint"], part
        # the parts of the first run predate the sharing-network columns
        old = [p for p in parts if "sec_links" not in pq.read_schema(p).names]
        assert old
        old_keys = {tuple(r[k] for k in store.KEY)
                    for p in old for r in pq.read_table(p, columns=list(store.KEY)).to_pylist()}
        _, table = store.read_folder(spec.output, spec.fingerprint(), store.schema(spec))
        assert table.schema.names == store.schema(spec).names
        rows = table.to_pylist()
        assert {r["sec_links"] for r in rows if tuple(r[k] for k in store.KEY) in old_keys} == {None}
        # the re-run rows (docs: campaign/default.stale.md) keep what they recorded
        assert all(r["sec_links"] is not None for r in rows
                   if tuple(r[k] for k in store.KEY) not in old_keys and r["status"] == "ok")
    spec = _small(tmp_path)
    with store.Store(spec, batch=100) as s:
        s.add({"seed": 1, "n_dgs": 2, "mode": "nominal", "status": "ok"})
    part = next(spec.output.glob("*.parquet"))
    table = pq.read_table(part)
    pq.write_table(table.drop_columns(["sec_cost"]), part)  # an older part: fine
    assert store.read_folder(spec.output, spec.fingerprint(), store.schema(spec))[1].column("sec_cost").to_pylist() == [None]
    pq.write_table(table.drop_columns(["n_lines"]), part)
    with pytest.raises(store.StoreError, match=r"missing \['n_lines'\]"):
        store.read_folder(spec.output, spec.fingerprint(), store.schema(spec))


def test_a_limits_setting_enters_the_fingerprint_only_when_used(tmp_path):
    """`limits` (spec and scenario) is part of what decides a row: a spec that turns it on
    gets another fingerprint, one that leaves the default keeps today's (so the shipped
    datasets stay valid); the limits-on runs get their own columns."""
    base = _small(tmp_path)
    explicit = _small(tmp_path, limits=False)
    on = _small(tmp_path, limits=True)
    walk_on = _small(tmp_path, scenarios=[*tomllib.loads(SMALL.read_text())["scenarios"][:1],
                                          {**tomllib.loads(SMALL.read_text())["scenarios"][1], "limits": [False, True]}])
    assert base.fingerprint() == explicit.fingerprint()
    assert len({base.fingerprint(), on.fingerprint(), walk_on.fingerprint()}) == 3
    assert [v.prefix for sc in on.scenarios for v in sc.variants()] == ["steps_lim", "steps_sec_lim", "walk_lim"]
    assert [v.prefix for sc in walk_on.scenarios for v in sc.variants()] == ["steps", "steps_sec", "walk", "walk_lim"]
    assert "walk_lim_limited_max" in store.schema(walk_on).names and "walk_limited_max" not in store.schema(walk_on).names
    with pytest.raises(spec_mod.SpecError, match="limits must be a list of distinct booleans"):
        _small(tmp_path, scenarios=[{"name": "x", "kind": "walk", "t_end": 1.0, "limits": [True, True]}])
    with pytest.raises(spec_mod.SpecError, match="share column names"):
        _small(tmp_path, scenarios=[{"name": "w", "kind": "walk", "t_end": 1.0, "first": 0.3, "secondary": [True]},
                                    {"name": "w_sec", "kind": "walk", "t_end": 1.0, "first": 0.3, "secondary": [False]}])


def test_the_campaign_imports_nothing_with_import_time_effects(tmp_path):
    """Importing every campaign module (and drawing a report's figure) changes neither
    sys.path nor matplotlib's global state (no pyplot), and does not import
    experiments/run.py."""
    code = f"""
import sys
sys.path.insert(0, {str(ROOT)!r})
before = list(sys.path)
import campaign.cli, campaign.runner, campaign.tasks, campaign.scenarios, campaign.report, campaign.bench
assert sys.path == before, (before, sys.path)
assert not any(m in sys.modules for m in ("run", "experiments.run", "envelope", "limits", "matplotlib.pyplot")), \\
    sorted(m for m in sys.modules if m in ("run", "experiments.run", "envelope", "limits", "matplotlib.pyplot"))
fig = campaign.report._figure((2, 2))
fig.subplots().plot([1, 2], [3, 4])
campaign.report._save(fig, "f.png")
assert "matplotlib.pyplot" not in sys.modules and sys.path == before
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                       env={k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MPLBACKEND")})
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
