"""Theorem 1 solved independently of the Rust code, and the CLI's behaviour on bad files.

Independent solution. With M = B R^-1 B^T + Y_L positive definite (any impedance load on a
connected grid), the equality of Theorem 1 fixes V_r as an affine function of I_s:

    V_r(s) = M^-1 (P_n 1 s - I_L) = a s + c,

so the QP is a one-dimensional convex quadratic in s on the interval where
v_min <= a s + c <= v_max and 0 <= s <= 1; its minimiser is the unconstrained stationary
point clipped to that interval. This is exact and shares nothing with the Clarabel QP.
"""

import json
import pathlib
import subprocess

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
DCMG = ROOT / "target" / "release" / "dcmg"
EXAMPLES = ["paper-4dg", "paper-4dg-varied", "paper-10dg"]


def run_dcmg(*args, check=True):
    result = subprocess.run([str(DCMG), *map(str, args)], capture_output=True, text=True)
    if check and result.returncode != 0:
        raise AssertionError(f"dcmg {args} failed: {result.stderr}")
    return result


def grid_matrices(grid):
    ids = [d["id"] for d in grid["dgs"]]
    n, nl = len(ids), len(grid["lines"])
    B = np.zeros((n, nl))
    for l, line in enumerate(grid["lines"]):
        B[ids.index(line["from"]), l] = 1.0
        B[ids.index(line["to"]), l] = -1.0
    R = np.array([line["r"] for line in grid["lines"]])
    Y = np.array([0.0 if d["load"]["r"] is None else 1.0 / d["load"]["r"] for d in grid["dgs"]])
    IL = np.array([d["load"]["i"] for d in grid["dgs"]])
    rated = np.array([d["p_rated"] for d in grid["dgs"]]) / grid["v_nominal"]
    Rt = np.array([d["r_t"] for d in grid["dgs"]])
    return B, R, Y, IL, rated, Rt


def theorem1_closed_form(grid, alpha_v=1.0, alpha_i=0.1):
    B, R, Y, IL, rated, _ = grid_matrices(grid)
    M = B @ np.diag(1.0 / R) @ B.T + np.diag(Y)
    a = np.linalg.solve(M, rated)
    c = np.linalg.solve(M, -IL)
    vbar = grid["v_nominal"]
    lo, hi = 0.0, 1.0
    for ai, ci in zip(a, c):
        # v_min <= ai s + ci <= v_max
        bounds = sorted([(grid["v_min"] - ci) / ai, (grid["v_max"] - ci) / ai])
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    assert lo <= hi, "the shipped examples are feasible"
    s_free = -(2 * alpha_v * a @ (c - vbar) + alpha_i) / (2 * alpha_v * a @ a)
    s = min(max(s_free, lo), hi)
    return a * s + c, s


def load(name):
    return json.loads((ROOT / "examples" / f"{name}.json").read_text())


@pytest.mark.parametrize("name", EXAMPLES)
def test_equilibrium_matches_independent_solution(name):
    grid = load(name)
    v_ref, i_s = theorem1_closed_form(grid)
    block = json.loads(run_dcmg("equilibrium", ROOT / "examples" / f"{name}.json", "--json").stdout)
    assert abs(block["i_s"] - i_s) < 1e-6
    np.testing.assert_allclose(block["v_ref"], v_ref, rtol=0, atol=1e-6)

    # Lemma 1, row by row, from the printed block alone
    B, R, Y, IL, rated, Rt = grid_matrices(grid)
    V = np.array(block["v_ref"])
    It = np.array(block["i_t"])
    Il = np.array(block["i_line"])
    u = np.array(block["u_s"])
    assert np.max(np.abs(It - rated * block["i_s"])) < 1e-9  # proportional sharing
    assert np.max(np.abs(It - Y * V - IL - B @ Il)) < 1e-9  # KCL at every PCC
    assert np.max(np.abs(R * Il - B.T @ V)) < 1e-9  # Ohm on every line
    assert np.max(np.abs(u - V - Rt * It)) < 1e-9  # u_S = V_r + R_t I_rated I_s


@pytest.mark.parametrize("alphas", [(1.0, 1.0), (0.01, 0.1), (5.0, 0.01)])
def test_weights_are_honoured(alphas):
    grid = load("paper-4dg-varied")
    v_ref, i_s = theorem1_closed_form(grid, *alphas)
    block = json.loads(
        run_dcmg(
            "equilibrium", ROOT / "examples" / "paper-4dg-varied.json", "--json",
            "--alpha-v", alphas[0], "--alpha-i", alphas[1],
        ).stdout
    )
    assert abs(block["i_s"] - i_s) < 1e-6
    np.testing.assert_allclose(block["v_ref"], v_ref, rtol=0, atol=1e-6)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_generated_grids(tmp_path, seed):
    path = tmp_path / f"g{seed}.json"
    run_dcmg("generate", "--dgs", 7, "--seed", seed, "-o", path)
    again = tmp_path / f"g{seed}-again.json"
    run_dcmg("generate", "--dgs", 7, "--seed", seed, "-o", again)
    assert path.read_bytes() == again.read_bytes(), "same seed, same file"
    grid = json.loads(path.read_text())
    v_ref, i_s = theorem1_closed_form(grid)
    block = json.loads(run_dcmg("equilibrium", path, "--json").stdout)
    assert abs(block["i_s"] - i_s) < 1e-6
    np.testing.assert_allclose(block["v_ref"], v_ref, rtol=0, atol=1e-6)


def test_generated_line_count_is_exact(tmp_path):
    path = tmp_path / "g.json"
    run_dcmg("generate", "--dgs", 10, "--lines", 24, "--seed", 5, "-o", path)
    grid = json.loads(path.read_text())
    assert len(grid["lines"]) == 24 and len(grid["dgs"]) == 10


def broken_files():
    base = load("paper-4dg")

    def edit(fn):
        g = json.loads(json.dumps(base))
        fn(g)
        return json.dumps(g)

    yield "negative c_t", edit(lambda g: g["dgs"][2].__setitem__("c_t", -0.002)), "DG3.c_t must be > 0, got -0.002"
    yield "zero p_rated", edit(lambda g: g["dgs"][0].__setitem__("p_rated", 0)), "DG1.p_rated must be > 0"
    yield "negative load.i", edit(lambda g: g["dgs"][1]["load"].__setitem__("i", -1)), "DG2.load.i must be >= 0"
    yield "zero load.r", edit(lambda g: g["dgs"][1]["load"].__setitem__("r", 0)), "DG2.load.r must be > 0"
    yield "negative load.p", edit(lambda g: g["dgs"][1]["load"].__setitem__("p", -3)), "DG2.load.p must be >= 0"
    yield "line to itself", edit(lambda g: g["lines"][0].__setitem__("to", "DG1")), "L1.to must differ from `from`"
    yield "unknown DG", edit(lambda g: g["lines"][0].__setitem__("from", "DG7")), "L1.from must name an existing DG"
    yield "zero line r", edit(lambda g: g["lines"][3].__setitem__("r", 0)), "L4.r must be > 0"
    yield "band", edit(lambda g: g.__setitem__("v_min", 49.0)), "microgrid.v_min must be <= v_nominal"
    yield "duplicate id", edit(lambda g: g["dgs"][1].__setitem__("id", "DG1")), "id must be unique"
    yield "unknown field", edit(lambda g: g["dgs"][0].__setitem__("colour", "red")), "DG1: unknown field `colour`"
    yield "wrong schema", edit(lambda g: g.__setitem__("schema", "dcmg/0")), "schema must be \"dcmg/1\""
    yield "disconnected", edit(lambda g: g.__setitem__("lines", g["lines"][:1])), "not connected"
    yield "malformed", "{\"schema\": ", "malformed JSON"
    yield "overload", edit(lambda g: [d["load"].__setitem__("i", 50.0) for d in g["dgs"]]), "exceed the DGs' capacity"


@pytest.mark.parametrize("label,text,message", list(broken_files()), ids=[b[0] for b in broken_files()])
def test_bad_files_give_one_clear_line(tmp_path, label, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    result = run_dcmg("equilibrium", path, check=False)
    assert result.returncode != 0
    assert "panicked" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert message in lines[0], lines[0]
