"""Reproduce the paper's simulation section (Sec. VI) through the FMUs, with figures and numbers.

    cargo build --release
    .venv/bin/python experiments/run.py            # everything, ~3-5 min on 2 cores
    .venv/bin/python experiments/run.py --quick    # 4-DG only, short horizons (smoke test)

Options: --out DIR (figures, design files, summary.json; default experiments/out),
--md FILE (default EXPERIMENTS.md at the repository root), --mode (designer mode of the
main designs, default certified).

Pipeline per design: `dcmg synthesize <grid> --mode certified --graph hard|soft
--allow-uncertified` (the certificate's outcome is reported in the tables, not required),
then `dcmg secondary` (designer/src/secondary.rs: chooses and certifies the secondary
sharing layer's gains k, k_p and writes the design's `secondary` block), then
`dcmg package`. No gain is typed by hand. Every run drives the packaged FMU with fmpy
(FMU2Slave, call by call, h = 1e-3 s; experiments/fmusim.py).

Experiments (paper-4dg and paper-10dg unless noted):
* layer activation — no control in [0, 1), u_S at 1 s, local PI at 3 s, consensus at 6 s;
  at the design's loads and at loads drawn ±15 % (Y) / ±30 % (Ī) from them (seed 7);
* load changes within rating — +1 A per DG at 2 s, Y_L × 1/0.9 at 4 s, restored at 8 s;
  the paper's controller (secondary off) and with `layers.secondary` on;
* beyond rating — +3 A per DG, Y_L × 2 (ideal converters, as every run above);
* hard vs soft graph — topology pictures, max/mean |k|, the same load steps on V_avg;
* disturbance rejection — w_v, w_c, w̄ ~ N(0, 0.5) i.i.d. per 1 ms step, seed 2024,
  with load changes at 4 s and 8 s;
* droop comparison — `control.mode = droop` (restoration on at 1 s) vs the paper's controller;
* links vs performance (paper-4dg) — certified mode, soft graph, `--link-weight` sweep;
* the load envelope (experiments/envelope.py) — no load, start-up at no load,
  constant-power steps, random loads inside the envelope, for the envelope design, the
  nominal-only design and droop; the price of robustness on the paper's load changes;
* converter limits (experiments/limits.py) — start-up from 0 V, beyond rating, a near short
  circuit, droop beyond rating; each with `limits.enabled` true and false side by side.

Every run except the converter-limits and load-envelope sections is on ideal converters
(`limits.enabled = false`, the paper's model): `simulate` below sets it unless a run says
otherwise; the load-envelope runs keep the FMU's default (limits on).

Metrics per phase between input events (experiments/phases.py, shared with the campaign):
max |V − V_r|, settling (1 % band), overshoot, undershoot, per-unit spread at the end,
per-unit loading. Statements about the paper's
claims are decided from the numbers (tests/python/test_experiments.py checks that).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import envelope  # noqa: E402
from fmusim import Event, Fmu, control_mode  # noqa: E402
from fmusim import simulate as simulate_fmu  # noqa: E402
import limits  # noqa: E402
import sharing  # noqa: E402
from design_inputs import base_loads, equilibrium_start, ids_of  # noqa: E402
from phases import load_step_events, phase_metrics, phase_windows  # noqa: E402,F401  (also run.load_step_events, run.phase_metrics)

ROOT = pathlib.Path(__file__).resolve().parents[1]
DCMG = ROOT / "target" / "release" / "dcmg"
DPI = 90
H = 1e-3  # communication step (s); exact ZOH stepping makes results independent of it


def simulate(fmu, t_end, h, record, start=None, **kw):
    """fmusim.simulate on ideal converters (`limits.enabled = false`) unless `start` sets it."""
    start = dict(start or {})
    if "limits.enabled" in fmu.vars:
        start.setdefault("limits.enabled", False)
    return simulate_fmu(fmu, t_end, h, record, start=start, **kw)


def dcmg(*args):
    result = subprocess.run([str(DCMG), *map(str, args)], capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"dcmg {' '.join(map(str, args))}: {result.stderr.strip()}")
    return result


def build(grid: str, mode: str, graph: str, out: pathlib.Path, extra=(), tag=None) -> tuple[pathlib.Path, dict]:
    """`dcmg synthesize --secondary none` (the paper's controller, its consensus links
    co-designed; certificate reported, not required), `dcmg secondary` (the sharing layer
    and its network on top, the `secondary` block), `dcmg package`. The shipped default
    (no primary consensus links) is the section of experiments/sharing.py.
    Returns (fmu path, design)."""
    tag = tag or f"{grid}-{mode}-{graph}"
    raw = out / f"{tag}.raw.json"
    design = out / f"{tag}.design.json"
    fmu = out / f"{tag}.fmu"
    dcmg("synthesize", ROOT / "examples" / f"{grid}.json", "--mode", mode, "--graph", graph, *extra,
         "--allow-uncertified", "--secondary", "none", "-o", raw)
    dcmg("secondary", raw, "-o", design)
    raw.unlink()
    dcmg("package", design, "-o", fmu)
    return fmu, json.loads(design.read_text())


# ---------------------------------------------------------------- scenario helpers


def record_names(design):
    ids = ids_of(design)
    return (
        [f"{i}.V" for i in ids]
        + [f"{i}.I_pu" for i in ids]
        + [f"{i}.u" for i in ids]
        + ["V_avg", "I_pu_spread"]
    )


def metrics_table(rows):
    head = "| phase | max abs(V−V_r) [V] | settling 1 % [s] | overshoot [%] | undershoot [%] | spread at end [pu] | mean loading at end [pu] | max loading [pu] |\n"
    head += "|---|---|---|---|---|---|---|---|\n"
    for r in rows:
        settle = "not settled" if math.isinf(r["settle"]) else f"{r['settle']:.3f}"
        head += (
            f"| {r['phase']} | {r['peak_dev']:.4f} | {settle} | {r['overshoot']:.3f} | {r['undershoot']:.3f} "
            f"| {r['spread_end']:.2e} | {r['loading']:.3f} | {r['loading_max']:.3f} |\n"
        )
    return head


def plot_run(res, design, events, path, title):
    ids = ids_of(design)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i in ids:
        ax1.plot(res["t"], res[f"{i}.V"], lw=1, label=i)
        ax2.plot(res["t"], res[f"{i}.I_pu"], lw=1, label=i)
    for e in events:
        for ax in (ax1, ax2):
            ax.axvline(e.t, color="grey", ls=":", lw=0.8)
    ax1.set_ylabel("V_i [V]")
    ax2.set_ylabel("I_ti / I_rated,i [pu]")
    ax2.set_xlabel("t [s]")
    ax1.set_title(title)
    ax1.legend(ncol=min(len(ids), 5), fontsize=7)
    ax1.grid(alpha=0.3)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def plot_topology(design, ax, title):
    grid = design["microgrid"]
    ids = ids_of(design)
    n = len(ids)
    pos = {i: (math.cos(2 * math.pi * k / n), math.sin(2 * math.pi * k / n)) for k, i in enumerate(ids)}
    for line in grid["lines"]:
        (x0, y0), (x1, y1) = pos[line["from"]], pos[line["to"]]
        ax.plot([x0, x1], [y0, y1], color="0.75", lw=4, zorder=1)
    for src, dst in design["distributed"]["links"]:
        (x0, y0), (x1, y1) = pos[src], pos[dst]
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0), arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.2, shrinkA=9, shrinkB=9), zorder=2)
    for i, (x, y) in pos.items():
        ax.scatter([x], [y], s=250, color="tab:blue", zorder=3)
        ax.text(x, y, i.replace("DG", ""), color="white", ha="center", va="center", fontsize=8, zorder=4)
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.axis("off")


# ---------------------------------------------------------------- experiments


class Report:
    def __init__(self, out: pathlib.Path):
        self.out = out
        self.parts: list[str] = []

    def add(self, text):
        self.parts.append(text)

    def relative(self, name):
        """The path of figure `name` as the report links it."""
        try:
            return (self.out / name).relative_to(ROOT)
        except ValueError:
            return self.out / name

    def figure(self, name, caption):
        self.parts.append(f"![{caption}]({self.relative(name)})\n\n*{caption}*\n")


def gains_summary(design):
    k = np.array(design["distributed"]["k"])
    nz = np.abs(k[k != 0])
    return len(design["distributed"]["links"]), (nz.max() if nz.size else 0.0), (nz.mean() if nz.size else 0.0)


def experiment_activation(report, fmu, design, grid, t_end, varied):
    ids = ids_of(design)
    off = {"layers.steady_state": False, "layers.local": False, "layers.distributed": False,
           "init.steady_state": False}  # start-up from the zero state
    events = [
        Event(1.0, {"layers.steady_state": True}, "steady-state on"),
        Event(3.0, {"layers.local": True}, "local PI on"),
        Event(6.0, {"layers.distributed": True}, "distributed on"),
    ]
    start = dict(off)
    title = f"{grid}: layer activation"
    if varied:
        rng = np.random.default_rng(7)
        loads = base_loads(design)
        for i in ids:
            loads[f"{i}.load.Y"] *= rng.uniform(0.85, 1.15)
            loads[f"{i}.load.I"] *= rng.uniform(0.7, 1.3)
        start.update(loads)
        title += " (loads differ from the design's)"
    res = simulate(fmu, t_end, H, record_names(design), start=start, events=events)
    name = f"{grid}-activation{'-varied' if varied else ''}.png"
    plot_run(res, design, events, report.out / name, title)
    rows = phase_metrics(res, design, events, t_end)
    ipu = np.array([res[f"{i}.I_pu"][-1] for i in ids])
    report.add(f"### {title}\n")
    report.figure(name, title)
    report.add(
        f"Designed I_s = {design['equilibrium']['i_s']:.4f}; reached per-unit currents at {t_end:g} s: "
        f"mean {ipu.mean():.4f}, min {ipu.min():.4f}, max {ipu.max():.4f}.\n\n" + metrics_table(rows)
    )
    return res, rows


def experiment_load_changes(report, fmu, design, grid, t_end, secondary=False, label="", events=None, mode=None):
    events = events if events is not None else load_step_events(design)
    start = equilibrium_start(design)
    start["layers.secondary"] = secondary
    if mode is not None:
        start["control.mode"] = control_mode(mode)
    res = simulate(fmu, t_end, H, record_names(design), start=start, events=events)
    tag = label or ("secondary" if secondary else "paper")
    name = f"{grid}-loads-{tag}.png"
    title = f"{grid}: load changes ({tag})"
    plot_run(res, design, events, report.out / name, title)
    rows = phase_metrics(res, design, events, t_end)
    report.add(f"### {title}\n")
    report.figure(name, title)
    report.add(metrics_table(rows))
    return res, rows


def experiment_disturbance(report, fmu, design, grid, t_end):
    ids = ids_of(design)
    lines = [line["id"] for line in design["microgrid"]["lines"]]
    events = load_step_events(design)[1:]  # paper: load changes at 4 s and 8 s
    sigma = math.sqrt(0.5)
    rng = np.random.default_rng(2024)

    def noise(k, t):
        values = {}
        for i in ids:
            values[f"{i}.w_v"] = rng.normal(0.0, sigma)
            values[f"{i}.w_c"] = rng.normal(0.0, sigma)
        for line in lines:
            values[f"{line}.w"] = rng.normal(0.0, sigma)
        return values

    start = equilibrium_start(design)
    quiet = simulate(fmu, t_end, H, record_names(design), start=start, events=events)
    noisy = simulate(fmu, t_end, H, record_names(design), start=start, events=events, noise=noise)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax1.plot(noisy["t"], noisy["V_avg"], lw=0.7, label="with disturbances")
    ax1.plot(quiet["t"], quiet["V_avg"], lw=1.2, label="without")
    ax2.plot(noisy["t"], noisy["I_pu_spread"], lw=0.7, label="with disturbances")
    ax2.plot(quiet["t"], quiet["I_pu_spread"], lw=1.2, label="without")
    ax1.set_ylabel("V_avg [V]")
    ax2.set_ylabel("per-unit spread")
    ax2.set_xlabel("t [s]")
    ax1.legend(fontsize=8)
    ax1.set_title(f"{grid}: disturbance rejection (w_v, w_c, w̄ ~ N(0, 0.5), h = {H:g} s)")
    fig.tight_layout()
    name = f"{grid}-disturbance.png"
    fig.savefig(report.out / name, dpi=DPI)
    plt.close(fig)
    v_ref = np.array(design["equilibrium"]["v_ref"])
    V = np.stack([noisy[f"{i}.V"] for i in ids])
    settled = noisy["t"] > 1.0
    dev = V[:, settled] - v_ref[:, None]
    report.add(f"### {grid}: disturbance rejection\n")
    report.figure(name, "average voltage and sharing spread with and without disturbances")
    report.add(
        f"With N(0, 0.5) disturbances on every w_v, w_c and w̄ (fresh sample each {H:g} s step, seed 2024): "
        f"std of V_i − V_ri after 1 s = {dev.std():.4f} V, max abs = {np.abs(dev).max():.4f} V; "
        f"std of V_avg = {noisy['V_avg'][settled].std():.4f} V.\n"
    )
    return dict(std=float(dev.std()), max=float(np.abs(dev).max()))



def avg_metrics(res, design, events, t_end):
    """Per phase, on the average voltage V_avg against mean(V_r): peak deviation, settling
    (1 % band), overshoot above / undershoot below (%), spread at the end and its mean."""
    vr = float(np.mean(design["equilibrium"]["v_ref"]))
    t = res["t"]
    rows = []
    for t0, t1, label in phase_windows(events, t_end):
        m = (t >= t0) & (t <= t1)
        v = res["V_avg"][m]
        dev = np.abs(v - vr)
        outside = np.where(dev > 0.01 * vr)[0]
        settle = 0.0 if outside.size == 0 else (math.inf if outside[-1] == m.sum() - 1 else t[m][outside[-1]] - t0)
        rows.append(dict(
            phase=f"{label} [{t0:g}, {t1:g}) s", peak_dev=float(dev.max()), settle=float(settle),
            overshoot=float(max(0.0, (v.max() - vr) / vr * 100)), undershoot=float(max(0.0, (vr - v.min()) / vr * 100)),
            spread_end=float(res["I_pu_spread"][m][-1]), spread_mean=float(res["I_pu_spread"][m].mean()),
        ))
    return rows


def avg_table(rows_by_name):
    head = "| controller | phase | max abs(V_avg − V_r) [V] | settling 1 % [s] | overshoot [%] | undershoot [%] | spread at end [pu] | mean spread [pu] |\n|---|---|---|---|---|---|---|---|\n"
    for name, rows in rows_by_name.items():
        for r in rows:
            settle = "not settled" if math.isinf(r["settle"]) else f"{r['settle']:.3f}"
            head += (f"| {name} | {r['phase']} | {r['peak_dev']:.4f} | {settle} | {r['overshoot']:.3f} | {r['undershoot']:.3f} "
                     f"| {r['spread_end']:.2e} | {r['spread_mean']:.2e} |\n")
    return head


def secondary_text(design):
    sec = design.get("secondary") or {}
    cert = sec.get("certificate", {})
    box = cert.get("box") or {}

    def num(x, fmt):
        return format(x, fmt) if isinstance(x, (int, float)) else "—"

    if "envelope" in cert:
        what = (f"over the load envelope ({cert['envelope'].get('source')}, certified fraction "
                f"{num(cert.get('fraction'), '.3g')}) × gain scale {box.get('gain_scale')}")
        grid = f"{cert.get('grid_points')} corner points ({cert.get('grid_method', '')})"
    else:
        what = (f"load scale {box.get('load_scale')}, gain scale {box.get('gain_scale')}, "
                f"guaranteed decay {num(box.get('decay_rate'), '.3g')} 1/s")
        grid = f"grid of {cert.get('grid_points')} points over load × gain scale [0.5, 2]²"
    return (
        f"Secondary layer gains (from `dcmg secondary`): k = {sec.get('k', float('nan')):.4g} V/(pu·s), "
        f"k_p = {sec.get('k_p', float('nan')):.4g} V/pu over {len(sec.get('links', []))} undirected links; "
        f"certificate holds: {cert.get('holds')} ({box.get('status', '—')}, {what}); "
        f"max Re λ with the layer {num(cert.get('max_real_eig'), '.4f')} 1/s "
        f"({grid}: {num(cert.get('grid_max_real_eig'), '.4f')}), "
        f"without it {num(cert.get('primary_max_real_eig'), '.4f')} 1/s.\n\n"
    )


def design_text(design):
    c = design["certificate"]
    n_links, kmax, kmean = gains_summary(design)
    return (
        f"Design: mode `{design['settings'].get('mode', '?')}`, graph `{design['settings'].get('graph', '?')}`, "
        f"certificate holds: **{c['holds']}**, max Re λ = {c['max_real_eig']:.4f} 1/s, "
        f"{n_links} directed links, max abs(k) = {kmax:.4g} V, mean abs(k) = {kmean:.4g} V, I_s = {design['equilibrium']['i_s']:.4f}.\n\n"
    )


def plot_topologies(designs, titles, path):
    fig, axes = plt.subplots(1, len(designs), figsize=(3.0 * len(designs), 3.2))
    axes = np.atleast_1d(axes)
    for ax, d, title in zip(axes, designs, titles):
        if d is None:
            continue
        plot_topology(d, ax, title)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def physical_only(design):
    d = dict(design)
    d["distributed"] = dict(design["distributed"], links=[])
    return d


def soft_gains_lower(hard, soft):
    """The paper's claim, decided with a 10 % margin on both max and mean abs(k)."""
    return bool(soft["kmax"] < 0.9 * hard["kmax"] and soft["kmean"] < 0.9 * hard["kmean"])


def experiment_topology(report, grid, built, t_end):
    """Hard vs soft graph: pictures, gains, the same load steps."""
    hard, soft = built["hard"][1], built["soft"][1]
    name = f"{grid}-topologies.png"
    plot_topologies([physical_only(hard), hard, soft],
                    ["(a) physical (grey: lines)", "(b) hard: links (red)", "(c) soft: links (red)"], report.out / name)
    report.add(f"### {grid}: hard vs soft communication graph\n")
    report.figure(name, f"{grid}: physical topology and the hard / soft communication graphs")
    table = "| graph | certificate holds | directed links | max abs(k) [V] | mean abs(k) [V] | max Re λ [1/s] |\n|---|---|---|---|---|---|\n"
    out = {}
    runs = {}
    for g in ("hard", "soft"):
        d = built[g][1]
        n_links, kmax, kmean = gains_summary(d)
        table += f"| {g} | {d['certificate']['holds']} | {n_links} | {kmax:.4g} | {kmean:.4g} | {d['certificate']['max_real_eig']:.4f} |\n"
        events = load_step_events(d)
        res = simulate(built[g][2], t_end, H, record_names(d), start=equilibrium_start(d), events=events)
        runs[g] = avg_metrics(res, d, events, t_end)
        out[g] = dict(links=n_links, kmax=kmax, kmean=kmean, rows=runs[g], v_avg=res["V_avg"], t=res["t"])
    report.add(table + "\n")
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for g in ("hard", "soft"):
        ax.plot(out[g]["t"], out[g]["v_avg"], lw=1, label=g)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V_avg [V]")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title(f"{grid}: average voltage under the load steps, hard vs soft graph")
    fig.tight_layout()
    name = f"{grid}-hard-vs-soft.png"
    fig.savefig(report.out / name, dpi=DPI)
    plt.close(fig)
    report.figure(name, f"{grid}: average voltage, hard vs soft")
    report.add(avg_table(runs))
    ratio = (out["hard"]["kmax"] / out["soft"]["kmax"]) if out["soft"]["kmax"] > 0 else math.inf
    claim = soft_gains_lower(out["hard"], out["soft"])
    out["claim_holds"] = claim
    report.add(
        f"\nPaper's claim: soft-graph gains lower than hard (max 1268 vs 270, mean 826 vs 117). Here max abs(k) hard / soft = {ratio:.3g}, "
        f"mean {out['hard']['kmean']:.4g} vs {out['soft']['kmean']:.4g}: "
        + ("the claim holds in our designs (both max and mean at least 10 % lower).\n" if claim
           else "**the claim does not hold in our designs** (soft max and mean abs(k) not both at least 10 % lower than hard).\n")
    )
    for g in ("hard", "soft"):
        out[g].pop("v_avg")
        out[g].pop("t")
    return out


def experiment_droop(report, fmu, design, grid, t_end):
    """Droop baseline vs the paper's controller under the same load steps."""
    events = load_step_events(design)
    start = equilibrium_start(design)
    res_d = simulate(fmu, t_end, H, record_names(design), start=start, events=events)
    start_droop = dict(start)
    start_droop["control.mode"] = control_mode("droop")
    start_droop["layers.distributed"] = False  # droop's secondary restoration from 1 s, as the paper
    ev_droop = [Event(1.0, {"layers.distributed": True}, "droop secondary on")] + events
    res_r = simulate(fmu, t_end, H, record_names(design), start=start_droop, events=ev_droop)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(res_d["t"], res_d["V_avg"], lw=1, label="dissipativity (paper's controller)")
    ax.plot(res_r["t"], res_r["V_avg"], lw=1, label="droop + secondary average-voltage restoration")
    for e in ev_droop:
        ax.axvline(e.t, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V_avg [V]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{grid}: average voltage, dissipativity vs droop")
    fig.tight_layout()
    name = f"{grid}-droop.png"
    fig.savefig(report.out / name, dpi=DPI)
    plt.close(fig)
    rows = {"dissipativity": avg_metrics(res_d, design, events, t_end), "droop": avg_metrics(res_r, design, ev_droop, t_end)}
    # compare the transient of each load step (phases after the load events)
    step_labels = [e.label for e in events]
    def peaks(rws):
        return [max(r["overshoot"], r["undershoot"]) for r in rws if any(r["phase"].startswith(lbl) for lbl in step_labels)]
    pd, pr = peaks(rows["dissipativity"]), peaks(rows["droop"])
    claim = all(a < b for a, b in zip(pd, pr))
    report.add(f"### {grid}: comparison with droop control\n")
    report.add(
        "Droop law (FMU `control.mode = droop`, model docs of `fmu/src/model/mod.rs`): V*_i = V_nom − d_i I_ti + δ, "
        "d_i = ((v_nominal − v_min)/2)/I_rated,i (equal per-unit droop), inner voltage PI with the design's gains, "
        "secondary average-voltage restoration δ' = k_avg (V_nom − mean V_i), k_avg = 5 1/s; the standard hierarchical "
        "scheme reviewed by Dragičević et al., IEEE Trans. Power Electron. 31(7), 2016. The paper cites Guo et al. 2018 "
        "for its droop gains; we did not re-tune them. Both runs start at the design's equilibrium; droop's restoration "
        "is switched on at 1 s as in the paper.\n\n"
    )
    report.figure(name, f"{grid}: average voltage, dissipativity vs droop")
    report.add(avg_table(rows))
    report.add(
        f"\nLargest excursion of V_avg from V_r after each load step (% of V_r): dissipativity {', '.join(f'{x:.3f}' for x in pd)}; "
        f"droop {', '.join(f'{x:.3f}' for x in pr)}. Paper's claim (droop has larger peaks at every load change): "
        + ("**holds** in our model.\n" if claim else "**does not hold** in our model.\n")
    )
    return dict(rows=rows, peaks_dissipativity=pd, peaks_droop=pr, claim_holds=bool(claim))


def experiment_beyond_rating(report, fmu, design, grid, t_end):
    """+3 A per DG and R_L halved: beyond rating."""
    events = load_step_events(design, added_current=3.0, y_factor=2.0)
    start = equilibrium_start(design)
    start["layers.secondary"] = True
    res = simulate(fmu, t_end, H, record_names(design), start=start, events=events)
    name = f"{grid}-beyond-rating.png"
    title = f"{grid}: load steps beyond rating (+3 A per DG, R_L halved), secondary on"
    plot_run(res, design, events, report.out / name, title)
    rows = phase_metrics(res, design, events, t_end)
    report.add(f"### {title}\n")
    report.add(
        "**Ideal converters (`limits.enabled = false`).** Beyond rating the simulated converters simply deliver "
        "more than rated current (the loading column), so voltages and sharing are still restored. The same "
        "sequence with the converters' voltage and current limits is in the section on converter limits below.\n\n"
    )
    report.figure(name, title)
    report.add(metrics_table(rows))
    return rows


def experiment_links(report, grid, weights, out, t_end):
    """Links vs performance: sweep the certified mode's link weight on the soft graph."""
    points = []
    designs = []
    for w in weights:
        fmu_path, d = build(grid, "certified", "soft", out, extra=("--link-weight", w), tag=f"{grid}-links-{w:g}")
        fmu = Fmu(fmu_path)
        events = load_step_events(d)
        res = simulate(fmu, t_end, H, record_names(d), start=equilibrium_start(d), events=events)
        fmu.close()
        ids = ids_of(d)
        m = res["t"] >= 2.0
        V = np.stack([res[f"{i}.V"][m] for i in ids])
        verr = float(np.mean(np.abs(V - np.array(d["equilibrium"]["v_ref"])[:, None])))
        serr = float(np.mean(res["I_pu_spread"][m]))
        n_links, kmax, kmean = gains_summary(d)
        points.append(dict(weight=w, links=n_links, v_err=verr, spread=serr, kmax=kmax, holds=d["certificate"]["holds"]))
        designs.append(d)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
    xs = [p["links"] for p in points]
    a1.plot(xs, [p["v_err"] for p in points], "o-")
    a2.plot(xs, [p["spread"] for p in points], "o-")
    a1.set_xlabel("directed links")
    a2.set_xlabel("directed links")
    a1.set_ylabel("mean abs(V − V_r) over t ≥ 2 s [V]")
    a2.set_ylabel("mean per-unit spread over t ≥ 2 s")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.suptitle(f"{grid}: links vs performance (certified mode, soft graph, link-weight sweep)", fontsize=9)
    fig.tight_layout()
    name = f"{grid}-links-performance.png"
    fig.savefig(out / name, dpi=DPI)
    plt.close(fig)
    name2 = f"{grid}-links-topologies.png"
    plot_topologies(designs, [f"w = {p['weight']:g}: {p['links']} links" for p in points], out / name2)
    report.add(f"## {grid}: links vs performance (paper Fig. 1)\n")
    report.figure(name, "average voltage error and sharing error vs number of links")
    report.figure(name2, "the topologies of the sweep")
    t = "| link weight | directed links | max abs(k) [V] | certificate holds | mean abs(V − V_r) [V] | mean spread [pu] |\n|---|---|---|---|---|---|\n"
    for p in points:
        t += f"| {p['weight']:g} | {p['links']} | {p['kmax']:.4g} | {p['holds']} | {p['v_err']:.3e} | {p['spread']:.3e} |\n"
    report.add(t)
    return points


def summary_text(summary):
    """Key numbers up front."""
    lines = ["## Summary\n"]
    for grid, s in summary.items():
        if grid in ("links", "envelope", "sharing"):
            continue
        sec_end = max(r["spread_end"] for r in s["secondary"])
        pap_end = max(r["spread_end"] for r in s["paper"])
        peak = max(r["peak_dev"] for r in s["paper"][1:])
        lines.append(
            f"- {grid}: load steps within rating: max abs(V − V_r) {peak:.3f} V; per-unit spread at phase ends "
            f"up to {pap_end:.2e} with the paper's controller, {sec_end:.2e} with the secondary layer "
            f"({'< 1e-3 everywhere' if sec_end < 1e-3 else 'NOT < 1e-3 everywhere'}). "
            f"Soft-graph gains lower than hard: {s['topology']['claim_holds']}. "
            f"Droop peaks larger than dissipativity at every step: {s['droop']['claim_holds']}. "
            f"Disturbance std of V − V_r: {s['disturbance']['std']:.3f} V."
        )
        if "limits" in s:
            lines.append(limits.summary_line(grid, s["limits"]))
    for grid, env in summary.get("envelope", {}).items():
        scen = [k for k in env if k != "price"]
        for c in envelope.CONTROLLERS:
            lost = [k for k in scen if env[k][c]["ended_at"] is not None
                    or any(math.isinf(x) or x > 0.5 for x in envelope.in_envelope_recoveries(k, env[k][c]))]
            lines.append(f"- {grid}, load envelope, {c}: " + (f"loses the band or discards in {', '.join(lost)}"
                         if lost else "stable, back in the band within 0.5 s of every change inside the envelope"))
        p = env["price"]
        lines.append(f"- {grid}, price of robustness: nominal γ_v {p['nominal']['gamma_v']:.3g} → "
                     f"{p['envelope']['gamma_v']:.3g}; largest over/undershoot on the paper's load changes "
                     f"{p['nominal']['overshoot']:.3f} % → {p['envelope']['overshoot']:.3f} %.")
    if "links" in summary:
        pts = summary["links"]
        lines.append("- paper-4dg links sweep: " + "; ".join(
            f"{p['links']} links → mean abs(V−V_r) {p['v_err']:.3e} V, spread {p['spread']:.3e}" for p in pts))
    for case, r in summary.get("sharing", {}).items():
        if case in ("lost_link", "delay_sweep"):
            continue
        d, a = r["designed"], r["all"]
        brk = lambda x: "stable to 400 ms" if x is None else f"breaks at {1e3 * x:.0f} ms"  # noqa: E731
        lines.append(f"- {case}, shipped sharing network: {d['links']} links (all candidates: {a['links']}), settles in "
                     f"{d['settling']:.2f} s ({a['settling']:.2f} s), certified τ_max {1e3 * d['tau_max']:.0f} ms, "
                     f"simulated {brk(d['breaks'])} ({brk(a['breaks'])} with all candidates).")
    if "lost_link" in summary.get("sharing", {}):
        ll = summary["sharing"]["lost_link"]
        lines.append(f"- lost links {', '.join('–'.join(x) for x in ll['lost'])} during a load step: per-unit spread "
                     f"{ll['spread_end']:.1e} at the end.")
    return "\n".join(lines) + "\n\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(ROOT / "experiments" / "out"))
    parser.add_argument("--md", default=str(ROOT / "EXPERIMENTS.md"))
    parser.add_argument("--mode", default="certified", help="designer mode for the main designs")
    parser.add_argument("--quick", action="store_true", help="shorter runs, 4-DG grid only (smoke test)")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_end = 4.5 if args.quick else 10.0
    report = Report(out)
    started = time.time()
    summary = {}

    def log(msg):
        print(f"[{time.time() - started:6.1f} s] {msg}", flush=True)

    grids = ["paper-4dg"] if args.quick else ["paper-4dg", "paper-10dg"]
    for grid in grids:
        log(f"{grid}: designs and FMUs")
        built = {}
        for g in ("hard", "soft"):
            fmu_path, design = build(grid, args.mode, g, out)
            built[g] = (fmu_path, design, Fmu(fmu_path))
        _, design, fmu = built["hard"]
        s = summary[grid] = {}
        report.add(f"## {grid}\n")
        report.add(design_text(design) + secondary_text(design))
        log(f"{grid}: layer activation")
        _, s["activation"] = experiment_activation(report, fmu, design, grid, t_end, varied=False)
        _, s["activation_varied"] = experiment_activation(report, fmu, design, grid, t_end, varied=True)
        log(f"{grid}: load changes")
        report.add("Load changes within rating: +1 A per DG at 2 s, Y_L × 1/0.9 at 4 s, restored at 8 s "
                   "(loading columns: per-unit current at the end of each phase).\n\n")
        _, s["paper"] = experiment_load_changes(report, fmu, design, grid, t_end)
        _, s["secondary"] = experiment_load_changes(report, fmu, design, grid, t_end, secondary=True)
        ends = [r["spread_end"] for r in s["secondary"]]
        report.add(f"\nWith the secondary layer the per-unit spread at the end of every phase is at most {max(ends):.2e} "
                   f"({'< 1e-3 in every phase' if max(ends) < 1e-3 else '**not below 1e-3 in every phase**'}).\n")
        if grid == "paper-4dg" or not args.quick:
            log(f"{grid}: beyond rating")
            s["beyond_rating"] = experiment_beyond_rating(report, fmu, design, grid, t_end)
        log(f"{grid}: hard vs soft")
        s["topology"] = experiment_topology(report, grid, built, t_end)
        log(f"{grid}: disturbances")
        s["disturbance"] = experiment_disturbance(report, fmu, design, grid, t_end)
        log(f"{grid}: droop")
        s["droop"] = experiment_droop(report, fmu, design, grid, t_end)
        log(f"{grid}: converter limits")
        text, s["limits"] = limits.run_section(fmu, design, grid, out, plt, DPI, report.relative, quick=args.quick)
        report.add(text)
        for g in built.values():
            g[2].close()
    summary["envelope"] = {}
    for grid in grids:
        summary["envelope"][grid] = envelope.run(report, out, grid, H, log, build, load_step_events, phase_metrics)
    log("links vs performance")
    weights = [0.1, 0.01, 3e-3, 1e-3, 1e-4, 0.0] if not args.quick else [0.1, 0.0]
    summary["links"] = experiment_links(report, "paper-4dg", weights, out, t_end)
    log("the sharing network")
    text, summary["sharing"] = sharing.run_section(out, plt, DPI, report.relative, log, quick=args.quick)
    report.add(text)

    for f in out.glob("*.fmu"):
        f.unlink()  # rebuilt on every run; the design files stay as the record
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    header = (
        "# Experiments\n\n"
        "Regenerate everything (designs, FMUs, figures, this file) with\n\n"
        "    cargo build --release && .venv/bin/python experiments/run.py\n\n"
        f"(figures in experiments/out/, numbers also in experiments/out/summary.json). Every run drives the FMU "
        f"built by `dcmg synthesize` + `dcmg secondary` + `dcmg package` with fmpy, call by call, at h = {H:g} s. "
        "Metrics per phase (between input events): max abs(V_i − V_ri) over DGs, settling = last time any DG is "
        "outside the 1 % band of V_ri, measured from the phase start ('not settled' if still outside at its end), "
        "overshoot / undershoot = largest excursion above / below V_ri in %, per-unit spread = max − min of "
        "I_ti/I_rated,i. Numbers are as they came out; nothing was tuned to the result.\n\n"
        f"Run time: {time.time() - started:.0f} s.\n\n"
        "**Secondary sharing layer.** `dcmg secondary` (designer/src/sharing, docs/sharing.md) designs the "
        "communication network with the layer: from the candidate links, a minimal graph without avoidable bridges, "
        "links added by algebraic connectivity per cost until the loop is certified over the design's load box "
        "(D-scaled Riccati inequality, Cholesky-checked), certified again with any one link lost, and the exchange "
        "sampled every 10 ms is proved stable for every delay up to τ_max ≥ 10 ms (exact lifted model, jitter cells). "
        "Its gains (k, k_p) are the smallest on a quarter-decade grid that settle the per-unit sharing within 1 s. "
        "The sections per grid below run the paper's controller (consensus links co-designed) with that layer on "
        "top; the section *The sharing network (designed)* runs the controller `dcmg synthesize` ships.\n\n"
        + summary_text(summary)
    )
    pathlib.Path(args.md).write_text(header + "\n".join(report.parts))
    log(f"wrote {args.md}")


if __name__ == "__main__":
    main()
