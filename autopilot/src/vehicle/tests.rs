//! Vehicle state machine scenarios: arming checks, failsafes, modes, missions.

use super::*;
use crate::VesselState;
use crate::nav::{InitStage, NavHealth, NavInput};

const ORIGIN: GeoPoint = GeoPoint {
    lat_deg: 47.0,
    lon_deg: 8.0,
    alt_m: 0.0,
};

fn geo(north_m: f64, east_m: f64) -> GeoPoint {
    deps::from_ne(&ORIGIN, Vector2::new(north_m, east_m)).unwrap()
}

fn healthy_at(north_m: f64, east_m: f64) -> Observation {
    Observation {
        estimate: Some(VesselState {
            north_m,
            east_m,
            ..Default::default()
        }),
        nav: NavStatus::ok(0.05),
        board_alive: true,
        ..Default::default()
    }
}

fn vehicle() -> Vehicle {
    let mut v = Vehicle::new(ORIGIN, Params::default(), VesselParams::default());
    v.observe(0.0, &healthy_at(0.0, 0.0));
    v
}

fn wp_ne(north_m: f64, east_m: f64) -> MissionItem {
    let g = geo(north_m, east_m);
    MissionItem::waypoint(g.lat_deg, g.lon_deg)
}

fn texts(v: &Vehicle) -> Vec<String> {
    v.events_since(0)
        .0
        .into_iter()
        .filter_map(|e| match e.kind {
            EventKind::StatusText { text, .. } => Some(text),
            _ => None,
        })
        .collect()
}

fn reached(v: &Vehicle) -> Vec<u16> {
    v.events_since(0)
        .0
        .into_iter()
        .filter_map(|e| match e.kind {
            EventKind::MissionItemReached { seq } => Some(seq),
            _ => None,
        })
        .collect()
}

/// Moves the simulated boat exactly onto the reference each tick (a perfect
/// tracker), so mission logic is tested without the control maths.
fn fly(v: &mut Vehicle, t0: f64, t1: f64, dt: f64) -> f64 {
    let mut t = t0;
    let mut pos = v.current_pos().unwrap_or_default();
    while t < t1 {
        t += dt;
        if let Some(r) = v.reference_at(t) {
            pos = r.pos_m;
        }
        v.observe(t, &healthy_at(pos.x, pos.y));
    }
    t
}

#[test]
fn arm_refused_without_board_with_reason() {
    let mut v = vehicle();
    let mut o = healthy_at(0.0, 0.0);
    o.board_alive = false;
    v.observe(1.0, &o);
    let e = v.arm(1.0, false).unwrap_err();
    assert_eq!(e, VehicleError::PreArm("board not responding".into()));
    assert!(!v.armed());
    assert!(
        texts(&v)
            .iter()
            .any(|t| t == "PreArm: board not responding")
    );
}

#[test]
fn arm_refused_when_estimator_unhealthy() {
    let mut v = vehicle();
    let mut o = healthy_at(0.0, 0.0);
    o.nav.health = Some(NavHealth::Initialising {
        waiting_for: InitStage::GnssFix,
    });
    v.observe(1.0, &o);
    assert!(
        matches!(v.arm(1.0, false), Err(VehicleError::PreArm(r)) if r == "estimator not healthy: nav init: waiting for GNSS fix")
    );
}

#[test]
fn arm_refused_naming_the_cause_while_single_antenna_heading_unaligned() {
    let mut v = vehicle();
    let mut o = healthy_at(0.0, 0.0);
    o.nav.health = Some(NavHealth::Initialising {
        waiting_for: InitStage::Heading,
    });
    v.observe(1.0, &o);
    let e = v.arm(1.0, false).unwrap_err();
    assert!(
        matches!(&e, VehicleError::PreArm(r) if r.starts_with(
            "heading not aligned: single-antenna GNSS needs forward motion under thrust; "
        )),
        "{e}"
    );
    assert!(!v.armed());
}

#[test]
fn arm_refused_in_auto_without_mission() {
    let mut v = vehicle();
    // Force the mode without the mission check to test the arming check.
    v.mode = Mode::Auto;
    assert!(matches!(v.arm(1.0, false), Err(VehicleError::PreArm(r)) if r.contains("mission")));
}

#[test]
fn force_arm_skips_checks() {
    let mut v = vehicle();
    let mut o = healthy_at(0.0, 0.0);
    o.nav.health = Some(NavHealth::Initialising {
        waiting_for: InitStage::Heading,
    });
    v.observe(1.0, &o);
    assert!(v.arm(1.0, false).is_err());
    assert!(v.arm(1.0, true).is_ok());
    assert!(v.armed());
}

#[test]
fn disarm_gives_neutral_reference() {
    let mut v = vehicle();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    v.arm(0.0, false).unwrap();
    v.observe(0.1, &healthy_at(0.0, 0.0));
    assert!(v.reference_at(0.1).is_some());
    v.disarm(0.2, false).unwrap();
    assert_eq!(v.reference_at(0.2), None);
}

#[test]
fn manual_and_hold_are_neutral_even_armed() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.observe(0.1, &healthy_at(0.0, 0.0));
    assert_eq!(v.reference_at(0.1), None);
    v.set_mode(0.1, Mode::Hold).unwrap();
    v.observe(0.2, &healthy_at(0.0, 0.0));
    assert_eq!(v.reference_at(0.2), None);
}

#[test]
fn loiter_holds_entry_point_at_rest() {
    let mut v = vehicle();
    v.observe(0.0, &healthy_at(3.0, -4.0));
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    v.observe(0.02, &healthy_at(3.0, -4.0));
    let r = v.reference_at(10.0).unwrap();
    assert!((r.pos_m - Vector2::new(3.0, -4.0)).norm() < 1e-9);
    assert_eq!(r.vel_m_s, Vector2::zeros());
}

#[test]
fn auto_refused_without_mission() {
    let mut v = vehicle();
    assert!(matches!(
        v.set_mode(0.0, Mode::Auto),
        Err(VehicleError::Denied(_))
    ));
    assert_eq!(v.mode(), Mode::Manual);
}

#[test]
fn autonomous_mode_refused_without_estimate() {
    let mut v = vehicle();
    let mut o = healthy_at(0.0, 0.0);
    o.estimate = None;
    v.observe(1.0, &o);
    assert!(matches!(
        v.set_mode(1.0, Mode::Loiter),
        Err(VehicleError::NotNow(_))
    ));
    assert!(v.set_mode(1.0, Mode::Hold).is_ok());
}

#[test]
fn mission_flown_reaches_every_waypoint_in_order() {
    let mut v = vehicle();
    let items = vec![
        wp_ne(10.0, 0.0),
        wp_ne(10.0, 10.0),
        wp_ne(0.0, 10.0),
        wp_ne(0.0, 0.0),
    ];
    v.replace_mission(0.0, MissionType::Mission, items).unwrap();
    assert_eq!(v.mission_progress().state, MissionState::NotStarted);
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Auto).unwrap();
    // 40 m at WP_SPEED 1 m/s with stops: well under 200 s.
    fly(&mut v, 0.0, 200.0, 0.1);
    assert_eq!(reached(&v), vec![0, 1, 2, 3]);
    let p = v.mission_progress();
    assert_eq!(p.state, MissionState::Complete);
    assert_eq!(p.current_seq, 3);
    // Mission done: station keeping at the last waypoint.
    let r = v.reference_at(300.0).unwrap();
    assert!(
        r.pos_m.norm() < 0.05,
        "holds last waypoint, at {:?}",
        r.pos_m
    );
}

#[test]
fn reference_speed_within_wp_speed() {
    let mut v = vehicle();
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(30.0, 0.0)])
        .unwrap();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Auto).unwrap();
    v.observe(0.0, &healthy_at(0.0, 0.0));
    let wp_speed = f64::from(v.param_get("WP_SPEED").unwrap());
    for i in 0..400 {
        let r = v.reference_at(i as f64 * 0.1).unwrap();
        assert!(
            r.vel_m_s.norm() <= wp_speed + 1e-9,
            "speed {} at {}",
            r.vel_m_s.norm(),
            i
        );
    }
}

#[test]
fn loiter_time_item_waits_then_continues() {
    let mut v = vehicle();
    let mut loiter = wp_ne(5.0, 0.0);
    loiter.command = mission::cmd::NAV_LOITER_TIME;
    loiter.params[0] = 20.0;
    v.replace_mission(0.0, MissionType::Mission, vec![loiter, wp_ne(5.0, 5.0)])
        .unwrap();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Auto).unwrap();
    let t = fly(&mut v, 0.0, 15.0, 0.1);
    assert_eq!(
        reached(&v),
        vec![0],
        "loiter point reached, still loitering"
    );
    assert_eq!(v.mission_progress().current_seq, 0);
    fly(&mut v, t, 60.0, 0.1);
    assert_eq!(reached(&v), vec![0, 1]);
}

#[test]
fn change_speed_item_applies_to_following_legs() {
    let mut v = vehicle();
    let mut speed = MissionItem {
        command: mission::cmd::DO_CHANGE_SPEED,
        frame: 2,
        ..Default::default()
    };
    speed.params[1] = 2.0;
    v.replace_mission(0.0, MissionType::Mission, vec![speed, wp_ne(40.0, 0.0)])
        .unwrap();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Auto).unwrap();
    v.observe(0.0, &healthy_at(0.0, 0.0));
    let vmax = (0..400)
        .map(|i| v.reference_at(i as f64 * 0.1).unwrap().vel_m_s.norm())
        .fold(0.0, f64::max);
    assert!((vmax - 2.0).abs() < 1e-6, "cruise at 2 m/s, got {vmax}");
}

#[test]
fn rtl_goes_home_and_holds() {
    let mut v = vehicle();
    v.observe(0.0, &healthy_at(20.0, 0.0));
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Rtl).unwrap();
    fly(&mut v, 0.0, 100.0, 0.1);
    let r = v.reference_at(100.0).unwrap();
    assert!(r.pos_m.norm() < 1e-6, "at home: {:?}", r.pos_m);
}

#[test]
fn guided_goes_to_target() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    let target = geo(0.0, 15.0);
    v.guided_goto(0.0, target, true).unwrap();
    assert_eq!(v.mode(), Mode::Guided);
    fly(&mut v, 0.0, 60.0, 0.1);
    let r = v.reference_at(60.0).unwrap();
    assert!((r.pos_m - Vector2::new(0.0, 15.0)).norm() < 1e-3);
}

#[test]
fn guided_goto_refused_outside_guided_without_switch() {
    let mut v = vehicle();
    let target = geo(0.0, 15.0);
    assert!(matches!(
        v.guided_goto(0.0, target, false),
        Err(VehicleError::NotNow(_))
    ));
}

#[test]
fn gcs_failsafe_triggers_fs_action_after_timeout() {
    let mut v = vehicle();
    v.param_set(0.0, "FS_ACTION", 1.0).unwrap(); // RTL
    v.gcs_heartbeat(0.0);
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    let timeout = f64::from(v.param_get("FS_TIMEOUT").unwrap());
    v.observe(timeout - 0.1, &healthy_at(0.0, 0.0));
    assert!(!v.failsafes().gcs);
    v.observe(timeout + 0.1, &healthy_at(0.0, 0.0));
    assert!(v.failsafes().gcs);
    assert_eq!(v.mode(), Mode::Rtl);
    assert_eq!(v.status().system_state, SystemState::Critical);
    assert!(texts(&v).iter().any(|t| t.contains("GCS")));
    // Heartbeats back: flag clears, mode stays (as ArduPilot).
    v.gcs_heartbeat(timeout + 0.2);
    v.observe(timeout + 0.3, &healthy_at(0.0, 0.0));
    assert!(!v.failsafes().gcs);
    assert_eq!(v.mode(), Mode::Rtl);
}

#[test]
fn gcs_failsafe_enable_2_continues_auto() {
    let mut v = vehicle();
    v.param_set(0.0, "FS_GCS_ENABLE", 2.0).unwrap();
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(100.0, 0.0)])
        .unwrap();
    v.gcs_heartbeat(0.0);
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Auto).unwrap();
    v.observe(60.0, &healthy_at(0.0, 0.0));
    assert!(v.failsafes().gcs);
    assert_eq!(v.mode(), Mode::Auto);
}

#[test]
fn gcs_failsafe_not_before_first_heartbeat() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.observe(1000.0, &healthy_at(0.0, 0.0));
    assert!(!v.failsafes().gcs);
}

#[test]
fn board_lost_makes_motors_neutral_at_once() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    v.observe(0.1, &healthy_at(0.0, 0.0));
    assert!(v.reference_at(0.1).is_some());
    let mut o = healthy_at(0.0, 0.0);
    o.board_alive = false;
    v.observe(0.2, &o);
    assert!(v.failsafes().board);
    assert_eq!(v.reference_at(0.2), None);
    assert_eq!(v.mode(), Mode::Hold);
    assert!(!v.status().sensors.motors);
}

#[test]
fn sensors_lost_makes_motors_neutral() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    let mut o = healthy_at(0.0, 0.0);
    o.nav.health = Some(NavHealth::Stale {
        input: NavInput::Imu,
        age_s: 0.5,
    });
    v.observe(0.2, &o);
    assert!(v.failsafes().sensors);
    assert_eq!(v.reference_at(0.2), None);
}

#[test]
fn no_sensor_failsafe_before_first_usable_estimate() {
    let mut v = Vehicle::new(ORIGIN, Params::default(), VesselParams::default());
    let mut o = healthy_at(0.0, 0.0);
    o.estimate = None;
    o.nav.health = Some(NavHealth::Initialising {
        waiting_for: InitStage::Imu,
    });
    v.observe(0.0, &o);
    assert_eq!(
        v.failsafes(),
        Failsafes::default(),
        "booting is not a failsafe"
    );
    assert!(v.prearm_failure().is_some());
}

#[test]
fn dead_reckoning_steers_but_does_not_arm() {
    let mut v = vehicle();
    let mut o = healthy_at(0.0, 0.0);
    o.nav.health = Some(NavHealth::DeadReckoning { since_s: 0.0 });
    v.observe(1.0, &o);
    assert!(v.arm(1.0, false).is_err(), "no arming on dead reckoning");
    v.arm(1.0, true).unwrap();
    v.set_mode(1.0, Mode::Loiter).unwrap();
    v.observe(1.1, &o);
    assert!(!v.failsafes().ekf && !v.failsafes().sensors);
    assert!(v.reference_at(1.1).is_some());
}

#[test]
fn ekf_failsafe_above_threshold() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    let thresh = f64::from(v.param_get("FS_EKF_THRESH").unwrap());
    let mut o = healthy_at(0.0, 0.0);
    o.nav.position_std_m = Some(thresh * 0.9);
    v.observe(1.0, &o);
    assert!(!v.failsafes().ekf);
    o.nav.position_std_m = Some(thresh * 1.1);
    v.observe(2.0, &o);
    assert!(v.failsafes().ekf);
    assert_eq!(v.mode(), Mode::Hold);
    assert!(!v.status().sensors.estimator);
}

fn square_fence(v: &mut Vehicle, half_m: f64) {
    let corners = [
        (-half_m, -half_m),
        (-half_m, half_m),
        (half_m, half_m),
        (half_m, -half_m),
    ];
    let items = corners
        .iter()
        .map(|&(n, e)| MissionItem {
            command: mission::cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            params: [4.0, 0.0, 0.0, 0.0],
            ..wp_ne(n, e)
        })
        .collect();
    v.replace_mission(0.0, MissionType::Fence, items).unwrap();
}

#[test]
fn fence_breach_triggers_fence_action() {
    let mut v = vehicle();
    square_fence(&mut v, 20.0);
    v.param_set(0.0, "FENCE_ENABLE", 1.0).unwrap();
    v.param_set(0.0, "FENCE_ACTION", 2.0).unwrap(); // HOLD
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    v.observe(1.0, &healthy_at(10.0, 0.0));
    assert!(!v.failsafes().fence);
    v.observe(2.0, &healthy_at(19.5, 0.0)); // within FENCE_MARGIN 2 m
    assert!(v.failsafes().fence);
    assert_eq!(v.mode(), Mode::Hold);
    assert!(!v.status().sensors.fence_ok);
}

#[test]
fn fence_disabled_no_breach() {
    let mut v = vehicle();
    square_fence(&mut v, 20.0);
    v.param_set(0.0, "FENCE_ENABLE", 0.0).unwrap();
    v.arm(0.0, false).unwrap();
    v.observe(2.0, &healthy_at(50.0, 0.0));
    assert!(!v.failsafes().fence);
}

#[test]
fn arm_refused_outside_enabled_fence() {
    let mut v = vehicle();
    square_fence(&mut v, 20.0);
    v.param_set(0.0, "FENCE_ENABLE", 1.0).unwrap();
    v.observe(1.0, &healthy_at(50.0, 0.0));
    assert!(matches!(v.arm(1.0, false), Err(VehicleError::PreArm(r)) if r.contains("geofence")));
}

#[test]
fn collision_failsafe_holds() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    let mut o = healthy_at(0.0, 0.0);
    o.collision = true;
    v.observe(1.0, &o);
    assert!(v.failsafes().collision);
    assert_eq!(v.mode(), Mode::Hold);
    assert_eq!(v.reference_at(1.0), None);
}

#[test]
fn rejected_upload_keeps_old_mission() {
    let mut v = vehicle();
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(1.0, 1.0)])
        .unwrap();
    let bad = MissionItem {
        command: 84, // VTOL takeoff
        ..wp_ne(2.0, 2.0)
    };
    assert!(
        v.replace_mission(1.0, MissionType::Mission, vec![wp_ne(3.0, 3.0), bad])
            .is_err()
    );
    assert_eq!(v.mission(MissionType::Mission), &[wp_ne(1.0, 1.0)]);
}

#[test]
fn set_current_out_of_range_refused() {
    let mut v = vehicle();
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(1.0, 1.0)])
        .unwrap();
    assert!(v.set_current(0.0, 1).is_err());
    assert!(v.set_current(0.0, 0).is_ok());
}

#[test]
fn param_refusal_keeps_old_value_and_announces() {
    let mut v = vehicle();
    let old = v.param_get("WP_SPEED").unwrap();
    let e = v.param_set(0.0, "WP_SPEED", -5.0).unwrap_err();
    assert_eq!(e.old_value, Some(old));
    assert_eq!(v.param_get("WP_SPEED"), Some(old));
    assert!(
        texts(&v)
            .iter()
            .any(|t| t.starts_with("Param refused") && t.contains("WP_SPEED"))
    );
}

#[test]
fn state_serialises_and_restores_plan() {
    let mut v = vehicle();
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(30.0, 0.0)])
        .unwrap();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Auto).unwrap();
    v.observe(0.0, &healthy_at(0.0, 0.0));
    let before = v.reference_at(5.0).unwrap();
    let json = serde_json::to_string(&v).unwrap();
    let mut w: Vehicle = serde_json::from_str(&json).unwrap();
    w.observe(5.0, &healthy_at(before.pos_m.x, before.pos_m.y));
    let after = w.reference_at(5.0).unwrap();
    assert!((after.pos_m - before.pos_m).norm() < 1e-9);
}

#[test]
fn handle_is_shared() {
    let h = VehicleHandle::new(vehicle());
    let h2 = h.clone();
    std::thread::spawn(move || h2.with(|v| v.set_mode(0.0, Mode::Hold)))
        .join()
        .unwrap()
        .unwrap();
    assert_eq!(h.lock().mode(), Mode::Hold);
}

fn line_spec(to_north_m: f64) -> TrajectorySpec {
    serde_json::from_value(serde_json::json!({
        "kind": "line",
        "from": {"north": 0.0, "east": 0.0},
        "to": {"north": to_north_m, "east": 0.0},
        "speed_m_s": 1.0
    }))
    .unwrap()
}

#[test]
fn rest_trajectory_pending_does_not_disturb_then_start_tracks_in_auto() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    v.observe(0.0, &healthy_at(0.0, 0.0));
    v.upload_trajectory(1.0, line_spec(20.0)).unwrap();
    v.observe(1.0, &healthy_at(0.0, 0.0));
    assert_eq!(v.mode(), Mode::Loiter, "upload alone changes nothing");
    assert!(v.reference_at(5.0).unwrap().pos_m.norm() < 1e-9);
    v.start_trajectory(2.0).unwrap();
    assert_eq!(v.mode(), Mode::Auto);
    v.observe(2.0, &healthy_at(0.0, 0.0));
    let r = v.reference_at(40.0).unwrap();
    assert!(
        (r.pos_m - Vector2::new(20.0, 0.0)).norm() < 1e-6,
        "line end after 38 s: {:?}",
        r.pos_m
    );
    assert!(v.pending_trajectory().is_none());
    assert_eq!(v.trajectory_revision(), 2);
}

#[test]
fn rest_trajectory_over_limit_refused() {
    let mut v = vehicle();
    let mut spec = serde_json::to_value(line_spec(20.0)).unwrap();
    spec["speed_m_s"] = serde_json::json!(10.0);
    let spec: TrajectorySpec = serde_json::from_value(spec).unwrap();
    assert!(v.upload_trajectory(0.0, spec).is_err());
    assert!(v.pending_trajectory().is_none());
}

#[test]
fn mission_start_takes_over_from_rest_trajectory() {
    let mut v = vehicle();
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(0.0, 10.0)])
        .unwrap();
    v.upload_trajectory(0.0, line_spec(20.0)).unwrap();
    v.start_trajectory(0.0).unwrap();
    v.start_mission(0.0, None).unwrap();
    assert!(v.active_trajectory().is_none());
    v.arm(0.0, false).unwrap();
    fly(&mut v, 0.0, 60.0, 0.1);
    assert_eq!(reached(&v), vec![0]);
}

#[test]
fn ident_is_refused_disarmed_with_the_reason() {
    let mut v = vehicle();
    let e = v.start_ident(0.5).unwrap_err();
    assert!(matches!(e, VehicleError::NotNow(_)));
    assert_eq!(e.to_string(), "Identification refused: disarmed");
    assert!(
        texts(&v)
            .iter()
            .any(|t| t == "Identification refused: disarmed")
    );
    assert!(v.ident_command().is_none());
}

#[test]
fn ident_runs_open_loop_in_guided_and_any_mode_change_stops_it() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.start_ident(0.0).unwrap();
    assert_eq!(v.mode(), Mode::Guided);
    v.observe(0.02, &healthy_at(0.0, 0.0));
    let c = v.ident_command().expect("a thrust command");
    assert_eq!(c.phase, crate::ident::IdentPhase::SurgeStep);
    assert!(c.left_n > 0.0 && c.right_n > 0.0);
    assert!(v.reference_at(0.02).is_none(), "open loop: no reference");
    // SET_MODE GUIDED again is a mode change too: stopped at once.
    v.set_mode(0.03, Mode::Guided).unwrap();
    assert!(v.ident_command().is_none() && !v.ident_active());
    assert!(
        texts(&v)
            .iter()
            .any(|t| t == "Identification stopped: mode change")
    );
    v.observe(0.04, &healthy_at(0.0, 0.0));
    assert!(v.ident_command().is_none());
    assert!(v.reference_at(0.04).is_some(), "GUIDED station-keeps");
    // Restarted, then HOLD: motors neutral.
    v.start_ident(0.05).unwrap();
    v.observe(0.06, &healthy_at(0.0, 0.0));
    assert!(v.ident_command().is_some());
    v.set_mode(0.07, Mode::Hold).unwrap();
    assert!(v.ident_command().is_none());
    assert!(v.reference_at(0.07).is_none());
    // From HOLD it starts again (in GUIDED); disarming stops it.
    v.start_ident(0.08).unwrap();
    assert_eq!(v.mode(), Mode::Guided);
    v.observe(0.09, &healthy_at(0.0, 0.0));
    v.disarm(0.1, false).unwrap();
    assert!(v.ident_command().is_none() && !v.ident_active());
}

#[test]
fn fence_trips_during_ident_and_stops_it() {
    let mut v = vehicle();
    square_fence(&mut v, 20.0);
    v.param_set(0.0, "FENCE_ENABLE", 1.0).unwrap();
    v.param_set(0.0, "FENCE_ACTION", 2.0).unwrap(); // HOLD
    v.arm(0.0, false).unwrap();
    v.start_ident(0.0).unwrap();
    v.observe(1.0, &healthy_at(10.0, 0.0));
    assert!(v.ident_command().is_some());
    v.observe(2.0, &healthy_at(19.5, 0.0)); // within FENCE_MARGIN 2 m
    assert!(v.failsafes().fence);
    assert_eq!(v.mode(), Mode::Hold);
    assert!(v.ident_command().is_none() && !v.ident_active());
}

#[test]
fn a_lost_gcs_with_report_only_still_stops_ident() {
    let mut v = vehicle();
    v.param_set(0.0, "FS_GCS_ENABLE", 1.0).unwrap();
    v.param_set(0.0, "FS_ACTION", 0.0).unwrap(); // report only
    v.gcs_heartbeat(0.0);
    v.arm(0.0, false).unwrap();
    v.start_ident(0.0).unwrap();
    v.observe(0.5, &healthy_at(0.0, 0.0));
    assert!(v.ident_command().is_some());
    let timeout = f64::from(v.param_get("FS_TIMEOUT").unwrap());
    v.observe(timeout + 1.0, &healthy_at(0.0, 0.0));
    assert!(v.failsafes().gcs);
    assert!(
        v.ident_command().is_none(),
        "open loop never outlives a failsafe"
    );
}

fn on_battery(volts: f64) -> Observation {
    Observation {
        battery: Some(Battery {
            voltage_v: volts,
            current_a: Some(10.0),
            consumed_mah: None,
            remaining_pct: Some(20),
        }),
        ..healthy_at(0.0, 0.0)
    }
}

#[test]
fn low_battery_failsafe_waits_for_the_timer_holds_and_stays_latched_while_armed() {
    let mut v = vehicle();
    v.param_set(0.0, "BATT_LOW_VOLT", 22.0).unwrap();
    v.param_set(0.0, "BATT_LOW_TIMER", 2.0).unwrap();
    v.param_set(0.0, "BATT_FS_LOW_ACT", 2.0).unwrap(); // Hold
    v.observe(0.0, &on_battery(25.0));
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    // A sag below the threshold shorter than the timer is not a failsafe.
    v.observe(1.0, &on_battery(21.5));
    v.observe(2.9, &on_battery(21.5));
    v.observe(3.0, &on_battery(23.0));
    assert!(!v.failsafes().battery);
    v.observe(4.0, &on_battery(21.8));
    v.observe(5.9, &on_battery(21.8));
    assert!(!v.failsafes().battery, "1.9 s below: not yet");
    v.observe(6.0, &on_battery(21.8));
    assert!(v.failsafes().battery, "2 s below BATT_LOW_VOLT");
    assert_eq!(v.mode(), Mode::Hold);
    assert!(
        texts(&v)
            .iter()
            .any(|t| t.contains("battery low 21.80 V") && t.contains("HOLD")),
        "{:?}",
        texts(&v)
    );
    // The thrust stops, the voltage recovers: still latched while armed.
    v.observe(7.0, &on_battery(23.5));
    assert!(v.failsafes().battery);
    v.disarm(7.0, false).unwrap();
    v.observe(7.1, &on_battery(23.5));
    assert!(
        !v.failsafes().battery,
        "cleared once disarmed with the voltage back"
    );
    // Arming below the threshold is refused.
    v.observe(8.0, &on_battery(21.0));
    let e = v.arm(8.0, false).unwrap_err();
    assert!(e.to_string().contains("below BATT_LOW_VOLT"), "{e}");
}

#[test]
fn battery_failsafe_is_off_with_batt_low_volt_zero_and_none_reports_only() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Loiter).unwrap();
    v.observe(0.0, &on_battery(1.0));
    v.observe(60.0, &on_battery(1.0));
    assert!(
        !v.failsafes().battery,
        "BATT_LOW_VOLT 0 is off (the default)"
    );
    v.param_set(60.0, "BATT_LOW_VOLT", 22.0).unwrap();
    v.observe(61.0, &on_battery(1.0));
    v.observe(72.0, &on_battery(1.0));
    assert!(v.failsafes().battery);
    assert_eq!(
        v.mode(),
        Mode::Loiter,
        "BATT_FS_LOW_ACT 0 (default): report only"
    );
}

#[test]
fn kill_switch_open_refuses_arming_and_is_announced() {
    let mut v = vehicle();
    let closed = Observation {
        kill_switch: Some(true),
        ..healthy_at(0.0, 0.0)
    };
    let open = Observation {
        kill_switch: Some(false),
        ..healthy_at(0.0, 0.0)
    };
    v.observe(0.0, &closed);
    assert!(v.status().sensors.motors);
    v.observe(1.0, &open);
    assert!(!v.status().sensors.motors);
    let e = v.arm(1.0, false).unwrap_err();
    assert!(e.to_string().contains("kill switch off"), "{e}");
    v.observe(2.0, &closed);
    v.arm(2.0, false).unwrap();
    let t = texts(&v);
    assert!(t.iter().any(|t| t.starts_with("Kill switch off")), "{t:?}");
    assert!(t.iter().any(|t| t.starts_with("Kill switch on")), "{t:?}");
}

fn do_item(command: u16, p1: f32, p2: f32) -> MissionItem {
    MissionItem {
        command,
        frame: 2,
        params: [p1, p2, 0.0, 0.0],
        autocontinue: true,
        ..Default::default()
    }
}

fn start_auto(v: &mut Vehicle, items: Vec<MissionItem>) {
    v.replace_mission(0.0, MissionType::Mission, items).unwrap();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Auto).unwrap();
}

/// Time of the first MISSION_ITEM_REACHED of `seq`.
fn reached_at(v: &Vehicle, seq: u16) -> Option<f64> {
    v.events_since(0)
        .0
        .into_iter()
        .find(|e| matches!(e.kind, EventKind::MissionItemReached { seq: s } if s == seq))
        .map(|e| e.t_s)
}

#[test]
fn waypoint_hold_time_stops_the_boat_there_for_param1_seconds() {
    let run = |until: f64| {
        let mut v = vehicle();
        let mut wp = wp_ne(10.0, 0.0);
        wp.params[0] = 15.0;
        start_auto(&mut v, vec![wp, wp_ne(10.0, 10.0)]);
        fly(&mut v, 0.0, until, 0.1);
        v
    };
    let v = run(120.0);
    let t0 = reached_at(&v, 0).expect("first waypoint reached");
    let t1 = reached_at(&v, 1).expect("second waypoint reached");
    assert!(
        t1 - t0 >= 15.0,
        "reached seq 0 at {t0:.1} s, seq 1 at {t1:.1} s: less than the 15 s hold"
    );
    // Midway through the hold: on the waypoint, at rest, item 0 current.
    let v = run(t0 + 7.5);
    let r = v.reference_at(t0 + 7.5).unwrap();
    // Within the 1e-7 degree rounding of the item's position.
    assert!(
        (r.pos_m - Vector2::new(10.0, 0.0)).norm() < 0.02,
        "{:?}",
        r.pos_m
    );
    assert!(r.vel_m_s.norm() < 1e-9);
    assert_eq!(v.mission_progress().current_seq, 0);
}

#[test]
fn do_jump_repeats_its_target_the_given_number_of_times() {
    let mut v = vehicle();
    // Wire seqs: 1 = A, 2 = B, 3 = jump to 1 twice, 4 = C.
    start_auto(
        &mut v,
        vec![
            wp_ne(5.0, 0.0),
            wp_ne(5.0, 5.0),
            do_item(mission::cmd::DO_JUMP, 1.0, 2.0),
            wp_ne(0.0, 5.0),
        ],
    );
    fly(&mut v, 0.0, 300.0, 0.1);
    assert_eq!(reached(&v), vec![0, 1, 0, 1, 0, 1, 3]);
    assert_eq!(v.mission_progress().state, MissionState::Complete);
}

#[test]
fn do_jump_target_must_exist() {
    let mut v = vehicle();
    let r = v.replace_mission(
        0.0,
        MissionType::Mission,
        vec![wp_ne(5.0, 0.0), do_item(mission::cmd::DO_JUMP, 7.0, 1.0)],
    );
    assert!(matches!(
        r,
        Err(MissionError::InvalidParam {
            seq: 1,
            param: 1,
            ..
        })
    ));
}

#[test]
fn nav_delay_holds_position_for_its_delay() {
    let mut v = vehicle();
    start_auto(
        &mut v,
        vec![
            wp_ne(5.0, 0.0),
            do_item(mission::cmd::NAV_DELAY, 20.0, 0.0),
            wp_ne(10.0, 0.0),
        ],
    );
    fly(&mut v, 0.0, 150.0, 0.1);
    let t0 = reached_at(&v, 0).unwrap();
    let t2 = reached_at(&v, 2).unwrap();
    // 5 m at WP_SPEED takes at least 5 m / WP_SPEED; the delay adds 20 s.
    let wp_speed = f64::from(v.param_get("WP_SPEED").unwrap());
    assert!(
        t2 - t0 >= 20.0 + 5.0 / wp_speed,
        "seq 0 at {t0:.1} s, seq 2 at {t2:.1} s"
    );
    assert_eq!(v.mission_progress().state, MissionState::Complete);
}

#[test]
fn nav_delay_time_of_day_refused() {
    let v = vehicle();
    let r = v.check_mission_item(
        0,
        &do_item(mission::cmd::NAV_DELAY, -1.0, 0.0),
        MissionType::Mission,
    );
    assert!(matches!(
        r,
        Err(MissionError::InvalidParam { param: 1, .. })
    ));
}

#[test]
fn condition_delay_defers_the_following_speed_change() {
    // Runs the mission to `at` and gives the path speed then, and when seq 0 was reached.
    let run = |at: f64| {
        let mut v = vehicle();
        start_auto(
            &mut v,
            vec![
                wp_ne(5.0, 0.0),
                do_item(mission::cmd::CONDITION_DELAY, 10.0, 0.0),
                do_item(mission::cmd::DO_CHANGE_SPEED, 1.0, 2.0),
                wp_ne(80.0, 0.0),
            ],
        );
        fly(&mut v, 0.0, at, 0.1);
        (v.path_speed_m_s(), reached_at(&v, 0))
    };
    let wp_speed = f64::from(vehicle().param_get("WP_SPEED").unwrap());
    assert!(wp_speed < 2.0);
    let t0 = run(60.0).1.expect("seq 0 reached");
    assert_eq!(run(t0 + 9.0).0, wp_speed, "before the delay: WP_SPEED");
    assert_eq!(run(t0 + 10.5).0, 2.0, "after the delay: the new speed");
}

#[test]
fn change_speed_minus_one_keeps_and_minus_two_restores_the_default() {
    let mut v = vehicle();
    let wp_speed = f64::from(v.param_get("WP_SPEED").unwrap());
    v.change_speed(0.0, 1.5).unwrap();
    assert_eq!(v.path_speed_m_s(), 1.5);
    v.change_speed(0.0, -1.0).unwrap();
    assert_eq!(v.path_speed_m_s(), 1.5, "-1: no change");
    v.change_speed(0.0, -2.0).unwrap();
    assert_eq!(v.path_speed_m_s(), wp_speed, "-2: the default");
    assert!(matches!(
        v.change_speed(0.0, -3.0),
        Err(VehicleError::Denied(_))
    ));
    // The same in a mission item.
    let mut v = vehicle();
    v.change_speed(0.0, 1.5).unwrap();
    start_auto(
        &mut v,
        vec![
            do_item(mission::cmd::DO_CHANGE_SPEED, 1.0, -1.0),
            wp_ne(5.0, 0.0),
            do_item(mission::cmd::DO_CHANGE_SPEED, 1.0, -2.0),
            wp_ne(10.0, 0.0),
        ],
    );
    fly(&mut v, 0.0, 1.0, 0.1);
    assert_eq!(v.path_speed_m_s(), 1.5);
    fly(&mut v, 1.0, 100.0, 0.1);
    assert_eq!(v.path_speed_m_s(), wp_speed);
}

#[test]
fn set_current_reset_restarts_jump_counters_and_a_completed_mission() {
    let mut v = vehicle();
    start_auto(
        &mut v,
        vec![
            wp_ne(5.0, 0.0),
            do_item(mission::cmd::DO_JUMP, 1.0, 1.0),
            wp_ne(5.0, 5.0),
        ],
    );
    let t = fly(&mut v, 0.0, 200.0, 0.1);
    assert_eq!(reached(&v), vec![0, 0, 2]);
    assert_eq!(v.mission_progress().state, MissionState::Complete);
    // Without reset the jump is used up: item 0, then straight to item 2.
    v.set_current_reset(t, Some(0), false).unwrap();
    let t = fly(&mut v, t, t + 200.0, 0.1);
    assert_eq!(reached(&v), vec![0, 0, 2, 0, 2]);
    // With reset the jump runs again.
    v.set_current_reset(t, Some(0), true).unwrap();
    fly(&mut v, t, t + 300.0, 0.1);
    assert_eq!(reached(&v), vec![0, 0, 2, 0, 2, 0, 0, 2]);
}

#[test]
fn plan_ids_differ_per_type_change_with_content_and_zero_when_empty() {
    let mut v = vehicle();
    assert_eq!(v.plan_id(MissionType::Mission), 0);
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(5.0, 0.0)])
        .unwrap();
    let a = v.plan_id(MissionType::Mission);
    assert_ne!(a, 0);
    assert_eq!(v.plan_id(MissionType::Fence), 0);
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(6.0, 0.0)])
        .unwrap();
    assert_ne!(v.plan_id(MissionType::Mission), a);
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(5.0, 0.0)])
        .unwrap();
    assert_eq!(v.plan_id(MissionType::Mission), a, "same content, same id");
}

#[test]
fn stored_plans_restore_mission_fence_and_home() {
    let mut v = vehicle();
    v.replace_mission(0.0, MissionType::Mission, vec![wp_ne(5.0, 0.0)])
        .unwrap();
    square_fence(&mut v, 50.0);
    v.set_home(0.0, Some(geo(3.0, 4.0))).unwrap();
    let stored = v.stored_plans();
    let json = serde_json::to_string(&stored).unwrap();
    let mut w = vehicle();
    w.restore_plans(0.0, serde_json::from_str(&json).unwrap())
        .unwrap();
    assert_eq!(
        w.mission(MissionType::Mission),
        v.mission(MissionType::Mission)
    );
    assert_eq!(w.mission(MissionType::Fence), v.mission(MissionType::Fence));
    assert_eq!(w.home(), v.home());
    assert_eq!(w.fence(), v.fence());
    assert_eq!(
        w.plan_id(MissionType::Mission),
        v.plan_id(MissionType::Mission)
    );
}

#[test]
fn same_guided_target_streamed_at_10_hz_keeps_the_plan() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    let target = geo(0.0, 30.0);
    v.guided_goto(0.0, target, true).unwrap();
    let mut t = 0.0;
    let mut pos = Vector2::zeros();
    v.observe(t, &healthy_at(0.0, 0.0));
    let t0 = v.plan().unwrap().t0_s;
    while t < 10.0 {
        t += 0.1;
        v.guided_goto(t, target, false).unwrap();
        if let Some(r) = v.reference_at(t) {
            pos = r.pos_m;
        }
        v.observe(t, &healthy_at(pos.x, pos.y));
    }
    assert_eq!(v.plan().unwrap().t0_s, t0, "not replanned");
    let speed = v.reference_at(t).unwrap().vel_m_s.norm();
    assert!(
        speed > 0.5,
        "still cruising at {speed} m/s, not restarted from rest"
    );
}

#[test]
fn moving_guided_target_keeps_the_reference_velocity_continuous() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.guided_goto(0.0, geo(0.0, 30.0), true).unwrap();
    let mut t = 0.0;
    let mut pos = Vector2::zeros();
    v.observe(t, &healthy_at(0.0, 0.0));
    let accel = f64::from(v.param_get("WP_ACCEL").unwrap());
    let mut last_vel: Option<Vector2<f64>> = None;
    let mut worst = 0.0_f64;
    let mut peak = 0.0_f64;
    let dt = 0.1;
    while t < 40.0 {
        t += dt;
        // The target creeps north at 0.3 m/s: a new target every tick.
        v.guided_goto(t, geo(0.3 * t, 30.0), false).unwrap();
        v.observe(t, &healthy_at(pos.x, pos.y));
        let r = v.reference_at(t).unwrap();
        pos = r.pos_m;
        if let Some(lv) = last_vel {
            worst = worst.max((r.vel_m_s - lv).norm() / dt);
        }
        peak = peak.max(r.vel_m_s.norm());
        last_vel = Some(r.vel_m_s);
    }
    // Velocity changes no faster than the blend and path accelerations allow
    // (a restart from rest would jump by the cruise speed in one tick).
    assert!(
        worst <= 2.5 * accel,
        "largest velocity change {worst:.2} m/s² over WP_ACCEL {accel:.2}"
    );
    // Not crawling: a replan every tick still reaches the cruise speed.
    let wp_speed = f64::from(v.param_get("WP_SPEED").unwrap());
    assert!(
        peak > 0.9 * wp_speed,
        "peak {peak:.2} m/s, WP_SPEED {wp_speed:.2}"
    );
    // And it got there: near the target at the end.
    let end = geo(0.3 * t, 30.0);
    let end_ne = deps::to_ne(&ORIGIN, &end).unwrap();
    assert!((pos - end_ne).norm() < 3.0, "{pos:?} vs {end_ne:?}");
}

#[test]
fn guided_velocity_target_is_driven_then_times_out_to_rest() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    v.set_mode(0.0, Mode::Guided).unwrap();
    let want = Vector2::new(0.0, 0.8);
    // Refreshed at 10 Hz for 30 s: reached (faded in from rest) and held.
    let mut t = 0.0;
    let mut pos = Vector2::zeros();
    while t < 30.0 {
        v.guided_velocity(t, want).unwrap();
        t += 0.1;
        v.observe(t, &healthy_at(pos.x, pos.y));
        pos = v.reference_at(t).unwrap().pos_m;
    }
    let r = v.reference_at(t).unwrap();
    assert!((r.vel_m_s - want).norm() < 1e-6, "{:?}", r.vel_m_s);
    // No refresh: after GUIDED_VEL_TIMEOUT_S the boat slows to rest.
    let t = fly(&mut v, t, t + 20.0, 0.1);
    let r = v.reference_at(t).unwrap();
    assert!(r.vel_m_s.norm() < 1e-6, "at rest, {:?}", r.vel_m_s);
    assert!(texts(&v).iter().any(|s| s.contains("timed out")));
}

#[test]
fn manual_control_drives_the_thrusters_in_manual_only_and_times_out() {
    let mut v = vehicle();
    v.arm(0.0, false).unwrap();
    assert_eq!(v.mode(), Mode::Manual);
    // Full throttle, no yaw: both thrusters at full forward thrust.
    v.manual_control(0.0, 1.0, 0.0).unwrap();
    let fwd = v.model().thrust_fwd_max_n;
    assert_eq!(v.manual_thrust(0.1), Some([fwd, fwd]));
    // Half throttle, yaw right: left more than right (clockwise turn).
    v.manual_control(0.2, 0.5, 0.25).unwrap();
    let [l, r] = v.manual_thrust(0.3).unwrap();
    assert!((l - fwd * 0.75 * 0.75).abs() < 1e-9 && (r - fwd * 0.25 * 0.25).abs() < 1e-9);
    // Input older than MANUAL_TIMEOUT_S: neutral.
    assert_eq!(v.manual_thrust(0.2 + MANUAL_TIMEOUT_S + 0.01), None);
    // Disarmed: neutral.
    v.manual_control(1.0, 1.0, 0.0).unwrap();
    v.disarm(1.0, false).unwrap();
    assert_eq!(v.manual_thrust(1.1), None);
    // Other modes refuse it.
    v.set_mode(1.2, Mode::Loiter).unwrap();
    assert!(matches!(
        v.manual_control(1.3, 1.0, 0.0),
        Err(VehicleError::NotNow(_))
    ));
}

#[test]
fn prearm_failure_is_reported_every_30_s_while_disarmed() {
    let mut v = vehicle();
    let mut o = healthy_at(0.0, 0.0);
    o.board_alive = false;
    let mut t = 0.0;
    while t < 65.0 {
        t += 0.5;
        v.observe(t, &o);
    }
    let n = texts(&v)
        .iter()
        .filter(|s| s.starts_with("PreArm: board not responding"))
        .count();
    assert_eq!(
        n,
        3,
        "at the first failure, then every 30 s: {:?}",
        texts(&v)
    );
}

/// The STATUSTEXTs after `cursor` that are not the periodic "PreArm:"
/// reports, and the new cursor.
fn texts_after(v: &Vehicle, cursor: u64) -> (Vec<String>, u64) {
    let (events, next) = v.events_since(cursor);
    let texts = events
        .into_iter()
        .filter_map(|e| match e.kind {
            EventKind::StatusText { text, .. } if !text.starts_with("PreArm:") => Some(text),
            _ => None,
        })
        .collect();
    (texts, next)
}

/// Observes `obs` for `n` ticks of 0.1 s from `t`; returns the next time.
fn hold_obs(v: &mut Vehicle, t: f64, n: usize, obs: &Observation) -> f64 {
    for k in 0..n {
        v.observe(t + 0.1 * k as f64, obs);
    }
    t + 0.1 * n as f64
}

/// Every failsafe announces its raise once (the texts ground stations
/// show), takes its action once, and announces its clear once, however
/// many ticks the condition lasts.
#[test]
fn each_failsafe_announces_raise_and_clear_once_with_its_text() {
    let armed_loiter = || {
        let mut v = vehicle();
        v.arm(0.0, false).unwrap();
        v.set_mode(0.0, Mode::Loiter).unwrap();
        v.observe(0.1, &healthy_at(0.0, 0.0));
        let c = v.latest_event_seq();
        (v, c)
    };
    let ok = healthy_at(0.0, 0.0);

    // Board lost, then back.
    let (mut v, c) = armed_loiter();
    let lost = Observation {
        board_alive: false,
        ..ok
    };
    let t = hold_obs(&mut v, 1.0, 5, &lost);
    hold_obs(&mut v, t, 5, &ok);
    let (got, _) = texts_after(&v, c);
    assert_eq!(
        got,
        [
            "Failsafe: board lost, motors neutral",
            "Mode HOLD",
            "Board link restored"
        ]
    );

    // IMU stale, then back.
    let (mut v, c) = armed_loiter();
    let mut stale = ok;
    stale.nav.health = Some(NavHealth::Stale {
        input: NavInput::Imu,
        age_s: 0.5,
    });
    let t = hold_obs(&mut v, 1.0, 5, &stale);
    hold_obs(&mut v, t, 5, &ok);
    let (got, _) = texts_after(&v, c);
    assert_eq!(
        got,
        [
            "Failsafe: sensors lost, motors neutral",
            "Mode HOLD",
            "Sensors restored"
        ]
    );

    // Position uncertainty above FS_EKF_THRESH, then below.
    let (mut v, c) = armed_loiter();
    let thresh = f64::from(v.param_get("FS_EKF_THRESH").unwrap());
    let mut vague = ok;
    vague.nav.position_std_m = Some(thresh * 1.5);
    let t = hold_obs(&mut v, 1.0, 5, &vague);
    hold_obs(&mut v, t, 5, &ok);
    let (got, _) = texts_after(&v, c);
    assert_eq!(
        got,
        [
            format!("Failsafe: EKF position uncertainty above {thresh:.2} m, HOLD").as_str(),
            "Mode HOLD",
            "EKF failsafe cleared"
        ]
    );

    // Ground station lost with FS_ACTION = RTL, then heard again.
    let (mut v, _) = armed_loiter();
    v.param_set(0.1, "FS_ACTION", 1.0).unwrap();
    v.gcs_heartbeat(0.1);
    let c = v.latest_event_seq();
    let timeout = f64::from(v.param_get("FS_TIMEOUT").unwrap());
    let t = hold_obs(&mut v, timeout + 1.0, 5, &ok);
    v.gcs_heartbeat(t);
    hold_obs(&mut v, t, 5, &ok);
    let (got, _) = texts_after(&v, c);
    assert_eq!(
        got,
        ["Failsafe: GCS, RTL", "Mode RTL", "GCS failsafe cleared"]
    );
    // Disarmed it only reports.
    let mut v = vehicle();
    v.gcs_heartbeat(0.0);
    let c = v.latest_event_seq();
    hold_obs(&mut v, timeout + 1.0, 5, &ok);
    assert_eq!(texts_after(&v, c).0, ["Failsafe: GCS lost, continuing"]);

    // Fence: disarmed a report; armed FENCE_ACTION = HOLD.
    let mut v = vehicle();
    square_fence(&mut v, 20.0);
    v.param_set(0.0, "FENCE_ENABLE", 1.0).unwrap();
    v.param_set(0.0, "FENCE_ACTION", 2.0).unwrap();
    let c = v.latest_event_seq();
    let t = hold_obs(&mut v, 1.0, 5, &healthy_at(50.0, 0.0));
    let t = hold_obs(&mut v, t, 5, &ok);
    assert_eq!(
        texts_after(&v, c).0,
        ["Fence breached", "Fence breach cleared"]
    );
    assert_eq!(v.fence_breaches().0, 1);
    v.arm(t, false).unwrap();
    v.set_mode(t, Mode::Loiter).unwrap();
    let c = v.latest_event_seq();
    hold_obs(&mut v, t + 1.0, 5, &healthy_at(19.5, 0.0));
    assert_eq!(
        texts_after(&v, c).0,
        ["Failsafe: fence breach, HOLD", "Mode HOLD"]
    );
    assert_eq!(v.fence_breaches().0, 2);

    // Collision: latched in HOLD, cleared silently.
    let (mut v, c) = armed_loiter();
    let hit = Observation {
        collision: true,
        ..ok
    };
    let t = hold_obs(&mut v, 1.0, 3, &hit);
    let t = hold_obs(&mut v, t, 3, &ok);
    assert!(v.failsafes().collision, "latched while armed in HOLD");
    v.disarm(t, false).unwrap();
    hold_obs(&mut v, t, 2, &ok);
    assert!(!v.failsafes().collision);
    assert_eq!(
        texts_after(&v, c).0,
        [
            "Failsafe: collision, motors neutral, HOLD",
            "Mode HOLD",
            "Disarming motors"
        ]
    );

    // Low battery while disarmed: reported, cleared when the voltage is back.
    let mut v = vehicle();
    v.param_set(0.0, "BATT_LOW_VOLT", 22.0).unwrap();
    v.param_set(0.0, "BATT_LOW_TIMER", 0.5).unwrap();
    let c = v.latest_event_seq();
    let t = hold_obs(&mut v, 1.0, 10, &on_battery(21.0));
    hold_obs(&mut v, t, 5, &on_battery(25.0));
    assert_eq!(
        texts_after(&v, c).0,
        [
            "Failsafe: battery low 21.00 V < BATT_LOW_VOLT 22.00 V",
            "Battery failsafe cleared"
        ]
    );
}
