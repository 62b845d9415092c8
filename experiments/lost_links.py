"""Every sharing link lost in turn, in the FMU: for a design file with a sharing layer,
package it, then for each link `comm.<a>.<b>.up` = false from t = 0, a +1 A per DG
constant-current step at 0.5 s, and `I_pu_spread` at 10 s (docs/sharing.md, "Measured").

    .venv/bin/python experiments/lost_links.py design.json target/release/dcmg out.fmu
"""
import json, subprocess, sys, time
import numpy as np
from fmpy import simulate_fmu

design_path, dcmg, fmu = sys.argv[1], sys.argv[2], sys.argv[3]
subprocess.run([dcmg, "package", design_path, "-o", fmu], check=True, capture_output=True)
design = json.load(open(design_path))
dgs = [g["id"] for g in design["microgrid"]["dgs"]]
loads = [g["load"]["i"] for g in design["microgrid"]["dgs"]]
names = [f"{g}.load.I" for g in dgs]
signal = np.array(
    [(0.0, *loads), (0.5, *loads), (0.5, *[x + 1.0 for x in loads]), (10.0, *[x + 1.0 for x in loads])],
    dtype=[("time", np.float64)] + [(n, np.float64) for n in names])
links = [f"comm.{l[0]}.{l[1]}.up" for l in design["secondary"]["links"]]
worst = 0.0
for name in [None, *links]:
    t0 = time.time()
    res = simulate_fmu(fmu, fmi_type="CoSimulation", start_time=0.0, stop_time=10.0, step_size=1e-3,
                       output_interval=1e-2, input=signal, start_values={} if name is None else {name: False},
                       output=["I_pu_spread"])
    end = res["I_pu_spread"][-1]
    worst = max(worst, end) if name else worst
    print(f"{name or 'all links up'}: I_pu_spread at 10 s {end:.2e} ({time.time() - t0:.1f} s)", flush=True)
print(f"{len(links)} links, worst single loss: {worst:.2e}")
