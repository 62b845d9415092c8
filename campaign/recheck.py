"""Independent re-check of a design file's certificates (numpy/scipy, no dcmg code).

Nominal point (`certificate` block, DESIGN-FORMAT.md): with the error system of
`campaign.errsys` at the nominal incremental conductances g⁰,

* α = max Re λ(A) must match `certificate.max_real_eig` and be < 0 when the certificate
  holds;
* ‖G_z‖∞ to the performance output and ‖G_x‖∞ to all error states (`campaign.hinf`,
  level-set iteration) must match `hinf_performance` / `hinf_norm`, and be ≤ `gamma` /
  `gamma_all` when the certificate holds.

Load envelope (`robust` block, present for envelope designs): the certified box is the
requested box shrunk homothetically about g⁰ by `robust.fraction` φ,

    g_i ∈ [g⁰_i + φ (g_lo,i − g⁰_i),  g⁰_i + φ (g_hi,i − g⁰_i)]   (S),

and a common Lyapunov certificate over it implies, at every frozen g in the box, α < 0 and
‖G_z(g)‖∞ ≤ `robust.gamma`. Both are checked at corners of the box (all 2^N if at most
`corners`, else `corners` distinct random ones) and at `random` uniform interior points,
drawn from a generator seeded by the microgrid's seed.

Uses numpy and the campaign's errsys and hinf modules.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, Mapping

import numpy as np

from . import errsys
from .hinf import abscissa, hinf_bbk


@dataclasses.dataclass(frozen=True)
class CheckSettings:
    """Tolerances and box sampling of the re-check.

    rtol_eig: relative agreement of α with the file; rtol_hinf: of the H∞ norms;
    corners, random: box points (see the module doc)."""

    rtol_eig: float = 1e-6
    rtol_hinf: float = 1e-5
    corners: int = 8
    random: int = 8


@dataclasses.dataclass
class Recheck:
    """Outcome of the re-check; None where a quantity does not apply."""

    abscissa: float = float("nan")
    hinf_performance: float = float("nan")
    hinf_all: float = float("nan")
    agrees: bool = False  # the recomputed α and norms match the file's numbers
    confirms: bool = False  # the file's certificate holds and every bound it claims is met
    robust_present: bool = False
    robust_holds: bool | None = None
    robust_fraction: float | None = None
    robust_gamma: float | None = None
    box_points: int = 0
    box_abscissa_max: float | None = None
    box_hinf_max: float | None = None
    box_confirms: bool | None = None
    notes: list[str] = dataclasses.field(default_factory=list)


def _close(a: float, b: float | None, rtol: float) -> bool:
    return b is not None and np.isfinite(a) and abs(a - float(b)) <= rtol * max(1.0, abs(a))


def _hinf(system: errsys.ErrorSystem, C: np.ndarray) -> float:
    return hinf_bbk(system.A, system.E, C)[1]


def box_points(g0: np.ndarray, lo: np.ndarray, hi: np.ndarray, corners: int, random: int,
               rng: np.random.Generator) -> np.ndarray:
    """Points of the box [lo, hi] (rows, S per DG): corners then uniform interior points."""
    n = len(g0)
    if n <= 20 and 2**n <= corners:
        pick = np.array(list(itertools.product((0, 1), repeat=n)), dtype=bool)
    else:
        seen: set[bytes] = set()
        rows = []
        while len(rows) < corners:
            row = rng.integers(0, 2, size=n).astype(bool)
            if row.tobytes() not in seen:
                seen.add(row.tobytes())
                rows.append(row)
        pick = np.array(rows, dtype=bool).reshape(-1, n)
    pts = [np.where(p, hi, lo) for p in pick]
    pts += [lo + rng.uniform(size=n) * (hi - lo) for _ in range(random)]
    return np.array(pts).reshape(-1, n)


def recheck(design: Mapping[str, Any], settings: CheckSettings, seed: int) -> Recheck:
    """Re-check `design`'s certificate (and robust block if any); see the module doc."""
    data = errsys.ErrorSystemData.from_design(design)
    cert = design.get("certificate")
    if not isinstance(cert, Mapping):
        raise errsys.DesignFileError("certificate is missing")
    out = Recheck()
    nominal = errsys.build(data)
    perf = str(cert.get("performance_output", "voltage"))
    out.abscissa = abscissa(nominal.A)
    stable = out.abscissa < 0.0
    if stable:
        out.hinf_performance = _hinf(nominal, nominal.output(perf))
        out.hinf_all = _hinf(nominal, nominal.C_all)
    agrees = _close(out.abscissa, cert.get("max_real_eig"), settings.rtol_eig)
    if not agrees:
        out.notes.append(f"max Re λ {out.abscissa:.6g} vs file {cert.get('max_real_eig')}")
    if stable:
        for name, value, key in (("H∞ performance", out.hinf_performance, "hinf_performance"),
                                 ("H∞ all states", out.hinf_all, "hinf_norm")):
            if cert.get(key) is not None and not _close(value, cert.get(key), settings.rtol_hinf):
                agrees = False
                out.notes.append(f"{name} {value:.6g} vs file {cert.get(key)}")
    out.agrees = agrees
    holds = bool(cert.get("holds"))
    bounds = stable
    for value, key in ((out.hinf_performance, "gamma"), (out.hinf_all, "gamma_all")):
        bound = cert.get(key)
        if bound is not None and not (value <= float(bound) * (1 + 1e-9)):
            bounds = False
            out.notes.append(f"{key} = {bound} is below the recomputed norm {value:.6g}")
    out.confirms = holds and agrees and bounds

    robust = design.get("robust")
    if isinstance(robust, Mapping):
        out.robust_present = True
        out.robust_holds = bool(robust.get("holds"))
        out.robust_fraction = float(robust.get("fraction", 1.0))
        out.robust_gamma = None if robust.get("gamma") is None else float(robust["gamma"])
        env = robust.get("envelope")
        if not isinstance(env, Mapping) or "g_lo" not in env or "g_hi" not in env:
            raise errsys.DesignFileError("robust.envelope.g_lo / g_hi are missing")
        g_lo, g_hi = np.array(env["g_lo"], dtype=float), np.array(env["g_hi"], dtype=float)
        g0 = data.g_nominal
        if g_lo.shape != g0.shape or g_hi.shape != g0.shape or np.any(g_lo > g_hi):
            raise errsys.DesignFileError(f"robust.envelope.g_lo / g_hi must be {len(g0)} ordered bounds")
        phi = out.robust_fraction
        lo, hi = g0 + phi * (g_lo - g0), g0 + phi * (g_hi - g0)
        pts = box_points(g0, lo, hi, settings.corners, settings.random, np.random.default_rng([seed, len(g0)]))
        worst_eig, worst_hinf = -np.inf, -np.inf
        for g in pts:
            system = errsys.build(data, g)
            a = abscissa(system.A)
            worst_eig = max(worst_eig, a)
            if a < 0.0:
                worst_hinf = max(worst_hinf, _hinf(system, system.output(perf)))
            else:
                worst_hinf = np.inf
        out.box_points = len(pts)
        out.box_abscissa_max = float(worst_eig)
        out.box_hinf_max = float(worst_hinf)
        ok = worst_eig < 0.0 and (out.robust_gamma is None or worst_hinf <= out.robust_gamma * (1 + 1e-9))
        if not ok:
            out.notes.append(f"box: max Re λ {worst_eig:.6g}, max H∞ {worst_hinf:.6g} vs robust.gamma {out.robust_gamma}")
        out.box_confirms = bool(out.robust_holds and ok)
    return out
