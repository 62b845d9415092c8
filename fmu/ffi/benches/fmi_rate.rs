//! Rust-driven FMI stepping rate and memory per instance, without Python:
//! `cargo bench -p dcmg-fmi --bench fmi_rate` (run by `bench/fmu_stepping.sh`).
//!
//! Loads the built `libdcmg.so` with libloading (as an importer does) and, per design:
//! * steps/s of `fmi2DoStep` alone and of `fmi2DoStep` + `fmi2GetReal` of every output,
//!   h = 1 ms, after a warm-up (the first exact step builds the matrix exponential);
//! * the same loops through the trivial library (`--features trivial`), if
//!   `DCMG_BENCH_TRIVIAL_LIB` names it, so the shell's own cost per call is visible;
//! * memory per instance: growth of the resident set (`/proc/self/statm`) over 100
//!   instances, each instantiated, initialised and stepped once (so its step matrices exist).
//!
//! Environment: `DCMG_BENCH_LIB` (default: the `libdcmg.so` built next to this bench),
//! `DCMG_BENCH_DESIGNS` (`NAME=design.json,...`; default: local-only designs of the shipped
//! `paper-4dg` and `paper-10dg`), `DCMG_BENCH_STEPS` (default 200 000).
#![allow(non_snake_case)]

use dcmg::{fmi2CallbackFunctions, fmi2CallbackLogger};
use dcmg_fmu::design::Design;
use dcmg_fmu::instance::Instance;
use dcmg_fmu::variables::{Causality, VarType, VariableTable};
use std::ffi::{c_char, c_int, c_void, CString};
use std::path::{Path, PathBuf};
use std::time::Instant;

type C = *mut c_void;

/// A non-variadic logger (ABI-compatible with the variadic type on x86-64 System V for the
/// five fixed pointer/int arguments, as in the ffi tests); the bench logs nothing.
unsafe extern "C" fn logger(
    _: *mut c_void,
    _: *const c_char,
    _: c_int,
    _: *const c_char,
    _: *const c_char,
) {
}

struct Api {
    _lib: libloading::Library,
    instantiate: unsafe extern "C" fn(
        *const c_char,
        c_int,
        *const c_char,
        *const c_char,
        *const fmi2CallbackFunctions,
        c_int,
        c_int,
    ) -> C,
    free: unsafe extern "C" fn(C),
    setup: unsafe extern "C" fn(C, c_int, f64, f64, c_int, f64) -> c_int,
    enter: unsafe extern "C" fn(C) -> c_int,
    exit: unsafe extern "C" fn(C) -> c_int,
    get_real: unsafe extern "C" fn(C, *const u32, usize, *mut f64) -> c_int,
    do_step: unsafe extern "C" fn(C, f64, f64, c_int) -> c_int,
}

impl Api {
    fn load(path: &Path) -> Api {
        // SAFETY: our own library, whose initialisers are Rust's std only; every symbol is
        // read with the C signature of FMI 2.0.
        unsafe {
            let lib = libloading::Library::new(path)
                .unwrap_or_else(|e| panic!("load {}: {e}", path.display()));
            macro_rules! sym {
                ($n:literal) => {
                    *lib.get($n)
                        .unwrap_or_else(|e| panic!("{}: {e}", String::from_utf8_lossy($n)))
                };
            }
            Api {
                instantiate: sym!(b"fmi2Instantiate\0"),
                free: sym!(b"fmi2FreeInstance\0"),
                setup: sym!(b"fmi2SetupExperiment\0"),
                enter: sym!(b"fmi2EnterInitializationMode\0"),
                exit: sym!(b"fmi2ExitInitializationMode\0"),
                get_real: sym!(b"fmi2GetReal\0"),
                do_step: sym!(b"fmi2DoStep\0"),
                _lib: lib,
            }
        }
    }
}

struct Case {
    name: String,
    uri: CString,
    guid: CString,
    outputs: Vec<u32>,
    n_states: usize,
}

fn case(name: &str, design: &Design, dir: &Path) -> Case {
    let text = design.to_json_pretty();
    let resources = dir.join(name).join("resources");
    std::fs::create_dir_all(&resources).unwrap();
    std::fs::write(resources.join("design.json"), &text).unwrap();
    let table = VariableTable::from_design(design).unwrap();
    let outputs = table
        .variables()
        .iter()
        .filter(|v| v.var_type == VarType::Real && v.causality == Causality::Output)
        .map(|v| v.value_reference)
        .collect();
    let n = design.microgrid.dgs.len();
    Case {
        name: name.into(),
        uri: CString::new(format!("file://{}", resources.display())).unwrap(),
        guid: CString::new(Instance::guid_of(&text, "design.json").unwrap()).unwrap(),
        outputs,
        n_states: 3 * n + design.microgrid.lines.len(),
    }
}

fn callbacks() -> &'static fmi2CallbackFunctions {
    let f: unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char) =
        logger;
    // SAFETY: see `logger`.
    let log: fmi2CallbackLogger = unsafe { std::mem::transmute(Some(f)) };
    Box::leak(Box::new(fmi2CallbackFunctions {
        logger: log,
        allocateMemory: None,
        freeMemory: None,
        stepFinished: None,
        componentEnvironment: std::ptr::null_mut(),
    }))
}

fn start(api: &Api, c: &Case) -> C {
    // SAFETY: valid NUL-terminated strings and 'static callbacks; a live instance after.
    unsafe {
        let inst = (api.instantiate)(
            c"bench".as_ptr(),
            1,
            c.guid.as_ptr(),
            c.uri.as_ptr(),
            callbacks(),
            0,
            0,
        );
        assert!(!inst.is_null(), "fmi2Instantiate failed for {}", c.name);
        assert_eq!((api.setup)(inst, 0, 0.0, 0.0, 0, 0.0), 0);
        assert_eq!((api.enter)(inst), 0);
        assert_eq!((api.exit)(inst), 0);
        inst
    }
}

/// Steps per second of `steps` steps (and the time reached), with or without GetReal.
fn rate(api: &Api, c: &Case, steps: usize, with_outputs: bool) -> (f64, f64) {
    let inst = start(api, c);
    let h = 1e-3;
    let mut values = vec![0.0; c.outputs.len()];
    let mut t = 0.0;
    let mut run = |k: usize, t: &mut f64| {
        for _ in 0..k {
            // SAFETY: a live instance; `values` has `outputs.len()` elements.
            unsafe {
                assert_eq!((api.do_step)(inst, *t, h, 1), 0);
                if with_outputs {
                    assert_eq!(
                        (api.get_real)(
                            inst,
                            c.outputs.as_ptr(),
                            c.outputs.len(),
                            values.as_mut_ptr()
                        ),
                        0
                    );
                }
            }
            *t += h;
        }
    };
    run(100, &mut t);
    let (t0, cpu0) = (Instant::now(), cpu_ns());
    run(steps, &mut t);
    let wall = t0.elapsed().as_secs_f64();
    let cpu = (cpu_ns() - cpu0) as f64 * 1e-9;
    // on a shared machine the thread's own CPU time is the better measure of the work;
    // both are printed, the CPU-time rate is the one compared with the target
    let r = (steps as f64 / cpu, steps as f64 / wall);
    std::hint::black_box(&values);
    // SAFETY: a live instance, freed once.
    unsafe { (api.free)(inst) };
    r
}

/// This thread's time on a CPU (ns), from the scheduler's statistics.
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

fn rss_bytes() -> usize {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: usize = statm
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    pages * 4096
}

/// Resident-set growth per instance over `count` live instances (each stepped once).
fn memory_per_instance(api: &Api, c: &Case, count: usize) -> f64 {
    // one instance first, so one-off allocations (library statics, allocator arenas) are out
    let first = start(api, c);
    // SAFETY: live instance.
    unsafe { (api.do_step)(first, 0.0, 1e-3, 1) };
    let before = rss_bytes();
    let live: Vec<C> = (0..count)
        .map(|_| {
            let i = start(api, c);
            // SAFETY: live instance.
            unsafe { (api.do_step)(i, 0.0, 1e-3, 1) };
            i
        })
        .collect();
    let after = rss_bytes();
    for i in live.into_iter().chain([first]) {
        // SAFETY: each live instance freed once.
        unsafe { (api.free)(i) };
    }
    (after.saturating_sub(before)) as f64 / count as f64
}

fn default_lib() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    [
        deps.join("libdcmg.so"),
        deps.parent().unwrap().join("libdcmg.so"),
    ]
    .into_iter()
    .find(|p| p.is_file())
    .expect("libdcmg.so next to the bench binary (or set DCMG_BENCH_LIB)")
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else is read from the command line.
    let lib = std::env::var_os("DCMG_BENCH_LIB").map_or_else(default_lib, PathBuf::from);
    let trivial = std::env::var_os("DCMG_BENCH_TRIVIAL_LIB").map(PathBuf::from);
    let steps: usize = std::env::var("DCMG_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200_000);
    let dir = std::env::temp_dir().join(format!("dcmg-bench-{}", std::process::id()));
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let designs: Vec<(String, Design)> = match std::env::var("DCMG_BENCH_DESIGNS") {
        Ok(list) => list
            .split(',')
            .map(|item| {
                let (name, path) = item.split_once('=').expect("NAME=design.json");
                (
                    name.to_string(),
                    Design::from_path(Path::new(path)).expect("design file"),
                )
            })
            .collect(),
        Err(_) => ["paper-4dg", "paper-10dg"]
            .iter()
            .map(|name| {
                let m = dcmg_fmu::Microgrid::from_path(&root.join(format!("examples/{name}.json")))
                    .unwrap();
                (
                    name.to_string(),
                    dcmg_designer::baseline::local_only(&m, &Default::default()).unwrap(),
                )
            })
            .collect(),
    };
    let api = Api::load(&lib);
    let triv = trivial.as_deref().map(Api::load);
    println!(
        "Rust-driven FMI 2.0 stepping through libloading ({}), h = 1 ms, {steps} steps",
        lib.display()
    );
    println!("steps/s per CPU second of the stepping thread (wall-clock rate in brackets)");
    println!(
        "{:<12} {:>6} {:>26} {:>26} {:>26} {:>13}",
        "design", "states", "doStep", "doStep+getReal(outputs)", "trivial doStep", "KiB/instance"
    );
    for (name, design) in &designs {
        let c = case(name, design, &dir);
        let r = rate(&api, &c, steps, false);
        let ro = rate(&api, &c, steps, true);
        let f = |(cpu, wall): (f64, f64)| format!("{cpu:.3e} ({wall:.3e})");
        let rt = triv
            .as_ref()
            .map_or("-".to_string(), |t| f(rate(t, &c, steps, false)));
        let mem = memory_per_instance(&api, &c, 100);
        println!(
            "{:<12} {:>6} {:>26} {:>26} {:>26} {:>13.1}",
            c.name,
            c.n_states,
            f(r),
            f(ro),
            rt,
            mem / 1024.0
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
