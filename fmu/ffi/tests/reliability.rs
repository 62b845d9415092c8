//! Reliability tests of the built `libdcmg.so` that `random.rs` and `shell.rs` leave open:
//!
//! * **Random sequences against an oracle.** `random.rs` checks that random calls never
//!   crash; here every call of a random sequence has its status *predicted* by a small
//!   model of the FMI 2.0.4 co-simulation state machine written in this file (§4.2.4:
//!   which function is legal in which state; an fmi2Error puts the instance into `error`;
//!   `fmi2Reset` returns to `instantiated`; an FMU state carries the whole instance state,
//!   phase and time included). Arguments are valid or deliberately bad (NaN/Inf, unknown
//!   value references, NULL arrays with counts, h ≤ 0, wrong communication points, steps
//!   past the stop time, freed state handles). The status must equal the prediction,
//!   `fmi2LastSuccessfulTime` must equal the model's time, and every fmi2Error must log
//!   exactly one error line. `DCMG_ORACLE_CASES` sets the number of sequences (default 2000).
//! * **Serialized state in a new process.** The bytes of `fmi2SerializeFMUstate` are
//!   restored by a child process (this test binary re-executed), which must continue the
//!   trajectory bit for bit.
//! * **Eight instances in lock step.** Eight threads, each with its own load profile, step
//!   behind a barrier so that their calls really overlap; each result must equal the same
//!   profile run alone, bit for bit.

#![allow(non_snake_case)]

mod common;
use common::*;
use proptest::prelude::*;
use std::ffi::{c_char, c_int, c_void};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Instantiated,
    Init,
    StepComplete,
    Terminated,
    Error,
}

/// The oracle's whole view of an instance (and of an FMU state).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Model {
    phase: Phase,
    time: f64,
    stop: Option<f64>,
}

impl Model {
    fn fresh() -> Model {
        Model {
            phase: Phase::Instantiated,
            time: 0.0,
            stop: None,
        }
    }
    fn readable(&self) -> bool {
        self.phase != Phase::Instantiated
    }
    fn settable(&self) -> bool {
        matches!(
            self.phase,
            Phase::Instantiated | Phase::Init | Phase::StepComplete
        )
    }
}

#[derive(Debug, Clone)]
enum Call {
    Setup { stop: Option<f64> },
    SetupNanStart,
    Enter,
    Exit,
    Terminate,
    Reset,
    Step { h: f64 },
    StepAtWrongTime,
    SetInput { value: f64 },
    SetUnknown,
    SetNullWithCount,
    GetOutput,
    GetUnknown,
    GetString,
    GetState,
    SetState { which: usize },
    FreeState { which: usize },
    RoundTrip { which: usize },
    LastSuccessfulTime,
    CancelStep,
}

fn call() -> impl Strategy<Value = Call> {
    // Legal lifecycle calls (and fmi2Reset, the way out of `error`) are weighted up so
    // that sequences get deep into the machine; each bad argument still comes up often.
    prop_oneof![
        4 => proptest::option::of(prop_oneof![Just(0.0025), Just(0.01), Just(0.0)])
            .prop_map(|stop| Call::Setup { stop }),
        1 => Just(Call::SetupNanStart),
        5 => Just(Call::Enter),
        5 => Just(Call::Exit),
        2 => Just(Call::Terminate),
        6 => Just(Call::Reset),
        14 => prop_oneof![
            10 => Just(1e-3),
            1 => Just(0.0),
            1 => Just(-1e-3),
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
        ]
        .prop_map(|h| Call::Step { h }),
        1 => Just(Call::StepAtWrongTime),
        4 => prop_oneof![
            5 => Just(2.0),
            1 => Just(f64::NAN),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(-1.0),
        ]
        .prop_map(|value| Call::SetInput { value }),
        1 => Just(Call::SetUnknown),
        1 => Just(Call::SetNullWithCount),
        3 => Just(Call::GetOutput),
        1 => Just(Call::GetUnknown),
        1 => Just(Call::GetString),
        3 => Just(Call::GetState),
        3 => (0..4usize).prop_map(|which| Call::SetState { which }),
        1 => (0..4usize).prop_map(|which| Call::FreeState { which }),
        2 => (0..4usize).prop_map(|which| Call::RoundTrip { which }),
        3 => Just(Call::LastSuccessfulTime),
        1 => Just(Call::CancelStep),
    ]
}

/// How a position picks its call from its candidates.
#[derive(Debug, Clone, Copy)]
enum Pick {
    /// The first candidate, legal or not.
    Any,
    /// The first candidate the oracle predicts to succeed.
    Legal,
    /// The first one predicted to succeed and to move forward (phase or time).
    Progress,
}

/// One position of a sequence: eight candidate calls and how to pick one. At run time the
/// oracle steers the walk deep into the state machine (stepping up to the stop time,
/// snapshots of every phase), while every illegal call and bad argument still comes up
/// (`Any`, 20 % of the positions; a candidate list without a legal call).
type Position = (Pick, Vec<Call>);

fn sequence() -> impl Strategy<Value = Vec<Position>> {
    proptest::collection::vec(
        (
            prop_oneof![
                1 => Just(Pick::Any),
                2 => Just(Pick::Legal),
                2 => Just(Pick::Progress)
            ],
            proptest::collection::vec(call(), 8),
        ),
        1..60,
    )
}

fn choose<'a>(m: &Model, held: &[Held], (pick, candidates): &'a Position) -> &'a Call {
    let first = &candidates[0];
    let legal = |c: &&Call| predict(m, held, c).0 == OK;
    let progress = |c: &&Call| {
        let (status, next) = predict(m, held, c);
        let rank = |p: Phase| match p {
            Phase::Error => 0,
            Phase::Instantiated => 1,
            Phase::Init => 2,
            Phase::StepComplete => 3,
            Phase::Terminated => 4,
        };
        status == OK && (rank(next.phase) > rank(m.phase) || next.time > m.time)
    };
    match pick {
        Pick::Any => first,
        Pick::Legal => candidates.iter().find(legal).unwrap_or(first),
        Pick::Progress => candidates
            .iter()
            .find(progress)
            .or_else(|| candidates.iter().find(legal))
            .unwrap_or(first),
    }
}

/// One FMU state the test holds: its handle (kept after freeing, to reuse it stale) and
/// the oracle's copy of what it holds (None once freed).
struct Held {
    handle: *mut c_void,
    model: Option<Model>,
}

/// The oracle: predicted status and next model for `call` (valid/bad arguments as built
/// by `execute`).
fn predict(m: &Model, held: &[Held], call: &Call) -> (c_int, Model) {
    use Phase::*;
    let ok = |next: Model| (OK, next);
    let error = || (ERROR, Model { phase: Error, ..*m });
    let legal = |cond: bool, next: Model| if cond { ok(next) } else { error() };
    match call {
        Call::Setup { stop } => legal(
            m.phase == Instantiated,
            Model {
                time: 0.0,
                stop: *stop,
                ..*m
            },
        ),
        Call::SetupNanStart => error(),
        Call::Enter => legal(m.phase == Instantiated, Model { phase: Init, ..*m }),
        Call::Exit => legal(
            m.phase == Init,
            Model {
                phase: StepComplete,
                ..*m
            },
        ),
        Call::Terminate => legal(
            m.phase == StepComplete,
            Model {
                phase: Terminated,
                ..*m
            },
        ),
        Call::Reset => ok(Model::fresh()),
        Call::Step { h } => {
            let fits = m
                .stop
                .is_none_or(|s| m.time + h <= s + 1e-12 * s.abs().max(1.0));
            legal(
                m.phase == StepComplete && h.is_finite() && *h > 0.0 && fits,
                Model {
                    time: m.time + h,
                    ..*m
                },
            )
        }
        Call::StepAtWrongTime => error(),
        // DG1.load.I takes either sign (negative = an injection); only NaN/Inf are refused
        Call::SetInput { value } => legal(m.settable() && value.is_finite(), *m),
        Call::SetUnknown | Call::SetNullWithCount | Call::GetUnknown => error(),
        Call::GetOutput | Call::GetString => legal(m.readable(), *m),
        Call::GetState => ok(*m),
        Call::SetState { which } => match held.get(*which).and_then(|h| h.model) {
            Some(s) => ok(s),
            None => error(),
        },
        Call::FreeState { which } | Call::RoundTrip { which } => {
            match held.get(*which).and_then(|h| h.model) {
                Some(_) => ok(*m),
                None => error(),
            }
        }
        Call::LastSuccessfulTime => legal(matches!(m.phase, StepComplete | Terminated), *m),
        Call::CancelStep => error(),
    }
}

/// Execute `call`; returns its status and, for `fmi2GetRealStatus`, the time it reported.
fn execute(c: C, m: &Model, held: &mut Vec<Held>, call: &Call) -> (c_int, Option<f64>) {
    let a = &fixture().api;
    let input = vr("DG1.load.I");
    let output = vr("DG1.V");
    let unknown = 4_000_000u32;
    // A garbage handle far from any the FMU issues (its handles count up from 1 over the
    // whole process, so a small garbage value such as 0xbad can be a live handle).
    let handle = |held: &Vec<Held>, which: usize| {
        held.get(which)
            .map(|h| h.handle)
            .unwrap_or((usize::MAX - 0xbad) as *mut c_void)
    };
    // SAFETY: every array passed is NULL or holds at least `count` elements; FMU-state
    // handles are ones this instance issued (possibly freed: the FMU compares, never
    // dereferences them) or a garbage value.
    unsafe {
        let status = match call {
            Call::Setup { stop } => (a.fmi2SetupExperiment)(
                c,
                0,
                0.0,
                0.0,
                stop.is_some() as c_int,
                stop.unwrap_or(0.0),
            ),
            Call::SetupNanStart => (a.fmi2SetupExperiment)(c, 0, 0.0, f64::NAN, 0, 0.0),
            Call::Enter => (a.fmi2EnterInitializationMode)(c),
            Call::Exit => (a.fmi2ExitInitializationMode)(c),
            Call::Terminate => (a.fmi2Terminate)(c),
            Call::Reset => (a.fmi2Reset)(c),
            Call::Step { h } => (a.fmi2DoStep)(c, m.time, *h, 1),
            Call::StepAtWrongTime => (a.fmi2DoStep)(c, m.time + 0.5, 1e-3, 1),
            Call::SetInput { value } => (a.fmi2SetReal)(c, &input, 1, value),
            Call::SetUnknown => (a.fmi2SetReal)(c, &unknown, 1, &1.0),
            Call::SetNullWithCount => (a.fmi2SetReal)(c, std::ptr::null(), 2, std::ptr::null()),
            Call::GetOutput => {
                let mut x = f64::NAN;
                let s = (a.fmi2GetReal)(c, &output, 1, &mut x);
                if s == OK {
                    assert!(x.is_finite(), "DG1.V = {x}");
                }
                s
            }
            Call::GetUnknown => {
                let mut x = 0.0;
                (a.fmi2GetReal)(c, &unknown, 1, &mut x)
            }
            Call::GetString => {
                let mut s: *const c_char = std::ptr::null();
                (a.fmi2GetString)(c, std::ptr::null(), 0, &mut s)
            }
            Call::GetState => {
                let mut s: *mut c_void = std::ptr::null_mut();
                let status = (a.fmi2GetFMUstate)(c, &mut s);
                if status == OK {
                    held.push(Held {
                        handle: s,
                        model: Some(*m),
                    });
                }
                status
            }
            Call::SetState { which } => (a.fmi2SetFMUstate)(c, handle(held, *which)),
            Call::FreeState { which } => {
                let mut s = handle(held, *which);
                let status = (a.fmi2FreeFMUstate)(c, &mut s);
                if status == OK {
                    assert!(s.is_null(), "fmi2FreeFMUstate must clear the handle");
                    held[*which].model = None;
                }
                status
            }
            Call::RoundTrip { which } => {
                let s = handle(held, *which);
                let mut size = 0usize;
                let status = (a.fmi2SerializedFMUstateSize)(c, s, &mut size);
                if status != OK {
                    return (status, None);
                }
                let mut bytes = vec![0 as c_char; size];
                assert_eq!(
                    (a.fmi2SerializeFMUstate)(c, s, bytes.as_mut_ptr(), size),
                    OK
                );
                let mut restored: *mut c_void = std::ptr::null_mut();
                assert_eq!(
                    (a.fmi2DeSerializeFMUstate)(c, bytes.as_ptr(), size, &mut restored),
                    OK
                );
                let model = held[*which].model;
                held.push(Held {
                    handle: restored,
                    model,
                });
                OK
            }
            Call::LastSuccessfulTime => {
                let mut t = f64::NAN;
                let s = (a.fmi2GetRealStatus)(c, 2, &mut t);
                return (s, (s == OK).then_some(t));
            }
            Call::CancelStep => (a.fmi2CancelStep)(c),
        };
        (status, None)
    }
}

fn error_lines(tag: usize) -> usize {
    LOG.lock()
        .unwrap()
        .iter()
        .filter(|r| r.0 == tag && r.1 == ERROR)
        .count()
}

fn cases() -> u32 {
    std::env::var("DCMG_ORACLE_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_sequences_match_the_standard_state_machine(calls in sequence()) {
        let (c, tag) = instantiate();
        let mut m = Model::fresh();
        let mut held: Vec<Held> = Vec::new();
        for (k, position) in calls.iter().enumerate() {
            let call = choose(&m, &held, position);
            let (expected, next) = predict(&m, &held, call);
            let before = error_lines(tag);
            let (status, time) = execute(c, &m, &mut held, call);
            prop_assert_eq!(
                status, expected,
                "call {} {:?} in {:?}: log {:?}", k, call, m, messages(tag)
            );
            let logged = error_lines(tag) - before;
            prop_assert_eq!(
                logged, usize::from(status == ERROR),
                "call {} {:?}: {} error lines", k, call, logged
            );
            if let Some(t) = time {
                prop_assert_eq!(t, next.time, "fmi2LastSuccessfulTime after {:?}", call);
            }
            m = next;
        }
        // Handles still held are freed (legal in every phase but fatal).
        for h in &mut held {
            if h.model.is_some() {
                // SAFETY: a live handle of this instance.
                prop_assert_eq!(unsafe { (fixture().api.fmi2FreeFMUstate)(c, &mut h.handle) }, OK);
            }
        }
        free(c);
    }
}

const CHILD_ENV: &str = "DCMG_STATE_CHILD_DIR";

/// 40 steps from `t0` with a load change at step 10; every Real after every step, as bits.
fn continue_from(c: C, t0: f64) -> Vec<u64> {
    let a = &fixture().api;
    let mut bits = Vec::new();
    for k in 0..40 {
        if k == 10 {
            assert_eq!(set_real(c, "DG3.load.I", 6.5), OK);
        }
        // SAFETY: live instance.
        let status = unsafe { (a.fmi2DoStep)(c, t0 + k as f64 * 1e-3, 1e-3, 1) };
        assert_eq!(status, OK);
        bits.extend(outputs(c).iter().map(|x| x.to_bits()));
    }
    bits
}

#[test]
fn serialized_state_restores_in_a_new_process() {
    let a = &fixture().api;
    let (c, _) = instantiate();
    start(c, None);
    run(c, 4.0, 30, 1e-3);
    let mut state: *mut c_void = std::ptr::null_mut();
    let mut size = 0usize;
    // SAFETY: live instance, valid pointers, a buffer of `size` bytes.
    let bytes = unsafe {
        assert_eq!((a.fmi2GetFMUstate)(c, &mut state), OK);
        assert_eq!((a.fmi2SerializedFMUstateSize)(c, state, &mut size), OK);
        let mut b = vec![0u8; size];
        assert_eq!(
            (a.fmi2SerializeFMUstate)(c, state, b.as_mut_ptr().cast(), size),
            OK
        );
        assert_eq!((a.fmi2FreeFMUstate)(c, &mut state), OK);
        b
    };
    let expected = continue_from(c, 0.03);
    free(c);
    let dir = std::env::temp_dir().join(format!("dcmg state child {}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("state.bin"), &bytes).unwrap();
    // The child instantiates from this process's design.json: a design made again would
    // carry other solver timings, hence another GUID, and its states would be refused.
    let f = fixture();
    std::fs::write(dir.join("guid"), f.guid.as_bytes()).unwrap();
    std::fs::write(dir.join("uri"), f.uri.as_bytes()).unwrap();
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_restores_a_serialized_state",
            "--ignored",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &dir)
        .output()
        .expect("re-run this test binary");
    assert!(
        out.status.success(),
        "child failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let raw = std::fs::read(dir.join("bits.bin")).expect("the child wrote its trajectory");
    let got: Vec<u64> = raw
        .chunks_exact(8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    assert_eq!(got.len(), expected.len());
    assert!(got == expected, "the child's trajectory differs");
    std::fs::remove_dir_all(&dir).ok();
}

/// The child half of `serialized_state_restores_in_a_new_process` (does nothing unless
/// that test starts it).
#[test]
#[ignore = "run by serialized_state_restores_in_a_new_process in a child process"]
fn child_restores_a_serialized_state() {
    let Some(dir) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    let bytes = std::fs::read(dir.join("state.bin")).unwrap();
    let a = &fixture().api;
    let guid = std::ffi::CString::new(std::fs::read(dir.join("guid")).unwrap()).unwrap();
    let uri = std::ffi::CString::new(std::fs::read(dir.join("uri")).unwrap()).unwrap();
    let tag = NEXT_TAG.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let cb = keep(callbacks(tag));
    // A fresh instance that never left `instantiated`: the state brings phase and time.
    // SAFETY: valid strings and callbacks.
    let c =
        unsafe { (a.fmi2Instantiate)(c"child".as_ptr(), 1, guid.as_ptr(), uri.as_ptr(), cb, 0, 0) };
    assert!(!c.is_null(), "{:?}", messages(tag));
    let mut s: *mut c_void = std::ptr::null_mut();
    // SAFETY: a valid buffer and out pointer.
    unsafe {
        assert_eq!(
            (a.fmi2DeSerializeFMUstate)(c, bytes.as_ptr().cast(), bytes.len(), &mut s),
            OK,
            "{:?}",
            messages(tag)
        );
        assert_eq!((a.fmi2SetFMUstate)(c, s), OK);
        assert_eq!((a.fmi2FreeFMUstate)(c, &mut s), OK);
    }
    let bits = continue_from(c, 0.03);
    free(c);
    let raw: Vec<u8> = bits.iter().flat_map(|b| b.to_le_bytes()).collect();
    std::fs::write(dir.join("bits.bin"), raw).unwrap();
}

/// Load profile `i`: a step of DG(i mod 4 + 1)'s constant-current load to 1 + i A at a
/// step that depends on i.
fn profile(c: C, i: usize, k: usize) {
    if k == 5 + 3 * i {
        assert_eq!(
            set_real(c, &format!("DG{}.load.I", i % 4 + 1), 1.0 + i as f64),
            OK
        );
    }
}

#[test]
fn eight_instances_in_lock_step_equal_sequential_runs() {
    const STEPS: usize = 80;
    let a = &fixture().api;
    let one = |i: usize, barrier: Option<&std::sync::Barrier>| -> Vec<u64> {
        let (c, _) = instantiate();
        start(c, None);
        let mut bits = Vec::new();
        for k in 0..STEPS {
            if let Some(b) = barrier {
                b.wait();
            }
            profile(c, i, k);
            // SAFETY: live instance.
            assert_eq!(unsafe { (a.fmi2DoStep)(c, k as f64 * 1e-3, 1e-3, 1) }, OK);
            bits.extend(outputs(c).iter().map(|x| x.to_bits()));
        }
        free(c);
        bits
    };
    let sequential: Vec<Vec<u64>> = (0..8).map(|i| one(i, None)).collect();
    for i in 1..8 {
        assert_ne!(sequential[i], sequential[0], "profiles must differ");
    }
    let barrier = std::sync::Barrier::new(8);
    let parallel: Vec<Vec<u64>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..8)
            .map(|i| {
                let barrier = &barrier;
                s.spawn(move || one(i, Some(barrier)))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for i in 0..8 {
        assert!(
            parallel[i] == sequential[i],
            "thread {i} differs from its sequential run"
        );
    }
}
