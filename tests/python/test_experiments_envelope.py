"""The load-envelope experiments (experiments/envelope.py) on paper-4dg, with the issue's
acceptance claims asserted on the FMU's trajectories:

* the envelope design runs every scenario without a discard and is back inside
  [v_min, v_max] within 0.5 s of every load change inside the envelope;
* `envelope.inside` equals the envelope test on the inputs (FMU-INTERFACE.md) at every
  communication point, and is false exactly while the loads are outside (the 150 % CPL
  phase of the constant-power scenario, 0.5 s);
* the nominal-only design has no current feedback, and its linearisation at no load is
  unstable (the designer-side claim is checked in test_designer_robust.py); here its runs
  only have to complete or end in a reported discard, never an exception.
"""

import math
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))

import envelope  # noqa: E402
import run  # noqa: E402
from fmusim import Fmu  # noqa: E402

H = 1e-3


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    if not run.DCMG.exists():
        pytest.skip("build dcmg first: cargo build --release")
    out = tmp_path_factory.mktemp("envelope")
    env_path, env_design = run.build("paper-4dg", "certified", "hard", out, tag="env")
    nom_path, nom_design = run.build("paper-4dg", "certified", "hard", out, extra=("--envelope", "none"), tag="nom")
    fmus = {"envelope": Fmu(env_path), "nominal": Fmu(nom_path)}
    yield {"envelope": env_design, "nominal": nom_design}, fmus
    for f in fmus.values():
        f.close()


@pytest.mark.parametrize("key", ["no-load", "startup", "cpl", "random"])
def test_envelope_design_holds_every_scenario(built, key):
    designs, fmus = built
    design = designs["envelope"]
    scenario = next(s for s in envelope._scenarios(design) if s["key"] == key)
    for controller in ("envelope", "droop"):
        r = envelope._run(fmus["envelope"], design, scenario, controller, H)
        assert r["ended_at"] is None, f"{key}, {controller}: discarded at {r['ended_at']}"
        rec = envelope.in_envelope_recoveries(key, r)
        if controller == "envelope":
            assert all(math.isfinite(x) and x <= 0.5 for x in rec), f"{key}: recoveries {rec}"
        assert r["inside_ok"], f"{key}, {controller}: envelope.inside disagrees with the inputs"
        if key == "cpl":
            assert r["inside_false_s"] == pytest.approx(0.5, abs=1.5 * H)
        else:
            assert r["inside_false_s"] == 0.0


def test_nominal_design_runs_end_cleanly(built):
    designs, fmus = built
    design = designs["nominal"]
    assert all(not g.get("kc") for g in design["local"]) and "robust" not in design
    scenario = next(s for s in envelope._scenarios(design) if s["key"] == "no-load")
    r = envelope._run(fmus["nominal"], design, scenario, "nominal", H)
    # no robust block: always inside
    assert r["inside_ok"] and r["inside_false_s"] == 0.0
    assert r["ended_at"] is None or 1.0 <= r["ended_at"] <= scenario["t_end"]


def test_a_quiet_fmu_drops_the_fmus_messages_and_a_loud_one_prints_them(built, capfd):
    """fmusim.Fmu(quiet=True), as the campaign opens its FMUs: an envelope crossing at
    initialization is logged by the FMU (FMU-INTERFACE.md) and printed by fmpy's default
    logger, and dropped with the quiet callbacks; the run itself is the same."""
    from fmusim import simulate

    designs, fmus = built
    design = designs["envelope"]
    dg = run.ids_of(design)[0]
    m = design["microgrid"]
    rated = m["dgs"][0]["p_rated"] / m["v_nominal"]
    # just beyond the envelope's top conductance (I_rated / v_min), from the design's equilibrium
    start = {**run.equilibrium_start(design), f"{dg}.load.Y": 1.2 * rated / m["v_min"]}
    out = {}
    for quiet in (False, True):
        fmu = Fmu(fmus["envelope"].path, quiet=quiet)
        try:
            capfd.readouterr()
            res = simulate(fmu, 0.01, H, [f"{dg}.V", "envelope.inside"], start=start)
            out[quiet] = (capfd.readouterr().out, res)
        finally:
            fmu.close()
    assert "envelope" in out[False][0], out[False][0]
    assert out[True][0] == ""
    assert (out[True][1][f"{dg}.V"] == out[False][1][f"{dg}.V"]).all()
    assert not out[True][1]["envelope.inside"].any()
