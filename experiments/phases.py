"""The paper's load-change sequence and the per-phase metrics of EXPERIMENTS.md, with no
import-time effects (no matplotlib, no `sys.path` change), so that the campaign
(campaign/scenarios.py) imports the very definitions experiments/run.py uses.

* `load_step_events` — +Ī per DG at 2 s, Y_L × y_factor at 4 s, Y_L restored at 8 s.
* `release_events` — issue 22's beyond-rating release (+3 A, Y_L × 2, both restored).
* `phase_metrics` — per phase between input events (from 0 to the first event, between
  events, and to t_end): peak |V_i − V_ri| over DGs, settling (the last instant any DG is
  outside the 1 % band of V_ri, from the phase start; inf if still outside at the phase's
  end, 0 if never outside), overshoot / undershoot (largest excursion above / below V_ri,
  in % of V_ri), the per-unit spread (`I_pu_spread`) at the phase's end, the mean and the
  largest per-unit loading at the phase's end.

Imported as `experiments.phases` (the campaign, with the repository root on sys.path) or
as `phases` (experiments/run.py, which runs as a script from experiments/).

May use: numpy, experiments/fmusim.py (Event), experiments/design_inputs.py.
"""

from __future__ import annotations

import math

import numpy as np

if __package__:  # experiments.phases
    from .design_inputs import base_loads, ids_of
    from .fmusim import Event
else:  # phases, beside run.py on sys.path
    from design_inputs import base_loads, ids_of
    from fmusim import Event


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


def release_events(design, times=(0.5, 1.5, 3.0), added_current=3.0, y_factor=2.0):
    """Issue 22's beyond-rating release: +Ī per DG at t1, Y_L × y_factor at t2, both back to
    the design's loads at t3 (the release)."""
    base = base_loads(design)
    ids = ids_of(design)
    t1, t2, t3 = times
    return [
        Event(t1, {f"{i}.load.I": base[f"{i}.load.I"] + added_current for i in ids}, f"+{added_current:g} A per DG"),
        Event(t2, {f"{i}.load.Y": y_factor * base[f"{i}.load.Y"] for i in ids}, f"Y_L x {y_factor:g}"),
        Event(t3, {**{f"{i}.load.Y": base[f"{i}.load.Y"] for i in ids},
                   **{f"{i}.load.I": base[f"{i}.load.I"] for i in ids}}, "both restored"),
    ]


def phase_windows(events, t_end):
    """(t0, t1, label) of every phase: from 0 to the first event, between events, to t_end
    (events at or after t_end start no phase)."""
    events = [e for e in events if e.t < t_end]
    bounds = [0.0] + [e.t for e in events] + [t_end]
    labels = ["start"] + [e.label for e in events]
    return [(t0, t1, label) for (t0, t1), label in zip(zip(bounds[:-1], bounds[1:]), labels)]


def phase_metrics(res, design, events, t_end):
    """Per phase between events: peak |V - V_r|, settling (1 % band), overshoot, spread, loading."""
    ids = ids_of(design)
    v_ref = np.array(design["equilibrium"]["v_ref"])
    t = res["t"]
    V = np.stack([res[f"{i}.V"] for i in ids])
    Ipu = np.stack([res[f"{i}.I_pu"] for i in ids])
    rows = []
    for t0, t1, label in phase_windows(events, t_end):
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
