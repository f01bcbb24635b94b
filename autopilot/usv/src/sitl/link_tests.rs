//! Board link and lockstep tests: the emulator on a pty against the
//! autopilot's serial board link, and whole SITL sessions in-process.
//! Simulated time for every bound; every wait has a wall-clock timeout.

use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Duration;

use autopilot::vehicle::Mode;
use mavlink_bridge::board::{BoardAddress, BoardEvent, BoardLink, BoardLinkConfig};
use physics::BodyState;
use tokio::sync::mpsc;

use super::run::first_fix;
use super::*;
use crate::board_emulator::{EmulatorConfig, EmulatorHandle, EmulatorTransport};
use crate::runtime::{LoopConfig, Percentiles};
use autopilot::pipeline::PipelineConfig;

const WAIT: Duration = Duration::from_secs(20);
const HOME: [f64; 2] = DEFAULT_HOME;

fn emulator_config(dir: &Path, lockstep: bool, speedup: Option<f64>) -> EmulatorConfig {
    let world = default_world(3).expect("world");
    EmulatorConfig {
        thrust_fwd_max_n: world.thrusters.forward_max_n,
        thrust_rev_max_n: world.thrusters.reverse_max_n,
        gnss_h_acc_m: 0.02,
        world,
        initial: BodyState::default(),
        home: GeoPoint::new(HOME[0], HOME[1], 0.0),
        loop_rate_hz: 50.0,
        speedup,
        lockstep,
        lockstep_timeout_s: 1.0,
        transport: EmulatorTransport::Pty {
            link_path: dir.join("board.tty"),
        },
        truth: None,
        battery: board_emulator::BatteryModel::default(),
        version: board_emulator::emulated_board_version(),
    }
}

fn emulator(dir: &Path, lockstep: bool, speedup: Option<f64>) -> EmulatorHandle {
    board_emulator::spawn(emulator_config(dir, lockstep, speedup)).expect("emulator")
}

fn link(dir: &Path) -> (BoardLink, mpsc::Receiver<BoardEvent>) {
    let addr = BoardAddress::Serial {
        path: dir.join("board.tty").display().to_string(),
        baud: SITL_BAUD,
    };
    BoardLink::spawn(BoardLinkConfig::new(
        addr,
        GeoPoint::new(HOME[0], HOME[1], 0.0),
    ))
}

/// Next event matching `f`, or panic after the wall-clock backstop.
async fn wait_event(
    rx: &mut mpsc::Receiver<BoardEvent>,
    what: &str,
    mut f: impl FnMut(&BoardEvent) -> bool,
) -> BoardEvent {
    tokio::time::timeout(WAIT, async {
        loop {
            match rx.recv().await {
                Some(e) if f(&e) => return e,
                Some(_) => {}
                None => panic!("board link closed while waiting for {what}"),
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

/// Drives the link as an autopilot would: armed heartbeat and a command on every board marker.
fn spawn_commander(
    board: BoardLink,
    mut rx: mpsc::Receiver<BoardEvent>,
    command: f32,
) -> mpsc::Receiver<BoardEvent> {
    let (tx, out) = mpsc::channel(10_000);
    tokio::spawn(async move {
        while let Some(ev) = rx.recv().await {
            if let BoardEvent::Applied(a) = &ev {
                board.send_heartbeat(true);
                board.send_motors(a.time_usec, command, command, None);
            }
            if tx.send(ev).await.is_err() {
                return;
            }
        }
    });
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pty_round_trip_sensors_in_commands_out() {
    let dir = tempfile::tempdir().unwrap();
    let emu = emulator(dir.path(), false, Some(20.0));
    let (board, rx) = link(dir.path());
    let mut rx = spawn_commander(board.clone(), rx, 0.5);
    wait_event(&mut rx, "Connected", |e| matches!(e, BoardEvent::Connected)).await;
    let BoardEvent::Imu(imu, _) =
        wait_event(&mut rx, "HIGHRES_IMU", |e| matches!(e, BoardEvent::Imu(..))).await
    else {
        unreachable!()
    };
    assert!(
        imu.yaw_rate_rad_s.abs() < 0.1,
        "at rest the gyro reads bias + noise only: {}",
        imu.yaw_rate_rad_s
    );
    let BoardEvent::Gnss(g) =
        wait_event(&mut rx, "GPS_INPUT", |e| matches!(e, BoardEvent::Gnss(_))).await
    else {
        unreachable!()
    };
    // The hull starts at the origin; RTK noise is centimetres.
    assert!(
        g.north_m.unwrap().abs() < 0.5 && g.east_m.unwrap().abs() < 0.5,
        "{g:?}"
    );
    assert!(
        g.yaw_rad.is_some(),
        "the default world has a dual-antenna heading"
    );
    wait_event(&mut rx, "board HEARTBEAT", |e| {
        matches!(e, BoardEvent::Heartbeat(_))
    })
    .await;
    // Command 0.5 each side is 0.25 of full forward thrust (propeller model);
    // after a few thruster time constants the board reports it as applied.
    let want = 0.25 * emu_fwd_max();
    let BoardEvent::Applied(a) = wait_event(&mut rx, "applied thrust near 0.25 F_max", |e| {
        matches!(e, BoardEvent::Applied(a) if (a.left_n - want).abs() < 0.02 * want && (a.right_n - want).abs() < 0.02 * want)
    })
    .await
    else {
        unreachable!()
    };
    assert!(a.time_usec > 0);
    let truth = emu.truth();
    assert!(
        truth.state.u_m_s > 0.0,
        "both thrusters forward move the hull forward: {:?}",
        truth.state
    );
    assert_eq!(board.stats().decode().bad_frames(), 0);
    assert!(board.stats().commands_sent.load(Ordering::Relaxed) > 0);
    emu.stop();
}

fn emu_fwd_max() -> f64 {
    default_world(3).unwrap().thrusters.forward_max_n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn board_goes_neutral_300_ms_after_the_last_command() {
    let dir = tempfile::tempdir().unwrap();
    // Every truth row (not a watch that may skip rows under load): the
    // timing below is read on the emulator's own simulated clock.
    let (truth_tx, mut truth_rx) = mpsc::unbounded_channel();
    let emu = board_emulator::spawn(EmulatorConfig {
        truth: Some(truth_tx),
        ..emulator_config(dir.path(), false, Some(10.0))
    })
    .expect("emulator");
    let (board, mut rx) = link(dir.path());
    wait_event(&mut rx, "Connected", |e| matches!(e, BoardEvent::Connected)).await;
    // Command 0.6 for 1 s of simulated time, then one last, distinct 0.5.
    let clock = emu.clock();
    let mut marker = 0;
    while clock.now_s() < 1.0 {
        if let BoardEvent::Applied(a) =
            wait_event(&mut rx, "marker", |e| matches!(e, BoardEvent::Applied(_))).await
        {
            board.send_heartbeat(true);
            board.send_motors(a.time_usec, 0.6, 0.6, None);
            marker = a.time_usec;
        }
    }
    board.send_motors(marker, 0.5, 0.5, None);
    // The step that first uses the last command follows its receipt; the
    // first neutral step comes 300 ms of simulated time after that.
    let mut last_cmd_at = None;
    let mut neutral_at = None;
    tokio::time::timeout(WAIT, async {
        while let Some(r) = truth_rx.recv().await {
            if r.command == [0.5, 0.5] && last_cmd_at.is_none() {
                last_cmd_at = Some(r.t_s);
            }
            if last_cmd_at.is_some() && r.command == [0.0, 0.0] {
                neutral_at = Some(r.t_s);
                break;
            }
        }
    })
    .await
    .expect("board went neutral");
    let (last_cmd_at, neutral_at) = (last_cmd_at.unwrap(), neutral_at.unwrap());
    let silence = neutral_at - last_cmd_at;
    // 300 ms, within one 20 ms emulator step either side.
    assert!(
        (0.28..=0.32).contains(&silence),
        "neutral {silence:.3} s after the last command was first used (at {last_cmd_at:.3})"
    );
    assert!(emu.stats().neutral_steps.load(Ordering::Relaxed) > 0);
    emu.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unplug_replug_is_survived_neutral_meanwhile() {
    let dir = tempfile::tempdir().unwrap();
    let emu = emulator(dir.path(), false, Some(10.0));
    let (board, rx) = link(dir.path());
    let mut rx = spawn_commander(board.clone(), rx, 0.5);
    wait_event(&mut rx, "Connected", |e| matches!(e, BoardEvent::Connected)).await;
    wait_event(
        &mut rx,
        "thrust applied",
        |e| matches!(e, BoardEvent::Applied(a) if a.left_n > 1.0),
    )
    .await;

    emu.unplug();
    wait_event(&mut rx, "Disconnected", |e| {
        matches!(e, BoardEvent::Disconnected { .. })
    })
    .await;
    assert!(!board.stats().is_connected());
    assert!(
        !dir.path().join("board.tty").exists(),
        "the device node vanished"
    );
    // While unplugged the board's own timeout stops the thrusters.
    let clock = emu.clock();
    let t_unplug = clock.now_s();
    tokio::time::timeout(WAIT, clock.sleep_until(t_unplug + 0.6))
        .await
        .expect("sim time runs while unplugged");
    assert_eq!(
        emu.truth().command,
        [0.0, 0.0],
        "neutral 0.6 s after unplugging"
    );

    emu.replug();
    wait_event(&mut rx, "Connected again", |e| {
        matches!(e, BoardEvent::Connected)
    })
    .await;
    let t_connect_us = clock.now_us();
    // Frames buffered in the new pty before the autopilot opened it arrive
    // first; then the board applies fresh commands again.
    wait_event(
        &mut rx,
        "thrust applied again",
        |e| matches!(e, BoardEvent::Applied(a) if a.time_usec > t_connect_us && a.left_n > 5.0),
    )
    .await;
    let t = emu.truth();
    assert!(t.command[0] > 0.4, "commands flow again: {t:?}");
    assert!(board.stats().connects.load(Ordering::Relaxed) >= 2);
    assert_eq!(board.stats().disconnects.load(Ordering::Relaxed), 1);
    emu.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_the_board_link_is_counted_and_survived() {
    let dir = tempfile::tempdir().unwrap();
    let emu = emulator(dir.path(), false, Some(10.0));
    let (board, mut rx) = link(dir.path());
    wait_event(&mut rx, "Connected", |e| matches!(e, BoardEvent::Connected)).await;
    wait_event(&mut rx, "IMU", |e| matches!(e, BoardEvent::Imu(..))).await;
    // Random bytes, a CRC-broken frame, a truncated frame, a MAVLink 1 frame.
    let mut x: u32 = 12345;
    let noise: Vec<u8> = (0..5000)
        .map(|_| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (x >> 16) as u8
        })
        .collect();
    let hb = mavlink_bridge::board::autopilot_heartbeat(false);
    let mut broken = mavlink_bridge::codec::encode_v2(0, 1, 158, &hb);
    let n = broken.len();
    broken[n - 2] ^= 0xFF;
    let good = mavlink_bridge::codec::encode_v2(0, 1, 158, &hb);
    let v1 =
        mavlink_bridge::codec::encode_v1(0, 1, 158, &hb).expect("HEARTBEAT has a MAVLink 1 id");
    for _ in 0..5 {
        emu.inject_garbage(noise.clone());
        emu.inject_garbage(broken.clone());
        emu.inject_garbage(good[..good.len() / 2].to_vec());
        emu.inject_garbage(v1.clone());
    }
    // The stream resyncs: fresh IMU samples keep coming after the garbage.
    let before = tokio::time::timeout(WAIT, async {
        loop {
            let d = board.stats().decode();
            if d.crc_errors >= 5 && d.wrong_version >= 1 {
                return d;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await
    .expect("bad frames counted");
    let mut imu_after = 0;
    while imu_after < 20 {
        if let BoardEvent::Imu(..) = wait_event(&mut rx, "IMU after garbage", |e| {
            matches!(e, BoardEvent::Imu(..))
        })
        .await
        {
            imu_after += 1;
        }
    }
    assert!(before.bytes_skipped > 1000, "noise skipped: {before:?}");
    assert!(board.stats().is_connected());
    emu.stop();
}

fn sitl_options(dir: &Path, speedup: Option<f64>) -> SitlOptions {
    let mut cfg = UsvConfig::default();
    // No ground station in these runs: its failsafe would end the mission.
    cfg.params.insert("FS_GCS_ENABLE".into(), 0.0);
    SitlOptions {
        cfg,
        speedup,
        seed: 11,
        home: HOME,
        map: None,
        gcs: vec![],
        http: None,
        run_dir: dir.to_path_buf(),
        param_path: dir.join("params.parm"),
        signing: None,
        params_file: None,
    }
}

/// Arms and sends the boat to a point 15 m north once the estimate is good,
/// deterministically on the loop's own tick.
fn guided_hook() -> runtime::TickHook {
    let mut done = false;
    Box::new(move |t, v| {
        if !done && t >= 2.0 {
            let target = autopilot::geo::to_global(&v.origin(), 15.0, 3.0).expect("in range");
            let armed = v.arm(t, true);
            let mode = v.set_mode(t, Mode::Guided);
            let goto = v.guided_goto(t, target, true);
            assert!(
                armed.is_ok() && mode.is_ok() && goto.is_ok(),
                "arm {armed:?} mode {mode:?} goto {goto:?}"
            );
            done = true;
        }
    })
}

async fn run_session(dir: &Path, speedup: Option<f64>, until_s: f64) -> (Vec<String>, LoopReport) {
    let s = start_sitl(sitl_options(dir, speedup), Some(guided_hook()))
        .await
        .expect("session");
    let clock = s.emulator.clock();
    tokio::time::timeout(Duration::from_secs(120), clock.sleep_until(until_s))
        .await
        .expect("simulated time advanced");
    let board = s.board.clone();
    let report = s.stop().await.expect("stopped");
    let lat: Vec<f64> = board
        .stats()
        .latencies_ns()
        .iter()
        .map(|&n| n as f64 * 1e-9)
        .collect();
    LAST_LATENCY.with(|l| *l.borrow_mut() = Percentiles::of(&lat));
    let csv = std::fs::read_to_string(dir.join("truth.csv")).expect("truth.csv");
    let rows: Vec<String> = csv.lines().map(str::to_string).collect();
    (rows, report)
}

thread_local! {
    /// Sensor-to-command latency of the last [`run_session`] (for the measurement test).
    static LAST_LATENCY: std::cell::RefCell<Percentiles> = std::cell::RefCell::new(Percentiles::default());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_truth_is_identical_at_two_speedups() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let until = 12.0;
    let (fast, rf) = run_session(a.path(), None, until).await;
    let (slow, rs) = run_session(b.path(), Some(25.0), until).await;
    let n = (until * 50.0) as usize; // rows up to `until` (header + one per tick)
    assert!(
        fast.len() > n && slow.len() > n,
        "rows {} and {}",
        fast.len(),
        slow.len()
    );
    for i in 0..n {
        assert_eq!(fast[i], slow[i], "truth differs at row {i}");
    }
    // Not vacuous: the boat went a fair way towards the target.
    let last: Vec<f64> = fast[n - 1].split(',').map(|x| x.parse().unwrap()).collect();
    assert!(last[1] > 3.0, "moved north under IDA-PBC: {}", fast[n - 1]);
    assert_eq!(
        rf.barrier_misses + rs.barrier_misses,
        0,
        "lockstep never timed out"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn parameters_persist_across_sessions() {
    let dir = tempfile::tempdir().unwrap();
    let s = start_sitl(sitl_options(dir.path(), None), None)
        .await
        .expect("session");
    let changed = s.vehicle.with(|v| v.param_set(0.0, "WP_SPEED", 1.25));
    assert!(changed.is_ok(), "{changed:?}");
    s.stop().await.expect("stopped");
    let stored = param_file::load(&dir.path().join("params.parm")).unwrap();
    assert_eq!(stored["WP_SPEED"], 1.25);
    let s = start_sitl(sitl_options(dir.path(), None), None)
        .await
        .expect("second session");
    assert_eq!(s.vehicle.with(|v| v.param_get("WP_SPEED")), Some(1.25));
    s.stop().await.expect("stopped");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mission_fence_and_home_persist_across_sessions() {
    use autopilot::vehicle::{GeoPoint, MissionItem, MissionType};
    let dir = tempfile::tempdir().unwrap();
    let s = start_sitl(sitl_options(dir.path(), None), None)
        .await
        .expect("session");
    let home = s.vehicle.with(|v| v.home());
    let wp = |dn: f64| MissionItem::waypoint(home.lat_deg + dn, home.lon_deg);
    let mission = vec![wp(1e-4), wp(2e-4)];
    let mut circle = wp(0.0);
    circle.command = autopilot::vehicle::mission::cmd::NAV_FENCE_CIRCLE_INCLUSION;
    circle.params[0] = 150.0;
    let new_home = GeoPoint::new(home.lat_deg + 5e-5, home.lon_deg, 0.0);
    s.vehicle.with(|v| {
        v.replace_mission(0.0, MissionType::Mission, mission.clone())
            .unwrap();
        v.replace_mission(0.0, MissionType::Fence, vec![circle])
            .unwrap();
        v.set_home(0.0, Some(new_home)).unwrap();
    });
    let id = s.vehicle.with(|v| v.plan_id(MissionType::Mission));
    s.stop().await.expect("stopped");
    assert!(dir.path().join("mission.json").exists());
    // No temporary file left beside it.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    let s = start_sitl(sitl_options(dir.path(), None), None)
        .await
        .expect("second session");
    s.vehicle.with(|v| {
        assert_eq!(v.mission(MissionType::Mission), &mission[..]);
        assert_eq!(v.mission(MissionType::Fence), &[circle][..]);
        assert_eq!(v.home(), new_home);
        assert_eq!(
            v.plan_id(MissionType::Mission),
            id,
            "same opaque id after restart"
        );
    });
    s.stop().await.expect("stopped");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loop_survives_board_unplug_mid_mission() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = sitl_options(dir.path(), None);
    opts.cfg.sitl.unplug_windows_s = vec![[6.0, 8.0]];
    let s = start_sitl(opts, Some(guided_hook()))
        .await
        .expect("session");
    let clock = s.emulator.clock();
    let wait = |t: f64| tokio::time::timeout(Duration::from_secs(60), clock.sleep_until(t));
    // Underway before the unplug.
    wait(5.5).await.expect("sim time");
    let before = s.vehicle.with(|v| {
        (
            v.telemetry().observation.board_alive,
            v.telemetry().observation.thrust_n,
        )
    });
    assert!(before.0, "board alive before the unplug");
    assert!(
        before.1[0].abs() + before.1[1].abs() > 1.0,
        "thrusting towards the target: {:?}",
        before.1
    );
    // Unplugged at 6 s: by 7 s the loop has declared the board lost and commands neutral.
    wait(7.0).await.expect("sim time");
    let during = s
        .vehicle
        .with(|v| (v.telemetry().observation, v.failsafes()));
    assert!(!during.0.board_alive, "board lost while unplugged");
    assert!(during.1.board, "board failsafe raised");
    assert_eq!(
        during.0.thrust_n,
        [0.0, 0.0],
        "motors neutral while the board is gone"
    );
    assert_eq!(
        s.emulator.truth().command,
        [0.0, 0.0],
        "the board's own timeout also went neutral"
    );
    // Replugged at 8 s: the link reopens and sensors flow again into a fresh estimator.
    let back = tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            let now = clock.now_s();
            let ok = s.vehicle.with(|v| {
                v.telemetry().observation.board_alive
                    && v.telemetry()
                        .observation
                        .nav
                        .health
                        .is_some_and(|h| h.is_ok())
            });
            if ok {
                return now;
            }
            clock.sleep_until(now + 0.1).await;
        }
    })
    .await
    .expect("board and estimator back after the replug");
    assert!(
        (8.0..12.0).contains(&back),
        "board alive and estimate healthy at {back:.2} s"
    );
    assert!(s.board.stats().connects.load(Ordering::Relaxed) >= 2);
    s.stop().await.expect("stopped");
}

/// Figure for the report, not a check: lockstep SITL speed while the boat
/// is under way (`cargo test --release -p usv lockstep_speed -- --ignored --nocapture`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "measurement"]
async fn lockstep_speed_under_way() {
    let dir = tempfile::tempdir().unwrap();
    let wall = std::time::Instant::now();
    let (rows, report) = run_session(dir.path(), None, 120.0).await;
    let wall_s = wall.elapsed().as_secs_f64();
    let last: Vec<f64> = rows[rows.len() - 1]
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    let lat = LAST_LATENCY.with(|l| *l.borrow());
    eprintln!(
        "sensor frame -> motor command latency: median {:.1} us, p99 {:.1} us, max {:.1} us ({} samples)",
        lat.median * 1e6,
        lat.p99 * 1e6,
        lat.max * 1e6,
        lat.n
    );
    eprintln!(
        "lockstep: {:.1} s simulated in {wall_s:.2} s wall = {:.0}x (loop's own figure {:.0}x); final position {:.1} N {:.1} E; tick compute median {:.1} us p99 {:.1} us",
        last[0],
        last[0] / wall_s,
        report.sim_speed,
        last[1],
        last[2],
        report.compute_s.median * 1e6,
        report.compute_s.p99 * 1e6
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn usv_run_takes_its_origin_from_the_first_fix_over_udp() {
    let world = default_world(5).expect("world");
    let home = [47.3490, 8.5450];
    let emu = board_emulator::spawn(EmulatorConfig {
        thrust_fwd_max_n: world.thrusters.forward_max_n,
        thrust_rev_max_n: world.thrusters.reverse_max_n,
        gnss_h_acc_m: 0.02,
        world,
        initial: BodyState::default(),
        home: GeoPoint::new(home[0], home[1], 0.0),
        loop_rate_hz: 50.0,
        speedup: Some(10.0),
        lockstep: false,
        lockstep_timeout_s: 1.0,
        transport: EmulatorTransport::Udp {
            bind: "127.0.0.1:0".parse().unwrap(),
        },
        truth: None,
        battery: board_emulator::BatteryModel::default(),
        version: board_emulator::emulated_board_version(),
    })
    .expect("emulator");
    let addr = BoardAddress::UdpOut(emu.udp_addr().expect("bound"));
    let got = tokio::time::timeout(WAIT, first_fix(&addr))
        .await
        .expect("a fix arrives over UDP");
    // RTK noise of a few cm is below 1e-6 deg (11 cm in latitude).
    assert!(
        (got[0] - home[0]).abs() < 1e-6 && (got[1] - home[1]).abs() < 1e-6,
        "{got:?}"
    );
    emu.stop();
}

/// Columns of a CSV file by header name.
fn csv_columns(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).expect("csv");
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn board_clock_restart_mid_mission_is_recovered_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let reset_at = 6.0;
    let mut opts = sitl_options(dir.path(), None);
    opts.cfg.sitl.board_resets_s = vec![reset_at];
    let s = start_sitl(opts, Some(guided_hook()))
        .await
        .expect("session");
    let clock = s.emulator.clock();
    let wait = |t: f64| tokio::time::timeout(Duration::from_secs(60), clock.sleep_until(t));
    wait(5.5).await.expect("sim time");
    let moving = s.vehicle.with(|v| v.telemetry().observation.thrust_n);
    assert!(
        moving[0].abs() + moving[1].abs() > 1.0,
        "under way before the reset: {moving:?}"
    );
    // The board obeys commands again after its reboot (armed heartbeat
    // resent, fresh commands on its new clock).
    let obeying = tokio::time::timeout(Duration::from_secs(60), async {
        wait(reset_at + 0.05).await.expect("sim time");
        loop {
            let now = clock.now_s();
            let c = s.emulator.truth().command;
            if c[0].abs() + c[1].abs() > 0.05 {
                return now;
            }
            clock.sleep_until(now + 0.02).await;
        }
    })
    .await
    .expect("the board drives the thrusters again");
    assert!(
        obeying - reset_at < 1.0,
        "thrusters obeying again {:.2} s after the reset",
        obeying - reset_at
    );
    wait(30.0).await.expect("sim time");
    let truth = s.emulator.truth().state;
    let stats = s.emulator.stats();
    let connects = s.board.stats().connects.load(Ordering::Relaxed);
    let (mode, armed, fs) = s.vehicle.with(|v| (v.mode(), v.armed(), v.failsafes()));
    let report = s.stop().await.expect("stopped");
    assert_eq!(
        stats.resets.load(Ordering::Relaxed),
        1,
        "the board reset once"
    );
    assert_eq!(report.board_resets, 1, "the autopilot detected it once");
    assert_eq!(
        connects, 1,
        "no re-enumeration, no reopen: the link stayed up"
    );
    assert_eq!(
        report.samples_out_of_order, 0,
        "no sample mapped into the past"
    );
    // The mission went on: still GUIDED and armed, no failsafe, at the target.
    assert_eq!(mode, Mode::Guided);
    assert!(armed && !fs.any(), "armed {armed}, failsafes {fs:?}");
    let miss = (truth.north_m - 15.0).hypot(truth.east_m - 3.0);
    assert!(miss < 2.0, "{miss:.2} m from the GUIDED target at 30 s");

    // The flight log: one row per tick (no restart), the estimator's sample
    // times on the loop clock (not the board's restarted one), never back.
    let (h, rows) = csv_columns(&dir.path().join(crate::flight_log::FLIGHT_LOG_NAME));
    let col = |n: &str| h.iter().position(|c| c == n).expect(n);
    let (ct, cn, ci) = (col("t_s"), col("imu_samples"), col("imu_t_s"));
    let mut last_t = f64::NEG_INFINITY;
    let mut last_imu = f64::NEG_INFINITY;
    let mut gap = 0.0f64;
    for r in &rows {
        let t: f64 = r[ct].parse().unwrap();
        // The loop ran on: no restart, and at most the board's boot
        // skipped (the loop jumps to where the rebooted board waits).
        assert!(
            last_t == f64::NEG_INFINITY || (t > last_t && t - last_t < 0.2),
            "tick after {last_t} at {t}: the loop ran on"
        );
        last_t = t;
        let n: u32 = r[cn].parse().unwrap();
        if n > 0 {
            let ti: f64 = r[ci].parse().unwrap();
            assert!(
                ti >= last_imu,
                "IMU time went back at tick {t}: {ti} < {last_imu}"
            );
            assert!(
                (t - ti).abs() < 0.03,
                "IMU sample at loop time {ti} in tick {t}"
            );
            if last_imu.is_finite() {
                gap = gap.max(ti - last_imu);
            }
            last_imu = ti;
        }
    }
    assert!(last_t >= 29.0, "flight log up to {last_t}");
    eprintln!(
        "board reset at {reset_at} s: thrusters obeying again after {:.2} s, IMU gap {gap:.2} s, {miss:.2} m from the target at 30 s",
        obeying - reset_at
    );
    // Sensors back within 1 s (the board boots for BOOT_TIME_S = 0.1 s).
    assert!(
        gap > 0.05 && gap < 1.0,
        "longest time between IMU samples the estimator got {gap:.2} s"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn board_handshake_battery_text_and_kill_switch_reach_the_link() {
    let dir = tempfile::tempdir().unwrap();
    let emu = emulator(dir.path(), false, Some(10.0));
    let (_board, mut rx) = link(dir.path());
    wait_event(&mut rx, "Connected", |e| matches!(e, BoardEvent::Connected)).await;
    let BoardEvent::Version(v) = wait_event(&mut rx, "AUTOPILOT_VERSION", |e| {
        matches!(e, BoardEvent::Version(_))
    })
    .await
    else {
        unreachable!()
    };
    assert_eq!(v, board_emulator::emulated_board_version());
    assert!(v.compatible());
    let BoardEvent::Battery(b) = wait_event(&mut rx, "BATTERY_STATUS", |e| {
        matches!(e, BoardEvent::Battery(_))
    })
    .await
    else {
        unreachable!()
    };
    // A full 7S Li-ion pack at rest: 7 x 4.18 V less the hotel load's sag.
    let m = board_emulator::BatteryModel::default();
    let full = 7.0 * 4.18;
    let rest = full - m.hotel_current_a * m.internal_resistance_ohm;
    assert!(
        (b.voltage_v - rest).abs() < 0.02,
        "{} V at rest, model {rest:.3} V",
        b.voltage_v
    );
    assert!((b.current_a.unwrap() - m.hotel_current_a).abs() < 0.02);
    assert_eq!(b.remaining_pct, Some(100));
    let BoardEvent::Heartbeat(h) = wait_event(&mut rx, "HEARTBEAT", |e| {
        matches!(e, BoardEvent::Heartbeat(_))
    })
    .await
    else {
        unreachable!()
    };
    assert!(h.kill_switch_closed, "the kill switch starts closed");
    emu.set_kill_switch(false);
    wait_event(
        &mut rx,
        "HEARTBEAT with the switch open",
        |e| matches!(e, BoardEvent::Heartbeat(h) if !h.kill_switch_closed),
    )
    .await;
    wait_event(
        &mut rx,
        "STATUSTEXT about the switch",
        |e| matches!(e, BoardEvent::Text(t) if t.text.contains("kill switch open")),
    )
    .await;
    emu.stop();
}

#[test]
fn battery_sags_with_thrust_and_drains_with_time() {
    let m = board_emulator::BatteryModel {
        initial_soc: 0.5,
        ..Default::default()
    };
    let fwd = 119.7;
    let mut rest = board_emulator::BatteryState::new(&m);
    rest.step(&m, [0.0, 0.0], fwd, 0.02);
    let mut full = board_emulator::BatteryState::new(&m);
    full.step(&m, [fwd, fwd], fwd, 0.02);
    // 1.2 kW at ~25.8 V is ~46 A more: 46 A x 0.04 ohm = 1.9 V of sag.
    let sag = rest.voltage_v - full.voltage_v;
    assert!((1.7..2.1).contains(&sag), "sag {sag:.3} V");
    assert!((full.current_a - rest.current_a - 1200.0 / 25.0).abs() < 3.0);
    // An hour of hotel load alone: 1.5 Ah of 40.
    let mut idle = board_emulator::BatteryState::new(&m);
    for _ in 0..3600 {
        idle.step(&m, [0.0, 0.0], fwd, 1.0);
    }
    assert!(
        (idle.consumed_mah - 1500.0).abs() < 5.0,
        "{}",
        idle.consumed_mah
    );
    assert!((idle.soc - (0.5 - 1.5 / 40.0)).abs() < 1e-3);
    assert!(
        idle.voltage_v < rest.voltage_v,
        "the pack's voltage falls as it drains"
    );
}

/// Every STATUSTEXT of the vehicle so far: (t_s, text).
fn texts(v: &autopilot::vehicle::Vehicle) -> Vec<(f64, String)> {
    v.events_since(0)
        .0
        .into_iter()
        .filter_map(|e| match e.kind {
            autopilot::vehicle::EventKind::StatusText { text, .. } => Some((e.t_s, text)),
            _ => None,
        })
        .collect()
}

/// Waits (simulated time, wall backstop) until `f` holds on the vehicle; the time it did.
async fn wait_vehicle(
    s: &SitlSession,
    what: &str,
    until_s: f64,
    mut f: impl FnMut(&autopilot::vehicle::Vehicle) -> bool,
) -> f64 {
    let clock = s.emulator.clock();
    tokio::time::timeout(Duration::from_secs(90), async {
        loop {
            let now = clock.now_s();
            if s.vehicle.with(|v| f(v)) {
                return now;
            }
            assert!(now < until_s, "{what}: not by {until_s} s");
            clock.sleep_until(now + 0.05).await;
        }
    })
    .await
    .unwrap_or_else(|_| panic!("{what}: wall-clock backstop"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_switch_is_reported_and_refuses_arming_while_open() {
    let dir = tempfile::tempdir().unwrap();
    let s = start_sitl(sitl_options(dir.path(), None), None)
        .await
        .expect("session");
    wait_vehicle(&s, "pre-arm ok", 30.0, |v| v.prearm_failure().is_none()).await;
    s.emulator.set_kill_switch(false);
    let t_open = wait_vehicle(&s, "kill switch seen open", 60.0, |v| {
        v.telemetry().observation.kill_switch == Some(false)
    })
    .await;
    let (refusal, motors, said) = s
        .vehicle
        .with(|v| (v.arm(t_open, false), v.status().sensors.motors, texts(v)));
    let e = refusal.expect_err("no arming with the kill switch open");
    assert!(e.to_string().contains("PreArm: kill switch off"), "{e}");
    assert!(
        !motors,
        "SYS_STATUS motor outputs unhealthy while the switch is open"
    );
    assert!(
        said.iter().any(|(_, t)| t.starts_with("Kill switch off")),
        "{said:?}"
    );
    assert!(
        said.iter()
            .any(|(_, t)| t == "board: kill switch open: thrusters stopped"),
        "the board's own STATUSTEXT is forwarded with its prefix: {said:?}"
    );
    // Forced arming is the operator's call (ArduPilot's 21196): the board
    // still keeps the thrusters stopped, on its own.
    s.vehicle.with(|v| v.arm(t_open, true)).expect("force-arm");
    s.vehicle
        .with(|v| v.set_mode(t_open, Mode::Hold))
        .expect("HOLD");
    let clock = s.emulator.clock();
    tokio::time::timeout(Duration::from_secs(60), clock.sleep_until(t_open + 2.0))
        .await
        .unwrap();
    assert_eq!(
        s.emulator.truth().command,
        [0.0, 0.0],
        "board: switch open, neutral"
    );
    s.vehicle.with(|v| v.disarm(t_open + 2.0, false)).unwrap();
    s.emulator.set_kill_switch(true);
    let t_closed = wait_vehicle(&s, "kill switch closed again", t_open + 10.0, |v| {
        v.prearm_failure().is_none()
    })
    .await;
    s.vehicle
        .with(|v| v.arm(t_closed, false))
        .expect("arming with the switch closed");
    assert!(
        s.vehicle.with(|v| texts(v)
            .iter()
            .any(|(_, t)| t.starts_with("Kill switch on"))),
        "the switch closing is reported"
    );
    s.stop().await.expect("stopped");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn low_battery_under_way_triggers_rtl_after_the_timer() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = sitl_options(dir.path(), None);
    // A nearly empty, small pack: 7 x 3.45 V at 10 % charge; 720 As hold
    // 4 % of it per 29 As drawn, so under way it crosses 23.5 V in seconds.
    opts.cfg.sitl.battery = board_emulator::BatteryModel {
        capacity_ah: 0.2,
        initial_soc: 0.12,
        ..Default::default()
    };
    opts.cfg.params.insert("BATT_LOW_VOLT".into(), 23.5);
    opts.cfg.params.insert("BATT_LOW_TIMER".into(), 1.0);
    opts.cfg.params.insert("BATT_FS_LOW_ACT".into(), 1.0); // RTL
    // The first tick whose observation had the voltage low, on the loop's
    // own clock (a hook runs at every tick, before that tick's observation).
    let first_low = Arc::new(std::sync::Mutex::new(None::<f64>));
    let mut guided = guided_hook();
    let probe = first_low.clone();
    let hook: runtime::TickHook = Box::new(move |t, v| {
        guided(t, v);
        let tel = v.telemetry();
        let mut f = probe.lock().unwrap();
        if f.is_none() && tel.observation.battery.is_some_and(|b| b.voltage_v < 23.5) {
            *f = Some(tel.t_s);
        }
    });
    let s = start_sitl(opts, Some(hook)).await.expect("session");
    // Wait on the probe itself: the vehicle holds the low observation one
    // tick before the next hook call records it, so a poll of the vehicle
    // alone can run in between.
    let seen = first_low.clone();
    wait_vehicle(&s, "battery below BATT_LOW_VOLT", 40.0, |_| {
        seen.lock().is_ok_and(|f| f.is_some())
    })
    .await;
    let low_at = first_low
        .lock()
        .ok()
        .and_then(|f| *f)
        .expect("seen by the probe");
    assert!(
        low_at > 2.0,
        "armed and under way first (low at {low_at:.2} s)"
    );
    let rtl_at = wait_vehicle(&s, "RTL", low_at + 10.0, |v| v.mode() == Mode::Rtl).await;
    let (fs, said, bat) = s.vehicle.with(|v| {
        (
            v.failsafes(),
            texts(v),
            v.telemetry().observation.battery.unwrap(),
        )
    });
    assert!(fs.battery, "battery failsafe raised");
    let (t_fs, text) = said
        .iter()
        .find(|(_, t)| t.contains("battery low"))
        .cloned()
        .expect("the failsafe is announced");
    assert!(text.contains("RTL"), "{text}");
    // BATT_LOW_TIMER: 1 s below the threshold first, then at the next tick.
    assert!(
        t_fs - low_at >= 1.0 - 1e-9 && t_fs - low_at < 1.0 + 0.03,
        "failsafe {:.2} s after the voltage fell below",
        t_fs - low_at
    );
    assert!(rtl_at >= t_fs - 1e-9);
    assert!(bat.current_a.is_some_and(|a| a > 1.0) && bat.remaining_pct.is_some());
    s.stop().await.expect("stopped");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_board_of_another_protocol_major_is_refused_motors_neutral() {
    let dir = tempfile::tempdir().unwrap();
    let emu = board_emulator::spawn(board_emulator::EmulatorConfig {
        version: mavlink_bridge::board::BoardVersion {
            protocol: (2, 0, 0),
            ..board_emulator::emulated_board_version()
        },
        ..emulator_config(dir.path(), false, Some(10.0))
    })
    .expect("emulator");
    let (board, events) = link(dir.path());
    let origin = GeoPoint::new(HOME[0], HOME[1], 0.0);
    let vehicle = autopilot::vehicle::VehicleHandle::new(autopilot::vehicle::Vehicle::new(
        origin,
        autopilot::params::Params::default(),
        autopilot::model::VesselParams::default(),
    ));
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let cfg = PipelineConfig::default();
    let lp = tokio::spawn(runtime::run(
        LoopConfig::default(),
        cfg,
        LoopIo {
            clock: Arc::new(crate::clock::WallClock::new()),
            board: board.clone(),
            events,
            vehicle: vehicle.clone(),
            collisions: None,
            shutdown: stop_rx,
            status: None,
            hook: None,
            flight_log: None,
        },
    ));
    let clock = emu.clock();
    tokio::time::timeout(WAIT, clock.sleep_until(4.0))
        .await
        .expect("sim time");
    let (alive, prearm, said) = vehicle.with(|v| {
        (
            v.telemetry().observation.board_alive,
            v.prearm_failure(),
            texts(v),
        )
    });
    assert!(!alive, "a board of protocol 2 is never alive");
    assert_eq!(prearm.as_deref(), Some("board not responding"));
    assert!(
        said.iter()
            .any(|(_, t)| t.contains("protocol 2.0 refused") && t.contains("neutral")),
        "{said:?}"
    );
    // Every command the board got was neutral.
    assert_eq!(emu.truth().command, [0.0, 0.0]);
    let _ = stop_tx.send(true);
    let _ = lp.await;
    emu.stop();
}
