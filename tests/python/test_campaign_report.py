"""The shipped campaign/REPORT.md: it regenerates from the shipped dataset with one command,
its figures exist, and the failures it lists reproduce with the commands it prints."""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

from campaign import report
from campaign import spec as spec_mod

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"
SHIPPED = ROOT / "campaign" / "REPORT.md"


def _shipped_spec() -> pathlib.Path:
    """The spec the shipped report names in its regenerate command (the provisional
    campaign's until the default campaign's report replaces it)."""
    m = re.search(r"-m campaign report (\S+\.toml)", SHIPPED.read_text())
    assert m, "REPORT.md names no `campaign report <spec>` command"
    return ROOT / m.group(1)


SPEC = _shipped_spec()


LIMITS = ROOT / "campaign" / "limits.toml"
PROVISIONAL = ROOT / "campaign" / "provisional.toml"


@pytest.mark.parametrize("spec_path", [SPEC, LIMITS, PROVISIONAL], ids=["default", "limits", "provisional"])
def test_report_regenerates_from_the_shipped_dataset(tmp_path, spec_path):
    """Each shipped spec's report regenerates byte for byte, and no two specs share a
    report file (the provisional one used to write over the default campaign's)."""
    spec = spec_mod.load(spec_path)
    shipped = spec.report
    assert shipped is not None and shipped.is_file(), shipped
    others = [spec_mod.load(p).report for p in (SPEC, LIMITS, PROVISIONAL) if p != spec_path]
    assert shipped not in others, shipped
    md = report.write(spec, md_path=tmp_path / shipped.name, figures=tmp_path / "figures")
    assert md.read_text() == shipped.read_text()
    for link in re.findall(r"\]\((figures/[^)]+\.png)\)", shipped.read_text()):
        assert (shipped.parent / link).is_file(), link
        assert (tmp_path / link).is_file(), link


def test_the_limits_campaign_limits_every_walk_and_discards_no_run():
    """The shipped limits-on dataset, read with pyarrow (not through the report): every run
    but the release's ideal yardstick has the converters' limits on and none is discarded
    (issue 22); its walks and releases do limit, so the runs test the limited converters and
    not the ideal ones; no release beats its bound; the notes the report quotes say so."""
    import pyarrow.parquet as pq

    spec = spec_mod.load(LIMITS)
    runs = report.variants(spec)
    # every run has the limits on but the release's ideal-converter yardstick
    assert runs and set(runs) - set(report.limited_variants(spec)) == {"release_sec"}
    rows = [r for p in sorted(spec.output.glob("*.parquet")) for r in pq.read_table(p).to_pylist()]
    assert {(r["seed"], r["n_dgs"], r["mode"]) for r in rows} == set(spec.keys())
    for r in rows:
        assert r["status"] == "ok", r
        for v in runs:
            assert r[f"{v}_discards"] == 0, (r["n_dgs"], r["seed"], v)
        for v in ("walk_lim", "walk_sec_lim", "release_sec_lim"):
            assert r[f"{v}_limited_fraction"] > 0 and r[f"{v}_limited_max"] >= 1, (r["n_dgs"], r["seed"], v)
        # the release: no limited run beats the least peak any controller reaches (the bound
        # is a programme over every admissible input from that run's own release state)
        ideal, lim, bound = (r["release_sec_release_dev_v"], r["release_sec_lim_release_dev_v"],
                             r["release_sec_lim_release_bound_v"])
        assert 0 < ideal and bound is not None and bound <= lim * (1 + 1e-3), (r["n_dgs"], r["seed"])
    notes = " ".join(report.notes_path(spec).read_text().split())
    assert notes in " ".join(spec.report.read_text().split())


def _failures() -> list[tuple[int, str, str, str]]:
    """(N, where, what, command) of every row of the report's failure table."""
    out = []
    for line in SHIPPED.read_text().splitlines():
        m = re.match(r"\| (\d+) \| (\d+) \| (.+?) \| (.+) \| `(.+)` \|$", line)
        if m:
            out.append((int(m.group(2)), m.group(3), m.group(4), m.group(5)))
    return out


@pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")
def test_listed_failures_reproduce_with_their_commands(tmp_path):
    found = _failures()
    if not found:
        assert "## Failures\n\nNone." in SHIPPED.read_text()
        return
    # the smallest microgrid of each kind of failure
    picks = {}
    for n, where, what, cmd in sorted(found):
        picks.setdefault(what.split(" in ")[0].split(":")[0], (n, where, what, cmd))
    env = dict(os.environ, PATH=f"{DCMG.parent}{os.pathsep}{os.environ['PATH']}", PYTHONPATH=str(ROOT))
    for n, where, what, cmd in picks.values():
        cmd = cmd.replace(".venv/bin/python", sys.executable) if cmd.startswith(".venv") else cmd
        cwd = ROOT if cmd.startswith(sys.executable) else tmp_path
        r = subprocess.run(cmd, shell=True, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
        if r.returncode == 0:
            # fixed since the campaign ran: the report must say so (its stale note names
            # the kind of failure), until the campaign is re-run
            kind = what.split(" in ")[0].split(":")[0].replace("\\|", "|")
            stale = report.stale_note(spec_mod.load(SPEC))
            assert stale is not None and kind in " ".join(stale.split()), (
                f"{cmd} no longer fails ({kind}) but {report.stale_path(spec_mod.load(SPEC))} does not say so")
            assert "> **Stale.**" in SHIPPED.read_text()
            continue
        if "campaign one" in cmd:
            first_words = what.split(":")[0].replace("\\|", "|")
            assert first_words in r.stderr, (what, r.stderr[-2000:])
        else:
            assert "does not hold" in r.stderr or "error" in r.stderr.lower(), r.stderr[-2000:]


def _shipped_rows(spec) -> list[dict]:
    """The shipped dataset's rows, read with pyarrow directly (not through campaign.store)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(p) for p in sorted(spec.output.glob("*.parquet"))]
    # parts written before a column was added lack it: their rows read it as null
    return pa.concat_tables([t.replace_schema_metadata(None) for t in tables],
                            promote_options="default").to_pylist()


def _table(md: str, heading: str) -> list[list[str]]:
    """The cells of the first Markdown table after `heading`."""
    rows, seen = [], False
    for line in md[md.index(heading):].splitlines()[1:]:
        if line.startswith("|"):
            seen = True
            rows.append([c.strip() for c in line.strip("|").split("|")])
        elif seen:
            break
    return rows[2:]  # without the header and the separator


def test_report_figures_recomputed_from_the_parquet_rows():
    """The shipped report's numbers, recomputed here from the rows with numpy by the
    definitions REPORT.md states (not with campaign.report): per design and N the
    microgrids, the share certified over the whole envelope, the smallest certified
    fraction, the median γ_env and γ; per mode and run the discards; and the number of
    failures (per microgrid and design: a failed design stage, else an uncertified design,
    a re-check that does not confirm it or disagrees with the file, a robust block not
    confirmed over its box, a failing or uncertified secondary layer; per row: a failed
    run, a run with a discard)."""
    import numpy as np

    spec = spec_mod.load(SPEC)
    rows = _shipped_rows(spec)
    md = SHIPPED.read_text()
    design_of = {}
    for r in rows:  # the design columns are the same in every mode that uses the design
        design_of.setdefault((r["seed"], r["n_dgs"], r["design"]), r)
    cells = {(c[0], int(c[1])): c for c in _table(md, "## Synthesis and certificates vs N")}
    groups: dict[tuple[str, int], list[dict]] = {}
    for (seed, n, design), r in design_of.items():
        groups.setdefault((design, n), []).append(r)
    assert set(cells) == set(groups)
    for key, rs in groups.items():
        c = cells[key]
        assert int(c[2]) == len(rs), key
        assert c[4] == f"{sum(bool(r['cert_holds']) for r in rs) / len(rs):.0%}", key
        robust = [r for r in rs if r["robust_holds"]]
        if not robust:
            assert c[7] == c[8] == c[9] == "—", key
        else:
            whole = sum(r["robust_fraction"] >= 1.0 for r in robust) / len(rs)
            assert c[7] == f"{whole:.0%}", key
            assert c[8] == f"{min(r['robust_fraction'] for r in robust):.3g}", key
            assert c[9] == f"{float(np.median([r['robust_gamma'] for r in robust])):.3g}", key
        gammas = [r["cert_gamma"] for r in rs if r["cert_holds"]]
        assert c[10] == f"{float(np.median(gammas)):.3g}", key

    variants = [v.prefix for sc in spec.scenarios for v in sc.variants()]
    sims = {(c[0], c[1]): c for c in _table(md, "## Simulations through the FMU")}
    for (mode, v), c in sims.items():
        assert int(c[-1]) == sum(r[f"{v}_discards"] or 0 for r in rows if r["mode"] == mode), (mode, v)

    design_stages = {"dcmg", "generate", "synthesize", "recheck", "package"}
    failures = 0
    for r in design_of.values():
        if r["status"] == "error" and r["stage"] in design_stages:
            failures += 1
            continue
        failures += r["cert_holds"] is False
        failures += (bool(r["cert_holds"]) and r["recheck_confirms"] is False) or r["recheck_agrees"] is False
        failures += bool(r["robust_present"]) and not r["box_confirms"]
        failures += bool(r["secondary_error"]) or r["secondary_holds"] is False
    for r in rows:
        failures += r["status"] == "error" and r["stage"] not in design_stages
        failures += any((r.get(f"{v}_discards") or 0) > 0 for v in variants)
    m = re.search(r"^(\d+) failures\.", md, re.M)
    assert m and int(m.group(1)) == failures, (m and m.group(1), failures)
