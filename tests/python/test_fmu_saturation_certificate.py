"""The design file's certificate with the converter limits (`limits` block,
designer/src/saturation.rs), checked from outside: the FMU, limits on, started on the
boundary of the certified ellipsoid E(P) = {x: x'Px <= 1}, returns to the equilibrium
with V(x) = x'Px decreasing and never reaches a current limit; the certified overload,
applied as a constant-current load step from the steady state and released again, stays
clear of the current limit and returns.

Independent of the designer's code: the equilibrium is the FMU's own steady start, the
error state is built from the FMU's outputs (V, I_t, the integrators v, the line currents),
the start points from P by numpy, and the checks are properties (monotone V, return, the
current limit never reached), not numbers copied from the designer.
"""

import json
import pathlib

import numpy as np
import pytest

from conftest import BuiltFmu, initialized_slave, run_dcmg

H = 1e-4


def names(design):
    dgs = [g["id"] for g in design["microgrid"]["dgs"]]
    lines = [l["id"] for l in design["microgrid"]["lines"]]
    state = []
    for g in dgs:
        state += [f"{g}.V", f"{g}.I_t", f"{g}.v"]
    state += [f"{l}.I" for l in lines]
    return dgs, lines, state


def primary(start=None):
    # the certificate is about the primary loop: the secondary layer off
    return {"layers.secondary": False, **(start or {})}


def read(slave, vrs, state):
    return np.array(slave.getReal([vrs[n] for n in state]))


def equilibrium(fmu, state):
    slave, vrs = initialized_slave(fmu, "eq", primary())
    x = read(slave, vrs, state)
    slave.terminate()
    slave.freeInstance()
    return x


def run_from(fmu, design, x_start, t_end, segments=()):
    """Start the FMU (steady start off) at the absolute state x_start, integrators at 0
    (their equilibrium value, checked by the caller), the inputs of `segments`
    [(t_from, {name: value})] from t_from on; the absolute states and limit codes at every
    communication point."""
    dgs, lines, state = names(design)
    start = {"init.steady_state": False}
    for i, g in enumerate(dgs):
        start[f"{g}.V0"], start[f"{g}.I_t0"] = x_start[3 * i], x_start[3 * i + 1]
    for k, l in enumerate(lines):
        start[f"{l}.I0"] = x_start[3 * len(dgs) + k]
    slave, vrs = initialized_slave(fmu, "start", primary(start))
    xs, codes, t = [read(slave, vrs, state)], [], 0.0
    pending = list(segments)
    while t < t_end - 1e-12:
        while pending and pending[0][0] <= t + 1e-12:
            for name, value in pending.pop(0)[1].items():
                slave.setReal([vrs[name]], [value])
        slave.doStep(t, H)
        t += H
        xs.append(read(slave, vrs, state))
        codes.append(slave.getInteger([vrs[f"{g}.limit"] for g in dgs]))
    slave.terminate()
    slave.freeInstance()
    return np.array(xs), np.array(codes)


SHIPPED_10DG = pathlib.Path(__file__).parents[1] / "fixtures" / "limits" / "paper-10dg.design.json"


@pytest.fixture(scope="module", params=["paper-4dg", "paper-10dg shipped"])
def fmu4(request, tmp_path_factory, dcmg_bin, examples):
    """A design with its `limits` certificate: paper-4dg's, synthesised here
    (`--limits-certificate`); and paper-10dg's as `scripts/run.sh` ships it, a committed
    file (`dcmg synthesize examples/paper-10dg.json --mode certified --graph hard
    --limits-certificate`, 8272fae + the faer KKT solver; its 3.5 min of synthesis are not
    repeated here): what is checked is the claim the file makes, through the FMU packaged
    from it now."""
    out = tmp_path_factory.mktemp("saturation")
    if request.param == "paper-4dg":
        design, fmu = out / "paper-4dg.design.json", out / "paper-4dg.fmu"
        run_dcmg(dcmg_bin, "synthesize", examples["paper-4dg"], "-o", design, "--secondary",
                 "none", "--limits-certificate")
    else:
        design, fmu = SHIPPED_10DG, out / "paper-10dg.fmu"
        # the file is of the shipped microgrid as it is now (else regenerate it)
        shipped = json.loads(design.read_text())
        assert shipped["microgrid"] == json.loads(examples["paper-10dg"].read_text())
    run_dcmg(dcmg_bin, "package", design, "-o", fmu)
    return BuiltFmu(request.param.split()[0], fmu, design, "certified")


@pytest.fixture(scope="module")
def certified(fmu4):
    design = fmu4.design
    lim = design.get("limits")
    assert lim is not None and lim["holds"], lim and lim["method"]
    p = np.array(lim["region"]["p"])
    assert np.allclose(p, p.T, rtol=0, atol=1e-9 * np.abs(p).max())
    assert np.linalg.eigvalsh(p).min() > 0
    _, _, state = names(design)
    x_eq = equilibrium(fmu4.fmu, state)
    n = len(design["microgrid"]["dgs"])
    # the integrators' equilibrium value is 0 (u_S carries the steady state): the FMU's
    # zero start of v is then the error coordinate 0 there
    assert np.abs(x_eq[2:3 * n:3]).max() < 1e-9
    return design, p, x_eq


def test_from_the_boundary_of_the_certified_region_the_fmu_returns(fmu4, certified):
    design, p, x_eq = certified
    n = len(design["microgrid"]["dgs"])
    dim = p.shape[0]
    free = [k for k in range(dim) if not (k < 3 * n and k % 3 == 2)]  # not the integrators
    p_s = p[np.ix_(free, free)]
    rng = np.random.default_rng(22)
    dirs = [np.eye(len(free))[j] for j in range(len(free)) if free[j] < 3 * n][: 2 * n]
    dirs += [rng.standard_normal(len(free)) for _ in range(4)]
    imax = np.array([g.get("i_max", 1.5 * g["p_rated"] / design["microgrid"]["v_nominal"])
                     for g in design["microgrid"]["dgs"]])
    for k, d in enumerate(dirs):
        for sign in (1.0, -1.0):
            e = np.zeros(dim)
            e[free] = sign * d / np.sqrt(d @ p_s @ d)
            assert abs(e @ p @ e - 1.0) < 1e-9
            xs, codes = run_from(fmu4.fmu, design, x_eq + e, 0.1)
            err = xs - x_eq
            v = np.einsum("ti,ij,tj->t", err, p, err)
            assert v[0] == pytest.approx(1.0, rel=1e-6)
            # V decreases (the FMU's sampled states; its integration error allowed)
            assert np.all(np.diff(v) <= 1e-6 * v[:-1] + 1e-12), (k, sign, v[:5])
            assert v[-1] < 0.5 * v[0], (k, sign, v[-1])
            # the current limit is never reached from the region
            assert not np.any(codes == 2), (k, sign)
            assert np.abs(xs[:, 1:3 * n:3]).max(axis=0).max() < imax.max()


def test_the_certified_overload_steps_on_and_off_without_reaching_the_current_limit(fmu4, certified):
    design, p, x_eq = certified
    lim = design["limits"]
    m = design["microgrid"]
    dgs, _, state = names(design)
    n = len(dgs)
    i_rated = np.array([g["p_rated"] / m["v_nominal"] for g in m["dgs"]])
    i_s = design["equilibrium"]["i_s"]
    delta = lim["overload_factor"] - i_s
    assert delta > 0
    base = {f"{g}.load.I": m["dgs"][i]["load"].get("i", 0.0) for i, g in enumerate(dgs)}
    load = {k: v + delta * i_rated[i] for i, (k, v) in enumerate(base.items())}
    # the loop's slowest mode decays at about 1 1/s: 4 s on, 4 s off
    xs, codes = run_from(fmu4.fmu, design, x_eq, 8.0, segments=[(0.0, load), (4.0, base)])
    assert not np.any(codes == 2)
    half = int(round(4.0 / H))
    imax = np.array([g.get("i_max", 1.5 * g["p_rated"] / m["v_nominal"]) for g in m["dgs"]])
    assert np.abs(xs[:, 1:3 * n:3]).max(axis=0).max() < imax.max()
    # the loaded equilibrium: voltages back at V_r (the integrators), so the line currents
    # are too and each DG carries its own extra load, delta x its rating, on top of its
    # current at the nominal equilibrium (sharing of the step is the secondary layer's
    # job, off here)
    np.testing.assert_allclose(xs[half, 0:3 * n:3], x_eq[0:3 * n:3], atol=1e-2)
    np.testing.assert_allclose(xs[half, 1:3 * n:3], x_eq[1:3 * n:3] + delta * i_rated, rtol=1e-2)
    # released: back to the nominal equilibrium
    np.testing.assert_allclose(xs[-1, 0:3 * n:3], x_eq[0:3 * n:3], atol=1e-2)
    np.testing.assert_allclose(xs[-1, 1:3 * n:3], x_eq[1:3 * n:3], rtol=1e-2, atol=1e-2)
