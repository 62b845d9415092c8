"""The campaign's FMU experiments and their metrics, on experiments/ (fmusim, phases).

The FMU is driven call by call with fmpy (`experiments/fmusim.py`), starting at the
design's equilibrium (`experiments/design_inputs.py: equilibrium_start`), inputs held over
each communication step, with `limits.enabled` as the run's variant says (campaign.spec:
false = ideal converters unless the spec or the scenario says otherwise). Three kinds of
scenario (campaign.spec.Scenario):

* `load_steps` — the paper's load-change sequence (EXPERIMENTS.md): +Ī A per DG at t₁,
  Y_L × y_factor at t₂, Y_L restored at t₃ (`phases.py: load_step_events`).
* `walk` — a random walk of every DG's load inside its envelope: from `first` on, every
  `hold` seconds each Y_Li and P_Li moves by a normal step of standard deviation
  `step_fraction` × (envelope width), reflected at the envelope's edges. The envelope is
  the DG's `envelope` (FORMAT.md: y = [lo, hi] S, p = [lo, hi] W) or, without one, its
  default "from no load to rated loading": y ∈ [0, max(Y_L, I_rated/v_min)],
  p ∈ [0, max(P_L, p_rated)]. The walk is drawn from a generator seeded by (microgrid
  seed, N, scenario name), so every mode of a microgrid sees the same walk.
* `release` — issue 22's beyond-rating release (`phases.py: release_events`): +Ī A per DG
  at t₁, Y_L × y_factor at t₂, both back to the design's loads at t₃, usually at a finer
  step (the scenario's `step`).

Metrics of a run, over the phases after its first event (between consecutive events and
to t_end), with the definitions of EXPERIMENTS.md (`phases.py: phase_metrics`):
worst_dev_v = max over phases and DGs of |V_i − V_ri| (V); settling_s = the longest
settling time, i.e. of the last instant any DG is outside the 1 % band of V_ri, measured
from the phase start (inf if still outside at the phase's end); spread_end = the largest
per-unit spread max_i I_ti/I_rated,i − min_i I_ti/I_rated,i at a phase end; discards = 1
when the FMU answered fmi2Discard (a diverged step), which ends the run (its other
metrics are then NaN). With the limits on, also (from the FMU's `<DG>.limit` outputs at
the communication points t ≥ the first event): limited_fraction = the fraction of those
points at which at least one DG is limited (`limit` ≠ 0: voltage command saturated or
current-limited), limited_max = the most DGs limited at one point. A `release` run also
has release_dev_v = the largest |V_i − V_ri| over [t₃, t_end] (from the release instant
on: V is continuous, so the sag the overload leaves counts), release_band_s = the time
after t₃ until every V_i is in [v_min, v_max] for good, and with the limits on
release_bound_v = the least such peak over the 10 ms after t₃ that *any* controller of
these converters reaches from that run's state at t₃ (experiments/release_bound.py: a
linear programme over every u ∈ [0, v_in] with |I_t| ≤ i_max; None with a
constant-power load).

Imports nothing with import-time effects: experiments/fmusim.py, design_inputs.py and
phases.py (not run.py, which sets matplotlib's backend and sys.path).

May use: experiments/fmusim.py, experiments/design_inputs.py, experiments/phases.py,
experiments/release_bound.py (imported, not copied), numpy, scipy.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import zlib
from typing import Any, Mapping

import numpy as np
from fmpy.fmi1 import FMICallException

from experiments import fmusim
from experiments.design_inputs import base_loads, equilibrium_start
from experiments.fmusim import Event, Fmu
from experiments.phases import load_step_events, phase_metrics, release_events
from experiments.release_bound import after_release, bound_of_run, limits_of, state_names

from .spec import Scenario, Variant

FMI2_DISCARD = 2


@dataclasses.dataclass(frozen=True)
class Metrics:
    """The metrics of one run (see the module doc; units V, s, pu, count)."""

    worst_dev_v: float = math.nan
    settling_s: float = math.nan
    spread_end: float = math.nan
    discards: int = 0
    limited_fraction: float | None = None  # only with the limits on
    limited_max: int | None = None
    release_dev_v: float | None = None  # only in a `release` scenario
    release_band_s: float | None = None
    release_bound_v: float | None = None  # only there with the limits on


def envelope(design: Mapping[str, Any]) -> list[tuple[float, float, float, float]]:
    """(y_lo, y_hi, p_lo, p_hi) per DG in S and W (see the module doc)."""
    mg = design["microgrid"]
    out = []
    for d in mg["dgs"]:
        load = d["load"]
        y = 0.0 if load.get("r") is None else 1.0 / load["r"]
        p = float(load.get("p") or 0.0)
        env = d.get("envelope")
        if env is not None:
            (y_lo, y_hi), (p_lo, p_hi) = env["y"], env["p"]
        else:
            i_rated = d["p_rated"] / mg["v_nominal"]
            y_lo, y_hi, p_lo, p_hi = 0.0, max(y, i_rated / mg["v_min"]), 0.0, max(p, d["p_rated"])
        out.append((float(y_lo), float(y_hi), float(p_lo), float(p_hi)))
    return out


def _reflect(x: float, lo: float, hi: float) -> float:
    """x folded into [lo, hi] by reflection at the edges."""
    width = hi - lo
    if width <= 0.0:
        return lo
    r = (x - lo) % (2.0 * width)
    return lo + (r if r <= width else 2.0 * width - r)


def walk_events(design: Mapping[str, Any], sc: Scenario, seed: int) -> list[Event]:
    """The random load walk of scenario `sc` for the microgrid of `seed` (module doc)."""
    ids = [d["id"] for d in design["microgrid"]["dgs"]]
    rng = np.random.default_rng([seed, len(ids), zlib.crc32(sc.name.encode())])
    env = envelope(design)
    base = base_loads(design)
    y = np.array([base[f"{i}.load.Y"] for i in ids])
    p = np.array([float(d["load"].get("p") or 0.0) for d in design["microgrid"]["dgs"]])
    events = []
    n_moves = int(math.floor((sc.t_end - sc.first) / sc.hold - 1e-9)) + 1
    for k in range(n_moves):
        t = sc.first + k * sc.hold
        values = {}
        for i, (y_lo, y_hi, p_lo, p_hi) in enumerate(env):
            y[i] = _reflect(y[i] + sc.step_fraction * (y_hi - y_lo) * rng.normal(), y_lo, y_hi)
            p[i] = _reflect(p[i] + sc.step_fraction * (p_hi - p_lo) * rng.normal(), p_lo, p_hi)
            values[f"{ids[i]}.load.Y"] = float(y[i])
            values[f"{ids[i]}.load.P"] = float(p[i])
        events.append(Event(round(t, 9), values, f"move {k + 1}"))
    return events


def events_of(design: Mapping[str, Any], sc: Scenario, seed: int) -> list[Event]:
    """The input events of scenario `sc`."""
    if sc.kind == "load_steps":
        t1, t2, t3 = sc.times
        ev = load_step_events(design, added_current=sc.added_current, y_factor=sc.y_factor)
        return [dataclasses.replace(e, t=t) for e, t in zip(ev, (t1, t2, t3))]
    if sc.kind == "release":
        return release_events(design, sc.times, sc.added_current, sc.y_factor)
    return walk_events(design, sc, seed)


def metrics_of(res: Mapping[str, np.ndarray], design: Mapping[str, Any], events: list[Event], t_end: float) -> Metrics:
    """Metrics over the phases after the first event (module doc)."""
    rows = phase_metrics(res, design, events, t_end)[1:]
    return Metrics(
        worst_dev_v=max(r["peak_dev"] for r in rows),
        settling_s=max(r["settle"] for r in rows),
        spread_end=max(r["spread_end"] for r in rows),
    )


def limit_metrics(res: Mapping[str, np.ndarray], ids: list[str], events: list[Event]) -> tuple[float, int]:
    """(limited_fraction, limited_max) over the points t ≥ the first event (module doc)."""
    t0 = min((e.t for e in events), default=0.0)
    m = res["t"] >= t0 - 1e-12
    limited = np.stack([res[f"{i}.limit"][m] for i in ids]) != 0
    return float(limited.any(axis=0).mean()), int(limited.sum(axis=0).max())


def run(fmu: Fmu, design: Mapping[str, Any], sc: Scenario, seed: int, control: int, variant: Variant,
        step: float) -> Metrics:
    """One run of scenario `sc` with `control.mode` = `control`, and `layers.secondary`
    and `limits.enabled` as `variant` says."""
    ids = [d["id"] for d in design["microgrid"]["dgs"]]
    start = equilibrium_start(design)
    start["layers.secondary"] = bool(variant.secondary)
    start["control.mode"] = int(control)  # an Integer: 1 dissipativity, 2 droop
    if "limits.enabled" in fmu.vars:
        start["limits.enabled"] = bool(variant.limits)
    elif variant.limits:
        raise ValueError("the FMU has no `limits.enabled` parameter: it cannot run with the converters' limits")
    events = events_of(design, sc, seed)
    record = [f"{i}.V" for i in ids] + [f"{i}.I_pu" for i in ids] + ["I_pu_spread"]
    if variant.limits:
        record += [f"{i}.limit" for i in ids]
    if sc.kind == "release":
        record += [n for n in state_names(design) if n not in record]
    step = sc.step or step
    try:
        res = fmusim.simulate(fmu, sc.t_end, step, record, start=start, events=events)
    except FMICallException as exc:
        if getattr(exc, "status", None) == FMI2_DISCARD:
            return Metrics(discards=1)
        raise
    m = metrics_of(res, design, events, sc.t_end)
    if variant.limits:
        frac, most = limit_metrics(res, ids, events)
        m = dataclasses.replace(m, limited_fraction=frac, limited_max=most)
    if sc.kind == "release":
        m = dataclasses.replace(m, **release_metrics(fmu, design, res, sc, step, variant.limits))
    return m


def release_metrics(fmu: Fmu, design: Mapping[str, Any], res: Mapping[str, np.ndarray], sc: Scenario,
                    step: float, limits: bool) -> dict[str, float | None]:
    """release_dev_v, release_band_s and (limits on) release_bound_v of a `release` run."""
    mg = design["microgrid"]
    ids = [d["id"] for d in mg["dgs"]]
    t_release = sc.times[2]
    V = np.stack([res[f"{i}.V"] for i in ids])
    a = after_release(res["t"], V, design["equilibrium"]["v_ref"], t_release, sc.t_end, mg["v_min"], mg["v_max"],
                      step)
    out: dict[str, float | None] = {"release_dev_v": a["max_dev"], "release_band_s": a["back_in_band"]}
    if limits:
        bound = bound_of_run(design, res, t_release, *limits_of(fmu, design))
        out["release_bound_v"] = None if bound is None else bound["bound"]
    return out


def open_fmu(path: pathlib.Path) -> Fmu:
    """The FMU archive at `path`, extracted (close it with `.close()`); its instances log
    nothing (a campaign's terminal shows its progress, not the FMUs' envelope and discard
    messages; the rows count the discards)."""
    return Fmu(path, quiet=True)
