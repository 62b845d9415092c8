"""The LMIs of `dcmg synthesize --mode paper`, posed through cvxpy with its Clarabel backend.

Usage: python bench/cvxpy_paper.py grid.json

The route a user would pick instead of dcmg: the same three stages, same data, same
settings (PaperSettings defaults), each timed including cvxpy's canonicalisation:

1. lines: per line, max ρ̄ s.t. [[2P̄R/L − ρ̄, −P̄/L + ½], [·, −ν̄]] ⪰ 0, P̄ ≥ 0 (ν̄ = −0.01);
2. local (Theorem 4 with the PI pattern): per DG, P = [[p00,0,p02],[0,p11,0],[p02,0,p22]],
   K̃ = [k1, 0, k3], ρ̃ − ν s.t. [[ρ̃I, P, 0], [P, −He(AP + BK̃), −I + P/2],
   [0, ·, −νI]] − εI ⪰ 0, P − εI ⪰ 0; all DGs as ONE problem minimising Σ(ρ̃ − ν), as
   dcmg does; then kP, kI = K̃P⁻¹, ρ = 1/ρ̃;
3. global (Theorem 3): W of Eq. (46) (docs/derivation.md §3) from the cvxpy local and line
   indices, decision variables Q_I on the allowed pairs (hard graph), γ̃ and the slack
   s·I, min Σ c|Q_ij| + c₁γ̃ + α·dim·s s.t. W + sI − εI ⪰ 0, s ≥ 0, dim·s ≤ η,
   0 ≤ γ̃ ≤ γ̄, Q_I P_n 1 = 0 — as ONE PSD cone of W's full size, as dcmg does (both
   hand Clarabel the sparse cone; its chordal decomposition splits it).

Prints one line per stage: `stage seconds summary`, flushed as it goes (the caller runs
it under a timeout).
"""
import json
import sys
import time

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

VERBOSE = False
P_DG, P_LINE, NU_LINE, C1, C_LINK, ALPHA, ETA, GAMMA_BAR, EPS = 0.1, 0.01, -0.01, 1.0, 1.0, 1.0, 1e12, 1e8, 1e-8


def clarabel(tol, max_iter):
    return dict(solver=cp.CLARABEL, tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol, max_iter=max_iter)


def lines_stage(g):
    out = []
    for ln in g["lines"]:
        p, rho = cp.Variable(), cp.Variable()
        m = cp.bmat([[2 * p * ln["r"] / ln["l"] - rho, -p / ln["l"] + 0.5],
                     [-p / ln["l"] + 0.5, cp.Constant(-NU_LINE)]])
        cp.Problem(cp.Maximize(rho), [m >> 0, p >= 0]).solve(**clarabel(1e-10, 100))
        out.append((NU_LINE, float(rho.value)))
    return out


def local_stage(g):
    cons, obj, vs = [], 0, []
    for dg in g["dgs"]:
        y = 1.0 / dg["load"]["r"] if dg["load"].get("r") else 0.0
        c, l, r = dg["c_t"], dg["l_t"], dg["r_t"]
        a = np.array([[-y / c, 1 / c, 0], [-1 / l, -r / l, 0], [1, 0, 0]])
        b = np.array([[0], [1 / l], [0]])
        p00, p11, p22, p02, k1, k3, nu, rt = (cp.Variable() for _ in range(8))
        z = cp.Constant(0.0)
        P = cp.bmat([[p00, z, p02], [z, p11, z], [p02, z, p22]])
        K = cp.bmat([[k1, z, k3]])
        ap = a @ P + b @ K
        he = ap + ap.T
        i3 = np.eye(3)
        off = -i3 + P / 2
        m = cp.bmat([[rt * i3, P, np.zeros((3, 3))], [P, -he, off], [np.zeros((3, 3)), off.T, -nu * i3]])
        cons += [(m + m.T) / 2 - EPS * np.eye(9) >> 0, P - EPS * i3 >> 0]
        obj = obj + rt - nu
        vs.append((P, K, nu, rt))
    cp.Problem(cp.Minimize(obj), cons).solve(**clarabel(1e-9, 200))
    out = []
    for P, K, nu, rt in vs:
        kk = np.array(K.value).reshape(1, 3) @ np.linalg.inv(np.array(P.value))
        out.append(dict(kp=kk[0, 0], ki=kk[0, 2], nu=float(nu.value), rho=1.0 / float(rt.value)))
    return out


def global_stage(g, local, lines):
    n, nl = len(g["dgs"]), len(g["lines"])
    ids = {d["id"]: i for i, d in enumerate(g["dgs"])}
    B = np.zeros((n, nl))
    for k, ln in enumerate(g["lines"]):
        B[ids[ln["from"]], k] += 1
        B[ids[ln["to"]], k] -= 1
    rated = np.array([d["p_rated"] / g["v_nominal"] for d in g["dgs"]])
    nx, nz, nw = 3 * n, 3 * n + nl, 2 * n + nl
    xp = np.repeat([-P_DG * lo["nu"] for lo in local], 3)
    x12 = np.repeat([-1 / (2 * lo["nu"]) for lo in local], 3)
    xp22 = np.repeat([-P_DG * lo["rho"] for lo in local], 3)
    xbar = np.array([-P_LINE * nu for nu, _ in lines])
    xbar12 = np.array([-1 / (2 * nu) for nu, _ in lines])
    xbar22 = np.array([-P_LINE * rho for _, rho in lines])
    cbar, c = np.zeros((nx, nl)), np.zeros((nl, nx))
    ec, ebar = np.zeros((nx, nw)), np.zeros((nl, nw))
    for i, dg in enumerate(g["dgs"]):
        cbar[3 * i, :] = -B[i, :] / dg["c_t"]
        c[:, 3 * i] = B[i, :]
        ec[3 * i, 2 * i] = 1 / dg["c_t"]
        ec[3 * i + 1, 2 * i + 1] = 1 / dg["l_t"]
    for k in range(nl):
        ebar[k, 2 * n + k] = 1.0
    phys = {(min(ids[ln["from"]], ids[ln["to"]]), max(ids[ln["from"]], ids[ln["to"]])) for ln in g["lines"]}
    pairs = [(i, j) for i in range(n) for j in range(n) if i == j or (min(i, j), max(i, j)) in phys]
    q = cp.Variable(len(pairs))
    rows = [(3 * j + 1) * nx + (3 * i + 1) for i, j in pairs]  # column-major (order='F')
    S = sp.csr_matrix((np.ones(len(pairs)), (rows, range(len(pairs)))), shape=(nx * nx, len(pairs)))
    Q = cp.reshape(S @ q, (nx, nx), order="F")
    gam, s = cp.Variable(), cp.Variable()
    D = np.diag
    x21xp, xb21xb = D(xp * x12), D(xbar * xbar12)
    hc = np.vstack([np.eye(nx), np.zeros((nl, nx))])
    hb = np.vstack([np.zeros((nx, nl)), np.eye(nl)])
    b15, b16, b24, b26 = D(xp) @ cbar, D(xp) @ ec, D(xbar) @ c, D(xbar) @ ebar
    qtx = Q.T @ D(x12)
    b44 = -(qtx + qtx.T) - D(xp22)
    b45 = -(x21xp @ cbar) - c.T @ xb21xb
    b46 = -(x21xp @ ec)
    b55, b56 = -D(xbar22), -(xb21xb @ ebar)
    Z = lambda r, k: np.zeros((r, k))
    W = cp.bmat([
        [D(xp), Z(nx, nl), Z(nx, nz), Q, b15, b16],
        [Z(nl, nx), D(xbar), Z(nl, nz), b24, Z(nl, nl), b26],
        [Z(nz, nx), Z(nz, nl), np.eye(nz), hc, hb, Z(nz, nw)],
        [Q.T, b24.T, hc.T, b44, b45, b46],
        [b15.T, Z(nl, nl), hb.T, b45.T, b55, b56],
        [b16.T, b26.T, Z(nw, nz), b46.T, b56.T, gam * np.eye(nw)],
    ])
    dim = W.shape[0]
    cost = sum(C_LINK * cp.abs(q[k]) for k, (i, j) in enumerate(pairs) if i != j)
    cons = [(W + W.T) / 2 + (s - EPS) * np.eye(dim) >> 0, s >= 0, dim * s <= ETA, gam >= 0, gam <= GAMMA_BAR]
    for i in range(n):
        cons.append(sum(q[k] * rated[j] for k, (ii, j) in enumerate(pairs) if ii == i) == 0)
    prob = cp.Problem(cp.Minimize(cost + C1 * gam + ALPHA * dim * s), cons)
    prob.solve(**clarabel(1e-8, 300), verbose=VERBOSE)
    return dict(dim=dim, status=prob.status, gamma=float(np.sqrt(max(gam.value, 0))), slack_trace=float(dim * s.value))


def main():
    g = json.load(open(sys.argv[1]))
    t = time.perf_counter()
    lines = lines_stage(g)
    rb = [r for _, r in lines]
    print(f"lines {time.perf_counter() - t:.3f} rho_bar in [{min(rb):.4e}, {max(rb):.4e}]", flush=True)
    t = time.perf_counter()
    local = local_stage(g)
    kp = [lo["kp"] for lo in local]
    nu = [lo["nu"] for lo in local]
    print(f"local {time.perf_counter() - t:.3f} kP in [{min(kp):.3e}, {max(kp):.3e}], nu in [{min(nu):.3e}, {max(nu):.3e}]",
          flush=True)
    t = time.perf_counter()
    r = global_stage(g, local, lines)
    print(f"global {time.perf_counter() - t:.3f} {r['dim']}x{r['dim']} W: {r['status']}, gamma = {r['gamma']:.4e}, "
          f"tr(s_W) = {r['slack_trace']:.3e}", flush=True)


if __name__ == "__main__":
    main()
