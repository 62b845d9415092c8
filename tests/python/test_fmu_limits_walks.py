"""200 random load walks inside the load envelope with the converter limits on (the FMU's
default): not one discarded step (issue 22, "robust hybrid stepping").

Grids: every shipped microgrid (examples/*.json) and two generated 20-DG grids (`dcmg
generate --dgs 20 --seed 1`, `--seed 2`), each with its envelope design (`dcmg
synthesize`, certified over the load envelope: the ideal loop is stable for every load of
the walks, so a discard could only be the stepper's). A walk starts in the FMU's steady
state at the design's loads and every `hold` seconds moves every DG's loads to a random
point of the envelope box: Y_L and P_L uniform in FORMAT.md's box, load.I uniform in
[0, 3] A. The box's corners ask for about twice the rated current, beyond i_max = 1.5
I_rated: converters current-limit with constant-power loads on, the combination that
discarded before (a substep shortened to a crossing in the last 1 % of a step was
stretched past it again, without end; a converter leaving its current limit with the
current still beyond it bounced between two modes). Each grid's walks must also bind a
current limit (checked on `<DG>.limit`), so the test cannot pass by missing the case.

Cost (CI: the whole Python suite stays well under 12 min on 2 cores): 50 walks on each
shipped grid, 25 on each generated one, shorter and with faster load changes where the
grid is larger (a 20-DG grid's constant-power steps cost about 5 s of wall time per
simulated second at the FMU's relative tolerance of 1e-12); h = 1e-4 on every other 4-DG
walk (the step size of the issue's report), 1e-3 elsewhere. The generated grids' designs
use 3 search iterations (the start gains are certified over the envelope already; the
search only refines them).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

import numpy as np
import pytest

from conftest import run_dcmg, synthesize

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
from fmusim import Event, Fmu, simulate  # noqa: E402


@dataclasses.dataclass
class Plan:
    walks: int
    t_walk: float
    hold: float
    steps: tuple  # step sizes, cycled over the walks


def plan_for(n_dgs: int) -> Plan:
    if n_dgs <= 4:
        return Plan(50, 0.3, 0.03, (1e-4, 1e-3))
    if n_dgs <= 10:
        return Plan(50, 0.15, 0.03, (1e-3,))
    return Plan(25, 0.06, 0.015, (1e-3,))


def envelope_box(design):
    """Per DG (y_lo, y_hi, p_lo, p_hi): the file's envelope, else FORMAT.md's default."""
    m = design["microgrid"]
    out = []
    for g in m["dgs"]:
        if g.get("envelope"):
            (ylo, yhi), (plo, phi) = g["envelope"]["y"], g["envelope"]["p"]
        else:
            y = 0.0 if g["load"]["r"] is None else 1.0 / g["load"]["r"]
            ylo, yhi = 0.0, max(y, g["p_rated"] / m["v_nominal"] / m["v_min"])
            plo, phi = 0.0, max(g["load"]["p"], g["p_rated"])
        out.append((ylo, yhi, plo, phi))
    return out


def walk_events(design, rng, plan: Plan):
    ids = [g["id"] for g in design["microgrid"]["dgs"]]
    box = envelope_box(design)
    events = []
    t = plan.hold
    while t < plan.t_walk - 1e-9:
        values = {}
        for i, (ylo, yhi, plo, phi) in zip(ids, box):
            values[f"{i}.load.Y"] = float(rng.uniform(ylo, yhi))
            values[f"{i}.load.P"] = float(rng.uniform(plo, phi))
            values[f"{i}.load.I"] = float(rng.uniform(0.0, 3.0))
        events.append(Event(round(t, 9), values, "random"))
        t += plan.hold
    return events


@pytest.fixture(scope="module")
def walk_fmus(tmp_path_factory, dcmg_bin, examples, built_fmus):
    """{name: (Fmu, design)} for the shipped grids and two generated 20-DG grids."""
    out = tmp_path_factory.mktemp("walks")
    fmus = {name: (b.fmu, b.design_file) for name, b in built_fmus.items()}
    sources = {name: path for name, path in examples.items() if name not in fmus}
    for seed in (1, 2):
        grid = out / f"generated-20dg-seed{seed}.json"
        run_dcmg(dcmg_bin, "generate", "--dgs", 20, "--seed", seed, "-o", grid)
        sources[grid.stem] = grid
    for name, grid in sources.items():
        design = out / f"{name}.design.json"
        if name.startswith("generated"):
            run_dcmg(dcmg_bin, "synthesize", grid, "-o", design, "--iterations", 3, "--secondary", "none")
        else:
            synthesize(dcmg_bin, grid, design, modes=("certified",))
        fmu = out / f"{name}.fmu"
        run_dcmg(dcmg_bin, "package", design, "-o", fmu)
        fmus[name] = (fmu, design)
    loaded = {name: (Fmu(fmu, quiet=True), json.loads(design.read_text()))
              for name, (fmu, design) in fmus.items()}
    yield loaded
    for f, _ in loaded.values():
        f.close()


def test_two_hundred_random_walks_with_limits_never_discard(walk_fmus):
    total, discards, report = 0, [], []
    for name, (fmu, design) in sorted(walk_fmus.items()):
        ids = [g["id"] for g in design["microgrid"]["dgs"]]
        plan = plan_for(len(ids))
        limited_steps = 0
        for k in range(plan.walks):
            rng = np.random.default_rng([k, len(ids)])
            h = plan.steps[k % len(plan.steps)]
            res = simulate(fmu, plan.t_walk, h, [f"{i}.limit" for i in ids],
                           start={"limits.enabled": True}, events=walk_events(design, rng, plan),
                           allow_discard=True)
            total += 1
            if res["ended_at"] is not None:
                discards.append(f"{name} walk {k} (h = {h}): discarded at t = {res['ended_at']}: "
                                f"{res['ended_by']}")
            codes = np.stack([res[f"{i}.limit"] for i in ids])
            limited_steps += int((codes == 2).any(axis=0).sum())
        report.append(f"{name}: {plan.walks} walks, {limited_steps} steps with a current limit "
                      "binding under constant-power loads")
        assert limited_steps > 0, f"{name}: no walk binds a current limit"
    print("\n".join(report))
    assert total >= 200
    assert not discards, "\n".join(discards)
