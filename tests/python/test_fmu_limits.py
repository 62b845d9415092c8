"""The FMU with converter limits against an INDEPENDENT stiff reference.

`limits_reference.LimitedLoop` writes the closed loop and the limits (modes, applied
voltages, back-calculation, droop's headroom gate, switching surfaces) from the equations
of fmu/src/model/{mod,limits}.rs's documentation alone, and integrates them with scipy's
Radau at rtol 1e-10, segment by segment between the switching instants (event location).
The FMU is driven through fmpy call by call; at every communication point every state
component (V, I_t, v, I_line, z, delta) must agree to 1e-6 of its magnitude over the run.
"""

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from limits_reference import FREE, LimitedLoop

RTOL = 1e-6


def state_names(ref):
    names = []
    for g in ref.dgs:
        names += [f"{g}.V", f"{g}.I_t", f"{g}.v"]
    names += [f"{l}.I" for l in ref.lines]
    names += [f"{g}.z" for g in ref.dgs]
    return names + ["droop.delta"]


def nominal_inputs(ref, design):
    dgs = design["microgrid"]["dgs"]
    Y = np.array([0.0 if g["load"]["r"] is None else 1 / g["load"]["r"] for g in dgs])
    Ib = np.array([g["load"]["i"] for g in dgs])
    return Y, Ib, np.zeros(ref.n), np.zeros(ref.n), np.zeros(ref.L)


def overload(inp):
    """The paper's beyond-rating load: +3 A per DG, then (here at once) R_L halved."""
    Y, Ib, wv, wc, wl = inp
    return 2 * Y, Ib + 3.0, wv, wc, wl


class Slave:
    """The FMU driven call by call (fmpy), with starts set before initialization."""

    def __init__(self, fmu, name, starts=None, booleans=None, integers=None):
        md = read_model_description(str(fmu))
        self.vrs = {v.name: v.valueReference for v in md.modelVariables}
        self.s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.s.instantiate()
        self.s.setupExperiment(startTime=0.0)
        for kind, values in (("Real", starts), ("Boolean", booleans), ("Integer", integers)):
            if values:
                getattr(self.s, f"set{kind}")([self.vrs[k] for k in values], list(values.values()))
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()
        self.t = 0.0

    def set_inputs(self, ref, inp):
        Y, Ib, wv, wc, wl = inp
        names, vals = [], []
        for i, g in enumerate(ref.dgs):
            names += [f"{g}.load.Y", f"{g}.load.I", f"{g}.w_v", f"{g}.w_c"]
            vals += [Y[i], Ib[i], wv[i], wc[i]]
        names += [f"{l}.w" for l in ref.lines]
        vals += list(wl)
        self.s.setReal([self.vrs[n] for n in names], vals)

    def step(self, h):
        self.s.doStep(self.t, h)
        self.t += h

    def real(self, names):
        return np.array(self.s.getReal([self.vrs[n] for n in names]))

    def integer(self, names):
        return np.array(self.s.getInteger([self.vrs[n] for n in names]))

    def free(self):
        self.s.terminate()
        self.s.freeInstance()


def compare(fmu, design, segments, h, droop=False, layers=None, mode_codes=None):
    """Run `segments` [(t_end, inputs)] from 0 V on both; the largest scaled deviation
    over all communication points, and the reference's mode history."""
    ref = LimitedLoop(design, droop=droop, layers=layers)
    # the zero start (not the FMU's steady start), as the reference
    booleans = {"init.steady_state": False, **{f"layers.{k}": v for k, v in (layers or {}).items()}}
    slave = Slave(fmu, "limits", booleans=booleans, integers={"control.mode": 2} if droop else None)
    names = state_names(ref)
    x = np.zeros(ref.dim)
    fmu_rows, ref_rows, history, codes = [], [], [], []
    scale = np.array([50.0, 20.0, 1.0] * ref.n + [10.0] * ref.L + [1.0] * ref.n + [1.0])
    t0 = 0.0
    for t_end, inp in segments:
        k = int(round((t_end - t0) / h))
        grid = [t0 + (j + 1) * h for j in range(k)]
        out, hist, x = ref.integrate(x, inp, (t0, grid[-1]), grid, scale=scale)
        history += hist
        slave.set_inputs(ref, inp)
        for t in grid:
            slave.step(h)
            fmu_rows.append(slave.real(names))
            ref_rows.append(out[t])
            codes.append(slave.integer([f"{g}.limit" for g in ref.dgs]))
        x = out[grid[-1]]
        t0 = grid[-1]
    slave.free()
    fmu_x, ref_x = np.array(fmu_rows), np.array(ref_rows)
    sc = np.maximum(np.abs(ref_x).max(axis=0), 1e-6)
    err = np.abs(fmu_x - ref_x) / sc
    return err.max(), np.unravel_index(err.argmax(), err.shape), history, np.array(codes)


def limit_codes(modes):
    return [0 if m == FREE else (1 if m in (1, 2) else 2) for m in modes]


@pytest.mark.parametrize("secondary", [False, True])
def test_start_up_and_overload_with_limits_match_radau(fmu4, secondary):
    design = fmu4.design
    ref = LimitedLoop(design)
    nominal = nominal_inputs(ref, design)
    segments = [(0.06, nominal), (0.16, overload(nominal)), (0.26, nominal)]
    layers = {"secondary": secondary}
    err, where, history, codes = compare(fmu4.fmu, design, segments, 1e-3, layers=layers)
    n_switch = len(history) - 1
    print(f"secondary={secondary}: max scaled deviation {err:.2e} at {where}, "
          f"{n_switch} reference mode changes")
    # the run exercises every kind of limit: command saturated and current-limited
    assert (codes == 1).any() and (codes == 2).any()
    assert n_switch >= 4
    assert err <= RTOL, f"{err:.3e} at {where}"


def test_droop_with_its_headroom_gate_matches_radau(fmu4):
    design = fmu4.design
    ref = LimitedLoop(design, droop=True)
    nominal = nominal_inputs(ref, design)
    segments = [(0.06, nominal), (0.16, overload(nominal)), (0.26, nominal)]
    err, where, history, codes = compare(fmu4.fmu, design, segments, 1e-3, droop=True)
    print(f"droop: max scaled deviation {err:.2e} at {where}, {len(history) - 1} mode changes")
    assert (codes == 2).any()
    assert err <= RTOL, f"{err:.3e} at {where}"


def test_a_near_short_circuit_on_a_3_7e_4_grid_matches_radau(fmu4):
    """DG2's Y_L x 20 for 100 ms from the steady state reached at nominal load; a
    communication step that does not divide the switching instants."""
    design = fmu4.design
    ref = LimitedLoop(design)
    nominal = nominal_inputs(ref, design)
    Y, Ib, wv, wc, wl = nominal
    short = (Y * np.where(np.arange(ref.n) == 1, 20.0, 1.0), Ib, wv, wc, wl)
    h = 3.7e-4
    segments = [(0.06, nominal), (0.06 + 0.1, short), (0.06 + 0.2, nominal)]
    err, where, history, codes = compare(fmu4.fmu, design, segments, h)
    print(f"short circuit: max scaled deviation {err:.2e} at {where}, {len(history) - 1} mode changes")
    assert (codes[:, 1] == 2).any()
    assert err <= RTOL, f"{err:.3e} at {where}"
