//! The `certificate` block of every design: the checks of [`crate::certificate`] applied
//! to the closed loop the FMU runs (`dcmg_fmu::model::equations::error_system`).
//!
//! Uses: `linalg`, `certificate`. Used by: `synthesis` (the paper and certified modes and
//! the certificate block).
//!
//! Disturbances are always `w = (w_v, w_c per DG, w̄ per line)`; the outputs are
//! `z = Ṽ` (`"voltage"`, [`voltage_output`]) and `z = x̃` (`"all"`, the paper's z_c with
//! H = I, H̄ = I). The reported `hinf_*` are lower bounds from the Hamiltonian iteration
//! (within `hinf_tol` of the true norm); the reported `gamma*` are Riccati-certified upper
//! bounds (Cholesky-checked, no slack).

use crate::certificate::{self, CertificateError, DecayCertificate, GainCertificate, HinfNorm};
use crate::linalg;
use dcmg_fmu::model::equations::{error_system, voltage_output, ErrorSystem, Gains};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;

/// Relative tolerance of the H∞ iteration used in verification.
pub const HINF_TOL: f64 = 1e-7;

/// The performance output z.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// The DG voltage errors Ṽ.
    Voltage,
    /// Every error state (the paper's z_c).
    All,
}

impl Output {
    pub fn name(self) -> &'static str {
        match self {
            Output::Voltage => "voltage",
            Output::All => "all",
        }
    }

    /// The output matrix C of z = C x̃.
    pub fn matrix(self, microgrid: &Microgrid) -> DMatrix<f64> {
        match self {
            Output::Voltage => voltage_output(microgrid),
            Output::All => {
                let n = 3 * microgrid.n_dgs() + microgrid.n_lines();
                DMatrix::identity(n, n)
            }
        }
    }
}

/// Everything computed after synthesis.
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    pub max_real_eig: f64,
    pub performance: Option<(HinfNorm, GainCertificate)>,
    pub all: Option<(HinfNorm, GainCertificate)>,
    pub decay: Option<DecayCertificate>,
    pub error: Option<String>,
}

impl Verification {
    /// Both gain certificates and (if asked) the decay certificate hold.
    pub fn holds(&self) -> bool {
        self.max_real_eig < 0.0
            && self.performance.as_ref().is_some_and(|p| p.1.holds)
            && self.all.as_ref().is_some_and(|p| p.1.holds)
            && self.decay.as_ref().is_none_or(|d| d.holds)
    }
}

/// H∞ norm and certificate for one output (`eig`: the eigenvalues of `sys.A`).
pub fn gain(
    sys: &ErrorSystem,
    c: &DMatrix<f64>,
    eig: &[nalgebra::Complex<f64>],
) -> Result<(HinfNorm, GainCertificate), CertificateError> {
    let h = certificate::hinf_norm_with_eigenvalues(&sys.A, &sys.E, c, HINF_TOL, eig)?;
    let cert = certificate::certify_gain_at_peak(&sys.A, &sys.E, c, h.value(), h.omega);
    Ok((h, cert))
}

/// Verify a closed loop: eigenvalues, both norms with their certificates, and (when
/// `decay_floor` is given) the decay-rate certificate, on every core of the machine.
pub fn verify(
    microgrid: &Microgrid,
    gains: &Gains,
    output: Output,
    decay_floor: Option<f64>,
) -> Verification {
    verify_beside(microgrid, gains, output, decay_floor, 0)
}

/// [`verify`] while `busy` cores run other work (the certified search's envelope
/// certificate runs beside it). Its three parts are independent and mostly sequential
/// dense algebra: they run side by side on the cores left, at most three at once, and
/// one after the other on one core. Each holds Hamiltonians of order 2n while it runs, so
/// parts that outnumber the cores only cost memory: a 200-DG design (n = 1080) peaked at
/// 1.38 GiB with the three parts beside the envelope certificate on 2 cores. The results
/// are the same whatever runs at once.
pub fn verify_beside(
    microgrid: &Microgrid,
    gains: &Gains,
    output: Output,
    decay_floor: Option<f64>,
    busy: usize,
) -> Verification {
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .saturating_sub(busy);
    verify_on(microgrid, gains, output, decay_floor, cores)
}

/// [`verify_beside`] with its parts on `cores` threads (at least one).
fn verify_on(
    microgrid: &Microgrid,
    gains: &Gains,
    output: Output,
    decay_floor: Option<f64>,
    cores: usize,
) -> Verification {
    let sys = error_system(microgrid, gains);
    let eig = linalg::eigenvalues(&sys.A);
    let max_real_eig = linalg::spectral_abscissa(eig.as_slice());
    let mut v = Verification {
        max_real_eig,
        performance: None,
        all: None,
        decay: None,
        error: None,
    };
    if max_real_eig.is_nan() || max_real_eig >= 0.0 {
        v.error = Some(format!(
            "the closed loop is not Hurwitz (max Re λ = {max_real_eig:.4e} 1/s)"
        ));
        return v;
    }
    let performance = || gain(&sys, &output.matrix(microgrid), eig.as_slice());
    let all = || gain(&sys, &Output::All.matrix(microgrid), eig.as_slice());
    let decay = || decay_floor.map(|sigma| certificate::certify_decay(&sys.A, sigma));
    // recorded in this order whatever ran at once
    let (performance, all, decay) = match cores {
        0 | 1 => (performance(), all(), decay()),
        2 => std::thread::scope(|scope| {
            let rest = scope.spawn(|| (all(), decay()));
            let p = performance();
            let (a, d) = crate::par::join(rest);
            (p, a, d)
        }),
        _ => std::thread::scope(|scope| {
            let a = scope.spawn(all);
            let d = scope.spawn(decay);
            let p = performance();
            (p, crate::par::join(a), crate::par::join(d))
        }),
    };
    match performance {
        Ok(p) => v.performance = Some(p),
        Err(e) => v.error = Some(e.to_string()),
    }
    match all {
        Ok(p) => v.all = Some(p),
        Err(e) => v.error = Some(e.to_string()),
    }
    v.decay = decay;
    v
}

/// The H∞ norm to all error states of the same local gains with K = 0 (a lower bound).
pub fn all_states_norm_without_consensus(
    microgrid: &Microgrid,
    kp: &[f64],
    ki: &[f64],
    kc: &[f64],
) -> f64 {
    let n = microgrid.n_dgs();
    let sys = error_system(
        microgrid,
        &Gains {
            kp: kp.to_vec(),
            ki: ki.to_vec(),
            kc: kc.to_vec(),
            k: DMatrix::zeros(n, n),
        },
    );
    certificate::hinf_norm(&sys.A, &sys.E, &Output::All.matrix(microgrid), HINF_TOL)
        .map(|h| h.value())
        .unwrap_or(f64::INFINITY)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The verification says the same whether its parts run side by side, two at a time or
    /// one after the other, whatever the machine's core count (paper-4dg, fixed PI and
    /// current-feedback gains with a consensus term); `verify_beside` with more cores busy
    /// than there are runs them one after the other.
    #[test]
    fn the_parts_give_the_same_result_however_many_run_at_once() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-4dg.json");
        let m = Microgrid::from_path(&path).unwrap();
        let n = m.n_dgs();
        let gains = Gains {
            kp: vec![-1.0; n],
            ki: vec![-10.0; n],
            kc: vec![-2.0; n],
            k: DMatrix::from_fn(n, n, |i, j| if i == j { 0.0 } else { 0.05 }),
        };
        let all_at_once = verify_on(&m, &gains, Output::Voltage, Some(0.01), 3);
        // everything computed and holding (no NaN field, so equality is exact)
        assert!(all_at_once.holds(), "{all_at_once:?}");
        for cores in [2, 1, 0] {
            let v = verify_on(&m, &gains, Output::Voltage, Some(0.01), cores);
            assert_eq!(v, all_at_once, "on {cores} cores");
        }
        let busy = std::thread::available_parallelism().map_or(1, |c| c.get()) + 3;
        let v = verify_beside(&m, &gains, Output::Voltage, Some(0.01), busy);
        assert_eq!(v, all_at_once, "{busy} cores busy");
    }
}
