"""The dcmg FMU as a component of a system (examples/system): a load-profile FMU (compiled
from examples/system/profile/profile.c) drives DG1.load.I = 3 + 2 x(t) through a linear
transformation, and control.mode = 2 (droop) is set by the system structure. libcosim runs
the SSP and the OSP structure, Ecos the SSP; each must reproduce a plain fmpy master loop
(inputs sampled at the communication points, held over each step) to 1e-9 relative. The
profile dips to 3 − 2 · 1.5015 = −0.003 A, which no importer may stop on."""

import importlib.util
import math

import numpy as np
import pytest
from conftest import initialized_slave
from fmpy import read_model_description

H = 1e-3  # s
STEPS = 2000  # 2 s
CHECK_EVERY = 250  # compare every 0.25 s
OBSERVED = ["DG1.V", "DG1.I_t", "DG2.V", "DG3.I_t", "DG4.V", "DG4.I_t", "L1.I", "DG1.u", "V_avg"]


@pytest.fixture(scope="module")
def system(tmp_path_factory, fmu4, repo_root):
    spec = importlib.util.spec_from_file_location(
        "assemble", repo_root / "examples" / "system" / "assemble.py")
    asm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(asm)
    out = tmp_path_factory.mktemp("system")
    profile = asm.build_profile_fmu(out)
    return {
        "microgrid": fmu4.fmu,
        "profile": profile,
        "ssp": asm.build_ssp(out / "system.ssp", fmu4.fmu, profile),
        "osp": asm.build_osp(out / "osp", fmu4.fmu, profile),
    }


def profile_x(t):
    """The profile FMU's output at its start values: 1.5015 sin(2 pi t)."""
    return 1.5015 * math.sin(2.0 * math.pi * t)


def fmpy_master(system, mode):
    """The reference: a Jacobi loop. At t_k the profile's x(t_k) gives DG1.load.I for the
    step to t_k+1. Returns the observed outputs at every CHECK_EVERY-th point and the
    smallest current fed."""
    mg, mvr = initialized_slave(system["microgrid"], "microgrid", {"control.mode": mode})
    prof, pvr = initialized_slave(system["profile"], "profile")
    rows, fed = [], []
    obs = [mvr[n] for n in OBSERVED]
    for k in range(STEPS + 1):
        if k % CHECK_EVERY == 0:
            rows.append(mg.getReal(obs))
        if k == STEPS:
            break
        t = k * H
        x = prof.getReal([pvr["x"]])[0]
        assert abs(x - profile_x(t)) < 1e-12  # the FMU sums its steps: t to rounding
        current = 3.0 + 2.0 * x
        fed.append(current)
        mg.setReal([mvr["DG1.load.I"]], [current])
        prof.doStep(t, H)
        mg.doStep(t, H)
    assert mg.getInteger([mvr["control.mode"]]) == [mode]
    for f in (prof, mg):
        f.terminate()
        f.freeInstance()
    return np.array(rows), min(fed)


@pytest.fixture(scope="module")
def reference(system):
    droop, lowest = fmpy_master(system, 2)
    paper, _ = fmpy_master(system, 1)
    return {"droop": droop, "paper": paper, "lowest": lowest}


def rel(a, b):
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)))


def test_the_reference_feeds_a_slightly_negative_current_and_the_mode_matters(reference):
    assert -0.0031 < reference["lowest"] < 0.0
    # droop and the paper's controller give different trajectories (else the mode test
    # below could not tell them apart)
    assert rel(reference["droop"], reference["paper"]) > 1e-3


def microgrid_vrs(system):
    md = read_model_description(str(system["microgrid"]))
    return {v.name: v.valueReference for v in md.modelVariables}


@pytest.mark.parametrize("structure", ["ssp", "osp"])
def test_libcosim_runs_the_system_like_the_fmpy_master(system, reference, structure):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    if structure == "ssp":
        execution = CosimExecution.from_ssp_file(ssp_path=str(system["ssp"]),
                                                 step_size=round(H * 1e9))
    else:
        execution = CosimExecution.from_osp_config_file(osp_path=str(system["osp"]))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    index = {s.name.decode(): s.index for s in execution.slave_infos()}["microgrid"]
    vrs = microgrid_vrs(system)
    rows = []
    for k in range(CHECK_EVERY, STEPS + 1, CHECK_EVERY):
        assert execution.simulate_until(target_time=round(k * H * 1e9))
        rows.append(observer.last_real_values(
            slave_index=index, variable_references=[vrs[n] for n in OBSERVED]))
    [mode] = observer.last_integer_values(slave_index=index,
                                          variable_references=[vrs["control.mode"]])
    assert mode == 2
    err = rel(np.array(rows), reference["droop"][1:])
    print(f"libcosim {structure}: max rel deviation from the fmpy master {err:.2e}")
    assert err <= 1e-9


def test_ecos_runs_the_ssp_like_the_fmpy_master(system, reference):
    from ecospy import EcosSimulation
    sim = EcosSimulation(ssp_path=str(system["ssp"]), step_size=H)
    sim.init(parameter_set="droop")
    rows = []
    for k in range(0, STEPS + 1, CHECK_EVERY):
        if k > 0:
            sim.step(CHECK_EVERY)
        rows.append([sim.get_real(f"microgrid::{n}") for n in OBSERVED])
    mode = sim.get_integer("microgrid::control.mode")
    sim.terminate()
    sim.free()
    assert mode == 2
    err = rel(np.array(rows), reference["droop"])
    print(f"Ecos ssp: max rel deviation from the fmpy master {err:.2e}")
    assert err <= 1e-9
