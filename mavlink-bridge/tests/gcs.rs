//! Ground-station services over real loopback sockets (ports bound to 0,
//! every wait bounded by `common::WAIT`).

#![allow(deprecated)] // legacy messages clients still send are tested on purpose

mod common;

use autopilot::vehicle::{MissionType, Mode};
use common::*;
use mavlink::dialects::common::*;

fn pname(s: &str) -> mavlink::types::CharArray<16> {
    let mut b = [0u8; 16];
    b[..s.len()].copy_from_slice(s.as_bytes());
    b.into()
}

fn name_of(id: &[u8]) -> String {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

#[tokio::test]
async fn heartbeat_identifies_a_rover_boat() {
    let (_s, mut c, v) = udp_pair().await;
    let hb = c
        .wait_msg("HEARTBEAT", |m| match m {
            MavMessage::HEARTBEAT(h) => Some(h),
            _ => None,
        })
        .await;
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SURFACE_BOAT);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    );
    assert!(
        !hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    assert_eq!(hb.custom_mode, 0, "MANUAL is Rover's 0");
    assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
    // Arm and switch to LOITER (5): the next heartbeats say so.
    v.lock().arm(0.0, false).unwrap();
    v.lock().set_mode(0.0, Mode::Loiter).unwrap();
    let hb = c
        .wait_msg("armed LOITER heartbeat", |m| match m {
            MavMessage::HEARTBEAT(h) if h.custom_mode == 5 => Some(h),
            _ => None,
        })
        .await;
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    assert_eq!(hb.system_status, MavState::MAV_STATE_ACTIVE);
}

#[tokio::test]
async fn autopilot_version_has_capabilities() {
    let (_s, mut c, _v) = udp_pair().await;
    let r = c
        .command_long(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED as u8);
    let av = c
        .wait_msg("AUTOPILOT_VERSION", |m| match m {
            MavMessage::AUTOPILOT_VERSION(a) => Some(a),
            _ => None,
        })
        .await;
    for cap in [
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    ] {
        assert!(av.capabilities.contains(cap), "missing {cap:?}");
    }
}

#[tokio::test]
async fn available_modes_lists_six_rover_modes() {
    let (_s, mut c, _v) = udp_pair().await;
    c.command_long(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [435.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .await;
    let mut seen = Vec::new();
    while seen.len() < 6 {
        let m = c
            .wait_msg("AVAILABLE_MODES", |m| match m {
                MavMessage::AVAILABLE_MODES(a) => Some(a),
                _ => None,
            })
            .await;
        assert_eq!(m.number_modes, 6);
        seen.push(m.custom_mode);
    }
    seen.sort();
    assert_eq!(seen, vec![0, 4, 5, 10, 11, 15]);
}

#[tokio::test]
async fn param_list_then_set_and_refusal() {
    let (_s, mut c, v) = udp_pair().await;
    c.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }))
    .await;
    let total = v.lock().param_list().len();
    let mut names = std::collections::BTreeSet::new();
    while names.len() < total {
        let p = c
            .wait_msg("PARAM_VALUE (list)", |m| match m {
                MavMessage::PARAM_VALUE(p) => Some(p),
                _ => None,
            })
            .await;
        assert_eq!(usize::from(p.param_count), total);
        assert_eq!(p.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
        let n = name_of(&p.param_id[..]);
        assert!(n.len() <= 16);
        names.insert(n);
    }
    assert!(names.contains("WP_SPEED") && names.contains("FS_TIMEOUT"));

    // Accepted set: PARAM_VALUE with the new value.
    c.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 2.0,
        target_system: 1,
        target_component: 1,
        param_id: pname("WP_SPEED"),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }))
    .await;
    let p = c
        .wait_msg("PARAM_VALUE WP_SPEED", |m| match m {
            MavMessage::PARAM_VALUE(p) if name_of(&p.param_id[..]) == "WP_SPEED" => Some(p),
            _ => None,
        })
        .await;
    assert_eq!(p.param_value, 2.0);

    // Refused set: PARAM_VALUE with the old value and a STATUSTEXT why.
    c.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: -3.0,
        target_system: 1,
        target_component: 1,
        param_id: pname("WP_SPEED"),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }))
    .await;
    let p = c
        .wait_msg("PARAM_VALUE after refusal", |m| match m {
            MavMessage::PARAM_VALUE(p) if name_of(&p.param_id[..]) == "WP_SPEED" => Some(p),
            _ => None,
        })
        .await;
    assert_eq!(p.param_value, 2.0, "refused set answers the old value");
    let text = c
        .wait_msg("STATUSTEXT for refusal", |m| match m {
            MavMessage::STATUSTEXT(s) => Some(name_of(&s.text[..])),
            _ => None,
        })
        .await;
    assert!(text.contains("WP_SPEED"), "{text}");
    assert_eq!(v.lock().param_get("WP_SPEED"), Some(2.0));

    // Read by name.
    c.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: pname("FS_TIMEOUT"),
    }))
    .await;
    let p = c
        .wait_msg("PARAM_VALUE FS_TIMEOUT", |m| match m {
            MavMessage::PARAM_VALUE(p) if name_of(&p.param_id[..]) == "FS_TIMEOUT" => Some(p),
            _ => None,
        })
        .await;
    assert_eq!(Some(p.param_value), v.lock().param_get("FS_TIMEOUT"));
}

const LAT: i32 = 470_000_000;
const LON: i32 = 80_000_000;

async fn upload(
    c: &mut Client,
    items: &[MISSION_ITEM_INT_DATA],
    mission_type: MavMissionType,
) -> MavMissionResult {
    c.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: items.len() as u16,
        target_system: 1,
        target_component: 1,
        mission_type,
        opaque_id: 0,
    }))
    .await;
    loop {
        let m = c
            .wait_msg("MISSION_REQUEST_INT or MISSION_ACK", |m| match m {
                MavMessage::MISSION_REQUEST_INT(r) => Some(Ok(r.seq)),
                MavMessage::MISSION_ACK(a) => Some(Err(a.mavtype)),
                _ => None,
            })
            .await;
        match m {
            Ok(seq) => {
                let mut it = items[usize::from(seq)].clone();
                it.mission_type = mission_type;
                c.send(&MavMessage::MISSION_ITEM_INT(it)).await;
            }
            Err(r) => return r,
        }
    }
}

/// Home at seq 0 (ArduPilot's numbering, absolute frame, here 1 km away from
/// the vehicle's) then four waypoints at seq 1..=4.
fn four_waypoints() -> Vec<MISSION_ITEM_INT_DATA> {
    let mut home = mission_item(0, LAT + 90_000, LON, MavCmd::MAV_CMD_NAV_WAYPOINT);
    home.frame = MavFrame::MAV_FRAME_GLOBAL;
    std::iter::once(home)
        .chain((0..4).map(|i| {
            mission_item(
                i + 1,
                LAT + 1000 * i32::from(i),
                LON + 500 * i32::from(i % 2),
                MavCmd::MAV_CMD_NAV_WAYPOINT,
            )
        }))
        .collect()
}

#[tokio::test]
async fn mission_upload_download_round_trip() {
    let (_s, mut c, v) = udp_pair().await;
    let items = four_waypoints();
    let r = upload(&mut c, &items, MavMissionType::MAV_MISSION_TYPE_MISSION).await;
    assert_eq!(r, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(v.lock().mission(MissionType::Mission).len(), 4);

    c.send(&MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        },
    ))
    .await;
    let n = c
        .wait_msg("MISSION_COUNT", |m| match m {
            MavMessage::MISSION_COUNT(n) => Some(n.count),
            _ => None,
        })
        .await;
    assert_eq!(n, 5, "home (seq 0) and the four waypoints");
    for seq in 0..5u16 {
        c.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }))
        .await;
        let it = c
            .wait_msg("MISSION_ITEM_INT", |m| match m {
                MavMessage::MISSION_ITEM_INT(i) if i.seq == seq => Some(i),
                _ => None,
            })
            .await;
        if seq == 0 {
            // Home as the vehicle has it, not the uploaded seq 0.
            let h = v.lock().home();
            assert_eq!(
                (it.x, it.y, it.command, it.frame),
                (
                    (h.lat_deg * 1e7).round() as i32,
                    (h.lon_deg * 1e7).round() as i32,
                    MavCmd::MAV_CMD_NAV_WAYPOINT,
                    MavFrame::MAV_FRAME_GLOBAL
                )
            );
            continue;
        }
        let sent = &items[usize::from(seq)];
        assert_eq!(
            (it.x, it.y, it.command, it.frame),
            (sent.x, sent.y, sent.command, sent.frame)
        );
    }
}

#[tokio::test]
async fn legacy_mission_request_answered_with_mission_item() {
    let (_s, mut c, _v) = udp_pair().await;
    upload(
        &mut c,
        &four_waypoints(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    )
    .await;
    c.send(&MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq: 2,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }))
    .await;
    let it = c
        .wait_msg("MISSION_ITEM", |m| match m {
            MavMessage::MISSION_ITEM(i) => Some(i),
            _ => None,
        })
        .await;
    assert_eq!(it.seq, 2);
    // Seq 2 is the second waypoint (seq 0 is home).
    assert!((f64::from(it.x) - 47.0001).abs() < 1e-5, "lat {}", it.x);
}

#[tokio::test]
async fn unsupported_item_refused_and_old_mission_kept() {
    let (_s, mut c, v) = udp_pair().await;
    upload(
        &mut c,
        &four_waypoints(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    )
    .await;
    let before = v.lock().mission(MissionType::Mission).to_vec();
    let mut bad = four_waypoints();
    bad[2].command = MavCmd::MAV_CMD_NAV_TAKEOFF;
    let r = upload(&mut c, &bad, MavMissionType::MAV_MISSION_TYPE_MISSION).await;
    assert_eq!(r, MavMissionResult::MAV_MISSION_UNSUPPORTED);
    assert_eq!(
        v.lock().mission(MissionType::Mission),
        &before[..],
        "old mission untouched"
    );
}

#[tokio::test]
async fn unknown_mission_command_id_refused_unsupported() {
    // A MAV_CMD value the dialect does not know (typed parse fails): raw path.
    let (_s, mut c, _v) = udp_pair().await;
    c.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 2,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    }))
    .await;
    c.wait_msg("MISSION_REQUEST_INT 0", |m| {
        matches!(m, MavMessage::MISSION_REQUEST_INT(r) if r.seq == 0).then_some(())
    })
    .await;
    // Seq 0 is home; the unknown command is the first real item, seq 1.
    let mut home = four_waypoints()[0].clone();
    home.mission_type = MavMissionType::MAV_MISSION_TYPE_MISSION;
    c.send(&MavMessage::MISSION_ITEM_INT(home)).await;
    c.wait_msg("MISSION_REQUEST_INT 1", |m| {
        matches!(m, MavMessage::MISSION_REQUEST_INT(r) if r.seq == 1).then_some(())
    })
    .await;
    let mut p = [0u8; 38];
    p[28..30].copy_from_slice(&1u16.to_le_bytes()); // seq 1
    p[16..20].copy_from_slice(&LAT.to_le_bytes());
    p[20..24].copy_from_slice(&LON.to_le_bytes());
    p[30..32].copy_from_slice(&60_000u16.to_le_bytes()); // unknown command
    p[32] = 1;
    p[33] = 1;
    p[34] = 3;
    c.send_raw(73, 38, &p).await;
    let r = c
        .wait_msg("MISSION_ACK", |m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        })
        .await;
    assert_eq!(r, MavMissionResult::MAV_MISSION_UNSUPPORTED);
}

#[tokio::test]
async fn fence_upload_builds_geofence() {
    let (_s, mut c, v) = udp_pair().await;
    let d = 2000; // 1e-7 deg units: about 22 m
    let corners = [(-d, -d), (-d, d), (d, d), (d, -d)];
    let items: Vec<_> = corners
        .iter()
        .enumerate()
        .map(|(i, (dn, de))| {
            let mut it = mission_item(
                i as u16,
                LAT + dn,
                LON + de,
                MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            );
            it.param1 = 4.0;
            it
        })
        .collect();
    let r = upload(&mut c, &items, MavMissionType::MAV_MISSION_TYPE_FENCE).await;
    assert_eq!(r, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(v.lock().fence().zones.len(), 1);
    assert_eq!(
        v.lock().mission(MissionType::Mission).len(),
        0,
        "fence does not touch the mission"
    );
}

#[tokio::test]
async fn clear_and_set_current() {
    let (_s, mut c, v) = udp_pair().await;
    upload(
        &mut c,
        &four_waypoints(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    )
    .await;
    c.send(&MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
        seq: 2,
        target_system: 1,
        target_component: 1,
    }))
    .await;
    let cur = c
        .wait_msg("MISSION_CURRENT seq 2", |m| match m {
            MavMessage::MISSION_CURRENT(mc) if mc.seq == 2 => Some(mc),
            _ => None,
        })
        .await;
    assert_eq!(cur.total, 4);
    assert_eq!(cur.mission_state, MissionState::MISSION_STATE_NOT_STARTED);
    c.send(&MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }))
    .await;
    let r = c
        .wait_msg("MISSION_ACK for clear", |m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        })
        .await;
    assert_eq!(r, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert!(v.lock().mission(MissionType::Mission).is_empty());
}

#[tokio::test]
async fn every_command_is_acked() {
    let (_s, mut c, v) = udp_pair().await;
    upload(
        &mut c,
        &four_waypoints(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    )
    .await;
    let lat = 47.0001_f32;
    let lon = 8.0001_f32;
    let cases: Vec<(MavCmd, [f32; 7], MavResult)> = vec![
        (
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MavResult::MAV_RESULT_DENIED,
        ),
        (
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            [0.0, 1.2, -1.0, 0.0, 0.0, 0.0, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_HOME,
            [0.0, 0.0, 0.0, 0.0, lat, lon, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_HOME,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_GET_HOME_POSITION,
            [0.0; 7],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_DO_REPOSITION,
            [-1.0, 1.0, 0.0, 0.0, lat, lon, 0.0],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_MISSION_START,
            [0.0; 7],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            [0.0; 7],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0; 7],
            MavResult::MAV_RESULT_ACCEPTED,
        ),
        (
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            [9.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            // Out of range: FAILED, as the command's definition says.
            MavResult::MAV_RESULT_FAILED,
        ),
        (
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0; 7],
            MavResult::MAV_RESULT_UNSUPPORTED,
        ),
    ];
    for (cmd, p, want) in cases {
        let got = c.command_long(cmd, p).await;
        assert_eq!(got, want as u8, "{cmd:?} {p:?}");
    }
    assert!(!v.lock().armed());
}

#[tokio::test]
async fn command_int_reposition_and_home() {
    let (_s, mut c, v) = udp_pair().await;
    v.lock().arm(0.0, false).unwrap();
    c.send(&MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        param1: -1.0,
        param2: 1.0,
        param3: 0.0,
        param4: 0.0,
        x: LAT + 1000,
        y: LON,
        z: 0.0,
        command: MavCmd::MAV_CMD_DO_REPOSITION,
        target_system: 1,
        target_component: 0,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        current: 0,
        autocontinue: 0,
    }))
    .await;
    assert_eq!(c.wait_ack(192).await, MavResult::MAV_RESULT_ACCEPTED as u8);
    assert_eq!(v.lock().mode(), Mode::Guided);
}

#[tokio::test]
async fn arm_refused_is_denied_with_statustext() {
    let (_s, mut c, v) = udp_pair().await;
    let mut o = healthy(0.0, 0.0);
    o.board_alive = false;
    v.lock().observe(0.0, &o);
    let r = c
        .command_long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(r, MavResult::MAV_RESULT_DENIED as u8);
    let t = c
        .wait_msg("PreArm STATUSTEXT", |m| match m {
            MavMessage::STATUSTEXT(s) if name_of(&s.text[..]).starts_with("PreArm") => {
                Some(name_of(&s.text[..]))
            }
            _ => None,
        })
        .await;
    assert_eq!(t, "PreArm: board not responding");
    // Force arm (21196) passes.
    let r = c
        .command_long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED as u8);
    assert!(v.lock().armed());
}

#[tokio::test]
async fn unknown_command_id_is_unsupported() {
    let (s, mut c, _v) = udp_pair().await;
    // COMMAND_LONG with command 65000 (not in the dialect: typed parse fails).
    let mut p = [0u8; 33];
    p[28..30].copy_from_slice(&65000u16.to_le_bytes());
    p[30] = 1;
    p[31] = 1;
    c.send_raw(76, 152, &p).await;
    assert_eq!(
        c.wait_ack(65000).await,
        MavResult::MAV_RESULT_UNSUPPORTED as u8
    );
    // Same over COMMAND_INT.
    let mut p = [0u8; 35];
    p[28..30].copy_from_slice(&64000u16.to_le_bytes());
    p[30] = 1;
    p[31] = 0;
    c.send_raw(75, 158, &p).await;
    assert_eq!(
        c.wait_ack(64000).await,
        MavResult::MAV_RESULT_UNSUPPORTED as u8
    );
    let stats = s.service_stats();
    assert!(stats.commands >= 2, "{stats:?}");
    assert!(stats.unsupported_commands >= 2, "{stats:?}");
}

#[tokio::test]
async fn commands_for_other_systems_are_ignored() {
    let (_s, mut c, v) = udp_pair().await;
    c.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        param2: 21196.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 7,
        target_component: 1,
        ..Default::default()
    }))
    .await;
    // A command for us afterwards is answered; the first one never was.
    let r = c
        .command_long(MavCmd::MAV_CMD_GET_HOME_POSITION, [0.0; 7])
        .await;
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED as u8);
    assert!(!v.lock().armed(), "a command for system 7 must not arm us");
}

#[tokio::test]
async fn garbage_is_counted_and_service_keeps_answering() {
    let (s, mut c, _v) = udp_pair().await;
    c.send_bytes(&[0x00, 0x42, 0xFD, 0x09, 0x00, 0x00, 0x01])
        .await; // garbage + truncated v2
    let mut bad = mavlink_bridge::codec::encode_v2(
        1,
        255,
        190,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    let n = bad.len();
    bad[n - 2] ^= 0x55; // CRC broken
    c.send_bytes(&bad).await;
    c.send_raw(0x00ff_ff00, 0, &[1, 2, 3]).await; // unknown id
    // MAVLink 1 request is answered in MAVLink 2.
    c.send_v1(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: 0,
        target_system: 1,
        target_component: 1,
        param_id: pname(""),
    }))
    .await;
    c.wait_msg("PARAM_VALUE after garbage", |m| {
        matches!(m, MavMessage::PARAM_VALUE(_)).then_some(())
    })
    .await;
    let st = s.link_stats();
    assert!(st.crc_errors >= 1, "{st:?}");
    assert!(st.unknown_ids >= 1, "{st:?}");
    assert!(st.truncated >= 1, "{st:?}");
    assert!(st.bytes_skipped >= 2, "{st:?}");
    assert!(st.frames_v1 >= 1, "{st:?}");
}

#[tokio::test]
async fn tcpin_serves_several_clients() {
    let v = vehicle();
    let s = server(&["tcpin:127.0.0.1:0"], v.clone()).await;
    let addr = s.local_addrs()[0];
    let mut a = Client::tcp(addr).await;
    let mut b = Client::tcp(addr).await;
    for c in [&mut a, &mut b] {
        let hb = c
            .wait_msg("HEARTBEAT over TCP", |m| match m {
                MavMessage::HEARTBEAT(h) => Some(h),
                _ => None,
            })
            .await;
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_SURFACE_BOAT);
    }
    // A parameter set by one is seen by the other.
    a.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 2.5,
        target_system: 1,
        target_component: 1,
        param_id: pname("WP_RADIUS"),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }))
    .await;
    let p = b
        .wait_msg("PARAM_VALUE broadcast to other client", |m| match m {
            MavMessage::PARAM_VALUE(p) if name_of(&p.param_id[..]) == "WP_RADIUS" => {
                Some(p.param_value)
            }
            _ => None,
        })
        .await;
    assert_eq!(p, 2.5);
}

#[tokio::test]
async fn udpout_reaches_a_listening_gcs() {
    let gcs = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let port = gcs.local_addr().unwrap().port();
    let v = vehicle();
    let _s = server(&[&format!("udpout:127.0.0.1:{port}")], v).await;
    let mut buf = [0u8; 1024];
    let (n, _) = tokio::time::timeout(WAIT, gcs.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    let mut d = mavlink_bridge::codec::FrameDecoder::new();
    d.push(&buf[..n]);
    let f = d.next_frame().expect("a frame");
    assert_eq!(f.message_id, 0, "first frame is the HEARTBEAT");
}

#[tokio::test]
async fn unknown_enum_values_are_counted_and_param_set_still_answered() {
    let (s, mut c, v) = udp_pair().await;
    // HEARTBEAT with MAV_TYPE 250 (no such value): counted, ignored.
    c.send_raw(0, 50, &[0, 0, 0, 0, 250, 8, 0, 4, 3]).await;
    // PARAM_SET with param_type 99: answered anyway (all parameters are REAL32).
    let mut p = [0u8; 23];
    p[0..4].copy_from_slice(&2.0f32.to_le_bytes());
    p[4] = 1;
    p[5] = 1;
    p[6..15].copy_from_slice(b"WP_RADIUS");
    p[22] = 99;
    c.send_raw(23, 168, &p).await;
    let val = c
        .wait_msg("PARAM_VALUE for odd param_type", |m| match m {
            MavMessage::PARAM_VALUE(p) if name_of(&p.param_id[..]) == "WP_RADIUS" => {
                Some(p.param_value)
            }
            _ => None,
        })
        .await;
    assert_eq!(val, 2.0);
    assert_eq!(v.lock().param_get("WP_RADIUS"), Some(2.0));
    // Service counters are published each tick: wait for them.
    let deadline = tokio::time::Instant::now() + WAIT;
    while s.service_stats().parse_errors < 2 && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert_eq!(s.service_stats().parse_errors, 2, "{:?}", s.service_stats());
}

#[tokio::test]
async fn udpout_without_listener_is_not_a_link_error() {
    // Reserve a port and close it, so nothing listens there.
    let port = {
        let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        s.local_addr().unwrap().port()
    };
    let s = server(&[&format!("udpout:127.0.0.1:{port}")], vehicle()).await;
    // Several heartbeats go out (1 Hz) and bounce as ICMP port unreachable.
    tokio::time::sleep(std::time::Duration::from_millis(2200)).await;
    assert_eq!(s.link_stats().io_errors, 0, "{:?}", s.link_stats());
    assert!(!s.is_finished(), "the server keeps running");
}
