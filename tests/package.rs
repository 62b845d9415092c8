//! `dcmg package` end to end (safe Rust; the .so itself is exercised by fmu/ffi/tests):
//! a freshly synthesised design becomes an archive with the four entries, the embedded
//! library is the one build.rs built, and the GUID in the XML is the one the binary
//! recomputes from resources/design.json.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

mod fmu_binary {
    include!(concat!(env!("OUT_DIR"), "/fmu_binary.rs"));
}

fn dcmg(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_dcmg"))
        .args(args)
        .output()
        .expect("dcmg runs");
    assert!(
        out.status.success(),
        "dcmg {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dcmg-package-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn package_writes_a_complete_archive() {
    let dir = scratch();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let design = dir.join("design.json");
    let fmu = dir.join("paper-4dg.fmu");
    dcmg(&[
        "synthesize",
        root.join("examples/paper-4dg.json").to_str().unwrap(),
        "-o",
        design.to_str().unwrap(),
        "--allow-uncertified",
        "--secondary",
        "none",
    ]);
    dcmg(&[
        "package",
        design.to_str().unwrap(),
        "-o",
        fmu.to_str().unwrap(),
    ]);
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&fmu).unwrap()).unwrap();
    let mut names: Vec<String> = zip.file_names().map(|n| n.unwrap().into_owned()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "binaries/linux64/dcmg.so",
            "documentation/index.html",
            "modelDescription.xml",
            "resources/design.json"
        ]
    );
    let read = |zip: &mut zip::ZipArchive<std::fs::File>, name: &str| {
        let mut bytes = Vec::new();
        zip.by_name(name).unwrap().read_to_end(&mut bytes).unwrap();
        bytes
    };
    let so = read(&mut zip, "binaries/linux64/dcmg.so");
    assert_eq!(
        so,
        fmu_binary::DCMG_SO,
        "the archive carries the embedded library"
    );
    assert_eq!(
        so,
        std::fs::read(fmu_binary::DCMG_SO_PATH).unwrap(),
        "the embedded library is the one build.rs built"
    );
    let shipped = String::from_utf8(read(&mut zip, "resources/design.json")).unwrap();
    let xml = String::from_utf8(read(&mut zip, "modelDescription.xml")).unwrap();
    let guid = dcmg_fmu::instance::Instance::guid_of(&shipped, "design.json").unwrap();
    assert!(xml.contains(&format!("guid=\"{guid}\"")), "GUID of the XML");
    let html = String::from_utf8(read(&mut zip, "documentation/index.html")).unwrap();
    assert!(html.contains(&guid));
    // the converter limits and what the certificate covers
    assert!(html.contains("<h2>Converter limits</h2>"));
    assert!(html.contains("holds for the limited model wherever no limit binds"));
    // no secondary block: the section says so
    assert!(html.contains("<h2>Sharing network</h2>"));
    assert!(html.contains("carries no <code>secondary</code> block"));
    assert!(!xml.contains("name=\"comm.DG"));
    // a designed sharing network: links with the block's and their own gains, N-1, delay
    let mut doc: serde_json::Value = serde_json::from_str(&shipped).unwrap();
    doc["secondary"] = serde_json::json!({
        "k": 100.0, "k_p": 2.0,
        "links": [["DG1", "DG3"], ["DG3", "DG2", 150.0, 2.5], ["DG2", "DG4"], ["DG4", "DG3"]],
        "cost": 4.0, "candidates": 4, "settling_s": 0.5,
        "n_minus_1": [{"lost": ["DG1", "DG3"], "holds": false}, {"lost": ["DG2", "DG3"], "holds": true}],
        "delay": {"tau_max_s": 0.06, "period_s": 0.01, "method": "lifted period map", "holds": true},
        "certificate": {"holds": false, "box": null}
    });
    let shared = dir.join("shared.json");
    std::fs::write(&shared, doc.to_string()).unwrap();
    let fmu = dir.join("shared.fmu");
    dcmg(&[
        "package",
        shared.to_str().unwrap(),
        "-o",
        fmu.to_str().unwrap(),
    ]);
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&fmu).unwrap()).unwrap();
    let html = String::from_utf8(read(&mut zip, "documentation/index.html")).unwrap();
    let xml = String::from_utf8(read(&mut zip, "modelDescription.xml")).unwrap();
    for want in [
        "4 links, cost 4 (chosen from 4 candidates), sharing settles in 0.500 s",
        "<tr><td>DG1 – DG3</td><td><code>comm.DG1.DG3.up</code></td><td>100</td><td>2</td></tr>",
        "<tr><td>DG3 – DG2</td><td><code>comm.DG3.DG2.up</code></td><td>150 (own)</td><td>2.5 (own)</td></tr>",
        "<tr><td>DG1 – DG3</td><td>does not hold</td></tr>",
        "<tr><td>DG2 – DG3</td><td>holds</td></tr>",
        "up to τ_max = 0.06 s later: certificate <b>holds</b> (lifted period map)",
        "(<code>layers.secondary</code> starts off)",
    ] {
        assert!(html.contains(want), "{want}");
    }
    assert!(xml.contains("name=\"comm.DG3.DG2.up\""));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn package_refuses_a_broken_design() {
    let dir = scratch().join("broken");
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.json");
    std::fs::write(&bad, "{\"schema\": \"dcmg-design/0\"}").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_dcmg"))
        .args(["package", bad.to_str().unwrap(), "-o"])
        .arg(dir.join("x.fmu"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("schema"), "{err}");
    assert!(
        !dir.join("x.fmu").exists(),
        "no archive for a broken design"
    );
}
