"""The secondary sharing layer's communication network through the FMU, as a user drives it
with fmpy: `layers.secondary` starts on for a design whose secondary certificate holds,
a lost link (`comm.<a>.<b>.up` = false) leaves sharing on the links still up, and the
sampled, delayed exchange (`comm.period`, `comm.delay`) matches an INDEPENDENT reference.

The design is made as a user would: `dcmg synthesize` then `dcmg secondary` on
examples/paper-4dg.json.

The reference is written here from the equations of FMU-INTERFACE.md and DESIGN-FORMAT.md
alone with numpy/scipy (no dcmg code). State x = [V_i, I_ti, v_i per DG; I_l per line;
z_i per DG], y_i = I_ti / Ir_i, ideal converters, constant-impedance and -current loads:

    C_i V_i'  = I_ti - Y_i V_i - Ibar_i - sum_l B_il I_l
    L_i I_ti' = -V_i - R_i I_ti + u_i
        v_i'  = V_i - V*_i
        z_i'  = -sum_j k_ij  (y_i - yhat_j)
    V*_i = V_ri + z_i - sum_j kp_ij (y_i - yhat_j)
    u_i  = V*_i + R_i Ir_i I_s + kP_i (V_i - V*_i) + kI_i v_i + kC_i (I_ti - Ir_i I_s)
           + sum_j K_ij (y_j - y_i)
    L_l I_l'  = -R_l I_l + sum_i B_il V_i

with (k_ij, kp_ij) = (k_ji, kp_ji) a link's own gains `[a, b, k, k_p]` or the block's, and
yhat_j DG j's per-unit current as its neighbours hold it: sampled every T from t = 0 and
received tau later (before the first arrival, y_j(0)), or with T = 0 the pure delay
yhat_j(t) = y_j(t - tau) (y_j(0) before tau). Linear in x and yhat:
x' = A x + c + Bh yhat. The sampled exchange is a linear hybrid system stepped exactly with
scipy's expm from event to event; the delayed one a delay differential equation solved by
the method of steps with solve_ivp (DOP853), the history from the dense output of the
earlier segments.
"""

import collections
import json

import numpy as np
import pytest
import scipy.linalg
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from conftest import initialized_slave, run_dcmg
from experiments.lost_links import spread_after_load_step
from sharing_gains import sharing_gains
from test_fmu_trajectories import Reference


@pytest.fixture(scope="module")
def built(tmp_path_factory, dcmg_bin, examples):
    """paper-4dg: the synthesised design (no secondary block), the design with `dcmg
    secondary`'s block, and their FMUs."""
    out = tmp_path_factory.mktemp("exchange")
    primary, shared = out / "primary.json", out / "shared.json"
    run_dcmg(dcmg_bin, "synthesize", examples["paper-4dg"], "-o", primary, "--secondary", "none")
    run_dcmg(dcmg_bin, "secondary", primary, "-o", shared)
    fmus = {}
    for name, design in [("primary", primary), ("shared", shared)]:
        fmus[name] = out / f"{name}.fmu"
        run_dcmg(dcmg_bin, "package", design, "-o", fmus[name])
    return {"out": out, "design": json.loads(shared.read_text()), "fmu": fmus, "dcmg": dcmg_bin}


def start_of(fmu, name):
    md = read_model_description(str(fmu))
    return next(v.start for v in md.modelVariables if v.name == name)


def test_layers_secondary_starts_on_for_a_certified_secondary_design(built):
    design = built["design"]
    assert design["secondary"]["certificate"]["holds"], "dcmg secondary certifies paper-4dg"
    assert validate_fmu(str(built["fmu"]["shared"])) == []
    assert start_of(built["fmu"]["shared"], "layers.secondary") == "true"
    md = read_model_description(str(built["fmu"]["shared"]))
    comm = {v.name: v for v in md.modelVariables if v.name.startswith("comm.")}
    _, switches = links_of(design)
    assert sorted(comm) == sorted(switches + ["comm.period", "comm.delay"])
    assert all(comm[s].causality == "input" and comm[s].type == "Boolean" for s in switches)
    assert all(comm[p].variability == "fixed" and comm[p].unit == "s" for p in ("comm.period", "comm.delay"))
    slave, vrs = initialized_slave(built["fmu"]["shared"], "on")
    assert slave.getBoolean([vrs["layers.secondary"]]) == [True]
    slave.terminate()
    slave.freeInstance()
    # without the block, or with a certificate that does not hold: off
    assert start_of(built["fmu"]["primary"], "layers.secondary") == "false"
    failed = json.loads(json.dumps(design))
    failed["secondary"]["certificate"]["holds"] = False
    path = built["out"] / "failed.json"
    path.write_text(json.dumps(failed))
    fmu = built["out"] / "failed.fmu"
    run_dcmg(built["dcmg"], "package", path, "-o", fmu)
    assert start_of(fmu, "layers.secondary") == "false"


def links_of(design):
    """The sharing links as DG index pairs, and their input names."""
    dgs = [g["id"] for g in design["microgrid"]["dgs"]]
    links = design["secondary"]["links"]
    return ([(dgs.index(l[0]), dgs.index(l[1])) for l in links],
            [f"comm.{l[0]}.{l[1]}.up" for l in links])


def connected(n, pairs):
    seen, stack = {0}, [0]
    while stack:
        v = stack.pop()
        for a, b in pairs:
            for p, q in ((a, b), (b, a)):
                if p == v and q not in seen:
                    seen.add(q)
                    stack.append(q)
    return len(seen) == n


def test_a_lost_link_still_shares_on_the_remaining_graph_and_a_cut_does_not(built):
    design = built["design"]
    n = len(design["microgrid"]["dgs"])
    pairs, names = links_of(design)
    assert connected(n, pairs)
    kept = [k for k in range(len(pairs)) if connected(n, pairs[:k] + pairs[k + 1:])]
    assert kept, "a link whose loss leaves the network connected"
    for k in kept:
        before, _, end = spread_after_load_step(built["fmu"]["shared"], design, [names[k]])
        print(f"without {names[k]}: I_pu_spread {before:.2e} before the step, {end:.2e} at 10 s")
        assert end < 1e-3
    # a cut: a bridge of the network if it has one, else every link of DG1. The part of
    # the grid it separates keeps its share: the spread the step leaves stays (it does not
    # decay between 5 s and 10 s), orders of magnitude above the connected network's
    bridges = [k for k in range(len(pairs)) if k not in kept]
    cut = [names[bridges[0]]] if bridges else [names[k] for k, p in enumerate(pairs) if 0 in p]
    before, middle, end = spread_after_load_step(built["fmu"]["shared"], design, cut)
    print(f"without {cut}: I_pu_spread {before:.2e} before, {middle:.2e} at 5 s, {end:.2e} at 10 s")
    _, _, shared = spread_after_load_step(built["fmu"]["shared"], design, [])
    print(f"every link up: I_pu_spread {shared:.2e} at 10 s")
    assert shared < 1e-3
    assert end > 1e-4 and end > 1e6 * shared
    assert abs(end - middle) < 1e-2 * end


class SharingReference(Reference):
    """The closed loop with the secondary layer (module docstring), from the design file."""

    def __init__(self, design):
        # the plant data, references and gains, read as the ideal converters' reference does
        Reference.__init__(self, design)
        # the per-link gains k_ij, kp_ij (sharing_gains.py)
        self.k2, self.kp2 = sharing_gains(design)
        self.dim = 4 * self.n + self.L

    V = staticmethod(lambda i: 3 * i)
    It = staticmethod(lambda i: 3 * i + 1)
    vi = staticmethod(lambda i: 3 * i + 2)

    def z(self, i):
        return 3 * self.n + self.L + i

    def Il(self, l):
        return 3 * self.n + l

    def system(self, Y, Ibar):
        """A, c, Bh of x' = A x + c + Bh yhat, and C with y = C x."""
        n, L, D = self.n, self.L, self.dim
        A, c, Bh, C = np.zeros((D, D)), np.zeros(D), np.zeros((D, n)), np.zeros((n, D))
        V, It, vi = self.V, self.It, self.vi
        for i in range(n):
            C[i, It(i)] = 1 / self.Ir[i]
        for i in range(n):
            A[V(i), It(i)] = 1 / self.C[i]
            A[V(i), V(i)] = -Y[i] / self.C[i]
            for l in range(L):
                A[V(i), self.Il(l)] = -self.B[i, l] / self.C[i]
            c[V(i)] = -Ibar[i] / self.C[i]
            # V*_i = Vr_i + z_i - dP_i y_i + sum_j kp_ij yhat_j  (as a row over x, and Bh)
            vstar = np.zeros(D)
            vstar[self.z(i)] = 1.0
            vstar -= self.kp2[i].sum() * C[i]
            vstar_h = self.kp2[i].copy()
            alpha = 1 - self.kp[i]
            # L I' = -V - R I + u,  u = alpha V* + R Ir Is + kP V + kI v + kC (I - Ir Is) + u_G
            row = alpha * vstar
            row[V(i)] += self.kp[i] - 1
            row[It(i)] += -self.R[i] + self.kc[i]
            row[vi(i)] += self.ki[i]
            for j in range(n):
                row[It(j)] += self.K[i, j] / self.Ir[j]
                row[It(i)] -= self.K[i, j] / self.Ir[i]
            A[It(i)] = row / self.Lt[i]
            Bh[It(i)] = alpha * vstar_h / self.Lt[i]
            c[It(i)] = (alpha * self.Vr[i] + self.R[i] * self.Ir[i] * self.Is
                        - self.kc[i] * self.Ir[i] * self.Is) / self.Lt[i]
            # v' = V - V*
            A[vi(i)] = -vstar
            A[vi(i), V(i)] += 1
            Bh[vi(i)] = -vstar_h
            c[vi(i)] = -self.Vr[i]
            # z' = -dI_i y_i + sum_j k_ij yhat_j
            A[self.z(i)] = -self.k2[i].sum() * C[i]
            Bh[self.z(i)] = self.k2[i]
        for l in range(L):
            A[self.Il(l), self.Il(l)] = -self.Rl[l] / self.Ll[l]
            for i in range(n):
                A[self.Il(l), V(i)] = self.B[i, l] / self.Ll[l]
        return A, c, Bh, C

    def names(self):
        return Reference.names(self) + [f"{g}.z" for g in self.dgs]


def exact(A, c, x, dt):
    """x(t + dt) of x' = A x + c: expm([[A, c], [0, 0]] dt)."""
    D = len(x)
    M = np.zeros((D + 1, D + 1))
    M[:D, :D], M[:D, D] = A, c
    return (scipy.linalg.expm(M * dt) @ np.append(x, 1.0))[:D]


def sampled_reference(systems, x0, period, delay, times, switch):
    """The hybrid system, event to event; `systems` = (before, after) the input switch at
    time `switch`; the state (and yhat) at each of `times`."""
    (A0, c0, B0, C), (A1, c1, B1, _) = systems
    x, t = x0.copy(), 0.0
    held = C @ x0
    pending = collections.deque()
    next_sample = 0
    events = set(times) | {switch}
    k = 0
    while k * period <= times[-1] + period:
        events |= {k * period, k * period + delay}
        k += 1
    merged = []
    for e in sorted(e for e in events if e <= times[-1] + 1e-12):
        if not merged or e > merged[-1] + 1e-12:
            merged.append(e)
    states, holds = [], []
    out = 0
    for te in merged:
        if te > t:
            A, c, Bh = (A0, c0, B0) if t < switch - 1e-12 else (A1, c1, B1)
            x = exact(A, c + Bh @ held, x, te - t)
            t = te
        while next_sample * period <= t + 1e-12:  # samples first
            pending.append((next_sample * period + delay, C @ x))
            next_sample += 1
        while pending and pending[0][0] <= t + 1e-12:
            held = pending.popleft()[1]
        if out < len(times) and abs(t - times[out]) <= 1e-12:
            states.append(x.copy())
            holds.append(held.copy())
            out += 1
    assert out == len(times)
    return np.array(states), np.array(holds)


def delayed_reference(systems, x0, delay, times, switch):
    """The delay differential equation by the method of steps: segments between the
    breakpoints k tau and switch + k tau (where the solution's derivatives jump), each
    solved by DOP853 with the delayed values from the earlier segments' dense output."""
    (A0, c0, B0, C), (A1, c1, B1, _) = systems
    t_end = times[-1]
    cuts = {t_end, switch} | {k * delay for k in range(1, int(t_end / delay) + 2)}
    cuts |= {switch + k * delay for k in range(int(t_end / delay) + 2)}
    cuts = sorted(t for t in cuts if 0 < t <= t_end + 1e-12)
    segments = []  # (start, end, dense solution)
    y0 = C @ x0

    def past(s):
        if s <= 0:
            return y0
        for a, b, sol in segments:
            if a - 1e-15 <= s <= b + 1e-15:
                return C @ sol(s)
        raise AssertionError(f"no history at {s}")

    scale = np.maximum(np.abs(x0), 1.0)
    x, t = x0.copy(), 0.0
    for te in cuts:
        A, c, Bh = (A0, c0, B0) if t < switch - 1e-12 else (A1, c1, B1)
        rhs = lambda s, xs: A @ xs + c + Bh @ past(s - delay)
        sol = solve_ivp(rhs, (t, te), x, method="DOP853", rtol=1e-12, atol=1e-12 * scale,
                        dense_output=True)
        assert sol.success, sol.message
        segments.append((t, te, sol.sol))
        x, t = sol.y[:, -1], te
    states = []
    for s in times:
        states.append(x0.copy() if s <= 0 else next(sol(s) for a, b, sol in segments
                                                     if a - 1e-15 <= s <= b + 1e-15))
    holds = [past(s - delay) for s in times]
    return np.array(states), np.array(holds)


CASES = [(0.01, 0.01), (0.01, 0.025), (0.0, 0.005)]


@pytest.mark.parametrize("period,delay", CASES)
def test_the_exchange_matches_an_independent_reference(built, period, delay):
    design = built["design"]
    ref = SharingReference(design)
    n = ref.n
    h, t_end, switch = 7e-4, 0.3003, 0.049  # steps of 0.7 ms: events fall inside them
    steps = int(round(t_end / h))
    start = {"comm.period": period, "comm.delay": delay, "limits.enabled": False}
    slave, vrs = initialized_slave(built["fmu"]["shared"], "exchange", start)
    assert slave.getBoolean([vrs["layers.secondary"]]) == [True]
    names = ref.names()
    out = [vrs[x] for x in names]
    hold_vrs = [vrs[f"{g}.y_hat"] for g in ref.dgs]
    load_vrs = [vrs[f"{g}.load.I"] for g in ref.dgs]
    dgs = design["microgrid"]["dgs"]
    Y = np.array([0.0 if g["load"]["r"] is None else 1 / g["load"]["r"] for g in dgs])
    Ibar = np.array([g["load"]["i"] for g in dgs])
    assert all(g["load"]["p"] == 0 for g in dgs), "the reference is linear"
    x0 = np.array(slave.getReal(out))
    rows, holds = [x0], [slave.getReal(hold_vrs)]
    for k in range(steps):
        t = k * h
        if abs(t - switch) < 1e-9:
            slave.setReal(load_vrs, list(Ibar + 1.0))
        slave.doStep(t, h)
        rows.append(slave.getReal(out))
        holds.append(slave.getReal(hold_vrs))
    slave.terminate()
    slave.freeInstance()
    fmu_x, fmu_hold = np.array(rows), np.array(holds)
    systems = (ref.system(Y, Ibar), ref.system(Y, Ibar + 1.0))
    # the start state is the steady state with yhat = y
    A, c, Bh, C = systems[0]
    rate = A @ x0 + c + Bh @ (C @ x0)
    assert np.abs(rate).max() < 1e-7, f"not at rest: {np.abs(rate).max():.2e}"
    times = [k * h for k in range(steps + 1)]
    if period > 0:
        ref_x, ref_hold = sampled_reference(systems, x0, period, delay, times, switch)
    else:
        ref_x, ref_hold = delayed_reference(systems, x0, delay, times, switch)
    scale = np.maximum(np.abs(ref_x).max(axis=0), 1e-3)
    err = (np.abs(fmu_x - ref_x) / scale).max()
    err_hold = np.abs(fmu_hold - ref_hold).max()
    print(f"(T, tau) = ({period}, {delay}): max scaled state error {err:.2e}, "
          f"y_hat {err_hold:.2e}")
    assert err < 1e-6
    assert err_hold < 1e-6
    # the exchange matters: the continuous one is far from it
    cont = dict(start, **{"comm.period": 0.0, "comm.delay": 0.0})
    slave, vrs = initialized_slave(built["fmu"]["shared"], "continuous", cont)
    for k in range(steps):
        t = k * h
        if abs(t - switch) < 1e-9:
            slave.setReal(load_vrs, list(Ibar + 1.0))
        slave.doStep(t, h)
    last = np.array(slave.getReal(out))
    slave.terminate()
    slave.freeInstance()
    assert (np.abs(last - ref_x[-1]) / scale).max() > 1e-4
