"""REPORT.md and its figures, from a campaign's dataset alone (campaign.store).

Per design recipe and N: the fraction of microgrids that were designed (`dcmg synthesize`
wrote a design), certified (the design's `certificate.holds`), confirmed (the independent
re-check, campaign.recheck, agrees with the file's numbers and every bound holds), robust
(envelope designs: `robust.holds` and the box re-check confirms; with the share certified
over the whole load envelope, the smallest certified fraction and γ_env), and simulated cleanly
(every scenario ran, no fmi2Discard). γ (`certificate.gamma`, the certified bound to the
performance output) and design time (synthesize + secondary wall time on the worker) vs N.
Per mode and scenario variant: distributions of the worst |V − V_r| and of the settling
time (EXPERIMENTS.md's definitions, campaign.scenarios). When the rows record them: the
designed sharing networks per design and N (`sec_*` columns: links per DG, the share
with every single-link loss certified, the smallest and median delay margin τ_max), and
for runs with the converters' limits on how often a converter limits. Every failure is
listed with its seed and a command that reproduces it (`failures`); commands and paths in
the report are relative to the repository root.

The report never fails on failed rows: a figure with no usable value (every row failed,
or no positive value for a log scale) is not drawn and the report says so in its place.
Figures are drawn on matplotlib `Figure`s (Agg canvas), without pyplot, so writing a
report changes no global matplotlib state.

May use: campaign.store, campaign.spec, numpy, matplotlib (not pyplot).
"""

from __future__ import annotations

import math
import os
import pathlib
from typing import Any

import numpy as np

from . import store
from .dcmgbin import REPO
from .spec import Spec

DPI = 80


def _f(x: Any) -> float:
    return math.nan if x is None else float(x)


def _fmt(x: float, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if math.isinf(x):
        return "not settled" if x > 0 else "-inf"
    return f"{x:.{digits}g}"


def _from_root(path: pathlib.Path | None) -> str:
    """`path` relative to the repository root (commands in the report run from there)."""
    return "SPEC" if path is None else os.path.relpath(path, REPO)


def one_command(spec: Spec, row: dict[str, Any]) -> str:
    """`campaign one` for this row's key (reproduces any failure of the row)."""
    src = _from_root(spec.source)
    return f".venv/bin/python -m campaign one {src} --dgs {row['n_dgs']} --seed {row['seed']} --mode {row['mode']}"


# stages of the design task: their failures are the design's, listed once per microgrid and
# design; `secondary` fails only the rows whose mode uses the layer (campaign.tasks) and is
# listed with the design through its `secondary_error`
DESIGN_STAGES = ("dcmg", "generate", "synthesize", "recheck", "package")


def design_failures(row: dict[str, Any]) -> list[tuple[str, str]]:
    """(what failed, the dcmg command that reproduces it) for a row's design; [] if none.
    The commands exit non-zero on the failure they reproduce."""
    out = []
    rep = row.get("reproduce") or ""
    if row.get("status") == "error" and row.get("stage") in DESIGN_STAGES:
        if "no `synthesize --envelope` option" in (row.get("error") or ""):
            return [(row["error"], "dcmg synthesize --help | grep -q -- --envelope")]
        cmd = rep if row["stage"] != "package" else rep + " && dcmg secondary d.json -o d2.json && dcmg package d2.json -o g.fmu"
        return [(f"{row['stage']}: {row.get('error')}", cmd)]
    if row.get("cert_holds") is False:
        out.append(("certificate does not hold (dcmg)", rep))
    if row.get("cert_holds") and row.get("recheck_confirms") is False:
        out.append((f"independent re-check does not confirm the certificate: {row.get('recheck_notes')}", ""))
    elif row.get("recheck_agrees") is False:
        out.append((f"independent re-check disagrees with the file's numbers: {row.get('recheck_notes')}", ""))
    if row.get("robust_present") and not row.get("box_confirms"):
        out.append(("robust certificate not confirmed over its box: "
                    f"robust.holds = {row.get('robust_holds')}, {row.get('recheck_notes')}", ""))
    if row.get("secondary_error") or (row.get("status") == "error" and row.get("stage") == "secondary"):
        out.append((f"dcmg secondary: {row.get('secondary_error') or row.get('error')}",
                     rep.replace(" -o d.json", " --allow-uncertified -o d.json") + " && dcmg secondary d.json -o d2.json"))
    elif row.get("secondary_holds") is False:
        out.append(("secondary layer's certificate does not hold", ""))
    return out


def run_failures(row: dict[str, Any], variants: list[str]) -> list[str]:
    """What failed in a row's simulations (errors, discards); [] if nothing."""
    out = []
    if row.get("status") == "error" and row.get("stage") not in (*DESIGN_STAGES, "secondary"):
        out.append(f"{row.get('stage')}: {row.get('error')}")
    bad = [v for v in variants if (row.get(f"{v}_discards") or 0) > 0]
    if bad:
        out.append(f"fmi2Discard (diverged step) in {', '.join(bad)}")
    return out


def failures(spec: Spec, row: dict[str, Any]) -> list[str]:
    """Every failure of one row, as text (used by `campaign one` for its exit code)."""
    return [w for w, _ in design_failures(row)] + run_failures(row, variants(spec))


def variants(spec: Spec) -> list[str]:
    return [v.prefix for sc in spec.scenarios for v in sc.variants()]


def limited_variants(spec: Spec) -> list[str]:
    """The runs with the converters' limits on."""
    return [v.prefix for sc in spec.scenarios for v in sc.variants() if v.limits]


def _fraction(rows: list[dict[str, Any]], test) -> float:
    return sum(1 for r in rows if test(r)) / len(rows) if rows else math.nan


def _by(rows, *cols):
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault(tuple(r[c] for c in cols), []).append(r)
    return groups


def _designed(r):
    return r.get("cert_holds") is not None


def _certified(r):
    return bool(r.get("cert_holds"))


def _confirmed(r):
    return bool(r.get("recheck_confirms"))


def _robust(r):
    return bool(r.get("box_confirms"))


def _figure(size):
    """A matplotlib Figure drawn by the Agg canvas, without pyplot (no global backend or
    figure registry is touched)."""
    from matplotlib.figure import Figure

    return Figure(figsize=size)


def _save(fig, path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata={"Software": None})


def _usable(values, log: bool) -> list[float]:
    """The finite values (and > 0 on a log scale) among `values`."""
    return [float(x) for x in values if x is not None and np.isfinite(x) and (x > 0 or not log)]


def _plot_fractions(design_rows, sizes, path) -> str | None:
    """The fractions figure; None if drawn, else why not."""
    if not design_rows:
        return "no design rows"
    fig = _figure((7.5, 3.6))
    ax = fig.subplots()
    for design, rows in sorted(_by(design_rows, "design").items()):
        by_n = _by(rows, "n_dgs")
        ns = [n for n in sizes if (n,) in by_n]
        for label, test, style in (("designed", _designed, ":"), ("certified", _certified, "--"),
                                   ("confirmed", _confirmed, "-"), ("robust", _robust, "-.")):
            if label == "robust" and not any(r.get("robust_present") for r in rows):
                continue
            ax.plot(ns, [_fraction(by_n[(n,)], test) for n in ns], style, marker="o", label=f"{design[0]}: {label}")
    ax.set_xlabel("N (DGs)")
    ax.set_ylabel("fraction of microgrids")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    _save(fig, path)
    return None


def _quartiles(values):
    v = np.array([x for x in values if x is not None and np.isfinite(x)])
    if v.size == 0:
        return math.nan, math.nan, math.nan
    return tuple(float(q) for q in np.percentile(v, [25, 50, 75]))


def _plot_vs_n(design_rows, sizes, path, series, ylabel, log=True) -> str | None:
    """Median and quartiles of each series vs N; None if drawn, else why not (no row has a
    finite value of any series — positive, on the log scale)."""
    if not any(_usable([fn(r) for r in design_rows], log) for _, fn in series):
        return f"no row has a finite{' positive' if log else ''} value of {' or '.join(label for label, _ in series)}"
    fig = _figure((7.5, 3.4))
    ax = fig.subplots()
    for design, rows in sorted(_by(design_rows, "design").items()):
        by_n = _by(rows, "n_dgs")
        for label, fn in series:
            ns = [n for n in sizes if (n,) in by_n and _usable([fn(r) for r in by_n[(n,)]], log)]
            if not ns:
                continue
            q = [_quartiles(_usable([fn(r) for r in by_n[(n,)]], log)) for n in ns]
            med = [x[1] for x in q]
            line, = ax.plot(ns, med, marker="o", label=f"{design[0]}: {label} (median, quartiles)")
            ax.fill_between(ns, [x[0] for x in q], [x[2] for x in q], color=line.get_color(), alpha=0.2)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("N (DGs)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    _save(fig, path)
    return None


def _plot_distributions(rows, modes, vnames, metric, ylabel, path, log=False) -> str | None:
    """Box plots per run and mode; None if drawn, else why not (no run has a finite value —
    positive, on the log scale)."""
    if not any(_usable([r.get(f"{v}_{metric}") for r in rows], log) for v in vnames):
        return f"no run has a finite{' positive' if log else ''} `{metric}`"
    fig = _figure((3.2 * len(vnames), 3.4))
    axes = fig.subplots(1, len(vnames), squeeze=False)
    for ax, v in zip(axes[0], vnames):
        data, labels = [], []
        for m in modes:
            vals = _usable([r.get(f"{v}_{metric}") for r in rows if r["mode"] == m], log)
            if vals:
                data.append(vals)
                labels.append(m)
        if data:
            ax.boxplot(data, tick_labels=labels, showfliers=True)
            if log:
                ax.set_yscale("log")
        ax.set_title(v, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    _save(fig, path)
    return None


def _wall_time(spec: Spec, rows: list[dict[str, Any]]) -> str:
    """The campaign's wall time: the sum over its runs (runner's runs.jsonl), and the worker
    time its rows took (the sum of their design and row tasks)."""
    from .runner import read_runs

    def seconds(x: Any) -> float:
        v = _f(x)
        return 0.0 if math.isnan(v) else v

    design_s = sum({(r["seed"], r["n_dgs"], r["design"]): seconds(r.get("time_design_task_s"))
                    for r in rows}.values())
    worker_h = (design_s + sum(seconds(r.get("time_task_s")) for r in rows)) / 3600
    runs = read_runs(spec.output)
    if not runs:
        return (f"Worker time of the rows: {worker_h:.2f} worker-hours (designs once per microgrid and design, "
                "plus the row tasks); the wall time of the runs was not recorded (no runs.jsonl).\n")
    wall_h = sum(float(r.get("seconds", 0.0)) for r in runs) / 3600
    workers = sorted({int(r.get("workers", 0)) for r in runs})
    where = sorted({str(r.get("scheduler", "?")) for r in runs})
    return (f"Wall time: **{wall_h:.2f} h** over {len(runs)} run{'s' if len(runs) != 1 else ''} "
            f"({', '.join(where)}, {'/'.join(map(str, workers))} worker process{'es' if workers != [1] else ''}; "
            "runs.jsonl in the dataset), "
            f"for {worker_h:.2f} worker-hours of tasks (designs once per microgrid and design, plus the row "
            "tasks).\n")


def stale_path(spec: Spec) -> pathlib.Path:
    """`<spec>.stale.md` beside the spec: written by hand when the code has changed what the
    dataset measured (a fixed failure, a new design step) and the campaign is not yet
    re-run; deleted when it is. The report quotes it at its top."""
    return pathlib.Path(spec.source).with_suffix(".stale.md")


def notes_path(spec: Spec) -> pathlib.Path:
    """`<spec>.notes.md` beside the spec: what the dataset's numbers mean, written by hand
    from looking into its runs (what a table alone cannot say). The report quotes it below
    the dataset line."""
    return pathlib.Path(spec.source).with_suffix(".notes.md")


def stale_note(spec: Spec) -> str | None:
    """The text of `stale_path(spec)`, or None when the dataset is current."""
    p = stale_path(spec)
    return p.read_text().strip() if p.is_file() else None


def write(spec: Spec, md_path: pathlib.Path | None = None, figures: pathlib.Path | None = None) -> pathlib.Path:
    """Write the report of `spec` (default: spec.report, figures in a `figures` folder
    beside it); returns the Markdown file's path."""
    md_path = pathlib.Path(md_path or spec.report or (spec.output / "REPORT.md"))
    figures = pathlib.Path(figures or md_path.parent / "figures")
    figures.mkdir(parents=True, exist_ok=True)
    _, table = store.read_folder(spec.output, spec.fingerprint(), store.schema(spec))
    if table is None:
        raise store.StoreError(f"{spec.output}: no rows yet; run the campaign first")
    rows = sorted(table.to_pylist(), key=lambda r: (r["n_dgs"], r["seed"], r["mode"]))
    modes = [m.name for m in spec.modes if any(r["mode"] == m.name for r in rows)]
    vnames = variants(spec)
    limited = limited_variants(spec)
    sizes = sorted({r["n_dgs"] for r in rows})
    # one row per (microgrid, design): that of the first mode of the spec using the design
    order = {m: i for i, m in enumerate(modes)}
    design_rows = list({(r["seed"], r["n_dgs"], r["design"]): r
                        for r in sorted(rows, key=lambda r: -order[r["mode"]])}.values())
    design_rows.sort(key=lambda r: (r["n_dgs"], r["seed"], r["design"]))
    real_design_rows = [r for r in design_rows if "no `synthesize --envelope` option" not in (r.get("error") or "")]
    rel = os.path.relpath(figures, md_path.parent)
    src = _from_root(spec.source)
    out_rel = _from_root(spec.output)
    name = spec.name
    fig = {k: f"{name}-{k}.png" for k in ("fractions", "gamma", "time", "deviation", "settling", "spread")}
    # why a figure was not drawn (no usable value: e.g. every row failed), by key
    skipped = {k: why for k, why in (
        ("fractions", _plot_fractions(real_design_rows, sizes, figures / fig["fractions"])),
        ("gamma", _plot_vs_n(real_design_rows, sizes, figures / fig["gamma"],
                             [("γ certified", lambda r: _f(r.get("cert_gamma")) if r.get("cert_holds") else math.nan),
                              ("H∞ re-checked", lambda r: _f(r.get("recheck_hinf_performance")))],
                             "γ, ‖G‖∞ to V errors")),
        ("time", _plot_vs_n(real_design_rows, sizes, figures / fig["time"],
                            [("synthesize", lambda r: _f(r.get("time_synthesize_s"))),
                             ("secondary", lambda r: _f(r.get("time_secondary_s")))], "wall time on a worker [s]")),
        ("deviation", _plot_distributions(rows, modes, vnames, "worst_dev_v", "worst |V − V_r| [V]",
                                          figures / fig["deviation"], log=True)),
        ("settling", _plot_distributions(rows, modes, vnames, "settling_s", "settling (1 % band) [s], settled runs",
                                         figures / fig["settling"])),
        ("spread", _plot_distributions(rows, modes, vnames, "spread_end", "per-unit spread at phase ends",
                                       figures / fig["spread"], log=True)),
    ) if why is not None}
    for key in skipped:
        (figures / fig[key]).unlink(missing_ok=True)  # no stale figure of an earlier report

    def figure(key: str, caption: str) -> str:
        if key in skipped:
            return f"*{caption}: not plotted — {skipped[key]}.*\n"
        return f"![{caption}]({rel}/{fig[key]})\n\n*{caption}.*\n"

    versions = sorted({r.get("dcmg_version") or "?" for r in rows})
    L: list[str] = [f"# dcmg validation campaign `{name}`\n"]
    if spec.provisional:
        L.append("> **Provisional.** A small campaign on small N (the envelope design, the nominal-only design "
                 "and droop). The default campaign (`campaign/default.toml`, ≥ 300 microgrids up to N = 30) "
                 "replaces this report when it is run.\n")
    stale = stale_note(spec)
    if stale:
        L.append("> **Stale.** " + " ".join(stale.split()) + "\n")
    L.append(f"Regenerate this file and its figures from the dataset: `.venv/bin/python -m campaign report {src}`; "
             f"compute missing rows and regenerate: `.venv/bin/python -m campaign run {src}`.\n")
    L.append(f"Dataset `{out_rel}`: {len(rows)} rows, {len({(r['seed'], r['n_dgs']) for r in rows})} microgrids "
             f"(`dcmg generate --dgs N --seed S --radius {spec.radius:g} --spread {spec.spread:g}`: random geometric "
             f"graph, ±{spec.spread * 100:g} % parameters), N ∈ {{{', '.join(map(str, sizes))}}}, modes "
             f"{', '.join(modes)}; {', '.join(versions)}; fingerprint `{spec.fingerprint()}`.\n")
    L.append(_wall_time(spec, rows))
    if notes_path(spec).is_file():
        L.append("> **Reading it.** " + " ".join(notes_path(spec).read_text().split()) + "\n")
    L.append(
        "Definitions. *designed*: `dcmg synthesize` wrote a design (run with `--allow-uncertified`, so an "
        "uncertified design is still simulated); *certified*: its `certificate.holds`; *confirmed*: the independent "
        "numpy re-check (campaign/recheck.py: spectral abscissa and H∞ norms by the Hamiltonian level-set "
        "iteration, rebuilt from the design file) agrees with the file to 1e-6 (α) / 1e-5 (H∞) and every bound "
        "γ ≥ ‖G‖∞ holds; *robust*: `robust.holds` and α < 0, ‖G‖∞ ≤ robust.gamma at the box points; *whole envelope*: "
        "the robust certificate covers the whole load envelope (`robust.fraction` = 1; where it cannot, the "
        "designer certifies a shrunk box around the nominal loads), *smallest envelope fraction* the least "
        "such fraction among the designs, *γ_env* `robust.gamma`, the L2 gain certified over the certified "
        "box (γ: the nominal point's). Scenario "
        "metrics after the first event, as in EXPERIMENTS.md: worst |V_i − V_ri| over DGs and phases, settling = "
        "last time any DG is outside the 1 % band of V_ri after an event (the longest over events; *not settled* "
        "if still outside at the next event), spread = max − min of I_ti/I_rated,i at phase ends. Modes: "
        + "; ".join(f"`{m.name}` = design `{m.design}`, control.mode {m.control}"
                    + ("" if m.secondary_applies else " (layers.secondary does not apply)") for m in spec.modes)
        + ". Scenarios: " + "; ".join(_describe(sc) for sc in spec.scenarios) + ". " + _converters(limited) + "\n")

    L.append("## Synthesis and certificates vs N\n")
    L.append("| design | N | microgrids | designed | certified | confirmed | robust | whole envelope | smallest envelope fraction | median γ_env | median γ | median synthesize [s] | median secondary [s] |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (design, n), rs in sorted(_by(real_design_rows, "design", "n_dgs").items(), key=lambda kv: (kv[0][0], kv[0][1])):
        robust = _fraction(rs, _robust) if any(r.get("robust_present") for r in rs) else math.nan
        fractions = [_f(r.get("robust_fraction")) for r in rs if r.get("robust_holds")]
        whole = _fraction(rs, lambda r: bool(r.get("robust_holds")) and _f(r.get("robust_fraction")) >= 1.0)
        L.append(f"| {design} | {n} | {len(rs)} | {_fraction(rs, _designed):.0%} | {_fraction(rs, _certified):.0%} | "
                 f"{_fraction(rs, _confirmed):.0%} | {_fmt(robust) if math.isnan(robust) else f'{robust:.0%}'} | "
                 f"{f'{whole:.0%}' if fractions else '—'} | {_fmt(min(fractions)) if fractions else '—'} | "
                 f"{_fmt(_quartiles([_f(r.get('robust_gamma')) for r in rs if r.get('robust_holds')])[1]) if fractions else '—'} | "
                 f"{_fmt(_quartiles([_f(r.get('cert_gamma')) for r in rs if r.get('cert_holds')])[1])} | "
                 f"{_fmt(_quartiles([_f(r.get('time_synthesize_s')) for r in rs])[1])} | "
                 f"{_fmt(_quartiles([_f(r.get('time_secondary_s')) for r in rs])[1])} |")
    L.append("")
    L.extend(_network_table(real_design_rows))
    for key, caption in (("fractions", "Designed, certified, confirmed (and robust) fractions vs N"),
                         ("gamma", "Certified γ and re-checked H∞ norm to the voltage errors vs N"),
                         ("time", "Design time vs N (wall time of `dcmg synthesize` and `dcmg secondary` on a worker)")):
        L.append(figure(key, caption))

    L.append("## Simulations through the FMU\n")
    L.append("| mode | run | runs | worst abs(V − V_r) median / 90 % / max [V] | settling median [s] | not settled | spread at phase ends median / max [pu] | discards |")
    L.append("|---|---|---|---|---|---|---|---|")
    for m in modes:
        mrows = [r for r in rows if r["mode"] == m]
        for v in vnames:
            dev = [r.get(f"{v}_worst_dev_v") for r in mrows if r.get(f"{v}_worst_dev_v") is not None]
            dev = [x for x in dev if np.isfinite(x)]
            dis = sum(int(r.get(f"{v}_discards") or 0) for r in mrows)
            if not dev and not dis:
                continue  # never ran (not applicable, or every row failed before it)
            st = [r.get(f"{v}_settling_s") for r in mrows if r.get(f"{v}_settling_s") is not None]
            st = [x for x in st if not math.isnan(x)]
            sp = [x for x in (r.get(f"{v}_spread_end") for r in mrows) if x is not None and np.isfinite(x)]
            finite_st = [x for x in st if np.isfinite(x)]
            worst = (f"{_fmt(float(np.median(dev)))} / {_fmt(float(np.percentile(dev, 90)))} / {_fmt(max(dev))}"
                     if dev else "— / — / —")
            L.append(f"| {m} | {v} | {len(dev)} | {worst} | {_fmt(float(np.median(finite_st))) if finite_st else '—'} | "
                     f"{sum(1 for x in st if math.isinf(x))} of {len(st)} | "
                     f"{_fmt(float(np.median(sp))) if sp else '—'} / {_fmt(max(sp)) if sp else '—'} | {dis} |")
    L.append("")
    L.extend(_limits_table(rows, modes, limited))
    L.extend(_release_table(rows, modes, spec))
    for key, caption in (("deviation", "Worst voltage deviation per mode and run (log scale)"),
                         ("settling", "Settling time per mode and run (runs that settled)"),
                         ("spread", "Per-unit current spread at phase ends per mode and run (log scale)")):
        L.append(figure(key, caption))

    L.append("## Failures\n")
    unsupported = [r for r in design_rows if "no `synthesize --envelope` option" in (r.get("error") or "")]
    listed = 0
    lines = []
    for r in real_design_rows:
        for what, cmd in design_failures(r):
            listed += 1
            cmd = cmd or one_command(spec, r)
            lines.append(f"| {r['seed']} | {r['n_dgs']} | design `{r['design']}` | {_cell(what)} | `{cmd}` |")
    for r in rows:
        for what in run_failures(r, vnames):
            listed += 1
            lines.append(f"| {r['seed']} | {r['n_dgs']} | mode `{r['mode']}` | {_cell(what)} | `{one_command(spec, r)}` |")
    if unsupported:
        L.append(f"Not run: {len(unsupported)} envelope designs — {unsupported[0]['error']} "
                 "(reproduce: `dcmg synthesize --help | grep -q -- --envelope` exits 1).\n")
    if lines:
        L.append(f"{listed} failures. Each command reproduces its failure (it exits non-zero); `dcmg` is the "
                 "binary the campaign used (`DCMG`, or target/release/dcmg). Design failures are listed once "
                 "per microgrid and design, whichever modes use it.\n")
        L.append("| seed | N | where | what failed | reproduce |")
        L.append("|---|---|---|---|---|")
        L.extend(lines)
    else:
        L.append("None.")
    L.append("")
    md_path.write_text("\n".join(L) + "\n")
    return md_path


def _converters(limited: list[str]) -> str:
    """The sentence on the converter model of the runs."""
    ideal = ("converters (`limits.enabled = false`, the paper's model and the one the certificates are about: "
             "a design that diverges there shows as a discard, not hidden in a converter's limit cycle)")
    if not limited:
        return f"Every run is on ideal {ideal}; EXPERIMENTS.md shows the converter limits."
    return (f"Runs {', '.join(f'`{v}`' for v in limited)} have the converters' limits on (`limits.enabled = true`: "
            "u ∈ [0, v_in], |I_t| ≤ i_max); *limited* = the share of the communication points after the first "
            "event at which at least one DG's `limit` output is non-zero, *most limited* = the most DGs limited "
            f"at one point. Every other run is on ideal {ideal}.")


def _network_table(design_rows: list[dict[str, Any]]) -> list[str]:
    """Per design and N, the designed sharing networks (`sec_*` columns), when any design
    records one: median links per DG, the share whose every single-link loss is certified
    (of those that record `n_minus_1`), the smallest and median certified delay margin."""
    with_net = [r for r in design_rows if r.get("sec_links") is not None]
    if not with_net:
        return []
    out = ["### The sharing network (secondary layer)\n",
           "Links chosen by `dcmg secondary` / `dcmg synthesize` (DESIGN-FORMAT.md `secondary`): *links / N* the "
           "undirected links per DG, *N−1 certified* the share of designs whose certificate holds with any one link "
           "lost (of the designs that record `n_minus_1`), *τ_max* the certified delay margin of the sampled, "
           "delayed exchange (`secondary.delay.tau_max_s`).\n",
           "| design | N | networks | median links / N | median candidates | N−1 certified | τ_max min / median [ms] | certificate holds |",
           "|---|---|---|---|---|---|---|---|"]
    for (design, n), rs in sorted(_by(with_net, "design", "n_dgs").items()):
        n1 = [r for r in rs if r.get("sec_n_minus_1") is not None]
        tau = [1e3 * r["sec_tau_max_s"] for r in rs if r.get("sec_tau_max_s") is not None]
        cand = [r["sec_candidates"] for r in rs if r.get("sec_candidates") is not None]
        n1_share = f"{_fraction(n1, lambda r: bool(r['sec_n_minus_1'])):.0%}" if n1 else "—"
        out.append(f"| {design} | {n} | {len(rs)} | {_fmt(float(np.median([r['sec_links'] / n for r in rs])))} | "
                   f"{_fmt(float(np.median(cand))) if cand else '—'} | "
                   f"{n1_share} | "
                   f"{f'{_fmt(min(tau))} / {_fmt(float(np.median(tau)))}' if tau else '—'} | "
                   f"{_fraction(rs, lambda r: bool(r.get('secondary_holds'))):.0%} |")
    out.append("")
    return out


def _limits_table(rows: list[dict[str, Any]], modes: list[str], limited: list[str]) -> list[str]:
    """Per mode and run with the converters' limits on: how often a converter limits."""
    if not limited:
        return []
    out = ["### Converter limits\n",
           "| mode | run | runs | limited median / max | runs that limited | most limited (max) | discards |",
           "|---|---|---|---|---|---|---|"]
    for m in modes:
        mrows = [r for r in rows if r["mode"] == m]
        for v in limited:
            frac = [r[f"{v}_limited_fraction"] for r in mrows if r.get(f"{v}_limited_fraction") is not None]
            most = [r[f"{v}_limited_max"] for r in mrows if r.get(f"{v}_limited_max") is not None]
            dis = sum(int(r.get(f"{v}_discards") or 0) for r in mrows)
            if not frac and not dis:
                continue
            out.append(f"| {m} | {v} | {len(frac)} | "
                       f"{f'{_fmt(float(np.median(frac)))} / {_fmt(max(frac))}' if frac else '—'} | "
                       f"{sum(1 for x in frac if x > 0)} of {len(frac)} | {max(most) if most else '—'} | {dis} |")
    out.append("")
    return out


def _release_table(rows: list[dict[str, Any]], modes: list[str], spec: Spec) -> list[str]:
    """Per `release` scenario, mode and N: the release deviation with the limits on against
    the ideal converters' in the same row, and against the least any controller reaches
    (`release_bound_v`)."""
    from experiments.release_bound import RELEASE_RATIO  # issue 22's target, as in EXPERIMENTS.md

    out = []
    for sc in (s for s in spec.scenarios if s.kind == "release"):
        pairs = [(v.prefix, v.prefix + "_lim") for v in sc.variants() if not v.limits
                 and any(w.prefix == v.prefix + "_lim" for w in sc.variants())]
        if not pairs:
            continue
        out += [f"### The release (`{sc.name}`)\n",
                f"The largest abs(V − V_r) from the release at {sc.times[2]:g} s to {sc.t_end:g} s, limits on "
                f"against the ideal converters of the same row (*ratio*), and the least that any controller of these "
                f"converters reaches from the limited run's state at the release (*bound*: experiments/release_bound.py, "
                f"a linear programme over every u ∈ [0, v_in] with abs(I_t) ≤ i_max, 10 ms window); issue 22 asks for a "
                f"ratio ≤ {RELEASE_RATIO:g} and the band within 0.1 s. *Ruled out*: rows whose bound is above "
                f"{RELEASE_RATIO:g} × the ideal converters' deviation, where no controller reaches the target.\n",
                "| mode | run | N | rows | ratio median / max | bound / ideal min / max | ours / bound median / max | "
                "back in band max [ms] | ruled out | worst ratio (seed) |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for m in modes:
            for ideal, lim in pairs:
                mrows = [r for r in rows if r["mode"] == m and r.get(f"{ideal}_release_dev_v") is not None
                         and r.get(f"{lim}_release_dev_v") is not None]
                for n, rs in sorted(_by(mrows, "n_dgs").items()):
                    ratio = [r[f"{lim}_release_dev_v"] / r[f"{ideal}_release_dev_v"] for r in rs]
                    bounded = [r for r in rs if r.get(f"{lim}_release_bound_v") is not None]
                    bound = [r[f"{lim}_release_bound_v"] / r[f"{ideal}_release_dev_v"] for r in bounded]
                    ours = [r[f"{lim}_release_dev_v"] / r[f"{lim}_release_bound_v"] for r in bounded]
                    band = [r[f"{lim}_release_band_s"] for r in rs if r.get(f"{lim}_release_band_s") is not None]
                    worst = rs[int(np.argmax(ratio))]
                    out.append(
                        f"| {m} | {lim} | {n[0]} | {len(rs)} | {_fmt(float(np.median(ratio)))} / {_fmt(max(ratio))} | "
                        + (f"{_fmt(min(bound))} / {_fmt(max(bound))} | {_fmt(float(np.median(ours)))} / {_fmt(max(ours))} | "
                           if bound else "— | — | ")
                        + f"{_fmt(max(band) * 1e3) if band else '—'} | "
                        f"{sum(1 for b in bound if b > RELEASE_RATIO)} of {len(bound)} | {_fmt(max(ratio))} ({worst['seed']}) |")
        out.append("")
    return out


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _describe(sc) -> str:
    on = "with and without" if len(sc.secondary) == 2 else ("with" if sc.secondary[0] else "without")
    lim = {(False,): "", (True,): ", with the converters' limits on"}.get(
        sc.limits, ", with and without the converters' limits (`…_lim`)")
    if sc.kind == "release":
        t1, t2, t3 = sc.times
        return (f"`{sc.name}` — +{sc.added_current:g} A per DG at {t1:g} s, Y_L × {sc.y_factor:.4g} at {t2:g} s, "
                f"both restored at {t3:g} s (the release), until {sc.t_end:g} s"
                + (f", step {sc.step:g} s" if sc.step else "") + f", {on} the secondary layer{lim}")
    if sc.kind == "load_steps":
        t1, t2, t3 = sc.times
        return (f"`{sc.name}` — +{sc.added_current:g} A per DG at {t1:g} s, Y_L × {sc.y_factor:.4g} at {t2:g} s, "
                f"restored at {t3:g} s, until {sc.t_end:g} s, {on} the secondary layer (`{sc.name}_sec`){lim}")
    return (f"`{sc.name}` — every DG's Y_L and P_L walk inside its envelope (FORMAT.md's default: Y_L from 0 to "
            f"I_rated/v_min, P_L from 0 to p_rated), a move of σ = {sc.step_fraction:g} × width every {sc.hold:g} s "
            f"from {sc.first:g} s to {sc.t_end:g} s, {on} the secondary layer (a nominal-only design assumes "
            f"P_L = 0, paper Eq. (6); an envelope design is certified for the whole box){lim}")
