//! `usv sitl` start-up rules of MAVLink 2 signing, as a user sees them: an
//! unsigned non-loopback ground-station endpoint, or an unusable key file,
//! is refused with exit status 2 and a message saying what to do.

mod common;
use common::refused_in;

#[test]
fn non_loopback_gcs_without_a_key_exits_2_saying_why() {
    let d = tempfile::tempdir().unwrap();
    let (code, err) = refused_in(
        d.path(),
        &["sitl", "--gcs", "tcpin:0.0.0.0:5760", "--http", "off"],
    );
    assert_eq!(code, 2, "{err}");
    for needle in ["tcpin:0.0.0.0:5760", "non-loopback", "--signing-key"] {
        assert!(err.contains(needle), "stderr lacks {needle:?}: {err}");
    }
}

#[test]
fn non_loopback_udpout_without_a_key_is_refused_too() {
    let d = tempfile::tempdir().unwrap();
    let (code, err) = refused_in(
        d.path(),
        &[
            "sitl",
            "--gcs",
            "udpout:192.168.1.20:14550",
            "--http",
            "off",
        ],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("192.168.1.20:14550"), "{err}");
}

#[test]
fn unusable_key_files_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let (code, err) = refused_in(
        d.path(),
        &["sitl", "--signing-key", "no-such-file", "--http", "off"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("no-such-file") && err.contains("passphrase"),
        "{err}"
    );
    std::fs::write(d.path().join("empty"), "\n").unwrap();
    let (code, err) = refused_in(
        d.path(),
        &["sitl", "--signing-key", "empty", "--http", "off"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("empty"), "{err}");
}
