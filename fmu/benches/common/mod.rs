//! Shared by the model benches: the parameters both `step` and `hot` use.
//! Triple-pole local PI gains and consensus gains of 40 V/pu on every physical
//! neighbour pair; the microgrid's converter limits, on (the FMU's default).

use dcmg_fmu::design::limits::default_tracking;
use dcmg_fmu::model::{
    ControlMode, ConverterLimits, DroopGains, ExchangeTiming, Parameters, PlantData, SecondaryGains,
};
use dcmg_fmu::Microgrid;
use nalgebra::DMatrix;

pub fn parameters(m: &Microgrid) -> Parameters {
    let n = m.n_dgs();
    let (kp, ki): (Vec<f64>, Vec<f64>) = m
        .dgs
        .iter()
        .map(|d| {
            let y = d.load.conductance();
            let p = -(d.l_t * y + d.r_t * d.c_t) / (3.0 * d.l_t * d.c_t);
            (
                1.0 + d.r_t * y - 3.0 * p * p * d.l_t * d.c_t,
                p * p * p * d.l_t * d.c_t,
            )
        })
        .unzip();
    let mut k = DMatrix::zeros(n, n);
    let mut a = DMatrix::zeros(n, n);
    for (i, j) in m.physical_neighbours() {
        k[(i, j)] = 40.0;
        k[(j, i)] = 40.0;
        a[(i, j)] = 1.0;
        a[(j, i)] = 1.0;
    }
    let limits = ConverterLimits::from_microgrid(m, default_tracking(&kp, &ki));
    Parameters {
        v_ref: vec![m.v_nominal; n],
        kp,
        ki,
        kc: vec![0.0; n],
        k,
        i_s: 0.7,
        mode: ControlMode::Dissipativity,
        cpl_v_th: 0.7 * m.v_nominal,
        secondary: SecondaryGains::uniform(
            SecondaryGains::DEFAULT_K,
            SecondaryGains::DEFAULT_K_P,
            &a,
        ),
        droop: DroopGains::from_microgrid(m),
        limits,
        plant: PlantData::from_microgrid(m),
        exchange: ExchangeTiming::default(),
    }
}
