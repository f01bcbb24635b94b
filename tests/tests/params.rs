//! Parameter storage: values set over MAVLink survive a restart, and a
//! crash (SIGKILL) after the save loses nothing.

use std::time::Duration;

use sitl_tests::{Sitl, SitlOptions};

fn with_param_file(path: &std::path::Path) -> SitlOptions {
    SitlOptions {
        env: vec![("USV_PARAM_FILE".into(), path.display().to_string())],
        ..SitlOptions::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn parameters_set_over_mavlink_are_reloaded_after_a_clean_stop() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("params.parm");
    let mut a = Sitl::start(with_param_file(&file))
        .await
        .expect("first session");
    let speed = a.get_param("WP_SPEED").await.expect("WP_SPEED") + 0.3;
    a.set_param_ok("WP_SPEED", speed)
        .await
        .expect("WP_SPEED set");
    a.set_param_ok("FS_TIMEOUT", 7.0)
        .await
        .expect("FS_TIMEOUT set");
    let status = a.terminate(Duration::from_secs(10)).await;
    assert!(
        status.is_some_and(|s| s.success()),
        "SIGTERM stops usv sitl cleanly: {status:?}"
    );
    assert!(
        file.is_file(),
        "the parameter file exists after the session"
    );
    drop(a);

    let mut b = Sitl::start(with_param_file(&file))
        .await
        .expect("second session");
    assert_eq!(
        b.get_param("WP_SPEED").await.expect("WP_SPEED"),
        speed,
        "WP_SPEED is reloaded on start"
    );
    assert_eq!(
        b.get_param("FS_TIMEOUT").await.expect("FS_TIMEOUT"),
        7.0,
        "FS_TIMEOUT is reloaded on start"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_crash_after_the_save_loses_no_parameter_and_leaves_no_temp_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("params.parm");
    let mut a = Sitl::start(with_param_file(&file))
        .await
        .expect("first session");
    a.set_param_ok("WP_RADIUS", 3.5)
        .await
        .expect("WP_RADIUS set");
    // The product saves changed parameters within a second; give it three.
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    while std::time::Instant::now() < deadline {
        let saved = std::fs::read_to_string(&file).unwrap_or_default();
        if saved.contains("WP_RADIUS") && saved.contains("3.5") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    if let Some(pid) = a.pid() {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pid as i32),
            nix::sys::signal::Signal::SIGKILL,
        );
    }
    let _ = a.terminate(Duration::from_secs(5)).await;
    drop(a);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .expect("read dir")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != "params.parm")
        .collect();
    assert!(
        leftovers.is_empty(),
        "an atomic save (temp + rename) leaves no temp file behind: {leftovers:?}"
    );

    let mut b = Sitl::start(with_param_file(&file))
        .await
        .expect("second session");
    assert_eq!(
        b.get_param("WP_RADIUS").await.expect("WP_RADIUS"),
        3.5,
        "a value saved before a SIGKILL is reloaded"
    );
}
