"""An independent reference for the FMU with converter limits: the closed loop of
fmu/src/model/mod.rs and the limits of fmu/src/model/limits.rs, written here from the
equations of their documentation alone (no FMU code), integrated with scipy's Radau
(rtol 1e-10) segment by segment, with event location at every switching surface, the
constant-power loads' V = V_th included.

State x = [V_i, I_ti, v_i per DG; I_l per line; z_i per DG; delta].

Loads: I_L,i(V) = Y_i V + Ib_i + P_i g(V),  g(V) = 1/V for V >= V_th, V / V_th^2 below
(continuous at V_th = cpl.V_th, 0.7 v_nominal by default).

Unlimited command (paper's controller, `dissipativity`):
    V*_ri = V_ri + s2 (z_i - p_i),  p_i = sum_j kp_ij (y_i - y_j),  y_i = I_ti / Ir_i
    c_i = sS (V*_ri + R_i Ir_i Is) + sL (kP_i (V_i - V*_ri) + kI_i v_i)
          + sG sum_j k_ij (y_j - y_i)
droop:
    V*_i = Vnom - d_i I_ti + delta,   c_i = sS V*_i + sL (kP_i (V_i - V*_i) + kI_i v_i)

Limits, per DG (u+- = V_i +- R_i imax_i - wc_i, Rc_i = L_i / tau_c - R_i):
    free : u = c          (0 <= c <= vin)     above: u = vin (c > vin)   below: u = 0 (c < 0)
    high : I = imax, min(c, vin) > u+ ; u = clip(u+ - Rc (I - imax), 0, vin)
    low  : I = -imax, max(c, 0) < u- ; u = clip(u- - Rc (I + imax), 0, vin)
    L_i I_ti' = -V_i - R_i I_ti + u_i + wc_i
Back-calculation with excess e_i = c_i - u_i and T_i = <DG>.T_aw: the design's
limits.anti_windup.t_aw, else the rule (L6) T_i = clip(0.05 |1 - kP_i| / |kI_i|, 5e-4, 1):
    v_i'   = sL (V_i - V*_ri) - sL e_i / (beta_v T_i),     beta_v = sL kI_i
    z_i'   = -s2 e_sh_i - (rho_i - mean rho),  e_sh_i = sum_j k_ij (y_i - y_j),
             rho_i = e_i / (beta_z T_i), beta_z = dc_i/dz_i
(k_ij, kp_ij the sharing layer's per-link gains, sharing_gains.py)
    delta' = sG kavg (Vnom - mean V) * mean_i phi_i,   phi_i = clip((imax_i - |I_ti|) / (eps imax_i), 0, 1)
    (eps = 0.05: droop's common restoration runs only while the converters have headroom;
    delta is not tracked)
Surfaces (each mode is left when one crosses 0): free: c, vin - c, imax - I, I + imax;
above: c - vin and the current ones; below: -c and the current ones; high: c - u+,
vin - u+ (exit), u+ - Rc (I - imax) (the clamp); low: u- - c, u- (exit), the clamp.
A surface the state is already beyond (value < 0, after a limit that could not be held)
and not moving further out does not switch the mode: the state is returning into it.

Inputs are tuples (Y, Ib, wv, wc, wl) or (Y, Ib, wv, wc, wl, P).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from sharing_gains import sharing_gains
from test_fmu_trajectories import Reference

TAU_C = 5e-4
AW_EXIT_FRACTION = 0.05  # T_aw = 0.05 |1 - kP| / |kI| within [TAU_C, 1 s]
BAND = 0.05
FREE, ABOVE, BELOW, HIGH, HIGH_FLOOR, LOW, LOW_CEIL = range(7)


class LimitedLoop(Reference):
    def __init__(self, design, vin=None, imax=None, droop=False, layers=None, secondary=None):
        m = design["microgrid"]
        # the plant data, references and gains, read as the ideal converters' reference does
        Reference.__init__(self, design)
        n, L = self.n, self.L
        vn = m["v_nominal"]
        self.vin = np.array(vin if vin is not None else [g.get("v_in", 2.5 * vn) for g in m["dgs"]])
        self.imax = np.array(imax if imax is not None else
                             [g.get("i_max", 1.5 * g["p_rated"] / vn) for g in m["dgs"]])
        self.Rc = np.maximum(self.Lt / TAU_C - self.R, 0.0)
        aw = (design.get("limits") or {}).get("anti_windup")
        if aw is not None:
            self.T = np.array(aw["t_aw"], dtype=float)
        else:
            with np.errstate(divide="ignore"):
                self.T = np.clip(AW_EXIT_FRACTION * np.abs(1 - self.kp) / np.abs(self.ki), TAU_C, 1.0)
        self.vth = 0.7 * vn
        self.droop = droop
        self.vnom = vn
        self.d = 0.5 * (vn - m["v_min"]) / self.Ir
        self.kavg = 5.0
        # the secondary layer's gains k_ij, kp_ij (sharing_gains.py): the design's
        # secondary block (or `secondary`), else FMU-INTERFACE.md's defaults
        self.K2, self.KP2 = sharing_gains(design, secondary)
        self.layers = dict(steady_state=True, local=True, distributed=True, secondary=False)
        self.layers.update(layers or {})
        self.dim = 4 * n + L + 1

    # ---- state slices
    def parts(self, x):
        n, L = self.n, self.L
        V, I, v = x[0:3 * n:3], x[1:3 * n:3], x[2:3 * n:3]
        Il = x[3 * n:3 * n + L]
        z = x[3 * n + L:4 * n + L]
        return V, I, v, Il, z, x[-1]

    def switches(self):
        ly = self.layers
        return (float(ly["steady_state"]), float(ly["local"]), float(ly["distributed"]),
                float(ly["secondary"]) if not self.droop else 0.0)

    def command(self, x):
        """Unlimited commands c and the references V*."""
        sS, sL, sG, s2 = self.switches()
        V, I, v, Il, z, delta = self.parts(x)
        y = I / self.Ir
        # the local layer's current feedback kC (I_ti − I_rated,i I_s), in both modes
        fb = self.kc * (I - self.Ir * self.Is)
        if self.droop:
            vref = self.vnom - self.d * I + delta
            c = sS * vref + sL * (self.kp * (V - vref) + self.ki * v + fb)
        else:
            e = (self.KP2 * (y[:, None] - y[None, :])).sum(axis=1)
            vref = self.Vr + s2 * (z - e)
            ug = (self.K * (y[None, :] - y[:, None])).sum(axis=1)
            c = sS * (vref + self.R * self.Ir * self.Is) + sL * (self.kp * (V - vref) + self.ki * v + fb) + sG * ug
        return c, vref

    def betas(self):
        """dc_i/dv_i and dc_i/dz_i (from the command above)."""
        sS, sL, sG, s2 = self.switches()
        alpha = sS - sL * self.kp
        b_v = sL * self.ki
        b_z = np.zeros(self.n) if self.droop else alpha * s2
        return b_v, b_z

    def holding(self, x, wc, sign):
        V, I = x[0:3 * self.n:3], x[1:3 * self.n:3]
        return V + sign * self.R * self.imax - wc

    def applied(self, x, c, modes, wc):
        V, I = x[0:3 * self.n:3], x[1:3 * self.n:3]
        up, um = self.holding(x, wc, 1.0), self.holding(x, wc, -1.0)
        u = np.empty(self.n)
        for i, md in enumerate(modes):
            if md == FREE:
                u[i] = c[i]
            elif md == ABOVE:
                u[i] = self.vin[i]
            elif md == BELOW:
                u[i] = 0.0
            elif md in (HIGH, HIGH_FLOOR):
                u[i] = np.clip(up[i] - self.Rc[i] * (I[i] - self.imax[i]), 0.0, self.vin[i])
            else:
                u[i] = np.clip(um[i] - self.Rc[i] * (I[i] + self.imax[i]), 0.0, self.vin[i])
        return u

    def loads(self, inp):
        """(Y, Ib, wv, wc, wl, P) of an input tuple with or without P."""
        return tuple(inp) if len(inp) == 6 else tuple(inp) + (np.zeros(self.n),)

    def cpl_current(self, V, P):
        g = np.where(V >= self.vth, 1.0 / np.where(V >= self.vth, V, 1.0), V / self.vth ** 2)
        return P * g

    def rhs(self, x, modes, inp):
        Y, Ib, wv, wc, wl, P = self.loads(inp)
        n, L = self.n, self.L
        sS, sL, sG, s2 = self.switches()
        V, I, v, Il, z, delta = self.parts(x)
        c, vref = self.command(x)
        u = self.applied(x, c, modes, wc)
        ex = c - u
        b_v, b_z = self.betas()
        dx = np.zeros(self.dim)
        net = self.B @ Il
        dx[0:3 * n:3] = (I - Y * V - Ib - self.cpl_current(V, P) - net + wv) / self.C
        dx[1:3 * n:3] = (-V - self.R * I + u + wc) / self.Lt
        track_v = np.where(b_v != 0, ex / np.where(b_v != 0, b_v, 1.0) / self.T, 0.0)
        dx[2:3 * n:3] = sL * (V - vref) - sL * track_v
        dx[3 * n:3 * n + L] = (-self.Rl * Il + self.B.T @ V + wl) / self.Ll
        if not self.droop and s2:
            y = I / self.Ir
            esh = (self.K2 * (y[:, None] - y[None, :])).sum(axis=1)
            rho = np.where(b_z != 0, ex / np.where(b_z != 0, b_z, 1.0) / self.T, 0.0)
            dx[3 * n + L:4 * n + L] = -s2 * esh - (rho - rho.mean())
        if self.droop and sG:
            dx[-1] = sG * self.kavg * (self.vnom - V.mean()) * self.headroom(I).mean()
        return dx

    def headroom(self, I):
        """Droop's delta gate: phi_i = clip((imax - |I|) / (eps imax), 0, 1)."""
        return np.clip((self.imax - np.abs(I)) / (BAND * self.imax), 0.0, 1.0)

    def cpl_events(self, x0, inp):
        """Events at the constant-power loads' kink V_i = V_th (both directions), except
        where the segment starts on it."""
        P = self.loads(inp)[5]
        out = []
        for i in range(self.n):
            if P[i] == 0 or abs(x0[3 * i] - self.vth) <= 1e-12 * self.vth:
                continue

            def ev(tt, xx, i=i):
                return xx[3 * i] - self.vth
            ev.terminal = True
            out.append(ev)
        return out

    def band_events(self, x0):
        """Events at the kinks of phi, |I_i| = (1 - eps) imax (droop with restoration),
        except those the segment starts on."""
        if not (self.droop and self.switches()[2]):
            return []
        out = []
        for i in range(self.n):
            for sign in (1.0, -1.0):
                edge = (1 - BAND) * self.imax[i]
                g0 = sign * x0[3 * i + 1] - edge
                if abs(g0) <= 1e-12 * self.imax[i]:
                    continue

                def ev(tt, xx, i=i, sign=sign, edge=edge):
                    return sign * xx[3 * i + 1] - edge
                ev.terminal = True
                out.append(ev)
        return out

    # ---- modes and surfaces
    def surfaces(self, x, modes, wc):
        """[(dg, kind, value)] of the surfaces bounding `modes` (value >= 0 inside)."""
        c, _ = self.command(x)
        I = x[1:3 * self.n:3]
        up, um = self.holding(x, wc, 1.0), self.holding(x, wc, -1.0)
        out = []
        for i, md in enumerate(modes):
            vin, imax = self.vin[i], self.imax[i]
            cur = [("Itop", imax - I[i]), ("Ibot", I[i] + imax)]
            if md == FREE:
                out += [(i, "c0", c[i]), (i, "cv", vin - c[i])] + [(i, k, g) for k, g in cur]
            elif md == ABOVE:
                out += [(i, "cv", c[i] - vin)] + [(i, k, g) for k, g in cur]
            elif md == BELOW:
                out += [(i, "c0", -c[i])] + [(i, k, g) for k, g in cur]
            elif md in (HIGH, HIGH_FLOOR):
                fl = up[i] - self.Rc[i] * (I[i] - imax)
                out += [(i, "hc", c[i] - up[i]), (i, "hv", vin - up[i]),
                        (i, "hf", fl if md == HIGH else -fl)]
            else:
                ce = vin - (um[i] - self.Rc[i] * (I[i] + imax))
                out += [(i, "lc", um[i] - c[i]), (i, "l0", um[i]), (i, "lf", ce if md == LOW else -ce)]
        return out

    def sat(self, c, i):
        return ABOVE if c > self.vin[i] else (BELOW if c < 0 else FREE)

    def mode_of(self, x, wc):
        """The mode as a function of the state (the documented rule)."""
        c, _ = self.command(x)
        I = x[1:3 * self.n:3]
        up, um = self.holding(x, wc, 1.0), self.holding(x, wc, -1.0)
        modes = []
        for i in range(self.n):
            imax, vin = self.imax[i], self.vin[i]
            if I[i] >= imax * (1 - 1e-9) and min(c[i], vin) > up[i]:
                fl = up[i] - self.Rc[i] * (I[i] - imax)
                modes.append(HIGH_FLOOR if fl < 0 else HIGH)
            elif I[i] <= -imax * (1 - 1e-9) and max(c[i], 0.0) < um[i]:
                ce = um[i] - self.Rc[i] * (I[i] + imax)
                modes.append(LOW_CEIL if ce > vin else LOW)
            else:
                modes.append(self.sat(c[i], i))
        return modes

    def cross(self, x, modes, i, kind, wc):
        modes = list(modes)
        c, _ = self.command(x)
        I = x[1:3 * self.n:3]
        md = modes[i]
        if kind == "c0":
            modes[i] = BELOW if md == FREE else FREE
        elif kind == "cv":
            modes[i] = ABOVE if md == FREE else FREE
        elif kind == "Itop":
            fl = self.holding(x, wc, 1.0)[i] - self.Rc[i] * (I[i] - self.imax[i])
            modes[i] = HIGH_FLOOR if fl < 0 else HIGH
        elif kind == "Ibot":
            ce = self.holding(x, wc, -1.0)[i] - self.Rc[i] * (I[i] + self.imax[i])
            modes[i] = LOW_CEIL if ce > self.vin[i] else LOW
        elif kind in ("hc", "hv", "lc", "l0"):
            modes[i] = self.sat(c[i], i)
        elif kind == "hf":
            modes[i] = HIGH_FLOOR if md == HIGH else HIGH
        elif kind == "lf":
            modes[i] = LOW_CEIL if md == LOW else LOW
        return modes

    def settle_mode(self, x, modes, inp, eps):
        """Cross every surface the state is on or beyond (g <= eps) and leaving it
        (dg/dt < 0); one it is beyond but returning from is kept (module doc)."""
        wc = inp[3]
        for _ in range(4 * self.n + 4):
            changed = False
            f = self.rhs(x, modes, inp)
            for (i, kind, g) in self.surfaces(x, modes, wc):
                if g > eps:
                    continue
                # rate of g along f, by a tiny forward difference of the linear surface
                h = 1e-9
                g2 = [s for s in self.surfaces(x + h * f, modes, wc) if s[0] == i and s[1] == kind][0][2]
                if (g2 - g) / h < 0:
                    modes = self.cross(x, modes, i, kind, wc)
                    changed = True
                    break
            if not changed:
                return modes
        return modes

    def integrate(self, x0, inp, t_span, t_eval, rtol=1e-10, scale=None):
        """Radau from t_span[0] to t_span[1] with the inputs held; states at t_eval (sorted,
        within the span) and the mode history [(t, modes)]."""
        wc = inp[3]
        scale = scale if scale is not None else np.maximum(np.abs(x0), 1.0)
        atol = rtol * scale
        t, x = t_span[0], np.array(x0, dtype=float)
        modes = self.settle_mode(x, self.mode_of(x, wc), inp, 1e-9)
        history = [(t, list(modes))]
        out = {}
        pending = [te for te in t_eval]
        while t < t_span[1] - 1e-15:
            surf = self.surfaces(x, modes, wc)
            events = []
            for idx, (i, kind, _) in enumerate(surf):
                def ev(tt, xx, i=i, kind=kind, modes=modes):
                    return [s for s in self.surfaces(xx, modes, wc) if s[0] == i and s[1] == kind][0][2]
                ev.terminal = True
                ev.direction = -1
                events.append(ev)
            events += self.band_events(x)
            events += self.cpl_events(x, inp)
            sol = solve_ivp(lambda tt, xx: self.rhs(xx, modes, inp), (t, t_span[1]), x,
                            method="Radau", rtol=rtol, atol=atol, events=events, dense_output=True)
            t_end = sol.t[-1]
            for te in list(pending):
                if te <= t_end + 1e-15:
                    out[te] = sol.sol(te)
                    pending.remove(te)
            if sol.status == 1:
                hit = [k for k, te in enumerate(sol.t_events) if len(te) and k < len(surf)]
                x = sol.y[:, -1]
                t = t_end
                for k in hit:
                    i, kind, _ = surf[k]
                    modes = self.cross(x, modes, i, kind, wc)
                modes = self.settle_mode(x, modes, inp, 1e-9)
                history.append((t, list(modes)))
            else:
                x = sol.y[:, -1]
                t = t_end
        for te in pending:
            out[te] = x
        return out, history, x
