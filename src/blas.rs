//! One OpenBLAS thread unless the user chose otherwise.
//!
//! Clarabel's PSD cones call OpenBLAS (eigen-decompositions and products of the cones'
//! blocks, at most a few hundred rows). OpenBLAS reads `OPENBLAS_NUM_THREADS` once, when
//! the library is loaded, before `main`; without it, it starts one thread per core, and
//! those threads spin while they wait for work. On a machine whose cores are busy with
//! other jobs the spinning threads and the solver compete for the same cores: the
//! saturation certificate of paper-4dg took 19.5 s that way, with two other processes at
//! full load, against 1.5 s with one thread (and 1.5 s vs 1.6 s on an idle 2-core machine,
//! where the extra threads did not help either). The designer's own parallel sweeps
//! (`dcmg_designer::par`) and faer's kernels are not affected.
//!
//! So when `OPENBLAS_NUM_THREADS` is unset, [`single_threaded`] sets it to 1 and replaces
//! the process by the same program with the same arguments (`exec`, so the process id, the
//! standard streams and the exit status are the caller's). A user who sets the variable,
//! to any value, keeps it. If the re-execution is impossible, the program goes on as it is.

use std::os::unix::process::CommandExt;

/// The variable OpenBLAS reads at load time.
pub const VARIABLE: &str = "OPENBLAS_NUM_THREADS";

/// See the module doc. Returns only when no re-execution took place.
pub fn single_threaded() {
    if std::env::var_os(VARIABLE).is_some() {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    let mut args = std::env::args_os();
    let arg0 = args.next().unwrap_or_else(|| exe.clone().into_os_string());
    // `exec` returns only on failure; then run as we are
    let _ = std::process::Command::new(&exe)
        .arg0(arg0)
        .args(args)
        .env(VARIABLE, "1")
        .exec();
}
