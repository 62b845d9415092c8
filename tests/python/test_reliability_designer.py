"""`dcmg synthesize` on the degenerate microgrids of tests/fixtures/degenerate/, in every
mode, as a user runs it (designer/tests/degenerate.rs checks the same inputs through the
library API).

Each run must end within a time limit, never by a signal or a Rust panic, and either
* exit 0 with a design whose certificate holds — and then the closed loop rebuilt here with
  numpy from the design file alone (campaign/errsys.py) is Hurwitz, its
  spectral abscissa is the reported `max_real_eig`, and a frequency sweep gives the
  reported H-inf norm of the voltage output, below the certified gamma; or
* exit non-zero with exactly one `error: ...` line naming the stage (or, for a microgrid
  the format forbids, the element and field). If a design was written anyway (its
  certificate does not hold), the file says so truthfully.
"""

import json
import pathlib
import subprocess

import numpy as np
import pytest

from campaign.errsys import error_system
from campaign.hinf import hinf_sweep

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIXTURES = sorted((ROOT / "tests" / "fixtures" / "degenerate").glob("*.json"))
FORBIDDEN = {
    "one-dg": "dgs must list at least 2 DGs",
    "zero-line-inductance": "L1.l must be > 0",
    "zero-converter-inductance": "DG2.l_t must be > 0",
}
# Grids whose equilibrium needs more than the converters' limits (FORMAT.md defaults):
# Theorem 1 refuses them by name (R_t = 50 kOhm needs u_S of hundreds of kV).
BEYOND_LIMITS = {
    "extreme-impedances": "equilibrium: infeasible: DG1: the equilibrium needs the voltage command u_S",
}
STAGES = ("equilibrium:", "lines:", "local:", "global:", "verification:")
TIMEOUT = 120


# Known designer limitations, marked strict xfail so that a fix shows up (none at present:
# the eigenvalue bug on 1 nH inductances was fixed by balancing before the QR iteration).
KNOWN: dict = {}


def params():
    for grid in FIXTURES:
        for mode in ("local", "paper", "certified"):
            marks = []
            if (grid.stem, mode) in KNOWN:
                marks = [pytest.mark.xfail(reason=KNOWN[grid.stem, mode], strict=True)]
            yield pytest.param(grid, mode, id=f"{grid.stem}-{mode}", marks=marks)


@pytest.mark.parametrize("grid,mode", list(params()))
def test_synthesize_answers_clearly(dcmg_bin, tmp_path, grid, mode):
    out = tmp_path / "d.json"
    proc = subprocess.run(
        [str(dcmg_bin), "synthesize", str(grid), "--mode", mode, "-o", str(out)],
        capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode in (0, 1), (proc.returncode, proc.stderr)
    assert "panicked" not in proc.stderr, proc.stderr
    errors = [l for l in proc.stderr.splitlines() if l.startswith("error:")]
    if grid.stem in FORBIDDEN:
        assert proc.returncode == 1 and not out.exists()
        assert len(errors) == 1 and FORBIDDEN[grid.stem] in errors[0], proc.stderr
        return
    if grid.stem in BEYOND_LIMITS:
        assert proc.returncode == 1 and not out.exists()
        assert len(errors) == 1 and BEYOND_LIMITS[grid.stem] in errors[0], proc.stderr
        assert "above the converter's input voltage v_in = 120 V" in errors[0], errors[0]
        return
    if proc.returncode == 1:
        assert len(errors) == 1, proc.stderr
        assert any(s in errors[0] for s in STAGES) or "certificate does not hold" in errors[0], \
            errors[0]
    if out.exists():
        design = json.loads(out.read_text())
        holds = design["certificate"]["holds"]
        # accepted: the nominal certificate and, for an envelope design, the envelope's in
        # full (the CLI refuses a partial or failed envelope certificate)
        robust = design.get("robust")
        accepted = holds and (robust is None or (robust["holds"] and robust["fraction"] >= 1.0))
        assert accepted == (proc.returncode == 0), (holds, robust and robust["fraction"], proc.stderr)
        A = error_system(design).A
        abscissa = np.linalg.eigvals(A).real.max()
        reported = design["certificate"]["max_real_eig"]
        assert abs(abscissa - reported) <= 1e-6 * max(abs(reported), 1e-9 * np.abs(A).max()), \
            (abscissa, reported)
        if holds:
            assert abscissa < 0, abscissa
            # The claimed H-inf norm of the voltage output, recomputed by a frequency sweep.
            system = error_system(design)
            A, E, Cv = system.A, system.E, system.C_voltage
            cert = design["certificate"]
            h = hinf_sweep(A, E, Cv)
            assert abs(h - cert["hinf_performance"]) <= 1e-3 * h, (h, cert["hinf_performance"])
            assert h <= cert["gamma"] * (1 + 1e-6), (h, cert["gamma"])
    else:
        assert proc.returncode == 1 and any(s in errors[0] for s in STAGES), proc.stderr


@pytest.mark.parametrize("grid,mode", [
    ("tiny-inductances", "local"),
    ("extreme-impedances", "certified"),
    ("extreme-ratings", "certified"),
    ("parallel-lines", "paper"),
    ("no-loads", "local"),
])
def test_degenerate_designs_run_in_the_fmu(dcmg_bin, tmp_path, grid, mode):
    """A design of a degenerate grid, packaged and stepped by fmpy with a load step: every
    output stays finite (the model steps exactly, so even 1 nH loops are fine)."""
    from fmpy import read_model_description, simulate_fmu
    design, fmu = tmp_path / "d.json", tmp_path / "g.fmu"
    path = ROOT / "tests" / "fixtures" / "degenerate" / f"{grid}.json"
    if grid in BEYOND_LIMITS:
        # converters that can apply what the extreme impedances need: this test is about
        # the FMU's numerics (the refusal at the default v_in is checked above)
        m = json.loads(path.read_text())
        for dg in m["dgs"]:
            dg["v_in"] = 1e7
        path = tmp_path / f"{grid}.json"
        path.write_text(json.dumps(m))
    subprocess.run([str(dcmg_bin), "synthesize", str(path), "--mode", mode, "-o", str(design),
                    "--allow-uncertified"], check=True, capture_output=True, timeout=TIMEOUT)
    subprocess.run([str(dcmg_bin), "package", str(design), "-o", str(fmu)], check=True,
                   capture_output=True, timeout=TIMEOUT)
    md = read_model_description(str(fmu))
    names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    load = np.array([(0.0, 0.0), (0.02, 3.0)], dtype=[("time", np.float64), ("DG1.load.I", np.float64)])
    result = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=0.05, output_interval=1e-3,
                          input=load, output=names)
    values = np.array([result[n] for n in names])
    assert values.size > 0 and np.isfinite(values).all()
