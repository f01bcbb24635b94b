//! The protocol state machine driven directly with simulated time: mission
//! upload timeouts and retries, stream rates, GCS failsafe from heartbeats.

use autopilot::vehicle::MissionType;
use mavlink::dialects::common::*;
use mavlink::{MavlinkVersion, MessageData};
use mavlink_bridge::codec::RawFrame;
use mavlink_bridge::gcs::{Dest, Out, Payload, Service, ServiceConfig};

mod common;
use common::*;

const PEER: u64 = 7;

fn frame(msg: &MavMessage) -> RawFrame {
    let mut payload = [0u8; 255];
    let n = mavlink::Message::ser(msg, MavlinkVersion::V2, &mut payload);
    RawFrame {
        version: MavlinkVersion::V2,
        system_id: 255,
        component_id: 190,
        sequence: 0,
        message_id: mavlink::Message::message_id(msg),
        payload: payload[..n].to_vec(),
        signature: None,
    }
}

fn msgs(out: &[Out]) -> Vec<MavMessage> {
    out.iter().filter_map(|o| o.msg().cloned()).collect()
}

fn count(n: u16) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: n,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    })
}

fn item(seq: u16) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(mission_item(
        seq,
        470_000_000 + 100 * i32::from(seq),
        80_000_000,
        MavCmd::MAV_CMD_NAV_WAYPOINT,
    ))
}

fn requests(out: &[Out]) -> Vec<u16> {
    msgs(out)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
            _ => None,
        })
        .collect()
}

fn acks(out: &[Out]) -> Vec<MavMissionResult> {
    msgs(out)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        })
        .collect()
}

#[test]
fn interrupted_upload_is_retried_then_cancelled_and_old_mission_kept() {
    let v = vehicle();
    let cfg = ServiceConfig::default();
    let mut s = Service::new(v.clone(), cfg.clone(), 0.0);
    // An accepted 2-item mission first.
    let mut out = s.handle_frame(0.0, PEER, &frame(&count(2)));
    out.extend(s.handle_frame(0.1, PEER, &frame(&item(0))));
    out.extend(s.handle_frame(0.2, PEER, &frame(&item(1))));
    assert_eq!(acks(&out), vec![MavMissionResult::MAV_MISSION_ACCEPTED]);
    let before = v.lock().mission(MissionType::Mission).to_vec();

    // A 3-item upload that stops after item 0.
    let out = s.handle_frame(10.0, PEER, &frame(&count(3)));
    assert_eq!(requests(&out), vec![0]);
    let out = s.handle_frame(10.1, PEER, &frame(&item(0)));
    assert_eq!(requests(&out), vec![1]);
    // Simulated time: a tick every 10 ms for 20 s.
    let mut rerequests = Vec::new();
    let mut cancel_t = None;
    let mut t = 10.1;
    while t < 30.0 {
        t += 0.01;
        let out = s.tick(t);
        rerequests.extend(requests(&out).into_iter().map(|q| (q, t)));
        if acks(&out).contains(&MavMissionResult::MAV_MISSION_OPERATION_CANCELLED) {
            cancel_t = Some(t);
            break;
        }
    }
    assert_eq!(
        rerequests.len() as u32,
        cfg.mission_retries,
        "{rerequests:?}"
    );
    assert!(
        rerequests.iter().all(|(q, _)| *q == 1),
        "re-requests ask for the missing item 1"
    );
    // First re-request after one timeout, then one per timeout.
    let first = rerequests[0].1 - 10.1;
    assert!(
        (first - cfg.mission_item_timeout_s).abs() < 0.02,
        "first retry after {first} s"
    );
    let cancel = cancel_t.expect("upload cancelled") - 10.1;
    let expect = cfg.mission_item_timeout_s * f64::from(cfg.mission_retries + 1);
    assert!(
        (cancel - expect).abs() < 0.05,
        "cancelled after {cancel} s, expected {expect} s"
    );
    assert_eq!(
        v.lock().mission(MissionType::Mission),
        &before[..],
        "old mission untouched"
    );
}

#[test]
fn duplicate_item_re_requests_the_expected_one() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    s.handle_frame(0.0, PEER, &frame(&count(3)));
    s.handle_frame(0.1, PEER, &frame(&item(0)));
    let out = s.handle_frame(0.2, PEER, &frame(&item(0)));
    assert_eq!(requests(&out), vec![1]);
    let out = s.handle_frame(0.3, PEER, &frame(&item(2)));
    assert_eq!(requests(&out), vec![1]);
}

#[test]
fn stray_item_without_upload_is_nacked() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    let out = s.handle_frame(0.0, PEER, &frame(&item(0)));
    assert_eq!(acks(&out), vec![MavMissionResult::MAV_MISSION_ERROR]);
}

#[test]
fn too_many_items_is_no_space() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    let out = s.handle_frame(0.0, PEER, &frame(&count(60_000)));
    assert_eq!(acks(&out), vec![MavMissionResult::MAV_MISSION_NO_SPACE]);
}

#[test]
fn heartbeat_is_1_hz_in_simulated_time() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    s.peer_connected(0.0, PEER);
    let mut n = 0;
    let mut t = 0.0;
    for _ in 0..1000 {
        t += 0.01;
        n += msgs(&s.tick(t))
            .iter()
            .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
            .count();
    }
    // 10 s of ticks: 10 heartbeats (the first at t = 0+).
    assert!((10..=11).contains(&n), "{n} heartbeats in 10 s");
}

#[test]
fn set_message_interval_changes_rate_and_minus_one_stops() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    let set = |id: f32, us: f32| {
        frame(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: id,
            param2: us,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }))
    };
    s.handle_frame(0.0, PEER, &set(33.0, 50_000.0)); // GLOBAL_POSITION_INT at 20 Hz
    let mut n = 0;
    let mut t = 0.0;
    for _ in 0..200 {
        t += 0.01;
        n += msgs(&s.tick(t))
            .iter()
            .filter(|m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)))
            .count();
    }
    assert!(
        (39..=41).contains(&n),
        "{n} GLOBAL_POSITION_INT in 2 s at 20 Hz"
    );
    s.handle_frame(t, PEER, &set(33.0, -1.0));
    let mut n = 0;
    for _ in 0..200 {
        t += 0.01;
        n += msgs(&s.tick(t))
            .iter()
            .filter(|m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)))
            .count();
    }
    assert_eq!(n, 0, "disabled stream stays silent");
}

#[test]
fn gcs_heartbeat_loss_triggers_failsafe_statustext() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    let hb = frame(&gcs_heartbeat_msg());
    s.handle_frame(0.0, PEER, &hb);
    v.lock().arm(0.0, false).unwrap();
    let timeout = f64::from(v.lock().param_get("FS_TIMEOUT").unwrap());
    // The loop keeps observing; the GCS goes silent.
    let mut texts = Vec::new();
    let mut t = 0.0;
    while t < timeout + 1.0 {
        t += 0.02;
        v.lock().observe(t, &healthy(0.0, 0.0));
        for m in msgs(&s.tick(t)) {
            if let MavMessage::STATUSTEXT(st) = m {
                texts.push((
                    t,
                    String::from_utf8_lossy(&st.text[..])
                        .trim_end_matches('\0')
                        .to_string(),
                ));
            }
        }
    }
    let fs = texts
        .iter()
        .find(|(_, x)| x.contains("GCS"))
        .expect("GCS failsafe announced");
    assert!(
        fs.0 > timeout && fs.0 < timeout + 0.1,
        "announced at {} s, timeout {timeout} s",
        fs.0
    );
    assert!(v.lock().failsafes().gcs);
    let mut statuses = Vec::new();
    for _ in 0..150 {
        t += 0.01;
        statuses.extend(msgs(&s.tick(t)).into_iter().filter_map(|m| match m {
            MavMessage::HEARTBEAT(h) => Some(h.system_status),
            _ => None,
        }));
    }
    assert!(!statuses.is_empty(), "a heartbeat within 1.5 s");
    assert!(
        statuses.iter().all(|s| *s == MavState::MAV_STATE_CRITICAL),
        "{statuses:?}"
    );
    assert!(s.stats().gcs_heartbeats >= 1);
}

/// ATTITUDE messages sent to `peer` in `out`.
fn attitudes_to(out: &[Out], peer: u64) -> usize {
    out.iter()
        .filter(|o| o.dest == Dest::Peer(peer))
        .filter(|o| matches!(o.msg(), Some(MavMessage::ATTITUDE(_))))
        .count()
}

fn radio_status(txbuf: u8) -> RawFrame {
    let mut f = frame(&MavMessage::RADIO_STATUS(RADIO_STATUS_DATA {
        rxerrors: 0,
        fixed: 0,
        rssi: 200,
        remrssi: 190,
        txbuf,
        noise: 40,
        remnoise: 42,
    }));
    // A SiK radio speaks as system 51, component 68.
    f.system_id = 51;
    f.component_id = 68;
    f
}

/// Runs `secs` of 10 ms ticks from `*t`, a RADIO_STATUS with `txbuf` on
/// `radio` once a second (as SiK firmware sends it); returns the ATTITUDE
/// count per peer over the last 10 s.
fn run_with_radio(
    s: &mut Service,
    t: &mut f64,
    secs: u32,
    txbuf: u8,
    radio: u64,
    other: u64,
) -> (usize, usize) {
    let (mut on_radio, mut on_other) = (0, 0);
    let steps = secs * 100;
    for k in 0..steps {
        *t += 0.01;
        if k % 100 == 0 {
            s.handle_frame(*t, radio, &radio_status(txbuf));
        }
        let out = s.tick(*t);
        if k >= steps.saturating_sub(1000) {
            on_radio += attitudes_to(&out, radio);
            on_other += attitudes_to(&out, other);
        }
    }
    (on_radio, on_other)
}

#[test]
fn radio_status_throttles_only_its_own_link_as_ardupilot() {
    const RADIO: u64 = 1;
    const WIFI: u64 = 2;
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    s.peer_connected(0.0, RADIO);
    s.peer_connected(0.0, WIFI);
    let mut t = 0.0;
    // A full radio buffer (txbuf 10 % < 20 %): +60 ms a second while under
    // 2 s, so the slowdown stops at 2.04 s after 34 reports.
    let (radio_n, wifi_n) = run_with_radio(&mut s, &mut t, 60, 10, RADIO, WIFI);
    let slow = s.stream_slowdown_s(RADIO).unwrap();
    assert!((slow - 2.04).abs() < 1e-9, "slowdown {slow} s, want 2.04 s");
    assert_eq!(
        s.stream_slowdown_s(WIFI),
        Some(0.0),
        "the other link is not slowed"
    );
    // ATTITUDE's 0.1 s interval becomes 2.14 s: 4 or 5 in 10 s; the other
    // link keeps 10 Hz (99..=101 in 10 s).
    assert!(
        (4..=5).contains(&radio_n),
        "{radio_n} ATTITUDE on the radio in 10 s"
    );
    assert!(
        (99..=101).contains(&wifi_n),
        "{wifi_n} ATTITUDE on the other link in 10 s"
    );
    // Half-full (txbuf 40 %): +20 ms per report, but no more above 2 s.
    run_with_radio(&mut s, &mut t, 5, 40, RADIO, WIFI);
    assert!((s.stream_slowdown_s(RADIO).unwrap() - 2.04).abs() < 1e-9);
    // Between 50 % and 90 %: unchanged.
    run_with_radio(&mut s, &mut t, 5, 70, RADIO, WIFI);
    assert!((s.stream_slowdown_s(RADIO).unwrap() - 2.04).abs() < 1e-9);
    // An empty buffer (txbuf 100 %): -40 ms while over 200 ms (46 reports),
    // then -20 ms down to 0 (10 more): back to full rate within 60 s.
    let (radio_n, _) = run_with_radio(&mut s, &mut t, 70, 100, RADIO, WIFI);
    assert_eq!(s.stream_slowdown_s(RADIO), Some(0.0));
    assert!(
        (99..=101).contains(&radio_n),
        "{radio_n} ATTITUDE in 10 s after the radio drained"
    );
}

#[test]
fn heartbeat_is_never_slowed_by_a_radio() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    s.peer_connected(0.0, PEER);
    let mut t = 0.0;
    let mut n = 0;
    for k in 0..6000 {
        t += 0.01;
        if k % 100 == 0 {
            s.handle_frame(t, PEER, &radio_status(0));
        }
        let out = s.tick(t);
        if k >= 5000 {
            n += msgs(&out)
                .iter()
                .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
                .count();
        }
    }
    assert!(
        (9..=11).contains(&n),
        "{n} heartbeats in 10 s on a full radio"
    );
}

#[test]
fn gcs_links_counts_peers_heard_within_the_window() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    assert_eq!(s.gcs_links(0.0), 0);
    s.handle_frame(0.0, 1, &frame(&gcs_heartbeat_msg()));
    s.handle_frame(1.0, 2, &frame(&gcs_heartbeat_msg()));
    // A RADIO_STATUS or any other message is not a ground station's heartbeat.
    s.handle_frame(1.0, 3, &radio_status(100));
    assert_eq!(s.gcs_links(1.5), 2);
    // Peer 1's heartbeat is 3.5 s old at 3.5 s: beyond the 3 s window.
    assert_eq!(s.gcs_links(3.5), 1);
    assert_eq!(s.gcs_links(4.5), 0);
    s.handle_frame(5.0, 2, &frame(&gcs_heartbeat_msg()));
    assert_eq!(s.gcs_links(5.0), 1);
    s.peer_disconnected(2);
    assert_eq!(s.gcs_links(5.0), 0, "a disconnected peer is no link");
}

#[test]
fn unsupported_request_message_is_acked_unsupported_without_statustext() {
    let mut s = Service::new(vehicle(), ServiceConfig::default(), 0.0);
    s.peer_connected(0.0, PEER);
    // COMPONENT_INFORMATION (395), COMPONENT_METADATA (397), an unknown id.
    for id in [395.0f32, 397.0, 60_000.0] {
        let out = s.handle_frame(
            0.5,
            PEER,
            &frame(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: id,
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                target_system: 1,
                target_component: 1,
                ..Default::default()
            })),
        );
        let ack: Vec<_> = out
            .iter()
            .filter_map(|o| match &o.payload {
                Payload::Raw {
                    id: 77, payload, ..
                } => Some((u16::from_le_bytes([payload[0], payload[1]]), payload[2])),
                _ => None,
            })
            .collect();
        assert_eq!(
            ack,
            vec![(512, 3)],
            "REQUEST_MESSAGE {id}: one COMMAND_ACK UNSUPPORTED"
        );
        // No STATUSTEXT now, nor queued for the next ticks.
        let mut later = out.clone();
        for k in 1..=10 {
            later.extend(s.tick(0.5 + 0.01 * f64::from(k)));
        }
        assert!(
            !msgs(&later)
                .iter()
                .any(|m| matches!(m, MavMessage::STATUSTEXT(_))),
            "REQUEST_MESSAGE {id}: no STATUSTEXT"
        );
    }
}

/// Uploads `n` waypoints (wire seqs 1..=n after home at seq 0); returns the ACK's opaque id.
fn upload(s: &mut Service, t: f64, n: u16) -> u32 {
    let mut out = s.handle_frame(t, PEER, &frame(&count(n + 1)));
    for seq in 0..=n {
        out.extend(s.handle_frame(t, PEER, &frame(&item(seq))));
    }
    let ack = msgs(&out)
        .into_iter()
        .find_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a),
            _ => None,
        })
        .expect("an ACK");
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
    ack.opaque_id
}

fn write_partial(start: i16, end: i16) -> MavMessage {
    MavMessage::MISSION_WRITE_PARTIAL_LIST(MISSION_WRITE_PARTIAL_LIST_DATA {
        start_index: start,
        end_index: end,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

#[test]
fn write_partial_list_replaces_only_its_range_and_changes_the_opaque_id() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    let id0 = upload(&mut s, 0.0, 3);
    let before = v.lock().mission(MissionType::Mission).to_vec();
    // Replace wire seq 2 (list index 1) with a waypoint elsewhere.
    let out = s.handle_frame(1.0, PEER, &frame(&write_partial(2, 2)));
    assert_eq!(requests(&out), vec![2]);
    let mut moved = mission_item(2, 471_000_000, 81_000_000, MavCmd::MAV_CMD_NAV_WAYPOINT);
    moved.seq = 2;
    let out = s.handle_frame(1.1, PEER, &frame(&MavMessage::MISSION_ITEM_INT(moved)));
    let ack = msgs(&out)
        .into_iter()
        .find_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a),
            _ => None,
        })
        .expect("ACK");
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
    let after = v.lock().mission(MissionType::Mission).to_vec();
    assert_eq!(after.len(), 3);
    assert_eq!(after[0], before[0]);
    assert_eq!(after[2], before[2]);
    assert_eq!((after[1].x, after[1].y), (471_000_000, 81_000_000));
    assert_ne!(ack.opaque_id, id0, "the mission changed: a new opaque id");
    // MISSION_COUNT carries the same id.
    let out = s.handle_frame(
        2.0,
        PEER,
        &frame(&MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        )),
    );
    let c = msgs(&out)
        .into_iter()
        .find_map(|m| match m {
            MavMessage::MISSION_COUNT(c) => Some(c),
            _ => None,
        })
        .unwrap();
    assert_eq!((c.count, c.opaque_id), (4, ack.opaque_id));
}

#[test]
fn write_partial_list_outside_the_list_is_an_error() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    upload(&mut s, 0.0, 2);
    for (a, b) in [(5, 5), (2, 1), (1, 4)] {
        let out = s.handle_frame(1.0, PEER, &frame(&write_partial(a, b)));
        assert_eq!(
            acks(&out),
            vec![MavMissionResult::MAV_MISSION_ERROR],
            "{a}..{b}"
        );
    }
}

#[test]
fn request_partial_list_sends_the_range() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    upload(&mut s, 0.0, 3);
    let out = s.handle_frame(
        1.0,
        PEER,
        &frame(&MavMessage::MISSION_REQUEST_PARTIAL_LIST(
            MISSION_REQUEST_PARTIAL_LIST_DATA {
                start_index: 2,
                end_index: 3,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        )),
    );
    let seqs: Vec<u16> = msgs(&out)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::MISSION_ITEM_INT(i) => Some(i.seq),
            _ => None,
        })
        .collect();
    assert_eq!(seqs, vec![2, 3]);
}

#[test]
fn opaque_ids_are_per_mission_type() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    let mission_id = upload(&mut s, 0.0, 2);
    // A circle fence: one item, no home.
    let mut fence = mission_item(
        0,
        470_000_000,
        80_000_000,
        MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    );
    fence.param1 = 200.0;
    fence.mission_type = MavMissionType::MAV_MISSION_TYPE_FENCE;
    let mut out = s.handle_frame(
        1.0,
        PEER,
        &frame(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 1,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
            opaque_id: 0,
        })),
    );
    out.extend(s.handle_frame(1.1, PEER, &frame(&MavMessage::MISSION_ITEM_INT(fence))));
    let ack = msgs(&out)
        .into_iter()
        .find_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a),
            _ => None,
        })
        .unwrap();
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(ack.mission_type, MavMissionType::MAV_MISSION_TYPE_FENCE);
    assert_ne!(ack.opaque_id, 0);
    assert_ne!(ack.opaque_id, mission_id);
    // The mission's id did not change with the fence upload.
    let cur = msgs(&s.tick(5.0))
        .into_iter()
        .chain(msgs(&s.tick(6.1)))
        .find_map(|m| match m {
            MavMessage::MISSION_CURRENT(c) => Some(c),
            _ => None,
        })
        .expect("MISSION_CURRENT streamed");
    assert_eq!(cur.mission_id, mission_id);
    assert_eq!(cur.fence_id, ack.opaque_id);
    assert_eq!(cur.rally_points_id, 0, "no rally points: id 0");
}

/// COMMAND_ACK results (raw payloads: command u16, result u8) in `out`.
fn command_results(out: &[Out]) -> Vec<(u16, u8)> {
    out.iter()
        .filter_map(|o| match &o.payload {
            mavlink_bridge::gcs::Payload::Raw {
                id: 77, payload, ..
            } => Some((u16::from_le_bytes([payload[0], payload[1]]), payload[2])),
            _ => None,
        })
        .collect()
}

fn command(cmd: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: cmd,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

#[test]
#[allow(deprecated)] // MISSION_SET_CURRENT: still sent by clients
fn set_mission_current_out_of_range_fails_and_still_reports_mission_current() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    upload(&mut s, 0.0, 2);
    let c = MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT;
    let out = s.handle_frame(
        1.0,
        PEER,
        &frame(&command(c, [9.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
    );
    assert_eq!(
        command_results(&out),
        vec![(c as u16, 4)],
        "MAV_RESULT_FAILED"
    );
    let cur: Vec<u16> = msgs(&out)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::MISSION_CURRENT(c) => Some(c.seq),
            _ => None,
        })
        .collect();
    assert_eq!(cur, vec![1], "unchanged current item reported");
    // Seq 2 accepted, reported; param1 -1 with reset keeps it.
    let out = s.handle_frame(
        1.1,
        PEER,
        &frame(&command(c, [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
    );
    assert_eq!(command_results(&out), vec![(c as u16, 0)]);
    let out = s.handle_frame(
        1.2,
        PEER,
        &frame(&command(c, [-1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
    );
    assert_eq!(command_results(&out), vec![(c as u16, 0)]);
    assert_eq!(
        v.lock().mission_progress().current_seq,
        1,
        "item 1 = wire seq 2"
    );
    // MISSION_SET_CURRENT out of range: MISSION_CURRENT all the same.
    let out = s.handle_frame(
        1.3,
        PEER,
        &frame(&MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
            seq: 40,
            target_system: 1,
            target_component: 1,
        })),
    );
    assert!(
        msgs(&out)
            .iter()
            .any(|m| matches!(m, MavMessage::MISSION_CURRENT(c) if c.seq == 2))
    );
}

fn find<T>(out: &[Out], f: impl Fn(MavMessage) -> Option<T>) -> Option<T> {
    msgs(out).into_iter().find_map(f)
}

#[test]
fn timesync_request_is_answered_with_our_time_and_the_echo() {
    let v = vehicle();
    let mut s = Service::new(v, ServiceConfig::default(), 100.0);
    let out = s.handle_frame(
        102.5,
        PEER,
        &frame(&MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 123_456_789,
            target_system: 0,
            target_component: 0,
        })),
    );
    let r = find(&out, |m| match m {
        MavMessage::TIMESYNC(t) => Some(t),
        _ => None,
    })
    .expect("TIMESYNC answer");
    assert_eq!(r.ts1, 123_456_789, "ts1 echoed");
    assert_eq!(r.tc1, 2_500_000_000, "tc1 = our time since boot, ns");
    // A reply (tc1 != 0) is not answered.
    let out = s.handle_frame(
        103.0,
        PEER,
        &frame(&MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 5,
            ts1: 6,
            target_system: 0,
            target_component: 0,
        })),
    );
    assert!(out.is_empty());
}

#[test]
fn gps_raw_int_reports_the_receivers_fix() {
    let v = vehicle();
    let mut o = healthy(0.0, 0.0);
    o.gnss = Some(autopilot::vehicle::GnssFixReport {
        fix_type: 5, // RTK float
        satellites: 14,
        hdop: Some(0.8),
        lat_deg: 47.0000123,
        lon_deg: 8.0000456,
        h_acc_m: Some(0.12),
        vel_ne_m_s: Some([0.3, 0.4]),
        age_s: 0.1,
    });
    v.lock().observe(1.0, &o);
    let s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    let MavMessage::GPS_RAW_INT(g) = s.stream_message(1.0, GPS_RAW_INT_DATA::ID)[0].clone() else {
        panic!("GPS_RAW_INT")
    };
    assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_RTK_FLOAT);
    assert_eq!(g.satellites_visible, 14);
    assert_eq!(g.eph, 80, "HDOP x 100");
    assert_eq!((g.lat, g.lon), (470_000_123, 80_000_456));
    assert_eq!(g.h_acc, 120);
    assert_eq!(g.vel, 50);
    // A fix older than 2 s is no fix.
    o.gnss.as_mut().unwrap().age_s = 3.0;
    v.lock().observe(2.0, &o);
    let MavMessage::GPS_RAW_INT(g) = s.stream_message(2.0, GPS_RAW_INT_DATA::ID)[0].clone() else {
        panic!("GPS_RAW_INT")
    };
    assert_eq!(g.fix_type, GpsFixType::GPS_FIX_TYPE_NO_FIX);
}

#[test]
fn fence_enable_command_and_fence_status() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    let c = MavCmd::MAV_CMD_DO_FENCE_ENABLE;
    let out = s.handle_frame(0.1, PEER, &frame(&command(c, [0.0; 7])));
    assert_eq!(command_results(&out), vec![(c as u16, 0)]);
    assert!(!v.lock().params().fence.enable);
    assert!(
        s.stream_message(0.2, FENCE_STATUS_DATA::ID).is_empty(),
        "not sent with the fence off"
    );
    let out = s.handle_frame(
        0.3,
        PEER,
        &frame(&command(c, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
    );
    assert_eq!(command_results(&out), vec![(c as u16, 0)]);
    assert!(v.lock().params().fence.enable);
    let out = s.handle_frame(
        0.4,
        PEER,
        &frame(&command(c, [7.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
    );
    assert_eq!(
        command_results(&out),
        vec![(c as u16, 2)],
        "param1 7: DENIED"
    );
    // A 20 m circle fence, the boat 50 m out: breached, counted.
    let it = autopilot::vehicle::MissionItem {
        command: 5003, // NAV_FENCE_CIRCLE_INCLUSION
        frame: 0,
        params: [20.0, 0.0, 0.0, 0.0],
        x: 470_000_000,
        y: 80_000_000,
        z: 0.0,
        autocontinue: true,
    };
    v.lock()
        .replace_mission(0.5, MissionType::Fence, vec![it])
        .unwrap();
    v.lock().observe(1.0, &healthy(50.0, 0.0));
    let MavMessage::FENCE_STATUS(f) = s.stream_message(1.5, FENCE_STATUS_DATA::ID)[0].clone()
    else {
        panic!("FENCE_STATUS")
    };
    assert_eq!(f.breach_status, 1);
    assert_eq!(f.breach_count, 1);
    assert_eq!(f.breach_type, FenceBreach::FENCE_BREACH_BOUNDARY);
    assert_eq!(f.breach_time, 1000, "boot ms of the breach");
}

#[test]
fn guided_streams_position_target_nav_controller_and_servo_outputs() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    v.lock().arm(0.0, false).unwrap();
    // SET_POSITION_TARGET_GLOBAL_INT outside GUIDED: refused with a text.
    let target = |lat: i32| {
        MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
            time_boot_ms: 0,
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL,
            type_mask: PositionTargetTypemask::from_bits_truncate(0b1111_1111_1000),
            lat_int: lat,
            lon_int: 80_000_000,
            ..Default::default()
        })
    };
    v.lock()
        .set_mode(0.0, autopilot::vehicle::Mode::Guided)
        .unwrap();
    v.lock().observe(0.1, &healthy(0.0, 0.0));
    s.handle_frame(0.2, PEER, &frame(&target(470_002_000)));
    v.lock().observe(0.3, &healthy(0.0, 0.0));
    let t0 = v.lock().plan().unwrap().t0_s;
    // Streamed again at 10 Hz: the plan is not rebuilt.
    for k in 0..10 {
        let t = 0.4 + 0.1 * f64::from(k);
        s.handle_frame(t, PEER, &frame(&target(470_002_000)));
        v.lock().observe(t, &healthy(0.0, 0.0));
    }
    assert_eq!(v.lock().plan().unwrap().t0_s, t0);
    let MavMessage::POSITION_TARGET_GLOBAL_INT(p) =
        s.stream_message(1.5, POSITION_TARGET_GLOBAL_INT_DATA::ID)[0].clone()
    else {
        panic!("POSITION_TARGET_GLOBAL_INT in GUIDED")
    };
    assert!(
        p.lat_int >= 470_000_000 && p.lat_int <= 470_002_000,
        "{}",
        p.lat_int
    );
    assert!(p.vx > 0.0, "moving north");
    let MavMessage::NAV_CONTROLLER_OUTPUT(n) =
        s.stream_message(1.5, NAV_CONTROLLER_OUTPUT_DATA::ID)[0].clone()
    else {
        panic!("NAV_CONTROLLER_OUTPUT")
    };
    // 0.0002 deg of latitude is 22.2 m north.
    assert!(
        (i32::from(n.wp_dist) - 22).abs() <= 1,
        "wp_dist {}",
        n.wp_dist
    );
    assert!(
        n.target_bearing == 0 || n.target_bearing == 360,
        "north: {}",
        n.target_bearing
    );
    // SERVO_OUTPUT_RAW: PWM of the commanded thrusts.
    let mut o = healthy(0.0, 0.0);
    o.thrust_n = [v.lock().model().thrust_fwd_max_n, 0.0];
    v.lock().observe(2.0, &o);
    let MavMessage::SERVO_OUTPUT_RAW(r) =
        s.stream_message(2.0, SERVO_OUTPUT_RAW_DATA::ID)[0].clone()
    else {
        panic!("SERVO_OUTPUT_RAW")
    };
    assert_eq!((r.servo1_raw, r.servo2_raw), (1900, 1500));
    // Out of GUIDED: no POSITION_TARGET_GLOBAL_INT.
    v.lock()
        .set_mode(2.1, autopilot::vehicle::Mode::Loiter)
        .unwrap();
    assert!(
        s.stream_message(2.2, POSITION_TARGET_GLOBAL_INT_DATA::ID)
            .is_empty()
    );
}

#[test]
fn manual_control_in_manual_drives_the_thrusters() {
    let v = vehicle();
    let mut s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    v.lock().arm(0.0, false).unwrap();
    let out = s.handle_frame(
        0.1,
        PEER,
        &frame(&MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            target: 1,
            x: 1000,
            y: i16::MAX,
            z: i16::MAX,
            r: -1000,
            ..Default::default()
        })),
    );
    assert!(out.is_empty());
    let fwd = v.lock().model().thrust_fwd_max_n;
    // Full throttle and full counter-clockwise yaw: right thruster full, left 0.
    assert_eq!(v.lock().manual_thrust(0.2), Some([0.0, fwd]));
    assert_eq!(v.lock().manual_thrust(1.0), None, "timed out after 0.5 s");
}
