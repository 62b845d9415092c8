//! Where the design is read at `fmi2Instantiate`: `<fmuResourceLocation>/design.json`
//! ([`crate::uri::resource_dir`]), else `<dir of this library>/../../resources` (found with
//! `dladdr`).
//!
//! Uses: [`crate::uri`], `fmi2GetVersion` (an address inside this library). Used by
//! [`crate::instantiation`].

use crate::instantiation::fmi2GetVersion;
use crate::uri;
use std::ffi::{c_char, c_int, c_void, CStr};
use std::path::PathBuf;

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
pub(crate) fn read_design(resource_location: Option<&str>) -> Result<(String, String), String> {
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

/// Where this library looks for its design when the resource URI is unusable.
pub fn fallback_resources() -> Option<PathBuf> {
    library_path()
        .as_deref()
        .and_then(uri::resources_next_to_library)
}
