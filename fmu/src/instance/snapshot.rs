//! FMU-state serialization: a pointer-free little-endian byte string,
//!
//! ```text
//!   magic[8] version:u32 guid_len:u32 guid[guid_len] phase:u8 time:f64
//!   stop_defined:u8 stop:f64 n_dgs:u32 n_lines:u32
//!   load_y[N] load_i[N] load_p[N] w_v[N] w_c[N] w_line[L] layers:u8
//!   links:u32 links_up[links]:u8 (0/1: comm.<a>.<b>.up)
//!   y_hat_defined:u8 y_hat[N] (if 1: the held neighbours' values ŷ)
//!   v_ref[N] kp[N] ki[N] kc[N] k[N*N] (row-major) i_s:f64 mode:u8 cpl_v_th:f64
//!   limits_enabled:u8 v_in[N] i_max[N] t_aw[N] r_t[N] l_t[N] c_t[N] line_r[L] line_l[L]
//!   comm_period:f64 comm_delay:f64
//!   steady_state:u8 v0[N] it0[N] i0[L] state_len:u32 state[state_len]
//!   exchange:u8 (0 continuous, 1 sampled, 2 delayed), then
//!     sampled: t0:f64 next:u64 pending:u32 pending_values[pending*N] held[N]
//!     delayed: t0:f64 cell:f64 lag:u64 grid:u64 y0[N] points:u32 history[points*N]
//!   negative_y[N]:u8 (0/1: was the last load.Y set negative)
//!   envelope_inside:u8 (0/1: the envelope.inside output)
//!   checksum:u64 = FNV-1a-64 of every byte before it
//! ```
//!
//! A buffer that is truncated, corrupted, of another version or of another design is
//! refused with the reason. Parameters that are not FMU variables (the secondary and droop
//! gains) come from the design, not from the buffer.
//!
//! May use: the instance's [`Data`], [`super::phase`], `crate::design`, `crate::model`
//! (its state and parameter types), `crate::variables` (the checksum, the mode's items).

use super::access::{mode_from_value, mode_value};
use super::phase::Phase;
use super::{Data, InitialValues};
use crate::design::Design;
use crate::model::{Delayed, Exchange, ExchangeTiming, Inputs, Layers, Parameters, Sampled, State};
use crate::variables::{fnv1a_64, CONTROL_MODE_ITEMS};

/// Serialized FMU states start with these bytes.
pub const SERIAL_MAGIC: &[u8; 8] = b"DCMGFMU\x01";
/// The serialization format this binary writes and reads.
pub const SERIAL_VERSION: u32 = 4;

/// The bytes of a snapshot of the FMU with this GUID.
pub(super) fn encode(guid: &str, d: &Data) -> Vec<u8> {
    let n = d.init.v0.len();
    let l = d.init.i0.len();
    let mut b = Vec::with_capacity(256 + 8 * (16 * n + n * n + 4 * l));
    let u32_of = |x: usize| u32::try_from(x).expect("sizes fit in u32");
    b.extend_from_slice(SERIAL_MAGIC);
    b.extend_from_slice(&SERIAL_VERSION.to_le_bytes());
    b.extend_from_slice(&u32_of(guid.len()).to_le_bytes());
    b.extend_from_slice(guid.as_bytes());
    b.push(d.phase.to_u8());
    let f = |b: &mut Vec<u8>, xs: &[f64]| {
        for x in xs {
            b.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    };
    f(&mut b, &[d.time]);
    b.push(u8::from(d.stop_time.is_some()));
    f(&mut b, &[d.stop_time.unwrap_or(0.0)]);
    b.extend_from_slice(&u32_of(n).to_le_bytes());
    b.extend_from_slice(&u32_of(l).to_le_bytes());
    let u = &d.inputs;
    for xs in [&u.load_y, &u.load_i, &u.load_p, &u.w_v, &u.w_c, &u.w_line] {
        f(&mut b, xs);
    }
    let ly = u.layers;
    b.push(
        u8::from(ly.steady_state)
            | u8::from(ly.local) << 1
            | u8::from(ly.distributed) << 2
            | u8::from(ly.secondary) << 3,
    );
    b.extend_from_slice(&u32_of(u.links_up.len()).to_le_bytes());
    b.extend(u.links_up.iter().map(|&up| u8::from(up)));
    b.push(u8::from(u.y_hat.is_some()));
    if let Some(y_hat) = &u.y_hat {
        f(&mut b, y_hat);
    }
    let p = &d.params;
    f(&mut b, &p.v_ref);
    f(&mut b, &p.kp);
    f(&mut b, &p.ki);
    f(&mut b, &p.kc);
    for i in 0..n {
        for j in 0..n {
            f(&mut b, &[p.k[(i, j)]]);
        }
    }
    f(&mut b, &[p.i_s]);
    b.push(mode_value(p.mode) as u8);
    f(&mut b, &[p.cpl_v_th]);
    b.push(u8::from(p.limits.enabled));
    f(&mut b, &p.limits.v_in);
    f(&mut b, &p.limits.i_max);
    f(&mut b, &p.limits.t_aw);
    let pd = &p.plant;
    for xs in [&pd.r_t, &pd.l_t, &pd.c_t, &pd.line_r, &pd.line_l] {
        f(&mut b, xs);
    }
    f(&mut b, &[p.exchange.period, p.exchange.delay]);
    b.push(u8::from(d.init.steady_state));
    f(&mut b, &d.init.v0);
    f(&mut b, &d.init.it0);
    f(&mut b, &d.init.i0);
    let x = d.state.to_vec();
    b.extend_from_slice(&u32_of(x.len()).to_le_bytes());
    f(&mut b, &x);
    match &d.exchange {
        Exchange::Continuous => b.push(0),
        Exchange::Sampled(s) => {
            b.push(1);
            f(&mut b, &[s.t0]);
            b.extend_from_slice(&s.next.to_le_bytes());
            b.extend_from_slice(&u32_of(s.pending.len()).to_le_bytes());
            for v in &s.pending {
                f(&mut b, v);
            }
            f(&mut b, &s.held);
        }
        Exchange::Delayed(e) => {
            b.push(2);
            f(&mut b, &[e.t0, e.cell]);
            b.extend_from_slice(&e.lag.to_le_bytes());
            b.extend_from_slice(&e.grid.to_le_bytes());
            f(&mut b, &e.y0);
            b.extend_from_slice(&u32_of(e.history.len() / n.max(1)).to_le_bytes());
            for x in &e.history {
                f(&mut b, &[*x]);
            }
        }
    }
    b.extend(d.negative_y.iter().map(|&neg| u8::from(neg)));
    b.push(u8::from(d.envelope_inside));
    let sum = fnv1a_64(&b);
    b.extend_from_slice(&sum.to_le_bytes());
    b
}

/// A bounds-checked reader over a serialized state.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let end = self
            .at
            .checked_add(n)
            .filter(|e| *e <= self.bytes.len())
            .ok_or_else(|| format!("truncated buffer (while reading {what})"))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u8(&mut self, what: &str) -> Result<u8, String> {
        Ok(self.take(1, what)?[0])
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        let s = self.take(4, what)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u64(&mut self, what: &str) -> Result<u64, String> {
        let s = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(u64::from_le_bytes(a))
    }
    fn flag(&mut self, what: &str) -> Result<bool, String> {
        match self.u8(what)? {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(format!("bad {what} byte {other}")),
        }
    }
    fn f64(&mut self, what: &str) -> Result<f64, String> {
        let s = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(f64::from_bits(u64::from_le_bytes(a)))
    }
    fn finite(&mut self, what: &str) -> Result<f64, String> {
        let x = self.f64(what)?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(format!("{what} is not finite ({x})"))
        }
    }
    fn vec(&mut self, n: usize, what: &str) -> Result<Vec<f64>, String> {
        (0..n).map(|_| self.finite(what)).collect()
    }
    fn positive(&mut self, n: usize, what: &str) -> Result<Vec<f64>, String> {
        let xs = self.vec(n, what)?;
        match xs.iter().find(|x| **x <= 0.0) {
            Some(x) => Err(format!("{what} is not > 0 ({x})")),
            None => Ok(xs),
        }
    }
}

/// The snapshot in `bytes`, if they are a complete, undamaged state of this FMU (GUID and
/// design); else why not.
pub(super) fn decode(bytes: &[u8], guid: &str, design: &Design) -> Result<Data, String> {
    if bytes.len() < SERIAL_MAGIC.len() + 4 + 8 {
        return Err(format!("buffer of {} bytes is too short", bytes.len()));
    }
    if &bytes[..SERIAL_MAGIC.len()] != SERIAL_MAGIC {
        return Err("not a dcmg FMU state (bad magic bytes)".to_string());
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != SERIAL_VERSION {
        return Err(format!(
            "format version {version}, this binary reads version {SERIAL_VERSION}"
        ));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    let mut sum = [0u8; 8];
    sum.copy_from_slice(tail);
    let stored = u64::from_le_bytes(sum);
    let computed = fnv1a_64(body);
    if stored != computed {
        return Err(format!(
            "checksum mismatch (stored {stored:016x}, computed {computed:016x}): corrupted or truncated"
        ));
    }
    let mut r = Reader {
        bytes: body,
        at: SERIAL_MAGIC.len() + 4,
    };
    let glen = r.u32("GUID length")? as usize;
    let g = r.take(glen, "GUID")?;
    if g != guid.as_bytes() {
        return Err(format!(
            "state of another FMU (GUID {}), this one is {guid}",
            String::from_utf8_lossy(g)
        ));
    }
    let phase_byte = r.u8("phase")?;
    let phase = Phase::from_u8(phase_byte).ok_or_else(|| format!("bad phase {phase_byte}"))?;
    let time = r.finite("time")?;
    let stop_defined = r.u8("stop flag")?;
    let stop = r.f64("stop time")?;
    let stop_time = match stop_defined {
        0 => None,
        1 if !stop.is_nan() => Some(stop),
        _ => return Err("bad stop time".to_string()),
    };
    let n = r.u32("number of DGs")? as usize;
    let l = r.u32("number of lines")? as usize;
    let m = &design.microgrid;
    if n != m.n_dgs() || l != m.n_lines() {
        return Err(format!(
            "{n} DGs and {l} lines, this FMU has {} and {}",
            m.n_dgs(),
            m.n_lines()
        ));
    }
    let load_y = r.vec(n, "load.Y")?;
    let load_i = r.vec(n, "load.I")?;
    let load_p = r.vec(n, "load.P")?;
    let w_v = r.vec(n, "w_v")?;
    let w_c = r.vec(n, "w_c")?;
    let w_line = r.vec(l, "line w")?;
    let bits = r.u8("layers")?;
    if bits > 0xf {
        return Err(format!("bad layer bits {bits:#x}"));
    }
    let layers = Layers {
        steady_state: bits & 1 != 0,
        local: bits & 2 != 0,
        distributed: bits & 4 != 0,
        secondary: bits & 8 != 0,
    };
    if load_y.iter().any(|y| *y < 0.0) {
        return Err("negative load.Y (the FMU stores a negative conductance as 0)".to_string());
    }
    let links = r.u32("number of links")? as usize;
    let expected_links = Inputs::from_design(design).links_up.len();
    if links != expected_links {
        return Err(format!(
            "{links} communication links, this FMU has {expected_links}"
        ));
    }
    let links_up = (0..links)
        .map(|_| r.flag("comm.<a>.<b>.up"))
        .collect::<Result<Vec<_>, _>>()?;
    let y_hat = if r.flag("y_hat flag")? {
        Some(r.vec(n, "y_hat")?)
    } else {
        None
    };
    let mut params = Parameters::from_design(design);
    params.v_ref = r.vec(n, "V_ref")?;
    params.kp = r.vec(n, "kP")?;
    params.ki = r.vec(n, "kI")?;
    params.kc = r.vec(n, "kC")?;
    for i in 0..n {
        for j in 0..n {
            params.k[(i, j)] = r.finite("k")?;
        }
    }
    params.i_s = r.finite("I_s")?;
    let mode = i32::from(r.u8("control.mode")?);
    if !CONTROL_MODE_ITEMS.iter().any(|it| it.1 == mode) {
        return Err(format!("bad control.mode {mode}"));
    }
    params.mode = mode_from_value(mode);
    params.cpl_v_th = r.finite("cpl.V_th")?;
    params.limits.enabled = match r.u8("limits.enabled")? {
        0 => false,
        1 => true,
        other => return Err(format!("bad limits.enabled byte {other}")),
    };
    params.limits.v_in = r.vec(n, "v_in")?;
    params.limits.i_max = r.vec(n, "i_max")?;
    params.limits.t_aw = r.vec(n, "T_aw")?;
    if let Some(bad) = params
        .limits
        .v_in
        .iter()
        .chain(&params.limits.i_max)
        .chain(&params.limits.t_aw)
        .find(|x| **x <= 0.0)
    {
        return Err(format!("converter limit {bad} is not > 0"));
    }
    let pd = &mut params.plant;
    pd.r_t = r.positive(n, "R_t")?;
    pd.l_t = r.positive(n, "L_t")?;
    pd.c_t = r.positive(n, "C_t")?;
    pd.line_r = r.positive(l, "line R")?;
    pd.line_l = r.positive(l, "line L")?;
    params.exchange = ExchangeTiming {
        period: r.finite("comm.period")?,
        delay: r.finite("comm.delay")?,
    };
    params.exchange.check().map_err(|e| e.to_string())?;
    let init = InitialValues {
        steady_state: match r.u8("init.steady_state")? {
            0 => false,
            1 => true,
            other => return Err(format!("bad init.steady_state {other}")),
        },
        v0: r.vec(n, "V0")?,
        it0: r.vec(n, "I_t0")?,
        i0: r.vec(l, "I0")?,
    };
    let len = r.u32("state length")? as usize;
    let x = r.vec(len, "state")?;
    let state = State::from_slice(n, l, &x).map_err(|e| e.to_string())?;
    let exchange = match r.u8("exchange kind")? {
        0 => Exchange::Continuous,
        1 => {
            let t0 = r.finite("exchange start")?;
            let next = r.u64("next sample")?;
            let pending = r.u32("pending samples")? as usize;
            if pending as u64 > next {
                return Err(format!("{pending} samples pending of {next} taken"));
            }
            let pending = (0..pending)
                .map(|_| r.vec(n, "pending sample"))
                .collect::<Result<_, _>>()?;
            let held = r.vec(n, "held values")?;
            Exchange::Sampled(Sampled {
                t0,
                held,
                next,
                pending,
            })
        }
        2 => {
            let t0 = r.finite("exchange start")?;
            let cell = r.finite("delay grid cell")?;
            let lag = r.u64("delay grid cells")?;
            let grid = r.u64("delay grid point")?;
            let y0 = r.vec(n, "start values")?;
            let points = r.u32("recorded points")? as u64;
            if points > lag.saturating_add(4) {
                return Err(format!(
                    "{points} recorded points for a delay of {lag} cells"
                ));
            }
            let history = r.vec(points as usize * n, "recorded values")?.into();
            Exchange::Delayed(Delayed {
                t0,
                cell,
                lag,
                grid,
                y0,
                history,
            })
        }
        other => return Err(format!("bad exchange kind {other}")),
    };
    exchange.check_restored(&params.exchange, n)?;
    let negative_y = (0..n)
        .map(|_| match r.u8("negative load.Y flag")? {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(format!("bad negative load.Y flag {other}")),
        })
        .collect::<Result<Vec<_>, _>>()?;
    let envelope_inside = match r.u8("envelope.inside")? {
        0 => false,
        1 => true,
        other => return Err(format!("bad envelope.inside {other}")),
    };
    if r.at != body.len() {
        return Err(format!("{} unexpected trailing bytes", body.len() - r.at));
    }
    Ok(Data {
        phase,
        time,
        stop_time,
        inputs: Inputs {
            load_y,
            load_i,
            load_p,
            w_v,
            w_c,
            w_line,
            layers,
            links_up,
            y_hat,
        },
        params,
        init,
        state,
        exchange,
        negative_y,
        envelope_inside,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::tests::{design, grid};
    use crate::model::{Delayed, ExchangeTiming, Sampled};

    const GUID: &str = "{00000000-0000-4000-8000-000000000000}";

    /// A snapshot in which every field differs from its start value (a design with a
    /// sharing network, a sampled exchange with samples in flight).
    fn busy() -> (Design, Data) {
        let d = crate::model::tests_exchange::secondary_design(true);
        let mut data = Data::from_design(&d);
        data.inputs.links_up[1] = false;
        data.inputs.y_hat = Some(vec![0.5, 0.25, -0.125, 1.0]);
        data.params.exchange = ExchangeTiming {
            period: 0.01,
            delay: 0.025,
        };
        data.exchange = Exchange::Sampled(Sampled {
            t0: 0.0625,
            held: vec![0.75, 0.5, 0.25, 0.125],
            next: 7,
            pending: vec![vec![1.0, 2.0, 3.0, 4.0], vec![-1.0, -2.0, -3.0, -4.0]].into(),
        });
        data.phase = Phase::StepFailed;
        data.time = 0.125;
        data.stop_time = Some(3.5);
        data.inputs.load_y[1] = 0.3;
        data.inputs.load_i[2] = -4.5;
        data.inputs.load_p[3] = -20.0;
        data.negative_y[2] = true;
        data.inputs.w_v[0] = -0.25;
        data.inputs.w_c[1] = 1e-3;
        data.inputs.w_line[0] = -2.0;
        data.inputs.layers.secondary = true;
        data.inputs.layers.local = false;
        data.params.v_ref[0] = 47.5;
        data.params.kp[1] = -0.75;
        data.params.ki[2] = 11.0;
        data.params.kc[3] = -1.25;
        data.envelope_inside = false;
        data.params.k[(0, 1)] = 3.25;
        data.params.i_s = 0.625;
        data.params.mode = crate::model::ControlMode::Droop;
        data.params.cpl_v_th = 30.0;
        data.params.limits.enabled = false;
        data.params.limits.v_in[2] = 97.5;
        data.params.limits.i_max[0] = 12.25;
        data.params.limits.t_aw[1] = 2.5e-3;
        data.params.plant.l_t[2] = 0.02;
        data.params.plant.line_r[3] = 0.5;
        data.init.steady_state = false;
        data.init.v0[3] = 48.0;
        data.init.it0[2] = 1.5;
        data.init.i0[1] = -0.5;
        let x: Vec<f64> = (0..data.state.to_vec().len())
            .map(|i| (i as f64 + 0.1).sin() * 1e3)
            .collect();
        data.state = State::from_slice(4, d.microgrid.n_lines(), &x).unwrap();
        (d, data)
    }

    /// `bytes` with its checksum recomputed (to reach the checks behind it).
    fn resealed(mut bytes: Vec<u8>) -> Vec<u8> {
        let body = bytes.len() - 8;
        let sum = fnv1a_64(&bytes[..body]);
        bytes[body..].copy_from_slice(&sum.to_le_bytes());
        bytes
    }

    #[test]
    fn a_snapshot_round_trips_bit_for_bit() {
        let (d, data) = busy();
        let bytes = encode(GUID, &data);
        let back = decode(&bytes, GUID, &d).unwrap();
        assert_eq!(back, data);
        assert_eq!(
            back.state
                .to_vec()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            data.state
                .to_vec()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        );
        assert_eq!(encode(GUID, &back), bytes);
        // the start state too, without a stop time
        let start = Data::from_design(&d);
        assert_eq!(decode(&encode(GUID, &start), GUID, &d).unwrap(), start);
        // a delayed exchange with its history
        let mut delayed = data.clone();
        delayed.params.exchange = ExchangeTiming {
            period: 0.0,
            delay: 5e-4,
        };
        delayed.exchange = Exchange::Delayed(Delayed {
            t0: 0.5,
            cell: 1e-4,
            lag: 5,
            grid: 7,
            y0: vec![0.1, 0.2, 0.3, 0.4],
            history: (0..32).map(|k| k as f64 * 0.01).collect(),
        });
        assert_eq!(decode(&encode(GUID, &delayed), GUID, &d).unwrap(), delayed);
        // an exchange that cannot be one of these parameters is refused
        let mut wrong = delayed.clone();
        wrong.params.exchange.period = 0.01;
        let e = decode(&encode(GUID, &wrong), GUID, &d).unwrap_err();
        assert!(e.contains("delayed exchange with comm.period > 0"), "{e}");
        let mut short = delayed;
        if let Exchange::Delayed(x) = &mut short.exchange {
            x.history.truncate(28);
        }
        let e = decode(&encode(GUID, &short), GUID, &d).unwrap_err();
        assert!(e.contains("recorded values"), "{e}");
    }

    #[test]
    fn every_damaged_byte_and_every_truncation_is_refused() {
        let (d, data) = busy();
        let bytes = encode(GUID, &data);
        for at in 0..bytes.len() {
            for flip in [0x01u8, 0x80] {
                let mut bad = bytes.clone();
                bad[at] ^= flip;
                assert!(
                    decode(&bad, GUID, &d).is_err(),
                    "byte {at} ^ {flip:#x} accepted"
                );
            }
        }
        for len in 0..bytes.len() {
            let e = decode(&bytes[..len], GUID, &d).unwrap_err();
            assert!(!e.is_empty());
        }
        let mut longer = bytes.clone();
        longer.insert(bytes.len() - 8, 0);
        let e = decode(&resealed(longer), GUID, &d).unwrap_err();
        assert!(e.contains("trailing"), "{e}");
    }

    #[test]
    fn states_of_another_version_design_or_size_are_refused_with_the_reason() {
        let (d, data) = busy();
        let bytes = encode(GUID, &data);
        for old in [1u32, 2, 3] {
            let mut v = bytes.clone();
            v[8..12].copy_from_slice(&old.to_le_bytes());
            let e = decode(&resealed(v), GUID, &d).unwrap_err();
            assert!(
                e.contains(&format!(
                    "format version {old}, this binary reads version 4"
                )),
                "{e}"
            );
        }
        let mut other_version = bytes.clone();
        let next = SERIAL_VERSION + 1;
        other_version[8..12].copy_from_slice(&next.to_le_bytes());
        let e = decode(&resealed(other_version), GUID, &d).unwrap_err();
        assert!(e.contains(&format!("format version {next}")), "{e}");
        let other = "{00000000-0000-4000-8000-000000000001}";
        let e = decode(&bytes, other, &d).unwrap_err();
        assert!(e.contains("another FMU"), "{e}");
        let ten = design(&grid("paper-10dg.json"), 0.0);
        let e = decode(&bytes, GUID, &ten).unwrap_err();
        assert!(e.contains("4 DGs"), "{e}");
        // the same grid without the sharing network: no link switches
        let plain = design(&grid("paper-4dg.json"), 2.0);
        let e = decode(&bytes, GUID, &plain).unwrap_err();
        assert!(e.contains("4 communication links, this FMU has 0"), "{e}");
        let e = decode(b"DCMGFMU", GUID, &d).unwrap_err();
        assert!(e.contains("too short"), "{e}");
        let mut magic = bytes.clone();
        magic[0] = b'X';
        assert!(decode(&magic, GUID, &d).unwrap_err().contains("magic"));
    }

    #[test]
    fn sealed_buffers_with_impossible_values_are_refused() {
        let (d, data) = busy();
        let bytes = encode(GUID, &data);
        // the phase byte follows magic, version, GUID length and GUID
        let phase_at = 8 + 4 + 4 + GUID.len();
        let mut bad = bytes.clone();
        bad[phase_at] = 8;
        assert!(decode(&resealed(bad), GUID, &d)
            .unwrap_err()
            .contains("bad phase"));
        // time: the next 8 bytes
        let mut bad = bytes.clone();
        bad[phase_at + 1..phase_at + 9].copy_from_slice(&f64::NAN.to_bits().to_le_bytes());
        assert!(decode(&resealed(bad), GUID, &d)
            .unwrap_err()
            .contains("time is not finite"));
        // a negative conductance (the FMU never stores one)
        let mut neg = data.clone();
        neg.inputs.load_y[0] = -1.0;
        let e = decode(&encode(GUID, &neg), GUID, &d).unwrap_err();
        assert!(e.contains("negative load.Y"), "{e}");
        // flag bytes that are not 0 or 1: the last negative load.Y flag, envelope.inside
        for (back, what) in [
            (2, "bad negative load.Y flag 2"),
            (1, "bad envelope.inside 2"),
        ] {
            let mut bad = encode(GUID, &data);
            let at = bad.len() - 8 - back;
            bad[at] = 2;
            let e = decode(&resealed(bad), GUID, &d).unwrap_err();
            assert!(e.contains(what), "{e}");
        }
        // a converter limit that is not > 0
        let mut zero = data.clone();
        zero.params.limits.i_max[3] = 0.0;
        let e = decode(&encode(GUID, &zero), GUID, &d).unwrap_err();
        assert!(e.contains("converter limit 0 is not > 0"), "{e}");
    }
}
