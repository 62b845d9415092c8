"""Trajectories of the FMU against an INDEPENDENT exact zero-order-hold solution.

The runs start from the zero state (`init.steady_state = false`, V0 = I_t0 = I0 = 0), so
that the start-up transient is part of what is compared.

The reference is built here from `resources/design.json` alone with numpy/scipy — it
shares no code with the FMU. State x = [V_i, I_ti, v_i per DG; I_l per line]; with the
inputs held over a step (ZOH) the closed loop is x' = A x + c, and

    [x(t+h); 1] = expm([[A, c], [0, 0]] h) [x(t); 1]

(the augmented-matrix form of the exact ZOH step). Equations (paper Eqs. (1)-(5), (7),
(9), (12); FMU-INTERFACE.md), layers steady-state/local/distributed on, secondary off,
ideal converters (`limits.enabled = false`; the limits are tested in test_fmu_limits.py):

    C_i V_i'  = I_ti - Y_i V_i - Ibar_i - sum_l B_il I_l + w_vi
    L_i I_ti' = -V_i - R_i I_ti + u_i + w_ci
        v_i'  = V_i - V_ri
    u_i = V_ri + R_i Ir_i I_s + kP_i (V_i - V_ri) + kI_i v_i + sum_j k_ij (I_tj/Ir_j - I_ti/Ir_i)
    L_l I_l'  = -R_l I_l + sum_i B_il V_i + w_l
"""

import zipfile
import json

import numpy as np
import pytest
import scipy.linalg
from fmpy import read_model_description, extract, simulate_fmu
from fmpy.fmi2 import FMU2Slave

from conftest import initialized_slave


class Reference:
    """The closed loop from the design file; `plant` overrides plant data by FMU name
    (`DG1.C_t`, `L2.R`, ...): the simulated plant changes, the controller (u_S with the
    design's R_t) does not."""

    def __init__(self, design, plant=None):
        m = design["microgrid"]
        self.dgs = [g["id"] for g in m["dgs"]]
        self.lines = [l["id"] for l in m["lines"]]
        n, L = len(self.dgs), len(self.lines)
        self.n, self.L = n, L
        self.C = np.array([g["c_t"] for g in m["dgs"]])
        self.Lt = np.array([g["l_t"] for g in m["dgs"]])
        self.R = np.array([g["r_t"] for g in m["dgs"]])
        self.Ir = np.array([g["p_rated"] for g in m["dgs"]]) / m["v_nominal"]
        self.Rl = np.array([l["r"] for l in m["lines"]])
        self.Ll = np.array([l["l"] for l in m["lines"]])
        self.R_design = self.R.copy()
        for name, value in (plant or {}).items():
            owner, field = name.rsplit(".", 1)
            if owner in self.dgs:
                arr = {"R_t": self.R, "L_t": self.Lt, "C_t": self.C}[field]
                arr[self.dgs.index(owner)] = value
            else:
                arr = {"R": self.Rl, "L": self.Ll}[field]
                arr[self.lines.index(owner)] = value
        self.B = np.zeros((n, L))
        for k, l in enumerate(m["lines"]):
            self.B[self.dgs.index(l["from"]), k] += 1
            self.B[self.dgs.index(l["to"]), k] -= 1
        self.Vr = np.array(design["equilibrium"]["v_ref"])
        self.Is = design["equilibrium"]["i_s"]
        self.kp = np.array([g["kp"] for g in design["local"]])
        self.ki = np.array([g["ki"] for g in design["local"]])
        # current feedback kC (Ohm, DESIGN-FORMAT.md local[i].kc, absent = 0)
        self.kc = np.array([g.get("kc") or 0.0 for g in design["local"]])
        self.K = np.array(design["distributed"]["k"])
        self._cache = {}

    def size(self):
        return 3 * self.n + self.L

    def system(self, Y, Ibar, wv, wc, wl):
        n, L = self.n, self.L
        A = np.zeros((self.size(), self.size()))
        c = np.zeros(self.size())
        V = lambda i: 3 * i
        It = lambda i: 3 * i + 1
        vi = lambda i: 3 * i + 2
        Il = lambda l: 3 * n + l
        for i in range(n):
            A[V(i), It(i)] = 1 / self.C[i]
            A[V(i), V(i)] = -Y[i] / self.C[i]
            for l in range(L):
                A[V(i), Il(l)] = -self.B[i, l] / self.C[i]
            c[V(i)] = (-Ibar[i] + wv[i]) / self.C[i]
            # u_i
            A[It(i), V(i)] += (-1 + self.kp[i]) / self.Lt[i]
            A[It(i), It(i)] += -self.R[i] / self.Lt[i]
            A[It(i), vi(i)] += self.ki[i] / self.Lt[i]
            # kC (I_ti − I_rated,i I_s)
            A[It(i), It(i)] += self.kc[i] / self.Lt[i]
            for j in range(n):
                A[It(i), It(j)] += self.K[i, j] / self.Ir[j] / self.Lt[i]
                A[It(i), It(i)] -= self.K[i, j] / self.Ir[i] / self.Lt[i]
            c[It(i)] = (self.Vr[i] + self.R_design[i] * self.Ir[i] * self.Is - self.kp[i] * self.Vr[i]
                        - self.kc[i] * self.Ir[i] * self.Is + wc[i]) / self.Lt[i]
            A[vi(i), V(i)] = 1
            c[vi(i)] = -self.Vr[i]
        for l in range(L):
            A[Il(l), Il(l)] = -self.Rl[l] / self.Ll[l]
            for i in range(n):
                A[Il(l), V(i)] = self.B[i, l] / self.Ll[l]
            c[Il(l)] = wl[l] / self.Ll[l]
        return A, c

    def step_matrix(self, inputs, h):
        key = (tuple(np.concatenate([np.ravel(x) for x in inputs])), h)
        if key not in self._cache:
            A, c = self.system(*inputs)
            N = self.size()
            M = np.zeros((N + 1, N + 1))
            M[:N, :N] = A
            M[:N, N] = c
            self._cache[key] = scipy.linalg.expm(M * h)
        return self._cache[key]

    def simulate(self, schedule, h, steps):
        """schedule(t) -> (Y, Ibar, wv, wc, wl) held over [t, t+h); returns states at k h."""
        x = np.zeros(self.size() + 1)
        x[-1] = 1
        out = [x[:-1].copy()]
        for k in range(steps):
            x = self.step_matrix(schedule(k * h), h) @ x
            x[-1] = 1
            out.append(x[:-1].copy())
        return np.array(out)

    def names(self):
        """FMU variable names of the state components (None for the integrators)."""
        names = []
        for g in self.dgs:
            names += [f"{g}.V", f"{g}.I_t", f"{g}.v"]
        names += [f"{l}.I" for l in self.lines]
        return names


def base_inputs(ref, design):
    dgs = design["microgrid"]["dgs"]
    Y = np.array([0.0 if g["load"]["r"] is None else 1 / g["load"]["r"] for g in dgs])
    Ibar = np.array([g["load"]["i"] for g in dgs])
    assert all(g["load"]["p"] == 0 for g in dgs), "the reference is linear (no constant-power load)"
    return Y, Ibar, np.zeros(ref.n), np.zeros(ref.n), np.zeros(ref.L)


T_EVENT = (0.037, 0.074, 0.111)


def schedule_for(ref, design):
    """A piecewise-constant schedule changing on the common grid of 1e-4, 1e-3, 3.7e-4."""
    Y0, I0, wv0, wc0, wl0 = base_inputs(ref, design)

    def schedule(t):
        Y, Ibar, wv, wc, wl = Y0.copy(), I0.copy(), wv0.copy(), wc0.copy(), wl0.copy()
        eps = 1e-12
        if t >= T_EVENT[0] - eps:
            Ibar[1] += 5.0
        if t >= T_EVENT[1] - eps:
            Y[0] *= 2.0
            wv[2] = 0.5
        if t >= T_EVENT[2] - eps:
            wc[3] = -0.2
            wl[0] = 0.05
            Ibar[3] = -2.0  # a negative constant-current load: 2 A injected into DG4's bus
        return Y, Ibar, wv, wc, wl

    return schedule


def input_names(ref):
    names = []
    for g in ref.dgs:
        names += [f"{g}.load.Y", f"{g}.load.I", f"{g}.w_v", f"{g}.w_c"]
    names += [f"{l}.w" for l in ref.lines]
    return names


def flat_inputs(ref, u):
    Y, Ibar, wv, wc, wl = u
    vals = []
    for i in range(ref.n):
        vals += [Y[i], Ibar[i], wv[i], wc[i]]
    return vals + list(wl)


# the zero start on ideal converters (the reference has no limits)
ZERO_START = {"init.steady_state": False, "limits.enabled": False}


def run_slave(fmu, ref, schedule, h, steps, start=None):
    """Drive the FMU call by call from the zero state (parameters `start` set before
    initialization too); returns the state components after every step."""
    slave, vrs = initialized_slave(fmu, "ref", {**ZERO_START, **(start or {})})
    in_vrs = [vrs[n] for n in input_names(ref)]
    out_vrs = [vrs[n] for n in ref.names()]
    rows = [slave.getReal(out_vrs)]
    for k in range(steps):
        slave.setReal(in_vrs, flat_inputs(ref, schedule(k * h)))
        slave.doStep(k * h, h)
        rows.append(slave.getReal(out_vrs))
    slave.terminate()
    slave.freeInstance()
    return np.array(rows)


def assert_close(fmu_x, ref_x, rtol):
    """Relative agreement per component, scaled by the component's magnitude."""
    scale = np.maximum(np.abs(ref_x).max(axis=0), 1e-6)
    err = np.abs(fmu_x - ref_x) / scale
    assert err.max() <= rtol, f"max scaled error {err.max():.3e} at {np.unravel_index(err.argmax(), err.shape)}"
    return err.max()


@pytest.mark.parametrize("h", [1e-4, 1e-3, 3.7e-4])
def test_matches_the_independent_exact_zoh_solution(fmu4, h):
    design = fmu4.design
    ref = Reference(design)
    steps = int(round(0.148 / h))
    sched = schedule_for(ref, design)
    fmu_x = run_slave(fmu4.fmu, ref, sched, h, steps)
    ref_x = ref.simulate(sched, h, steps)
    err = assert_close(fmu_x, ref_x, 1e-8)
    print(f"h={h}: max scaled deviation from scipy expm reference {err:.2e}")


def test_a_plant_that_differs_from_the_design_is_simulated(fmu4):
    """The fixed plant-data parameters change the simulated plant (and nothing else: the
    controller's u_S keeps the design's R_t); the reference is rebuilt with those values."""
    design = fmu4.design
    plant = {"DG1.C_t": 3.1e-3, "DG2.L_t": 7e-3, "DG3.R_t": 0.09, "L2.R": 0.07, "L2.L": 4e-3}
    ref = Reference(design, plant)
    h = 1e-3
    steps = int(round(0.148 / h))
    sched = schedule_for(ref, design)
    fmu_x = run_slave(fmu4.fmu, ref, sched, h, steps, start=plant)
    assert_close(fmu_x, ref.simulate(sched, h, steps), 1e-8)
    # and it is another trajectory than the design's plant gives
    nominal = Reference(design).simulate(sched, h, steps)
    assert np.abs(fmu_x - nominal).max() > 1e-3


def test_same_trajectory_at_every_step_size(fmu4):
    design = fmu4.design
    ref = Reference(design)
    sched = schedule_for(ref, design)
    grid = {}
    for h in (1e-4, 1e-3, 3.7e-4):
        steps = int(round(0.148 / h))
        x = run_slave(fmu4.fmu, ref, sched, h, steps)
        stride = int(round(0.037 / h))
        grid[h] = x[::stride]  # states at 0, 0.037, ..., 0.148
        assert len(grid[h]) == 5
    scale = np.maximum(np.abs(grid[1e-4]).max(axis=0), 1e-6)
    for h in (1e-3, 3.7e-4):
        dev = (np.abs(grid[h] - grid[1e-4]) / scale).max()
        assert dev <= 1e-9, f"h={h} deviates {dev:.2e} from h=1e-4"


def test_simulate_fmu_with_input_arrays(fmu4):
    """fmpy's simulate_fmu as a user calls it: steps given as repeated time stamps."""
    design = fmu4.design
    ref = Reference(design)
    h, stop = 1e-4, 0.148
    sched = schedule_for(ref, design)
    names = input_names(ref)
    times = [0.0]
    for t in T_EVENT:
        times += [t, t]
    times.append(stop)
    rows = []
    for k, t in enumerate(times):
        after = k > 0 and k < len(times) - 1 and times[k - 1] == t  # second of a pair
        at = t if (after or k == len(times) - 1 or k == 0) else t - 1e-9
        rows.append(tuple([t] + flat_inputs(ref, sched(at))))
    signals = np.array(rows, dtype=[("time", np.float64)] + [(n, np.float64) for n in names])
    outputs = ref.names()
    res = simulate_fmu(str(fmu4.fmu), fmi_type="CoSimulation", start_time=0.0, stop_time=stop,
                       output_interval=h, input=signals, output=outputs, start_values=ZERO_START)
    steps = int(round(stop / h))
    assert len(res) == steps + 1
    assert np.allclose(res["time"], np.arange(steps + 1) * h, rtol=0, atol=1e-12)
    fmu_x = np.column_stack([res[n] for n in outputs])
    ref_x = ref.simulate(sched, h, steps)
    assert_close(fmu_x, ref_x, 1e-8)


def test_derived_outputs_follow_from_the_state(fmu4):
    """I_pu, V_avg, I_pu_spread and u at the last step, recomputed from the state."""
    design = fmu4.design
    ref = Reference(design)
    md = read_model_description(str(fmu4.fmu))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    h, steps = 1e-3, 50
    res = simulate_fmu(str(fmu4.fmu), fmi_type="CoSimulation", stop_time=steps * h, output_interval=h,
                       output=[f"{g}.{s}" for g in ref.dgs for s in ("V", "I_t", "v", "I_pu", "u")]
                       + ["V_avg", "I_pu_spread"], start_values=ZERO_START)
    last = res[-1]
    V = np.array([last[f"{g}.V"] for g in ref.dgs])
    It = np.array([last[f"{g}.I_t"] for g in ref.dgs])
    v = np.array([last[f"{g}.v"] for g in ref.dgs])
    ipu = It / ref.Ir
    assert np.allclose([last[f"{g}.I_pu"] for g in ref.dgs], ipu, rtol=1e-14)
    assert np.isclose(last["V_avg"], V.mean(), rtol=1e-14)
    assert np.isclose(last["I_pu_spread"], ipu.max() - ipu.min(), rtol=1e-12, atol=1e-15)
    u = (ref.Vr + ref.R * ref.Ir * ref.Is + ref.kp * (V - ref.Vr) + ref.ki * v
         + ref.kc * (It - ref.Ir * ref.Is) + ref.K @ ipu - ref.K.sum(axis=1) * ipu)
    assert np.allclose([last[f"{g}.u"] for g in ref.dgs], u, rtol=1e-12)


def test_libcosim_runs_it_like_fmpy(fmu4):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimSlave import CosimLocalSlave
    from libcosimpy.CosimObserver import CosimObserver

    design = fmu4.design
    ref = Reference(design)
    h_ns = 1_000_000  # 1 ms
    steps = 100
    execution = CosimExecution.from_step_size(step_size=h_ns)
    slave = CosimLocalSlave(fmu_path=str(fmu4.fmu), instance_name="microgrid")
    index = execution.add_local_slave(local_slave=slave)
    assert index >= 0
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    md = read_model_description(str(fmu4.fmu))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    assert execution.boolean_initial_value(slave_index=index, variable_reference=vrs["limits.enabled"],
                                    value=False)
    assert execution.boolean_initial_value(slave_index=index, variable_reference=vrs["init.steady_state"], value=False)
    assert execution.simulate_until(target_time=steps * h_ns)
    names = ref.names()
    values = observer.last_real_values(slave_index=index, variable_references=[vrs[n] for n in names])
    sched = schedule_for(ref, design)
    base = lambda t: sched(0.0)
    ref_x = ref.simulate(base, 1e-3, steps)[-1]
    scale = np.maximum(np.abs(ref_x), 1.0)
    assert (np.abs(np.array(values) - ref_x) / scale).max() <= 1e-8


@pytest.mark.parametrize("name", ["paper-4dg", "paper-10dg"])
def test_both_shipped_microgrids_match_the_reference(built_fmus, name):
    built = built_fmus[name]
    design = built.design
    ref = Reference(design)
    h, steps = 1e-3, 120
    sched = schedule_for(ref, design) if ref.n >= 4 else (lambda t: base_inputs(ref, design))
    assert_close(run_slave(built.fmu, ref, sched, h, steps), ref.simulate(sched, h, steps), 1e-8)


def cpl_run(fmu4, from_equilibrium, h=1e-3, steps=100):
    """FMU vs scipy DOP853 (rtol 1e-12, per communication step with inputs held) with
    constant-power loads switched on at 0.02 s (DG1) and 0.06 s (DG3); the same equations,
    I_P(V) = P/V above cpl.V_th and P V / V_th^2 below. Returns the max scaled deviation."""
    from scipy.integrate import solve_ivp

    design = fmu4.design
    ref = Reference(design)
    md = read_model_description(str(fmu4.fmu))
    v_th = float(next(v.start for v in md.modelVariables if v.name == "cpl.V_th"))
    Y0, I0, wv0, wc0, wl0 = base_inputs(ref, design)

    def sched_p(t):
        p = np.zeros(ref.n)
        if t >= 0.02 - 1e-12:
            p[0] = 150.0
        if t >= 0.06 - 1e-12:
            p[2] = 300.0
        return p

    def rhs(_, x, A, c, p):
        dx = A @ x + c
        for i in range(ref.n):
            V = x[3 * i]
            ip = p[i] / V if V >= v_th else p[i] * V / v_th ** 2
            dx[3 * i] -= ip / ref.C[i]
        return dx

    eq = design["equilibrium"]
    x = np.zeros(ref.size())
    start = {"init.steady_state": False}
    if from_equilibrium:
        for i, g in enumerate(ref.dgs):
            x[3 * i], x[3 * i + 1] = eq["v_ref"][i], eq["i_t"][i]
            start[f"{g}.V0"], start[f"{g}.I_t0"] = eq["v_ref"][i], eq["i_t"][i]
        for l, name in enumerate(ref.lines):
            x[3 * ref.n + l] = eq["i_line"][l]
            start[f"{name}.I0"] = eq["i_line"][l]
    ref_rows = [x.copy()]
    A, c = ref.system(Y0, I0, wv0, wc0, wl0)
    scale = np.array([50.0, 20.0, 1.0] * ref.n + [10.0] * ref.L)
    for k in range(steps):
        sol = solve_ivp(rhs, (0, h), x, method="DOP853", rtol=1e-12, atol=1e-12 * scale,
                        args=(A, c, sched_p(k * h)))
        x = sol.y[:, -1]
        ref_rows.append(x.copy())

    vrs = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu4.fmu)), modelIdentifier="dcmg",
                      instanceName="cpl")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.setBoolean([vrs["init.steady_state"]], [False])
    reals = {n: v for n, v in start.items() if n != "init.steady_state"}
    if reals:
        slave.setReal([vrs[n] for n in reals], list(reals.values()))
    slave.setBoolean([vrs["limits.enabled"]], [False])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    p_vrs = [vrs[f"{g}.load.P"] for g in ref.dgs]
    out_vrs = [vrs[n] for n in ref.names()]
    rows = [slave.getReal(out_vrs)]
    for k in range(steps):
        slave.setReal(p_vrs, list(sched_p(k * h)))
        slave.doStep(k * h, h)
        rows.append(slave.getReal(out_vrs))
    slave.freeInstance()
    fmu_x, ref_x = np.array(rows), np.array(ref_rows)
    sc = np.maximum(np.abs(ref_x).max(axis=0), 1e-6)
    return (np.abs(fmu_x - ref_x) / sc).max()


def test_constant_power_load_from_equilibrium_matches_an_ode_solution(fmu4):
    err = cpl_run(fmu4, from_equilibrium=True)
    print(f"constant-power loads from equilibrium: max scaled deviation {err:.2e}")
    assert err <= 1e-8


def test_constant_power_load_through_the_v_th_kink_matches_an_ode_solution(fmu4):
    err = cpl_run(fmu4, from_equilibrium=False)
    print(f"constant-power loads from 0 V through V_th: max scaled deviation {err:.2e}")
    assert err <= 1e-8
