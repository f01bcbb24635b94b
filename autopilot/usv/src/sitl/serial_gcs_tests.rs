//! Ground-station sessions over a serial port (`--gcs serial:PATH:BAUD`):
//! a pty pair stands for the telemetry radio. The test holds the master
//! side (the ground station's end); the autopilot opens the slave through
//! the same tokio-serial path it takes on a SiK/RFD900 radio. Every bound is
//! in simulated time (the vehicle's `time_boot_ms`, the emulator's clock);
//! every wait has a wall-clock backstop only.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::*;
use mavlink_bridge::codec::{FrameDecoder, RawFrame, encode_v2};
use tokio::net::UdpSocket;

use super::*;
use crate::board_emulator::PtyLink;

/// Wall-clock backstop of every wait.
const WAIT: Duration = Duration::from_secs(30);
/// The ground station's ids (MAVProxy's and QGroundControl's).
const GCS: (u8, u8) = (255, 190);
/// A SiK radio's own ids ('3' and 'D'): it sends RADIO_STATUS as 51/68.
const RADIO: (u8, u8) = (51, 68);
/// The baud rate of a SiK radio's serial side.
const BAUD: u32 = 57_600;

/// The ground station's end of the radio link.
struct RadioGcs {
    pty: Arc<PtyLink>,
    dec: FrameDecoder,
    buf: Vec<u8>,
    seq: u8,
}

impl RadioGcs {
    /// Plugs a new pty in at `path`.
    fn plug(path: &Path) -> Self {
        Self {
            pty: Arc::new(PtyLink::open(path).expect("pty")),
            dec: FrameDecoder::new(),
            buf: vec![0; 4096],
            seq: 0,
        }
    }

    async fn send_as(&mut self, (sys, comp): (u8, u8), msg: &MavMessage) {
        let b = encode_v2(self.seq, sys, comp, msg);
        self.seq = self.seq.wrapping_add(1);
        self.pty.write_all(&b).await.expect("pty write");
    }

    async fn send(&mut self, msg: &MavMessage) {
        self.send_as(GCS, msg).await;
    }

    /// The next frame from the vehicle.
    async fn next(&mut self) -> (RawFrame, MavMessage) {
        tokio::time::timeout(WAIT, async {
            loop {
                while let Some(f) = self.dec.next_frame() {
                    if let Ok(m) = f.parse() {
                        return (f, m);
                    }
                }
                let n = self.pty.read(&mut self.buf).await.expect("pty read");
                self.dec.push(&self.buf[..n]);
            }
        })
        .await
        .expect("a frame from the vehicle over the radio link")
    }

    /// The next message matching `f`.
    async fn wait_for(&mut self, what: &str, mut f: impl FnMut(&MavMessage) -> bool) -> MavMessage {
        let deadline = tokio::time::Instant::now() + WAIT;
        loop {
            assert!(
                tokio::time::Instant::now() < deadline,
                "no {what} over the radio link"
            );
            let (_, m) = self.next().await;
            if f(&m) {
                return m;
            }
        }
    }

    /// COMMAND_LONG arm (true) or disarm; the COMMAND_ACK's result.
    async fn arm(&mut self, arm: bool) -> MavResult {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            confirmation: 0,
            param1: if arm { 1.0 } else { 0.0 },
            ..Default::default()
        }))
        .await;
        let ack = self
            .wait_for("COMMAND_ACK", |m| {
                matches!(m, MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            })
            .await;
        let MavMessage::COMMAND_ACK(a) = ack else {
            unreachable!()
        };
        a.result
    }
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn radio_status(txbuf: u8) -> MavMessage {
    MavMessage::RADIO_STATUS(RADIO_STATUS_DATA {
        rssi: 180,
        remrssi: 170,
        txbuf,
        noise: 40,
        remnoise: 45,
        rxerrors: 0,
        fixed: 0,
    })
}

/// A session whose ground-station links are `gcs` (no REST, no signing key).
fn options(dir: &Path, gcs: Vec<String>, params: &[(&str, f32)]) -> SitlOptions {
    let mut cfg = UsvConfig::default();
    for (k, v) in params {
        cfg.params.insert((*k).into(), *v);
    }
    SitlOptions {
        cfg,
        speedup: None,
        seed: 11,
        home: DEFAULT_HOME,
        map: None,
        gcs,
        http: None,
        run_dir: dir.to_path_buf(),
        param_path: dir.join("params.parm"),
        signing: None,
        params_file: None,
    }
}

fn serial(path: &Path) -> String {
    format!("serial:{}:{BAUD}", path.display())
}

/// Waits until the emulator's simulated clock reads `t_s`.
async fn sim_until(s: &SitlSession, t_s: f64) {
    tokio::time::timeout(WAIT, s.emulator.clock().sleep_until(t_s))
        .await
        .expect("simulated time advances");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serial_gcs_session_heartbeat_params_and_arm_disarm() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("radio.tty");
    let mut gcs = RadioGcs::plug(&port);
    let s = start_sitl(
        options(dir.path(), vec![serial(&port)], &[("FS_GCS_ENABLE", 0.0)]),
        None,
    )
    .await
    .expect("session");
    assert_eq!(
        s.gcs.local_ends(),
        &[mavlink_bridge::link::LocalEnd::Serial(
            port.display().to_string()
        )]
    );
    // The vehicle's HEARTBEAT: ArduPilot Rover on a boat, from 1/1.
    let (f, hb) = loop {
        let (f, m) = gcs.next().await;
        if matches!(m, MavMessage::HEARTBEAT(_)) {
            break (f, m);
        }
    };
    let MavMessage::HEARTBEAT(hb) = hb else {
        unreachable!()
    };
    assert_eq!((f.system_id, f.component_id), (1, 1));
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SURFACE_BOAT);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);

    // Our HEARTBEAT is heard: the link counts as a ground station.
    let watch = s.gcs.link_watch();
    assert!(watch.last_heartbeat_age_s().is_none());
    gcs.send(&gcs_heartbeat()).await;
    tokio::time::timeout(WAIT, async {
        while watch.last_heartbeat_age_s().is_none() {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
    .expect("the GCS heartbeat over the radio link reached the service");

    // The whole parameter list, every index once, as the vehicle has it.
    gcs.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }))
    .await;
    let want: Vec<(String, f32)> = s.vehicle.with(|v| {
        v.param_list()
            .into_iter()
            .map(|(n, x)| (n.to_string(), x))
            .collect()
    });
    let mut got: Vec<Option<(String, f32)>> = vec![None; want.len()];
    while got.iter().any(Option::is_none) {
        let MavMessage::PARAM_VALUE(p) = gcs
            .wait_for("PARAM_VALUE", |m| matches!(m, MavMessage::PARAM_VALUE(_)))
            .await
        else {
            unreachable!()
        };
        assert_eq!(usize::from(p.param_count), want.len());
        let raw: &[u8] = &p.param_id[..];
        let end = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
        let name = String::from_utf8_lossy(&raw[..end]).into_owned();
        got[usize::from(p.param_index)] = Some((name, p.param_value));
    }
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        let (name, value) = g.as_ref().unwrap();
        assert_eq!(name, &w.0, "index {i}");
        // Parameters do not move by themselves; FS_GCS_ENABLE is as configured.
        assert_eq!(*value, w.1, "{name}");
    }
    assert!(want.iter().any(|(n, v)| n == "FS_GCS_ENABLE" && *v == 0.0));

    // Arm once the estimate has settled (as a GCS user would), then disarm.
    sim_until(&s, 3.0).await;
    assert_eq!(gcs.arm(true).await, MavResult::MAV_RESULT_ACCEPTED);
    assert!(s.vehicle.with(|v| v.armed()));
    assert_eq!(gcs.arm(false).await, MavResult::MAV_RESULT_ACCEPTED);
    assert!(!s.vehicle.with(|v| v.armed()));
    s.stop().await.expect("stopped");
}

/// `time_boot_ms` of the vehicle's ATTITUDE messages, s, as they come.
fn attitude_time(m: &MavMessage) -> Option<f64> {
    match m {
        MavMessage::ATTITUDE(a) => Some(f64::from(a.time_boot_ms) * 1e-3),
        _ => None,
    }
}

/// `time_boot_ms` of the next ATTITUDE on the radio link, s.
async fn next_attitude(gcs: &mut RadioGcs) -> f64 {
    let m = gcs
        .wait_for("ATTITUDE", |m| attitude_time(m).is_some())
        .await;
    attitude_time(&m).expect("an ATTITUDE")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn radio_status_slows_the_serial_link_and_not_a_udp_link() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("radio.tty");
    let mut gcs = RadioGcs::plug(&port);
    // A second ground station on UDP in the same session.
    let udp = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let udp_ep = format!("udpout:{}", udp.local_addr().unwrap());
    // Every ATTITUDE the UDP link carries, with its time_boot_ms.
    let (udp_tx, mut udp_rx) = tokio::sync::mpsc::unbounded_channel::<f64>();
    let udp_task = tokio::spawn(async move {
        let mut dec = FrameDecoder::new();
        let mut buf = vec![0u8; 65_536];
        while let Ok(n) = udp.recv(&mut buf).await {
            dec.push(&buf[..n]);
            while let Some(f) = dec.next_frame() {
                if let Some(t) = f.parse().ok().as_ref().and_then(attitude_time)
                    && udp_tx.send(t).is_err()
                {
                    return;
                }
            }
            dec.end_of_datagram();
        }
    });
    let mut opts = options(
        dir.path(),
        vec![serial(&port), udp_ep],
        &[("FS_GCS_ENABLE", 0.0)],
    );
    // Paced slowly, so the service's ticks lag simulated time by little
    // even on a busy machine.
    opts.speedup = Some(2.0);
    let s = start_sitl(opts, None).await.expect("session");

    // Before: ATTITUDE at its default 10 Hz on the radio link. Means over
    // several gaps: a stream keeps its phase, so a message sent one service
    // tick late makes one gap longer and the next shorter.
    let t0 = next_attitude(&mut gcs).await;
    let mut t = t0;
    for _ in 0..10 {
        t = next_attitude(&mut gcs).await;
    }
    // Each message is late by at most the service's lag behind simulated
    // time; the bounds leave 100 ms of difference over the ten gaps.
    let mean = (t - t0) / 10.0;
    assert!(
        (0.09..=0.11).contains(&mean),
        "10 Hz before: mean gap {mean:.4} s"
    );

    // The radio's buffer is nearly full: ten reports of 10 % free add 60 ms
    // each (ArduPilot's step below 20 %), 0.6 s on every stream but the
    // heartbeat. A PARAM_REQUEST_READ after them marks when all ten were
    // handled (frames of one link are handled in order).
    for _ in 0..10 {
        gcs.send_as(RADIO, &radio_status(10)).await;
    }
    gcs.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        target_system: 1,
        target_component: 1,
        param_index: 0,
        param_id: [0u8; 16].into(),
    }))
    .await;
    gcs.wait_for(
        "the marker's PARAM_VALUE",
        |m| matches!(m, MavMessage::PARAM_VALUE(p) if p.param_index == 0),
    )
    .await;
    // The first ATTITUDE after the marker may have been scheduled with the
    // old interval; every later one comes 0.1 + 0.6 s after the previous.
    let t_from = next_attitude(&mut gcs).await;
    let mut t_to = t_from;
    for _ in 0..3 {
        t_to = next_attitude(&mut gcs).await;
    }
    let mean = (t_to - t_from) / 3.0;
    assert!(
        (0.65..=0.75).contains(&mean),
        "radio link slowed by 0.6 s: mean gap {mean:.4} s"
    );

    // The UDP link over the same stretch of simulated time: still 10 Hz.
    let mut udp_times = Vec::new();
    tokio::time::timeout(WAIT, async {
        while let Some(t) = udp_rx.recv().await {
            if t > t_to {
                break;
            }
            if t >= t_from {
                udp_times.push(t);
            }
        }
    })
    .await
    .expect("the UDP link keeps streaming");
    let span = t_to - t_from;
    let mean = span / (udp_times.len() as f64 - 1.0);
    assert!(
        (0.09..=0.11).contains(&mean),
        "UDP link not slowed: {} ATTITUDE in {span:.2} s, mean gap {mean:.4} s",
        udp_times.len()
    );
    udp_task.abort();
    s.stop().await.expect("stopped");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serial_gcs_port_closed_mid_run_is_survived_and_reopened() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("radio.tty");
    let mut gcs = RadioGcs::plug(&port);
    let fs_timeout: f32 = 10.0;
    let mut opts = options(
        dir.path(),
        vec![serial(&port)],
        &[
            ("FS_GCS_ENABLE", 1.0),
            ("FS_TIMEOUT", fs_timeout),
            ("FS_ACTION", 2.0),
        ],
    );
    // Paced, so the test's heartbeats (every 0.5 s of simulated time)
    // would have to stall 2 wall seconds to fall FS_TIMEOUT behind.
    opts.speedup = Some(5.0);
    let s = start_sitl(opts, None).await.expect("session");
    let clock = s.emulator.clock();
    gcs.wait_for("HEARTBEAT", |m| matches!(m, MavMessage::HEARTBEAT(_)))
        .await;
    // Heartbeats from the ground station, 2 Hz of simulated time.
    let pty = gcs.pty.clone();
    let hb_clock = clock.clone();
    let heartbeats = tokio::spawn(async move {
        let mut seq = 0u8;
        loop {
            let b = encode_v2(seq, GCS.0, GCS.1, &gcs_heartbeat());
            seq = seq.wrapping_add(1);
            let _ = pty.write_all(&b).await;
            let now = hb_clock.now_s();
            hb_clock.sleep_until(now + 0.5).await;
        }
    });
    sim_until(&s, 3.0).await;
    assert_eq!(gcs.arm(true).await, MavResult::MAV_RESULT_ACCEPTED);
    assert!(!s.vehicle.with(|v| v.failsafes().gcs));
    assert_eq!(
        s.vehicle.with(|v| v.mode()),
        autopilot::vehicle::Mode::Manual
    );

    // Unplug the radio: the pty and its symlink vanish.
    heartbeats.abort();
    let _ = heartbeats.await;
    drop(gcs);
    assert!(!port.exists(), "the device node vanished");
    let t_unplug = clock.now_s();
    // The lost ground station is a GCS failsafe as for any link: Hold.
    let t_fs = tokio::time::timeout(WAIT, async {
        loop {
            if s.vehicle.with(|v| v.failsafes().gcs) {
                return clock.now_s();
            }
            let now = clock.now_s();
            clock.sleep_until(now + 0.05).await;
        }
    })
    .await
    .expect("GCS failsafe after the radio vanished");
    assert!(
        t_fs - t_unplug <= f64::from(fs_timeout) + 0.6,
        "failsafe {:.2} s after unplugging (FS_TIMEOUT {fs_timeout} s, heartbeats every 0.5 s)",
        t_fs - t_unplug
    );
    assert_eq!(s.vehicle.with(|v| v.mode()), autopilot::vehicle::Mode::Hold);
    // The vehicle keeps running without the radio.
    sim_until(&s, t_fs + 1.0).await;
    assert!(s.vehicle.with(|v| v.armed()), "still armed, holding");

    // Plug it back in at the same path: the link reopens by itself and the
    // vehicle's first HEARTBEAT goes out at once on the new port.
    let mut gcs = RadioGcs::plug(&port);
    gcs.wait_for("HEARTBEAT on the reopened port", |m| {
        matches!(m, MavMessage::HEARTBEAT(_))
    })
    .await;
    gcs.send(&gcs_heartbeat()).await;
    let watch = s.gcs.link_watch();
    tokio::time::timeout(WAIT, async {
        while watch.gcs_links() == 0 {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
    .expect("the reopened radio link counts as a ground station again");
    assert_eq!(gcs.arm(false).await, MavResult::MAV_RESULT_ACCEPTED);
    let report = s.stop().await.expect("stopped");
    assert_eq!(report.barrier_misses, 0, "lockstep never timed out");
}
