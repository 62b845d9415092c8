//! `dcmg` runs with one OpenBLAS thread unless the user set `OPENBLAS_NUM_THREADS`
//! (src/blas.rs): the environment of the running process, read from /proc while it waits
//! on a named pipe for its microgrid file, and the exit status of the re-executed program.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dcmg-blas-test-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `dcmg equilibrium <fifo>` with OPENBLAS_NUM_THREADS as given (None: removed).
fn start(dir: &Path, threads: Option<&str>) -> (Child, PathBuf) {
    let fifo = dir.join("grid.json");
    let made = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo runs");
    assert!(made.success());
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dcmg"));
    cmd.arg("equilibrium")
        .arg(&fifo)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    match threads {
        Some(v) => cmd.env("OPENBLAS_NUM_THREADS", v),
        None => cmd.env_remove("OPENBLAS_NUM_THREADS"),
    };
    (cmd.spawn().expect("dcmg starts"), fifo)
}

/// The value of OPENBLAS_NUM_THREADS in the process's environment once it has one, or
/// None after `wait`.
fn threads_of(pid: u32, wait: Duration) -> Option<String> {
    let t0 = Instant::now();
    loop {
        if let Ok(raw) = std::fs::read(format!("/proc/{pid}/environ")) {
            let found = raw
                .split(|&b| b == 0)
                .filter_map(|kv| std::str::from_utf8(kv).ok())
                .find_map(|kv| kv.strip_prefix("OPENBLAS_NUM_THREADS=").map(str::to_owned));
            if found.is_some() {
                return found;
            }
        }
        if t0.elapsed() > wait {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Feed the pipe a microgrid that is not one, and return the exit code and stderr.
fn finish(child: Child, fifo: &Path) -> (Option<i32>, String) {
    std::fs::OpenOptions::new()
        .write(true)
        .open(fifo)
        .unwrap()
        .write_all(b"{\"not\": \"a microgrid\"}")
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn unset_becomes_one_thread_and_the_exit_status_is_the_programs() {
    let dir = scratch("unset");
    let (child, fifo) = start(&dir, None);
    let seen = threads_of(child.id(), Duration::from_secs(10));
    let (code, stderr) = finish(child, &fifo);
    assert_eq!(seen.as_deref(), Some("1"));
    // the re-executed program's error, once, and its exit status
    assert_eq!(code, Some(1), "{stderr}");
    assert_eq!(stderr.matches("error:").count(), 1, "{stderr}");
}

#[test]
fn a_users_setting_is_kept() {
    let dir = scratch("set");
    let (child, fifo) = start(&dir, Some("2"));
    std::thread::sleep(Duration::from_millis(300));
    let seen = threads_of(child.id(), Duration::from_secs(10));
    let (code, stderr) = finish(child, &fifo);
    assert_eq!(seen.as_deref(), Some("2"));
    assert_eq!(code, Some(1), "{stderr}");
}
