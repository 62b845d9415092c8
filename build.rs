//! Root build script: records what the `dcmg` tool was built from (writes only into OUT_DIR).
//! Packaging the FMU binary is added by the FMU work (issue 4).

use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let profile = env::var("PROFILE").unwrap_or_default();
    fs::write(
        out.join("build_info.rs"),
        format!(
            "/// Cargo profile the tool was built with.\npub const PROFILE: &str = {profile:?};\n"
        ),
    )
    .expect("OUT_DIR is writable");
    println!("cargo:rerun-if-changed=build.rs");
}
