"""Reproduce the paper's simulation section (Sec. VI) through the FMUs, with figures and numbers.

    .venv/bin/python experiments/run.py [--out experiments/out] [--quick]

Every run goes through the packaged FMU with fmpy (FMU2Slave, call by call); designs come
from `dcmg synthesize` and FMUs from `dcmg package`, so what is shown is what users get.
Writes PNG figures to --out and the tables to EXPERIMENTS.md at the repository root.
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
from fmusim import Event, Fmu, enum_value, simulate  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
DCMG = ROOT / "target" / "release" / "dcmg"
H = 1e-3  # communication step (s); exact ZOH stepping makes results independent of it


def dcmg(*args):
    result = subprocess.run([str(DCMG), *map(str, args)], capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"dcmg {' '.join(map(str, args))}: {result.stderr.strip()}")
    return result


def build(grid: str, mode: str, graph: str, out: pathlib.Path, extra=()) -> tuple[pathlib.Path, dict]:
    """Synthesise a design and package it; returns (fmu path, design)."""
    tag = f"{grid}-{mode}-{graph}" + "".join(f"-{a}" for a in extra if not str(a).startswith("--"))
    design = out / f"{tag}.design.json"
    fmu = out / f"{tag}.fmu"
    dcmg("synthesize", ROOT / "examples" / f"{grid}.json", "--mode", mode, "--graph", graph, *extra, "-o", design)
    dcmg("package", design, "-o", fmu)
    return fmu, json.loads(design.read_text())


# ---------------------------------------------------------------- scenario helpers


def ids_of(design):
    return [d["id"] for d in design["microgrid"]["dgs"]]


def record_names(design):
    ids = ids_of(design)
    return (
        [f"{i}.V" for i in ids]
        + [f"{i}.I_pu" for i in ids]
        + [f"{i}.u" for i in ids]
        + ["V_avg", "I_pu_spread"]
    )


def base_loads(design):
    """Design loads as input values: {name: value}."""
    out = {}
    for d in design["microgrid"]["dgs"]:
        r = d["load"]["r"]
        out[f"{d['id']}.load.Y"] = 0.0 if r is None else 1.0 / r
        out[f"{d['id']}.load.I"] = d["load"]["i"]
    return out


def load_step_events(design, added_current=1.0, y_factor=1.0 / 0.9):
    """The paper's load-change sequence: +Ī at 2 s, Y_L up at 4 s, Y_L restored at 8 s."""
    base = base_loads(design)
    ids = ids_of(design)
    plus_i = {f"{i}.load.I": base[f"{i}.load.I"] + added_current for i in ids}
    more_y = {f"{i}.load.Y": base[f"{i}.load.Y"] * y_factor for i in ids}
    back_y = {f"{i}.load.Y": base[f"{i}.load.Y"] for i in ids}
    return [
        Event(2.0, plus_i, f"+{added_current:g} A per DG"),
        Event(4.0, more_y, f"Y_L x{y_factor:.3g}"),
        Event(8.0, back_y, "Y_L restored"),
    ]


def equilibrium_start(design):
    """Start values that put the FMU at the design's equilibrium."""
    eq = design["equilibrium"]
    start = {}
    for k, d in enumerate(design["microgrid"]["dgs"]):
        start[f"{d['id']}.V0"] = eq["v_ref"][k]
        start[f"{d['id']}.I_t0"] = eq["i_t"][k]
    for k, line in enumerate(design["microgrid"]["lines"]):
        start[f"{line['id']}.I0"] = eq["i_line"][k]
    return start


def phase_metrics(res, design, events, t_end):
    """Per phase between events: peak |V - V_r|, settling (1 % band), overshoot, spread, loading."""
    ids = ids_of(design)
    v_ref = np.array(design["equilibrium"]["v_ref"])
    t = res["t"]
    V = np.stack([res[f"{i}.V"] for i in ids])
    Ipu = np.stack([res[f"{i}.I_pu"] for i in ids])
    bounds = [0.0] + [e.t for e in events] + [t_end]
    labels = ["start"] + [e.label for e in events]
    rows = []
    for (t0, t1), label in zip(zip(bounds[:-1], bounds[1:]), labels):
        m = (t >= t0) & (t <= t1)
        dev = np.abs(V[:, m] - v_ref[:, None])
        outside = dev > 0.01 * v_ref[:, None]
        if outside.any():
            last = np.max(np.where(outside.any(axis=0))[0])
            settle = t[m][last] - t0 if last < m.sum() - 1 else math.inf
        else:
            settle = 0.0
        over = np.max((V[:, m] - v_ref[:, None]) / v_ref[:, None]) * 100
        under = np.max((v_ref[:, None] - V[:, m]) / v_ref[:, None]) * 100
        rows.append(
            dict(
                phase=f"{label} [{t0:g}, {t1:g}) s",
                peak_dev=float(dev.max()),
                settle=float(settle),
                overshoot=float(max(over, 0.0)),
                undershoot=float(max(under, 0.0)),
                spread_end=float(res["I_pu_spread"][m][-1]),
                loading=float(Ipu[:, m][:, -1].mean()),
                loading_max=float(Ipu[:, m][:, -1].max()),
            )
        )
    return rows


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
    fig.savefig(path, dpi=110)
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

    def figure(self, name, caption):
        rel = (self.out / name).relative_to(ROOT)
        self.parts.append(f"![{caption}]({rel})\n\n*{caption}*\n")


def gains_summary(design):
    k = np.array(design["distributed"]["k"])
    nz = np.abs(k[k != 0])
    return len(design["distributed"]["links"]), (nz.max() if nz.size else 0.0), (nz.mean() if nz.size else 0.0)


def experiment_activation(report, fmu, design, grid, t_end, varied):
    ids = ids_of(design)
    off = {"layers.steady_state": False, "layers.local": False, "layers.distributed": False}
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
        start["control.mode"] = enum_value(fmu, "control.mode", mode)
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
    fig.savefig(report.out / name, dpi=110)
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


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(ROOT / "experiments" / "out"))
    parser.add_argument("--md", default=str(ROOT / "EXPERIMENTS.md"))
    parser.add_argument("--mode", default="certified", help="designer mode for the main designs")
    parser.add_argument("--quick", action="store_true", help="shorter runs (for smoke tests)")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_end = 4.0 if args.quick else 10.0
    report = Report(out)
    started = time.time()
    summary = {}

    for grid in ["paper-4dg", "paper-10dg"]:
        print(f"[{time.time() - started:6.1f} s] {grid}: designs and FMUs", flush=True)
        fmu_path, design = build(grid, args.mode, "hard", out)
        fmu = Fmu(fmu_path)
        report.add(f"## {grid}\n")
        print(f"[{time.time() - started:6.1f} s] {grid}: layer activation", flush=True)
        experiment_activation(report, fmu, design, grid, t_end, varied=False)
        experiment_activation(report, fmu, design, grid, t_end, varied=True)
        print(f"[{time.time() - started:6.1f} s] {grid}: load changes", flush=True)
        _, rows_paper = experiment_load_changes(report, fmu, design, grid, t_end)
        _, rows_sec = experiment_load_changes(report, fmu, design, grid, t_end, secondary=True)
        summary[grid] = dict(paper=rows_paper, secondary=rows_sec)
        print(f"[{time.time() - started:6.1f} s] {grid}: disturbances", flush=True)
        summary[grid]["disturbance"] = experiment_disturbance(report, fmu, design, grid, t_end)
        fmu.close()

    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    header = (
        "# Experiments\n\n"
        "Regenerate with `.venv/bin/python experiments/run.py` (figures in experiments/out/). "
        f"Every run drives the packaged FMU with fmpy at h = {H:g} s.\n\n"
    )
    pathlib.Path(args.md).write_text(header + "\n".join(report.parts))
    print(f"[{time.time() - started:6.1f} s] wrote {args.md}", flush=True)


if __name__ == "__main__":
    main()
