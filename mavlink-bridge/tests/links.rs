//! Per-link state over real sockets, as pymavlink-like clients see it: stream
//! rates and TX sequences per link, UDP peers that expire, the GCS link
//! count, and the system id SYSID_THISMAV.

// MAVProxy still sends REQUEST_DATA_STREAM: it must keep working.
#![allow(deprecated)]

mod common;

use std::time::Duration;

use common::*;
use mavlink::MessageData;
use mavlink::dialects::common::*;
use mavlink_bridge::codec::RawFrame;

fn pname(s: &str) -> mavlink::types::CharArray<16> {
    let mut b = [0u8; 16];
    b[..s.len()].copy_from_slice(s.as_bytes());
    b.into()
}

/// The next `n` frames a client receives (panics when the server goes quiet).
async fn frames(c: &mut Client, n: usize) -> Vec<RawFrame> {
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        out.push(c.next_frame().await.expect("the server keeps streaming"));
    }
    out
}

fn count_id(fs: &[RawFrame], id: u32) -> usize {
    fs.iter().filter(|f| f.message_id == id).count()
}

/// Every frame's sequence is the previous one's + 1 (mod 256).
fn assert_gapless(fs: &[RawFrame], who: &str) {
    for w in fs.windows(2) {
        assert_eq!(
            w[1].sequence,
            w[0].sequence.wrapping_add(1),
            "{who}: sequence jumps from {} to {} (message {} then {})",
            w[0].sequence,
            w[1].sequence,
            w[0].message_id,
            w[1].message_id
        );
    }
}

#[tokio::test]
async fn stream_rates_and_tx_sequence_are_per_link() {
    let s = server(&["tcpin:127.0.0.1:0"], vehicle()).await;
    let addr = s.local_addrs()[0];
    let mut a = Client::tcp(addr).await;
    let mut b = Client::tcp(addr).await;
    a.gcs_heartbeat().await;
    b.gcs_heartbeat().await;
    // A: ATTITUDE off (SET_MESSAGE_INTERVAL -1, as MAVSDK/QGC do).
    let r = a
        .command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [ATTITUDE_DATA::ID as f32, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(r, 0, "SET_MESSAGE_INTERVAL accepted");
    // B: the EXTRA2 group (VFR_HUD) off (REQUEST_DATA_STREAM, as MAVProxy).
    b.send(&MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
        req_message_rate: 0,
        target_system: 1,
        target_component: 1,
        req_stream_id: MavDataStream::MAV_DATA_STREAM_EXTRA2,
        start_stop: 0,
    }))
    .await;
    // Frames already queued before the change: skip a little.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _ = frames(&mut a, 1).await;
    let _ = frames(&mut b, 1).await;
    a.dec = mavlink_bridge::codec::FrameDecoder::new();
    b.dec = mavlink_bridge::codec::FrameDecoder::new();
    // ~2 s of streams on each link (about 60 frames a second).
    let fa = frames(&mut a, 120).await;
    let fb = frames(&mut b, 120).await;
    assert_eq!(
        count_id(&fa, ATTITUDE_DATA::ID),
        0,
        "A switched ATTITUDE off"
    );
    assert!(
        count_id(&fa, VFR_HUD_DATA::ID) >= 2,
        "A still gets VFR_HUD (B's request is B's): {}",
        count_id(&fa, VFR_HUD_DATA::ID)
    );
    assert_eq!(count_id(&fb, VFR_HUD_DATA::ID), 0, "B stopped VFR_HUD");
    assert!(
        count_id(&fb, ATTITUDE_DATA::ID) >= 10,
        "B still gets ATTITUDE at 10 Hz (A's interval is A's): {}",
        count_id(&fb, ATTITUDE_DATA::ID)
    );
    // Each link counts its own frames: no gaps for frames sent to the other.
    assert_gapless(&fa, "client A");
    assert_gapless(&fb, "client B");
}

#[tokio::test(start_paused = true)]
async fn silent_udp_peer_expires_and_gcs_links_counts_the_live_ones() {
    let s = server(&["udpin:127.0.0.1:0"], vehicle()).await;
    let addr = s.local_addrs()[0];
    let mut a = Client::udp(addr).await;
    let mut b = Client::udp(addr).await;
    a.gcs_heartbeat().await;
    b.gcs_heartbeat().await;
    // Both answered: both are peers and ground-station links.
    let _ = frames(&mut a, 1).await;
    let _ = frames(&mut b, 1).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(s.peers(), 2);
    assert_eq!(s.gcs_links(), 2);
    // A goes silent; B keeps its 1 Hz heartbeat for 12 s (paused tokio time).
    for _ in 0..12 {
        tokio::time::sleep(Duration::from_secs(1)).await;
        b.gcs_heartbeat().await;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(s.gcs_links(), 1, "A's heartbeat is 12 s old: not a link");
    assert_eq!(s.peers(), 1, "A silent for 10 s is forgotten");
    // Nothing more goes to A: drain what it got, then it stays quiet.
    let sock = match &a.t {
        Transport::Udp(sock, _) => sock,
        Transport::Tcp(_) => unreachable!(),
    };
    let mut buf = vec![0u8; 65536];
    while sock.try_recv_from(&mut buf).is_ok() {}
    a.dec = mavlink_bridge::codec::FrameDecoder::new();
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(
        sock.try_recv_from(&mut buf).is_err(),
        "an expired peer gets no more streams"
    );
    // B still does; and A coming back is a new peer that gets streams again.
    let _ = frames(&mut b, 5).await;
    a.gcs_heartbeat().await;
    b.gcs_heartbeat().await;
    let _ = frames(&mut a, 3).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(s.peers(), 2);
    assert_eq!(s.gcs_links(), 2);
}

#[tokio::test]
async fn sysid_thismav_changes_the_system_id_at_once() {
    let v = vehicle();
    let s = server(&["tcpin:127.0.0.1:0"], v.clone()).await;
    let mut c = Client::tcp(s.local_addrs()[0]).await;
    c.gcs_heartbeat().await;
    c.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 42.0,
        target_system: 1,
        target_component: 1,
        param_id: pname("SYSID_THISMAV"),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }))
    .await;
    // Read frames by hand: the harness's waits insist on system 1.
    let deadline = tokio::time::Instant::now() + WAIT;
    let mut confirmed = None;
    while confirmed.is_none() && tokio::time::Instant::now() < deadline {
        let f = c.next_frame().await.expect("frames");
        if let Ok(MavMessage::PARAM_VALUE(p)) = f.parse()
            && p.param_id.to_str().ok() == Some("SYSID_THISMAV")
        {
            confirmed = Some((f.system_id, p.param_value));
        }
    }
    assert_eq!(
        confirmed,
        Some((42, 42.0)),
        "PARAM_VALUE confirms 42, already sent as system 42"
    );
    assert_eq!(v.lock().params().sysid_thismav, 42);
    // Every frame from now on is from system 42, the heartbeat included.
    let fs = frames(&mut c, 60).await;
    assert!(fs.iter().all(|f| f.system_id == 42), "all frames from 42");
    assert!(count_id(&fs, HEARTBEAT_DATA::ID) >= 1);
    // A command for system 1 is no longer ours: ignored (no ACK); for 42 it is.
    let cmd = |target_system| {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: AUTOPILOT_VERSION_DATA::ID as f32,
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            target_system,
            target_component: 1,
            ..Default::default()
        })
    };
    c.send(&cmd(1)).await;
    c.send(&cmd(42)).await;
    let mut acks = Vec::new();
    let mut versions = 0;
    for f in frames(&mut c, 80).await {
        if f.message_id == COMMAND_ACK_DATA::ID {
            acks.push(f.system_id);
        }
        if f.message_id == AUTOPILOT_VERSION_DATA::ID {
            versions += 1;
        }
    }
    assert_eq!(acks, vec![42], "one ACK: for the command to system 42");
    assert_eq!(versions, 1);
    // Out of range (ArduPilot's 1..255): refused, the id stays.
    c.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 0.0,
        target_system: 42,
        target_component: 1,
        param_id: pname("SYSID_THISMAV"),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }))
    .await;
    let _ = frames(&mut c, 30).await;
    assert_eq!(v.lock().params().sysid_thismav, 42, "0 is out of 1..255");
}
