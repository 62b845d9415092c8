"""Recompute a written design's H-infinity norms from the design file alone.

The error system is rebuilt here from the microgrid and the gains with the equations of
DESIGN-FORMAT.md (no Rust code involved), and its H-infinity norms (from w = (w_v, w_c per
DG, w_bar per line) to the voltage errors and to all error states) are computed twice:
by a dense frequency sweep refined with a bounded scalar optimiser, and by bisection on
the imaginary-axis eigenvalues of the Hamiltonian. Both must agree with the file's
`hinf_performance` / `hinf_norm`, and a certificate that claims to hold must have
`hinf <= gamma`.
"""

import json
import pathlib
import subprocess

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"


def error_system(design):
    mg = design["microgrid"]
    dgs, lines = mg["dgs"], mg["lines"]
    n, nl = len(dgs), len(lines)
    idx = {d["id"]: i for i, d in enumerate(dgs)}
    B = np.zeros((n, nl))
    for l, line in enumerate(lines):
        B[idx[line["from"]], l] += 1.0
        B[idx[line["to"]], l] -= 1.0
    rated = np.array([d["p_rated"] / mg["v_nominal"] for d in dgs])
    kp = np.array([g["kp"] for g in design["local"]])
    ki = np.array([g["ki"] for g in design["local"]])
    K = np.array(design["distributed"]["k"], dtype=float)
    ns, nw = 3 * n + nl, 2 * n + nl
    A, E = np.zeros((ns, ns)), np.zeros((ns, nw))
    for i, d in enumerate(dgs):
        V, I, v = 3 * i, 3 * i + 1, 3 * i + 2
        y = 0.0 if d["load"]["r"] is None else 1.0 / d["load"]["r"]
        A[V, V] = -y / d["c_t"]
        A[V, I] = 1.0 / d["c_t"]
        for l in range(nl):
            A[V, 3 * n + l] = -B[i, l] / d["c_t"]
        A[I, V] = (kp[i] - 1.0) / d["l_t"]
        A[I, I] = -d["r_t"] / d["l_t"]
        A[I, v] = ki[i] / d["l_t"]
        for j in range(n):
            if j != i:
                A[I, 3 * j + 1] += K[i, j] / rated[j] / d["l_t"]
                A[I, I] -= K[i, j] / rated[i] / d["l_t"]
        A[v, V] = 1.0
        E[V, 2 * i] = 1.0 / d["c_t"]
        E[I, 2 * i + 1] = 1.0 / d["l_t"]
    for l, line in enumerate(lines):
        r = 3 * n + l
        A[r, r] = -line["r"] / line["l"]
        for i in range(n):
            A[r, 3 * i] = B[i, l] / line["l"]
        E[r, 2 * n + l] = 1.0 / line["l"]
    Cv = np.zeros((n, ns))
    for i in range(n):
        Cv[i, 3 * i] = 1.0
    return A, E, Cv, np.eye(ns)


def sigma(A, E, C, w):
    G = C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, E)
    return np.linalg.svd(G, compute_uv=False)[0]


def hinf_sweep(A, E, C):
    lam = np.linalg.eigvals(A)
    mods = np.abs(lam[np.abs(lam) > 0])
    grid = np.concatenate(
        [[0.0], np.abs(lam.imag), np.logspace(np.log10(mods.min() / 100), np.log10(mods.max() * 100), 600)]
    )
    grid = np.unique(grid)
    vals = np.array([sigma(A, E, C, w) for w in grid])
    best = vals.max()
    for k in np.argsort(vals)[-5:]:
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        if hi > lo:
            r = minimize_scalar(lambda w: -sigma(A, E, C, w), bounds=(lo, hi), method="bounded",
                                options={"xatol": 1e-10 * max(hi, 1.0)})
            best = max(best, -r.fun)
    return best


def has_imaginary_eig(A, E, C, g):
    n = A.shape[0]
    H = np.block([[A, E @ E.T / g**2], [-C.T @ C, -A.T]])
    ev = np.linalg.eigvals(H)
    return np.any(np.abs(ev.real) < 1e-10 * np.abs(H).max())


def hinf_bisection(A, E, C, lower):
    lo, hi = lower, 2.0 * lower
    while has_imaginary_eig(A, E, C, hi):
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        if hi - lo <= 1e-9 * hi:
            break
        mid = 0.5 * (lo + hi)
        if has_imaginary_eig(A, E, C, mid):
            lo = mid
        else:
            hi = mid
    return hi


def synthesize(tmp_path, grid, *extra):
    out = tmp_path / f"{grid}-{'-'.join(extra)}.json"
    cmd = [str(DCMG), "synthesize", str(ROOT / "examples" / f"{grid}.json"), "-o", str(out),
           "--allow-uncertified", *extra]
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
    A, E, Cv, Call = error_system(d)
    eig = np.linalg.eigvals(A).real.max()
    assert eig < 0
    assert abs(eig - cert["max_real_eig"]) <= 1e-6 * max(1.0, abs(eig))
    outputs = [(Call, cert["hinf_norm"], cert["gamma_all"])]
    if cert["performance_output"] == "voltage":
        outputs.append((Cv, cert["hinf_performance"], cert["gamma"]))
    for C, h_file, gamma in outputs:
        h_sweep = hinf_sweep(A, E, C)
        h_bis = hinf_bisection(A, E, C, h_sweep)
        assert h_sweep <= h_bis * (1 + 1e-8)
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
