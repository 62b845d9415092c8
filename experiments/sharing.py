"""The designed sharing network through the FMU (issue 20; docs/sharing.md).

The controller `dcmg synthesize` ships by default (the primary loop without consensus
links, the sharing layer with its network), on paper-4dg (soft and hard candidates) and
paper-10dg (hard), limits on (the FMU's default), h = 1 ms:

* **links vs settling vs delay margin**: per grid the designed network and the network of
  *every* candidate link with the same gains (what keeping all candidates would give; its
  block is marked uncertified, so `layers.secondary` is switched on by a start value).
  Per network: links, cost, the sharing settling time measured in the FMU (the last time
  I_pu_spread > 1e-3 after a +1 A per DG step, continuous exchange), the certified τ_max
  (designed network only) and the delay at which the FMU's loop actually loses
  stability with the exchange sampled every `delay_s` (bisection on `comm.delay`, 6 steps;
  unstable = the oscillation about the final value grows from one second to the next).
* **a link lost during a load step**: +1 A per DG at 1 s, the first link of the network
  switched off at 1.2 s (`comm.<a>.<b>.up`), then a second at 3 s if the network stays
  connected without both; I_pu_spread over time.
* **the delay raised to and past the margin**: comm.period = delay_s, comm.delay from 0 to
  beyond where it breaks; worst |V − V_r| after the step, in band or not, the spread at the
  end.

Used by experiments/run.py (section "The sharing network").
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import time

import numpy as np

from design_inputs import base_loads, ids_of
from fmusim import Event, Fmu
from fmusim import simulate as simulate_fmu

ROOT = pathlib.Path(__file__).resolve().parents[1]
DCMG = ROOT / "target" / "release" / "dcmg"
H = 1e-3
STEP_AT = 1.0
SPREAD_TOL = 1e-3
CASES = [("paper-4dg", "soft"), ("paper-4dg", "hard"), ("paper-10dg", "hard")]


def _dcmg(*args):
    r = subprocess.run([str(DCMG), *map(str, args)], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"dcmg {' '.join(map(str, args))}: {r.stderr.strip()}")
    return r


def build(grid, graph, out):
    """The shipped default design and its FMU; with the design time (s)."""
    design, fmu = out / f"{grid}-{graph}-shipped.design.json", out / f"{grid}-{graph}-shipped.fmu"
    t0 = time.perf_counter()
    _dcmg("synthesize", ROOT / "examples" / f"{grid}.json", "--graph", graph, "-o", design)
    seconds = time.perf_counter() - t0
    _dcmg("package", design, "-o", fmu)
    return fmu, json.loads(design.read_text()), seconds


def all_links_variant(design, out, tag):
    """The same design with every candidate link at the block's gains (uncertified)."""
    d = json.loads(json.dumps(design))
    sec = d["secondary"]
    ids = ids_of(d)
    mg = d["microgrid"]
    if sec.get("graph") == "soft":
        pairs = [(a, b) for i, a in enumerate(ids) for b in ids[i + 1:]]
    else:
        pairs = sorted({tuple(sorted((l["from"], l["to"]), key=ids.index)) for l in mg["lines"]})
    sec["links"] = [[a, b] for a, b in pairs]
    for key in ("n_minus_1", "delay", "cost"):
        sec.pop(key, None)
    sec["certificate"] = {"holds": False, "box": None, "method": "not certified: every candidate link, for comparison"}
    path = out / f"{tag}-all-links.design.json"
    path.write_text(json.dumps(d))
    fmu = out / f"{tag}-all-links.fmu"
    _dcmg("package", path, "-o", fmu)
    return fmu, d


def _step_events(design, extra=()):
    loads = base_loads(design)
    up = {k: v + 1.0 for k, v in loads.items() if k.endswith(".load.I")}
    return [Event(STEP_AT, up, "+1 A per DG"), *extra]


def run(fmu, design, t_end, start=None, extra_events=()):
    ids = ids_of(design)
    record = [f"{i}.V" for i in ids] + ["I_pu_spread"]
    s = {"layers.secondary": True, **(start or {})}
    return simulate_fmu(fmu, t_end, H, record, start=s, events=_step_events(design, extra_events),
                        allow_discard=True)


def settling(res):
    t, sp = res["t"], res["I_pu_spread"]
    after = t > STEP_AT
    above = np.nonzero(after & (sp > SPREAD_TOL))[0]
    return float(t[above[-1]] - STEP_AT) if above.size else 0.0


def deviation(res, design):
    vr = np.array(design["equilibrium"]["v_ref"])
    v = np.stack([res[f"{i}.V"] for i in ids_of(design)])
    return v, vr


def unstable(res, design, t_end):
    """The oscillation about the final state grows (or the run diverged)."""
    if res.get("ended_at") is not None:
        return True
    t = res["t"]
    v, _ = deviation(res, design)
    final = v[:, -1:]
    late = (t > t_end - 1.0)
    before = (t > t_end - 2.0) & ~late
    a = np.abs(v[:, before] - final).max()
    b = np.abs(v[:, late] - final).max()
    return not np.isfinite(b) or b > 0.9 * a and b > 1e-3 or np.abs(v).max() > 1e3


def breaking_delay(fmu, design, period, hi=0.4, t_end=6.0):
    """The smallest comm.delay (s) in [0, hi] at which the FMU's loop is unstable (bisection,
    6 steps, from a bracket found by doubling from 10 ms); None if stable up to `hi`."""
    lo, d = 0.0, 0.01
    while d <= hi:
        if unstable(run(fmu, design, t_end, {"comm.period": period, "comm.delay": d}), design, t_end):
            break
        lo, d = d, 2 * d
    else:
        return None
    up = d
    for _ in range(6):
        mid = 0.5 * (lo + up)
        if unstable(run(fmu, design, t_end, {"comm.period": period, "comm.delay": mid}), design, t_end):
            up = mid
        else:
            lo = mid
    return 0.5 * (lo + up)


def run_section(out, plt, dpi, rel, log, quick=False):
    """The markdown of the section and its summary."""
    out = pathlib.Path(out)
    cases = CASES[:1] if quick else CASES
    t_end = 6.0
    md = ["## The sharing network (designed)\n",
          "The controller `dcmg synthesize` ships by default: the primary loop without consensus links and the "
          "sharing layer with its designed network (docs/sharing.md). Converter limits on (the FMU's default), "
          f"h = {H:g} s. *All candidates*: the same gains on every candidate link (uncertified, for comparison). "
          "Settling: last time the per-unit spread exceeds 1e-3 after a +1 A per DG step at 1 s (continuous "
          "exchange). Certified τ_max: every delay up to it is proved at all three load points (nominal and the "
          "box's two uniform corners; the smallest of their covers), in brackets the nominal load's own cover. "
          "Breaks at: the smallest `comm.delay` (exchange sampled every `delay_s`) at which the FMU's loop at the "
          "nominal load is found unstable by doubling from 10 ms, then bisection (simulated, not proved; a window "
          "of instability narrower than the doubling's steps is missed, which the proofs do not miss).\n",
          "| grid | candidates | network | links | cost | settling [s] | certified τ_max [ms] | breaks at [ms] | band step [pu] | design [s] |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    summary, md_after, notes = {}, [], []
    for grid, graph in cases:
        log(f"sharing: {grid} {graph}")
        fmu_path, design, seconds = build(grid, graph, out)
        sec = design["secondary"]
        fmu = Fmu(fmu_path, quiet=True)
        period = sec["delay"]["period_s"]
        tau = sec["delay"]["tau_max_s"]
        tau_nominal = sec["delay"].get("nominal_tau_max_s", tau)
        res = run(fmu, design, t_end)
        row = dict(links=len(sec["links"]), cost=sec.get("cost"), settling=settling(res), tau_max=tau,
                   tau_max_nominal=tau_nominal, stopped=[c["stopped"] for c in sec["delay"].get("loads", [])],
                   breaks=None if quick else breaking_delay(fmu, design, period),
                   band=sec["delay"].get("band", {}).get("step_pu"), seconds=seconds)
        all_path, all_design = all_links_variant(design, out, f"{grid}-{graph}")
        fmu_all = Fmu(all_path, quiet=True)
        res_all = run(fmu_all, all_design, t_end)
        row_all = dict(links=len(all_design["secondary"]["links"]), settling=settling(res_all),
                       breaks=None if quick else breaking_delay(fmu_all, all_design, period))
        fmu_all.close()
        summary[f"{grid}-{graph}"] = dict(designed=row, all=row_all)
        ms = lambda x: "stable to 400" if x is None else f"{1e3 * x:.1f}"  # noqa: E731
        md.append(f"| {grid} | {graph} | designed | {row['links']} of {sec['candidates']} | {row['cost']:g} | "
                  f"{row['settling']:.3f} | {1e3 * tau:.1f} ({1e3 * tau_nominal:.1f}) | {ms(row['breaks'])} | {row['band']:.2f} | {seconds:.1f} |")
        md.append(f"| {grid} | {graph} | all candidates | {row_all['links']} | — | {row_all['settling']:.3f} | — | "
                  f"{ms(row_all['breaks'])} | — | — |")
        names = ["the nominal load", "the box's lower uniform corner", "the box's upper uniform corner"]
        for i, c in enumerate(sec["delay"].get("loads", [])):
            if c["stopped"]:
                notes.append(f"{grid} ({graph}): the delay cover at {names[min(i, 2)]} stopped at "
                             f"{1e3 * c['tau_max_s']:.1f} ms ({c['stopped']}).")
        if grid == cases[-1][0] and graph == cases[-1][1]:
            summary["lost_link"] = lost_link(fmu, design, out, plt, dpi, rel, md_after)
            summary["delay_sweep"] = delay_sweep(fmu, design, row["breaks"], out, plt, dpi, rel, md_after, quick)
        fmu.close()
    md.append("")
    if notes:
        md.append("Where a cover stopped below its aspiration: " + " ".join(notes)
                  + " A cover stops where no cell of 1/1024 of the period can be proved: at or next to a delay "
                  "where the loop is not stable, or where the proof is too conservative.\n")
    md.extend(md_after)
    return "\n".join(md) + "\n", summary


def lost_link(fmu, design, out, plt, dpi, rel, md):
    ids = ids_of(design)
    links = design["secondary"]["links"]
    n = len(ids)
    idx = lambda a: ids.index(a)  # noqa: E731

    def connected(pairs):
        """λ₂ of the graph Laplacian > 0."""
        lap = np.zeros((n, n))
        for a, b in pairs:
            lap[[a, b], [a, b]] += 1
            lap[a, b] -= 1
            lap[b, a] -= 1
        return np.sort(np.linalg.eigvalsh(lap))[1] > 1e-9

    pairs = [(idx(l[0]), idx(l[1])) for l in links]
    first = next(k for k in range(len(pairs)) if connected(pairs[:k] + pairs[k + 1:]))
    rest = pairs[:first] + pairs[first + 1:]
    second = next((k for k in range(len(rest)) if connected(rest[:k] + rest[k + 1:])), None)
    name = lambda l: f"comm.{l[0]}.{l[1]}.up"  # noqa: E731
    events = [Event(1.2, {name(links[first]): False}, "link lost")]
    lost = [links[first]]
    if second is not None:
        l2 = [l for l in links if l is not links[first]][second]
        events.append(Event(3.0, {name(l2): False}, "second link lost"))
        lost.append(l2)
    t_end = 8.0
    res = run(fmu, design, t_end, extra_events=events)
    t, sp = res["t"], res["I_pu_spread"]
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.semilogy(t, np.maximum(sp, 1e-12))
    for e in events:
        ax.axvline(e.t, color="grey", lw=0.8, ls="--")
    ax.axvline(STEP_AT, color="k", lw=0.8)
    ax.axhline(SPREAD_TOL, color="r", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("per-unit spread")
    fig.tight_layout()
    fname = "sharing-lost-link.png"
    fig.savefig(out / fname, dpi=dpi)
    plt.close(fig)
    end = float(sp[-1])
    md.append(f"**A link lost during a load step** ({design['microgrid'].get('name', '')}, designed network): "
              f"+1 A per DG at {STEP_AT:g} s, link {lost[0][0]}–{lost[0][1]} off at 1.2 s"
              + (f", {lost[1][0]}–{lost[1][1]} off at 3 s" if len(lost) > 1 else "")
              + f". The per-unit spread at {t_end:g} s: {end:.2e} "
              + ("(shared on the remaining graph)" if end < SPREAD_TOL else "(**not shared**)") + ".\n")
    md.append(f"![per-unit spread with lost links]({rel(fname)})\n\n*Per-unit spread; black: the load step, grey: "
              "links lost, red: 1e-3.*\n")
    return dict(lost=lost, spread_end=end)


def delay_sweep(fmu, design, breaks, out, plt, dpi, rel, md, quick):
    sec, mg = design["secondary"], design["microgrid"]
    # the sweep is at the nominal load: its own certified cover
    period = sec["delay"]["period_s"]
    tau = sec["delay"].get("nominal_tau_max_s", sec["delay"]["tau_max_s"])
    delays = [0.0, 0.5 * tau, 0.9 * tau, tau]
    if breaks is not None:
        delays += [0.5 * (tau + breaks), 0.98 * breaks, 1.1 * breaks]
    elif not quick:
        delays += [2 * tau, 4 * tau]
    t_end = 6.0
    rows = []
    fig, ax = plt.subplots(figsize=(7, 3))
    for d in delays:
        res = run(fmu, design, t_end, {"comm.period": period, "comm.delay": d})
        v, vr = deviation(res, design)
        after = res["t"] > STEP_AT
        worst = float(np.abs(v[:, after] - vr[:, None]).max()) if after.any() else float("nan")
        in_band = bool(v.min() >= mg["v_min"] and v.max() <= mg["v_max"])
        rows.append(dict(delay=d, worst=worst, in_band=in_band, spread_end=float(res["I_pu_spread"][-1]),
                         unstable=bool(unstable(res, design, t_end))))
        ax.plot(res["t"], np.abs(v - vr[:, None]).max(axis=0), lw=0.8, label=f"{1e3 * d:.0f} ms")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("max |V − V_r| [V]")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fname = "sharing-delay-sweep.png"
    fig.savefig(out / fname, dpi=dpi)
    plt.close(fig)
    md.append(f"**The delay raised to and past the certified margin** (nominal load, its certified τ_max = "
              f"{1e3 * tau:.1f} ms, sampled every "
              f"{1e3 * period:g} ms, +1 A per DG at {STEP_AT:g} s):\n")
    md.append("| comm.delay [ms] | worst abs(V − V_r) [V] | in band | spread at 6 s | unstable |\n|---|---|---|---|---|")
    for r in rows:
        md.append(f"| {1e3 * r['delay']:.1f} | {r['worst']:.3f} | {r['in_band']} | {r['spread_end']:.2e} | {r['unstable']} |")
    md.append("")
    if breaks is not None:
        md.append(f"The loop breaks at about {1e3 * breaks:.0f} ms, {breaks / tau:.1f} × the certified τ_max "
                  "(which the cover stopped at its aspiration, 5 × delay_s, not at the edge of stability).\n")
    md.append(f"![delay sweep]({rel(fname)})\n\n*max abs(V − V_r) over DGs for each delay.*\n")
    return rows
