"""Recompute a written design's H-infinity norms from the design file alone.

The error system is rebuilt from the microgrid and the gains with the equations of
DESIGN-FORMAT.md (campaign/errsys.py, numpy only, no Rust code involved), and its
H-infinity norms (from w = (w_v, w_c per DG, w_bar per line) to the voltage errors and to
all error states) are computed three ways (campaign/hinf.py): by a dense frequency sweep
refined with a bounded scalar optimiser, by bisection on the imaginary-axis eigenvalues of
the Hamiltonian, and by the Boyd-Balakrishnan / Bruinsma-Steinbuch level-set iteration
the campaign's re-check uses. All must agree with the file's `hinf_performance` /
`hinf_norm`, and a certificate that claims to hold must have `hinf <= gamma`.
"""

import json
import pathlib
import subprocess

import numpy as np
import pytest

from campaign.errsys import error_system
from campaign.hinf import hinf_bbk, hinf_bisection, hinf_sweep

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"


def synthesize(tmp_path, grid, *extra):
    out = tmp_path / f"{grid}-{'-'.join(extra)}.json"
    cmd = [str(DCMG), "synthesize", str(ROOT / "examples" / f"{grid}.json"), "-o", str(out),
           "--allow-uncertified", "--secondary", "none", *extra]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=300)
    return json.loads(out.read_text())


CASES = [
    ("paper-4dg", ("--mode", "certified", "--graph", "hard")),
    ("paper-4dg-varied", ("--mode", "certified", "--graph", "soft")),
    ("paper-4dg", ("--mode", "paper", "--graph", "hard")),
    ("paper-10dg", ("--mode", "certified", "--graph", "soft")),
]


@pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")
@pytest.mark.parametrize("grid,args", CASES)
def test_hinf_matches_the_design_file(tmp_path, grid, args):
    d = synthesize(tmp_path, grid, *args)
    cert = d["certificate"]
    system = error_system(d)
    A, E, Cv, Call = system.A, system.E, system.C_voltage, system.C_all
    eig = np.linalg.eigvals(A).real.max()
    assert eig < 0
    assert abs(eig - cert["max_real_eig"]) <= 1e-6 * max(1.0, abs(eig))
    outputs = [(Call, cert["hinf_norm"], cert["gamma_all"])]
    if cert["performance_output"] == "voltage":
        outputs.append((Cv, cert["hinf_performance"], cert["gamma"]))
    for C, h_file, gamma in outputs:
        h_sweep = hinf_sweep(A, E, C)
        h_bis = hinf_bisection(A, E, C, h_sweep)
        bbk_lo, bbk_hi = hinf_bbk(A, E, C)
        assert h_sweep <= h_bis * (1 + 1e-8)
        assert bbk_lo <= h_bis * (1 + 1e-8) and h_sweep <= bbk_hi * (1 + 1e-8)
        assert abs(bbk_hi - h_file) <= 1e-5 * h_file, (bbk_hi, h_file)
        assert abs(h_sweep - h_file) <= 1e-5 * h_file, (h_sweep, h_file)
        assert abs(h_bis - h_file) <= 1e-5 * h_file, (h_bis, h_file)
        if cert["holds"]:
            assert h_bis <= gamma
    if cert["holds"]:
        assert cert["slack_trace"] == 0.0 and cert["lmi_min_eig"] > 0


@pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")
def test_certified_hard_uses_physical_links_and_laplacian_rows(tmp_path):
    d = synthesize(tmp_path, "paper-4dg-varied", "--mode", "certified", "--graph", "hard")
    mg = d["microgrid"]
    phys = {frozenset((l["from"], l["to"])) for l in mg["lines"]}
    for a, b in d["distributed"]["links"]:
        assert frozenset((a, b)) in phys
    K = np.array(d["distributed"]["k"])
    rated = np.array([g["p_rated"] / mg["v_nominal"] for g in mg["dgs"]])
    # u_G = sum_j k_ij (I_j/P_j - I_i/P_i) vanishes at proportional sharing I = P s
    s = 0.37
    u = [sum(K[i, j] * (rated[j] * s / rated[j] - rated[i] * s / rated[i]) for j in range(len(rated)))
         for i in range(len(rated))]
    assert np.allclose(u, 0.0)
    assert d["certificate"]["holds"]


@pytest.mark.skipif(not DCMG.exists(), reason="build target/release/dcmg first")
def test_failing_certificate_exits_non_zero(tmp_path):
    out = tmp_path / "paper.json"
    cmd = [str(DCMG), "synthesize", str(ROOT / "examples" / "paper-4dg.json"), "--mode", "paper", "-o", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    assert "warning" in r.stderr and "does not hold" in r.stderr
    for stage in ("equilibrium", "lines", "local", "global", "verification"):
        assert f"{stage}]" in r.stderr
    d = json.loads(out.read_text())
    assert d["certificate"]["holds"] is False
    assert d["certificate"]["lmi_min_eig"] < 0 and d["certificate"]["slack_trace"] > 0
