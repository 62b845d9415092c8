"""The networked error system of a design file, rebuilt in numpy from the file alone.

No dcmg code is used: the matrices follow DESIGN-FORMAT.md and docs/derivation.md §1
(the paper's Sec. V-B, Eqs. (27)–(33), with the paper's sign error of Eq. (16) corrected
as the FMU's equations do). With x̃ = [Ṽ_1, Ĩ_t1, ṽ_1, …, Ṽ_N, Ĩ_tN, ṽ_N, Ĩ_1, …, Ĩ_L]
(3N + L states) and w = [w_v1, w_c1, …, w_vN, w_cN, w̄_1, …, w̄_L] (2N + L inputs):

    C_ti Ṽ_i'  = −g_i Ṽ_i + Ĩ_ti − Σ_l B_il Ĩ_l + w_vi
    L_ti Ĩ_ti' = (kP_i − 1) Ṽ_i + (kC_i − R_ti) Ĩ_ti + kI_i ṽ_i
                 + Σ_j k_ij (Ĩ_tj/P_nj − Ĩ_ti/P_ni) + w_ci
    ṽ_i'       = Ṽ_i
    L_l Ĩ_l'   = −R_l Ĩ_l + Σ_i B_il Ṽ_i + w̄_l

where B_il = +1 if line l leaves DG i, −1 if it enters it; P_ni = p_rated,i / v_nominal
(A, the per-unit base); kC_i = `local[i].kc` (Ω, absent = 0, DESIGN-FORMAT.md); and g_i
(S) is the incremental load conductance at the PCC. At the design's operating point
g_i = Y_Li − P_Li / V_ri² (FORMAT.md: Y_L = 1/load.r, P_L = load.p; for the generated
microgrids P_L = 0 and g_i = Y_Li, the paper's model); a load envelope moves g_i inside
the box `robust.envelope.g_lo … g_hi`.

Performance outputs: z = Ṽ (`"voltage"`, C_v selects the V_i rows) or z = x̃ (`"all"`).

Uses numpy only.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np


class DesignFileError(ValueError):
    """A design file lacks a field the error system needs, or has a bad value in it."""


def _number(block: Mapping[str, Any], key: str, where: str, positive: bool = False) -> float:
    if key not in block or block[key] is None:
        raise DesignFileError(f"{where}.{key} is missing")
    try:
        value = float(block[key])
    except (TypeError, ValueError) as exc:
        raise DesignFileError(f"{where}.{key} is not a number: {block[key]!r}") from exc
    if not np.isfinite(value) or (positive and value <= 0.0):
        raise DesignFileError(f"{where}.{key} must be {'positive and ' if positive else ''}finite, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class ErrorSystemData:
    """Everything the error system depends on, read from one design file (SI units).

    Per DG: capacitance c_t (F), inductance l_t (H), resistance r_t (Ω), rated current
    i_rated (A), nominal incremental conductance g_nominal (S), gains kp (V/V),
    ki (V/(V·s)), kc (Ω); the consensus matrix k (V, k[i][j] = k_ij); per line: r (Ω),
    l (H) and its end indices.
    """

    c_t: np.ndarray
    l_t: np.ndarray
    r_t: np.ndarray
    i_rated: np.ndarray
    g_nominal: np.ndarray
    kp: np.ndarray
    ki: np.ndarray
    kc: np.ndarray
    k: np.ndarray
    line_r: np.ndarray
    line_l: np.ndarray
    incidence: np.ndarray  # B, N × L

    @property
    def n_dgs(self) -> int:
        return len(self.c_t)

    @property
    def n_lines(self) -> int:
        return len(self.line_r)

    @classmethod
    def from_design(cls, design: Mapping[str, Any]) -> "ErrorSystemData":
        """Read and check the blocks of a `dcmg-design/1` document; errors name the field."""
        mg = design.get("microgrid")
        if not isinstance(mg, Mapping):
            raise DesignFileError("microgrid is missing")
        dgs, lines = mg.get("dgs"), mg.get("lines")
        if not isinstance(dgs, list) or len(dgs) < 2:
            raise DesignFileError("microgrid.dgs must list at least 2 DGs")
        if not isinstance(lines, list) or not lines:
            raise DesignFileError("microgrid.lines must list at least 1 line")
        v_nominal = _number(mg, "v_nominal", "microgrid", positive=True)
        n = len(dgs)
        index = {}
        for i, d in enumerate(dgs):
            if not isinstance(d, Mapping) or "id" not in d:
                raise DesignFileError(f"microgrid.dgs[{i}].id is missing")
            index[d["id"]] = i
        local = design.get("local")
        if not isinstance(local, list) or len(local) != n:
            raise DesignFileError(f"local must have one entry per DG ({n})")
        eq = design.get("equilibrium")
        if not isinstance(eq, Mapping) or not isinstance(eq.get("v_ref"), list) or len(eq["v_ref"]) != n:
            raise DesignFileError(f"equilibrium.v_ref must have one entry per DG ({n})")
        dist = design.get("distributed")
        if not isinstance(dist, Mapping) or not isinstance(dist.get("k"), list):
            raise DesignFileError("distributed.k is missing")
        k = np.array(dist["k"], dtype=float)
        if k.shape != (n, n) or not np.all(np.isfinite(k)):
            raise DesignFileError(f"distributed.k must be a finite {n} × {n} matrix, got shape {k.shape}")

        def per_dg(key: str, positive: bool = True) -> np.ndarray:
            return np.array([_number(d, key, f"microgrid.dgs[{i}]", positive) for i, d in enumerate(dgs)])

        g_nominal = np.empty(n)
        for i, d in enumerate(dgs):
            load = d.get("load")
            if not isinstance(load, Mapping):
                raise DesignFileError(f"microgrid.dgs[{i}].load is missing")
            r = load.get("r")
            y = 0.0 if r is None else 1.0 / _number(load, "r", f"microgrid.dgs[{i}].load", positive=True)
            p = float(load.get("p") or 0.0)
            v_ref = _number({"v": eq["v_ref"][i]}, "v", f"equilibrium.v_ref[{i}]", positive=True)
            g_nominal[i] = y - p / v_ref**2
        gains = [(_number(g, "kp", f"local[{i}]"), _number(g, "ki", f"local[{i}]"),
                  float(g.get("kc") or 0.0)) for i, g in enumerate(local)]
        incidence = np.zeros((n, len(lines)))
        for l, line in enumerate(lines):
            a, b = line.get("from"), line.get("to")
            if a not in index or b not in index or a == b:
                raise DesignFileError(f"microgrid.lines[{l}] joins unknown or equal DGs {a!r}, {b!r}")
            incidence[index[a], l] += 1.0
            incidence[index[b], l] -= 1.0
        return cls(
            c_t=per_dg("c_t"),
            l_t=per_dg("l_t"),
            r_t=per_dg("r_t"),
            i_rated=per_dg("p_rated") / v_nominal,
            g_nominal=g_nominal,
            kp=np.array([g[0] for g in gains]),
            ki=np.array([g[1] for g in gains]),
            kc=np.array([g[2] for g in gains]),
            k=k,
            line_r=np.array([_number(x, "r", f"microgrid.lines[{l}]", True) for l, x in enumerate(lines)]),
            line_l=np.array([_number(x, "l", f"microgrid.lines[{l}]", True) for l, x in enumerate(lines)]),
            incidence=incidence,
        )


@dataclasses.dataclass(frozen=True)
class ErrorSystem:
    """x̃' = A x̃ + E w with outputs z_v = C_v x̃ (voltage errors) and z = x̃ (all states)."""

    A: np.ndarray
    E: np.ndarray
    C_voltage: np.ndarray
    C_all: np.ndarray

    def output(self, name: str) -> np.ndarray:
        """The output matrix of a `certificate.performance_output` name."""
        if name == "voltage":
            return self.C_voltage
        if name == "all":
            return self.C_all
        raise DesignFileError(f"certificate.performance_output {name!r} is neither 'voltage' nor 'all'")


def build(data: ErrorSystemData, g: Sequence[float] | np.ndarray | None = None) -> ErrorSystem:
    """The error system at incremental load conductances `g` (S per DG; default: nominal)."""
    n, nl = data.n_dgs, data.n_lines
    g = data.g_nominal if g is None else np.asarray(g, dtype=float)
    if g.shape != (n,):
        raise ValueError(f"g must have one entry per DG ({n}), got shape {g.shape}")
    ns, nw = 3 * n + nl, 2 * n + nl
    A = np.zeros((ns, ns))
    E = np.zeros((ns, nw))
    V = 3 * np.arange(n)
    It = V + 1
    v = V + 2
    lines = 3 * n + np.arange(nl)
    B = data.incidence
    A[V, V] = -g / data.c_t
    A[V, It] = 1.0 / data.c_t
    A[np.ix_(V, lines)] = -B / data.c_t[:, None]
    A[It, V] = (data.kp - 1.0) / data.l_t
    A[It, v] = data.ki / data.l_t
    k_off = data.k * (1.0 - np.eye(n))
    # Σ_j k_ij (Ĩ_tj/P_nj − Ĩ_ti/P_ni): off-diagonal k_ij/(P_nj L_ti), diagonal −Σ_j k_ij/(P_ni L_ti)
    A[np.ix_(It, It)] = k_off / data.i_rated[None, :] / data.l_t[:, None]
    A[It, It] = (data.kc - data.r_t - k_off.sum(axis=1) / data.i_rated) / data.l_t
    A[v, V] = 1.0
    A[lines, lines] = -data.line_r / data.line_l
    A[np.ix_(lines, V)] = B.T / data.line_l[:, None]
    E[V, 2 * np.arange(n)] = 1.0 / data.c_t
    E[It, 2 * np.arange(n) + 1] = 1.0 / data.l_t
    E[lines, 2 * n + np.arange(nl)] = 1.0 / data.line_l
    C_voltage = np.zeros((n, ns))
    C_voltage[np.arange(n), V] = 1.0
    return ErrorSystem(A=A, E=E, C_voltage=C_voltage, C_all=np.eye(ns))


def error_system(design: Mapping[str, Any], g: Sequence[float] | np.ndarray | None = None) -> ErrorSystem:
    """`build(ErrorSystemData.from_design(design), g)`."""
    return build(ErrorSystemData.from_design(design), g)
