"""The campaign's independent re-check (campaign/recheck.py) on a real design and on design
files altered to make their claims false: it must confirm the true claims and catch the
false ones. The `robust` block and `kc` follow DESIGN-FORMAT.md; the fixture is a
nominal-only design (`--envelope none`: no `robust` block, kC = 0), and altered boxes are
added to it here (test_designer_robust.py rechecks the designer's own envelope designs)."""

from __future__ import annotations

import copy
import json
import pathlib
import subprocess

import numpy as np
import pytest

from campaign import errsys
from campaign.recheck import CheckSettings, recheck

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"

pytestmark = pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")


@pytest.fixture(scope="module")
def design(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("recheck") / "d.json"
    subprocess.run([str(DCMG), "synthesize", str(ROOT / "examples" / "paper-4dg.json"), "--mode", "certified",
                    "--envelope", "none", "--graph", "hard", "--secondary", "none", "-o", str(out)], check=True, capture_output=True, timeout=300)
    return json.loads(out.read_text())


def test_a_true_certificate_is_confirmed(design):
    rc = recheck(design, CheckSettings(), seed=1)
    assert design["certificate"]["holds"]
    assert rc.agrees and rc.confirms and rc.abscissa < 0, rc.notes
    assert not rc.robust_present and rc.box_confirms is None


def test_a_gamma_below_the_norm_is_caught(design):
    d = copy.deepcopy(design)
    d["certificate"]["gamma"] = 0.9 * d["certificate"]["hinf_performance"]
    rc = recheck(d, CheckSettings(), seed=1)
    assert rc.agrees and not rc.confirms
    assert any("gamma" in n for n in rc.notes)


def test_a_wrong_eigenvalue_in_the_file_is_caught(design):
    d = copy.deepcopy(design)
    d["certificate"]["max_real_eig"] *= 0.5
    rc = recheck(d, CheckSettings(), seed=1)
    assert not rc.agrees and not rc.confirms


def test_kc_enters_the_current_row_as_the_contract_says(design):
    d = copy.deepcopy(design)
    kc = [-0.5, -1.0, -1.5, -2.0]
    for g, k in zip(d["local"], kc):
        g["kc"] = k
    a0, a1 = errsys.error_system(design).A, errsys.error_system(d).A
    l_t = np.array([x["l_t"] for x in design["microgrid"]["dgs"]])
    expected = np.zeros_like(a0)
    for i, k in enumerate(kc):
        expected[3 * i + 1, 3 * i + 1] = k / l_t[i]  # A[I_ti, I_ti] = (kc_i − R_ti)/L_ti − …
    assert np.array_equal(a1 - a0 != 0, expected != 0)
    assert np.allclose(a1 - a0, expected, rtol=1e-12, atol=0)


def _with_box(design: dict, half_width: float, gamma: float, fraction: float = 1.0) -> dict:
    d = copy.deepcopy(design)
    g0 = errsys.ErrorSystemData.from_design(design).g_nominal
    d["robust"] = {"holds": True, "fraction": fraction, "gamma": gamma,
                   "envelope": {"g_lo": list(g0 - half_width), "g_hi": list(g0 + half_width), "source": "default"}}
    return d


def test_a_true_robust_claim_on_a_small_box_is_confirmed(design):
    d = _with_box(design, 0.02, gamma=2.0 * design["certificate"]["hinf_performance"])
    rc = recheck(d, CheckSettings(corners=16, random=4), seed=3)
    assert rc.robust_present and rc.box_points == 20  # 2^4 corners, all of them
    assert rc.box_abscissa_max < 0 and rc.box_confirms, rc.notes


def test_a_false_robust_claim_is_caught_and_fraction_shrinks_the_box(design):
    # a box reaching g = g0 − 20 S (a constant-power load of ~46 kW per DG) is not stable
    d = _with_box(design, 20.0, gamma=1e6)
    rc = recheck(d, CheckSettings(corners=4, random=2), seed=3)
    assert rc.box_abscissa_max > 0 and not rc.box_confirms
    # the same box shrunk to 0.1 % of its size about the nominal point holds again
    d["robust"]["fraction"] = 1e-3
    rc = recheck(d, CheckSettings(corners=4, random=2), seed=3)
    assert rc.box_abscissa_max < 0 and rc.box_confirms, rc.notes
