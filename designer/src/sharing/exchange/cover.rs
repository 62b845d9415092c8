//! The cover of a delay interval by jitter cells (the parent module's documentation).

use super::proofs::prove_discrete_gain;
use super::{gramian_root, Flow, Lifted};
use crate::certificate::BoundedReal;
use nalgebra::DMatrix;

/// One certified cell of arrival offsets `[a0, a0 + width]` with q + 1 samples in flight.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub q: usize,
    pub a0: f64,
    pub width: f64,
    /// The small-gain proof; with it P ≻ 0 and the strict inequality, M₂₂(a₀) is Schur
    /// (the bounded-real lemma implies stability), so no separate Stein proof is needed.
    pub gain: BoundedReal,
}

impl Cell {
    /// The delays it covers (s).
    pub fn delays(&self, period: f64) -> (f64, f64) {
        let start = self.q as f64 * period + self.a0;
        (start, start + self.width)
    }
}

/// The outcome of [`certify_delays`].
#[derive(Debug, Clone, PartialEq)]
pub struct DelayCover {
    pub period: f64,
    /// Every delay in [0, tau_max] is proved (s).
    pub tau_max: f64,
    pub cells: Vec<Cell>,
    /// Why the cover stopped before `tau_cap` (`None` when it reached it).
    pub stopped: Option<String>,
}

/// Cells per period tried first; a cell whose proof fails is halved, down to
/// [`MIN_CELLS_PER_PERIOD`] per period.
const CELLS_PER_PERIOD: usize = 8;
const MIN_CELLS_PER_PERIOD: usize = 1024;
/// At most this many cell proofs per cover (each costs a Riccati solution on the lifted
/// state); the cover stops there and says so.
const PROOF_BUDGET: usize = 600;

/// The small-gain proof of one cell (module documentation); `None` when a necessary
/// condition already fails or the proof could not be tried.
fn cell_gain(f: &Flow, l: &Lifted, period: f64, width: f64) -> Option<BoundedReal> {
    let (nx, n) = (f.nx(), f.n);
    let dim = l.m.nrows();
    let start = period - l.a0 - width;
    let root = gramian_root(f, start.max(0.0), width)?;
    let root: &DMatrix<f64> = root.as_ref();
    // 𝔅 = S E_X W^{1/2}: the x rows, and Q_0 = S_y x of them
    let mut b = DMatrix::zeros(dim, nx);
    b.view_mut((0, 0), (nx, nx)).copy_from(root);
    b.view_mut((nx + n, 0), (n, nx)).copy_from(&(&f.S * root));
    // w = ŷ − Q_q
    let mut c = DMatrix::zeros(n, dim);
    c.view_mut((0, nx), (n, n)).fill_with_identity();
    let qq = nx + n + l.q * n;
    for i in 0..n {
        c[(i, qq + i)] = -1.0;
    }
    let m22 = l.m22();
    let bq = l.quotient_cols(&b);
    let cq = l.quotient_rows(&c);
    let gamma = 1.0 / width.sqrt();
    // necessary conditions first: the gains at z = 1 and z = −1 (one LU each) below γ
    let k = m22.nrows();
    for z in [1.0, -1.0] {
        let lu =
            crate::linalg::inverse_and_log_det(&(DMatrix::<f64>::identity(k, k) * z - &m22))?.0;
        let g = &cq * (lu * &bq);
        if g.iter().all(|x| x.is_finite())
            && crate::linalg::symmetric_eigenvalues(&(g.transpose() * &g))
                .is_some_and(|e| e.iter().copied().fold(0.0, f64::max).sqrt() >= gamma)
        {
            return None;
        }
    }
    prove_discrete_gain(&m22, &bq, &cq, gamma)
}

/// Prove one cell: `Some` when its small-gain proof holds.
fn prove_cell(f: &Flow, period: f64, q: usize, a0: f64, width: f64) -> Option<Cell> {
    let l = Lifted::new(f, period, q, a0)?;
    let gain = cell_gain(f, &l, period, width)?;
    gain.holds.then_some(Cell { q, a0, width, gain })
}

/// Cover the delays [0, tau_cap] for sampling period `period` (module documentation):
/// every period is split into [`CELLS_PER_PERIOD`] cells proved in parallel; a cell whose
/// proof fails is halved, down to 1/[`MIN_CELLS_PER_PERIOD`] of the period; the cover
/// stops at the first piece that cannot be proved.
pub fn certify_delays(f: &Flow, period: f64, tau_cap: f64) -> DelayCover {
    extend_cover(f, period, tau_cap, Vec::new(), &|_| {})
}

/// [`certify_delays`] continued from `proved`, the cells of an earlier cover of the same
/// flow and period from delay 0 (a cover to a smaller cap): its pieces are kept and the
/// cover goes on from where they end. When they do not end on a boundary of the
/// [`CELLS_PER_PERIOD`] grid (a cover that stopped inside a halved piece) they are not
/// used and the cover starts from 0. `progress(τ)` hears of every whole period the cover
/// gets past (τ: the delay proved so far, s).
pub fn extend_cover(
    f: &Flow,
    period: f64,
    tau_cap: f64,
    proved: Vec<Cell>,
    progress: &(dyn Fn(f64) + Sync),
) -> DelayCover {
    let w = period / CELLS_PER_PERIOD as f64;
    let reached = proved.last().map_or(0.0, |c| c.delays(period).1);
    let on_grid = ((reached / w).round() * w - reached).abs() <= 1e-9 * period;
    let mut cells: Vec<Cell> = if on_grid { proved } else { Vec::new() };
    let reached = if on_grid { reached } else { 0.0 };
    let min_width = period / MIN_CELLS_PER_PERIOD as f64;
    // pending pieces (q, a0, width) in delay order
    let mut pending: std::collections::VecDeque<(usize, f64, f64)> = Default::default();
    let periods = (tau_cap / period - 1e-12).ceil().max(1.0) as usize;
    for q in 0..periods {
        for c in 0..CELLS_PER_PERIOD {
            let a0 = c as f64 * w;
            let start = q as f64 * period + a0;
            if start < tau_cap * (1.0 - 1e-12) && start >= reached - 1e-9 * period {
                pending.push_back((q, a0, w));
            }
        }
    }
    let mut proofs = 0usize;
    let mut stopped = None;
    // whole periods reported to `progress`
    let mut told = (reached / period + 1e-9).floor() as usize;
    // proved pieces waiting behind an unproved one, keyed by their exact bits
    let key = |q: usize, a0: f64, w: f64| (q, a0.to_bits(), w.to_bits());
    let mut ahead: std::collections::HashMap<(usize, u64, u64), Cell> = Default::default();
    while !pending.is_empty() {
        // accept the front pieces already proved
        while let Some(&(q, a0, w)) = pending.front() {
            match ahead.remove(&key(q, a0, w)) {
                Some(cell) => {
                    cells.push(cell);
                    pending.pop_front();
                }
                None => break,
            }
        }
        if pending.is_empty() {
            break;
        }
        if proofs >= PROOF_BUDGET {
            stopped = Some(format!("proof budget of {PROOF_BUDGET} cells spent"));
            break;
        }
        let batch: Vec<(usize, f64, f64)> = pending.iter().take(4).copied().collect();
        let results = crate::par::map(&batch, |&(q, a0, w)| prove_cell(f, period, q, a0, w));
        proofs += batch.len();
        // keep the proved prefix; the first failure is split (or ends the cover)
        let mut consumed = 0;
        let mut split = None;
        for (piece, r) in batch.iter().zip(results) {
            match r {
                Some(cell) if split.is_none() => {
                    cells.push(cell);
                    consumed += 1;
                }
                Some(cell) => {
                    ahead.insert(key(piece.0, piece.1, piece.2), cell);
                }
                None => {
                    if split.is_none() {
                        split = Some(*piece);
                    }
                }
            }
        }
        for _ in 0..consumed {
            pending.pop_front();
        }
        let end = cells.last().map_or(0.0, |c| c.delays(period).1);
        let whole = (end / period + 1e-9).floor() as usize;
        if whole > told {
            told = whole;
            progress(end.min(tau_cap));
        }
        if let Some((q, a0, w)) = split {
            pending.pop_front();
            if w * 0.5 < min_width * (1.0 - 1e-9) {
                stopped = Some(format!(
                    "no jitter cell of width >= {:.3e} s proved at delay {:.4} ms",
                    min_width,
                    1e3 * (q as f64 * period + a0)
                ));
                break;
            }
            pending.push_front((q, a0 + 0.5 * w, 0.5 * w));
            pending.push_front((q, a0, 0.5 * w));
        }
    }
    // the covered interval from 0: cells are contiguous by construction
    let tau_max = cells
        .last()
        .map_or(0.0, |c| c.delays(period).1)
        .min(tau_cap);
    DelayCover {
        period,
        tau_max: if stopped.is_none() { tau_cap } else { tau_max },
        cells,
        stopped,
    }
}
