"""Every sharing link lost in turn, in the FMU: for a design file with a sharing layer,
package it, then for each link `comm.<a>.<b>.up` = false from t = 0, a +1 A per DG
constant-current step at 0.5 s, and `I_pu_spread` at 10 s (docs/sharing.md, "Measured").

    .venv/bin/python -m experiments.lost_links design.json target/release/dcmg out.fmu

`spread_after_load_step` is also what tests/python/test_fmu_exchange.py runs.
"""
import json
import subprocess
import sys
import time

import numpy as np
from fmpy import simulate_fmu


def spread_after_load_step(fmu, design, down):
    """I_pu_spread through a +1 A per DG load step at 0.5 s, with the links `down` off
    from the start; (before the step, at 5 s, at the end: 10 s)."""
    dgs = [g["id"] for g in design["microgrid"]["dgs"]]
    loads = [g["load"]["i"] for g in design["microgrid"]["dgs"]]
    names = [f"{g}.load.I" for g in dgs]
    signal = np.array(
        [(0.0, *loads), (0.5, *loads), (0.5, *[x + 1.0 for x in loads]), (10.0, *[x + 1.0 for x in loads])],
        dtype=[("time", np.float64)] + [(n, np.float64) for n in names])
    res = simulate_fmu(str(fmu), fmi_type="CoSimulation", start_time=0.0, stop_time=10.0,
                       step_size=1e-3, output_interval=1e-2, input=signal,
                       start_values={name: False for name in down},
                       output=["I_pu_spread"])
    at = lambda t: res["I_pu_spread"][np.searchsorted(res["time"], t - 1e-9)]
    return at(0.49), at(5.0), res["I_pu_spread"][-1]


def main(design_path, dcmg, fmu):
    subprocess.run([dcmg, "package", design_path, "-o", fmu], check=True, capture_output=True)
    design = json.load(open(design_path))
    links = [f"comm.{l[0]}.{l[1]}.up" for l in design["secondary"]["links"]]
    worst = 0.0
    for name in [None, *links]:
        t0 = time.time()
        _, _, end = spread_after_load_step(fmu, design, [] if name is None else [name])
        if name is not None:
            worst = max(worst, end)
        print(f"{name or 'all links up'}: I_pu_spread at 10 s {end:.2e} ({time.time() - t0:.1f} s)", flush=True)
    print(f"{len(links)} links, worst single loss: {worst:.2e}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
