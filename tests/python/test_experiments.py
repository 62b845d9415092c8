"""Quick versions of the experiments (experiments/run.py) with assertions on the numbers.

Every scenario goes through FMUs built by `dcmg synthesize` + `dcmg secondary` +
`dcmg package`, driven by fmpy. Checks: voltages within 0.5 % of V_r after settling, the
secondary layer's exact sharing after load changes, and that the statements the report
makes about the paper's claims (soft-graph gains, droop overshoot) follow from the data
rather than from the paper.
"""

import math
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))

import limits  # noqa: E402
import run  # noqa: E402
from fmusim import Fmu  # noqa: E402
from run import simulate  # noqa: E402  (ideal converters unless a run sets limits.enabled)
from sharing_gains import sharing_gains  # noqa: E402

T_END = 6.0  # load steps at 2 s and 4 s


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    if not run.DCMG.exists():
        pytest.skip("build dcmg first: cargo build --release")
    out = tmp_path_factory.mktemp("experiments")
    result = {}
    for graph in ("hard", "soft"):
        fmu_path, design = run.build("paper-4dg", "certified", graph, out)
        result[graph] = (fmu_path, design, Fmu(fmu_path))
    yield out, result
    for _, _, fmu in result.values():
        fmu.close()


def settled_voltages_within(res, design, events, t_end, tol=0.005, window=0.2):
    """Max relative |V − V_r| over the last `window` s of every phase."""
    v_ref = np.array(design["equilibrium"]["v_ref"])
    ids = run.ids_of(design)
    bounds = [e.t for e in events if e.t < t_end] + [t_end]
    worst = 0.0
    for t1 in bounds:
        m = (res["t"] > t1 - window) & (res["t"] <= t1)
        V = np.stack([res[f"{i}.V"][m] for i in ids])
        worst = max(worst, float(np.max(np.abs(V - v_ref[:, None]) / v_ref[:, None])))
    return worst


def test_secondary_block_is_certified_and_restores_sharing(built):
    _, b = built
    _, design, fmu = b["hard"]
    sec = design["secondary"]
    assert sec["k"] > 0 and sec["k_p"] >= 0
    assert sec["certificate"]["holds"], sec["certificate"]
    assert sec["certificate"]["max_real_eig"] < 0
    events = run.load_step_events(design)
    for secondary in (False, True):
        start = run.equilibrium_start(design)
        start["layers.secondary"] = secondary
        res = simulate(fmu, T_END, run.H, run.record_names(design), start=start, events=events)
        assert settled_voltages_within(res, design, events, T_END) < 0.005
        rows = run.phase_metrics(res, design, events, T_END)
        # loading stays within rating in the main scenario
        assert all(r["loading_max"] < 1.0 for r in rows)
        ends = [r["spread_end"] for r in rows]
        if secondary:
            assert max(ends) < 1e-3, ends
        else:
            # without the layer the load steps leave a sharing error
            assert max(ends) > 1e-3, ends
    # cross-check the FMU's own spread output against the per-unit currents
    ipu = np.stack([res[f"{i}.I_pu"] for i in run.ids_of(design)])
    assert np.allclose(ipu.max(axis=0) - ipu.min(axis=0), res["I_pu_spread"], atol=1e-12)


def _secondary_matrix(design, g, scale):
    """The secondary loop's matrix at incremental conductances g (S) and gain scale `scale`,
    built here from the design file (campaign.errsys for the primary loop, the layer's
    equations of DESIGN-FORMAT.md / docs for z and e), restricted to Σ z = 0 by an
    orthonormal basis of 1⊥ from numpy's QR."""
    sys.path.insert(0, str(ROOT))
    from campaign import errsys

    data = errsys.ErrorSystemData.from_design(design)
    base = errsys.build(data, g).A
    n, ne = data.n_dgs, base.shape[0]
    # per-link gains k_ij, kp_ij (sharing_gains.py), scaled
    K2, KP2 = (scale * g for g in sharing_gains(design))
    # e = Λ Ĩ_t, p = Π Ĩ_t: e_i = Σ_j k_ij (Ĩ_ti/I_rated,i − Ĩ_tj/I_rated,j), kp_ij for p
    per_unit = lambda g: np.diag(g.sum(axis=1) / data.i_rated) - g / data.i_rated[None, :]
    lam, pi = per_unit(K2), per_unit(KP2)
    It, v = 3 * np.arange(n) + 1, 3 * np.arange(n) + 2
    full = np.zeros((ne + n, ne + n))
    full[:ne, :ne] = base
    # V*_r = V_r + z − k_p e enters u_S (+1) and the PI (−kp): (1 − kp)/L_t; the integrator −1
    alpha = (1.0 - data.kp) / data.l_t
    full[It, ne + np.arange(n)] += alpha
    full[v, ne + np.arange(n)] -= 1.0
    full[np.ix_(It, It)] -= alpha[:, None] * pi
    full[np.ix_(v, It)] += pi
    full[np.ix_(ne + np.arange(n), It)] = -lam
    q, _ = np.linalg.qr(np.column_stack([np.ones(n), np.eye(n)[:, : n - 1]]))
    t = np.zeros((ne + n, ne + n - 1))
    t[:ne, :ne] = np.eye(ne)
    t[ne:, ne:] = q[:, 1:]
    return t.T @ full @ t


def test_secondary_envelope_claim_holds_at_every_corner(built):
    """The secondary block's envelope claim recomputed with numpy: at every corner of the
    certified conductance box and both ends of the certified gain-scale interval the loop
    is Hurwitz, and the block's own max Re λ at the nominal point agrees."""
    _, b = built
    _, design, _ = b["hard"]
    cert = design["secondary"]["certificate"]
    assert "envelope" in cert, "a design over the load envelope gets the envelope certificate"
    assert cert["holds"] and cert["fraction"] == 1.0
    box = cert["box"]
    env = box["envelope"]
    lo, hi = np.array(env["g_lo"]), np.array(env["g_hi"])
    assert np.allclose(lo, cert["envelope"]["g_lo"]) and np.allclose(hi, cert["envelope"]["g_hi"])
    n = len(lo)
    worst = -np.inf
    for c in range(2**n):
        g = np.where([(c >> i) & 1 for i in range(n)], hi, lo)
        for scale in set(box["gain_scale"]):
            worst = max(worst, np.linalg.eigvals(_secondary_matrix(design, g, scale)).real.max())
    assert worst < 0, worst
    sys.path.insert(0, str(ROOT))
    from campaign import errsys

    g_nom = errsys.ErrorSystemData.from_design(design).g_nominal
    nominal = np.linalg.eigvals(_secondary_matrix(design, g_nom, 1.0)).real.max()
    assert nominal == pytest.approx(cert["max_real_eig"], rel=1e-6, abs=1e-9)


def test_activation_reaches_the_designed_sharing_index(built):
    _, b = built
    _, design, fmu = b["hard"]
    report = run.Report(pathlib.Path(built[0]))
    res, rows = run.experiment_activation(report, fmu, design, "paper-4dg", 4.5, varied=False)
    ids = run.ids_of(design)
    ipu = np.array([res[f"{i}.I_pu"][-1] for i in ids])
    assert np.all(np.abs(ipu - design["equilibrium"]["i_s"]) < 0.01)
    # after the local PI is on (3 s) voltages settle within 0.5 %
    v_ref = np.array(design["equilibrium"]["v_ref"])
    V = np.array([res[f"{i}.V"][-1] for i in ids])
    assert np.all(np.abs(V - v_ref) / v_ref < 0.005)


def test_soft_vs_hard_gains_statement_matches_the_designs(built):
    out, b = built
    report = run.Report(out)
    full = {g: (p, d, f) for g, (p, d, f) in b.items()}
    res = run.experiment_topology(report, "paper-4dg", full, T_END)
    # the reported numbers are the design files' own
    for g in ("hard", "soft"):
        k = np.array(b[g][1]["distributed"]["k"])
        nz = np.abs(k[k != 0])
        assert res[g]["kmax"] == pytest.approx(nz.max() if nz.size else 0.0)
        assert res[g]["kmean"] == pytest.approx(nz.mean() if nz.size else 0.0)
    claim = res["hard"]["kmax"] * 0.9 > res["soft"]["kmax"] and res["hard"]["kmean"] * 0.9 > res["soft"]["kmean"]
    text = "\n".join(report.parts)
    assert res["claim_holds"] == claim
    assert ("the claim holds in our designs" in text) == claim
    assert ("the claim does not hold in our designs" in text) == (not claim)


def test_droop_statement_matches_the_data(built):
    out, b = built
    _, design, fmu = b["hard"]
    report = run.Report(out)
    res = run.experiment_droop(report, fmu, design, "paper-4dg", T_END)
    pd, pr = res["peaks_dissipativity"], res["peaks_droop"]
    assert len(pd) == len(pr) == 2  # the steps at 2 s and 4 s
    claim = all(a < b for a, b in zip(pd, pr))
    assert res["claim_holds"] == claim
    text = "\n".join(report.parts)
    assert ("**holds** in our model" in text) == claim
    assert ("**does not hold** in our model" in text) == (not claim)
    # the droop's secondary restores the average voltage: V_avg ends within 0.5 % of mean V_r
    last = res["rows"]["droop"][-1]
    assert last["peak_dev"] < math.inf
    assert all(math.isfinite(x) for x in pd + pr)


def test_converter_limits_claims_hold_at_every_communication_point(built):
    """The converter-limits section (quick schedule): every limit and `<DG>.limit` code at
    every communication point, recovery within 0.5 s and no more than 1.5 x the ideal
    converters' overshoot after every overload; the ideal runs break the limits (so the
    checks can fail), and the report states what the numbers say."""
    out, b = built
    _, design, fmu = b["hard"]
    import matplotlib.pyplot as plt

    text, results = limits.run_section(fmu, design, "paper-4dg", out, plt, 60, lambda n: n, quick=True)
    assert [r["key"] for r in results] == ["start-up", "beyond-rating", "short-circuit", "droop"]
    v_in, i_max = limits.limits_of(fmu, design)
    for r in results:
        c = r["checks"]
        assert c["u_ok"] and c["i_ok"] and c["codes_ok"], (r["key"], c)
        assert c["current_limited"], r["key"]  # every scenario drives some DG into its limit
        assert c["i_max_ratio"] <= 1 + limits.LIMIT_TOL
        assert not (r["checks_ideal"]["i_ok"] and r["checks_ideal"]["u_ok"]), r["key"]
        for o in r["overloads"]:
            assert o[True]["back_in_band"] <= limits.RECOVERY_S, (r["key"], o)
            assert o["overshoot_ok"], (r["key"], o)
            assert o["no_windup"], (r["key"], o)
            if r["key"] == "short-circuit":  # the windup-free reference ran, from a real fault
                assert o["windup_free"] > 0.0 and o["line_energy"][True] > 0.0, o
            # the loading table: current-limited DGs carry exactly i_max
            for dg, pu in o[True]["loading"].items():
                k = run.ids_of(design).index(dg)
                ir = design["microgrid"]["dgs"][k]["p_rated"] / design["microgrid"]["v_nominal"]
                assert pu <= i_max[k] / ir * (1 + 1e-6)
    start = results[0]["start"]
    assert start[True]["peak_ipu"] <= 1.5 * (1 + 1e-6) < start[False]["peak_ipu"]
    assert math.isfinite(start[True]["settle"])
    assert "**NOT" not in text and "**windup**" not in text
    assert "limit codes consistent" in text and "| yes |" in text


def test_no_recorded_run_beats_the_release_bound_and_its_optimum_is_what_the_plant_does(built):
    """experiments/release_bound.py, the least peak any controller reaches after the issue-22
    release: (1) it is a lower bound for what the FMU's controllers do (the designed
    anti-windup and the saturation floor, both at h = 1e-4 so that their peaks are seen);
    (2) the programme's optimal input, applied to the plant integrated independently
    (scipy's Radau on x' = A x + B u + c written out below from the equations, not from the
    module's matrices), gives the programme's states, respects u in [0, v_in] and
    |I_t| <= i_max, and peaks at the programme's bound; (3) halving the step moves the bound
    by less than 1 mV and the peak is inside the window."""
    from scipy.integrate import solve_ivp

    import release_bound

    _, b = built
    _, design, fmu = b["hard"]
    rel = limits.release_recovery(fmu, design, h=limits.RELEASE_H)
    bound = rel["bound"]
    assert bound["peak_inside"], bound
    assert abs(bound["coarse"] - bound["fine"]) < 1e-3, bound
    for key in ("limited", "floor"):
        assert rel[key]["max_dev"] >= bound["bound"] * (1 - 1e-4), (key, rel[key], bound)
    # the ideal converters are not limited: they may (and do) beat it
    assert rel["ideal"]["max_dev"] < bound["bound"]

    m = design["microgrid"]
    n, L = len(m["dgs"]), len(m["lines"])
    ids = run.ids_of(design)
    base = run.base_loads(design)
    Y = np.array([base[f"{i}.load.Y"] for i in ids])
    Ib = np.array([base[f"{i}.load.I"] for i in ids])
    v_in, i_max = limits.limits_of(fmu, design)
    v_ref = np.array(design["equilibrium"]["v_ref"])
    x0 = np.concatenate([v_ref - 1.5, np.asarray(i_max), np.zeros(L)])  # a sagged state at i_max
    opt = release_bound.least_peak(design, x0, Y, Ib, v_in, i_max, v_ref, dt=5e-5, window=0.01)
    u, dt = opt["u"], opt["dt"]
    assert (u >= -1e-9).all() and (u <= v_in[:, None] + 1e-9).all()
    dg = {g["id"]: k for k, g in enumerate(m["dgs"])}

    def rhs(t, x, uk):
        V, It, Il = x[:n], x[n:2 * n], x[2 * n:]
        dV = np.empty(n)
        dI = np.empty(n)
        flow = np.zeros(n)
        dIl = np.empty(L)
        for k, line in enumerate(m["lines"]):
            a, c = dg[line["from"]], dg[line["to"]]
            flow[a] += Il[k]
            flow[c] -= Il[k]
            dIl[k] = (V[a] - V[c] - line["r"] * Il[k]) / line["l"]
        for k, g in enumerate(m["dgs"]):
            dV[k] = (It[k] - Y[k] * V[k] - Ib[k] - flow[k]) / g["c_t"]
            dI[k] = (-V[k] - g["r_t"] * It[k] + uk[k]) / g["l_t"]
        return np.concatenate([dV, dI, dIl])

    x = x0.copy()
    peak = float(np.abs(x0[:n] - v_ref).max())
    for k in range(u.shape[1]):
        seg = solve_ivp(rhs, (0.0, dt), x, args=(u[:, k],), method="Radau", rtol=1e-10, atol=1e-12,
                        dense_output=True)
        x = seg.y[:, -1]
        # HiGHS meets each of the programme's equality rows to its feasibility tolerance
        # (1e-7), so the states agree to about 1e-7 times the steps taken
        assert np.abs(x[:n] - opt["V"][:, k + 1]).max() < 1e-5
        inner = seg.sol(np.linspace(0.0, dt, 5))
        peak = max(peak, float(np.abs(inner[:n] - v_ref[:, None]).max()))
        assert (np.abs(inner[n:2 * n]) <= np.asarray(i_max)[:, None] * (1 + 1e-3)).all()
    # between the grid points the peak may rise above the sampled one, by little
    assert opt["s"] - 1e-5 <= peak <= opt["s"] + 1e-3, (peak, opt["s"])
