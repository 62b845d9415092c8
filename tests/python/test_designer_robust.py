"""Designs certified over the load envelope (`dcmg synthesize`, default `--envelope auto`),
re-checked independently of the designer (numpy/scipy through campaign.recheck and
campaign.errsys, which build the error system from the design file's microgrid and gains
as DESIGN-FORMAT.md states it).

Claims under test:
* the nominal certificate and the `robust` block hold on the shipped microgrids, hard and
  soft graph: at every corner of the certified incremental-conductance box (all 2^N for
  4 DGs) and at random interior points the loop is Hurwitz and ‖G_V‖∞ ≤ robust.gamma;
* the light-load and constant-power operating points where the nominal-only design is
  unstable (no load: max Re λ > 0) are stable under the envelope design;
* a design whose envelope cannot be certified in full is refused by the CLI, naming the
  certified share, unless `--allow-partial` is given.
"""

from __future__ import annotations

import json
import pathlib
import subprocess

import numpy as np
import pytest

from campaign import errsys
from campaign.hinf import abscissa
from campaign.recheck import CheckSettings, recheck

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"
EXAMPLES = ROOT / "examples"

pytestmark = pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")


def _synthesize(tmp: pathlib.Path, microgrid: pathlib.Path, *args: str) -> subprocess.CompletedProcess:
    out = tmp / f"{microgrid.stem}-{'-'.join(a.strip('-') for a in args) or 'default'}.json"
    # the primary design only: the sharing layer is tested in test_sharing_design.py
    sec = [] if "--secondary" in args else ["--secondary", "none"]
    proc = subprocess.run([str(DCMG), "synthesize", str(microgrid), "-o", str(out), *sec, *args],
                          capture_output=True, text=True, timeout=600)
    proc.design_path = out  # type: ignore[attr-defined]
    return proc


def _design(tmp: pathlib.Path, microgrid: pathlib.Path, *args: str) -> dict:
    proc = _synthesize(tmp, microgrid, *args)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.design_path.read_text())  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def tmp(tmp_path_factory) -> pathlib.Path:
    return tmp_path_factory.mktemp("robust")


@pytest.mark.parametrize("name,graph,corners", [("paper-4dg", "hard", 16), ("paper-4dg", "soft", 16),
                                                ("paper-4dg-varied", "hard", 16),
                                                ("paper-10dg", "hard", 64)])
def test_envelope_design_is_confirmed_over_its_box(tmp, name, graph, corners):
    design = _design(tmp, EXAMPLES / f"{name}.json", "--graph", graph)
    robust = design["robust"]
    assert robust["holds"] and robust["fraction"] == 1.0
    assert all(g["kc"] < 0 for g in design["local"]), "current feedback on every DG"
    rc = recheck(design, CheckSettings(corners=corners, random=16), seed=7)
    assert rc.agrees and rc.confirms, rc.notes
    n = len(design["local"])
    assert rc.box_points == min(corners, 2 ** n) + 16  # corners and interior points
    assert rc.box_confirms and rc.box_abscissa_max < 0, rc.notes
    assert rc.box_hinf_max <= robust["gamma"]
    # the box is the contract's: y = [0, ...], p = [0, ...] gives g_lo < 0 < g_hi
    env = robust["envelope"]
    assert all(lo < 0 < hi for lo, hi in zip(env["g_lo"], env["g_hi"]))


def _light_load_points(microgrid: dict) -> dict[str, np.ndarray]:
    """The issue's operating points as incremental conductances g = Y − P/v_nominal² (S)."""
    dgs = microgrid["dgs"]
    v2 = microgrid["v_nominal"] ** 2
    y = np.array([0.0 if d["load"]["r"] is None else 1.0 / d["load"]["r"] for d in dgs])
    return {
        "no load": np.zeros(len(dgs)),
        "no resistive load, 100 W per DG": np.full(len(dgs), -100.0 / v2),
        "Y_L at 25 %, 200 W per DG": 0.25 * y - 200.0 / v2,
    }


@pytest.mark.parametrize("name", ["paper-4dg", "paper-10dg"])
def test_light_and_constant_power_loads_are_stable(tmp, name):
    robust = _design(tmp, EXAMPLES / f"{name}.json")
    nominal = _design(tmp, EXAMPLES / f"{name}.json", "--envelope", "none")
    points = _light_load_points(robust["microgrid"])
    lo, hi = np.array(robust["robust"]["envelope"]["g_lo"]), np.array(robust["robust"]["envelope"]["g_hi"])
    checked = 0
    for label, g in points.items():
        if np.any(g < lo) or np.any(g > hi):
            continue  # outside this microgrid's rated envelope: no claim
        checked += 1
        a = abscissa(errsys.error_system(robust, g).A)
        assert a < 0, f"{name}, {label}: max Re λ = {a} 1/s"
    assert checked >= 2
    # the nominal-only design (the paper's voltage-only PI) is unstable with no load
    assert abscissa(errsys.error_system(nominal, points["no load"]).A) > 0


def test_an_envelope_that_cannot_be_certified_in_full_is_refused(tmp):
    grid = json.loads((EXAMPLES / "paper-4dg.json").read_text())
    for d in grid["dgs"]:
        # constant-power loads up to ten times the DG's rated power
        d["envelope"] = {"y": [0.0, 0.5], "p": [0.0, 10.0 * d["p_rated"]]}
    path = tmp / "wide-envelope.json"
    path.write_text(json.dumps(grid))
    refused = _synthesize(tmp, path)
    assert refused.returncode != 0
    assert "of the load envelope only" in refused.stderr and "--allow-partial" in refused.stderr
    accepted = _synthesize(tmp, path, "--allow-partial")
    assert accepted.returncode == 0, accepted.stderr
    design = json.loads(accepted.design_path.read_text())  # type: ignore[attr-defined]
    assert 0 < design["robust"]["fraction"] < 1
    # the first search (start within 8 Z0 of virtual resistance) cannot reach the whole box,
    # so a second one ran (start within 32 Z0); the one that reached the larger box is kept,
    # and the file and stderr say which
    cert = design["certificate"]
    other = cert["other_search"]
    assert {other["kc_limit_per_z0"], cert["start_kc_limit_per_z0"]} == {8.0, 32.0}
    assert other["search_fraction"] < cert["search_fraction"] <= 1
    assert "|kC| <= 32 Z0" in accepted.stderr, accepted.stderr
    rc = recheck(design, CheckSettings(corners=16, random=8), seed=3)
    assert rc.box_confirms, rc.notes
