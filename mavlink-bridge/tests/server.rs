//! `GcsServer` options: the frame tap (what a .tlog records) and ticking on
//! a simulated clock (stream rates in simulated time at any speedup).

mod common;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::*;
use mavlink::dialects::common::*;
use mavlink::{Message, MessageData};
use mavlink_bridge::codec::{FrameDecoder, encode_v1, encode_v2, encode_v2_raw};
use mavlink_bridge::gcs::{Clock, Direction, FrameTap, GcsConfig, GcsServer, SleepUntil};
use tokio::sync::watch;

/// Every frame the tap saw, in order.
type Taped = Arc<Mutex<Vec<(Direction, Vec<u8>)>>>;

fn recording_tap() -> (FrameTap, Taped) {
    let seen: Taped = Arc::default();
    let s = seen.clone();
    let tap: FrameTap = Arc::new(move |d, b| s.lock().unwrap().push((d, b.to_vec())));
    (tap, seen)
}

#[tokio::test]
async fn tap_sees_frames_received_and_sent_byte_for_byte() {
    let (tap, seen) = recording_tap();
    let config = GcsConfig {
        tap: Some(tap),
        ..GcsConfig::default()
    };
    let s = GcsServer::spawn(&["udpin:127.0.0.1:0".to_string()], vehicle(), config)
        .await
        .unwrap();
    let mut c = Client::udp(s.local_addrs()[0]).await;
    // A MAVLink 1 heartbeat and a MAVLink 2 request, sent as these bytes.
    let hb = encode_v1(7, 255, 190, &gcs_heartbeat_msg()).unwrap();
    let read = encode_v2(
        8,
        255,
        190,
        &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: 0,
            target_system: 1,
            target_component: 1,
            param_id: [0u8; 16].into(),
        }),
    );
    c.send_bytes(&hb).await;
    c.send_bytes(&read).await;
    let reply = c
        .wait_for("PARAM_VALUE", |f| (f.message_id == 22).then(|| f.clone()))
        .await;
    let seen = seen.lock().unwrap().clone();

    let received: Vec<&Vec<u8>> = seen
        .iter()
        .filter(|(d, _)| *d == Direction::Received)
        .map(|(_, b)| b)
        .collect();
    assert_eq!(
        received,
        vec![&hb, &read],
        "received frames are tapped as sent on the wire (MAVLink 1 stays 1)"
    );

    let sent: Vec<&Vec<u8>> = seen
        .iter()
        .filter(|(d, _)| *d == Direction::Sent)
        .map(|(_, b)| b)
        .collect();
    let mut dec = FrameDecoder::new();
    for b in &sent {
        dec.push(b);
    }
    let mut ids = Vec::new();
    while let Some(f) = dec.next_frame() {
        assert_eq!((f.system_id, f.component_id), (1, 1), "sent as 1/1");
        ids.push(f.message_id);
    }
    assert_eq!(
        ids.len(),
        sent.len(),
        "every tapped frame is one whole frame"
    );
    assert_eq!(dec.stats.errors(), 0, "{:?}", dec.stats);
    assert!(ids.contains(&0), "the HEARTBEAT is tapped: {ids:?}");
    // The PARAM_VALUE the client got is byte for byte a tapped frame.
    let on_wire = encode_v2_raw(
        reply.sequence,
        reply.system_id,
        reply.component_id,
        reply.message_id,
        MavMessage::extra_crc(reply.message_id),
        &reply.payload,
    );
    assert!(
        sent.contains(&&on_wire),
        "PARAM_VALUE as received is among the {} tapped frames",
        sent.len()
    );
}

/// Simulated time in µs, advanced by the test.
#[derive(Clone)]
struct SimTime(Arc<watch::Sender<u64>>);

impl SimTime {
    fn new() -> Self {
        Self(Arc::new(watch::Sender::new(0)))
    }
    fn now_s(&self) -> f64 {
        *self.0.borrow() as f64 * 1e-6
    }
    fn advance_us(&self, dt_us: u64) {
        self.0.send_modify(|t| *t += dt_us);
    }
    fn clock(&self) -> Clock {
        let s = self.clone();
        Arc::new(move || s.now_s())
    }
    fn sleep_until(&self) -> SleepUntil {
        let tx = self.0.clone();
        Arc::new(move |t_s| {
            let target_us = (t_s.max(0.0) * 1e6).round() as u64;
            let mut rx = tx.subscribe();
            Box::pin(async move {
                let _ = rx.wait_for(|&t| t >= target_us).await;
            })
        })
    }
}

/// Runs a server whose clock is simulated time advancing `speedup` times
/// faster than tokio time (1 ms of tokio time per step) and returns the
/// ATTITUDE rate (default 10 Hz stream) in simulated time, measured over
/// simulated seconds 1 to 11. `session_ticks`: tick on the simulated clock
/// (`sleep_until`), else on tokio time.
async fn attitude_rate_hz(speedup: u64, session_ticks: bool) -> f64 {
    let sim = SimTime::new();
    let stamps = Arc::new(Mutex::new(Vec::<f64>::new()));
    let tap: FrameTap = {
        let (sim, stamps) = (sim.clone(), stamps.clone());
        Arc::new(move |d, b| {
            let id = u32::from_le_bytes([b[7], b[8], b[9], 0]);
            if d == Direction::Sent && b[0] == 0xFD && id == ATTITUDE_DATA::ID {
                stamps.lock().unwrap().push(sim.now_s());
            }
        })
    };
    let config = GcsConfig {
        clock: Some(sim.clock()),
        sleep_until: session_ticks.then(|| sim.sleep_until()),
        tap: Some(tap),
        ..GcsConfig::default()
    };
    // Streams go to peers only: a udpout target is one from the start (and
    // never expires); nobody reads it.
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let target = format!("udpout:{}", gcs.local_addr().unwrap());
    let _s = GcsServer::spawn(&[target], vehicle(), config)
        .await
        .unwrap();
    let step_us = speedup * 1000;
    while sim.now_s() < 11.0 {
        tokio::time::sleep(Duration::from_millis(1)).await;
        sim.advance_us(step_us);
    }
    let n = stamps
        .lock()
        .unwrap()
        .iter()
        .filter(|&&t| (1.0..11.0).contains(&t))
        .count();
    n as f64 / 10.0
}

/// 10 Hz over 10 s is 100 messages; one may fall either side of each end
/// of the window: 99..=101.
fn assert_ten_hz(rate_hz: f64, speedup: u64) {
    assert!(
        (9.9..=10.1).contains(&rate_hz),
        "ATTITUDE at {rate_hz} Hz of simulated time at {speedup}x, want 10 Hz"
    );
}

#[tokio::test(start_paused = true)]
async fn stream_rate_holds_in_simulated_time_at_1x() {
    assert_ten_hz(attitude_rate_hz(1, true).await, 1);
}

#[tokio::test(start_paused = true)]
async fn stream_rate_holds_in_simulated_time_at_20x() {
    assert_ten_hz(attitude_rate_hz(20, true).await, 20);
}

#[tokio::test(start_paused = true)]
async fn stream_rate_holds_in_simulated_time_at_100x() {
    // 100 ms of simulated time per step: one tick per step, each one due.
    assert_ten_hz(attitude_rate_hz(100, true).await, 100);
}

#[tokio::test(start_paused = true)]
async fn tokio_ticks_cap_streams_at_100_over_speedup_hz() {
    // Without sleep_until the 10 ms tokio tick is 200 ms of simulated time
    // at 20x: at most 5 Hz, which is why compositions pass sleep_until.
    let rate_hz = attitude_rate_hz(20, false).await;
    assert!(
        rate_hz <= 100.0 / 20.0 + 0.1,
        "ATTITUDE at {rate_hz} Hz with tokio ticks at 20x, cap 5 Hz"
    );
}
