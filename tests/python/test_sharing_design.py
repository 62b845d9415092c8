"""The controller `dcmg synthesize` ships by default: the primary loop *and* the sharing
layer with its designed communication network (issue 20), checked from the outside.

* the network: fewer links and less cost than the candidates (FORMAT.md's default soft
  candidate set and costs, rebuilt here from the microgrid), at most 1.5 N links, every
  lost link recorded; a loss that keeps the graph connected (λ₂ of its Laplacian, numpy)
  is certified, and the continuous loop without that link has every mode but the uniform
  reference shift's in the open left half-plane (numpy's eigenvalues of the loop rebuilt
  from the design file by test_fmu_exchange's independent reference);
* the primary loop has no consensus links of its own (the sharing network is the only
  communication);
* the FMU starts with the layer on, and with the exchange sampled at the design's period and
  delayed by 0.9 τ_max, a +1 A per DG load step keeps every voltage in the band and ends
  with the per-unit currents shared (spread < 1e-3);
* the delay certificate against an independent lifted model: at each of its load points,
  every constant delay on a 0.5 ms grid of [0, τ_max] gives a period map (built here with
  scipy's expm from test_fmu_exchange's reference loop) whose spectral radius, without the
  eigenvalue 1 of the uniform reference shift, is below 1.
"""

from __future__ import annotations

import itertools
import subprocess
import json

import numpy as np
import pytest
import scipy.linalg
from fmpy import read_model_description, simulate_fmu

from conftest import run_dcmg
from test_fmu_exchange import SharingReference, links_of

SOFT_FACTOR = 3.0  # `dcmg synthesize --soft-factor` default (FORMAT.md: the soft factor)


@pytest.fixture(scope="module")
def shipped(tmp_path_factory, dcmg_bin, examples):
    out = tmp_path_factory.mktemp("sharing")
    design, fmu = out / "design.json", out / "design.fmu"
    proc = run_dcmg(dcmg_bin, "synthesize", examples["paper-4dg"], "--graph", "soft", "-o", design)
    run_dcmg(dcmg_bin, "package", design, "-o", fmu)
    return {"design": json.loads(design.read_text()), "fmu": fmu, "stderr": proc.stderr}


def laplacian_lambda2(n, pairs):
    lap = np.zeros((n, n))
    for a, b in pairs:
        lap[a, a] += 1
        lap[b, b] += 1
        lap[a, b] -= 1
        lap[b, a] -= 1
    return np.sort(np.linalg.eigvalsh(lap))[1]


def test_the_network_is_sparse_cheaper_and_resilient(shipped):
    d = shipped["design"]
    sec = d["secondary"]
    mg = d["microgrid"]
    n = len(mg["dgs"])
    ids = [g["id"] for g in mg["dgs"]]
    physical = {frozenset((l["from"], l["to"])) for l in mg["lines"]}
    cost = {frozenset(p): (1.0 if frozenset(p) in physical else SOFT_FACTOR)
            for p in itertools.combinations(ids, 2)}
    pairs, _ = links_of(d)
    chosen = [frozenset((ids[a], ids[b])) for a, b in pairs]
    assert len(set(chosen)) == len(chosen) and all(c in cost for c in chosen)
    assert sec["candidates"] == len(cost)
    assert sec["cost"] == pytest.approx(sum(cost[c] for c in chosen))
    assert sec["cost"] < sum(cost.values())
    assert len(pairs) <= 1.5 * n
    assert laplacian_lambda2(n, pairs) > 1e-9
    assert sec["certificate"]["holds"]
    # one entry per link; a loss that keeps the graph connected is certified
    lost = [frozenset(e["lost"]) for e in sec["n_minus_1"]]
    assert sorted(map(sorted, lost)) == sorted(map(sorted, chosen))
    ref = SharingReference(d)
    assert all(g["load"]["p"] == 0 for g in mg["dgs"]), "the reference is linear"
    y = np.array([0.0 if g["load"]["r"] is None else 1 / g["load"]["r"] for g in mg["dgs"]])
    for e in sec["n_minus_1"]:
        a, b = (ids.index(x) for x in e["lost"])
        rest = [p for p in pairs if set(p) != {a, b}]
        if laplacian_lambda2(n, rest) <= 1e-9:
            assert not e["holds"], e
            continue
        assert e["holds"], e
        # the continuous loop without the link, rebuilt independently: one zero mode (the
        # uniform reference shift, Σ z conserved), every other one stable
        ref.k2[a, b] = ref.k2[b, a] = ref.kp2[a, b] = ref.kp2[b, a] = 0.0
        A, _, Bh, C = ref.system(y, np.zeros(n))
        eig = np.linalg.eigvals(A + Bh @ C)
        ref.k2, ref.kp2 = SharingReference(d).k2, SharingReference(d).kp2
        near_zero = np.abs(eig) < 1e-7
        assert near_zero.sum() == 1, np.sort_complex(eig)[-3:]
        assert eig[~near_zero].real.max() < 0, eig[~near_zero].real.max()


def test_one_network_the_primary_has_no_consensus_links(shipped):
    d = shipped["design"]
    assert d["distributed"]["links"] == []
    assert not np.any(np.array(d["distributed"]["k"]))
    assert d["settings"]["consensus"] is False
    assert "sharing network:" in shipped["stderr"]


def test_the_fmu_starts_shared_and_holds_the_band_at_0_9_tau_max(shipped):
    d = shipped["design"]
    sec, mg = d["secondary"], d["microgrid"]
    delay = sec["delay"]
    assert delay["holds"] and delay["tau_max_s"] >= 0.05, delay  # issue 20: ≥ 50 ms on paper-4dg soft
    md = read_model_description(str(shipped["fmu"]))
    start = {v.name: v.start for v in md.modelVariables}
    assert start["layers.secondary"] == "true"
    dgs = [g["id"] for g in mg["dgs"]]
    loads = [g["load"]["i"] for g in mg["dgs"]]
    names = [f"{g}.load.I" for g in dgs]
    signal = np.array(
        [(0.0, *loads), (0.5, *loads), (0.5, *[x + 1.0 for x in loads]), (6.0, *[x + 1.0 for x in loads])],
        dtype=[("time", np.float64)] + [(k, np.float64) for k in names])
    res = simulate_fmu(str(shipped["fmu"]), fmi_type="CoSimulation", start_time=0.0, stop_time=6.0,
                       step_size=1e-3, output_interval=1e-3, input=signal,
                       start_values={"comm.period": delay["period_s"], "comm.delay": 0.9 * delay["tau_max_s"]},
                       output=["I_pu_spread", *[f"{g}.V" for g in dgs]])
    v = np.stack([res[f"{g}.V"] for g in dgs])
    print(f"V in [{v.min():.3f}, {v.max():.3f}] V, spread at the end {res['I_pu_spread'][-1]:.2e}")
    assert v.min() >= mg["v_min"] and v.max() <= mg["v_max"]
    assert res["I_pu_spread"][-1] < 1e-3


def lifted_radius(A, Bh, C, period, tau):
    """Spectral radius of the period map of x' = A x + Bh ŷ with the neighbours' values
    sampled every `period` and received `tau` later (samples in flight as states), without
    its eigenvalue closest to 1 (the uniform reference shift's equilibrium family)."""
    D, n = A.shape[0], C.shape[0]
    q = int(np.floor(tau / period + 1e-9))
    a = tau - q * period
    size = D + n + (q + 1) * n
    queue = lambda i: slice(D + n + i * n, D + n + (i + 1) * n)  # noqa: E731
    F = np.zeros((size, size))
    F[:D, :D], F[:D, D:D + n] = A, Bh
    arrive = np.eye(size)
    arrive[D:D + n, :] = 0
    arrive[D:D + n, queue(q)] = np.eye(n)
    sample = np.eye(size)
    for i in range(q, 0, -1):
        sample[queue(i), :] = 0
        sample[queue(i), queue(i - 1)] = np.eye(n)
    sample[queue(0), :] = 0
    sample[queue(0), :D] = C
    M = sample @ scipy.linalg.expm(F * (period - a)) @ arrive @ scipy.linalg.expm(F * a)
    lam = np.linalg.eigvals(M)
    return np.abs(np.delete(lam, np.argmin(np.abs(lam - 1)))).max()


def test_the_delay_certificate_holds_in_an_independent_lifted_model(shipped):
    d = shipped["design"]
    delay = d["secondary"]["delay"]
    ref = SharingReference(d)
    n = ref.n
    assert len(delay["loads"]) == 3
    for point in delay["loads"]:
        A, _, Bh, C = ref.system(np.array(point["g"]), np.zeros(n))
        taus = np.arange(0.0, point["tau_max_s"] + 1e-12, 5e-4)
        worst = max(lifted_radius(A, Bh, C, delay["period_s"], t) for t in taus)
        assert point["tau_max_s"] >= delay["tau_max_s"] - 1e-12
        assert worst < 1.0, (point["g"], worst)


def bridges(n, pairs):
    """The pairs whose removal disconnects the graph (λ₂ of the Laplacian, numpy)."""
    return [p for p in pairs if laplacian_lambda2(n, [q for q in pairs if q != p]) <= 1e-9]


def sharing_settling(ref, y, dt=0.02, horizon=30.0, tol=1e-3):
    """The sharing settling time of DESIGN-FORMAT.md's `settling_s` recomputed from the
    reference loop (continuous exchange): after a constant-current step of 0.1 · mean
    rating on every DG, on the first and on the last, the last instant of a dt grid at
    which the per-unit current spread exceeds `tol`; the worst of the three steps."""
    n = ref.n
    A, c0, Bh, C = ref.system(y, np.zeros(n))
    Acl = A + Bh @ C
    worst = 0.0
    for who in (range(n), [0], [n - 1]):
        ibar = np.zeros(n)
        ibar[list(who)] = 0.1 * np.mean(ref.Ir)
        _, c, _, _ = ref.system(y, ibar)
        # one step of the deviation from the pre-step equilibrium (exact, augmented expm)
        M = np.zeros((ref.dim + 1, ref.dim + 1))
        M[:-1, :-1], M[:-1, -1] = Acl, c - c0
        step = scipy.linalg.expm(M * dt)
        x, last = np.append(np.zeros(ref.dim), 1.0), 0.0
        for k in range(1, int(round(horizon / dt)) + 1):
            x = step @ x
            pu = C @ x[:-1]
            if pu.max() - pu.min() > tol:
                last = k * dt
        worst = max(worst, last)
    return worst


def test_a_settling_target_the_candidates_cannot_meet_is_named_not_refused(tmp_path, dcmg_bin):
    """A tree-like grid (a chain of bridges, campaign grid N = 6 seed 12): even with every
    candidate link no admissible gains settle within settle_s = 1 s. `dcmg synthesize` ships
    the certified layer on every candidate link and names the miss (`unattainable`) instead
    of refusing it; the settling time it states is the reference loop's."""
    grid, design = tmp_path / "grid.json", tmp_path / "design.json"
    run_dcmg(dcmg_bin, "generate", "--dgs", "6", "--seed", "12", "--radius", "0.6", "--spread", "0.2",
             "-o", grid)
    proc = run_dcmg(dcmg_bin, "synthesize", grid, "--graph", "hard", "-o", design)
    d = json.loads(design.read_text())
    mg, sec = d["microgrid"], d["secondary"]
    ids = [g["id"] for g in mg["dgs"]]
    n = len(ids)
    physical = sorted({tuple(sorted((ids.index(l["from"]), ids.index(l["to"])))) for l in mg["lines"]})
    assert len(bridges(n, physical)) >= 3, "premise: a chain of bridges"
    pairs, _ = links_of(d)
    assert sorted(tuple(sorted(p)) for p in pairs) == physical  # every candidate
    assert sec["certificate"]["holds"] and sec["delay"]["holds"]
    assert sec["failures"] == []
    (miss,) = sec["unattainable"]
    assert miss["requirement"] == "settle_s" and "not attainable with these candidates" in proc.stderr
    settle = sec["requirements"]["settle_s"]
    assert sec["settling_s"] > settle
    if miss["fastest_s"] is not None:
        assert settle < miss["fastest_s"] <= sec["settling_s"]
    assert all(g["load"]["p"] == 0 for g in mg["dgs"]), "the reference is linear"
    ref = SharingReference(d)
    measured = sharing_settling(ref, np.array(d["robust"]["g_nominal"]))
    print(f"settling: stated {sec['settling_s']:.3f} s, reference {measured:.3f} s")
    assert measured == pytest.approx(sec["settling_s"], abs=0.021)
    # lost links: the bridges are named, every other loss certified
    named = sorted(tuple(sorted((ids.index(a), ids.index(b)))) for a, b in sec["unprotectable"])
    assert named == sorted(bridges(n, physical))
    for e in sec["n_minus_1"]:
        lost = tuple(sorted(ids.index(x) for x in e["lost"]))
        assert e["holds"] == (lost not in named), e


def test_requirements_on_the_command_line_override_the_microgrid(tmp_path, dcmg_bin, examples, shipped):
    """`--delay-s`, `--settle-s`, `--resilience` replace the microgrid's `communication`
    values: the design file's microgrid says so, the layer is designed for them (sampling
    period, and with no loss to survive the cheapest connected network: a spanning tree of
    N − 1 links, where the default N−1 needs a bridge-free one of at least N), and a bad
    value is refused by name with no file written."""
    primary = tmp_path / "primary.json"
    run_dcmg(dcmg_bin, "synthesize", examples["paper-4dg"], "--graph", "soft",
             "--secondary", "none", "--delay-s", "0.02", "-o", primary)
    assert json.loads(primary.read_text())["microgrid"]["communication"]["delay_s"] == 0.02
    out = tmp_path / "sharing.json"
    proc = run_dcmg(dcmg_bin, "secondary", primary, "-o", out, "--settle-s", "2", "--resilience", "none")
    d = json.loads(out.read_text())
    # the final delay cover reports each load point's progress (a minute at 20 DGs)
    for point in (1, 2, 3):
        assert f"load point {point} of 3: every delay up to" in proc.stderr, proc.stderr
    want = {"resilience": "none", "delay_s": 0.02, "settle_s": 2.0}
    assert {k: d["microgrid"]["communication"][k] for k in want} == want
    s = d["secondary"]
    assert s["requirements"] == {"delay_s": 0.02, "resilience": "none", "settle_s": 2.0}
    assert s["delay"]["period_s"] == 0.02 and s["delay"]["required_s"] == 0.02
    assert s["delay"]["tau_max_s"] >= 0.02 and s["delay"]["holds"]
    assert s["settling_s"] <= 2.0
    n = len(d["microgrid"]["dgs"])
    pairs, _ = links_of(d)
    assert len(pairs) == n - 1 and laplacian_lambda2(n, pairs) > 1e-9
    assert not s.get("n_minus_1")
    default_pairs, _ = links_of(shipped["design"])
    assert len(default_pairs) >= n
    bad = tmp_path / "bad.json"
    proc = subprocess.run([str(dcmg_bin), "secondary", str(primary), "-o", str(bad), "--settle-s", "0"],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "settle_s" in proc.stderr and not bad.exists()
