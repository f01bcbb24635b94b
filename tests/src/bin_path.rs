//! Finding the `usv` binary under test.
//!
//! `env!("CARGO_BIN_EXE_usv")` only exists inside the `usv` package, so this
//! harness (another package) either takes `$USV_BIN` or builds the binary
//! itself, once per test process, with the same cargo that runs the tests.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow, bail};

/// The workspace root (the parent of this package's folder).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Path of the `usv` executable: `$USV_BIN` when set, otherwise the result of
/// `cargo build -p usv --bin usv` (release when the tests are built in
/// release), run once per process.
pub fn usv_bin() -> Result<PathBuf> {
    static BIN: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BIN.get_or_init(|| locate().map_err(|e| format!("{e:#}")))
        .clone()
        .map_err(|e| anyhow!(e))
}

fn locate() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("USV_BIN") {
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!("USV_BIN={} is not a file", p.display());
        }
        return Ok(p);
    }
    build()
}

fn build() -> Result<PathBuf> {
    let cargo = std::env::var_os("CARGO")
        .map(PathBuf::from)
        .or_else(|| option_env!("CARGO").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("cargo"));
    let mut cmd = Command::new(&cargo);
    cmd.current_dir(workspace_root()).args([
        "build",
        "-p",
        "usv",
        "--bin",
        "usv",
        "--message-format=json-render-diagnostics",
    ]);
    if !cfg!(debug_assertions) {
        cmd.arg("--release");
    }
    let out = cmd
        .output()
        .with_context(|| format!("running {} build -p usv", cargo.display()))?;
    if !out.status.success() {
        bail!(
            "cargo build -p usv failed ({}):\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // The last compiler-artifact line of the `usv` bin target names the executable.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let mut exe = None;
    for line in stdout.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if v["reason"] == "compiler-artifact"
            && v["target"]["name"] == "usv"
            && let Some(path) = v["executable"].as_str()
        {
            exe = Some(PathBuf::from(path));
        }
    }
    exe.ok_or_else(|| anyhow!("cargo build -p usv printed no executable for the usv bin"))
}
