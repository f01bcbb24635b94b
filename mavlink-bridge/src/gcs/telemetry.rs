//! Identity and telemetry: HEARTBEAT, AUTOPILOT_VERSION, PROTOCOL_VERSION,
//! AVAILABLE_MODES, CURRENT_MODE and the periodic streams with their rates.
//!
//! The vehicle presents itself as ArduPilot Rover on a boat frame
//! (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_SURFACE_BOAT): that is the identity
//! for which QGroundControl's APM plugin and MAVSDK name Rover's modes and
//! offer start-mission, RTL, pause and go-to.

use std::collections::BTreeMap;

use autopilot::vehicle::{MissionState, Mode, SystemState};
use mavlink::MessageData;
use mavlink::dialects::common::*;
use num_traits::FromPrimitive;

use super::Service;

/// Default stream rates: (message id, interval s). HEARTBEAT cannot be
/// switched off (its interval can be changed).
pub fn default_intervals() -> Vec<(u32, f64)> {
    vec![
        (HEARTBEAT_DATA::ID, 1.0),
        (SYS_STATUS_DATA::ID, 1.0),
        (GLOBAL_POSITION_INT_DATA::ID, 0.2),
        (LOCAL_POSITION_NED_DATA::ID, 0.2),
        (ATTITUDE_DATA::ID, 0.1),
        (GPS_RAW_INT_DATA::ID, 0.5),
        (VFR_HUD_DATA::ID, 0.25),
        (HOME_POSITION_DATA::ID, 5.0),
        (MISSION_CURRENT_DATA::ID, 1.0),
        (ACTUATOR_OUTPUT_STATUS_DATA::ID, 0.5),
        (NAMED_VALUE_FLOAT_DATA::ID, 0.5),
        (CURRENT_MODE_DATA::ID, 1.0),
        // QGC's APM plugin re-requests every stream when BATTERY_STATUS is
        // missing for 10 s (APMFirmwarePlugin::adjustIncomingMavlinkMessage).
        (BATTERY_STATUS_DATA::ID, 1.0),
        (NAV_CONTROLLER_OUTPUT_DATA::ID, 0.5),
        (SERVO_OUTPUT_RAW_DATA::ID, 0.5),
        (EXTENDED_SYS_STATE_DATA::ID, 1.0),
        (SYSTEM_TIME_DATA::ID, 5.0),
        (FENCE_STATUS_DATA::ID, 1.0),
        (POSITION_TARGET_GLOBAL_INT_DATA::ID, 0.5),
    ]
}

/// Messages a stream can carry (REQUEST_MESSAGE and SET_MESSAGE_INTERVAL accept these).
fn streamable(id: u32) -> bool {
    default_intervals().iter().any(|(i, _)| *i == id) || id == MISSION_ITEM_REACHED_DATA::ID
}

/// Stream schedule of one link (one peer: a TCP client, a UDP source, a
/// serial port), as ArduPilot keeps one per channel: SET_MESSAGE_INTERVAL
/// and REQUEST_DATA_STREAM from a ground station change its own link only.
#[derive(Clone, Debug)]
pub(super) struct Streams {
    /// Interval per message, s; `None` = disabled.
    interval_s: BTreeMap<u32, Option<f64>>,
    next_s: BTreeMap<u32, f64>,
    /// Added to every stream interval (except HEARTBEAT's) when a radio
    /// reports its transmit buffer filling (RADIO_STATUS), s.
    slowdown_s: f64,
}

/// Most a radio's RADIO_STATUS can slow each stream: 2 s, as ArduPilot.
pub(super) const MAX_SLOWDOWN_S: f64 = 2.0;

/// Fastest stream rate accepted: 50 Hz.
const MIN_INTERVAL_S: f64 = 0.02;

impl Streams {
    pub(super) fn new(now_s: f64) -> Self {
        let interval_s = default_intervals()
            .into_iter()
            .map(|(i, s)| (i, Some(s)))
            .collect();
        // HEARTBEAT first at once; the rest staggered over the first 100 ms.
        let next_s = default_intervals()
            .into_iter()
            .enumerate()
            .map(|(k, (i, _))| (i, now_s + 0.01 * k as f64))
            .collect();
        Self {
            interval_s,
            next_s,
            slowdown_s: 0.0,
        }
    }

    /// Current RADIO_STATUS slowdown added to each stream interval, s.
    pub(super) fn slowdown_s(&self) -> f64 {
        self.slowdown_s
    }

    /// RADIO_STATUS from a telemetry radio on this link: adaptive software
    /// flow control on `txbuf`, the radio's free transmit buffer in percent.
    /// The steps are ArduPilot's (libraries/GCS_MAVLink/GCS_Common.cpp,
    /// GCS_MAVLINK::handle_radio_status): below 20 % slow down a lot
    /// (+60 ms), below 50 % a little (+20 ms), both while under 2 s; above
    /// 95 % speed up a lot (-40 ms) while over 200 ms, above 90 % a little
    /// (-20 ms) down to 0. SiK firmware sends RADIO_STATUS about once a
    /// second, so a full buffer reaches the 2 s cap in ~35 s.
    pub(super) fn radio_status(&mut self, txbuf: u8) {
        let s = &mut self.slowdown_s;
        // Steps in ms as integers, so repeated steps land on exact values.
        let mut ms = (*s * 1000.0).round() as i64;
        let max_ms = (MAX_SLOWDOWN_S * 1000.0) as i64;
        if txbuf < 20 && ms < max_ms {
            ms += 60;
        } else if txbuf < 50 && ms < max_ms {
            ms += 20;
        } else if txbuf > 95 && ms > 200 {
            ms -= 40;
        } else if txbuf > 90 && ms != 0 {
            ms -= 20;
        }
        *s = ms.max(0) as f64 * 1e-3;
    }

    /// Messages due at `now_s`; reschedules them.
    pub(super) fn due(&mut self, now_s: f64) -> Vec<u32> {
        let mut due = Vec::new();
        for (id, iv) in &self.interval_s {
            let Some(iv) = iv else { continue };
            let next = self.next_s.entry(*id).or_insert(now_s);
            if now_s >= *next {
                due.push(*id);
                // ArduPilot adds the slowdown to every interval but the
                // heartbeat's (the GCS must keep seeing the vehicle).
                let iv = if *id == HEARTBEAT_DATA::ID {
                    *iv
                } else {
                    iv + self.slowdown_s
                };
                // Keep the phase; skip missed periods after a stall.
                *next += iv;
                if *next < now_s {
                    *next = now_s + iv;
                }
            }
        }
        due
    }

    /// SET_MESSAGE_INTERVAL: `interval_us` -1 disables, 0 restores the default.
    pub(super) fn set_interval(
        &mut self,
        now_s: f64,
        id: u32,
        interval_us: f32,
    ) -> Result<(), String> {
        if !streamable(id) || id == MISSION_ITEM_REACHED_DATA::ID {
            return Err(format!("message {id} cannot be streamed"));
        }
        if !interval_us.is_finite() {
            return Err(format!("interval {interval_us} us invalid"));
        }
        let iv = if interval_us < -0.5 {
            if id == HEARTBEAT_DATA::ID {
                return Err("HEARTBEAT cannot be disabled".into());
            }
            None
        } else if interval_us < 0.5 {
            default_intervals()
                .iter()
                .find(|(i, _)| *i == id)
                .map(|(_, s)| *s)
        } else {
            Some((f64::from(interval_us) * 1e-6).max(MIN_INTERVAL_S))
        };
        self.interval_s.insert(id, iv);
        self.next_s.insert(id, now_s);
        Ok(())
    }

    /// MESSAGE_INTERVAL for GET_MESSAGE_INTERVAL.
    pub(super) fn message_interval(&self, id: u32) -> MavMessage {
        let interval_us = match self.interval_s.get(&id) {
            Some(Some(s)) => (s * 1e6) as i32,
            Some(None) => -1,
            None => 0,
        };
        MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us,
            message_id: id as u16,
        })
    }

    /// REQUEST_DATA_STREAM groups (MAV_DATA_STREAM): 0 all, 1 raw sensors,
    /// 2 extended status, 6 position, 10 extra1, 11 extra2, 12 extra3.
    pub(super) fn request_data_stream(&mut self, now_s: f64, group: u8, rate_hz: u16, start: bool) {
        let ids: Vec<u32> = match group {
            0 => default_intervals()
                .iter()
                .map(|(i, _)| *i)
                .filter(|i| *i != HEARTBEAT_DATA::ID)
                .collect(),
            1 => vec![GPS_RAW_INT_DATA::ID],
            // ArduPilot's EXTENDED_STATUS (and RC_CHANNELS for the servos).
            2 => vec![
                SYS_STATUS_DATA::ID,
                MISSION_CURRENT_DATA::ID,
                GPS_RAW_INT_DATA::ID,
                NAV_CONTROLLER_OUTPUT_DATA::ID,
                FENCE_STATUS_DATA::ID,
                POSITION_TARGET_GLOBAL_INT_DATA::ID,
            ],
            3 => vec![SERVO_OUTPUT_RAW_DATA::ID],
            // ArduPilot's EXTRA3 carries BATTERY_STATUS.
            6 => vec![GLOBAL_POSITION_INT_DATA::ID, LOCAL_POSITION_NED_DATA::ID],
            10 => vec![ATTITUDE_DATA::ID],
            11 => vec![VFR_HUD_DATA::ID],
            12 => vec![
                ACTUATOR_OUTPUT_STATUS_DATA::ID,
                NAMED_VALUE_FLOAT_DATA::ID,
                BATTERY_STATUS_DATA::ID,
                SYSTEM_TIME_DATA::ID,
                EXTENDED_SYS_STATE_DATA::ID,
            ],
            _ => Vec::new(),
        };
        for id in ids {
            let iv = if start && rate_hz > 0 {
                Some((1.0 / f64::from(rate_hz)).max(MIN_INTERVAL_S))
            } else {
                None
            };
            self.interval_s.insert(id, iv);
            self.next_s.insert(id, now_s);
        }
    }
}

/// A receiver fix older than this is reported as no fix, s.
const GNSS_STALE_S: f64 = 2.0;

/// UTC now, microseconds since the Unix epoch; 0 (unknown) when the clock
/// is before 2020 (a computer that has not set its clock).
fn unix_time_us() -> u64 {
    const Y2020_US: u64 = 1_577_836_800_000_000;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    if now < Y2020_US { 0 } else { now }
}

fn cd(rad: f64) -> u16 {
    (rad.rem_euclid(std::f64::consts::TAU).to_degrees() * 100.0).round() as u16 % 36000
}

/// The standard mode reported for `m`: none, as ArduPilot does. QGC (4.4 and
/// 5.0, StandardModes::gotMessage) replaces a mode's name by the standard
/// mode's ("Mission", "Safe Recovery", "Position"), and its APM plugin then
/// looks for "Auto", "RTL", "Hold" by name and fails.
fn standard_mode(_m: Mode) -> MavStandardMode {
    MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD
}

/// ArduPilot Rover's flight software version we report: QGC's APM plugin
/// picks its Rover parameter metadata by version (>= 4.2 is the newest it
/// has), MAVSDK does not look. The low byte is FIRMWARE_VERSION_TYPE_OFFICIAL.
pub const ROVER_VERSION: u32 = (4 << 24) | (5 << 16) | (7 << 8) | 255;

impl Service {
    /// Our HEARTBEAT.
    pub fn heartbeat(&self) -> MavMessage {
        let st = self.vehicle.lock().status();
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if st.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if st.mode.is_autonomous() {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        }
        if st.mode == Mode::Auto {
            base |= MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
        }
        if st.mode == Mode::Manual {
            base |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: st.mode.custom_mode(),
            mavtype: MavType::MAV_TYPE_SURFACE_BOAT,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: base,
            system_status: match st.system_state {
                SystemState::Standby => MavState::MAV_STATE_STANDBY,
                SystemState::Active => MavState::MAV_STATE_ACTIVE,
                SystemState::Critical => MavState::MAV_STATE_CRITICAL,
            },
            mavlink_version: 3,
        })
    }

    /// AUTOPILOT_VERSION: MISSION_FLOAT, MISSION_INT, COMMAND_INT, MAVLINK2,
    /// PARAM_FLOAT, PARAM_ENCODE_C_CAST, MISSION_FENCE, MISSION_RALLY (an
    /// empty list: downloads and empty uploads work, QGC keeps its rally
    /// tools), SET_POSITION_TARGET_GLOBAL_INT. No FTP bit: parameters go by
    /// the parameter protocol.
    pub fn autopilot_version(&self) -> MavMessage {
        type C = MavProtocolCapability;
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: C::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | C::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
            uid: 0x5553_5600_0000_0001,
            flight_sw_version: self.config.flight_sw_version,
            middleware_sw_version: 0,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: [0; 8],
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
            uid2: [0; 18],
        })
    }

    /// PROTOCOL_VERSION (REQUEST_MESSAGE 300): MAVLink 2 spoken (200),
    /// MAVLink 1 understood (100). The hashes are not known: zeros.
    pub fn protocol_version(&self) -> MavMessage {
        MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
            version: 200,
            min_version: 100,
            max_version: 200,
            spec_version_hash: [0; 8],
            library_version_hash: [0; 8],
        })
    }

    /// AVAILABLE_MODES: `index` 0 = all modes, else the 1-based index. The
    /// names are ArduRover's as QGC spells them ([`Mode::display_name`]).
    pub fn available_modes(&self, index: f32) -> Vec<MavMessage> {
        let n = Mode::ALL.len();
        let idx = if index.is_finite() {
            index.max(0.0) as usize
        } else {
            0
        };
        if idx > n {
            return Vec::new();
        }
        Mode::ALL
            .iter()
            .enumerate()
            .filter(|(i, _)| idx == 0 || *i + 1 == idx)
            .map(|(i, m)| {
                let mut name = [0u8; 35];
                let label = m.display_name();
                name[..label.len()].copy_from_slice(label.as_bytes());
                MavMessage::AVAILABLE_MODES(AVAILABLE_MODES_DATA {
                    custom_mode: m.custom_mode(),
                    properties: if *m == Mode::Auto || *m == Mode::Rtl {
                        MavModeProperty::MAV_MODE_PROPERTY_AUTO_MODE
                    } else {
                        MavModeProperty::empty()
                    },
                    number_modes: n as u8,
                    mode_index: (i + 1) as u8,
                    standard_mode: standard_mode(*m),
                    mode_name: name.into(),
                })
            })
            .collect()
    }

    /// The current value of a streamable message (empty when not one, or
    /// when there is nothing to report, e.g. no position yet).
    pub fn stream_message(&self, now_s: f64, id: u32) -> Vec<MavMessage> {
        let t_ms = self.time_boot_ms(now_s);
        let t_us = u64::from(t_ms) * 1000;
        if id == HEARTBEAT_DATA::ID {
            return vec![self.heartbeat()];
        }
        let v = self.vehicle.lock();
        let tel = v.telemetry();
        let obs = tel.observation;
        let est = obs.estimate;
        let geo = tel.position_geo;
        let msg = match id {
            SYS_STATUS_DATA::ID => {
                let st = v.status();
                let s = st.sensors;
                type S = MavSysStatusSensor;
                let present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_GPS
                    | S::MAV_SYS_STATUS_AHRS
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_GEOFENCE
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                let mut enabled = present;
                if !s.fence_enabled {
                    enabled.remove(S::MAV_SYS_STATUS_GEOFENCE);
                }
                if !st.armed {
                    enabled.remove(
                        S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                            | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION,
                    );
                }
                let mut health = S::empty();
                if s.imu {
                    health |= S::MAV_SYS_STATUS_SENSOR_3D_GYRO | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL;
                }
                if s.gnss {
                    health |= S::MAV_SYS_STATUS_SENSOR_GPS;
                }
                if s.estimator {
                    health |= S::MAV_SYS_STATUS_AHRS;
                }
                if s.motors {
                    health |= S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
                }
                if s.estimator && s.motors {
                    health |= S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                        | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION;
                }
                if s.fence_ok {
                    health |= S::MAV_SYS_STATUS_GEOFENCE;
                }
                if s.prearm_ok {
                    health |= S::MAV_SYS_STATUS_PREARM_CHECK;
                }
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: present,
                    onboard_control_sensors_enabled: enabled,
                    onboard_control_sensors_health: health,
                    load: 0,
                    voltage_battery: battery_mv(obs.battery.as_ref()),
                    current_battery: battery_ca(obs.battery.as_ref()),
                    drop_rate_comm: 0,
                    errors_comm: (self.link_errors + self.stats.parse_errors)
                        .min(u64::from(u16::MAX)) as u16,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                    battery_remaining: battery_pct(obs.battery.as_ref()),
                    onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
                    onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
                    onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
                })
            }
            GLOBAL_POSITION_INT_DATA::ID => {
                let (Some(s), Some(g)) = (est, geo) else {
                    return Vec::new();
                };
                let vel = s.velocity_ne();
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t_ms,
                    lat: (g.lat_deg * 1e7).round() as i32,
                    lon: (g.lon_deg * 1e7).round() as i32,
                    alt: (v.origin().alt_m * 1000.0) as i32,
                    relative_alt: 0,
                    vx: (vel.x * 100.0).round().clamp(-32767.0, 32767.0) as i16,
                    vy: (vel.y * 100.0).round().clamp(-32767.0, 32767.0) as i16,
                    vz: 0,
                    hdg: cd(s.psi_rad),
                })
            }
            LOCAL_POSITION_NED_DATA::ID => {
                let Some(s) = est else { return Vec::new() };
                let vel = s.velocity_ne();
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: t_ms,
                    x: s.north_m as f32,
                    y: s.east_m as f32,
                    z: 0.0,
                    vx: vel.x as f32,
                    vy: vel.y as f32,
                    vz: 0.0,
                })
            }
            ATTITUDE_DATA::ID => {
                let Some(s) = est else { return Vec::new() };
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: t_ms,
                    roll: 0.0,
                    pitch: 0.0,
                    yaw: autopilot::state::wrap_pi(s.psi_rad) as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: s.r_rad_s as f32,
                })
            }
            GPS_RAW_INT_DATA::ID => {
                // The receiver's own fix as the board reported it (GPS_INPUT):
                // fix type, satellites and HDOP as sent; a fix older than
                // GNSS_STALE_S is reported as no fix.
                let Some(g) = obs.gnss else {
                    return vec![MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                        time_usec: t_us,
                        fix_type: GpsFixType::GPS_FIX_TYPE_NO_GPS,
                        eph: u16::MAX,
                        epv: u16::MAX,
                        vel: u16::MAX,
                        cog: u16::MAX,
                        satellites_visible: u8::MAX,
                        ..Default::default()
                    })];
                };
                let fix = if g.age_s > GNSS_STALE_S {
                    GpsFixType::GPS_FIX_TYPE_NO_FIX
                } else {
                    GpsFixType::from_u8(g.fix_type).unwrap_or(GpsFixType::GPS_FIX_TYPE_NO_FIX)
                };
                let (vel, cog) = g.vel_ne_m_s.map_or((u16::MAX, u16::MAX), |[n, e]| {
                    (
                        (n.hypot(e) * 100.0).clamp(0.0, 65534.0) as u16,
                        cd(e.atan2(n)),
                    )
                });
                MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                    time_usec: t_us,
                    lat: (g.lat_deg * 1e7).round() as i32,
                    lon: (g.lon_deg * 1e7).round() as i32,
                    alt: (v.origin().alt_m * 1000.0) as i32,
                    // eph is HDOP * 100 (unitless), UINT16_MAX when unknown.
                    eph: g
                        .hdop
                        .map_or(u16::MAX, |h| (h * 100.0).round().clamp(0.0, 65534.0) as u16),
                    epv: u16::MAX,
                    vel,
                    cog,
                    fix_type: fix,
                    satellites_visible: g.satellites,
                    alt_ellipsoid: 0,
                    h_acc: g
                        .h_acc_m
                        .map_or(0, |a| (a * 1000.0).round().clamp(0.0, 4e9) as u32),
                    v_acc: 0,
                    vel_acc: 0,
                    hdg_acc: 0,
                    yaw: 0,
                })
            }
            NAV_CONTROLLER_OUTPUT_DATA::ID => {
                // Towards the path's next target; bearings in degrees.
                let (Some(s), Some(target)) = (est, v.nav_target_m()) else {
                    return Vec::new();
                };
                let to = target - s.position();
                let deg = |rad: f64| (cd(rad) / 100) as i16;
                let r = tel.reference;
                let nav_bearing = r
                    .filter(|r| r.vel_m_s.norm() > 1e-3)
                    .map_or(s.psi_rad, |r| r.vel_m_s.y.atan2(r.vel_m_s.x));
                let speed_error = r.map_or(0.0, |r| r.vel_m_s.norm() - tel.ground_speed_m_s);
                MavMessage::NAV_CONTROLLER_OUTPUT(NAV_CONTROLLER_OUTPUT_DATA {
                    nav_roll: 0.0,
                    nav_pitch: 0.0,
                    nav_bearing: deg(nav_bearing),
                    target_bearing: deg(to.y.atan2(to.x)),
                    wp_dist: to.norm().round().clamp(0.0, 65535.0) as u16,
                    alt_error: 0.0,
                    aspd_error: speed_error as f32,
                    // Lateral (sway) tracking error of the controlled point, m.
                    xtrack_error: obs.tracking_error_m.map_or(0.0, |e| e.y as f32),
                })
            }
            SERVO_OUTPUT_RAW_DATA::ID => {
                // Servo 1 left, servo 2 right thruster, as PWM: 1500 us
                // neutral, 1100..1900 us full reverse..forward (ArduPilot's
                // SERVOn_MIN/MAX defaults) of the board's normalised command.
                let m = v.model();
                let pwm = |t: f64| {
                    let c =
                        crate::board::thrust_to_command(t, m.thrust_fwd_max_n, m.thrust_rev_max_n);
                    (1500.0 + 400.0 * f64::from(c)).round() as u16
                };
                MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
                    time_usec: t_us as u32,
                    port: 0,
                    servo1_raw: pwm(obs.thrust_n[0]),
                    servo2_raw: pwm(obs.thrust_n[1]),
                    ..Default::default()
                })
            }
            EXTENDED_SYS_STATE_DATA::ID => {
                // Landed state UNDEFINED, as ArduPilot Rover: QGC's
                // Vehicle::_handleExtendedSysState would take ON_GROUND as
                // "not flying" and hide RTL and Pause on a moving boat.
                MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: MavLandedState::MAV_LANDED_STATE_UNDEFINED,
                })
            }
            SYSTEM_TIME_DATA::ID => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                // The computer's UTC (NTP- or GNSS-disciplined on the boat);
                // 0 = unknown when its clock is before 2020.
                time_unix_usec: unix_time_us(),
                time_boot_ms: t_ms,
            }),
            FENCE_STATUS_DATA::ID => {
                if !v.params().fence.enable {
                    return Vec::new(); // ArduPilot sends it only with the fence on
                }
                let (count, last) = v.fence_breaches();
                let breached = v.failsafes().fence;
                MavMessage::FENCE_STATUS(FENCE_STATUS_DATA {
                    breach_status: u8::from(breached),
                    breach_count: count,
                    breach_type: if breached {
                        FenceBreach::FENCE_BREACH_BOUNDARY
                    } else {
                        FenceBreach::FENCE_BREACH_NONE
                    },
                    breach_time: last.map_or(0, |t| self.time_boot_ms(t)),
                    // FENCE_ACTION acts by a mode change, not a velocity limit.
                    breach_mitigation: FenceMitigate::FENCE_MITIGATE_NONE,
                })
            }
            POSITION_TARGET_GLOBAL_INT_DATA::ID => {
                // GUIDED only, as ArduPilot Rover: the reference now.
                if v.mode() != Mode::Guided {
                    return Vec::new();
                }
                let Some(r) = tel.reference else {
                    return Vec::new();
                };
                let Some(g) = autopilot::vehicle::deps::from_ne(&v.origin(), r.pos_m) else {
                    return Vec::new();
                };
                type M = PositionTargetTypemask;
                MavMessage::POSITION_TARGET_GLOBAL_INT(POSITION_TARGET_GLOBAL_INT_DATA {
                    time_boot_ms: t_ms,
                    coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_INT,
                    // Position and horizontal velocity given; the rest ignored.
                    type_mask: M::POSITION_TARGET_TYPEMASK_Z_IGNORE
                        | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                        | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
                        | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
                        | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
                        | M::POSITION_TARGET_TYPEMASK_YAW_IGNORE
                        | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                    lat_int: (g.lat_deg * 1e7).round() as i32,
                    lon_int: (g.lon_deg * 1e7).round() as i32,
                    alt: 0.0,
                    vx: r.vel_m_s.x as f32,
                    vy: r.vel_m_s.y as f32,
                    ..Default::default()
                })
            }
            VFR_HUD_DATA::ID => {
                let Some(s) = est else { return Vec::new() };
                let thrust = (obs.thrust_n[0] + obs.thrust_n[1]) * 0.5;
                let max = 1.0_f64
                    .max(obs.thrust_n[0].abs())
                    .max(obs.thrust_n[1].abs());
                let _ = max;
                MavMessage::VFR_HUD(VFR_HUD_DATA {
                    airspeed: tel.ground_speed_m_s as f32,
                    groundspeed: tel.ground_speed_m_s as f32,
                    alt: 0.0,
                    climb: 0.0,
                    heading: (cd(s.psi_rad) / 100) as i16,
                    // Mean thrust as percent of 100 N (a display figure).
                    throttle: thrust.abs().min(100.0) as u16,
                })
            }
            HOME_POSITION_DATA::ID => {
                let h = v.home();
                let ne = v.home_ne_m();
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (h.lat_deg * 1e7).round() as i32,
                    longitude: (h.lon_deg * 1e7).round() as i32,
                    altitude: (h.alt_m * 1000.0) as i32,
                    x: ne.x as f32,
                    y: ne.y as f32,
                    z: 0.0,
                    q: [1.0, 0.0, 0.0, 0.0],
                    approach_x: 0.0,
                    approach_y: 0.0,
                    approach_z: 0.0,
                    time_usec: t_us,
                })
            }
            MISSION_CURRENT_DATA::ID => {
                let p = v.mission_progress();
                // Home is seq 0 on the wire (ArduPilot's numbering): the
                // vehicle's item k is seq k + 1, and `total` (the last seq)
                // excludes home, as the message's definition says.
                MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                    seq: if p.total == 0 { 0 } else { p.current_seq + 1 },
                    total: if p.total == 0 { u16::MAX } else { p.total },
                    mission_state: match p.state {
                        MissionState::NoMission => {
                            mavlink::dialects::common::MissionState::MISSION_STATE_NO_MISSION
                        }
                        MissionState::NotStarted => {
                            mavlink::dialects::common::MissionState::MISSION_STATE_NOT_STARTED
                        }
                        MissionState::Active => {
                            mavlink::dialects::common::MissionState::MISSION_STATE_ACTIVE
                        }
                        MissionState::Paused => {
                            mavlink::dialects::common::MissionState::MISSION_STATE_PAUSED
                        }
                        MissionState::Complete => {
                            mavlink::dialects::common::MissionState::MISSION_STATE_COMPLETE
                        }
                    },
                    mission_mode: u8::from(v.mode() == Mode::Auto),
                    mission_id: v.plan_id(autopilot::vehicle::MissionType::Mission),
                    fence_id: v.plan_id(autopilot::vehicle::MissionType::Fence),
                    rally_points_id: v.plan_id(autopilot::vehicle::MissionType::Rally),
                })
            }
            ACTUATOR_OUTPUT_STATUS_DATA::ID => {
                let mut actuator = [0.0f32; 32];
                actuator[0] = obs.thrust_n[0] as f32;
                actuator[1] = obs.thrust_n[1] as f32;
                MavMessage::ACTUATOR_OUTPUT_STATUS(ACTUATOR_OUTPUT_STATUS_DATA {
                    time_usec: t_us,
                    active: 0b11,
                    actuator,
                })
            }
            NAMED_VALUE_FLOAT_DATA::ID => {
                let mut vals: Vec<(&str, f64)> = Vec::new();
                if let Some(e) = obs.tracking_error_m {
                    vals.push(("TRK_ERR", e.norm()));
                    vals.push(("TRK_ERR_X", e.x));
                    vals.push(("TRK_ERR_Y", e.y));
                }
                if let Some(d) = obs.disturbance_n {
                    vals.push(("DIST_U", d.x));
                    vals.push(("DIST_V", d.y));
                    vals.push(("DIST_R", d.z));
                }
                if let Some(h) = obs.hd_j {
                    vals.push(("H_D", h));
                }
                return vals
                    .into_iter()
                    .map(|(n, x)| {
                        let mut name = [0u8; 10];
                        name[..n.len()].copy_from_slice(n.as_bytes());
                        MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                            time_boot_ms: t_ms,
                            value: x as f32,
                            name: name.into(),
                        })
                    })
                    .collect();
            }
            BATTERY_STATUS_DATA::ID => {
                // From the board's monitor; without one every field is
                // "unknown" as the message defines it (QGC needs the message
                // itself). The pack voltage goes in cell 0, the rest unused.
                let b = obs.battery.as_ref();
                let mut voltages = [u16::MAX; 10];
                voltages[0] = battery_mv(b);
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: b
                        .and_then(|b| b.consumed_mah)
                        .map_or(-1, |c| c.round().clamp(0.0, f64::from(i32::MAX)) as i32),
                    energy_consumed: -1,
                    temperature: i16::MAX,
                    voltages,
                    current_battery: battery_ca(b),
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_UNKNOWN,
                    battery_remaining: battery_pct(b),
                    time_remaining: 0,
                    charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNDEFINED,
                    voltages_ext: [0; 4],
                    mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
                    fault_bitmask: MavBatteryFault::empty(),
                })
            }
            CURRENT_MODE_DATA::ID => MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
                custom_mode: v.mode().custom_mode(),
                intended_custom_mode: v.mode().custom_mode(),
                standard_mode: standard_mode(v.mode()),
            }),
            _ => return Vec::new(),
        };
        vec![msg]
    }
}

/// Battery voltage in mV for SYS_STATUS / BATTERY_STATUS (u16::MAX: unknown).
fn battery_mv(b: Option<&autopilot::vehicle::Battery>) -> u16 {
    b.filter(|b| b.voltage_v.is_finite()).map_or(u16::MAX, |b| {
        (b.voltage_v * 1e3).round().clamp(0.0, 65534.0) as u16
    })
}

/// Battery current in cA (-1: not measured).
fn battery_ca(b: Option<&autopilot::vehicle::Battery>) -> i16 {
    b.and_then(|b| b.current_a)
        .filter(|a| a.is_finite())
        .map_or(-1, |a| {
            (a * 100.0).round().clamp(0.0, f64::from(i16::MAX)) as i16
        })
}

/// Remaining charge in % (-1: not estimated).
fn battery_pct(b: Option<&autopilot::vehicle::Battery>) -> i8 {
    b.and_then(|b| b.remaining_pct)
        .map_or(-1, |p| p.min(100) as i8)
}
