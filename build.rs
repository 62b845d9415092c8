//! Root build script (writes only into OUT_DIR):
//!
//! * `build_info.rs`: what the `dcmg` tool was built from;
//! * `fmu_binary.rs`: the FMU's shared library `libdcmg.so` (crate `dcmg-fmi`), built here
//!   by a nested `cargo build --release -p dcmg-fmi --locked` into `$OUT_DIR/fmi-target`
//!   and embedded with `include_bytes!`, so `dcmg package` is self-contained and always
//!   ships the binary of the same source tree. The nested cargo gets a clean environment
//!   (no RUSTFLAGS, target dir, wrappers or jobserver of the outer build) with only what
//!   it needs to find the toolchain and the package cache.

use std::{
    env, fs,
    path::{Path, PathBuf},
    process::Command,
};

/// Variables passed through to the nested cargo (toolchain, caches, temp dir).
const PASS_THROUGH: &[&str] = &[
    "PATH",
    "HOME",
    "CARGO_HOME",
    "RUSTUP_HOME",
    "RUSTUP_TOOLCHAIN",
    "RUSTC",
    "TMPDIR",
    "CARGO_NET_OFFLINE",
    "CARGO_HTTP_PROXY",
    "HTTPS_PROXY",
    "HTTP_PROXY",
    "https_proxy",
    "http_proxy",
    "SSL_CERT_FILE",
    "SSL_CERT_DIR",
];

fn build_fmu_library(manifest_dir: &Path, out: &Path) -> PathBuf {
    let target_dir = out.join("fmi-target");
    let cargo = env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(manifest_dir)
        .args([
            "build",
            "--release",
            "--locked",
            "-p",
            "dcmg-fmi",
            "--lib",
            "--target-dir",
        ])
        .arg(&target_dir)
        .env_clear();
    for key in PASS_THROUGH {
        if let Some(value) = env::var_os(key) {
            cmd.env(key, value);
        }
    }
    let output = cmd
        .output()
        .expect("build.rs: cannot run cargo to build the FMU library (dcmg-fmi)");
    if !output.status.success() {
        panic!(
            "build.rs: building the FMU library failed ({}):\n{}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let library = target_dir.join("release").join("libdcmg.so");
    assert!(
        library.is_file(),
        "build.rs: the nested build did not produce {}",
        library.display()
    );
    library
}

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let manifest_dir =
        PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let profile = env::var("PROFILE").unwrap_or_default();
    fs::write(
        out.join("build_info.rs"),
        format!(
            "/// Cargo profile the tool was built with.\npub const PROFILE: &str = {profile:?};\n"
        ),
    )
    .expect("OUT_DIR is writable");

    let library = build_fmu_library(&manifest_dir, &out);
    let path = library.display().to_string();
    fs::write(
        out.join("fmu_binary.rs"),
        format!(
            "/// The FMU's shared library (crate dcmg-fmi), built by build.rs.\n\
             pub const DCMG_SO: &[u8] = include_bytes!({path:?});\n\
             /// Where build.rs built it (for tests that load it directly).\n\
             #[allow(dead_code)]\n\
             pub const DCMG_SO_PATH: &str = {path:?};\n"
        ),
    )
    .expect("OUT_DIR is writable");

    println!("cargo:rerun-if-changed=build.rs");
    for input in [
        "Cargo.toml",
        "Cargo.lock",
        "fmu/Cargo.toml",
        "fmu/src",
        "fmu/ffi/Cargo.toml",
        "fmu/ffi/src",
    ] {
        println!("cargo:rerun-if-changed={input}");
    }
}
