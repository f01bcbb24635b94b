//! `--gcs serial:PATH:BAUD` at start-up, as a user sees it: a malformed
//! address exits 2 naming the problem (flag or config file, `usv sitl` and
//! `usv run`), an unsigned radio is refused saying what to do, and a port
//! that is missing is a log line and retried while the vehicle runs.

use std::io::{BufRead, BufReader};
use std::time::{Duration, Instant};

mod common;
use common::{refused_in, spawn_in};

#[test]
fn malformed_serial_addresses_exit_2_naming_the_problem() {
    let d = tempfile::tempdir().unwrap();
    let key = d.path().join("pass");
    std::fs::write(&key, "usv-secret\n").unwrap();
    let key = key.display().to_string();
    for (addr, why) in [
        ("serial:", "missing :BAUD"),
        ("serial:/dev/x:abc", "baud is not a number"),
        ("serial:/dev/x:0", "baud must be in 1..=12000000"),
        ("serial::57600", "empty device path"),
    ] {
        // Refused with or without a key: the address is checked first.
        for extra in [vec![], vec!["--signing-key", key.as_str()]] {
            let mut args = vec!["sitl", "--gcs", addr, "--http", "off"];
            args.extend(&extra);
            let (code, err) = refused_in(d.path(), &args);
            assert_eq!(code, 2, "{args:?}: {err}");
            assert!(err.contains(addr) && err.contains(why), "{args:?}: {err}");
        }
        // `usv run` refuses it before waiting for the board's first fix.
        let args = [
            "run",
            "--board",
            "udpin:127.0.0.1:0",
            "--gcs",
            addr,
            "--http",
            "off",
            "--signing-key",
            key.as_str(),
        ];
        let (code, err) = refused_in(d.path(), &args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(addr) && err.contains(why), "{args:?}: {err}");
    }
    // The config file's endpoints go through the same check.
    let cfg = d.path().join("boat.toml");
    std::fs::write(&cfg, "[links]\ngcs = [\"serial:/dev/x:abc\"]\n").unwrap();
    let (code, err) = refused_in(
        d.path(),
        &[
            "sitl",
            "--config",
            &cfg.display().to_string(),
            "--http",
            "off",
        ],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("serial:/dev/x:abc"), "{err}");
}

#[test]
fn an_unsigned_radio_is_refused_saying_what_to_do() {
    let d = tempfile::tempdir().unwrap();
    let (code, err) = refused_in(
        d.path(),
        &[
            "sitl",
            "--gcs",
            "serial:/dev/ttyUSB0:57600",
            "--http",
            "off",
        ],
    );
    assert_eq!(code, 2, "{err}");
    for needle in [
        "serial:/dev/ttyUSB0:57600",
        "over-the-air",
        "--signing-key",
        "pseudo-terminal",
    ] {
        assert!(err.contains(needle), "stderr lacks {needle:?}: {err}");
    }
}

#[test]
fn a_missing_serial_port_is_logged_and_retried_while_the_vehicle_runs() {
    let d = tempfile::tempdir().unwrap();
    let key = d.path().join("pass");
    std::fs::write(&key, "usv-secret\n").unwrap();
    let missing = d.path().join("no-radio-here");
    let ep = format!("serial:{}:57600", missing.display());
    let mut child = spawn_in(
        d.path(),
        &[
            "sitl",
            "--gcs",
            &ep,
            "--signing-key",
            &key.display().to_string(),
            "--http",
            "off",
            "--speedup",
            "0",
            "--no-rt",
        ],
    );
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { return };
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seen = Vec::new();
    let found = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(line) => {
                let hit = line.contains("WARN")
                    && line.contains(&ep)
                    && line.contains("cannot open")
                    && line.contains("retrying");
                seen.push(line);
                if hit {
                    break true;
                }
            }
            Err(_) => break false,
        }
    };
    // Still running: the missing port is not fatal.
    let alive = child.try_wait().expect("wait").is_none();
    let _ = child.kill();
    let _ = child.wait();
    assert!(found, "no retry warning naming {ep}:\n{}", seen.join("\n"));
    assert!(alive, "usv sitl exited:\n{}", seen.join("\n"));
}
