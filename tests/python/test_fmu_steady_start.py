"""The steady start (`init.steady_state`, default true): the FMU begins in the DC operating
point of the inputs and parameters in effect when initialization ends.

Expected values come from outside the FMU: the design file's `equilibrium` block (Theorem 1:
V = V_r, I_t = I_tE, line currents, u_S), and, with constant-power loads, a root of the DC
equations solved here with scipy from resources/design.json alone:

    KCL       0 = I_t,i − Y_i V_i − Ibar_i − P_i / V_i − sum_l B_il I_l
    converter 0 = −V_i − R_ti I_t,i + u_i
              u_i = V*_i + R_ti Ir_i I_s + kP_i (V_i − V*_i) + kI_i v_i + sum_j k_ij (y_j − y_i)
    PI        0 = V_i − V*_i,             V*_i = V_ri + z_i − sum_j kp_ij (y_i − y_j)  (z = 0
                                          without the secondary layer), y_i = I_t,i / Ir_i
    line      0 = −R_l I_l + sum_i B_il V_i
    secondary 0 = e_i = sum_j k_ij (y_i − y_j)  (i < N), 0 = sum_i z_i  (the conserved sum)

(k_ij, kp_ij the sharing layer's per-link gains, sharing_gains.py)
"""

import numpy as np
import pytest
import scipy.optimize
from conftest import initialized_slave
from fmpy import read_model_description
from sharing_gains import sharing_gains
from test_fmu_trajectories import Reference


class Dc(Reference):
    """The DC equations of the closed loop, from a design file (the design's data as
    test_fmu_trajectories' Reference reads them, plus the loads and the secondary graph)."""

    def __init__(self, design):
        super().__init__(design)
        m = design["microgrid"]
        self.Y = np.array([0.0 if g["load"]["r"] is None else 1 / g["load"]["r"] for g in m["dgs"]])
        self.Ibar = np.array([g["load"]["i"] for g in m["dgs"]])
        self.kc = np.array([g.get("kc", 0.0) or 0.0 for g in design["local"]])
        n = self.n
        # the secondary layer's gains k_ij, kp_ij (sharing_gains.py)
        self.K2, self.KP2 = sharing_gains(design)

    def residual(self, x, P, secondary):
        n, L = self.n, self.L
        V, It, v, Il, z = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:3 * n + L], x[3 * n + L:]
        y = It / self.Ir
        e = (self.K2 * (y[:, None] - y[None, :])).sum(axis=1)
        ep = (self.KP2 * (y[:, None] - y[None, :])).sum(axis=1)
        Vs = self.Vr + (z - ep if secondary else 0.0)
        uG = self.K @ y - self.K.sum(axis=1) * y
        u = (Vs + self.R * self.Ir * self.Is + self.kp * (V - Vs) + self.ki * v
             + self.kc * (It - self.Ir * self.Is) + uG)
        kcl = It - self.Y * V - self.Ibar - P / V - self.B @ Il
        conv = -V - self.R * It + u
        pi = V - Vs
        line = -self.Rl * Il + self.B.T @ V
        sec = np.concatenate([e[:-1], [z.sum()]]) if secondary else z
        return np.concatenate([kcl, conv, pi, line, sec]), u

    def solve(self, P, secondary=False):
        """Outputs {name: value} at the root (scipy hybr from the design's equilibrium).
        The integrators are solved for in volts, w_i = kI_i v_i (with kI ~ 10^4 1/s, v itself
        is ~10^-4 V·s and hybr's steps would be badly scaled)."""
        n, L = self.n, self.L
        scale = np.ones(4 * n + L)
        scale[2 * n:3 * n] = np.where(self.ki != 0, 1.0 / np.where(self.ki != 0, self.ki, 1.0), 1.0)

        def f(w):
            return self.residual(w * scale, P, secondary)[0]

        w0 = np.concatenate([self.Vr, self.Ir * self.Is, np.zeros(n), np.zeros(L), np.zeros(n)])
        w0[3 * n:3 * n + L] = (self.B.T @ self.Vr) / self.Rl
        sol = scipy.optimize.root(f, w0, method="hybr", options={"xtol": 1e-14})
        x = sol.x * scale
        res, u = self.residual(x, P, secondary)
        assert sol.success or np.abs(res).max() < 1e-9, sol.message
        assert np.abs(res).max() < 1e-9, res
        V, It, Il = x[:n], x[n:2 * n], x[3 * n:3 * n + L]
        return self.outputs(V, It, Il, u)

    def outputs(self, V, It, Il, u):
        out = {}
        for i, g in enumerate(self.dgs):
            out[f"{g}.V"], out[f"{g}.I_t"], out[f"{g}.u"] = V[i], It[i], u[i]
            out[f"{g}.I_pu"] = It[i] / self.Ir[i]
        for k, l in enumerate(self.lines):
            out[f"{l}.I"] = Il[k]
        out["V_avg"] = V.mean()
        ipu = It / self.Ir
        out["I_pu_spread"] = ipu.max() - ipu.min()
        return out


def design_outputs(design, dc):
    """Every output at the design's equilibrium block."""
    eq = design["equilibrium"]
    return dc.outputs(np.array(eq["v_ref"]), np.array(eq["i_t"]), np.array(eq["i_line"]),
                      np.array(eq["u_s"]))


def run(fmu, inputs, seconds=1.0, h=1e-3):
    """Outputs {name: (value at t = 0, value after `seconds`)} with `inputs` set before
    initialization and held."""
    md = read_model_description(str(fmu))
    slave, vrs = initialized_slave(fmu, "steady", inputs)
    names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    out_vrs = [vrs[n] for n in names]
    first = slave.getReal(out_vrs)
    for k in range(int(round(seconds / h))):
        slave.doStep(k * h, h)
    last = slave.getReal(out_vrs)
    slave.freeInstance()
    return {n: (a, b) for n, a, b in zip(names, first, last)}


def assert_outputs(got, want, which, rtol=1e-9):
    """Each output within rtol of `want`, relative to its magnitude (the spread, ~0,
    relative to 1 pu); `which` = 0 (t = 0) or 1 (after the run)."""
    assert set(got) == set(want), set(got) ^ set(want)
    worst = 0.0
    for name, w in want.items():
        g = got[name][which]
        scale = 1.0 if name == "I_pu_spread" else max(abs(w), 1e-12)
        err = abs(g - w) / scale
        worst = max(worst, err)
        assert err <= rtol, f"{name}: {g!r} vs {w!r} ({err:.2e})"
    return worst


def test_outputs_start_and_stay_at_the_design_equilibrium(fmu4):
    design = fmu4.design
    dc = Dc(design)
    want = design_outputs(design, dc)
    out = run(fmu4.fmu, {})
    e0 = assert_outputs(out, want, 0)
    e1 = assert_outputs(out, want, 1)
    print(f"steady start vs the design's equilibrium: t = 0 {e0:.2e}, after 1 s {e1:.2e}")


@pytest.mark.parametrize("name", ["paper-10dg"])
def test_the_10_dg_microgrid_starts_at_its_equilibrium_too(built_fmus, name):
    built = built_fmus[name]
    out = run(built.fmu, {}, seconds=0.2)
    dc = Dc(built.design)
    want = design_outputs(built.design, dc)
    assert_outputs(out, want, 0)
    assert_outputs(out, want, 1)


@pytest.mark.parametrize("secondary", [False, True])
def test_constant_power_loads_start_at_the_root_of_the_dc_equations(fmu4, secondary):
    """A constant-power load on DG2 and a constant-power source on DG4: the FMU's start
    and its state after 1 s equal scipy's root of the DC equations (1e-9), and the start
    is flat (after 1 s = t = 0 to 1e-9)."""
    design = fmu4.design
    dc = Dc(design)
    P = np.zeros(dc.n)
    P[1], P[3] = 200.0, -120.0
    inputs = {f"{g}.load.P": float(P[i]) for i, g in enumerate(dc.dgs)}
    inputs["layers.secondary"] = secondary
    want = dc.solve(P, secondary)
    if secondary:
        # the secondary layer moves the voltages off V_r: Newton had work to do
        assert max(abs(want[f"{g}.V"] - v) for g, v in zip(dc.dgs, dc.Vr)) > 1e-4
    out = run(fmu4.fmu, inputs)
    e0 = assert_outputs(out, want, 0)
    e1 = assert_outputs(out, want, 1)
    flat = max(abs(b - a) / max(abs(a), 1.0) for a, b in out.values())
    print(f"CPL steady start (secondary {secondary}): vs scipy {e0:.2e} / {e1:.2e}, flat {flat:.2e}")
    assert flat <= 1e-9
