"""The least voltage deviation that *any* controller of these converters can reach after an
overload is released (issue 22): a linear programme over every admissible converter voltage.

Why. Issue 22 asks that the largest |V − V_r| in the 2 s after the beyond-rating release be
within 1.2 × the ideal converters'. Ideal converters apply any voltage, tens of volts below 0
included, and so pull their inductor currents down at once; a buck converter applies
u ∈ [0, v_in] and carries |I_t| ≤ i_max. Whether 1.2 × is reachable is a question about the
plant, not about our anti-windup, and this module answers it by optimisation instead of by
a heuristic "floor" controller.

The plant after the release (paper Eq. (1)-(3), the FMU's plant, fmu/src/model/mod.rs; the
loads are ZI: the programme refuses a constant-power term, which would make it non-linear),
state x = [V (N); I_t (N); I_l (L)], input u (N):

    C_i V_i'   =  I_ti − Y_i V_i − Ib_i − Σ_l B_il I_l
    L_ti I_ti' = −V_i − R_ti I_ti + u_i
    L_l I_l'   =  Σ_i B_il V_i − R_l I_l

i.e. x' = A x + B_u u + c. With u held over steps of dt (exact zero-order-hold
discretisation: exp([[A, B_u, c], [0, 0, 0]] dt) gives A_d, B_d, c_d), from the state x_0 that
the overload leaves at the release, over a window of K steps:

    minimise s  over x_1..x_K, u_0..u_{K-1}, s
    x_{k+1} = A_d x_k + B_d u_k + c_d                  (k = 0..K-1)
    −s ≤ V_i(x_k) − V_ri ≤ s                           (k = 0..K, every DG)
    0 ≤ u_k ≤ v_in,   −i_max ≤ I_t(x_k) ≤ i_max         (k ≥ 1)

Its optimum s* is the least peak deviation over the window that a controller can reach,
whatever it is (causal or clairvoyant, linear or not): any controller's run is a feasible
point. Since the window is part of the 2 s after the release, s* is also a lower bound for
the largest deviation over those 2 s. Two approximations, both checked rather than assumed:
u is held over dt (a restriction, raising s*) and the constraints are imposed at the grid
points only (a relaxation, lowering s*); `release_bound` solves at dt and dt/2 and reports
both (they agree to < 1 mV on the paper grids), and the optimum's peak must lie inside the
window (else the window is too short and the result says so).

What it does not cover: the state at the release. It is the limited run's, i.e. the
converters at i_max for the overload's last 1.5 s; a controller that delivered less current
during the overload would leave lower voltages at the release, not higher ones, but that is
an argument, not part of the programme.

Solved with HiGHS's interior point (scipy.optimize.linprog), sparse: (2N + L) K equality
rows, each with a row of A_d (dense for a meshed grid). The optimum's value is unique, its
input need not be: t_peak and u_zero_share describe the optimum HiGHS returns.
Used by experiments/limits.py (`release_recovery`) and campaign/limits rows.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg import expm
from scipy.optimize import linprog

WINDOW_S = 0.01
# issue 22's target: the release deviation within this factor of the ideal converters'
RELEASE_RATIO = 1.2
DT_S = 5e-5  # the plant's fastest modes are ~500 rad/s: 0.025 rad per step


def plant(design, Y, Ib):
    """A, B_u, c of the plant above with load admittances Y and currents Ib (per DG)."""
    m = design["microgrid"]
    dgs = [g["id"] for g in m["dgs"]]
    n, L = len(dgs), len(m["lines"])
    C = np.array([g["c_t"] for g in m["dgs"]])
    Lt = np.array([g["l_t"] for g in m["dgs"]])
    Rt = np.array([g["r_t"] for g in m["dgs"]])
    Rl = np.array([line["r"] for line in m["lines"]])
    Ll = np.array([line["l"] for line in m["lines"]])
    B = np.zeros((n, L))
    for k, line in enumerate(m["lines"]):
        B[dgs.index(line["from"]), k] += 1.0
        B[dgs.index(line["to"]), k] -= 1.0
    nx = 2 * n + L
    A = np.zeros((nx, nx))
    iV, iI, iL = np.arange(n), n + np.arange(n), 2 * n + np.arange(L)
    A[iV, iI] = 1.0 / C
    A[iV, iV] = -np.asarray(Y) / C
    A[np.ix_(iV, iL)] = -B / C[:, None]
    A[iI, iV] = -1.0 / Lt
    A[iI, iI] = -Rt / Lt
    A[np.ix_(iL, iV)] = B.T / Ll[:, None]
    A[iL, iL] = -Rl / Ll
    Bu = np.zeros((nx, n))
    Bu[iI, np.arange(n)] = 1.0 / Lt
    c = np.zeros(nx)
    c[iV] = -np.asarray(Ib) / C
    return A, Bu, c


def discretise(A, Bu, c, dt):
    """Exact zero-order hold of x' = A x + B_u u + c over dt."""
    nx, nu = Bu.shape
    M = np.zeros((nx + nu + 1, nx + nu + 1))
    M[:nx, :nx] = A
    M[:nx, nx:nx + nu] = Bu
    M[:nx, -1] = c
    E = expm(M * dt)
    return E[:nx, :nx], E[:nx, nx:nx + nu], E[:nx, -1]


def least_peak(design, x0, Y, Ib, v_in, i_max, v_ref, dt=DT_S, window=WINDOW_S):
    """The programme of the module doc at step dt over `window` seconds from x0: {s, t_peak,
    u (N x K), V (N x K+1), u_zero_share (share of the steps up to the peak with every u = 0)}."""
    A, Bu, c = plant(design, Y, Ib)
    Ad, Bd, cd = discretise(A, Bu, c, dt)
    nx, n = Bu.shape
    K = int(round(window / dt))
    x0 = np.asarray(x0, dtype=float)
    v_ref = np.asarray(v_ref, dtype=float)
    # unknowns: x_1..x_K (nx K), u_0..u_{K-1} (n K), s
    nX, nU = nx * K, n * K
    ncols = nX + nU + 1
    X = lambda k: k * nx  # noqa: E731  column of x_{k+1}
    U = lambda k: nX + k * n  # noqa: E731
    # equality rows: x_{k+1} - Ad x_k - Bd u_k = cd (+ Ad x0 for k = 0)
    eye = sp.identity(nx, format="coo")
    # entries below 1e-14 of the largest are rounding-level and dropped (sparser rows)
    Ad_s = sp.coo_matrix(np.where(np.abs(Ad) > 1e-14 * np.abs(Ad).max(), Ad, 0.0))
    Bd_s = sp.coo_matrix(Bd)
    rows, cols, vals = [], [], []

    def put(block, r0, c0, sign=1.0):
        rows.append(block.row + r0)
        cols.append(block.col + c0)
        vals.append(sign * block.data)

    b_eq = np.tile(cd, K)
    b_eq[:nx] += Ad @ x0
    for k in range(K):
        put(eye, k * nx, X(k))
        if k > 0:
            put(Ad_s, k * nx, X(k - 1), -1.0)
        put(Bd_s, k * nx, U(k), -1.0)
    A_eq = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(nX, ncols))
    # V_i(x_k) - s <= V_ri and -V_i(x_k) - s <= -V_ri
    kk, ii = np.meshgrid(np.arange(K), np.arange(n), indexing="ij")
    vcol = (kk * nx + ii).ravel()
    r = np.arange(vcol.size)
    pick = sp.csr_matrix((np.ones(r.size), (r, vcol)), shape=(r.size, ncols))
    minus_s = sp.csr_matrix((-np.ones(r.size), (r, np.full(r.size, ncols - 1))), shape=(r.size, ncols))
    vr = np.tile(v_ref, K)
    A_ub = sp.vstack([pick + minus_s, -pick + minus_s], format="csr")
    b_ub = np.concatenate([vr, -vr])
    # bounds: I_t within ±i_max (the release state itself may sit on it), u in [0, v_in],
    # s at least the deviation at the release
    lo = np.full(ncols, -np.inf)
    hi = np.full(ncols, np.inf)
    slack = 1e-9 * np.max(i_max)
    for k in range(K):
        lo[X(k) + n:X(k) + 2 * n] = -np.asarray(i_max) - slack
        hi[X(k) + n:X(k) + 2 * n] = np.asarray(i_max) + slack
        lo[U(k):U(k) + n] = 0.0
        hi[U(k):U(k) + n] = v_in
    lo[-1] = float(np.abs(x0[:n] - v_ref).max())
    cost = np.zeros(ncols)
    cost[-1] = 1.0
    # HiGHS's interior point: the rows of A_d are dense, on which its dual simplex takes
    # minutes where the interior point takes seconds (10 DGs, 38 lines, 200 steps: 178 s vs 3 s)
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
                  bounds=np.column_stack([lo, hi]), method="highs-ipm")
    if res.status != 0:
        raise RuntimeError(f"release bound: the programme did not solve: {res.message}")
    z = res.x
    xs = np.vstack([x0, z[:nX].reshape(K, nx)])
    u = z[nX:nX + nU].reshape(K, n).T
    V = xs[:, :n].T
    dev = np.abs(V - v_ref[:, None]).max(axis=0)
    k_peak = int(np.argmax(dev))
    zero = (u[:, :max(k_peak, 1)] <= 1e-9 * np.max(v_in)).all(axis=0)
    return dict(s=float(z[-1]), t_peak=k_peak * dt, u=u, V=V, dt=dt,
                u_zero_share=float(zero.mean()), peak_inside=k_peak < K - 1)


def release_bound(design, x0, Y, Ib, v_in, i_max, v_ref, dt=DT_S, window=WINDOW_S):
    """The least peak at dt and at dt/2 (module doc): {bound (the smaller of the two), coarse
    (dt's s), fine (dt/2's s), t_peak, u_zero_share (of dt/2's optimum), peak_inside}."""
    coarse = least_peak(design, x0, Y, Ib, v_in, i_max, v_ref, dt, window)
    fine = least_peak(design, x0, Y, Ib, v_in, i_max, v_ref, dt / 2, window)
    return dict(bound=min(coarse["s"], fine["s"]), coarse=coarse["s"], fine=fine["s"], dt=dt,
                window=window, t_peak=fine["t_peak"], u_zero_share=fine["u_zero_share"],
                peak_inside=coarse["peak_inside"] and fine["peak_inside"])


def after_release(t, V, v_ref, t_release, t_end, v_min, v_max, h):
    """What a run does from the release on: {max_dev: the largest |V − V_r| over
    [t_release, t_end] (V is continuous: the release instant's voltages count), t_peak (s
    after the release), back_in_band (s after the release until every V is in
    [v_min, v_max] for good, 0 if never out), window (the mask of those points), k_peak}."""
    window = (t >= t_release - 1e-12) & (t <= t_end + 1e-12)
    dev = np.abs(V[:, window] - np.asarray(v_ref, dtype=float)[:, None]).max(axis=0)
    outside = ((V[:, window] < v_min) | (V[:, window] > v_max)).any(axis=0)
    k_peak = int(np.argmax(dev))
    tw = t[window]
    return dict(max_dev=float(dev.max()), t_peak=float(tw[k_peak] - t_release), k_peak=k_peak,
                back_in_band=0.0 if not outside.any() else float(tw[np.where(outside)[0].max()] - t_release + h),
                window=window)


def limits_of(fmu, design):
    """(v_in, i_max) per DG: the FMU's start values of `<DG>.v_in` and `<DG>.i_max`."""
    ids = [d["id"] for d in design["microgrid"]["dgs"]]
    v_in = np.array([float(fmu.vars[f"{i}.v_in"].start) for i in ids])
    i_max = np.array([float(fmu.vars[f"{i}.i_max"].start) for i in ids])
    return v_in, i_max


def has_constant_power(design):
    """Whether a DG's design load has a constant-power term (the programme is for ZI loads)."""
    return any(d["load"].get("p") or 0.0 for d in design["microgrid"]["dgs"])


def state_names(design):
    """The FMU outputs of the plant state x = [V; I_t; I_l] (record them to bound a run)."""
    m = design["microgrid"]
    return ([f"{g['id']}.V" for g in m["dgs"]] + [f"{g['id']}.I_t" for g in m["dgs"]]
            + [f"{line['id']}.I" for line in m["lines"]])


def bound_of_run(design, res, t_release, v_in, i_max):
    """`release_bound` from the state of a recorded run (fmusim.simulate's arrays, with
    `state_names` recorded) at its communication point nearest t_release, after which the
    loads are the design's; None with a constant-power load (module doc)."""
    if has_constant_power(design):
        return None
    k = int(np.argmin(np.abs(res["t"] - t_release)))
    x0 = np.array([res[name][k] for name in state_names(design)])
    loads = [d["load"] for d in design["microgrid"]["dgs"]]
    Y = [0.0 if d["r"] is None else 1.0 / d["r"] for d in loads]
    Ib = [d["i"] for d in loads]
    return release_bound(design, x0, Y, Ib, v_in, i_max, design["equilibrium"]["v_ref"])
