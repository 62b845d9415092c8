//! The line indices (ν̄_l, ρ̄_l) of the paper's pipeline (step 1).
//!
//! Uses: `lmi`, `error`. Used by [`super::paper_design`].
//!
//! **Lines** (Lemma "LineDissipativityStep"): each line error subsystem
//! `Ĩ_l' = −(R_l/L_l) Ĩ_l + (1/L_l) ū_l` (input ū_l the voltage across it) is
//! IF-OFP(ν̄_l, ρ̄_l) iff ∃ P̄_l > 0:
//! `[[2P̄R/L − ρ̄, −P̄/L + ½], [·, −ν̄]] ⪰ 0`. The printed choice ν̄ = 0 gives
//! X̄¹¹ = −p̄ν̄ = 0, an all-zero block row of W, so W ≻ 0 is impossible; we fix
//! ν̄_l = `nu_line` < 0 and maximise ρ̄ with the LMI (analytic optimum
//! ρ̄ = R(1 + R|ν̄|) at P̄ = L(½ + R|ν̄|), checked in the tests).

use crate::error::DesignError;
use crate::lmi::{Affine, Lmi, MatExpr, SolveOptions};
use dcmg_fmu::Microgrid;

/// Line indices (ν̄, ρ̄) by the line lemma with ν̄ fixed.
pub fn line_indices(microgrid: &Microgrid, nu_line: f64) -> Result<Vec<(f64, f64)>, DesignError> {
    let mut out = Vec::new();
    for line in &microgrid.lines {
        let mut lmi = Lmi::new();
        let p = lmi.scalar();
        let rho = lmi.scalar();
        let mut m = MatExpr::zeros(2, 2);
        *m.get_mut(0, 0) = Affine::term(p, 2.0 * line.r / line.l).add(&Affine::term(rho, -1.0));
        let off = Affine::term(p, -1.0 / line.l).add(&Affine::constant(0.5));
        *m.get_mut(0, 1) = off.clone();
        *m.get_mut(1, 0) = off;
        *m.get_mut(1, 1) = Affine::constant(-nu_line);
        lmi.psd(m);
        lmi.nonneg(Affine::var(p));
        lmi.minimize(&Affine::var(rho), -1.0);
        let s = lmi.solve_stage("lines", &SolveOptions::new(1e-10, 100), || {
            format!("line {}: line lemma LMI", line.id)
        })?;
        out.push((nu_line, s.x[rho.0]));
    }
    Ok(out)
}
