"""The load-envelope experiments: light load, constant-power loads and random loads inside
the envelope, for the envelope design, the nominal-only design and droop, side by side.

Designs (per grid, hard graph): `dcmg synthesize --mode certified` (default `--envelope
auto`: certified over the microgrid's load envelope, FORMAT.md, with current feedback kC)
and `--envelope none` (the nominal-only design: the paper's voltage PI, kC = 0); both then
go through `dcmg secondary` and `dcmg package` like every other design (run.build). Droop
is the envelope design's FMU with `control.mode = 2` (it uses the same kP, kI, kC).

Scenarios (FMU inputs only, converter limits on as the FMU's default; every FMU starts
with `init.steady_state = true` at the design's nominal loads unless said otherwise):
* no load — every load (Y, I, P) to 0 at 1 s;
* start-up at no load — `init.steady_state = false`, all states 0, no load from t = 0;
* constant-power steps at Y_L = 0 — resistive and current loads to 0 at 1 s, P_L = 50 %
  of each DG's rating at 2 s, 100 % at 4 s, then 150 % (outside the envelope:
  `envelope.inside` must turn false) at 6 s and back to 100 % at 6.5 s;
* random loads — 20 piecewise-constant changes, every 0.5 s from 0.5 s, each DG's Y_L and
  P_L drawn from its envelope with their shares of the envelope's tops adding up to at most
  1 (uniform on that triangle; I_L kept nominal), seed 11: the envelope's corner with both
  at the top asks for twice the rated current, beyond i_max = 1.5 I_rated, where a real
  converter current-limits and the voltage sags (the converter-limits section shows that);
  the stability certificate covers it, the band cannot;
* the paper's load changes (run.load_step_events) for the envelope and the nominal-only
  design: the price of robustness in γ_v and overshoot.

Per run: whether and when the FMU discarded a step (the curve ends there), the recovery
time after every change (last instant any V_i is outside [v_min, v_max], measured from the
change; 'never' if still outside when the phase ends), the voltage range, and whether
`envelope.inside` equals the envelope test on the inputs at every step.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

from design_inputs import base_loads
from fmusim import Event, Fmu, control_mode, simulate

CONTROLLERS = ("envelope", "nominal", "droop")
COLORS = {"envelope": "tab:green", "nominal": "tab:red", "droop": "tab:blue"}


def _ids(design):
    return [d["id"] for d in design["microgrid"]["dgs"]]


def _zero_loads(design):
    return {f"{i}.load.{k}": 0.0 for i in _ids(design) for k in ("Y", "I", "P")}


def _envelopes(design):
    """Per DG (y_lo, y_hi, p_lo, p_hi) of FORMAT.md (the file's entry, else the default)."""
    grid = design["microgrid"]
    out = []
    for d in grid["dgs"]:
        if d.get("envelope"):
            (ylo, yhi), (plo, phi) = d["envelope"]["y"], d["envelope"]["p"]
        else:
            y = 0.0 if d["load"]["r"] is None else 1.0 / d["load"]["r"]
            i_rated = d["p_rated"] / grid["v_nominal"]
            ylo, yhi = 0.0, max(y, i_rated / grid["v_min"])
            plo, phi = 0.0, max(d["load"]["p"], d["p_rated"])
        out.append((ylo, yhi, plo, phi))
    return out


def _scenarios(design, seed=11):
    ids = _ids(design)
    dgs = design["microgrid"]["dgs"]
    zero = _zero_loads(design)
    no_resistive = {f"{i}.load.{k}": 0.0 for i in ids for k in ("Y", "I")}

    def cpl(f):
        return {f"{d['id']}.load.P": f * d["p_rated"] for d in dgs}

    rng = np.random.default_rng(seed)
    env = _envelopes(design)
    random_events = []
    for k in range(20):
        vals = {}
        for i, (ylo, yhi, plo, phi) in zip(ids, env):
            # uniform on the triangle a + b <= 1: together at most one rated load
            a, b = rng.uniform(0.0, 1.0, 2)
            if a + b > 1.0:
                a, b = 1.0 - a, 1.0 - b
            vals[f"{i}.load.Y"] = float(ylo + a * (yhi - ylo))
            vals[f"{i}.load.P"] = float(plo + b * (phi - plo))
        random_events.append(Event(0.5 * (k + 1), vals, f"random {k + 1}"))
    return [
        dict(key="no-load", title="no load from 1 s", t_end=3.0, start={},
             events=[Event(1.0, zero, "no load")]),
        dict(key="startup", title="start-up at no load (all states 0)", t_end=2.0,
             start={"init.steady_state": False, **zero}, events=[]),
        dict(key="cpl", title="constant-power steps at Y_L = 0", t_end=8.0, start={},
             events=[Event(1.0, no_resistive, "Y, I to 0"), Event(2.0, cpl(0.5), "P 50 %"),
                     Event(4.0, cpl(1.0), "P 100 %"), Event(6.0, cpl(1.5), "P 150 % (outside)"),
                     Event(6.5, cpl(1.0), "P 100 %")]),
        dict(key="random", title="20 random loads inside the envelope, within rating", t_end=10.5, start={},
             events=random_events),
    ]


def _inside_expected(design, loads):
    """The envelope test on the inputs (FMU-INTERFACE.md `envelope.inside`): P ≥ 0,
    Y − P/v_min² ≥ g_lo and Y − P/v_max² ≤ g_hi per DG, on the certified box."""
    robust = design.get("robust")
    if not robust:
        return True
    box = robust.get("certified_box") or robust["envelope"]
    grid = design["microgrid"]
    v_lo2, v_hi2 = grid["v_min"] ** 2, grid["v_max"] ** 2
    for k, i in enumerate(_ids(design)):
        y, p = loads[f"{i}.load.Y"], loads[f"{i}.load.P"]
        if p < 0 or y - p / v_lo2 < box["g_lo"][k] - 1e-12 or y - p / v_hi2 > box["g_hi"][k] + 1e-12:
            return False
    return True


def _nominal_loads(design):
    """The design's loads as input values, constant-power part included."""
    out = base_loads(design)
    for d in design["microgrid"]["dgs"]:
        out[f"{d['id']}.load.P"] = d["load"]["p"]
    return out


def _run(fmu: Fmu, design, scenario, controller, h):
    ids = _ids(design)
    start = dict(scenario["start"])
    if controller == "droop":
        start["control.mode"] = control_mode("droop")
    record = [f"{i}.V" for i in ids] + ["envelope.inside"]
    res = simulate(fmu, scenario["t_end"], h, record, start=start, events=scenario["events"],
                   allow_discard=True)
    grid = design["microgrid"]
    V = np.stack([res[f"{i}.V"] for i in ids])
    t = res["t"]
    outside = (V < grid["v_min"]).any(axis=0) | (V > grid["v_max"]).any(axis=0)
    changes = [0.0] + [e.t for e in scenario["events"]]
    ends = changes[1:] + [scenario["t_end"]]
    recovery = []
    for t0, t1 in zip(changes, ends):
        m = (t >= t0) & (t <= t1)
        if not m.any():
            break
        if not outside[m].any():
            recovery.append(0.0)
        elif outside[m][-1] or (res["ended_at"] is not None and t[m][-1] >= t[-1]):
            recovery.append(math.inf)
        else:
            recovery.append(float(t[m][np.max(np.where(outside[m])[0])] - t0))
    # envelope.inside against the inputs held over each step
    loads = {**_nominal_loads(design), **{k: v for k, v in start.items() if ".load." in k}}
    expected = np.empty(len(t))
    k_event = 0
    events = sorted(scenario["events"], key=lambda e: e.t)
    for n, tn in enumerate(t):
        # outputs at t_n reflect the inputs held over the step that ended at t_n
        while k_event < len(events) and events[k_event].t <= tn - h + 1e-12:
            loads.update({k: v for k, v in events[k_event].values.items() if ".load." in k})
            k_event += 1
        expected[n] = _inside_expected(design, loads)
    inside_ok = bool(np.all(res["envelope.inside"][1:] == expected[1:]))
    return dict(res=res, recovery=recovery, v_min=float(V.min()), v_max=float(V.max()),
                ended_at=res["ended_at"], inside_ok=inside_ok,
                inside_false_s=float(h * np.sum(res["envelope.inside"][1:] == 0)))


def _plot(path, design, scenario, runs, title):
    ids = _ids(design)
    grid = design["microgrid"]
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.2), sharey=True)
    for ax, (name, r) in zip(np.atleast_1d(axes), runs.items()):
        res = r["res"]
        for i in ids:
            ax.plot(res["t"], np.clip(res[f"{i}.V"], 0, 2 * grid["v_max"]), lw=0.8)
        for v in (grid["v_min"], grid["v_max"]):
            ax.axhline(v, color="k", lw=0.6, ls="--")
        for e in scenario["events"]:
            ax.axvline(e.t, color="grey", ls=":", lw=0.6)
        if r["ended_at"] is not None:
            ax.axvline(r["ended_at"], color="red", lw=1.5)
            ax.text(r["ended_at"], 0.1 * grid["v_max"], " discard", color="red", fontsize=8)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylim(0, 2 * grid["v_max"])
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("V_i [V] (clipped to [0, 2 v_max])")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _seconds(x):
    return "not settled" if math.isinf(x) else f"{x:.3f}"


def _fmt_recovery(rec):
    finite = [x for x in rec if math.isfinite(x)]
    worst = max(rec) if rec else 0.0
    if math.isinf(worst):
        return f"never ({sum(1 for x in rec if math.isinf(x))} of {len(rec)} phases)"
    return f"{worst:.3f}" if finite else "—"


def run(report, out, grid, h, log, build, load_step_events, phase_metrics):
    """All envelope experiments on `grid`; adds its section to `report`, returns the numbers.
    `build`, `load_step_events`, `phase_metrics`: run.py's design pipeline, the paper's
    load-change sequence and its per-phase metrics."""
    log(f"{grid}: envelope and nominal-only designs")
    fmu_env_path, design_env = build(grid, "certified", "hard", out, tag=f"{grid}-envelope")
    fmu_nom_path, design_nom = build(grid, "certified", "hard", out, extra=("--envelope", "none"),
                                     tag=f"{grid}-nominal")
    fmus = {"envelope": Fmu(fmu_env_path), "nominal": Fmu(fmu_nom_path)}
    designs = {"envelope": design_env, "nominal": design_nom, "droop": design_env}
    rob = design_env.get("robust") or {}
    report.add(f"## {grid}: the load envelope\n")
    report.add(
        "Envelope design (`--envelope auto`): "
        f"γ_env = {rob.get('gamma', float('nan')):.4g} certified over {100 * rob.get('fraction', 0):.1f} % of the "
        f"envelope ({'holds' if rob.get('holds') else 'does NOT hold'}), nominal γ_v = "
        f"{design_env['certificate']['gamma']:.4g}, kC = "
        + ", ".join(f"{g['kc']:.3g}" for g in design_env["local"])
        + " Ω. Nominal-only design (`--envelope none`, kC = 0): γ_v = "
        f"{design_nom['certificate']['gamma']:.4g}, no envelope claim. Droop: the envelope design's FMU with "
        "`control.mode = 2` (same kP, kI, kC). Recovery = last time any V_i is outside [v_min, v_max] after a "
        "change, worst over the changes; a red line in a figure is where the FMU discarded a step and the run "
        "ended.\n\n"
    )
    results = {}
    table = ("| scenario | controller | discarded at [s] | worst recovery [s] | V range [V] | envelope.inside right |\n"
             "|---|---|---|---|---|---|\n")
    for sc in _scenarios(design_env):
        log(f"{grid}: envelope scenario {sc['key']}")
        runs = {}
        for c in CONTROLLERS:
            fmu = fmus["nominal" if c == "nominal" else "envelope"]
            runs[c] = _run(fmu, designs[c], sc, c, h)
        name = f"{grid}-envelope-{sc['key']}.png"
        title = f"{grid}: {sc['title']}"
        _plot(out / name, design_env, sc, runs, title)
        report.figure(name, title)
        for c, r in runs.items():
            ended = "—" if r["ended_at"] is None else f"{r['ended_at']:.3f}"
            table += (f"| {sc['title']} | {c} | {ended} | {_fmt_recovery(r['recovery'])} | "
                      f"{r['v_min']:.1f} … {r['v_max']:.1f} | {'yes' if r['inside_ok'] else 'NO'} |\n")
        results[sc["key"]] = {c: {k: v for k, v in r.items() if k != "res"} for c, r in runs.items()}
    report.add(table + "\n")
    report.add(_verdict(results) + "\n")
    # the price of robustness on the paper's load changes
    price = {}
    for c in ("envelope", "nominal"):
        d = designs[c]
        ev = load_step_events(d)
        res = simulate(fmus[c], 10.0, h, [f"{i}.V" for i in _ids(d)] + [f"{i}.I_pu" for i in _ids(d)]
                       + ["I_pu_spread"], events=ev)
        rows = phase_metrics(res, d, ev, 10.0)
        price[c] = dict(gamma_v=d["certificate"]["gamma"],
                        overshoot=max(max(r["overshoot"], r["undershoot"]) for r in rows[1:]),
                        peak_dev=max(r["peak_dev"] for r in rows[1:]),
                        settle=max(r["settle"] for r in rows[1:]))
    report.add(
        "The price of robustness on the paper's load changes (+1 A per DG at 2 s, Y_L × 1/0.9 at 4 s, restored at "
        "8 s):\n\n| design | nominal γ_v | largest over/undershoot [%] | max abs(V − V_r) [V] | worst 1 % settling [s] |\n"
        "|---|---|---|---|---|\n"
        + "".join(f"| {c} | {p['gamma_v']:.4g} | {p['overshoot']:.3f} | {p['peak_dev']:.4f} | "
                  f"{_seconds(p['settle'])} |\n" for c, p in price.items())
        + "\n"
    )
    results["price"] = price
    for f in fmus.values():
        f.close()
    return results


def _verdict(results):
    """Plain statements decided from the numbers."""
    lines = []
    for c in CONTROLLERS:
        bad = [k for k, r in results.items() if r[c]["ended_at"] is not None
               or any(math.isinf(x) or x > 0.5 for x in in_envelope_recoveries(k, r[c]))]
        if bad:
            lines.append(f"- **{c}** loses the band or discards in: {', '.join(bad)}.")
        else:
            lines.append(f"- **{c}** stays stable in every scenario and is back in [v_min, v_max] within 0.5 s "
                         "of every change inside the envelope.")
    return "\n".join(lines) + "\n"


def in_envelope_recoveries(key, r):
    """Recoveries that the envelope claim covers (in the cpl scenario, phases 0–3 and the
    return to 100 % are inside; the 150 % phase is outside)."""
    rec = r["recovery"]
    if key == "cpl":
        return [x for k, x in enumerate(rec) if k != 4]
    return rec
