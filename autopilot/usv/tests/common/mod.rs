//! What every `usv` process test needs.
// Each test binary uses a subset of these helpers.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs the `usv` binary built for these tests and waits for it.
pub fn usv(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_usv"))
        .args(args)
        .output()
        .expect("usv runs")
}

/// Starts `usv` in `dir` (run folder and parameter file inside it, no
/// colour codes) with stderr piped and stdin, stdout closed.
pub fn spawn_in(dir: &Path, args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_usv"))
        .args(args)
        .current_dir(dir)
        .env("USV_RUN_DIR", dir.join("run"))
        .env("USV_PARAM_FILE", dir.join("params.parm"))
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("usv runs")
}

/// Runs `usv` in `dir` as [`spawn_in`] and returns (exit code, stderr). A
/// process still running after 60 s is killed and fails the test: these
/// starts must be refused at once.
pub fn refused_in(dir: &Path, args: &[&str]) -> (i32, String) {
    let mut child = spawn_in(dir, args);
    let t0 = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("usv {args:?} started instead of refusing");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
