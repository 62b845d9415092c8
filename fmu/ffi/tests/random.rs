//! Random FMI call sequences against the built `libdcmg.so`: random order of
//! every function, random arguments — NULL arrays with non-zero counts, huge counts,
//! unknown value references, NaN/Inf/negative values, h ≤ 0, times past the stop time,
//! stale and foreign FMU-state handles, damaged serialized states. Nothing may crash or
//! report fmi2Fatal (a caught panic); every status is OK, Discard or Error. Also: 100 full
//! lifecycles and repeated dlopen/dlclose.
//!
//! `DCMG_RANDOM_CASES` sets the number of sequences (default 10 000).

#![allow(non_snake_case)]

mod common;
use common::*;
use proptest::prelude::*;
use std::ffi::{c_char, c_int, c_void};

#[derive(Debug, Clone)]
enum Call {
    Setup {
        stop: Option<f64>,
        start: f64,
    },
    Enter,
    Exit,
    Terminate,
    Reset,
    DoStep {
        dt: f64,
        h: f64,
    },
    SetReal {
        vr: u32,
        value: f64,
        count: usize,
        null: bool,
    },
    GetReal {
        vr: u32,
        count: usize,
        null: bool,
    },
    SetInteger {
        vr: u32,
        value: c_int,
    },
    SetBoolean {
        vr: u32,
        value: c_int,
    },
    GetInteger {
        vr: u32,
    },
    GetState,
    SetState {
        which: usize,
    },
    FreeState {
        which: usize,
    },
    RoundTrip {
        which: usize,
        damage: Option<usize>,
    },
    Debug {
        on: bool,
        bad_category: bool,
    },
    Status {
        kind: c_int,
    },
    CancelStep,
    Unsupported,
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(-1.0),
        Just(0.0),
        Just(1e-3),
        Just(1.0),
        Just(48.0),
        Just(1e300),
        Just(-1e300),
        -100.0..100.0f64,
    ]
}

fn step() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(-1e-3),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(1e-4),
        Just(1e-3),
        Just(3.7e-4),
        Just(0.5),
        Just(1e9),
        1e-6..1e-2f64,
    ]
}

fn value_reference() -> impl Strategy<Value = u32> {
    prop_oneof![0..120u32, Just(1_000_000u32), Just(u32::MAX)]
}

fn call() -> impl Strategy<Value = Call> {
    prop_oneof![
        (
            proptest::option::of(prop_oneof![
                Just(0.05),
                Just(1.0),
                Just(-1.0),
                Just(f64::NAN)
            ]),
            prop_oneof![Just(0.0), Just(f64::NAN), Just(1.0)]
        )
            .prop_map(|(stop, start)| Call::Setup { stop, start }),
        Just(Call::Enter),
        Just(Call::Exit),
        Just(Call::Terminate),
        Just(Call::Reset),
        (
            prop_oneof![Just(0.0), Just(0.0), Just(1e-3), Just(-5.0)],
            step()
        )
            .prop_map(|(dt, h)| Call::DoStep { dt, h }),
        (
            value_reference(),
            value(),
            prop_oneof![Just(0usize), Just(1), Just(3), Just(1usize << 40)],
            any::<bool>()
        )
            .prop_map(|(vr, value, count, null)| Call::SetReal {
                vr,
                value,
                count,
                null
            }),
        (
            value_reference(),
            prop_oneof![Just(0usize), Just(1), Just(usize::MAX)],
            any::<bool>()
        )
            .prop_map(|(vr, count, null)| Call::GetReal { vr, count, null }),
        (
            value_reference(),
            prop_oneof![Just(0), Just(1), Just(2), Just(-7), Just(c_int::MAX)]
        )
            .prop_map(|(vr, value)| Call::SetInteger { vr, value }),
        (value_reference(), prop_oneof![Just(0), Just(1), Just(-3)])
            .prop_map(|(vr, value)| Call::SetBoolean { vr, value }),
        value_reference().prop_map(|vr| Call::GetInteger { vr }),
        Just(Call::GetState),
        (0..4usize).prop_map(|which| Call::SetState { which }),
        (0..4usize).prop_map(|which| Call::FreeState { which }),
        (0..4usize, proptest::option::of(0..400usize))
            .prop_map(|(which, damage)| Call::RoundTrip { which, damage }),
        (any::<bool>(), any::<bool>())
            .prop_map(|(on, bad_category)| Call::Debug { on, bad_category }),
        (-1..5 as c_int).prop_map(|kind| Call::Status { kind }),
        Just(Call::CancelStep),
        Just(Call::Unsupported),
    ]
}

/// Execute one call; returns its status.
fn execute(c: C, t: &mut f64, states: &mut Vec<*mut c_void>, call: &Call) -> c_int {
    let a = &fixture().api;
    let pick = |states: &Vec<*mut c_void>, which: usize| -> *mut c_void {
        // Stale, foreign and garbage handles included.
        states
            .get(which)
            .copied()
            .unwrap_or(0xdead_beef as *mut c_void)
    };
    // SAFETY: every array passed is NULL or has at least `count` elements; huge counts are
    // only ever passed with NULL pointers (a real importer bug we must survive).
    unsafe {
        match call {
            Call::Setup { stop, start } => (a.fmi2SetupExperiment)(
                c,
                0,
                0.0,
                *start,
                stop.is_some() as c_int,
                stop.unwrap_or(0.0),
            ),
            Call::Enter => (a.fmi2EnterInitializationMode)(c),
            Call::Exit => (a.fmi2ExitInitializationMode)(c),
            Call::Terminate => (a.fmi2Terminate)(c),
            Call::Reset => {
                *t = 0.0;
                (a.fmi2Reset)(c)
            }
            Call::DoStep { dt, h } => {
                let s = (a.fmi2DoStep)(c, *t + dt, *h, 1);
                if s == OK {
                    *t += dt + h;
                }
                s
            }
            Call::SetReal {
                vr,
                value,
                count,
                null,
            } => {
                let vrs = vec![*vr; (*count).min(3)];
                let vals = vec![*value; (*count).min(3)];
                if *null || *count > 3 {
                    (a.fmi2SetReal)(c, std::ptr::null(), *count, std::ptr::null())
                } else {
                    (a.fmi2SetReal)(c, vrs.as_ptr(), *count, vals.as_ptr())
                }
            }
            Call::GetReal { vr, count, null } => {
                let vrs = [*vr];
                let mut out = [0.0f64];
                if *null || *count > 1 {
                    (a.fmi2GetReal)(c, std::ptr::null(), *count, std::ptr::null_mut())
                } else {
                    (a.fmi2GetReal)(c, vrs.as_ptr(), *count, out.as_mut_ptr())
                }
            }
            Call::SetInteger { vr, value } => (a.fmi2SetInteger)(c, vr, 1, value),
            Call::SetBoolean { vr, value } => (a.fmi2SetBoolean)(c, vr, 1, value),
            Call::GetInteger { vr } => {
                let mut out: c_int = 0;
                (a.fmi2GetInteger)(c, vr, 1, &mut out)
            }
            Call::GetState => {
                let mut s: *mut c_void = std::ptr::null_mut();
                let status = (a.fmi2GetFMUstate)(c, &mut s);
                if status == OK {
                    states.push(s);
                }
                status
            }
            Call::SetState { which } => (a.fmi2SetFMUstate)(c, pick(states, *which)),
            Call::FreeState { which } => {
                let mut s = pick(states, *which);
                (a.fmi2FreeFMUstate)(c, &mut s)
            }
            Call::RoundTrip { which, damage } => {
                let s = pick(states, *which);
                let mut size = 0usize;
                let status = (a.fmi2SerializedFMUstateSize)(c, s, &mut size);
                if status != OK {
                    return status;
                }
                let mut bytes = vec![0 as c_char; size];
                let status = (a.fmi2SerializeFMUstate)(c, s, bytes.as_mut_ptr(), size);
                if status != OK {
                    return status;
                }
                if let Some(at) = damage {
                    let at = at % bytes.len();
                    bytes[at] ^= 0x5a;
                }
                let mut restored: *mut c_void = std::ptr::null_mut();
                let status =
                    (a.fmi2DeSerializeFMUstate)(c, bytes.as_ptr(), bytes.len(), &mut restored);
                if damage.is_some() {
                    assert_ne!(status, OK, "a damaged buffer was accepted");
                } else if status == OK {
                    states.push(restored);
                }
                status
            }
            Call::Debug { on, bad_category } => {
                let cat = if *bad_category {
                    c"nonsense%s".as_ptr()
                } else {
                    c"logCalls".as_ptr()
                };
                let cats = [cat];
                (a.fmi2SetDebugLogging)(c, *on as c_int, 1, cats.as_ptr())
            }
            Call::Status { kind } => {
                let mut x = 0.0;
                let mut b: c_int = 0;
                let s1 = (a.fmi2GetRealStatus)(c, *kind, &mut x);
                let s2 = (a.fmi2GetBooleanStatus)(c, *kind, &mut b);
                s1.max(s2)
            }
            Call::CancelStep => (a.fmi2CancelStep)(c),
            Call::Unsupported => (a.fmi2GetRealOutputDerivatives)(
                c,
                std::ptr::null(),
                0,
                std::ptr::null(),
                std::ptr::null_mut(),
            ),
        }
    }
}

fn cases() -> u32 {
    std::env::var("DCMG_RANDOM_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_call_sequences_never_crash_nor_panic(calls in proptest::collection::vec(call(), 1..25)) {
        let (c, tag) = instantiate();
        let mut t = 0.0;
        let mut states = Vec::new();
        for call in &calls {
            let status = execute(c, &mut t, &mut states, call);
            prop_assert!(
                status == OK || status == WARNING || status == DISCARD || status == ERROR,
                "{call:?} returned {status}: {:?}", messages(tag)
            );
        }
        free(c);
        prop_assert!(
            !messages(tag).iter().any(|m| m.starts_with("[logStatusFatal]") || m.contains("panic caught")),
            "{:?}", messages(tag)
        );
    }
}

#[test]
fn one_hundred_lifecycles_and_repeated_dlopen() {
    for _ in 0..100 {
        let (c, _) = instantiate();
        start(c, Some(1.0));
        run(c, 4.0, 5, 1e-3);
        free(c);
    }
    for _ in 0..20 {
        let api = Api::load(&fixture().library);
        // SAFETY: static string.
        let v = unsafe { std::ffi::CStr::from_ptr((api.fmi2GetVersion)()) };
        assert_eq!(v.to_str().unwrap(), "2.0");
        drop(api);
    }
}
