//! Shared harness: the built libdcmg.so loaded with libloading, a design from the
//! designer's code, a logger that collects messages, and small call helpers.
#![allow(non_snake_case, dead_code)]
use dcmg::{fmi2CallbackFunctions, fmi2CallbackLogger};
use dcmg_fmu::instance::Instance;
use dcmg_fmu::variables::VariableTable;
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

pub type C = *mut c_void;
pub const OK: c_int = 0;
pub const WARNING: c_int = 1;
pub const DISCARD: c_int = 2;
pub const ERROR: c_int = 3;

/// Every message any instance logged: (environment tag, status, category, message).
pub static LOG: Mutex<Vec<(usize, c_int, String, String)>> = Mutex::new(Vec::new());

/// A non-variadic logger. Calling it through the variadic `fmi2CallbackLogger` type is
/// ABI-compatible on x86-64 System V for pointer/int arguments (the callee ignores %al).
unsafe extern "C" fn logger(
    env: *mut c_void,
    _name: *const c_char,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    // SAFETY: the FMU passes valid NUL-terminated strings.
    let (category, message) = unsafe {
        (
            CStr::from_ptr(category).to_string_lossy().into_owned(),
            CStr::from_ptr(message).to_string_lossy().into_owned(),
        )
    };
    LOG.lock()
        .unwrap()
        .push((env as usize, status, category, message));
}

pub fn messages(tag: usize) -> Vec<String> {
    LOG.lock()
        .unwrap()
        .iter()
        .filter(|r| r.0 == tag)
        .map(|r| format!("[{}] {}", r.2, r.3))
        .collect()
}

pub static NEXT_TAG: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(1);

/// Callback structs stay alive (and reachable, for valgrind) for the whole test run.
static KEPT: Mutex<Vec<usize>> = Mutex::new(Vec::new());

pub fn keep(cb: Box<fmi2CallbackFunctions>) -> &'static fmi2CallbackFunctions {
    let p = Box::into_raw(cb);
    KEPT.lock().unwrap().push(p as usize);
    // SAFETY: never freed, so valid for 'static.
    unsafe { &*p }
}

pub fn callbacks(tag: usize) -> Box<fmi2CallbackFunctions> {
    let f: unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char) =
        logger;
    // SAFETY: see `logger`: same argument registers for the five fixed arguments.
    let log: fmi2CallbackLogger = unsafe { std::mem::transmute(Some(f)) };
    Box::new(fmi2CallbackFunctions {
        logger: log,
        allocateMemory: None,
        freeMemory: None,
        stepFinished: None,
        componentEnvironment: tag as *mut c_void,
    })
}

macro_rules! api {
    ($($name:ident : fn($($arg:ty),*) $(-> $ret:ty)?;)*) => {
        #[allow(non_snake_case)]
        pub struct Api { _lib: libloading::Library, $(pub $name: unsafe extern "C" fn($($arg),*) $(-> $ret)?,)* }
        impl Api {
            pub fn load(path: &Path) -> Api {
                // SAFETY: loading our own library; its initialisers are Rust's std only.
                let lib = unsafe { libloading::Library::new(path) }.expect("load libdcmg.so");
                // SAFETY: each symbol has the C signature of FMI 2.0 written here.
                unsafe {
                    $(let $name = *lib
                        .get::<unsafe extern "C" fn($($arg),*) $(-> $ret)?>(concat!(stringify!($name), "\0").as_bytes())
                        .expect(stringify!($name));)*
                    Api { _lib: lib, $($name,)* }
                }
            }
        }
    };
}

api! {
    fmi2GetVersion: fn() -> *const c_char;
    fmi2Instantiate: fn(*const c_char, c_int, *const c_char, *const c_char, *const fmi2CallbackFunctions, c_int, c_int) -> C;
    fmi2FreeInstance: fn(C);
    fmi2SetDebugLogging: fn(C, c_int, usize, *const *const c_char) -> c_int;
    fmi2SetupExperiment: fn(C, c_int, f64, f64, c_int, f64) -> c_int;
    fmi2EnterInitializationMode: fn(C) -> c_int;
    fmi2ExitInitializationMode: fn(C) -> c_int;
    fmi2Terminate: fn(C) -> c_int;
    fmi2Reset: fn(C) -> c_int;
    fmi2GetReal: fn(C, *const u32, usize, *mut f64) -> c_int;
    fmi2GetInteger: fn(C, *const u32, usize, *mut c_int) -> c_int;
    fmi2GetBoolean: fn(C, *const u32, usize, *mut c_int) -> c_int;
    fmi2GetString: fn(C, *const u32, usize, *mut *const c_char) -> c_int;
    fmi2SetReal: fn(C, *const u32, usize, *const f64) -> c_int;
    fmi2SetInteger: fn(C, *const u32, usize, *const c_int) -> c_int;
    fmi2SetBoolean: fn(C, *const u32, usize, *const c_int) -> c_int;
    fmi2SetString: fn(C, *const u32, usize, *const *const c_char) -> c_int;
    fmi2GetFMUstate: fn(C, *mut *mut c_void) -> c_int;
    fmi2SetFMUstate: fn(C, *mut c_void) -> c_int;
    fmi2FreeFMUstate: fn(C, *mut *mut c_void) -> c_int;
    fmi2SerializedFMUstateSize: fn(C, *mut c_void, *mut usize) -> c_int;
    fmi2SerializeFMUstate: fn(C, *mut c_void, *mut c_char, usize) -> c_int;
    fmi2DeSerializeFMUstate: fn(C, *const c_char, usize, *mut *mut c_void) -> c_int;
    fmi2GetDirectionalDerivative: fn(C, *const u32, usize, *const u32, usize, *const f64, *mut f64) -> c_int;
    fmi2SetRealInputDerivatives: fn(C, *const u32, usize, *const c_int, *const f64) -> c_int;
    fmi2GetRealOutputDerivatives: fn(C, *const u32, usize, *const c_int, *mut f64) -> c_int;
    fmi2DoStep: fn(C, f64, f64, c_int) -> c_int;
    fmi2CancelStep: fn(C) -> c_int;
    fmi2GetStatus: fn(C, c_int, *mut c_int) -> c_int;
    fmi2GetRealStatus: fn(C, c_int, *mut f64) -> c_int;
    fmi2GetIntegerStatus: fn(C, c_int, *mut c_int) -> c_int;
    fmi2GetBooleanStatus: fn(C, c_int, *mut c_int) -> c_int;
    fmi2GetStringStatus: fn(C, c_int, *mut *const c_char) -> c_int;
    fmi2EnterEventMode: fn(C) -> c_int;
    fmi2SetTime: fn(C, f64) -> c_int;
}

pub struct Fixture {
    pub api: Api,
    pub library: PathBuf,
    pub resources: PathBuf,
    pub uri: CString,
    pub guid: CString,
    pub table: VariableTable,
}

pub fn library_path() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    for candidate in [
        deps.join("libdcmg.so"),
        deps.parent().unwrap().join("libdcmg.so"),
    ] {
        if candidate.is_file() {
            return candidate;
        }
    }
    panic!("libdcmg.so not found next to {}", exe.display());
}

pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let microgrid =
            dcmg_fmu::Microgrid::from_path(&root.join("examples/paper-4dg.json")).unwrap();
        let design = dcmg_designer::baseline::local_only(&microgrid, &Default::default()).unwrap();
        let text = design.to_json_pretty();
        let dir = std::env::temp_dir().join(format!("dcmg ffi test {}", std::process::id()));
        let resources = dir.join("resources");
        std::fs::create_dir_all(&resources).unwrap();
        std::fs::write(resources.join("design.json"), &text).unwrap();
        let guid = Instance::guid_of(&text, "design.json").unwrap();
        let uri = format!(
            "file://{}",
            resources.display().to_string().replace(' ', "%20")
        );
        let library = library_path();
        Fixture {
            api: Api::load(&library),
            library,
            resources,
            uri: CString::new(uri).unwrap(),
            guid: CString::new(guid).unwrap(),
            table: VariableTable::from_design(&design).unwrap(),
        }
    })
}

pub fn vr(name: &str) -> u32 {
    fixture()
        .table
        .by_name(name)
        .unwrap_or_else(|| panic!("no variable {name}"))
        .value_reference
}

/// A new instance with its own log tag.
pub fn instantiate() -> (C, usize) {
    let f = fixture();
    let tag = NEXT_TAG.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let cb = keep(callbacks(tag));
    // SAFETY: valid strings and callbacks.
    let c = unsafe {
        (f.api.fmi2Instantiate)(
            c"test".as_ptr(),
            1,
            f.guid.as_ptr(),
            f.uri.as_ptr(),
            cb,
            0,
            0,
        )
    };
    assert!(!c.is_null(), "instantiate failed: {:?}", messages(tag));
    (c, tag)
}

pub fn start(c: C, stop: Option<f64>) {
    let a = &fixture().api;
    // SAFETY: a live instance.
    unsafe {
        assert_eq!(
            (a.fmi2SetupExperiment)(c, 0, 0.0, 0.0, stop.is_some() as c_int, stop.unwrap_or(0.0)),
            OK
        );
        assert_eq!((a.fmi2EnterInitializationMode)(c), OK);
        assert_eq!((a.fmi2ExitInitializationMode)(c), OK);
    }
}

pub fn outputs(c: C) -> Vec<f64> {
    let f = fixture();
    let vrs: Vec<u32> = f
        .table
        .variables()
        .iter()
        .filter(|v| v.var_type == dcmg_fmu::variables::VarType::Real)
        .map(|v| v.value_reference)
        .collect();
    let mut values = vec![0.0; vrs.len()];
    // SAFETY: arrays of nvr elements.
    let s = unsafe { (f.api.fmi2GetReal)(c, vrs.as_ptr(), vrs.len(), values.as_mut_ptr()) };
    assert_eq!(s, OK);
    values
}

pub fn set_real(c: C, name: &str, value: f64) -> c_int {
    let r = vr(name);
    // SAFETY: one element each.
    unsafe { (fixture().api.fmi2SetReal)(c, &r, 1, &value) }
}

/// Steps with a load change halfway; returns every Real after every step, as bits.
pub fn run(c: C, load: f64, steps: usize, h: f64) -> Vec<u64> {
    let a = &fixture().api;
    let mut bits = Vec::new();
    for k in 0..steps {
        if k == steps / 2 {
            assert_eq!(set_real(c, "DG2.load.I", load), OK);
        }
        // SAFETY: live instance.
        assert_eq!(unsafe { (a.fmi2DoStep)(c, k as f64 * h, h, 1) }, OK);
        bits.extend(outputs(c).iter().map(|x| x.to_bits()));
    }
    bits
}

pub fn free(c: C) {
    // SAFETY: live instance.
    unsafe { (fixture().api.fmi2FreeInstance)(c) };
}
