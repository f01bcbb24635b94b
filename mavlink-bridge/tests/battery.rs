//! The board's battery and kill switch as ground stations see them:
//! SYS_STATUS voltage/current/remaining, BATTERY_STATUS, motor-output health.

use autopilot::vehicle::{Battery, Observation};
use mavlink::MessageData;
use mavlink::dialects::common::*;
use mavlink_bridge::gcs::{Service, ServiceConfig};

mod common;
use common::*;

fn sys_status(s: &Service, t: f64) -> SYS_STATUS_DATA {
    match s.stream_message(t, SYS_STATUS_DATA::ID).pop() {
        Some(MavMessage::SYS_STATUS(m)) => m,
        other => panic!("SYS_STATUS expected, got {other:?}"),
    }
}

fn battery_status(s: &Service, t: f64) -> BATTERY_STATUS_DATA {
    match s.stream_message(t, BATTERY_STATUS_DATA::ID).pop() {
        Some(MavMessage::BATTERY_STATUS(m)) => m,
        other => panic!("BATTERY_STATUS expected, got {other:?}"),
    }
}

#[test]
fn battery_from_the_board_fills_sys_status_and_battery_status() {
    let v = vehicle();
    let s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    // Without a battery monitor: every field "unknown" as MAVLink defines it.
    let m = sys_status(&s, 0.5);
    assert_eq!(
        (m.voltage_battery, m.current_battery, m.battery_remaining),
        (u16::MAX, -1, -1)
    );
    let b = battery_status(&s, 0.5);
    assert_eq!(b.voltages, [u16::MAX; 10]);
    assert_eq!(
        (b.current_battery, b.current_consumed, b.battery_remaining),
        (-1, -1, -1)
    );

    v.with(|v| {
        v.observe(
            1.0,
            &Observation {
                battery: Some(Battery {
                    voltage_v: 25.834,
                    current_a: Some(12.345),
                    consumed_mah: Some(1234.4),
                    remaining_pct: Some(57),
                }),
                ..healthy(0.0, 0.0)
            },
        )
    });
    let m = sys_status(&s, 1.5);
    assert_eq!(m.voltage_battery, 25_834, "mV");
    assert_eq!(m.current_battery, 1_235, "cA");
    assert_eq!(m.battery_remaining, 57);
    let b = battery_status(&s, 1.5);
    assert_eq!(b.voltages[0], 25_834, "the pack in cell 0");
    assert!(b.voltages[1..].iter().all(|&c| c == u16::MAX));
    assert_eq!(b.current_battery, 1_235);
    assert_eq!(b.current_consumed, 1_234);
    assert_eq!(b.battery_remaining, 57);
}

#[test]
fn an_open_kill_switch_shows_motor_outputs_unhealthy() {
    let v = vehicle();
    let s = Service::new(v.clone(), ServiceConfig::default(), 0.0);
    let motors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    assert!(
        sys_status(&s, 0.5)
            .onboard_control_sensors_health
            .contains(motors)
    );
    v.with(|v| {
        v.observe(
            1.0,
            &Observation {
                kill_switch: Some(false),
                ..healthy(0.0, 0.0)
            },
        )
    });
    let m = sys_status(&s, 1.5);
    assert!(!m.onboard_control_sensors_health.contains(motors));
    assert!(
        !m.onboard_control_sensors_health
            .contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK),
        "pre-arm fails while the switch is open"
    );
}
