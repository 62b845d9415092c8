//! Where the FMU's resources are: `fmuResourceLocation` URIs, and the fallback next to the
//! shared library (safe code only).
//!
//! Importers write the resource location in several shapes (FMI 2.0.4 §2.1.7 asks for an
//! RFC 3986 URI, practice varies): `file:///abs/path`, `file:/abs/path`,
//! `file://localhost/abs/path`, percent-encoded or not, with or without a trailing `/`, and
//! occasionally a bare absolute path. Anything else (another host, another scheme) gives
//! `None`, and the caller falls back to `<dir of dcmg.so>/../../resources`.
//!
//! May use: std only.

use std::ffi::OsString;
use std::os::unix::ffi::OsStringExt;
use std::path::{Path, PathBuf};

/// Decode `%XX` escapes; a malformed escape is kept literally.
pub fn percent_decode(s: &str) -> Vec<u8> {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' && i + 2 < bytes.len() {
            let hex = |b: u8| (b as char).to_digit(16);
            if let (Some(h), Some(l)) = (hex(bytes[i + 1]), hex(bytes[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(bytes[i]);
        i += 1;
    }
    out
}

/// The local directory a resource-location URI names, if it names one.
pub fn resource_dir(uri: &str) -> Option<PathBuf> {
    let uri = uri.trim();
    let rest = match uri.get(..5) {
        Some(scheme) if scheme.eq_ignore_ascii_case("file:") => &uri[5..],
        _ if uri.starts_with('/') => return Some(PathBuf::from(uri)),
        _ => return None,
    };
    let path = if let Some(after) = rest.strip_prefix("//") {
        // `file://authority/path`: only an empty authority or localhost is local.
        let slash = after.find('/').unwrap_or(after.len());
        let (authority, path) = after.split_at(slash);
        if !(authority.is_empty() || authority.eq_ignore_ascii_case("localhost")) {
            return None;
        }
        path
    } else {
        rest
    };
    if !path.starts_with('/') {
        return None;
    }
    // A query or fragment is not part of the path.
    let path = path.split(['?', '#']).next().unwrap_or(path);
    Some(PathBuf::from(OsString::from_vec(percent_decode(path))))
}

/// `<fmu root>/resources` for a shared library at `<fmu root>/binaries/<platform>/dcmg.so`.
pub fn resources_next_to_library(library: &Path) -> Option<PathBuf> {
    Some(library.parent()?.parent()?.parent()?.join("resources"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_usual_shapes_are_understood() {
        let want = Some(PathBuf::from("/tmp/fmu x/resources"));
        for uri in [
            "file:///tmp/fmu%20x/resources",
            "file:/tmp/fmu%20x/resources",
            "file://localhost/tmp/fmu%20x/resources",
            "FILE:///tmp/fmu%20x/resources",
            "file:///tmp/fmu x/resources",
            "/tmp/fmu x/resources",
        ] {
            assert_eq!(resource_dir(uri), want, "{uri}");
        }
        assert_eq!(
            resource_dir("file:///tmp/r/"),
            Some(PathBuf::from("/tmp/r/"))
        );
        assert_eq!(
            resource_dir("file:///tmp/%C3%A9"),
            Some(PathBuf::from("/tmp/é"))
        );
    }

    #[test]
    fn foreign_or_broken_uris_are_refused() {
        for uri in [
            "",
            "http://example.org/r",
            "file://server/share/r",
            "file:relative/r",
            "relative/r",
        ] {
            assert_eq!(resource_dir(uri), None, "{uri}");
        }
        // A malformed escape is kept as it is.
        assert_eq!(percent_decode("a%2"), b"a%2");
        assert_eq!(percent_decode("a%zz"), b"a%zz");
        assert_eq!(percent_decode("%41"), b"A");
    }

    #[test]
    fn library_fallback() {
        assert_eq!(
            resources_next_to_library(Path::new("/x/fmu/binaries/linux64/dcmg.so")),
            Some(PathBuf::from("/x/fmu/resources"))
        );
    }
}
