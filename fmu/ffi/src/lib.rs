//! The FMI 2.0 co-simulation C shell of the dcmg FMU: the only unsafe code of the project.
//!
//! Every FMI 2.0 function is exported with its standard C name (`fmi2DoStep`, …). Each
//! export
//!
//! 1. turns the `fmi2Component` into the instance by looking it up in a registry of live
//!    instances — the pointer is a key, never dereferenced — so a NULL, freed or foreign
//!    component is refused with fmi2Error instead of undefined behaviour;
//! 2. checks pointers before forming slices (NULL with count 0 is an empty slice, NULL with
//!    a count > 0 is refused);
//! 3. runs the safe method of [`dcmg_fmu::instance::Instance`] inside `catch_unwind`; a
//!    panic becomes fmi2Fatal with a logged message, and the instance becomes `fatal`;
//! 4. reports the status from `Instance::conclude` (the single Result → status place) and
//!    forwards the instance's log records to the importer's logger callback, `%` doubled.
//!
//! Nothing is printed to stdout or stderr: the panic hook installed at the first
//! `fmi2Instantiate` records the location instead of printing.
//!
//! The design is read at `fmi2Instantiate` from `<fmuResourceLocation>/design.json`
//! ([`uri::resource_dir`]), falling back to `<dir of this library>/../../resources` (found
//! with `dladdr`) when the URI is unusable. The GUID the importer passes must be the one
//! this binary recomputes from that design.
//!
//! The C types of `fmi2TypesPlatform.h`/`fmi2FunctionTypes.h` are declared here by hand
//! (no bindgen): `fmi2Real = f64`, `fmi2Integer = fmi2Boolean = c_int`,
//! `fmi2ValueReference = c_uint`, `fmi2Byte = c_char`, `fmi2Status`/`fmi2Type`/
//! `fmi2StatusKind` are C enums (`c_int`).
//!
//! May use: [`uri`], `dcmg_fmu::instance` (never the model or the variables directly).

#![allow(non_camel_case_types, non_snake_case, non_upper_case_globals)]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]
#![deny(clippy::missing_safety_doc)]

pub mod uri;

use dcmg_fmu::instance::{
    Boolean, FmiError, Function, Instance, Integer, Kind, LogRecord, Phase, Real, Status,
};
use std::cell::RefCell;
use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, Once, PoisonError};

pub type fmi2Component = *mut c_void;
pub type fmi2ComponentEnvironment = *mut c_void;
pub type fmi2FMUstate = *mut c_void;
pub type fmi2ValueReference = c_uint;
pub type fmi2Real = f64;
pub type fmi2Integer = c_int;
pub type fmi2Boolean = c_int;
pub type fmi2Char = c_char;
pub type fmi2String = *const fmi2Char;
pub type fmi2Byte = c_char;
pub type fmi2Status = c_int;
pub type fmi2Type = c_int;
pub type fmi2StatusKind = c_int;

pub const fmi2OK: fmi2Status = 0;
pub const fmi2Warning: fmi2Status = 1;
pub const fmi2Discard: fmi2Status = 2;
pub const fmi2Error: fmi2Status = 3;
pub const fmi2Fatal: fmi2Status = 4;
pub const fmi2Pending: fmi2Status = 5;

pub const fmi2ModelExchange: fmi2Type = 0;
pub const fmi2CoSimulation: fmi2Type = 1;

pub const fmi2DoStepStatus: fmi2StatusKind = 0;
pub const fmi2PendingStatus: fmi2StatusKind = 1;
pub const fmi2LastSuccessfulTime: fmi2StatusKind = 2;
pub const fmi2Terminated: fmi2StatusKind = 3;

/// `fmi2CallbackLogger`: `(env, instanceName, status, category, message, ...)`, printf-like.
pub type fmi2CallbackLogger = Option<
    unsafe extern "C" fn(
        fmi2ComponentEnvironment,
        fmi2String,
        fmi2Status,
        fmi2String,
        fmi2String,
        ...
    ),
>;
pub type fmi2CallbackAllocateMemory = Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>;
pub type fmi2CallbackFreeMemory = Option<unsafe extern "C" fn(*mut c_void)>;
pub type fmi2StepFinished = Option<unsafe extern "C" fn(fmi2ComponentEnvironment, fmi2Status)>;

/// `fmi2CallbackFunctions`.
#[repr(C)]
pub struct fmi2CallbackFunctions {
    pub logger: fmi2CallbackLogger,
    pub allocateMemory: fmi2CallbackAllocateMemory,
    pub freeMemory: fmi2CallbackFreeMemory,
    pub stepFinished: fmi2StepFinished,
    pub componentEnvironment: fmi2ComponentEnvironment,
}

/// `fmi2EventInfo` (model exchange; only its size matters here).
#[repr(C)]
pub struct fmi2EventInfo {
    pub newDiscreteStatesNeeded: fmi2Boolean,
    pub terminateSimulation: fmi2Boolean,
    pub nominalsOfContinuousStatesChanged: fmi2Boolean,
    pub valuesOfContinuousStatesChanged: fmi2Boolean,
    pub nextEventTimeDefined: fmi2Boolean,
    pub nextEventTime: fmi2Real,
}

/// Largest array count accepted (far beyond any real call; refuses garbage counts early).
const MAX_COUNT: usize = 1 << 24;

/// The importer's logger, copied at instantiation.
#[derive(Clone)]
struct Logger {
    callback: fmi2CallbackLogger,
    env: fmi2ComponentEnvironment,
    name: CString,
}

// SAFETY: the logger callback and its environment pointer belong to the importer, which
// FMI 2.0 makes responsible for calling an instance from one thread at a time; we only pass
// the environment back to the importer's own callback and never dereference it.
unsafe impl Send for Logger {}
// SAFETY: as above; shared references only read the copied pointers.
unsafe impl Sync for Logger {}

fn status_code(status: Status) -> fmi2Status {
    match status {
        Status::Ok => fmi2OK,
        Status::Warning => fmi2Warning,
        Status::Discard => fmi2Discard,
        Status::Error => fmi2Error,
        Status::Fatal => fmi2Fatal,
    }
}

/// A message as a C string for a printf-like logger: `%` doubled, NUL bytes replaced.
fn c_message(text: &str) -> CString {
    let escaped = text.replace('%', "%%").replace('\0', " ");
    CString::new(escaped).unwrap_or_default()
}

impl Logger {
    fn send(&self, status: fmi2Status, category: &str, message: &str) {
        let Some(callback) = self.callback else {
            return;
        };
        let category = c_message(category);
        let message = c_message(message);
        // SAFETY: the importer gave us this callback for exactly this use; all string
        // arguments are valid NUL-terminated C strings that outlive the call, and the
        // message has no unescaped `%`, so a printf-like logger reads no extra arguments.
        unsafe {
            callback(
                self.env,
                self.name.as_ptr(),
                status,
                category.as_ptr(),
                message.as_ptr(),
            )
        };
    }

    fn forward(&self, records: Vec<LogRecord>) {
        for r in records {
            self.send(status_code(r.status), r.category.name(), &r.message);
        }
    }
}

/// One live instance.
struct Component {
    instance: Mutex<Instance>,
    logger: Logger,
}

/// The live instances. `fmi2Component` is the address of the `Component` inside its `Arc`.
static LIVE: Mutex<Vec<Arc<Component>>> = Mutex::new(Vec::new());

fn live() -> std::sync::MutexGuard<'static, Vec<Arc<Component>>> {
    LIVE.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Is `c` the key of `a`? (Compares addresses only.)
fn is_component(a: &Arc<Component>, c: fmi2Component) -> bool {
    std::ptr::eq(Arc::as_ptr(a).cast::<c_void>(), c.cast_const())
}

fn find(c: fmi2Component) -> Option<Arc<Component>> {
    if c.is_null() {
        return None;
    }
    live().iter().find(|a| is_component(a, c)).cloned()
}

thread_local! {
    static LAST_PANIC: RefCell<String> = const { RefCell::new(String::new()) };
}

static PANIC_HOOK: Once = Once::new();

/// Replace the default panic hook (which prints to stderr) by one that remembers the
/// location; the message is logged through the importer's logger instead.
fn install_panic_hook() {
    PANIC_HOOK.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            let text = info.to_string();
            LAST_PANIC.with(|p| *p.borrow_mut() = text);
        }));
    });
}

fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    let hooked = LAST_PANIC.with(|p| std::mem::take(&mut *p.borrow_mut()));
    if !hooked.is_empty() {
        return hooked;
    }
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".to_string())
}

/// Run `f` on the instance behind `c`: registry lookup, panic guard, status conversion,
/// log forwarding. An unknown component has no logger, so it only gets fmi2Error.
fn with_instance(
    c: fmi2Component,
    f: impl FnOnce(&mut Instance) -> Result<(), FmiError>,
) -> fmi2Status {
    let Some(component) = find(c) else {
        return fmi2Error;
    };
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        let mut instance = component
            .instance
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        let result = f(&mut instance);
        let (status, _) = instance.conclude(result);
        (status, instance.take_log())
    }));
    match outcome {
        Ok((status, records)) => {
            component.logger.forward(records);
            status_code(status)
        }
        Err(payload) => {
            let text = panic_text(payload.as_ref());
            let records = {
                let mut instance = component
                    .instance
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                instance.set_fatal(format!("panic caught at the FMI boundary: {text}"));
                instance.take_log()
            };
            component.logger.forward(records);
            fmi2Fatal
        }
    }
}

fn bad_argument(function: Function, message: String) -> FmiError {
    FmiError::BadArgument {
        function: function.name(),
        message,
    }
}

/// May a C array of `n` elements be formed: `Ok(false)` when it is empty (n = 0, whatever
/// the pointer), `Ok(true)` when the pointer is not NULL and the count plausible; else the
/// refusal naming `what`.
fn array_needed(function: Function, what: &str, is_null: bool, n: usize) -> Result<bool, FmiError> {
    if n == 0 {
        Ok(false)
    } else if is_null {
        Err(bad_argument(
            function,
            format!("{what} is NULL but its count is {n}"),
        ))
    } else if n > MAX_COUNT {
        Err(bad_argument(
            function,
            format!("count {n} of {what} is implausible"),
        ))
    } else {
        Ok(true)
    }
}

/// A slice from a C array, refusing NULL with a non-zero count and implausible counts.
///
/// # Safety
/// If `ptr` is not NULL it must point to `n` initialised values valid for `'a`.
unsafe fn slice<'a, T>(
    function: Function,
    what: &str,
    ptr: *const T,
    n: usize,
) -> Result<&'a [T], FmiError> {
    if !array_needed(function, what, ptr.is_null(), n)? {
        return Ok(&[]);
    }
    // SAFETY: non-NULL and, by the caller's contract, valid for n elements.
    Ok(unsafe { std::slice::from_raw_parts(ptr, n) })
}

/// A mutable slice from a C array (same rules as [`slice`]).
///
/// # Safety
/// If `ptr` is not NULL it must point to `n` writable values valid for `'a`, not aliased.
unsafe fn slice_mut<'a, T>(
    function: Function,
    what: &str,
    ptr: *mut T,
    n: usize,
) -> Result<&'a mut [T], FmiError> {
    if !array_needed(function, what, ptr.is_null(), n)? {
        return Ok(&mut []);
    }
    // SAFETY: non-NULL and, by the caller's contract, valid and unaliased for n elements.
    Ok(unsafe { std::slice::from_raw_parts_mut(ptr, n) })
}

/// A C string as Rust text (lossy), `None` for NULL.
///
/// # Safety
/// If `p` is not NULL it must point to a NUL-terminated string.
unsafe fn text(p: *const c_char) -> Option<String> {
    if p.is_null() {
        None
    } else {
        // SAFETY: non-NULL and NUL-terminated by the caller's contract.
        Some(unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
    }
}

/// Write one value through an out-pointer, refusing NULL.
///
/// # Safety
/// If `p` is not NULL it must be valid for a write of `T`.
unsafe fn put<T>(function: Function, what: &str, p: *mut T, value: T) -> Result<(), FmiError> {
    if p.is_null() {
        return Err(bad_argument(function, format!("{what} is NULL")));
    }
    // SAFETY: non-NULL and writable by the caller's contract.
    unsafe { p.write(value) };
    Ok(())
}

fn handle_of(state: fmi2FMUstate) -> u64 {
    state as usize as u64
}

fn state_of(handle: u64) -> fmi2FMUstate {
    handle as usize as fmi2FMUstate
}

/// The path of this shared library (via `dladdr` on one of its functions).
fn library_path() -> Option<PathBuf> {
    #[repr(C)]
    struct DlInfo {
        dli_fname: *const c_char,
        dli_fbase: *mut c_void,
        dli_sname: *const c_char,
        dli_saddr: *mut c_void,
    }
    extern "C" {
        fn dladdr(addr: *const c_void, info: *mut DlInfo) -> c_int;
    }
    let mut info = DlInfo {
        dli_fname: std::ptr::null(),
        dli_fbase: std::ptr::null_mut(),
        dli_sname: std::ptr::null(),
        dli_saddr: std::ptr::null_mut(),
    };
    // SAFETY: dladdr only reads the address (a function of this library) and fills `info`,
    // a properly laid-out Dl_info that lives across the call.
    let found = unsafe { dladdr(fmi2GetVersion as *const c_void, &mut info) };
    if found == 0 || info.dli_fname.is_null() {
        return None;
    }
    // SAFETY: on success dli_fname is a NUL-terminated path owned by the dynamic loader.
    let name = unsafe { CStr::from_ptr(info.dli_fname) };
    use std::os::unix::ffi::OsStrExt;
    Some(PathBuf::from(std::ffi::OsStr::from_bytes(name.to_bytes())))
}

/// Find and read `design.json`: first in the resource location, then next to the library.
fn read_design(resource_location: Option<&str>) -> Result<(String, String), String> {
    let mut tried: Vec<PathBuf> = Vec::new();
    let candidates = resource_location
        .and_then(uri::resource_dir)
        .into_iter()
        .chain(
            library_path()
                .as_deref()
                .and_then(uri::resources_next_to_library),
        );
    for dir in candidates {
        let file = dir.join("design.json");
        match std::fs::read_to_string(&file) {
            Ok(text) => return Ok((text, file.display().to_string())),
            Err(_) => tried.push(file),
        }
    }
    Err(format!(
        "cannot read design.json (fmuResourceLocation {:?}; tried {})",
        resource_location.unwrap_or("NULL"),
        if tried.is_empty() {
            "nothing".to_string()
        } else {
            tried
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        }
    ))
}

fn instantiate(
    name: Option<String>,
    fmu_type: fmi2Type,
    guid: Option<String>,
    resource_location: Option<String>,
    logger: Logger,
    logging_on: bool,
) -> fmi2Component {
    let fail = |message: String| -> fmi2Component {
        logger.send(
            fmi2Error,
            "logStatusError",
            &format!("fmi2Instantiate: {message}"),
        );
        std::ptr::null_mut()
    };
    if name.is_none() {
        return fail("instanceName is NULL".into());
    }
    if fmu_type != fmi2CoSimulation {
        return fail(format!(
            "fmuType {fmu_type}: this FMU supports co-simulation (fmi2CoSimulation = 1) only"
        ));
    }
    let Some(guid) = guid else {
        return fail("fmuGUID is NULL".into());
    };
    let (design, file) = match read_design(resource_location.as_deref()) {
        Ok(found) => found,
        Err(message) => return fail(message),
    };
    let mut instance = match Instance::new(name.as_deref().unwrap_or(""), &design, &file, &guid) {
        Ok(instance) => instance,
        Err(e) => {
            logger.send(fmi2Error, "logStatusError", &e.to_string());
            return std::ptr::null_mut();
        }
    };
    instance.set_logging_on(logging_on);
    instance.log_call(|| format!("fmi2Instantiate: design {file}, GUID {guid}"));
    let records = instance.take_log();
    let component = Arc::new(Component {
        instance: Mutex::new(instance),
        logger,
    });
    component.logger.forward(records);
    let key = Arc::as_ptr(&component) as fmi2Component;
    live().push(component);
    key
}

// ---------------------------------------------------------------------------------------
// Exports. Each `# Safety` section states what the importer must guarantee; pointers that
// may be NULL are checked before use.
// ---------------------------------------------------------------------------------------

/// `fmi2GetTypesPlatform`: `"default"`.
///
/// # Safety
/// None: takes no arguments; the returned string is static.
#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

/// `fmi2GetVersion`: `"2.0"`.
///
/// # Safety
/// None: takes no arguments; the returned string is static.
#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

/// `fmi2Instantiate`. Returns NULL (after logging why) on any problem.
///
/// # Safety
/// The string arguments must be NULL or NUL-terminated; `functions` must be NULL or point to
/// a valid `fmi2CallbackFunctions` (it is copied, not kept).
#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instanceName: fmi2String,
    fmuType: fmi2Type,
    fmuGUID: fmi2String,
    fmuResourceLocation: fmi2String,
    functions: *const fmi2CallbackFunctions,
    _visible: fmi2Boolean,
    loggingOn: fmi2Boolean,
) -> fmi2Component {
    install_panic_hook();
    // SAFETY: NULL or NUL-terminated strings by the caller's contract.
    let (name, guid, location) =
        unsafe { (text(instanceName), text(fmuGUID), text(fmuResourceLocation)) };
    let (callback, env) = if functions.is_null() {
        (None, std::ptr::null_mut())
    } else {
        // SAFETY: non-NULL and pointing to a valid struct by the caller's contract.
        let f = unsafe { &*functions };
        (f.logger, f.componentEnvironment)
    };
    let logger = Logger {
        callback,
        env,
        name: CString::new(name.as_deref().unwrap_or("dcmg").replace('\0', " "))
            .unwrap_or_default(),
    };
    let spare = logger.clone();
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        instantiate(name, fmuType, guid, location, logger, loggingOn != 0)
    }));
    outcome.unwrap_or_else(|payload| {
        let text = panic_text(payload.as_ref());
        spare.send(
            fmi2Fatal,
            "logStatusFatal",
            &format!("fmi2Instantiate: panic caught at the FMI boundary: {text}"),
        );
        std::ptr::null_mut()
    })
}

/// `fmi2FreeInstance`. NULL and unknown components are ignored.
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are ignored.
#[no_mangle]
pub extern "C" fn fmi2FreeInstance(c: fmi2Component) {
    let _ = catch_unwind(|| {
        let removed = {
            let mut live = live();
            live.iter()
                .position(|a| is_component(a, c))
                .map(|i| live.swap_remove(i))
        };
        if let Some(component) = removed {
            let mut instance = component
                .instance
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            instance.log_call(|| "fmi2FreeInstance".to_string());
            let records = instance.take_log();
            drop(instance);
            component.logger.forward(records);
        }
    });
}

/// `fmi2SetDebugLogging`; `nCategories = 0` selects every category.
///
/// # Safety
/// `categories` must be NULL (with `nCategories = 0`) or point to `nCategories` NULL or
/// NUL-terminated strings.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: fmi2Component,
    loggingOn: fmi2Boolean,
    nCategories: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    with_instance(c, |inst| {
        // SAFETY: by the caller's contract.
        let raw = unsafe {
            slice(
                Function::SetDebugLogging,
                "categories",
                categories,
                nCategories,
            )?
        };
        let names: Vec<String> = raw
            .iter()
            // SAFETY: each entry NULL or NUL-terminated by the caller's contract.
            .map(|p| unsafe { text(*p) }.unwrap_or_default())
            .collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        inst.set_debug_logging(loggingOn != 0, &refs)
    })
}

/// `fmi2SetupExperiment`.
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are refused.
#[no_mangle]
pub extern "C" fn fmi2SetupExperiment(
    c: fmi2Component,
    toleranceDefined: fmi2Boolean,
    tolerance: fmi2Real,
    startTime: fmi2Real,
    stopTimeDefined: fmi2Boolean,
    stopTime: fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.log_call(|| {
            format!("fmi2SetupExperiment(tolerance {toleranceDefined}:{tolerance}, start {startTime}, stop {stopTimeDefined}:{stopTime})")
        });
        inst.setup_experiment(
            (toleranceDefined != 0).then_some(tolerance),
            startTime,
            (stopTimeDefined != 0).then_some(stopTime),
        )
    })
}

/// The exports that take only the component and change its phase: log the call, run the
/// instance's method.
macro_rules! phase_exports {
    ($($name:ident => $method:ident;)*) => {$(
        #[doc = concat!("`", stringify!($name), "`.")]
        ///
        /// # Safety
        /// None: `c` is only a key into the registry of live instances (never dereferenced);
        /// NULL, freed or foreign components are refused.
        #[no_mangle]
        pub extern "C" fn $name(c: fmi2Component) -> fmi2Status {
            with_instance(c, |inst| {
                inst.log_call(|| stringify!($name).into());
                inst.$method()
            })
        }
    )*};
}

phase_exports! {
    fmi2EnterInitializationMode => enter_initialization_mode;
    fmi2ExitInitializationMode => exit_initialization_mode;
    fmi2Terminate => terminate;
    fmi2Reset => reset;
}

/// One FMI variable type as the shell transfers it: its C value and the safe method.
trait Transfer {
    type C: Copy;
    const GET: Function;
    const SET: Function;
    fn get(inst: &mut Instance, vrs: &[u32], values: &mut [Self::C]) -> Result<(), FmiError>;
    fn set(inst: &mut Instance, vrs: &[u32], values: &[Self::C]) -> Result<(), FmiError>;
}

macro_rules! numeric_transfer {
    ($($kind:ident),*) => {$(
        impl Transfer for $kind {
            type C = <$kind as Kind>::Value;
            const GET: Function = <$kind as Kind>::GET;
            const SET: Function = <$kind as Kind>::SET;
            fn get(inst: &mut Instance, vrs: &[u32], values: &mut [Self::C]) -> Result<(), FmiError> {
                inst.get::<$kind>(vrs, values)
            }
            fn set(inst: &mut Instance, vrs: &[u32], values: &[Self::C]) -> Result<(), FmiError> {
                inst.log_call(|| format!("{}({vrs:?}, {values:?})", <Self as Transfer>::SET.name()));
                inst.set::<$kind>(vrs, values)
            }
        }
    )*};
}

numeric_transfer!(Real, Integer, Boolean);

/// `fmi2String` values: the FMU has no String variables, so only empty calls succeed.
enum Str {}

impl Transfer for Str {
    type C = fmi2String;
    const GET: Function = Function::GetString;
    const SET: Function = Function::SetString;
    fn get(inst: &mut Instance, vrs: &[u32], _: &mut [fmi2String]) -> Result<(), FmiError> {
        inst.get_string(vrs).map(|_| ())
    }
    fn set(inst: &mut Instance, vrs: &[u32], _: &[fmi2String]) -> Result<(), FmiError> {
        inst.set_string(vrs)
    }
}

/// The value array of a get (written) or a set (read).
enum Values<C> {
    Out(*mut C),
    In(*const C),
}

/// `fmi2Get<T>` and `fmi2Set<T>`: the C arrays as slices, then the safe getter or setter.
///
/// # Safety
/// `vr` and the value array must be NULL (with `nvr = 0`) or point to `nvr` elements (the
/// values writable for a get).
unsafe fn transfer<T: Transfer>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    values: Values<T::C>,
) -> fmi2Status {
    with_instance(c, |inst| {
        let function = match values {
            Values::Out(_) => T::GET,
            Values::In(_) => T::SET,
        };
        // SAFETY: by the caller's contract.
        let vrs = unsafe { slice(function, "vr", vr, nvr)? };
        match values {
            Values::Out(p) => {
                // SAFETY: by the caller's contract, writable.
                let out = unsafe { slice_mut(function, "value", p, nvr)? };
                T::get(inst, vrs, out)
            }
            Values::In(p) => {
                // SAFETY: by the caller's contract.
                let given = unsafe { slice(function, "value", p, nvr)? };
                T::set(inst, vrs, given)
            }
        }
    })
}

/// The eight `fmi2Get*`/`fmi2Set*` exports, each with its C name and `# Safety` section.
macro_rules! transfer_exports {
    ($($get:ident, $set:ident: $kind:ident, $c:ty, $what:literal;)*) => {$(
        #[doc = concat!("`", stringify!($get), "`", $what, ".")]
        ///
        /// # Safety
        /// `vr` and `value` must be NULL (with `nvr = 0`) or point to `nvr` elements.
        #[no_mangle]
        pub unsafe extern "C" fn $get(
            c: fmi2Component,
            vr: *const fmi2ValueReference,
            nvr: usize,
            value: *mut $c,
        ) -> fmi2Status {
            // SAFETY: the caller's contract is the one `transfer` needs.
            unsafe { transfer::<$kind>(c, vr, nvr, Values::Out(value)) }
        }

        #[doc = concat!("`", stringify!($set), "`", $what, "; all values are checked before any is stored.")]
        ///
        /// # Safety
        /// `vr` and `value` must be NULL (with `nvr = 0`) or point to `nvr` elements.
        #[no_mangle]
        pub unsafe extern "C" fn $set(
            c: fmi2Component,
            vr: *const fmi2ValueReference,
            nvr: usize,
            value: *const $c,
        ) -> fmi2Status {
            // SAFETY: the caller's contract is the one `transfer` needs.
            unsafe { transfer::<$kind>(c, vr, nvr, Values::In(value)) }
        }
    )*};
}

transfer_exports! {
    fmi2GetReal, fmi2SetReal: Real, fmi2Real, "";
    fmi2GetInteger, fmi2SetInteger: Integer, fmi2Integer, " (`control.mode`)";
    fmi2GetBoolean, fmi2SetBoolean: Boolean, fmi2Boolean, " (the layer switches)";
    fmi2GetString, fmi2SetString: Str, fmi2String, " (no String variables: only `nvr = 0` succeeds)";
}

/// `fmi2GetFMUstate`: `*FMUstate` NULL allocates a new state, else it is overwritten.
///
/// # Safety
/// `FMUstate` must be NULL (refused) or valid for reading and writing one pointer.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::GetFmuState;
        inst.check_phase(f)?;
        if FMUstate.is_null() {
            return Err(bad_argument(f, "FMUstate is NULL".into()));
        }
        // SAFETY: non-NULL and readable by the caller's contract.
        let existing = unsafe { FMUstate.read() };
        let handle = inst.get_fmu_state((!existing.is_null()).then(|| handle_of(existing)))?;
        // SAFETY: as above, writable.
        unsafe { put(f, "FMUstate", FMUstate, state_of(handle)) }
    })
}

/// `fmi2SetFMUstate`.
///
/// # Safety
/// None: `c` is a registry key and `FMUstate` is only compared with the handles this
/// instance issued; neither is dereferenced.
#[no_mangle]
pub extern "C" fn fmi2SetFMUstate(c: fmi2Component, FMUstate: fmi2FMUstate) -> fmi2Status {
    with_instance(c, |inst| inst.set_fmu_state(handle_of(FMUstate)))
}

/// `fmi2FreeFMUstate`: frees `*FMUstate` and sets it to NULL; NULL is ignored.
///
/// # Safety
/// `FMUstate` must be NULL or valid for reading and writing one pointer.
#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::FreeFmuState;
        inst.check_phase(f)?;
        if FMUstate.is_null() {
            return Ok(());
        }
        // SAFETY: non-NULL and readable by the caller's contract.
        let state = unsafe { FMUstate.read() };
        if state.is_null() {
            return Ok(());
        }
        inst.free_fmu_state(handle_of(state))?;
        // SAFETY: as above, writable.
        unsafe { put(f, "FMUstate", FMUstate, std::ptr::null_mut()) }
    })
}

/// `fmi2SerializedFMUstateSize`.
///
/// # Safety
/// `size` must be NULL (refused) or valid for writing a `size_t`.
#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::SerializedFmuStateSize;
        let bytes = inst.serialize_fmu_state(f, handle_of(FMUstate))?;
        // SAFETY: by the caller's contract.
        unsafe { put(f, "size", size, bytes.len()) }
    })
}

/// `fmi2SerializeFMUstate`: `size` must be at least `fmi2SerializedFMUstateSize`.
///
/// # Safety
/// `serializedState` must be NULL (with `size = 0`) or point to `size` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    serializedState: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::SerializeFmuState;
        let bytes = inst.serialize_fmu_state(f, handle_of(FMUstate))?;
        if size < bytes.len() {
            return Err(bad_argument(
                f,
                format!("buffer of {size} bytes, the state needs {}", bytes.len()),
            ));
        }
        // SAFETY: by the caller's contract; size >= bytes.len() > 0.
        let out = unsafe {
            slice_mut(
                f,
                "serializedState",
                serializedState.cast::<u8>(),
                bytes.len(),
            )?
        };
        out.copy_from_slice(&bytes);
        Ok(())
    })
}

/// `fmi2DeSerializeFMUstate`: a new state in `*FMUstate` (corrupt buffers are refused).
///
/// # Safety
/// `serializedState` must be NULL (with `size = 0`) or point to `size` readable bytes;
/// `FMUstate` must be NULL (refused) or valid for writing one pointer.
#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: fmi2Component,
    serializedState: *const fmi2Byte,
    size: usize,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::DeserializeFmuState;
        inst.check_phase(f)?;
        if FMUstate.is_null() {
            return Err(bad_argument(f, "FMUstate is NULL".into()));
        }
        // SAFETY: by the caller's contract.
        let bytes = unsafe { slice(f, "serializedState", serializedState.cast::<u8>(), size)? };
        let handle = inst.deserialize_fmu_state(bytes)?;
        // SAFETY: non-NULL and writable by the caller's contract.
        unsafe { put(f, "FMUstate", FMUstate, state_of(handle)) }
    })
}

/// `fmi2GetDirectionalDerivative`: not provided (`providesDirectionalDerivative="false"`).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetDirectionalDerivative(
    c: fmi2Component,
    _vUnknown_ref: *const fmi2ValueReference,
    _nUnknown: usize,
    _vKnown_ref: *const fmi2ValueReference,
    _nKnown: usize,
    _dvKnown: *const fmi2Real,
    _dvUnknown: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetDirectionalDerivative,
            "providesDirectionalDerivative is false",
        )
    })
}

/// `fmi2SetRealInputDerivatives`: not provided (`canInterpolateInputs="false"`; inputs are
/// held constant over a step).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2SetRealInputDerivatives(
    c: fmi2Component,
    _vr: *const fmi2ValueReference,
    _nvr: usize,
    _order: *const fmi2Integer,
    _value: *const fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::SetRealInputDerivatives,
            "canInterpolateInputs is false: inputs are held constant over a step",
        )
    })
}

/// `fmi2GetRealOutputDerivatives`: not provided (`maxOutputDerivativeOrder="0"`).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetRealOutputDerivatives(
    c: fmi2Component,
    _vr: *const fmi2ValueReference,
    _nvr: usize,
    _order: *const fmi2Integer,
    _value: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetRealOutputDerivatives,
            "maxOutputDerivativeOrder is 0",
        )
    })
}

/// `fmi2DoStep` (synchronous: never returns fmi2Pending).
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are refused.
#[no_mangle]
pub extern "C" fn fmi2DoStep(
    c: fmi2Component,
    currentCommunicationPoint: fmi2Real,
    communicationStepSize: fmi2Real,
    _noSetFMUStatePriorToCurrentPoint: fmi2Boolean,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.log_call(|| {
            format!("fmi2DoStep({currentCommunicationPoint}, {communicationStepSize})")
        });
        // Benchmark baseline only (`--features trivial`, never in the shipped binary): the
        // same shell path (lookup, lock, catch_unwind, conclude, log forwarding) without the
        // model, so bench/fmu_stepping.sh can isolate the model's cost per step.
        if cfg!(feature = "trivial") {
            return Ok(());
        }
        inst.do_step(currentCommunicationPoint, communicationStepSize)
    })
}

/// `fmi2CancelStep`: never legal (no step is ever pending).
///
/// # Safety
/// None: `c` is only a key into the registry of live instances (never dereferenced); NULL,
/// freed or foreign components are refused.
#[no_mangle]
pub extern "C" fn fmi2CancelStep(c: fmi2Component) -> fmi2Status {
    with_instance(c, |inst| inst.cancel_step())
}

/// `fmi2GetStatus`: not provided (`fmi2DoStep` never returns fmi2Pending).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetStatus(
    c: fmi2Component,
    _s: fmi2StatusKind,
    _value: *mut fmi2Status,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetStatus,
            "fmi2DoStep is synchronous and never returns fmi2Pending",
        )
    })
}

/// `fmi2GetRealStatus`: `fmi2LastSuccessfulTime` only.
///
/// # Safety
/// `value` must be NULL (refused) or valid for writing an `fmi2Real`.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::GetRealStatus;
        if s != fmi2LastSuccessfulTime {
            return inst.unsupported(f, "only fmi2LastSuccessfulTime is a Real status");
        }
        let t = inst.last_successful_time()?;
        // SAFETY: by the caller's contract.
        unsafe { put(f, "value", value, t) }
    })
}

/// `fmi2GetIntegerStatus`: no Integer status kind exists in FMI 2.0.
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetIntegerStatus(
    c: fmi2Component,
    _s: fmi2StatusKind,
    _value: *mut fmi2Integer,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetIntegerStatus,
            "FMI 2.0 defines no Integer status",
        )
    })
}

/// `fmi2GetBooleanStatus`: `fmi2Terminated` only (always false).
///
/// # Safety
/// `value` must be NULL (refused) or valid for writing an `fmi2Boolean`.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    with_instance(c, |inst| {
        let f = Function::GetBooleanStatus;
        if s != fmi2Terminated {
            return inst.unsupported(f, "only fmi2Terminated is a Boolean status");
        }
        let terminated = inst.terminated_status()?;
        // SAFETY: by the caller's contract.
        unsafe { put(f, "value", value, fmi2Boolean::from(terminated)) }
    })
}

/// `fmi2GetStringStatus`: not provided (`fmi2PendingStatus` needs an asynchronous step).
///
/// # Safety
/// None: `c` is a registry key and no other pointer argument is read or written.
#[no_mangle]
pub extern "C" fn fmi2GetStringStatus(
    c: fmi2Component,
    _s: fmi2StatusKind,
    _value: *mut fmi2String,
) -> fmi2Status {
    with_instance(c, |inst| {
        inst.unsupported(
            Function::GetStringStatus,
            "fmi2PendingStatus needs an asynchronous fmi2DoStep",
        )
    })
}

/// Model-exchange functions: this FMU is co-simulation only.
macro_rules! model_exchange_only {
    ($( $name:ident => $function:ident ( $($arg:ident : $ty:ty),* ) ;)*) => {$(
        /// Model exchange only: always fmi2Error with a log line (this FMU is co-simulation only).
        ///
        /// # Safety
        /// None: `c` is a registry key and no other pointer argument is read or written.
        #[no_mangle]
        pub extern "C" fn $name(c: fmi2Component, $($arg: $ty),*) -> fmi2Status {
            $( let _ = $arg; )*
            with_instance(c, |inst| {
                inst.unsupported(Function::$function, "this FMU supports co-simulation only")
            })
        }
    )*};
}

model_exchange_only! {
    fmi2EnterEventMode => EnterEventMode();
    fmi2NewDiscreteStates => NewDiscreteStates(_event_info: *mut fmi2EventInfo);
    fmi2EnterContinuousTimeMode => EnterContinuousTimeMode();
    fmi2CompletedIntegratorStep => CompletedIntegratorStep(_no_set: fmi2Boolean, _enter_event_mode: *mut fmi2Boolean, _terminate: *mut fmi2Boolean);
    fmi2SetTime => SetTime(_time: fmi2Real);
    fmi2SetContinuousStates => SetContinuousStates(_x: *const fmi2Real, _nx: usize);
    fmi2GetDerivatives => GetDerivatives(_derivatives: *mut fmi2Real, _nx: usize);
    fmi2GetEventIndicators => GetEventIndicators(_indicators: *mut fmi2Real, _ni: usize);
    fmi2GetContinuousStates => GetContinuousStates(_x: *mut fmi2Real, _nx: usize);
    fmi2GetNominalsOfContinuousStates => GetNominalsOfContinuousStates(_x_nominal: *mut fmi2Real, _nx: usize);
}

/// The phase of a live instance (for tests of the shell that link the rlib).
pub fn phase_of(c: fmi2Component) -> Option<Phase> {
    let component = find(c)?;
    let instance = component
        .instance
        .lock()
        .unwrap_or_else(PoisonError::into_inner);
    Some(instance.phase())
}

/// Where this library looks for its design when the resource URI is unusable.
pub fn fallback_resources() -> Option<PathBuf> {
    library_path()
        .as_deref()
        .and_then(uri::resources_next_to_library)
}
