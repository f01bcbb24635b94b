//! Board messages <-> readings: the board's MAVLink messages turned into
//! plain readings in SI units (GNSS in local metres about the home point),
//! the messages the autopilot sends, and the propeller model both sides
//! share. No I/O.

use autopilot::geo::{self, GeoError, GeoPoint};
use mavlink::dialects::common::{
    ACTUATOR_OUTPUT_STATUS_DATA, AUTOPILOT_VERSION_DATA, BATTERY_STATUS_DATA, GPS_INPUT_DATA,
    GpsFixType, GpsInputIgnoreFlags, HEARTBEAT_DATA, HIGHRES_IMU_DATA, HighresImuUpdatedFlags,
    MavAutopilot, MavMessage, MavModeFlag, MavProtocolCapability, MavSeverity, MavState, MavType,
    SET_ACTUATOR_CONTROL_TARGET_DATA, STATUSTEXT_DATA,
};
use thiserror::Error;

use super::{
    ACTUATOR_GROUP, BOARD_COMPONENT_ID, LEFT_INDEX, PROTOCOL_VERSION, RIGHT_INDEX, SYSTEM_ID,
};

/// A version as AUTOPILOT_VERSION carries it: major << 24 | minor << 16 |
/// patch << 8 | type (255 = FIRMWARE_VERSION_TYPE_OFFICIAL).
pub fn version_word((major, minor, patch): (u8, u8, u8)) -> u32 {
    u32::from(major) << 24 | u32::from(minor) << 16 | u32::from(patch) << 8 | 0xFF
}

/// (major, minor, patch) of a [`version_word`].
pub fn version_parts(w: u32) -> (u8, u8, u8) {
    ((w >> 24) as u8, (w >> 16) as u8, (w >> 8) as u8)
}

/// What the board says about itself at boot (AUTOPILOT_VERSION).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardVersion {
    /// Board protocol version (`middleware_sw_version`).
    pub protocol: (u8, u8, u8),
    /// Board firmware version (`flight_sw_version`).
    pub firmware: (u8, u8, u8),
    /// Hardware revision (`board_version`).
    pub hardware: u32,
    /// Unique id of the MCU (`uid`).
    pub uid: u64,
}

impl BoardVersion {
    /// True when the autopilot can drive this board: the same protocol major.
    pub fn compatible(&self) -> bool {
        self.protocol.0 == PROTOCOL_VERSION.0
    }
}

impl std::fmt::Display for BoardVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (a, b, c) = self.protocol;
        let (x, y, z) = self.firmware;
        write!(
            f,
            "protocol {a}.{b}.{c}, firmware {x}.{y}.{z}, hardware {}, uid {:016x}",
            self.hardware, self.uid
        )
    }
}

/// AUTOPILOT_VERSION from the board to its version.
pub fn decode_version(m: &AUTOPILOT_VERSION_DATA) -> BoardVersion {
    BoardVersion {
        protocol: version_parts(m.middleware_sw_version),
        firmware: version_parts(m.flight_sw_version),
        hardware: m.board_version,
        uid: m.uid,
    }
}

/// The AUTOPILOT_VERSION a board sends at boot (and once a second after its HEARTBEAT).
pub fn board_version_message(v: &BoardVersion) -> MavMessage {
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        uid: v.uid,
        flight_sw_version: version_word(v.firmware),
        middleware_sw_version: version_word(v.protocol),
        os_sw_version: 0,
        board_version: v.hardware,
        vendor_id: 0,
        product_id: 0,
        flight_custom_version: [0; 8],
        middleware_custom_version: [0; 8],
        os_custom_version: [0; 8],
        uid2: [0; 18],
    })
}

/// A text message from the board (STATUSTEXT), to forward to ground stations.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardText {
    /// MAVLink severity.
    pub severity: MavSeverity,
    /// The text (up to the first NUL; invalid UTF-8 replaced).
    pub text: String,
}

/// STATUSTEXT to text (one 50-byte chunk; the board keeps its texts that short).
pub fn decode_text(m: &STATUSTEXT_DATA) -> BoardText {
    let raw: &[u8] = &m.text[..];
    let end = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
    BoardText {
        severity: m.severity,
        text: String::from_utf8_lossy(&raw[..end]).into_owned(),
    }
}

/// The board's battery monitor (BATTERY_STATUS), SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryReading {
    /// Pack voltage, V (sum of the cell voltages reported).
    pub voltage_v: f64,
    /// Current drawn, A (`None`: not measured).
    pub current_a: Option<f64>,
    /// Charge consumed since boot, mAh (`None`: not measured).
    pub consumed_mah: Option<f64>,
    /// State of charge, % (`None`: not estimated).
    pub remaining_pct: Option<u8>,
}

/// BATTERY_STATUS to a reading: `voltages[0]` must be set (not u16::MAX);
/// further cells (not u16::MAX) add up, as the message defines.
pub fn decode_battery(m: &BATTERY_STATUS_DATA) -> Result<BatteryReading, BoardError> {
    const MSG: &str = "BATTERY_STATUS";
    if m.voltages[0] == u16::MAX {
        return Err(BoardError::MissingField {
            message: MSG,
            field: "voltages[0]",
        });
    }
    let mv: u32 = m
        .voltages
        .iter()
        .take_while(|&&v| v != u16::MAX)
        .map(|&v| u32::from(v))
        .sum();
    let remaining_pct = match m.battery_remaining {
        -1 => None,
        p @ 0..=100 => Some(p as u8),
        p => {
            return Err(BoardError::OutOfRange {
                message: MSG,
                field: "battery_remaining",
                value: f64::from(p),
                reason: "must be -1 (unknown) or 0..=100 %",
            });
        }
    };
    Ok(BatteryReading {
        voltage_v: f64::from(mv) * 1e-3,
        current_a: (m.current_battery != -1).then(|| f64::from(m.current_battery) * 0.01),
        consumed_mah: (m.current_consumed != -1).then(|| f64::from(m.current_consumed)),
        remaining_pct,
    })
}

/// Everything that can be wrong with a board message or a link address.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BoardError {
    /// A numeric field is NaN or infinite.
    #[error("{message}.{field} = {value} is not finite")]
    NotFinite {
        /// Message name, e.g. `HIGHRES_IMU`.
        message: &'static str,
        /// Field name as in the MAVLink XML.
        field: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A field is outside its documented range.
    #[error("{message}.{field} = {value} is out of range: {reason}")]
    OutOfRange {
        /// Message name.
        message: &'static str,
        /// Field name.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// A field the protocol requires was flagged as not updated / ignored.
    #[error("{message}: required field {field} is not flagged valid")]
    MissingField {
        /// Message name.
        message: &'static str,
        /// Field name.
        field: &'static str,
    },
    /// The board link address does not parse.
    #[error(
        "board address `{address}` is invalid: {reason} (expected serial:/dev/ttyX:BAUD, udpin:HOST:PORT or udpout:HOST:PORT)"
    )]
    Address {
        /// The address as given.
        address: String,
        /// What is wrong with it.
        reason: &'static str,
    },
}

/// Normalised command (-1..1) for a wanted thrust, N, under the propeller model
/// thrust = k n|n| (Fossen 2021, eq. 9.7): a command c sets the shaft speed to
/// c n_max, so thrust = F_max_fwd c^2 for c >= 0 and -F_max_rev c^2 for c < 0.
/// Hence c = sign(F) sqrt(|F| / F_max(sign F)), clamped to [-1, 1].
/// A non-finite thrust or a zero limit in the wanted direction gives 0.
pub fn thrust_to_command(thrust_n: f64, fwd_max_n: f64, rev_max_n: f64) -> f32 {
    if !thrust_n.is_finite() {
        return 0.0;
    }
    let limit = if thrust_n >= 0.0 {
        fwd_max_n
    } else {
        rev_max_n
    };
    if !(limit.is_finite() && limit > 0.0) {
        return 0.0;
    }
    let c = (thrust_n.abs() / limit).sqrt().min(1.0);
    (c * thrust_n.signum()) as f32
}

/// Thrust, N, that a normalised command (-1..1, clamped) produces under the
/// propeller model of [`thrust_to_command`]; a non-finite command gives 0.
pub fn command_to_thrust(command: f64, fwd_max_n: f64, rev_max_n: f64) -> f64 {
    if !command.is_finite() {
        return 0.0;
    }
    let c = command.clamp(-1.0, 1.0);
    if c >= 0.0 {
        fwd_max_n * c * c
    } else {
        -rev_max_n * c * c
    }
}

/// One IMU sample from HIGHRES_IMU, body frame FRD (x forward, y starboard, z down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    /// Board time of the sample, microseconds since board boot (SITL: since start).
    pub time_usec: u64,
    /// Specific force along x (forward), m/s^2.
    pub accel_x_m_s2: f64,
    /// Specific force along y (starboard), m/s^2.
    pub accel_y_m_s2: f64,
    /// Specific force along z (down), m/s^2 (about -9.81 at rest).
    pub accel_z_m_s2: f64,
    /// Angular rate about z (down) = yaw rate r, positive turning to starboard, rad/s.
    pub yaw_rate_rad_s: f64,
}

/// GNSS fix quality, from GPS_INPUT.fix_type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum GnssFix {
    /// No fix (0 or 1).
    None,
    /// 2D fix.
    Fix2d,
    /// 3D fix (also STATIC and PPP).
    Fix3d,
    /// Differential GNSS.
    Dgps,
    /// RTK float.
    RtkFloat,
    /// RTK fixed.
    RtkFixed,
}

/// One GNSS sample from GPS_INPUT, position converted to local metres about home.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssReading {
    /// Board time of the fix, microseconds since board boot.
    pub time_usec: u64,
    /// Fix quality.
    pub fix: GnssFix,
    /// Latitude, degrees (WGS84).
    pub lat_deg: f64,
    /// Longitude, degrees (WGS84).
    pub lon_deg: f64,
    /// Antenna position north of home, m (`None` without a 2D fix).
    pub north_m: Option<f64>,
    /// Antenna position east of home, m (`None` without a 2D fix).
    pub east_m: Option<f64>,
    /// Ground velocity north, m/s (`None` when flagged ignored).
    pub vel_north_m_s: Option<f64>,
    /// Ground velocity east, m/s (`None` when flagged ignored).
    pub vel_east_m_s: Option<f64>,
    /// Horizontal position accuracy (1 sigma), m (`None` when flagged ignored).
    pub h_acc_m: Option<f64>,
    /// Speed accuracy (1 sigma), m/s (`None` when flagged ignored).
    pub speed_acc_m_s: Option<f64>,
    /// Dual-antenna heading, rad in [0, 2 pi) from north clockwise (`None` when not available).
    pub yaw_rad: Option<f64>,
    /// Satellites used.
    pub satellites: u8,
    /// GPS_FIX_TYPE number as sent (keeps STATIC and PPP apart from 3D).
    pub fix_type: u8,
    /// Horizontal dilution of precision (`None` when flagged ignored or not finite).
    pub hdop: Option<f64>,
}

/// Thrust the board reports as applied (ACTUATOR_OUTPUT_STATUS), N.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AppliedThrust {
    /// Board time, microseconds.
    pub time_usec: u64,
    /// Left (port, F1) thrust, N.
    pub left_n: f64,
    /// Right (starboard, F2) thrust, N.
    pub right_n: f64,
}

/// Board's own status from its HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardStatus {
    /// The hardware kill switch is closed: the board lets the thrusters run
    /// when the autopilot arms (SAFETY_ARMED in the board's base_mode).
    pub kill_switch_closed: bool,
    /// The board reports MAV_STATE_CRITICAL or MAV_STATE_EMERGENCY (e.g. motor fault).
    pub fault: bool,
}

fn finite(message: &'static str, field: &'static str, value: f64) -> Result<f64, BoardError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(BoardError::NotFinite {
            message,
            field,
            value,
        })
    }
}

/// HIGHRES_IMU to an [`ImuReading`]. xacc, yacc, zacc and zgyro are required;
/// `fields_updated == 0` is read as "all fields valid" (firmware that does not fill it).
pub fn decode_imu(m: &HIGHRES_IMU_DATA) -> Result<ImuReading, BoardError> {
    const MSG: &str = "HIGHRES_IMU";
    let f = m.fields_updated;
    if !f.is_empty() {
        for (flag, field) in [
            (HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XACC, "xacc"),
            (HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YACC, "yacc"),
            (HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZACC, "zacc"),
            (HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZGYRO, "zgyro"),
        ] {
            if !f.contains(flag) {
                return Err(BoardError::MissingField {
                    message: MSG,
                    field,
                });
            }
        }
    }
    Ok(ImuReading {
        time_usec: m.time_usec,
        accel_x_m_s2: finite(MSG, "xacc", f64::from(m.xacc))?,
        accel_y_m_s2: finite(MSG, "yacc", f64::from(m.yacc))?,
        accel_z_m_s2: finite(MSG, "zacc", f64::from(m.zacc))?,
        yaw_rate_rad_s: finite(MSG, "zgyro", f64::from(m.zgyro))?,
    })
}

/// GPS_INPUT to a [`GnssReading`] in local metres about `home`, through
/// the one geodesy of the workspace ([`autopilot::geo::to_local`]): the board
/// emulator encodes with it and mission items are converted with it, so the
/// estimator's frame and the mission's are the same at any distance.
pub fn decode_gnss(m: &GPS_INPUT_DATA, home: &GeoPoint) -> Result<GnssReading, BoardError> {
    const MSG: &str = "GPS_INPUT";
    let ign = m.ignore_flags;
    let lat_deg = f64::from(m.lat) * 1e-7;
    let lon_deg = f64::from(m.lon) * 1e-7;
    let fix = match m.fix_type {
        GpsFixType::GPS_FIX_TYPE_NO_GPS | GpsFixType::GPS_FIX_TYPE_NO_FIX => GnssFix::None,
        GpsFixType::GPS_FIX_TYPE_2D_FIX => GnssFix::Fix2d,
        GpsFixType::GPS_FIX_TYPE_3D_FIX
        | GpsFixType::GPS_FIX_TYPE_STATIC
        | GpsFixType::GPS_FIX_TYPE_PPP => GnssFix::Fix3d,
        GpsFixType::GPS_FIX_TYPE_DGPS => GnssFix::Dgps,
        GpsFixType::GPS_FIX_TYPE_RTK_FLOAT => GnssFix::RtkFloat,
        GpsFixType::GPS_FIX_TYPE_RTK_FIXED => GnssFix::RtkFixed,
    };
    let has_pos = fix != GnssFix::None;
    if has_pos {
        if !(-90.0..=90.0).contains(&lat_deg) {
            return Err(BoardError::OutOfRange {
                message: MSG,
                field: "lat",
                value: lat_deg,
                reason: "must be in [-90, 90] deg",
            });
        }
        if !(-180.0..=180.0).contains(&lon_deg) {
            return Err(BoardError::OutOfRange {
                message: MSG,
                field: "lon",
                value: lon_deg,
                reason: "must be in [-180, 180] deg",
            });
        }
    }
    let (north, east) =
        if has_pos {
            let (n, e) = geo::to_local(home, &GeoPoint::new(lat_deg, lon_deg, home.alt_m))
                .map_err(|e| BoardError::OutOfRange {
                    message: MSG,
                    field: match e {
                        GeoError::Longitude { .. } => "lon",
                        _ => "lat",
                    },
                    value: match e {
                        GeoError::Longitude { lon_deg } => lon_deg,
                        _ => lat_deg,
                    },
                    reason: "outside the local frame's range (|lat| <= 89 deg)",
                })?;
            (Some(n), Some(e))
        } else {
            (None, None)
        };
    let opt = |flag: GpsInputIgnoreFlags,
               field: &'static str,
               v: f32|
     -> Result<Option<f64>, BoardError> {
        if ign.contains(flag) {
            Ok(None)
        } else {
            finite(MSG, field, f64::from(v)).map(Some)
        }
    };
    let (vn, ve) = if has_pos {
        (
            opt(
                GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_HORIZ,
                "vn",
                m.vn,
            )?,
            opt(
                GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_HORIZ,
                "ve",
                m.ve,
            )?,
        )
    } else {
        (None, None)
    };
    let h_acc = opt(
        GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY,
        "horiz_accuracy",
        m.horiz_accuracy,
    )?;
    if let Some(h) = h_acc
        && h < 0.0
    {
        return Err(BoardError::OutOfRange {
            message: MSG,
            field: "horiz_accuracy",
            value: h,
            reason: "must be >= 0 m",
        });
    }
    let speed_acc = opt(
        GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY,
        "speed_accuracy",
        m.speed_accuracy,
    )?;
    // yaw: centidegrees, 0 = not available, 36000 = north (MAVLink GPS_INPUT.yaw).
    let yaw_rad = match m.yaw {
        0 => None,
        y if y <= 36000 => Some(f64::from(y % 36000) * std::f64::consts::PI / 18000.0),
        y => {
            return Err(BoardError::OutOfRange {
                message: MSG,
                field: "yaw",
                value: f64::from(y),
                reason: "must be 0 (none) or 1..=36000 cdeg",
            });
        }
    };
    Ok(GnssReading {
        time_usec: m.time_usec,
        fix,
        lat_deg,
        lon_deg,
        north_m: north,
        east_m: east,
        vel_north_m_s: vn,
        vel_east_m_s: ve,
        h_acc_m: h_acc,
        speed_acc_m_s: speed_acc,
        yaw_rad,
        satellites: m.satellites_visible,
        fix_type: m.fix_type as u8,
        hdop: (!ign.contains(GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_HDOP)
            && m.hdop.is_finite()
            && m.hdop >= 0.0)
            .then_some(f64::from(m.hdop)),
    })
}

/// ACTUATOR_OUTPUT_STATUS to the applied thrust; bits 0 and 1 of `active` must be set.
pub fn decode_applied(m: &ACTUATOR_OUTPUT_STATUS_DATA) -> Result<AppliedThrust, BoardError> {
    const MSG: &str = "ACTUATOR_OUTPUT_STATUS";
    if m.active & 0b11 != 0b11 {
        return Err(BoardError::MissingField {
            message: MSG,
            field: "active bits 0,1",
        });
    }
    Ok(AppliedThrust {
        time_usec: m.time_usec,
        left_n: finite(MSG, "actuator[0]", f64::from(m.actuator[LEFT_INDEX]))?,
        right_n: finite(MSG, "actuator[1]", f64::from(m.actuator[RIGHT_INDEX]))?,
    })
}

/// The SET_ACTUATOR_CONTROL_TARGET the autopilot sends for normalised commands (-1..1).
pub fn motor_command_message(time_usec: u64, left: f32, right: f32) -> MavMessage {
    let mut controls = [0.0f32; 8];
    controls[LEFT_INDEX] = if left.is_finite() {
        left.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    controls[RIGHT_INDEX] = if right.is_finite() {
        right.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
        time_usec,
        controls,
        group_mlx: ACTUATOR_GROUP,
        target_system: SYSTEM_ID,
        target_component: BOARD_COMPONENT_ID,
    })
}

/// The HEARTBEAT the autopilot sends to the board once a second (armed bit in base_mode).
pub fn autopilot_heartbeat(armed: bool) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_SURFACE_BOAT,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode,
        system_status: if armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        },
        mavlink_version: 3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu_msg(t: u64) -> MavMessage {
        MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
            time_usec: t,
            xacc: 0.5,
            yacc: -0.1,
            zacc: -9.81,
            zgyro: 0.2,
            fields_updated: HighresImuUpdatedFlags::all(),
            ..Default::default()
        })
    }

    #[test]
    fn propeller_map_round_trips_and_respects_direction_limits() {
        let (fwd, rev) = (119.7, 66.7);
        for f in [-66.7, -30.0, -1e-3, 0.0, 1e-3, 50.0, 119.7] {
            let c = thrust_to_command(f, fwd, rev);
            assert!((-1.0..=1.0).contains(&c));
            let back = command_to_thrust(f64::from(c), fwd, rev);
            assert!((back - f).abs() < 1e-4 * fwd, "{f} -> {c} -> {back}");
        }
        // Half thrust needs 1/sqrt(2) of full command.
        assert!(
            (thrust_to_command(fwd / 2.0, fwd, rev) - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6
        );
        assert_eq!(thrust_to_command(500.0, fwd, rev), 1.0);
        assert_eq!(thrust_to_command(f64::NAN, fwd, rev), 0.0);
        assert_eq!(command_to_thrust(-2.0, fwd, rev), -rev);
    }

    #[test]
    fn gnss_converts_to_local_metres_about_home() {
        let home = GeoPoint::new(59.9, 10.7, 0.0);
        let p = geo::to_global(&home, 100.0, -50.0).unwrap();
        let m = GPS_INPUT_DATA {
            lat: p.lat_e7().unwrap(),
            lon: p.lon_e7().unwrap(),
            fix_type: GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
            vn: 1.0,
            ve: 2.0,
            horiz_accuracy: 0.02,
            yaw: 9000,
            ignore_flags: GpsInputIgnoreFlags::empty(),
            ..Default::default()
        };
        let g = decode_gnss(&m, &home).unwrap();
        // degE7 quantisation is 1.1 cm in latitude.
        assert!((g.north_m.unwrap() - 100.0).abs() < 0.02);
        assert!((g.east_m.unwrap() + 50.0).abs() < 0.02);
        assert!((g.yaw_rad.unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(g.fix, GnssFix::RtkFixed);
    }

    #[test]
    fn gnss_5_km_from_home_decodes_where_the_world_put_it() {
        // The board emulator encodes the plant's local position with
        // geo::to_global and mission items are converted with geo::to_local:
        // the decoder must invert the same map, at 5 km as at 50 m (a
        // home-latitude tangent plane is off by about 1.5 m here).
        let home = GeoPoint::new(53.565, 10.005, 0.0);
        for d in [50.0, 5000.0] {
            let (n, e) = (
                d * std::f64::consts::FRAC_1_SQRT_2,
                d * std::f64::consts::FRAC_1_SQRT_2,
            );
            let p = geo::to_global(&home, n, e).unwrap();
            let m = GPS_INPUT_DATA {
                lat: p.lat_e7().unwrap(),
                lon: p.lon_e7().unwrap(),
                fix_type: GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
                ignore_flags: GpsInputIgnoreFlags::empty(),
                ..Default::default()
            };
            let g = decode_gnss(&m, &home).unwrap();
            let err = (g.north_m.unwrap() - n).hypot(g.east_m.unwrap() - e);
            // degE7 quantisation: at most 1.1 cm north, 0.7 cm east here.
            assert!(err < 0.015, "{d} m from home: decoded {err} m off");
        }
    }

    #[test]
    fn gnss_without_fix_has_no_position_and_yaw_36000_is_north() {
        let home = GeoPoint::new(0.0, 0.0, 0.0);
        let m = GPS_INPUT_DATA {
            fix_type: GpsFixType::GPS_FIX_TYPE_NO_FIX,
            yaw: 36000,
            ignore_flags: GpsInputIgnoreFlags::empty(),
            ..Default::default()
        };
        let g = decode_gnss(&m, &home).unwrap();
        assert_eq!(g.north_m, None);
        assert_eq!(g.yaw_rad, Some(0.0));
    }

    #[test]
    fn imu_nan_is_rejected_naming_the_field() {
        let MavMessage::HIGHRES_IMU(mut m) = imu_msg(1) else {
            unreachable!()
        };
        m.zgyro = f32::NAN;
        let e = decode_imu(&m).unwrap_err();
        assert!(matches!(e, BoardError::NotFinite { field: "zgyro", .. }));
    }

    #[test]
    fn version_handshake_encodes_and_refuses_another_major() {
        assert_eq!(version_word((1, 1, 0)), 0x0101_00FF);
        let v = BoardVersion {
            protocol: PROTOCOL_VERSION,
            firmware: (3, 2, 1),
            hardware: 7,
            uid: 42,
        };
        let MavMessage::AUTOPILOT_VERSION(m) = board_version_message(&v) else {
            unreachable!()
        };
        assert_eq!(decode_version(&m), v);
        assert!(v.compatible());
        let minor = BoardVersion {
            protocol: (PROTOCOL_VERSION.0, PROTOCOL_VERSION.1 + 3, 9),
            ..v
        };
        assert!(minor.compatible(), "another minor is compatible");
        let major = BoardVersion {
            protocol: (PROTOCOL_VERSION.0 + 1, 0, 0),
            ..v
        };
        assert!(!major.compatible());
    }

    #[test]
    fn battery_status_decodes_the_pack_and_refuses_nonsense() {
        let mut m = BATTERY_STATUS_DATA {
            voltages: [u16::MAX; 10],
            current_battery: 1234,
            current_consumed: 500,
            battery_remaining: 80,
            ..Default::default()
        };
        assert!(matches!(
            decode_battery(&m),
            Err(BoardError::MissingField { .. })
        ));
        // A 96 V pack: cell 0 saturates at 65534 mV, the rest in cell 1.
        m.voltages[0] = 65_534;
        m.voltages[1] = 30_466;
        let b = decode_battery(&m).unwrap();
        assert!((b.voltage_v - 96.0).abs() < 1e-9);
        assert_eq!(b.current_a, Some(12.34));
        assert_eq!(b.consumed_mah, Some(500.0));
        assert_eq!(b.remaining_pct, Some(80));
        m.current_battery = -1;
        m.current_consumed = -1;
        m.battery_remaining = -1;
        let b = decode_battery(&m).unwrap();
        assert_eq!(
            (b.current_a, b.consumed_mah, b.remaining_pct),
            (None, None, None)
        );
        m.battery_remaining = 101;
        assert!(matches!(
            decode_battery(&m),
            Err(BoardError::OutOfRange {
                field: "battery_remaining",
                ..
            })
        ));
    }

    #[test]
    fn board_statustext_stops_at_the_first_nul() {
        let mut t = [0u8; 50];
        t[..5].copy_from_slice(b"hello");
        let m = STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: t.into(),
            id: 0,
            chunk_seq: 0,
        };
        assert_eq!(decode_text(&m).text, "hello");
    }
}
