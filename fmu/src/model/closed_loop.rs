//! The closed loop's right-hand side, two ways:
//!
//! * [`Plant::rhs`] evaluates the equations of the module documentation term by term, as
//!   written (the reference the tests hold everything else against);
//! * [`Plant::affine`] assembles the same equations as `x' = A x + c`, everything except the
//!   constant-power current (which the adaptive stepper adds on frozen branches); both
//!   steppers use it.
//!
//! May use: [`super::equations`] (state indices), the parent's types, [`crate::microgrid`].

use super::equations::{int_index, it_index, line_index, v_index};
use super::{ControlMode, Inputs, ModelError, Parameters, PlantData, State};
use crate::microgrid::Microgrid;
use nalgebra::{DMatrix, DVector};

/// The structure of the microgrid the equations need, in the state order of the module
/// documentation. The plant's R, L, C values are parameters ([`PlantData`] in
/// [`Parameters`]); only the controller's own copy of R_t (the design's, in u_iS) is here.
#[derive(Debug, Clone)]
pub(crate) struct Plant {
    pub n: usize,
    pub nl: usize,
    pub dg_ids: Vec<String>,
    pub line_ids: Vec<String>,
    /// The design's converter resistances R_ti (Ω), used by the feedforward u_iS.
    pub r_t_design: Vec<f64>,
    pub i_rated: Vec<f64>,
    /// `(from, to)` DG indices per line: B[from][l] = +1, B[to][l] = −1.
    pub ends: Vec<(usize, usize)>,
}

fn s(on: bool) -> f64 {
    if on {
        1.0
    } else {
        0.0
    }
}

impl Plant {
    pub fn new(m: &Microgrid) -> Plant {
        Plant {
            n: m.n_dgs(),
            nl: m.n_lines(),
            dg_ids: m.dgs.iter().map(|d| d.id.clone()).collect(),
            line_ids: m.lines.iter().map(|l| l.id.clone()).collect(),
            r_t_design: m.dgs.iter().map(|d| d.r_t).collect(),
            i_rated: m.i_rated().iter().copied().collect(),
            ends: m.line_ends(),
        }
    }

    pub fn n_states(&self) -> usize {
        State::len_for(self.n, self.nl)
    }

    /// Index of line l's current I_l in the state vector.
    pub fn iline(&self, l: usize) -> usize {
        line_index(self.n, l)
    }

    pub fn iz(&self, i: usize) -> usize {
        3 * self.n + self.nl + i
    }

    pub fn idelta(&self) -> usize {
        4 * self.n + self.nl
    }

    /// The FMU name of state k (`DG1.V`, `DG1.I_t`, `DG1.v`, `L1.I`, `DG1.z`, `droop.delta`).
    pub fn state_name(&self, k: usize) -> String {
        let dg = |index: fn(usize) -> usize| (0..self.n).find(|&i| index(i) == k);
        if let Some(i) = dg(v_index) {
            format!("{}.V", self.dg_ids[i])
        } else if let Some(i) = dg(it_index) {
            format!("{}.I_t", self.dg_ids[i])
        } else if let Some(i) = dg(int_index) {
            format!("{}.v", self.dg_ids[i])
        } else if let Some(l) = (0..self.nl).find(|&l| self.iline(l) == k) {
            format!("{}.I", self.line_ids[l])
        } else if k < self.idelta() {
            format!("{}.z", self.dg_ids[k - self.iz(0)])
        } else {
            "droop.delta".to_string()
        }
    }

    /// Per-unit currents y_i = I_ti / I_rated,i of a state vector.
    fn per_unit(&self, x: &[f64]) -> Vec<f64> {
        (0..self.n)
            .map(|i| x[it_index(i)] / self.i_rated[i])
            .collect()
    }

    /// The secondary layer's errors `(e_i, p_i) = (Σ_j k_ij (y_i − ŷ_j), Σ_j kp_ij (y_i − ŷ_j))`
    /// over the links that are up, ŷ = `u.y_hat` (the held values) or y (continuous).
    fn sharing_error(&self, p: &Parameters, u: &Inputs, y: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (k, kp) = p.secondary.matrices(self.n, &u.links_up);
        let y_hat = u.y_hat.as_deref().unwrap_or(y);
        (0..self.n)
            .map(|i| {
                (0..self.n).fold((0.0, 0.0), |(e, q), j| {
                    let d = y[i] - y_hat[j];
                    (e + k[(i, j)] * d, q + kp[(i, j)] * d)
                })
            })
            .unzip()
    }

    /// The voltage references the controller tracks: V*_ri (paper's mode) or the droop
    /// reference V*_i (droop mode).
    fn references(&self, p: &Parameters, u: &Inputs, x: &[f64]) -> Vec<f64> {
        match p.mode {
            ControlMode::Dissipativity => {
                let s2 = s(u.layers.secondary);
                let (_, e_p) = self.sharing_error(p, u, &self.per_unit(x));
                (0..self.n)
                    .map(|i| p.v_ref[i] + s2 * (x[self.iz(i)] - e_p[i]))
                    .collect()
            }
            ControlMode::Droop => (0..self.n)
                .map(|i| p.droop.v_nom - p.droop.d[i] * x[it_index(i)] + x[self.idelta()])
                .collect(),
        }
    }

    /// The converter voltage commands u_i, term by term (unlimited: the command c_i of
    /// [`super::limits`]).
    pub fn control(&self, p: &Parameters, u: &Inputs, x: &[f64]) -> Vec<f64> {
        let layers = u.layers;
        let r = self.references(p, u, x);
        let y = self.per_unit(x);
        (0..self.n)
            .map(|i| {
                let v = x[v_index(i)];
                let local = p.kp[i] * (v - r[i])
                    + p.ki[i] * x[int_index(i)]
                    + p.kc[i] * (x[it_index(i)] - self.i_rated[i] * p.i_s);
                match p.mode {
                    ControlMode::Dissipativity => {
                        let u_s = r[i] + self.r_t_design[i] * self.i_rated[i] * p.i_s;
                        let u_g: f64 = (0..self.n)
                            .filter(|&j| j != i)
                            .map(|j| p.k[(i, j)] * (y[j] - y[i]))
                            .sum();
                        s(layers.steady_state) * u_s
                            + s(layers.local) * local
                            + s(layers.distributed) * u_g
                    }
                    ControlMode::Droop => s(layers.steady_state) * r[i] + s(layers.local) * local,
                }
            })
            .collect()
    }

    /// The constant-power load's current P·g(V) (A).
    pub fn cpl_current(p_load: f64, v: f64, v_th: f64) -> f64 {
        if p_load == 0.0 {
            0.0
        } else if v >= v_th {
            p_load / v
        } else {
            p_load * v / (v_th * v_th)
        }
    }

    /// The full right-hand side x' = f(x), written term by term from the equations.
    pub fn rhs(&self, p: &Parameters, u: &Inputs, x: &[f64]) -> Vec<f64> {
        let n = self.n;
        let pd = &p.plant;
        let mut dx = vec![0.0; self.n_states()];
        let ctrl = self.control(p, u, x);
        let r = self.references(p, u, x);
        let mut network = vec![0.0; n]; // Σ_l B_il I_l
        for (l, &(from, to)) in self.ends.iter().enumerate() {
            network[from] += x[self.iline(l)];
            network[to] -= x[self.iline(l)];
        }
        for i in 0..n {
            let v = x[v_index(i)];
            let load =
                u.load_y[i] * v + u.load_i[i] + Self::cpl_current(u.load_p[i], v, p.cpl_v_th);
            dx[v_index(i)] = (x[it_index(i)] - load - network[i] + u.w_v[i]) / pd.c_t[i];
            dx[it_index(i)] = (-v - pd.r_t[i] * x[it_index(i)] + ctrl[i] + u.w_c[i]) / pd.l_t[i];
            dx[int_index(i)] = s(u.layers.local) * (v - r[i]);
        }
        for (l, &(from, to)) in self.ends.iter().enumerate() {
            let drive = x[v_index(from)] - x[v_index(to)];
            dx[self.iline(l)] =
                (-pd.line_r[l] * x[self.iline(l)] + drive + u.w_line[l]) / pd.line_l[l];
        }
        match p.mode {
            ControlMode::Dissipativity => {
                let (e, _) = self.sharing_error(p, u, &self.per_unit(x));
                let s2 = s(u.layers.secondary);
                for (i, e_i) in e.iter().enumerate() {
                    dx[self.iz(i)] = -s2 * e_i;
                }
            }
            ControlMode::Droop => {
                let v_avg = (0..n).map(|i| x[v_index(i)]).sum::<f64>() / n as f64;
                dx[self.idelta()] =
                    s(u.layers.distributed) * p.droop.k_avg * (p.droop.v_nom - v_avg);
            }
        }
        dx
    }

    /// `x' = A x + c` for everything except the constant-power loads.
    #[allow(non_snake_case)]
    pub fn affine(&self, p: &Parameters, u: &Inputs) -> (DMatrix<f64>, DVector<f64>) {
        let A = self.matrix(p, u);
        let c = self.constant(p, u);
        (A, c)
    }

    /// The state matrix A (depends on gains, Y, layers, mode; not on references or disturbances).
    #[allow(non_snake_case)]
    pub fn matrix(&self, p: &Parameters, u: &Inputs) -> DMatrix<f64> {
        let n = self.n;
        let ns = self.n_states();
        let mut A = DMatrix::zeros(ns, ns);
        let pd = &p.plant;
        let layers = u.layers;
        let (s_s, s_l, s_g, s_2) = (
            s(layers.steady_state),
            s(layers.local),
            s(layers.distributed),
            s(layers.secondary),
        );
        for i in 0..n {
            A[(v_index(i), v_index(i))] = -u.load_y[i] / pd.c_t[i];
            A[(v_index(i), it_index(i))] = 1.0 / pd.c_t[i];
        }
        for (l, &(from, to)) in self.ends.iter().enumerate() {
            let row = self.iline(l);
            A[(v_index(from), row)] -= 1.0 / pd.c_t[from];
            A[(v_index(to), row)] += 1.0 / pd.c_t[to];
            A[(row, row)] = -pd.line_r[l] / pd.line_l[l];
            A[(row, v_index(from))] += 1.0 / pd.line_l[l];
            A[(row, v_index(to))] -= 1.0 / pd.line_l[l];
        }
        match p.mode {
            ControlMode::Dissipativity => {
                // the sharing errors' coefficients on I_t: e = E I_t (+ const), p = P I_t
                // (+ const); with the continuous exchange E_ij = L_ij / I_rated,j (L the
                // Laplacian of the integral gains k_ij), with held values ŷ only the own
                // diagonal d_i / I_rated,i stays (the neighbours' part is in `constant`)
                let (e, q) = self.sharing_coefficients(p, u);
                for i in 0..n {
                    let lt = pd.l_t[i];
                    // u_i = α_i V*_ri + s_S R I_r I_s + s_L kP V_i + s_L kI v_i + s_G (M I_t)_i
                    let alpha = s_s - s_l * p.kp[i];
                    A[(it_index(i), v_index(i))] = (s_l * p.kp[i] - 1.0) / lt;
                    A[(it_index(i), it_index(i))] += (s_l * p.kc[i] - pd.r_t[i]) / lt;
                    A[(it_index(i), int_index(i))] = s_l * p.ki[i] / lt;
                    for j in 0..n {
                        if j != i {
                            let kij = s_g * p.k[(i, j)];
                            A[(it_index(i), it_index(j))] += kij / self.i_rated[j] / lt;
                            A[(it_index(i), it_index(i))] -= kij / self.i_rated[i] / lt;
                        }
                        let shift = s_2 * q[(i, j)];
                        A[(it_index(i), it_index(j))] -= alpha * shift / lt;
                        A[(int_index(i), it_index(j))] += s_l * shift;
                        A[(self.iz(i), it_index(j))] = -s_2 * e[(i, j)];
                    }
                    A[(it_index(i), self.iz(i))] = alpha * s_2 / lt;
                    A[(int_index(i), v_index(i))] = s_l;
                    A[(int_index(i), self.iz(i))] = -s_l * s_2;
                }
            }
            ControlMode::Droop => {
                let d = &p.droop;
                for i in 0..n {
                    let lt = pd.l_t[i];
                    // u_i = α_i V*_i + s_L kP V_i + s_L kI v_i, V*_i = V_nom − d_i I_ti + δ
                    let alpha = s_s - s_l * p.kp[i];
                    A[(it_index(i), v_index(i))] = (s_l * p.kp[i] - 1.0) / lt;
                    A[(it_index(i), it_index(i))] =
                        (s_l * p.kc[i] - pd.r_t[i] - alpha * d.d[i]) / lt;
                    A[(it_index(i), int_index(i))] = s_l * p.ki[i] / lt;
                    A[(it_index(i), self.idelta())] = alpha / lt;
                    A[(int_index(i), v_index(i))] = s_l;
                    A[(int_index(i), it_index(i))] = s_l * d.d[i];
                    A[(int_index(i), self.idelta())] = -s_l;
                    A[(self.idelta(), v_index(i))] = -s_g * d.k_avg / n as f64;
                }
            }
        }
        A
    }

    /// The constant term c (loads' constant currents, references, disturbances, and the
    /// held neighbours' values ŷ of the secondary layer: `c = c₀ + B ŷ`, B of
    /// [`Plant::exchange_matrix`]).
    pub fn constant(&self, p: &Parameters, u: &Inputs) -> DVector<f64> {
        let n = self.n;
        let mut c = DVector::zeros(self.n_states());
        let pd = &p.plant;
        let layers = u.layers;
        let (s_s, s_l, s_g, s_2) = (
            s(layers.steady_state),
            s(layers.local),
            s(layers.distributed),
            s(layers.secondary),
        );
        // Σ_j kp_ij ŷ_j and Σ_j k_ij ŷ_j: the held values' part of V*_ri and of z_i'
        let held: Option<(Vec<f64>, Vec<f64>)> = match (&u.y_hat, p.mode) {
            (Some(y_hat), ControlMode::Dissipativity) => {
                let (k, kp) = p.secondary.matrices(n, &u.links_up);
                Some(
                    (0..n)
                        .map(|i| {
                            (0..n).fold((0.0, 0.0), |(a, b), j| {
                                (a + kp[(i, j)] * y_hat[j], b + k[(i, j)] * y_hat[j])
                            })
                        })
                        .unzip(),
                )
            }
            _ => None,
        };
        for i in 0..n {
            c[v_index(i)] = (-u.load_i[i] + u.w_v[i]) / pd.c_t[i];
            let alpha = s_s - s_l * p.kp[i];
            let (reference, feedforward) = match p.mode {
                ControlMode::Dissipativity => (
                    p.v_ref[i] + held.as_ref().map_or(0.0, |(shift, _)| s_2 * shift[i]),
                    s_s * self.r_t_design[i] * self.i_rated[i] * p.i_s,
                ),
                ControlMode::Droop => (p.droop.v_nom, 0.0),
            };
            // the current feedback's constant part, −kC I_tE (both modes)
            let offset = -s_l * p.kc[i] * self.i_rated[i] * p.i_s;
            c[it_index(i)] = (alpha * reference + feedforward + offset + u.w_c[i]) / pd.l_t[i];
            c[int_index(i)] = -s_l * reference;
        }
        for l in 0..self.nl {
            c[self.iline(l)] = u.w_line[l] / pd.line_l[l];
        }
        if let Some((_, rate)) = &held {
            for (i, r) in rate.iter().enumerate() {
                c[self.iz(i)] = s_2 * r;
            }
        }
        if p.mode == ControlMode::Droop {
            c[self.idelta()] = s_g * p.droop.k_avg * p.droop.v_nom;
        }
        c
    }

    /// The coefficients `(E, P)` of the sharing errors on the converter currents:
    /// `e_i = Σ_j E_ij I_tj + …`, `p_i = Σ_j P_ij I_tj + …` (see [`Plant::matrix`]).
    fn sharing_coefficients(&self, p: &Parameters, u: &Inputs) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.n;
        let continuous = u.y_hat.is_none();
        let (k, kp) = p.secondary.matrices(n, &u.links_up);
        let coefficients = |g: &DMatrix<f64>| {
            let mut e = DMatrix::<f64>::zeros(n, n);
            for i in 0..n {
                for j in (0..n).filter(|&j| j != i) {
                    e[(i, i)] += g[(i, j)] / self.i_rated[i];
                    if continuous {
                        e[(i, j)] -= g[(i, j)] / self.i_rated[j];
                    }
                }
            }
            e
        };
        (coefficients(&k), coefficients(&kp))
    }

    /// `B = ∂c/∂ŷ` (n_states × N): how the held neighbours' values enter `x' = A x + c`
    /// (the z_i, I_ti and v_i rows, through Σ_j k_ij ŷ_j and the reference shift
    /// Σ_j kp_ij ŷ_j; zero in droop mode).
    #[allow(non_snake_case)]
    pub fn exchange_matrix(&self, p: &Parameters, u: &Inputs) -> DMatrix<f64> {
        let n = self.n;
        let mut B = DMatrix::zeros(self.n_states(), n);
        if p.mode != ControlMode::Dissipativity || !u.layers.secondary {
            return B;
        }
        let (s_s, s_l) = (s(u.layers.steady_state), s(u.layers.local));
        let (k, kp) = p.secondary.matrices(n, &u.links_up);
        for i in 0..n {
            let alpha = s_s - s_l * p.kp[i];
            for j in (0..n).filter(|&j| j != i) {
                B[(it_index(i), j)] = alpha * kp[(i, j)] / p.plant.l_t[i];
                B[(int_index(i), j)] = -s_l * kp[(i, j)];
                B[(self.iz(i), j)] = k[(i, j)];
            }
        }
        B
    }

    // ---- validation ---------------------------------------------------------------------

    fn check_len(&self, name: &str, got: usize, expected: usize) -> Result<(), ModelError> {
        if got == expected {
            Ok(())
        } else {
            Err(ModelError::BadLength {
                name: name.to_string(),
                expected,
                got,
            })
        }
    }

    fn finite(name: impl FnOnce() -> String, value: f64) -> Result<(), ModelError> {
        if value.is_finite() {
            Ok(())
        } else {
            Err(ModelError::NonFinite {
                name: name(),
                value,
            })
        }
    }

    fn finite_non_negative(name: impl Fn() -> String, value: f64) -> Result<(), ModelError> {
        Self::finite(&name, value)?;
        if value < 0.0 {
            return Err(ModelError::Negative {
                name: name(),
                value,
            });
        }
        Ok(())
    }

    /// Refuse inputs of the wrong length.
    pub fn input_shapes(&self, u: &Inputs) -> Result<(), ModelError> {
        let n = self.n;
        self.check_len("load.Y", u.load_y.len(), n)?;
        self.check_len("load.I", u.load_i.len(), n)?;
        self.check_len("load.P", u.load_p.len(), n)?;
        self.check_len("w_v", u.w_v.len(), n)?;
        self.check_len("w_c", u.w_c.len(), n)?;
        self.check_len("line w", u.w_line.len(), self.nl)?;
        if let Some(y_hat) = &u.y_hat {
            self.check_len("y_hat", y_hat.len(), n)?;
        }
        Ok(())
    }

    /// Refuse link switches that do not match the links: one per link of
    /// [`super::SecondaryGains::links`], or none (every link up).
    pub fn switch_shapes(&self, p: &Parameters, u: &Inputs) -> Result<(), ModelError> {
        if u.links_up.is_empty() {
            return Ok(());
        }
        self.check_len("comm.<a>.<b>.up", u.links_up.len(), p.secondary.links.len())
    }

    /// Refuse parameters of the wrong shape.
    pub fn parameter_shapes(&self, p: &Parameters) -> Result<(), ModelError> {
        let n = self.n;
        self.check_len("V_ref", p.v_ref.len(), n)?;
        self.check_len("kP", p.kp.len(), n)?;
        self.check_len("kI", p.ki.len(), n)?;
        self.check_len("kC", p.kc.len(), n)?;
        self.check_len("k (rows)", p.k.nrows(), n)?;
        self.check_len("k (columns)", p.k.ncols(), n)?;
        self.check_len("droop.d", p.droop.d.len(), n)?;
        self.check_len("R_t", p.plant.r_t.len(), n)?;
        self.check_len("L_t", p.plant.l_t.len(), n)?;
        self.check_len("C_t", p.plant.c_t.len(), n)?;
        self.check_len("line R", p.plant.line_r.len(), self.nl)?;
        self.check_len("line L", p.plant.line_l.len(), self.nl)?;
        self.check_len("v_in", p.limits.v_in.len(), n)?;
        self.check_len("i_max", p.limits.i_max.len(), n)
    }

    /// Refuse a state of the wrong shape.
    pub fn state_shapes(&self, x: &State) -> Result<(), ModelError> {
        let n = self.n;
        self.check_len("state V", x.v.len(), n)?;
        self.check_len("state I_t", x.i_t.len(), n)?;
        self.check_len("state v", x.v_int.len(), n)?;
        self.check_len("state line I", x.i_line.len(), self.nl)?;
        self.check_len("state z", x.z.len(), n)
    }

    /// Refuse inputs of the wrong length, non-finite values, a negative conductance (the
    /// constant-current and constant-power loads take either sign: negative = injection).
    pub fn check_inputs(&self, u: &Inputs) -> Result<(), ModelError> {
        self.input_shapes(u)?;
        for (i, id) in self.dg_ids.iter().enumerate() {
            Self::finite_non_negative(|| format!("{id}.load.Y"), u.load_y[i])?;
            Self::finite(|| format!("{id}.load.I"), u.load_i[i])?;
            Self::finite(|| format!("{id}.load.P"), u.load_p[i])?;
            Self::finite(|| format!("{id}.w_v"), u.w_v[i])?;
            Self::finite(|| format!("{id}.w_c"), u.w_c[i])?;
        }
        for (l, id) in self.line_ids.iter().enumerate() {
            Self::finite(|| format!("{id}.w"), u.w_line[l])?;
        }
        if let Some(y_hat) = &u.y_hat {
            for (i, id) in self.dg_ids.iter().enumerate() {
                Self::finite(|| format!("{id}.y_hat"), y_hat[i])?;
            }
        }
        Ok(())
    }

    /// Refuse parameters of the wrong shape or non-finite values.
    pub fn check_parameters(&self, p: &Parameters) -> Result<(), ModelError> {
        self.parameter_shapes(p)?;
        for (i, id) in self.dg_ids.iter().enumerate() {
            Self::finite(|| format!("{id}.V_ref"), p.v_ref[i])?;
            Self::finite(|| format!("{id}.kP"), p.kp[i])?;
            Self::finite(|| format!("{id}.kI"), p.ki[i])?;
            Self::finite(|| format!("{id}.kC"), p.kc[i])?;
            Self::finite(|| format!("{id}.droop.d"), p.droop.d[i])?;
            for (j, jd) in self.dg_ids.iter().enumerate() {
                Self::finite(|| format!("{id}.k.{jd}"), p.k[(i, j)])?;
            }
        }
        self.check_links(p)?;
        Self::finite(|| "I_s".to_string(), p.i_s)?;
        p.exchange.check()?;
        Self::finite(|| "droop.V_nom".to_string(), p.droop.v_nom)?;
        Self::finite(|| "droop.k_avg".to_string(), p.droop.k_avg)?;
        Self::finite_positive(|| "cpl.V_th".to_string(), p.cpl_v_th)?;
        self.check_plant(&p.plant)?;
        p.limits.check(&self.dg_ids)
    }

    /// Refuse a secondary link that does not join two different DGs, a pair twice, or
    /// gains that are not finite (named `secondary.links[k]`).
    fn check_links(&self, p: &Parameters) -> Result<(), ModelError> {
        let links = &p.secondary.links;
        for (k, l) in links.iter().enumerate() {
            let name = || format!("secondary.links[{k}]");
            let bad = |rule: String, value: f64| ModelError::OutOfRange {
                name: name(),
                rule,
                value,
            };
            if l.i >= self.n || l.j >= self.n || l.i == l.j {
                return Err(bad(
                    format!(
                        "must join two different DGs of {} (got {} and {})",
                        self.n, l.i, l.j
                    ),
                    l.i.max(l.j) as f64,
                ));
            }
            if links[..k]
                .iter()
                .any(|m| (m.i.min(m.j), m.i.max(m.j)) == (l.i.min(l.j), l.i.max(l.j)))
            {
                return Err(bad("must not join a pair twice".to_string(), k as f64));
            }
            Self::finite(|| format!("{}.k", name()), l.k)?;
            Self::finite(|| format!("{}.k_p", name()), l.k_p)?;
        }
        Ok(())
    }

    /// Refuse plant data that is not finite and > 0.
    fn check_plant(&self, pd: &PlantData) -> Result<(), ModelError> {
        for (i, id) in self.dg_ids.iter().enumerate() {
            Self::finite_positive(|| format!("{id}.R_t"), pd.r_t[i])?;
            Self::finite_positive(|| format!("{id}.L_t"), pd.l_t[i])?;
            Self::finite_positive(|| format!("{id}.C_t"), pd.c_t[i])?;
        }
        for (l, id) in self.line_ids.iter().enumerate() {
            Self::finite_positive(|| format!("{id}.R"), pd.line_r[l])?;
            Self::finite_positive(|| format!("{id}.L"), pd.line_l[l])?;
        }
        Ok(())
    }

    fn finite_positive(name: impl Fn() -> String, value: f64) -> Result<(), ModelError> {
        Self::finite(&name, value)?;
        if value <= 0.0 {
            return Err(ModelError::OutOfRange {
                name: name(),
                rule: "must be > 0".to_string(),
                value,
            });
        }
        Ok(())
    }

    /// Refuse a state of the wrong shape or with non-finite entries.
    pub fn check_state(&self, x: &State) -> Result<(), ModelError> {
        self.state_shapes(x)?;
        for (i, id) in self.dg_ids.iter().enumerate() {
            Self::finite(|| format!("{id}.V"), x.v[i])?;
            Self::finite(|| format!("{id}.I_t"), x.i_t[i])?;
            Self::finite(|| format!("{id}.v"), x.v_int[i])?;
            Self::finite(|| format!("{id}.z"), x.z[i])?;
        }
        for (l, id) in self.line_ids.iter().enumerate() {
            Self::finite(|| format!("{id}.I"), x.i_line[l])?;
        }
        Self::finite(|| "droop.delta".to_string(), x.delta)?;
        Ok(())
    }
}
