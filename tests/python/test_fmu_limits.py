"""The FMU with converter limits against an INDEPENDENT stiff reference.

`limits_reference.LimitedLoop` writes the closed loop and the limits (modes, applied
voltages, back-calculation, droop's headroom gate, switching surfaces, constant-power
loads with their V_th kink) from the equations of fmu/src/model/{mod,limits}.rs's
documentation alone, and integrates them with scipy's Radau at rtol 1e-10, segment by
segment between the switching instants (event location). The FMU is driven through fmpy
call by call; at every communication point every state component (V, I_t, v, I_line, z,
delta) must agree to 1e-6 of its magnitude over the run. Constant-power loads and binding
current limits together are where the adaptive stepper used to discard (issue 22): random
load walks inside the envelope with both, and the limit binding in the reference.
"""

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from limits_reference import FREE, HIGH, HIGH_FLOOR, LOW, LOW_CEIL, LimitedLoop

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
        Y, Ib, wv, wc, wl, P = ref.loads(inp)
        names, vals = [], []
        for i, g in enumerate(ref.dgs):
            names += [f"{g}.load.Y", f"{g}.load.I", f"{g}.w_v", f"{g}.w_c", f"{g}.load.P"]
            vals += [Y[i], Ib[i], wv[i], wc[i], P[i]]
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


def equilibrium_start(ref, design):
    """The design's equilibrium (V_r, I_tE, the lines' currents; integrators, z, delta 0)
    as the reference's state and as the FMU's start values."""
    eq = design["equilibrium"]
    x = np.zeros(ref.dim)
    x[0:3 * ref.n:3], x[1:3 * ref.n:3] = eq["v_ref"], eq["i_t"]
    x[3 * ref.n:3 * ref.n + ref.L] = eq["i_line"]
    starts = {f"{g}.V0": eq["v_ref"][i] for i, g in enumerate(ref.dgs)}
    starts.update({f"{g}.I_t0": eq["i_t"][i] for i, g in enumerate(ref.dgs)})
    starts.update({f"{l}.I0": eq["i_line"][k] for k, l in enumerate(ref.lines)})
    return x, starts


def compare(fmu, design, segments, h, droop=False, layers=None, from_equilibrium=False):
    """Run `segments` [(t_end, inputs)] on both, from 0 V or from the design's
    equilibrium; the largest scaled deviation over all communication points, the
    reference's mode history and the FMU's limit codes."""
    ref = LimitedLoop(design, droop=droop, layers=layers)
    # not the FMU's steady start: the reference's start
    booleans = {"init.steady_state": False, **{f"layers.{k}": v for k, v in (layers or {}).items()}}
    x, starts = equilibrium_start(ref, design) if from_equilibrium else (np.zeros(ref.dim), None)
    slave = Slave(fmu, "limits", starts=starts, booleans=booleans,
                  integers={"control.mode": 2} if droop else None)
    names = state_names(ref)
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


def envelope_box(design):
    """Per DG (y_hi, p_hi) of FORMAT.md's default envelope (no load to rated loading), or
    the file's `envelope` tops."""
    m = design["microgrid"]
    out = []
    for g in m["dgs"]:
        if g.get("envelope"):
            out.append((g["envelope"]["y"][1], g["envelope"]["p"][1]))
        else:
            y = 0.0 if g["load"]["r"] is None else 1.0 / g["load"]["r"]
            out.append((max(y, g["p_rated"] / m["v_nominal"] / m["v_min"]),
                        max(g["load"]["p"], g["p_rated"])))
    return out


def random_load(rng, ref, design):
    """Y_L and P_L uniform in the envelope box, load.I uniform in [0, 3] A, no
    disturbance: an input tuple with P."""
    box = envelope_box(design)
    Y = np.array([rng.uniform(0, yh) for yh, _ in box])
    P = np.array([rng.uniform(0, ph) for _, ph in box])
    Ib = rng.uniform(0, 3.0, ref.n)
    return Y, Ib, np.zeros(ref.n), np.zeros(ref.n), np.zeros(ref.L), P


@pytest.mark.parametrize("seed", [3, 8])
def test_constant_power_loads_with_binding_current_limits_match_radau(fmu4, seed):
    """From the design's equilibrium, a walk of four random loads inside the envelope
    (each held 40 ms, 1 ms steps): constant-power loads everywhere, and the draws push
    converters onto their current limits (asserted on the reference's modes and on the
    FMU's `<DG>.limit` while P > 0)."""
    design = fmu4.design
    ref = LimitedLoop(design)
    rng = np.random.default_rng(seed)
    segments = [(0.04 * (k + 1), random_load(rng, ref, design)) for k in range(4)]
    err, where, history, codes = compare(fmu4.fmu, design, segments, 1e-3, from_equilibrium=True)
    limited = {m for _, modes in history for m in modes if m in (HIGH, HIGH_FLOOR, LOW, LOW_CEIL)}
    print(f"seed {seed}: max scaled deviation {err:.2e} at {where}, {len(history) - 1} reference "
          f"mode changes, current-limited modes {sorted(limited)}, FMU limit codes {np.unique(codes)}")
    assert limited, "the walk never binds a current limit in the reference"
    assert (codes == 2).any(), "the FMU never reports a current limit"
    assert all((seg[1][5] > 0).all() for seg in segments)
    assert err <= RTOL, f"{err:.3e} at {where}"
