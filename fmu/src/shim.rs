//! TEMPORARY compile shim for the model-core API (branch `fmu-model`); deleted at the merge.
#![allow(missing_docs, clippy::needless_range_loop)]

use crate::design::Design;
use crate::microgrid::Microgrid;
use crate::model::{ControlMode, Inputs, Layers, Outputs, Parameters, State};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("{name} must have {expected} entries, got {got}")]
    BadLength {
        name: String,
        expected: usize,
        got: usize,
    },
    #[error("integration failed {t} s into a step of {h} s: {reason}")]
    Diverged { t: f64, h: f64, reason: String },
}

#[derive(Debug, Clone, Copy)]
pub struct StepStats {
    pub substeps: usize,
}

impl Inputs {
    pub fn from_microgrid(m: &Microgrid) -> Inputs {
        Inputs {
            load_y: m.dgs.iter().map(|d| d.load.conductance()).collect(),
            load_i: m.dgs.iter().map(|d| d.load.i).collect(),
            load_p: m.dgs.iter().map(|d| d.load.p).collect(),
            w_v: vec![0.0; m.n_dgs()],
            w_c: vec![0.0; m.n_dgs()],
            w_line: vec![0.0; m.n_lines()],
            layers: Layers::default(),
        }
    }
}

impl Parameters {
    pub fn from_design(d: &Design) -> Parameters {
        Parameters {
            v_ref: d.equilibrium.v_ref.clone(),
            kp: d.kp(),
            ki: d.ki(),
            k: d.k_matrix(),
            i_s: d.equilibrium.i_s,
            mode: ControlMode::Dissipativity,
            cpl_v_th: 0.7 * d.microgrid.v_nominal,
        }
    }
}

impl State {
    pub fn zeros(n: usize, l: usize) -> State {
        State {
            v: vec![0.0; n],
            i_t: vec![0.0; n],
            v_int: vec![0.0; n],
            i_line: vec![0.0; l],
        }
    }
    pub fn to_vec(&self) -> Vec<f64> {
        let mut x = Vec::new();
        for i in 0..self.v.len() {
            x.extend_from_slice(&[self.v[i], self.i_t[i], self.v_int[i]]);
        }
        x.extend_from_slice(&self.i_line);
        x
    }
    pub fn from_slice(n: usize, l: usize, x: &[f64]) -> Result<State, ModelError> {
        if x.len() != 3 * n + l {
            return Err(ModelError::BadLength {
                name: "state".into(),
                expected: 3 * n + l,
                got: x.len(),
            });
        }
        Ok(State {
            v: (0..n).map(|i| x[3 * i]).collect(),
            i_t: (0..n).map(|i| x[3 * i + 1]).collect(),
            v_int: (0..n).map(|i| x[3 * i + 2]).collect(),
            i_line: x[3 * n..].to_vec(),
        })
    }
}

#[derive(Debug, Clone)]
pub struct Simulator {
    m: Microgrid,
}

impl Simulator {
    pub fn new(m: &Microgrid) -> Simulator {
        Simulator { m: m.clone() }
    }
    fn u(&self, s: &State, p: &Parameters, inp: &Inputs) -> Vec<f64> {
        let ir = self.m.i_rated();
        (0..s.v.len())
            .map(|i| {
                let us = p.v_ref[i] + self.m.dgs[i].r_t * ir[i] * p.i_s;
                let ul = p.kp[i] * (s.v[i] - p.v_ref[i]) + p.ki[i] * s.v_int[i];
                let ug: f64 = (0..s.v.len())
                    .map(|j| p.k[(i, j)] * (s.i_t[j] / ir[j] - s.i_t[i] / ir[i]))
                    .sum();
                f64::from(u8::from(inp.layers.steady_state)) * us
                    + f64::from(u8::from(inp.layers.local)) * ul
                    + f64::from(u8::from(inp.layers.distributed)) * ug
            })
            .collect()
    }
    pub fn outputs(&self, s: &State, p: &Parameters, inp: &Inputs) -> Outputs {
        let ir = self.m.i_rated();
        let i_pu: Vec<f64> = (0..s.v.len()).map(|i| s.i_t[i] / ir[i]).collect();
        let hi = i_pu.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let lo = i_pu.iter().cloned().fold(f64::INFINITY, f64::min);
        Outputs {
            v: s.v.clone(),
            i_t: s.i_t.clone(),
            u: self.u(s, p, inp),
            i_line: s.i_line.clone(),
            v_avg: s.v.iter().sum::<f64>() / s.v.len() as f64,
            i_pu_spread: hi - lo,
            i_pu,
        }
    }
    pub fn check(&self, _s: &State, _p: &Parameters, _u: &Inputs) -> Result<(), ModelError> {
        Ok(())
    }
    fn rhs(&self, s: &State, p: &Parameters, inp: &Inputs) -> State {
        let b = self.m.incidence();
        let u = self.u(s, p, inp);
        let n = s.v.len();
        let mut d = State::zeros(n, s.i_line.len());
        for i in 0..n {
            let dg = &self.m.dgs[i];
            let inj: f64 = (0..s.i_line.len()).map(|l| b[(i, l)] * s.i_line[l]).sum();
            let il = inp.load_y[i] * s.v[i] + inp.load_i[i];
            d.v[i] = (s.i_t[i] - il - inj + inp.w_v[i]) / dg.c_t;
            d.i_t[i] = (-s.v[i] - dg.r_t * s.i_t[i] + u[i] + inp.w_c[i]) / dg.l_t;
            d.v_int[i] = if inp.layers.local {
                s.v[i] - p.v_ref[i]
            } else {
                0.0
            };
        }
        for l in 0..s.i_line.len() {
            let ln = &self.m.lines[l];
            let du: f64 = (0..n).map(|i| b[(i, l)] * s.v[i]).sum();
            d.i_line[l] = (-ln.r * s.i_line[l] + du + inp.w_line[l]) / ln.l;
        }
        d
    }
    pub fn step(
        &mut self,
        s: &mut State,
        p: &Parameters,
        inp: &Inputs,
        h: f64,
    ) -> Result<StepStats, ModelError> {
        let k = 20;
        let dt = h / k as f64;
        for _ in 0..k {
            let x = s.to_vec();
            let d = self.rhs(s, p, inp).to_vec();
            let y: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + dt * b).collect();
            *s = State::from_slice(s.v.len(), s.i_line.len(), &y)?;
        }
        Ok(StepStats { substeps: k })
    }
}
