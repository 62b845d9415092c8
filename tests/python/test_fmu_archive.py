"""The packaged archive as tools see it: fmpy's validator, fmu-manipulation-toolbox's
checker, the archive layout, the shared library's dependencies and the documentation."""

import html
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

C_RUNTIME = {"libc.so.6", "libm.so.6", "libgcc_s.so.1", "libpthread.so.0", "libdl.so.2"}


@pytest.mark.parametrize("name", ["paper-4dg", "paper-10dg"])
def test_fmpy_validate_reports_no_problem(built_fmus, name):
    assert validate_fmu(str(built_fmus[name].fmu)) == []


@pytest.mark.parametrize("name", ["paper-4dg", "paper-10dg"])
def test_fmutool_check_passes(built_fmus, name):
    fmutool = pathlib_bin("fmutool")
    proc = subprocess.run([fmutool, "-input", str(built_fmus[name].fmu), "-check"],
                          capture_output=True, text=True)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text
    assert "No semantic error" in text, text
    assert "seems to be compliant with FMI-2.0" in text, text
    assert "ERROR" not in text, text


def pathlib_bin(tool):
    import pathlib
    return str(pathlib.Path(sys.executable).parent / tool)


def test_archive_layout_and_identity(fmu4):
    with zipfile.ZipFile(fmu4.fmu) as z:
        names = set(z.namelist())
        assert names == {"modelDescription.xml", "binaries/linux64/dcmg.so",
                         "resources/design.json", "documentation/index.html"}
        shipped = json.loads(z.read("resources/design.json"))
    assert shipped == fmu4.design, "resources/design.json is the design it was built from"
    md = read_model_description(str(fmu4.fmu))
    assert md.coSimulation.modelIdentifier == "dcmg"
    assert md.variableNamingConvention == "structured"
    root = ET.fromstring(zipfile.ZipFile(fmu4.fmu).read("modelDescription.xml"))
    cs = root.find("CoSimulation").attrib
    for flag, value in {
        "canHandleVariableCommunicationStepSize": "true",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "needsExecutionTool": "false",
        "canNotUseMemoryManagementFunctions": "true",
        "canInterpolateInputs": "false",
        "canRunAsynchronuously": "false",
        "providesDirectionalDerivative": "false",
        "maxOutputDerivativeOrder": "0",
    }.items():
        assert cs.get(flag) == value, flag
    de = root.find("DefaultExperiment").attrib
    assert float(de["startTime"]) == 0 and float(de["stopTime"]) == 10
    assert float(de["stepSize"]) == 1e-4


def test_units_carry_si_exponents(fmu4):
    root = ET.fromstring(zipfile.ZipFile(fmu4.fmu).read("modelDescription.xml"))
    units = {u.get("name"): {k: int(v) for k, v in u.find("BaseUnit").attrib.items()}
             for u in root.iter("Unit")}
    # Independent statement of SI: V = kg m^2 s^-3 A^-1, ...
    assert units["V"] == {"kg": 1, "m": 2, "s": -3, "A": -1}
    assert units["A"] == {"A": 1}
    assert units["W"] == {"kg": 1, "m": 2, "s": -3}
    assert units["Ohm"] == {"kg": 1, "m": 2, "s": -3, "A": -2}
    assert units["S"] == {"kg": -1, "m": -2, "s": 3, "A": 2}
    assert units["H"] == {"kg": 1, "m": 2, "s": -2, "A": -2}
    assert units["F"] == {"kg": -1, "m": -2, "s": 4, "A": 2}
    assert units["s"] == {"s": 1} and units["1"] == {}


def test_interface_names_of_the_contract(fmu4):
    md = read_model_description(str(fmu4.fmu))
    by_name = {v.name: v for v in md.modelVariables}
    d = fmu4.design
    dgs = [g["id"] for g in d["microgrid"]["dgs"]]
    lines = [l["id"] for l in d["microgrid"]["lines"]]
    expect = {}
    for g in dgs:
        for s, unit in [("load.Y", "S"), ("load.I", "A"), ("load.P", "W"), ("w_v", "A"), ("w_c", "V")]:
            expect[f"{g}.{s}"] = ("input", unit)
        for s, unit in [("V", "V"), ("I_t", "A"), ("I_pu", "1"), ("u", "V")]:
            expect[f"{g}.{s}"] = ("output", unit)
        for s, unit in [("V_ref", "V"), ("kP", "1"), ("V0", "V"), ("I_t0", "A"), ("T_aw", "s")]:
            expect[f"{g}.{s}"] = ("parameter", unit)
    for l in lines:
        expect[f"{l}.w"] = ("input", "V")
        expect[f"{l}.I"] = ("output", "A")
        expect[f"{l}.I0"] = ("parameter", "A")
    expect["V_avg"] = ("output", "V")
    expect["I_pu_spread"] = ("output", "1")
    expect["I_s"] = ("parameter", "1")
    expect["cpl.V_th"] = ("parameter", "V")
    for name, (causality, unit) in expect.items():
        assert name in by_name, name
        assert by_name[name].causality == causality, name
        assert by_name[name].unit == unit, name
    for layer, start in [("steady_state", "true"), ("local", "true"),
                         ("distributed", "true"), ("secondary", "false")]:
        v = by_name[f"layers.{layer}"]
        assert v.type == "Boolean" and v.causality == "input" and v.start == start
    mode = by_name["control.mode"]
    assert mode.type == "Integer" and mode.causality == "parameter" and mode.variability == "tunable"
    assert (mode.min, mode.max, mode.start) == ("1", "2", "1")
    assert "1 = dissipativity" in mode.description and "2 = droop" in mode.description
    for i, g in enumerate(dgs):
        for j, h in enumerate(dgs):
            has = f"{g}.k.{h}" in by_name
            assert has == (i != j and d["distributed"]["k"][i][j] != 0.0), (g, h)
        assert float(by_name[f"{g}.V_ref"].start) == d["equilibrium"]["v_ref"][i]
        # the anti-windup's tracking time: the design's, else the rule (L6) of limits.rs
        kp, ki = d["local"][i]["kp"], d["local"][i]["ki"]
        rule = min(max(0.05 * abs(1 - kp) / abs(ki), 5e-4), 1.0)
        aw = (d.get("limits") or {}).get("anti_windup")
        t_aw = by_name[f"{g}.T_aw"]
        assert t_aw.variability == "tunable"
        assert float(t_aw.start) == pytest.approx(aw["t_aw"][i] if aw else rule, rel=1e-15)
        r = d["microgrid"]["dgs"][i]["load"]["r"]
        assert float(by_name[f"{g}.load.Y"].start) == (0.0 if r is None else 1.0 / r)


def test_shared_library_needs_only_the_c_runtime(fmu4, tmp_path):
    with zipfile.ZipFile(fmu4.fmu) as z:
        z.extract("binaries/linux64/dcmg.so", tmp_path)
    so = tmp_path / "binaries/linux64/dcmg.so"
    out = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    needed = [l.split("[")[1].split("]")[0] for l in out.splitlines() if "(NEEDED)" in l]
    assert needed
    for lib in needed:
        assert lib in C_RUNTIME or lib.startswith("ld-linux"), (lib, needed)
    ldd = subprocess.run(["ldd", str(so)], capture_output=True, text=True).stdout
    assert "not found" not in ldd, ldd
    for bad in ("openblas", "python", "gfortran"):
        assert bad not in ldd.lower(), ldd


def test_documentation_lists_every_variable_with_its_unit(fmu4):
    with zipfile.ZipFile(fmu4.fmu) as z:
        page = z.read("documentation/index.html").decode()
    md = read_model_description(str(fmu4.fmu))
    for v in md.modelVariables:
        assert f"<code>{html.escape(v.name)}</code>" in page, v.name
    assert "Certificate" in page and "Topology" in page and md.guid in page
    assert "Using the FMU in a system" in page and "LinearTransformation" in page
    for line in fmu4.design["microgrid"]["lines"]:
        assert f"<td>{line['id']}</td>" in page


def test_guid_changes_with_the_design(fmu4, dcmg_bin, tmp_path):
    from conftest import run_dcmg
    d = fmu4.design
    d["equilibrium"]["v_ref"][0] += 1e-9
    other = tmp_path / "other.json"
    other.write_text(json.dumps(d))
    fmu = tmp_path / "other.fmu"
    run_dcmg(dcmg_bin, "package", other, "-o", fmu)
    assert read_model_description(str(fmu)).guid != read_model_description(str(fmu4.fmu)).guid
    # The same design packaged twice gives the same archive.
    again = tmp_path / "again.fmu"
    run_dcmg(dcmg_bin, "package", fmu4.design_file, "-o", again)
    assert again.read_bytes() == fmu4.fmu.read_bytes()


def test_ids_that_are_not_identifiers_become_quoted_names(dcmg_bin, examples, tmp_path):
    """Ids are taken from the microgrid file; non-identifiers are FMI Q-names."""
    from conftest import run_dcmg, synthesize
    grid = json.loads(examples["paper-4dg"].read_text())
    rename = {"DG1": "DG-1", "DG2": "north bus", "DG3": "3rd", "DG4": "dg.4"}
    for g in grid["dgs"]:
        g["id"] = rename[g["id"]]
    for l in grid["lines"]:
        l["from"], l["to"] = rename[l["from"]], rename[l["to"]]
    grid["lines"][0]["id"] = "line #1"
    src = tmp_path / "renamed.json"
    src.write_text(json.dumps(grid))
    design = tmp_path / "renamed.design.json"
    synthesize(dcmg_bin, src, design)
    fmu = tmp_path / "renamed.fmu"
    run_dcmg(dcmg_bin, "package", design, "-o", fmu)
    assert validate_fmu(str(fmu)) == []
    names = {v.name for v in read_model_description(str(fmu)).modelVariables}
    for expected in ["'DG-1'.V", "'north bus'.load.Y", "'3rd'.u", "'dg.4'.I_pu", "'line #1'.I",
                     "'DG-1'.V_ref"]:
        assert expected in names, expected
    from fmpy import simulate_fmu
    res = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=0.01, output_interval=1e-3,
                       output=["'DG-1'.V", "'line #1'.I"])
    assert np.isfinite(res["'DG-1'.V"]).all()
