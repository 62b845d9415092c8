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
    /// Cell proofs tried by this call (a continued cover does not count its `proved`).
    pub proofs: usize,
}

/// Cells of the first period's partition; a cell whose proof fails is halved, down to
/// 1/[`UNITS`] of the period, and every later period starts from the cells of the one
/// before ([`extend_cover`]).
const FIRST_CELLS: usize = 2;
/// The finest cell, as a fraction of the period: cells start and end on this grid.
const UNITS: usize = 1024;
/// Pieces proved at once (two per core on this 2-core target).
const BATCH: usize = 4;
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
    // a necessary condition first: the gain at z = 1 below γ (one LU of order n with
    // n_y right-hand sides; the one at z = −1 is σ_max(D_c) of the bilinear map, which
    // prove_discrete_gain tests first)
    let k = m22.nrows();
    let left = crate::linalg::solve(
        &(DMatrix::<f64>::identity(k, k) - m22.transpose()),
        &cq.transpose(),
    )?;
    let g = left.transpose() * &bq;
    if crate::linalg::symmetric_eigenvalues(&(&g * g.transpose()))
        .is_some_and(|e| e.iter().copied().fold(0.0, f64::max).sqrt() >= gamma)
    {
        return None;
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
/// period by period, each split into cells proved [`BATCH`] at a time; a cell whose proof
/// fails is halved, down to 1/[`UNITS`] of the period; the cover stops at the first piece
/// that cannot be proved.
pub fn certify_delays(f: &Flow, period: f64, tau_cap: f64) -> DelayCover {
    extend_cover(f, period, tau_cap, Vec::new(), &|_| {})
}

/// A cell's place in its period on the [`UNITS`] grid: (start, width) in units.
type Piece = (usize, usize);

/// The piece of `cell`, `None` if it is not on the grid.
fn piece_of(cell: &Cell, period: f64) -> Option<Piece> {
    let unit = period / UNITS as f64;
    let on = |x: f64| {
        let u = (x / unit).round();
        ((x - u * unit).abs() <= 1e-9 * period && u >= 0.0).then_some(u as usize)
    };
    Some((on(cell.a0)?, on(cell.width)?)).filter(|&(s, w)| w >= 1 && s + w <= UNITS)
}

/// The cells of whole periods at the start of `proved` (an earlier cover of the same flow
/// and period from delay 0), if they are contiguous cells of the grid; else none.
fn whole_periods(proved: Vec<Cell>, period: f64) -> Vec<Cell> {
    let mut next = (0usize, 0usize); // (q, start unit) the next cell must begin at
    let mut whole = 0; // cells up to the last period boundary
    for (i, c) in proved.iter().enumerate() {
        match piece_of(c, period) {
            Some((s, w)) if (c.q, s) == next => {
                next = if s + w == UNITS {
                    (c.q + 1, 0)
                } else {
                    (c.q, s + w)
                };
                if next.1 == 0 {
                    whole = i + 1;
                }
            }
            _ => return Vec::new(),
        }
    }
    let mut proved = proved;
    proved.truncate(whole);
    proved
}

/// [`certify_delays`] continued from `proved`, the cells of an earlier cover of the same
/// flow and period from delay 0 (a cover to a smaller cap): its whole periods are kept and
/// the cover goes on from the end of the last one (cells that are not contiguous cells of
/// the grid are not used, and the cover starts from 0). `progress(τ)` hears of every whole
/// period the cover gets past (τ: the delay proved so far, s).
///
/// A period starts from the cells proved in the period before: the cells at the late
/// arrivals (a₀ near T, where a held value reaches the next sample unsmoothed) need widths
/// down to T/64 on a 30-DG grid, and every period relearning them by halving paid one
/// failed proof per halving. Outcomes are kept until their piece is reached, so no piece
/// is proved twice. The first period starts from [`FIRST_CELLS`] cells. A period's cover
/// depends on the one before only through its cells, so a cover continued from `proved`
/// is the cover computed from 0.
pub fn extend_cover(
    f: &Flow,
    period: f64,
    tau_cap: f64,
    proved: Vec<Cell>,
    progress: &(dyn Fn(f64) + Sync),
) -> DelayCover {
    let unit = period / UNITS as f64;
    let mut cells = whole_periods(proved, period);
    let first_q = cells.last().map_or(0, |c| c.q + 1);
    let mut pattern: Vec<Piece> = match cells.last() {
        Some(last) => cells
            .iter()
            .filter(|c| c.q == last.q)
            .filter_map(|c| piece_of(c, period))
            .collect(),
        None => (0..FIRST_CELLS)
            .map(|i| (i * UNITS / FIRST_CELLS, UNITS / FIRST_CELLS))
            .collect(),
    };
    let periods = (tau_cap / period - 1e-12).ceil().max(1.0) as usize;
    let mut proofs = 0usize;
    let mut stopped = None;
    'periods: for q in first_q..periods {
        let starts_before_cap =
            |s: usize| (q as f64 * period + s as f64 * unit) < tau_cap * (1.0 - 1e-12);
        let mut pending: std::collections::VecDeque<Piece> = pattern
            .iter()
            .copied()
            .filter(|&(s, _)| starts_before_cap(s))
            .collect();
        // this period's proved prefix, and the outcomes of pieces behind it
        let mut done: Vec<Cell> = Vec::new();
        let mut known: std::collections::HashMap<Piece, Option<Cell>> = Default::default();
        loop {
            // take the front pieces whose outcome is known: a proved one is a cell, a failed
            // one is halved (or ends the cover)
            while let Some(outcome) = pending.front().and_then(|p| known.remove(p)) {
                let (s, w) = pending.pop_front().expect("a front piece");
                match outcome {
                    Some(cell) => done.push(cell),
                    None if w == 1 => {
                        stopped = Some(format!(
                            "no jitter cell of width >= {:.3e} s proved at delay {:.4} ms",
                            unit,
                            1e3 * (q as f64 * period + s as f64 * unit)
                        ));
                        cells.extend(done);
                        break 'periods;
                    }
                    None => {
                        pending.push_front((s + w / 2, w - w / 2));
                        pending.push_front((s, w / 2));
                    }
                }
            }
            if pending.is_empty() {
                break;
            }
            if proofs >= PROOF_BUDGET {
                stopped = Some(format!("proof budget of {PROOF_BUDGET} cells spent"));
                cells.extend(done);
                break 'periods;
            }
            // the next pieces not yet tried (the front one among them)
            let batch: Vec<Piece> = pending
                .iter()
                .filter(|p| !known.contains_key(p))
                .take(BATCH)
                .copied()
                .collect();
            let results = crate::par::map(&batch, |&(s, w)| {
                prove_cell(f, period, q, s as f64 * unit, w as f64 * unit)
            });
            proofs += batch.len();
            known.extend(batch.into_iter().zip(results));
        }
        let whole = done
            .last()
            .and_then(|c| piece_of(c, period))
            .is_some_and(|(s, w)| s + w == UNITS);
        if whole {
            pattern = done.iter().filter_map(|c| piece_of(c, period)).collect();
        }
        cells.extend(done);
        if whole {
            progress(((q as f64 + 1.0) * period).min(tau_cap));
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
        proofs,
    }
}
