//! Integration tests of the built `libdcmg.so`, loaded with libloading exactly as an
//! importer would: legal and illegal call sequences (a table checked against the FMI 2.0
//! standard's state machine, written out here independently of the FMU's own masks), bad
//! values, two instances and threads, FMU-state round trips, the resource URI forms, and
//! the ELF NEEDED entries. Designs come from the designer's code (local-only baseline),
//! never from hand-typed gains.

#![allow(non_snake_case)]

mod common;
use common::*;
use std::ffi::{c_char, c_int, c_void, CStr, CString};

#[test]
fn needed_entries_are_only_the_c_runtime() {
    let out = std::process::Command::new("readelf")
        .arg("-d")
        .arg(&fixture().library)
        .output()
        .expect("readelf runs");
    let text = String::from_utf8_lossy(&out.stdout);
    let needed: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("(NEEDED)"))
        .filter_map(|l| l.split('[').nth(1)?.split(']').next())
        .collect();
    assert!(!needed.is_empty(), "no NEEDED entries parsed from:\n{text}");
    let allowed = [
        "libc.so.6",
        "libm.so.6",
        "libgcc_s.so.1",
        "libpthread.so.0",
        "libdl.so.2",
    ];
    for lib in &needed {
        assert!(
            allowed.contains(lib) || lib.starts_with("ld-linux"),
            "{lib} is not part of the C runtime (NEEDED: {needed:?})"
        );
    }
}

#[test]
fn a_legal_run_reaches_a_finite_state() {
    let (c, tag) = instantiate();
    start(c, Some(1.0));
    let bits = run(c, 5.0, 200, 1e-3);
    assert!(bits.iter().all(|b| f64::from_bits(*b).is_finite()));
    let a = &fixture().api;
    let mut t = 0.0;
    // SAFETY: live instance, valid out pointer.
    unsafe {
        assert_eq!((a.fmi2GetRealStatus)(c, 2, &mut t), OK);
        assert_eq!((a.fmi2Terminate)(c), OK);
    }
    assert!((t - 0.2).abs() < 1e-12, "last successful time {t}");
    free(c);
    assert!(
        messages(tag).iter().all(|m| !m.contains("logStatusError")),
        "{:?}",
        messages(tag)
    );
    // SAFETY: a static string.
    let version = unsafe { CStr::from_ptr((a.fmi2GetVersion)()) };
    assert_eq!(version.to_str().unwrap(), "2.0");
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum P {
    Instantiated,
    Init,
    StepComplete,
    StepFailed,
    Terminated,
    Error,
}

/// Drive a fresh instance to `phase`; returns None if the phase could not be reached.
fn drive(phase: P) -> Option<(C, usize)> {
    let a = &fixture().api;
    let (c, tag) = instantiate();
    // SAFETY: live instance.
    unsafe {
        match phase {
            P::Instantiated => {}
            P::Init => {
                assert_eq!((a.fmi2EnterInitializationMode)(c), OK);
            }
            P::StepComplete => start(c, None),
            P::Terminated => {
                start(c, None);
                assert_eq!((a.fmi2Terminate)(c), OK);
            }
            P::Error => {
                assert_eq!((a.fmi2DoStep)(c, 0.0, 1e-3, 1), ERROR);
            }
            P::StepFailed => {
                // Destabilise the loop and take a step long enough to overflow.
                for i in 1..=4 {
                    assert_eq!(set_real(c, &format!("DG{i}.kP"), 1e6), OK);
                    assert_eq!(set_real(c, &format!("DG{i}.kI"), 1e6), OK);
                }
                start(c, None);
                if (a.fmi2DoStep)(c, 0.0, 1e6, 1) != DISCARD {
                    free(c);
                    return None;
                }
            }
        }
    }
    Some((c, tag))
}

#[test]
fn call_sequence_table_follows_the_standard() {
    use P::*;
    let a = &fixture().api;
    let f = fixture();
    // A snapshot and its bytes, taken while instantiated, for the state functions.
    let (donor, _) = instantiate();
    let mut donor_state: *mut c_void = std::ptr::null_mut();
    let mut size = 0usize;
    // SAFETY: live instance, valid out pointers.
    let bytes = unsafe {
        assert_eq!((a.fmi2GetFMUstate)(donor, &mut donor_state), OK);
        assert_eq!(
            (a.fmi2SerializedFMUstateSize)(donor, donor_state, &mut size),
            OK
        );
        let mut b = vec![0 as c_char; size];
        assert_eq!(
            (a.fmi2SerializeFMUstate)(donor, donor_state, b.as_mut_ptr(), size),
            OK
        );
        b
    };
    // The FMI 2.0.4 co-simulation state machine (§4.2.4, table of allowed calls):
    // (name, phases in which the call is allowed; None = never provided by this FMU).
    let all = [
        Instantiated,
        Init,
        StepComplete,
        StepFailed,
        Terminated,
        Error,
    ];
    let readable = [Init, StepComplete, StepFailed, Terminated, Error];
    let settable = [Instantiated, Init, StepComplete];
    let table: Vec<(&str, Option<Vec<P>>)> = vec![
        ("fmi2SetDebugLogging", Some(all.to_vec())),
        ("fmi2SetupExperiment", Some(vec![Instantiated])),
        ("fmi2EnterInitializationMode", Some(vec![Instantiated])),
        ("fmi2ExitInitializationMode", Some(vec![Init])),
        ("fmi2Terminate", Some(vec![StepComplete, StepFailed])),
        ("fmi2Reset", Some(all.to_vec())),
        ("fmi2GetReal", Some(readable.to_vec())),
        ("fmi2GetInteger", Some(readable.to_vec())),
        ("fmi2GetBoolean", Some(readable.to_vec())),
        ("fmi2GetString", Some(readable.to_vec())),
        ("fmi2SetReal", Some(settable.to_vec())),
        ("fmi2SetInteger", Some(settable.to_vec())),
        ("fmi2SetBoolean", Some(settable.to_vec())),
        ("fmi2SetString", Some(settable.to_vec())),
        ("fmi2GetFMUstate", Some(all.to_vec())),
        ("fmi2SetFMUstate", Some(all.to_vec())),
        ("fmi2FreeFMUstate", Some(all.to_vec())),
        ("fmi2SerializedFMUstateSize", Some(all.to_vec())),
        ("fmi2SerializeFMUstate", Some(all.to_vec())),
        ("fmi2DeSerializeFMUstate", Some(all.to_vec())),
        ("fmi2DoStep", Some(vec![StepComplete])),
        (
            "fmi2GetRealStatus",
            Some(vec![StepComplete, StepFailed, Terminated]),
        ),
        (
            "fmi2GetBooleanStatus",
            Some(vec![StepComplete, StepFailed, Terminated]),
        ),
        ("fmi2CancelStep", None),
        ("fmi2GetStatus", None),
        ("fmi2GetIntegerStatus", None),
        ("fmi2GetStringStatus", None),
        ("fmi2GetDirectionalDerivative", None),
        ("fmi2SetRealInputDerivatives", None),
        ("fmi2GetRealOutputDerivatives", None),
        ("fmi2EnterEventMode", None),
        ("fmi2SetTime", None),
    ];
    let (v_out, mode, local, load_y) = (
        vr("DG1.V"),
        vr("control.mode"),
        vr("layers.local"),
        vr("DG1.load.Y"),
    );
    let mut checked = 0;
    let mut phases_reached = Vec::new();
    for phase in all {
        for (name, allowed) in &table {
            let Some((c, tag)) = drive(phase) else {
                continue;
            };
            if !phases_reached.contains(&phase) {
                phases_reached.push(phase);
            }
            // A snapshot of this instance taken before the call (if the phase allows it).
            let mut own: *mut c_void = std::ptr::null_mut();
            // SAFETY: live instance, valid pointers and counts in every call below.
            let status = unsafe {
                let _ = (a.fmi2GetFMUstate)(c, &mut own);
                let mut x = 0.0;
                let mut i: c_int = 0;
                let mut s: *const c_char = std::ptr::null();
                let mut st: *mut c_void = std::ptr::null_mut();
                let mut sz = 0usize;
                match *name {
                    "fmi2SetDebugLogging" => (a.fmi2SetDebugLogging)(c, 1, 0, std::ptr::null()),
                    "fmi2SetupExperiment" => (a.fmi2SetupExperiment)(c, 0, 0.0, 0.0, 0, 0.0),
                    "fmi2EnterInitializationMode" => (a.fmi2EnterInitializationMode)(c),
                    "fmi2ExitInitializationMode" => (a.fmi2ExitInitializationMode)(c),
                    "fmi2Terminate" => (a.fmi2Terminate)(c),
                    "fmi2Reset" => (a.fmi2Reset)(c),
                    "fmi2GetReal" => (a.fmi2GetReal)(c, &v_out, 1, &mut x),
                    "fmi2GetInteger" => (a.fmi2GetInteger)(c, &mode, 1, &mut i),
                    "fmi2GetBoolean" => (a.fmi2GetBoolean)(c, &local, 1, &mut i),
                    "fmi2GetString" => (a.fmi2GetString)(c, std::ptr::null(), 0, &mut s),
                    "fmi2SetReal" => (a.fmi2SetReal)(c, &load_y, 1, &0.1),
                    "fmi2SetInteger" => (a.fmi2SetInteger)(c, &mode, 1, &1),
                    "fmi2SetBoolean" => (a.fmi2SetBoolean)(c, &local, 1, &1),
                    "fmi2SetString" => (a.fmi2SetString)(c, std::ptr::null(), 0, std::ptr::null()),
                    "fmi2GetFMUstate" => (a.fmi2GetFMUstate)(c, &mut st),
                    "fmi2SetFMUstate" => (a.fmi2SetFMUstate)(c, own),
                    "fmi2FreeFMUstate" => (a.fmi2FreeFMUstate)(c, &mut own),
                    "fmi2SerializedFMUstateSize" => (a.fmi2SerializedFMUstateSize)(c, own, &mut sz),
                    "fmi2SerializeFMUstate" => {
                        let mut b = vec![0 as c_char; bytes.len()];
                        (a.fmi2SerializeFMUstate)(c, own, b.as_mut_ptr(), b.len())
                    }
                    "fmi2DeSerializeFMUstate" => {
                        (a.fmi2DeSerializeFMUstate)(c, bytes.as_ptr(), bytes.len(), &mut st)
                    }
                    "fmi2DoStep" => (a.fmi2DoStep)(c, 0.0, 1e-3, 1),
                    "fmi2GetRealStatus" => (a.fmi2GetRealStatus)(c, 2, &mut x),
                    "fmi2GetBooleanStatus" => (a.fmi2GetBooleanStatus)(c, 3, &mut i),
                    "fmi2CancelStep" => (a.fmi2CancelStep)(c),
                    "fmi2GetStatus" => (a.fmi2GetStatus)(c, 0, &mut i),
                    "fmi2GetIntegerStatus" => (a.fmi2GetIntegerStatus)(c, 0, &mut i),
                    "fmi2GetStringStatus" => (a.fmi2GetStringStatus)(c, 1, &mut s),
                    "fmi2GetDirectionalDerivative" => (a.fmi2GetDirectionalDerivative)(
                        c,
                        std::ptr::null(),
                        0,
                        std::ptr::null(),
                        0,
                        std::ptr::null(),
                        std::ptr::null_mut(),
                    ),
                    "fmi2SetRealInputDerivatives" => (a.fmi2SetRealInputDerivatives)(
                        c,
                        std::ptr::null(),
                        0,
                        std::ptr::null(),
                        std::ptr::null(),
                    ),
                    "fmi2GetRealOutputDerivatives" => (a.fmi2GetRealOutputDerivatives)(
                        c,
                        std::ptr::null(),
                        0,
                        std::ptr::null(),
                        std::ptr::null_mut(),
                    ),
                    "fmi2EnterEventMode" => (a.fmi2EnterEventMode)(c),
                    "fmi2SetTime" => (a.fmi2SetTime)(c, 0.0),
                    other => panic!("no call for {other}"),
                }
            };
            let expected_ok = allowed.as_ref().is_some_and(|p| p.contains(&phase));
            if expected_ok {
                assert_eq!(status, OK, "{name} in {phase:?}: {:?}", messages(tag));
            } else {
                assert_eq!(status, ERROR, "{name} in {phase:?} must be refused");
                let log = messages(tag);
                assert!(
                    log.iter()
                        .any(|m| m.contains(name) && m.contains("logStatusError")),
                    "{name} in {phase:?}: no log line naming it: {log:?}"
                );
            }
            checked += 1;
            free(c);
        }
    }
    assert!(
        phases_reached.len() >= 5,
        "phases reached: {phases_reached:?}"
    );
    eprintln!("call-sequence table: {checked} cells, phases {phases_reached:?}");
    let _ = f;
    // SAFETY: live donor instance.
    unsafe {
        assert_eq!((a.fmi2FreeFMUstate)(donor, &mut donor_state), OK);
    }
    assert!(donor_state.is_null());
    free(donor);
}

#[test]
fn bad_values_are_refused_with_a_named_reason_and_the_instance_recovers() {
    let a = &fixture().api;
    let f = fixture();
    type Case = (&'static str, Box<dyn Fn(C) -> c_int>, &'static str);
    let cases: Vec<Case> = vec![
        (
            "NaN load",
            Box::new(|c| set_real(c, "DG1.load.Y", f64::NAN)),
            "DG1.load.Y must be finite",
        ),
        (
            "infinite disturbance",
            Box::new(|c| set_real(c, "DG3.w_v", f64::INFINITY)),
            "DG3.w_v must be finite",
        ),
        (
            "unknown value reference",
            Box::new(|c| {
                let v = 999_999u32;
                // SAFETY: one element.
                unsafe { (fixture().api.fmi2SetReal)(c, &v, 1, &1.0) }
            }),
            "unknown value reference 999999",
        ),
        (
            "zero step",
            // SAFETY: a live instance; no pointer argument.
            Box::new(|c| unsafe { (fixture().api.fmi2DoStep)(c, 0.0, 0.0, 1) }),
            "communicationStepSize must be finite and > 0",
        ),
        (
            "negative step",
            // SAFETY: a live instance; no pointer argument.
            Box::new(|c| unsafe { (fixture().api.fmi2DoStep)(c, 0.0, -1e-3, 1) }),
            "communicationStepSize",
        ),
        (
            "past stop time",
            // SAFETY: a live instance; no pointer argument.
            Box::new(|c| unsafe { (fixture().api.fmi2DoStep)(c, 0.0, 2.0, 1) }),
            "past the declared stop time",
        ),
        (
            "NULL array with a count",
            // SAFETY: NULL arrays, which the FMU must refuse before reading them.
            Box::new(|c| unsafe {
                (fixture().api.fmi2GetReal)(c, std::ptr::null(), 3, std::ptr::null_mut())
            }),
            "is NULL but its count is 3",
        ),
        (
            "output set",
            Box::new(|c| set_real(c, "DG1.V", 1.0)),
            "DG1.V cannot be set",
        ),
        (
            "fixed parameter after init",
            Box::new(|c| set_real(c, "DG1.V0", 1.0)),
            "DG1.V0 cannot be set after",
        ),
        (
            "control.mode out of range",
            Box::new(|c| {
                let v = vr("control.mode");
                // SAFETY: one element.
                unsafe { (fixture().api.fmi2SetInteger)(c, &v, 1, &7) }
            }),
            "control.mode must be one of 1 (dissipativity), 2 (droop), got 7",
        ),
    ];
    for (what, call, expect) in cases {
        let (c, tag) = instantiate();
        start(c, Some(1.0));
        let before = outputs(c);
        assert_eq!(call(c), ERROR, "{what}");
        let log = messages(tag);
        assert!(
            log.iter().any(|m| m.contains(expect)),
            "{what}: no {expect:?} in {log:?}"
        );
        // The refused call changed nothing; reset gives a usable instance again.
        // SAFETY: live instance.
        unsafe {
            assert_eq!((a.fmi2Reset)(c), OK, "{what}: reset");
        }
        start(c, Some(1.0));
        assert_eq!(outputs(c), before, "{what}: state after reset");
        assert_eq!(run(c, 4.0, 4, 1e-3).len(), 4 * before.len());
        free(c);
    }
    // Unknown components: NULL, freed, or garbage — refused, no crash.
    let (c, _) = instantiate();
    free(c);
    // SAFETY: the FMU never dereferences unknown components.
    unsafe {
        assert_eq!((a.fmi2DoStep)(c, 0.0, 1e-3, 1), ERROR);
        assert_eq!((a.fmi2DoStep)(std::ptr::null_mut(), 0.0, 1e-3, 1), ERROR);
        assert_eq!((a.fmi2Reset)(0x1234 as C), ERROR);
        (a.fmi2FreeInstance)(c);
        (a.fmi2FreeInstance)(std::ptr::null_mut());
    }
    // Wrong GUID, model exchange, missing resources.
    let tag = NEXT_TAG.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let cb = keep(callbacks(tag));
    // SAFETY: valid strings and callbacks.
    unsafe {
        let bad = (a.fmi2Instantiate)(
            c"x".as_ptr(),
            1,
            c"{00000000-0000-0000-0000-000000000000}".as_ptr(),
            f.uri.as_ptr(),
            cb,
            0,
            0,
        );
        assert!(bad.is_null());
        let me = (a.fmi2Instantiate)(c"x".as_ptr(), 0, f.guid.as_ptr(), f.uri.as_ptr(), cb, 0, 0);
        assert!(me.is_null());
        let nowhere = (a.fmi2Instantiate)(
            c"x".as_ptr(),
            1,
            f.guid.as_ptr(),
            c"file:///nonexistent/dir".as_ptr(),
            cb,
            0,
            0,
        );
        assert!(nowhere.is_null());
        let null_guid =
            (a.fmi2Instantiate)(c"x".as_ptr(), 1, std::ptr::null(), f.uri.as_ptr(), cb, 0, 0);
        assert!(null_guid.is_null());
    }
    let log = messages(tag).join("\n");
    for expect in [
        "does not match this FMU's",
        "co-simulation (fmi2CoSimulation = 1) only",
        "cannot read design.json",
        "fmuGUID is NULL",
    ] {
        assert!(log.contains(expect), "no {expect:?} in\n{log}");
    }
}

#[test]
fn resource_uris_in_every_usual_shape() {
    let f = fixture();
    let path = f.resources.display().to_string();
    for uri in [
        format!("file://{}", path.replace(' ', "%20")),
        format!("file://{path}/"),
        format!("file:{}", path.replace(' ', "%20")),
        format!("file://localhost{}", path.replace(' ', "%20")),
        path.clone(),
    ] {
        let tag = NEXT_TAG.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let cb = keep(callbacks(tag));
        let uri_c = CString::new(uri.clone()).unwrap();
        // SAFETY: valid strings and callbacks.
        let c = unsafe {
            (f.api.fmi2Instantiate)(c"u".as_ptr(), 1, f.guid.as_ptr(), uri_c.as_ptr(), cb, 0, 0)
        };
        assert!(!c.is_null(), "{uri}: {:?}", messages(tag));
        free(c);
    }
}

#[test]
fn two_instances_and_threads_do_not_interfere() {
    let steps = 60;
    let alone: Vec<Vec<u64>> = [2.0, 6.0]
        .iter()
        .map(|load| {
            let (c, _) = instantiate();
            start(c, None);
            let r = run(c, *load, steps, 1e-3);
            free(c);
            r
        })
        .collect();
    // Interleaved in one thread.
    let (c1, _) = instantiate();
    let (c2, _) = instantiate();
    start(c1, None);
    start(c2, None);
    let (mut r1, mut r2) = (Vec::new(), Vec::new());
    let a = &fixture().api;
    for k in 0..steps {
        for (c, load, r) in [(c1, 2.0, &mut r1), (c2, 6.0, &mut r2)] {
            if k == steps / 2 {
                assert_eq!(set_real(c, "DG2.load.I", load), OK);
            }
            // SAFETY: live instances.
            assert_eq!(unsafe { (a.fmi2DoStep)(c, k as f64 * 1e-3, 1e-3, 1) }, OK);
            r.extend(outputs(c).iter().map(|x| x.to_bits()));
        }
    }
    free(c1);
    free(c2);
    assert_eq!(r1, alone[0]);
    assert_eq!(r2, alone[1]);
    // Eight threads.
    let handles: Vec<_> = (0..8)
        .map(|i| {
            std::thread::spawn(move || {
                let (c, _) = instantiate();
                start(c, None);
                let r = run(c, if i % 2 == 0 { 2.0 } else { 6.0 }, steps, 1e-3);
                free(c);
                r
            })
        })
        .collect();
    for (i, h) in handles.into_iter().enumerate() {
        assert_eq!(h.join().unwrap(), alone[i % 2], "thread {i}");
    }
}

#[test]
fn fmu_state_round_trips_bit_for_bit_and_corrupt_buffers_are_refused() {
    let a = &fixture().api;
    let (c, tag) = instantiate();
    start(c, None);
    run(c, 3.0, 20, 1e-3);
    let mut state: *mut c_void = std::ptr::null_mut();
    let mut size = 0usize;
    // SAFETY: live instance, valid pointers.
    let bytes = unsafe {
        assert_eq!((a.fmi2GetFMUstate)(c, &mut state), OK);
        assert_eq!((a.fmi2SerializedFMUstateSize)(c, state, &mut size), OK);
        let mut b = vec![0 as c_char; size];
        assert_eq!(
            (a.fmi2SerializeFMUstate)(c, state, b.as_mut_ptr(), size),
            OK
        );
        // A buffer one byte short is refused.
        assert_eq!(
            (a.fmi2SerializeFMUstate)(c, state, b.as_mut_ptr(), size - 1),
            ERROR
        );
        assert_eq!((a.fmi2Reset)(c), OK);
        start(c, None);
        run(c, 3.0, 20, 1e-3);
        b
    };
    let step_from = |c: C, t0: f64| -> Vec<u64> {
        let mut out = Vec::new();
        for k in 0..30 {
            if k == 10 {
                assert_eq!(set_real(c, "DG1.load.I", 7.0), OK);
            }
            // SAFETY: live instance.
            let status = unsafe { (a.fmi2DoStep)(c, t0 + k as f64 * 1e-3, 1e-3, 1) };
            assert_eq!(status, OK);
            out.extend(outputs(c).iter().map(|x| x.to_bits()));
        }
        out
    };
    let t0 = 20.0 * 1e-3;
    let first = step_from(c, t0);
    // SAFETY: a handle this instance issued.
    unsafe { assert_eq!((a.fmi2SetFMUstate)(c, state), OK) };
    let again = step_from(c, t0);
    assert_eq!(first, again, "set FMU state, same trajectory bit for bit");
    // Deserialized into a new instance.
    let (c2, tag2) = instantiate();
    let mut s2: *mut c_void = std::ptr::null_mut();
    // SAFETY: valid buffer and out pointer.
    unsafe {
        assert_eq!(
            (a.fmi2DeSerializeFMUstate)(c2, bytes.as_ptr(), bytes.len(), &mut s2),
            OK
        );
        assert_eq!((a.fmi2SetFMUstate)(c2, s2), OK);
    }
    assert_eq!(
        step_from(c2, t0),
        first,
        "deserialized state, same trajectory"
    );
    // Corrupt, truncated and wrong-version buffers are refused.
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x10;
    let mut version = bytes.clone();
    version[8] = 9;
    for (what, buf) in [
        ("corrupted", flipped),
        ("truncated", bytes[..bytes.len() - 9].to_vec()),
        ("empty", Vec::new()),
        ("wrong version", version),
    ] {
        let (c3, tag3) = instantiate();
        let mut s3: *mut c_void = std::ptr::null_mut();
        // SAFETY: valid buffer and out pointer.
        let status = unsafe { (a.fmi2DeSerializeFMUstate)(c3, buf.as_ptr(), buf.len(), &mut s3) };
        assert_eq!(status, ERROR, "{what}");
        assert!(s3.is_null());
        let log = messages(tag3);
        assert!(
            log.iter().any(|m| m.contains("fmi2DeSerializeFMUstate")),
            "{what}: {log:?}"
        );
        free(c3);
    }
    // A handle of another instance, and a freed one, are refused.
    // SAFETY: handles are compared, never dereferenced.
    unsafe {
        assert_eq!((a.fmi2FreeFMUstate)(c, &mut state), OK);
        assert!(state.is_null());
        assert_eq!((a.fmi2SetFMUstate)(c, s2), ERROR);
    }
    assert!(messages(tag)
        .iter()
        .any(|m| m.contains("unknown FMU state handle")));
    free(c);
    free(c2);
    let _ = tag2;
}

#[test]
fn percent_in_messages_is_escaped() {
    let (c, tag) = instantiate();
    let a = &fixture().api;
    let cat = CString::new("no%such%category").unwrap();
    let cats = [cat.as_ptr()];
    // SAFETY: one valid string.
    let status = unsafe { (a.fmi2SetDebugLogging)(c, 1, 1, cats.as_ptr()) };
    assert_eq!(status, ERROR);
    assert!(
        messages(tag)
            .iter()
            .any(|m| m.contains("no%%such%%category")),
        "{:?}",
        messages(tag)
    );
    free(c);
}

/// The load inputs at the C boundary: a negative current and a negative power are accepted
/// (fmi2OK) and simulated; a negative conductance is stored as 0 with fmi2Warning and one
/// `logStatusWarning` line per excursion below 0, however many steps it lasts.
#[test]
fn signed_loads_are_simulated_and_a_negative_conductance_warns_once() {
    let a = &fixture().api;
    let (c, tag) = instantiate();
    start(c, None);
    assert_eq!(set_real(c, "DG2.load.I", -1.0), OK);
    assert_eq!(set_real(c, "DG4.load.P", -5.0), OK);
    let warnings = || {
        LOG.lock()
            .unwrap()
            .iter()
            .filter(|r| r.0 == tag && r.2 == "logStatusWarning")
            .map(|r| (r.1, r.3.clone()))
            .collect::<Vec<_>>()
    };
    let mut t = 0.0;
    for (k, y) in [-0.5, -0.25, -0.5, 0.1, 0.1, -0.01, -0.02]
        .iter()
        .enumerate()
    {
        let status = set_real(c, "DG2.load.Y", *y);
        assert_eq!(status, if *y < 0.0 { WARNING } else { OK }, "set {k}: {y}");
        let mut stored = 0.0;
        let v = vr("DG2.load.Y");
        // SAFETY: one element each.
        unsafe {
            assert_eq!((a.fmi2GetReal)(c, &v, 1, &mut stored), OK);
            assert_eq!((a.fmi2DoStep)(c, t, 1e-3, 1), OK, "step {k}");
        }
        t += 1e-3;
        assert_eq!(stored, y.max(0.0));
    }
    let w = warnings();
    assert_eq!(w.len(), 2, "one line per excursion below 0: {w:?}");
    assert!(w.iter().all(|(status, _)| *status == WARNING));
    assert!(
        w[0].1.contains("DG2.load.Y = -0.5 S is negative: set to 0"),
        "{w:?}"
    );
    assert!(w[1].1.contains("DG2.load.Y = -0.01 S"), "{w:?}");
    assert!(outputs(c).iter().all(|x| x.is_finite()));
    free(c);
}
