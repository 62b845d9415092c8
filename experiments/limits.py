"""Converter limits through the FMU: every scenario run twice, `limits.enabled` true and
false (ideal converters), side by side.

Scenarios (`scenarios(design, quick)`; times compressed with `quick`):
* start-up from 0 V at nominal load (`init.steady_state = false` where the FMU has it):
  the inrush is held at i_max, then the layers take over;
* beyond rating, the paper's sequence with the secondary layer on: +3 A per DG, then R_L
  halved, then R_L restored (+3 A stays, within rating);
* a near short circuit: DG2's Y_L × 20 for 100 ms;
* droop (`control.mode = 2`, restoration on) through the beyond-rating sequence.

Checked at every communication point of the limited runs (`limit_checks`): 0 ≤ u_i ≤ v_in,
|I_ti| ≤ i_max (1 % tolerance in transients: where the bus voltage is out of the range in
which u ∈ [0, v_in] can hold the limit — below −R_t i_max for +i_max, above v_in + R_t i_max
for −i_max, e.g. the overshoot when a short circuit is released — the current passes the
limit until the converter's current loop, τ_c = 0.5 ms, pulls it back), and `<DG>.limit`
agrees with the trajectory (2: |I_t| at i_max within 1e-6, or beyond it within the
tolerance; 1: u at 0 or v_in; 0: u strictly inside [0, v_in] and |I_t| < i_max). After each overload ends (`recovery`): the
time until every V_i is back in [v_min, v_max] for good, and the overshoot above the
phase's final voltage, to be ≤ 0.5 s and ≤ 1.5 × the ideal converters' overshoot for the
same load change (plus 0.01 % of V_nominal, below which both are numerical noise).

The ideal converters are not always a reachable yardstick: they can sink any current and
apply any voltage, so a fault that they ride through locally (DG2 delivering ten times
its rating through a near short) leaves a different state behind than on limited
converters, which feed the fault through the lines. For overloads after which the loads
are the design's nominal ones (the near short; integrators' equilibrium 0, secondary
layer off), `windup_free` also runs the *windup-free reference*: the limited FMU started
at the limited run's physical state at the end of the overload (V_i, I_ti, line currents)
with every integrator at its equilibrium, i.e. the best any anti-windup could leave
behind. Its overshoot is what the physics of that state gives; an overshoot ≤ 1.5 × the
larger of the two references is recorded as `no_windup`.

The release after the beyond-rating sequence of issue 22 (`release_recovery`): +3 A per DG
at 0.5 s, Y_L × 2 at 1.5 s, both restored at 3.0 s, from the steady state, h = 1e-4: the
largest |V − V_r| in the 2 s after the release, limits on (the designed anti-windup,
fmu/src/model/limits.rs (L6)) against the ideal converters, the time until every voltage is
back in [v_min, v_max] for good, and the *saturation floor*: the limited FMU with every
`<DG>.T_aw` at 1e-5 s, whose converters apply u = 0 from the first step after the release
until their currents have fallen to the new loads, the least voltage a buck converter can
apply, while ideal converters apply tens of volts below 0. When every DG is
current-limited during the overload, the largest deviation is the overload's own sag at
the release (the loads demand more than Σ i_max; V is continuous, so the window [3 s, 5 s]
starts with it). No controller leaves less sag: averaged over the overload's 1.5 s the
plant is the resistive network, mean V = G⁻¹ (mean I_t − Ī) with G = diag(Y_L) + B R_l⁻¹ Bᵀ
an M-matrix, so G⁻¹ ≥ 0 element-wise and every mean V_i is largest with every I_t at i_max,
where the limited run sits (up to the O(C ΔV / 1.5 s) boundary terms). Whether *any*
controller could do better after the release is not left to that floor controller:
`release_bound` (experiments/release_bound.py) solves
the linear programme of the least peak over every admissible u ∈ [0, v_in] with
|I_t| ≤ i_max from the limited run's state at the release (ZI loads; skipped with constant
power), and the ratio target is compared with that bound.

Used by experiments/run.py (section "Converter limits") and tests/python/test_experiments.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from design_inputs import base_loads, equilibrium_start, ids_of
from fmusim import Event, simulate
from phases import release_events
from release_bound import RELEASE_RATIO, after_release, bound_of_run, limits_of, state_names

H = 1e-3
RECOVERY_S = 0.5
OVERSHOOT_RATIO = 1.5
OVERSHOOT_FLOOR = 1e-4  # of v_nominal
LIMIT_TOL = 0.01
# the release recovery (issue 22): its step, its targets, the floor's tracking time
RELEASE_H = 1e-4
BAND_RETURN_S = 0.1
FLOOR_T_AW = 1e-5


@dataclasses.dataclass
class Scenario:
    key: str
    title: str
    t_end: float
    events: list
    start: dict
    # (t_start, t_end) of each overload: the recovery is measured from its end
    overloads: list
    # the time window the figure shows (s)
    window: tuple
    # the loads after each overload are the nominal ones and the integrators' equilibrium
    # is 0 (paper's control mode, secondary layer off): the windup-free reference applies
    windup_free: bool = False


def record(design):
    ids = ids_of(design)
    return ([f"{i}.{q}" for i in ids for q in ("V", "I_t", "I_pu", "u", "limit")]
            + [f"{line['id']}.I" for line in design["microgrid"]["lines"]] + ["V_avg"])


def from_given_start(fmu, start):
    """Start from V0, I_t0, I0 (not from the steady state, where the FMU offers that)."""
    start = dict(start)
    if "init.steady_state" in fmu.vars:
        start["init.steady_state"] = False
    return start


def beyond_rating_events(design, t_plus, t_y, t_back):
    base = base_loads(design)
    ids = ids_of(design)
    return [
        Event(t_plus, {f"{i}.load.I": base[f"{i}.load.I"] + 3.0 for i in ids}, "+3 A per DG"),
        Event(t_y, {f"{i}.load.Y": 2.0 * base[f"{i}.load.Y"] for i in ids}, "R_L halved"),
        Event(t_back, {f"{i}.load.Y": base[f"{i}.load.Y"] for i in ids}, "R_L restored"),
    ]


def scenarios(fmu, design, quick=False):
    """The four scenarios; `quick` compresses the load schedule (for the tests)."""
    base = base_loads(design)
    dg2 = ids_of(design)[1]
    eq = equilibrium_start(design)
    if quick:
        t_plus, t_y, t_back, t_end = 0.5, 1.0, 2.0, 3.0
    else:
        t_plus, t_y, t_back, t_end = 2.0, 4.0, 8.0, 10.0
    beyond = beyond_rating_events(design, t_plus, t_y, t_back)
    t_short = 0.5
    short = [
        Event(t_short, {f"{dg2}.load.Y": 20.0 * base[f"{dg2}.load.Y"]}, f"{dg2} Y_L x 20"),
        Event(t_short + 0.1, {f"{dg2}.load.Y": base[f"{dg2}.load.Y"]}, f"{dg2} Y_L restored"),
    ]
    around = (t_y - 0.3, t_back + 0.7)
    return [
        Scenario("start-up", "start-up from 0 V at nominal load", 1.0, [],
                 from_given_start(fmu, {}), [], (0.0, 0.25)),
        Scenario("beyond-rating", "beyond rating (+3 A per DG, then R_L halved), secondary on",
                 t_end, beyond, from_given_start(fmu, {**eq, "layers.secondary": True}),
                 [(t_y, t_back)], around),
        Scenario("short-circuit", f"near short circuit ({dg2} Y_L x 20 for 100 ms)", 1.5, short,
                 from_given_start(fmu, eq), [(t_short, t_short + 0.1)], (0.45, 0.9), windup_free=True),
        Scenario("droop", "droop (restoration on) through the beyond-rating sequence", t_end,
                 beyond, from_given_start(fmu, {**eq, "control.mode": 2}), [(t_y, t_back)], around),
    ]


def run_pair(fmu, design, sc):
    """The scenario with the limits on and off."""
    out = {}
    for on in (True, False):
        start = {**sc.start, "limits.enabled": on}
        out[on] = simulate(fmu, sc.t_end, H, record(design), start=start, events=sc.events)
    return out


def release_recovery(fmu, design, h=RELEASE_H):
    """The issue-22 release (module doc): for the ideal converters, the limited ones and
    the saturation floor, the largest |V − V_r| in [3 s, 5 s], the time after 3 s until
    every V is back in [v_min, v_max] for good, the sag at the release; and for the floor
    the share of steps between the release and the peak with u = 0 on every converter."""
    m = design["microgrid"]
    ids = ids_of(design)
    events = release_events(design, (0.5, 1.5, 3.0), 3.0, 2.0)
    v_ref = np.array(design["equilibrium"]["v_ref"])[:, None]
    runs = {"ideal": {"limits.enabled": False}, "limited": {"limits.enabled": True}}
    if f"{ids[0]}.T_aw" in fmu.vars:
        runs["floor"] = {"limits.enabled": True, **{f"{i}.T_aw": FLOOR_T_AW for i in ids}}
    out = {}
    for key, start in runs.items():
        res = simulate(fmu, 5.0, h, state_names(design) + [f"{i}.u" for i in ids], start=start, events=events)
        if key == "limited":
            # the least peak any controller of these converters reaches from the release
            # state (experiments/release_bound.py); linear for ZI loads only, else None
            bound = bound_of_run(design, res, 3.0, *limits_of(fmu, design))
        t = res["t"]
        V = np.stack([res[f"{i}.V"] for i in ids])
        U = np.stack([res[f"{i}.u"] for i in ids])
        a = after_release(t, V, v_ref[:, 0], 3.0, 5.0, m["v_min"], m["v_max"], h)
        between = a["window"] & (t <= t[a["window"]][a["k_peak"]])
        out[key] = dict(
            max_dev=a["max_dev"], t_peak=a["t_peak"], back_in_band=a["back_in_band"],
            sag=float(np.abs(V[:, _index_at(res, 3.0)] - v_ref[:, 0]).max()),
            u_zero_share=float((U[:, between] == 0.0).all(axis=0).mean()) if between.any() else None,
        )
    ideal = out["ideal"]["max_dev"]
    out["ratio"] = out["limited"]["max_dev"] / ideal
    out["ratio_ok"] = out["ratio"] <= RELEASE_RATIO
    out["band_ok"] = out["limited"]["back_in_band"] <= BAND_RETURN_S
    if "floor" in out:
        out["floor_ratio"] = out["floor"]["max_dev"] / ideal
        out["over_floor"] = out["limited"]["max_dev"] / out["floor"]["max_dev"]
    if bound is not None:
        out["bound"] = bound
        out["bound_ratio"] = out["bound"]["bound"] / ideal
        out["over_bound"] = out["limited"]["max_dev"] / out["bound"]["bound"]
    return out


def release_text(grid, rel):
    """The release recovery's table and its reading."""
    s = (f"**The release (issue 22).** +3 A per DG at 0.5 s, Y_L × 2 at 1.5 s, both restored at 3.0 s, "
         f"from the steady state, h = {RELEASE_H:g} s: the largest abs(V − V_r) in the 2 s after the release "
         f"and the time until every voltage is back in [v_min, v_max] for good.\n\n"
         "| run | max abs(V − V_r) after the release [V] | × ideal | back in band [ms] | sag at the release [V] |\n"
         "|---|---|---|---|---|\n")
    names = {"ideal": "ideal converters", "limited": "limits on (designed anti-windup)",
             "floor": f"saturation floor (T_aw = {FLOOR_T_AW:g} s)"}
    for key in ("ideal", "limited", "floor"):
        if key in rel:
            r = rel[key]
            s += (f"| {names[key]} | {r['max_dev']:.3f} | {r['max_dev'] / rel['ideal']['max_dev']:.3f} | "
                  f"{r['back_in_band'] * 1e3:.1f} | {r['sag']:.3f} |\n")
    if "bound" in rel:
        b = rel["bound"]
        s += (f"| least any controller can reach (linear programme, {b['window'] * 1e3:g} ms window) | "
              f"{b['bound']:.3f} | {rel['bound_ratio']:.3f} | — | {rel['limited']['sag']:.3f} |\n")
    s += "\n"
    if "bound" in rel:
        b = rel["bound"]
        s += (f"The last row is experiments/release_bound.py: from the limited run's state at the release, the least "
              f"peak abs(V − V_r) over the first {b['window'] * 1e3:g} ms that any input u ∈ [0, v_in] with "
              f"abs(I_t) ≤ i_max reaches (u held over {b['dt'] * 1e6:g} µs: {b['coarse']:.4f} V; over "
              f"{b['dt'] * 5e5:g} µs: {b['fine']:.4f} V), whatever the controller. "
              + (f"Its peak is the release instant itself: the sag the overload leaves, which no input after "
                 f"the release changes. " if b["t_peak"] == 0.0 else
                 f"Its optimum applies u = 0 on every converter in {b['u_zero_share']:.0%} of the steps up to "
                 f"its peak ({b['t_peak'] * 1e3:.1f} ms after the release"
                 f"{'' if b['peak_inside'] else '; **the peak is at the end of the window**'}). ")
              + f"Ours is {rel['over_bound']:.3f} × it. ")
        s += (f"{RELEASE_RATIO} × the ideal converters' is "
              + ("not ruled out by this bound.\n\n" if rel["bound_ratio"] <= RELEASE_RATIO else
                 f"**beyond reach of any controller of these converters** ({rel['bound_ratio']:.3f} × at best).\n\n"))
    if "floor" in rel:
        f = rel["floor"]
        share = "—" if f["u_zero_share"] is None else f"{f['u_zero_share']:.0%}"
        s += (f"{grid}: limits on {rel['over_floor']:.3f} × the saturation floor; "
              + ("on the floor too the peak is the release instant. " if f["t_peak"] == 0.0 else
                 f"on the floor every converter applies u = 0 in {share} of the steps from the release to the "
                 f"peak ({f['t_peak'] * 1e3:.1f} ms after it). ")
              + f"Limits on: {rel['ratio']:.3f} × the ideal converters' "
              f"({'within' if rel['ratio_ok'] else '**beyond**'} {RELEASE_RATIO} ×); "
              f"back in band {'within' if rel['band_ok'] else '**NOT within**'} {BAND_RETURN_S * 1e3:.0f} ms.\n\n")
    return s


def limit_checks(res, fmu, design):
    """The done-when checks at every communication point (the limited run)."""
    ids = ids_of(design)
    v_in, i_max = limits_of(fmu, design)
    U = np.stack([res[f"{i}.u"] for i in ids])[:, 1:]
    I = np.stack([res[f"{i}.I_t"] for i in ids])[:, 1:]
    C = np.stack([res[f"{i}.limit"] for i in ids])[:, 1:]
    vi, im = v_in[:, None], i_max[:, None]
    at_current = (np.abs(I) >= im * (1 - 1e-6)) & (np.abs(I) <= im * (1 + LIMIT_TOL))
    at_voltage = (U == 0.0) | (U == vi)
    inside = (U > 0) & (U < vi) & (np.abs(I) < im)
    wrong = ((C == 2) & ~at_current) | ((C == 1) & ~at_voltage) | ((C == 0) & ~inside) | (C < 0) | (C > 2)
    return dict(
        u_min=float(U.min()),
        u_max_over_v_in=float((U / vi).max()),
        i_max_ratio=float((np.abs(I) / im).max()),
        u_ok=bool((U >= 0).all() and (U <= vi).all()),
        i_ok=bool((np.abs(I) <= im * (1 + LIMIT_TOL)).all()),
        codes_ok=not bool(wrong.any()),
        n_wrong=int(wrong.sum()),
        current_limited=[ids[k] for k in range(len(ids)) if (C[k] == 2).any()],
        voltage_saturated=[ids[k] for k in range(len(ids)) if (C[k] == 1).any()],
    )


def recovery(res, design, t0, t1):
    """After an overload [t0, t1): time until every V is in [v_min, v_max] for good, the
    overshoot above the next phase's final voltages (V), the deepest sag during it (V)
    and the per-unit loading of every DG at its end."""
    m_grid = design["microgrid"]
    ids = ids_of(design)
    t = res["t"]
    V = np.stack([res[f"{i}.V"] for i in ids])
    after = t >= t1
    # the phase after the overload ends at the next load change or the end of the run
    t_next = t[-1]
    Va = V[:, after]
    out_band = ((Va < m_grid["v_min"]) | (Va > m_grid["v_max"])).any(axis=0)
    back = 0.0 if not out_band.any() else float(t[after][np.max(np.where(out_band)[0])] - t1 + H)
    m_end = (t > t_next - 0.05)
    final = V[:, m_end].mean(axis=1)
    m_over = after & (t <= min(t1 + 1.0, t_next))
    overshoot = float(max(0.0, (V[:, m_over] - final[:, None]).max()))
    during = (t >= t0) & (t < t1)
    sag = float((np.array(design["equilibrium"]["v_ref"])[:, None] - V[:, during]).max())
    k_end = np.max(np.where(during)[0])
    loading = {i: float(res[f"{i}.I_pu"][k_end]) for i in ids}
    v_min_during = float(V[:, during].min())
    # the sharing's recovery: per-unit spread 1 s after the overload (or at the run's end)
    k_1s = min(np.searchsorted(t, t1 + 1.0), len(t) - 1)
    ipu = np.array([res[f"{i}.I_pu"][k_1s] for i in ids])
    return dict(back_in_band=back, overshoot=overshoot, sag=sag, v_min=v_min_during, loading=loading,
                spread_1s=float(ipu.max() - ipu.min()), t_spread=float(t[k_1s] - t1))


def _index_at(res, t):
    """The index of the communication point of `res` nearest to time t."""
    return int(np.argmin(np.abs(res["t"] - t)))


def windup_free(fmu, design, sc, res, t1):
    """The windup-free reference after an overload ending at t1 (module doc): the limited
    FMU from the physical state of `res` at t1 with the integrators at their equilibrium (0)
    and the nominal loads, until the scenario's end. Returns its overshoot above its final
    voltages (V)."""
    m = design["microgrid"]
    k = _index_at(res, t1)
    start = from_given_start(fmu, {f"{i}.{q}0": res[f"{i}.{q}"][k] for i in ids_of(design) for q in ("V", "I_t")})
    start.update({f"{line['id']}.I0": res[f"{line['id']}.I"][k] for line in m["lines"]})
    start.update(base_loads(design))
    later = [Event(e.t - t1, e.values, e.label) for e in sc.events if e.t > t1 + 1e-9]
    ref = simulate(fmu, sc.t_end - t1, H, record(design), start={**start, "limits.enabled": True}, events=later)
    V = np.stack([ref[f"{i}.V"] for i in ids_of(design)])
    final = V[:, ref["t"] > ref["t"][-1] - 0.05].mean(axis=1)
    return float(max(0.0, (V - final[:, None]).max()))


def line_energy(res, design, t):
    """Energy in the lines' inductances at time t (J)."""
    k = _index_at(res, t)
    return float(sum(0.5 * line["l"] * res[f"{line['id']}.I"][k] ** 2 for line in design["microgrid"]["lines"]))


def start_up_metrics(res, design):
    ids = ids_of(design)
    v_ref = np.array(design["equilibrium"]["v_ref"])
    t = res["t"]
    V = np.stack([res[f"{i}.V"] for i in ids])
    I = np.stack([res[f"{i}.I_pu"] for i in ids])
    outside = (np.abs(V - v_ref[:, None]) > 0.01 * v_ref[:, None]).any(axis=0)
    settle = float(t[np.max(np.where(outside)[0])] + H) if outside.any() else 0.0
    if outside[-1]:
        settle = math.inf
    return dict(
        settle=settle,
        overshoot=float(max(0.0, ((V - v_ref[:, None]) / v_ref[:, None]).max() * 100)),
        peak_ipu=float(np.abs(I).max()),
        peak_u=float(max(res[f"{i}.u"].max() for i in ids)),
    )


def evaluate(fmu, design, sc, runs):
    """Every number of a scenario, limits on and off."""
    out = dict(key=sc.key, title=sc.title, checks=limit_checks(runs[True], fmu, design),
               checks_ideal=limit_checks(runs[False], fmu, design))
    if sc.key == "start-up":
        out["start"] = {on: start_up_metrics(runs[on], design) for on in (True, False)}
    out["overloads"] = []
    for t0, t1 in sc.overloads:
        rec = {on: recovery(runs[on], design, t0, t1) for on in (True, False)}
        floor = OVERSHOOT_FLOOR * design["microgrid"]["v_nominal"]
        rec["back_ok"] = rec[True]["back_in_band"] <= RECOVERY_S
        rec["overshoot_ok"] = rec[True]["overshoot"] <= OVERSHOOT_RATIO * rec[False]["overshoot"] + floor
        rec["window"] = (t0, t1)
        rec["line_energy"] = {on: line_energy(runs[on], design, t1) for on in (True, False)}
        yardstick = rec[False]["overshoot"]
        if sc.windup_free:
            rec["windup_free"] = windup_free(fmu, design, sc, runs[True], t1)
            yardstick = max(yardstick, rec["windup_free"])
        rec["no_windup"] = rec[True]["overshoot"] <= OVERSHOOT_RATIO * yardstick + floor
        out["overloads"].append(rec)
    return out


# ------------------------------------------------------------------ report


def plot(runs, fmu, design, sc, path, plt, dpi):
    ids = ids_of(design)
    _, i_max = limits_of(fmu, design)
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    t0, t1 = sc.window
    lim = runs[True]
    m = (lim["t"] >= t0) & (lim["t"] <= t1)
    # the axes fit the limited run; the ideal converters' excursions may leave them
    for ax, q, f in ((axes[0], "V", None), (axes[1], "I_t", i_max), (axes[2], "u", None)):
        vals = np.concatenate([lim[f"{i}.{q}"][m] / (f[k] if f is not None else 1.0)
                               for k, i in enumerate(ids)])
        lo, hi = vals.min(), vals.max()
        pad = 0.08 * (hi - lo) + 1e-9
        ax.set_ylim(lo - pad, hi + pad)
    for on, ls, lw, alpha in ((False, "--", 0.8, 0.45), (True, "-", 1.1, 1.0)):
        r = runs[on]
        mm = (r["t"] >= t0) & (r["t"] <= t1)
        for k, i in enumerate(ids):
            c = colors[k % len(colors)]
            lab = f"{i}" if on else None
            kw = dict(color=c, lw=lw, alpha=alpha)
            axes[0].plot(r["t"][mm], r[f"{i}.V"][mm], ls, label=lab, **kw)
            axes[1].plot(r["t"][mm], r[f"{i}.I_t"][mm] / i_max[k], ls, **kw)
            axes[2].plot(r["t"][mm], r[f"{i}.u"][mm], ls, **kw)
    axes[1].axhline(1.0, color="k", lw=0.6)
    axes[1].axhline(-1.0, color="k", lw=0.6)
    for e in sc.events:
        if t0 <= e.t <= t1:
            for ax in axes:
                ax.axvline(e.t, color="grey", ls=":", lw=0.8)
    axes[0].set_ylabel("V_i [V]")
    axes[1].set_ylabel("I_ti / i_max,i")
    axes[2].set_ylabel("u_i [V]")
    axes[2].set_xlabel("t [s]")
    axes[0].set_title(f"{sc.title}: limits on (solid), ideal converters (dashed, clipped to the axes)",
                      fontsize=9)
    axes[0].legend(ncol=min(len(ids), 5), fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def report_text(grid, results, figures):
    """The markdown of the section for one grid."""
    s = f"### {grid}: converter limits\n\n"
    s += (
        "Every scenario twice through the same FMU: `limits.enabled = true` (solid; u_i ∈ [0, v_in], "
        "|I_ti| ≤ i_max, back-calculation anti-windup, fmu/src/model/limits.rs) and `false` (dashed; the "
        "paper's ideal converters). Defaults of FORMAT.md: v_in = 2.5 · v_nominal = 120 V, i_max = "
        "1.5 · I_rated. Checked at every communication point of the limited runs: 0 ≤ u ≤ v_in, |I_t| ≤ i_max "
        f"(tolerance {LIMIT_TOL:.0%}), `<DG>.limit` consistent with u and I_t; after each overload: back in "
        f"[v_min, v_max] within {RECOVERY_S} s, overshoot above the final voltage ≤ {OVERSHOOT_RATIO} × the ideal "
        f"converters' (+ {OVERSHOOT_FLOOR:.0e} · v_nominal). The ideal converters ride a near short through "
        "locally (DG2 delivers many times its rating and can later sink any current); limited converters feed it "
        "through the lines, whose inductances still drive current into the faulted node when it is released, "
        "and that node's converter can sink only i_max. So for the near short the table also gives the energy "
        "in the lines' inductances at the release and the *windup-free reference*: the limited FMU started "
        "from the same physical state with every integrator at its equilibrium (the best any anti-windup "
        f"could leave behind); 'no windup' means an overshoot ≤ {OVERSHOOT_RATIO} × the larger reference.\n\n"
    )
    s += ("| scenario | max u / v_in | min u [V] | max abs(I_t) / i_max | limit codes consistent | "
          "current-limited DGs | command-saturated DGs | ideal: max abs(I_t) / i_max | ideal: max u / v_in |\n"
          "|---|---|---|---|---|---|---|---|---|\n")
    for r in results:
        c, ci = r["checks"], r["checks_ideal"]
        s += (f"| {r['key']} | {c['u_max_over_v_in']:.4f} | {c['u_min']:.4f} | {c['i_max_ratio']:.4f} | "
              f"{'yes' if c['codes_ok'] else 'NO (' + str(c['n_wrong']) + ')'} | "
              f"{', '.join(c['current_limited']) or '—'} | {', '.join(c['voltage_saturated']) or '—'} | "
              f"{ci['i_max_ratio']:.3f} | {ci['u_max_over_v_in']:.3f} |\n")
    s += "\n"
    for r in results:
        s += f"![{r['title']}]({figures[r['key']]})\n\n*{grid}: {r['title']}*\n\n"
        if "start" in r:
            on, off = r["start"][True], r["start"][False]
            s += ("| start-up | settling 1 % [s] | overshoot [%] | peak I_t / I_rated | peak u [V] |\n"
                  "|---|---|---|---|---|\n")
            for name, m in (("limits on", on), ("ideal", off)):
                st = "not settled" if math.isinf(m["settle"]) else f"{m['settle']:.3f}"
                s += f"| {name} | {st} | {m['overshoot']:.2f} | {m['peak_ipu']:.3f} | {m['peak_u']:.1f} |\n"
            s += "\n"
        for rec in r["overloads"]:
            t0, t1 = rec["window"]
            on, off = rec[True], rec[False]
            s += (f"Overload [{t0:g}, {t1:g}) s. Limits on: lowest V {on['v_min']:.2f} V (sag {on['sag']:.2f} V below V_r), "
                  f"loading at its end {', '.join(f'{k} {v:.3f}' for k, v in on['loading'].items())} pu; "
                  f"ideal: lowest V {off['v_min']:.2f} V, loading {', '.join(f'{k} {v:.3f}' for k, v in off['loading'].items())} pu. "
                  f"After it ends: back in [v_min, v_max] after {on['back_in_band']:.3f} s (ideal {off['back_in_band']:.3f} s; "
                  f"{'within' if rec['back_ok'] else '**NOT within**'} {RECOVERY_S} s), overshoot {on['overshoot'] * 1e3:.1f} mV "
                  f"(ideal {off['overshoot'] * 1e3:.1f} mV; {'within' if rec['overshoot_ok'] else '**NOT within**'} "
                  f"{OVERSHOOT_RATIO} ×); per-unit spread {on['t_spread']:.2f} s after it {on['spread_1s']:.3f} "
                  f"(ideal {off['spread_1s']:.3f}). Energy in the lines' inductances when it ends: "
                  f"{rec['line_energy'][True]:.2f} J (ideal {rec['line_energy'][False]:.2f} J).")
            if "windup_free" in rec:
                s += (f" Windup-free reference (the limited FMU from the same state with every integrator at "
                      f"its equilibrium): overshoot {rec['windup_free'] * 1e3:.1f} mV; ours is "
                      f"{on['overshoot'] / max(rec['windup_free'], 1e-12):.2f} × it "
                      f"({'no windup' if rec['no_windup'] else '**windup**'}).")
            s += "\n\n"

    return s


def run_section(fmu, design, grid, out, plt, dpi, rel, quick=False):
    """Run, plot and describe every scenario; returns (markdown, results). The
    beyond-rating entry carries the issue-22 release (`release`; at h = 1e-3 when quick)."""
    results, figures = [], {}
    for sc in scenarios(fmu, design, quick):
        runs = run_pair(fmu, design, sc)
        name = f"{grid}-limits-{sc.key}.png"
        plot(runs, fmu, design, sc, out / name, plt, dpi)
        figures[sc.key] = rel(name)
        results.append(evaluate(fmu, design, sc, runs))
        if sc.key == "beyond-rating":
            results[-1]["release"] = release_recovery(fmu, design, h=H if quick else RELEASE_H)
    text = report_text(grid, results, figures)
    release = next((r["release"] for r in results if "release" in r), None)
    if release is not None:
        text += release_text(grid, release)
    return text, results


def summary_line(grid, results):
    """One line for the report's summary."""
    ok = all(r["checks"]["u_ok"] and r["checks"]["i_ok"] and r["checks"]["codes_ok"] for r in results)
    rec = [o for r in results for o in r["overloads"]]
    back = max(o[True]["back_in_band"] for o in rec)
    ratio = max(o[True]["overshoot"] / max(o[False]["overshoot"], 1e-12) for o in rec)
    passed = all(o["back_ok"] and o["overshoot_ok"] for o in rec)
    s = (f"- {grid}, converter limits: limits respected and `<DG>.limit` consistent at every communication "
         f"point: {ok}; after every overload back in [v_min, v_max] within {back:.3f} s, overshoot at most "
         f"{ratio:.2f} × the ideal converters' ({'within' if passed else '**NOT within**'} "
         f"{RECOVERY_S} s and {OVERSHOOT_RATIO} ×)")
    release = next((r["release"] for r in results if "release" in r), None)
    if release is not None:
        s += (f"; the issue-22 release: {release['limited']['max_dev']:.2f} V, {release['ratio']:.2f} × the ideal "
              f"converters' ({'within' if release['ratio_ok'] else '**beyond**'} {RELEASE_RATIO} ×"
              + (f"; the saturation floor is {release['floor_ratio']:.2f} ×, limits on "
                 f"{release['over_floor']:.3f} × the floor" if "floor" in release else "")
              + (f"; no controller of these converters does better than {release['bound_ratio']:.2f} × "
                 f"(linear programme), ours is {release['over_bound']:.3f} × that" if "bound" in release else "")
              + f"), back in band after {release['limited']['back_in_band'] * 1e3:.1f} ms")
    beyond = [(r["key"], o) for r in results for o in r["overloads"] if not o["overshoot_ok"]]
    for key, o in beyond:
        wf = o.get("windup_free")
        s += (f"; {key}: {o[True]['overshoot']:.1f} V vs the ideal converters' {o[False]['overshoot']:.1f} V, "
              f"with {o['line_energy'][True]:.1f} J in the lines' inductances at the release "
              f"(ideal {o['line_energy'][False]:.1f} J)")
        if wf is not None:
            s += (f", the windup-free reference {wf:.1f} V "
                  f"({'no windup' if o['no_windup'] else '**windup**'})")
    return s + "."

