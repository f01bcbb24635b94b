//! Field access for the messages whose typed parse fails on values the
//! dialect does not know (COMMAND_LONG/INT with an unknown MAV_CMD,
//! MISSION_ITEM(_INT) with an unknown command or frame), so that they can be
//! answered (UNSUPPORTED, MISSION_UNSUPPORTED) instead of dropped, and
//! COMMAND_ACK, whose `command` field must echo any value.
//!
//! Offsets are the MAVLink wire order (fields sorted by size, extensions last).

use mavlink::MessageData;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, COMMAND_INT_DATA, COMMAND_LONG_DATA, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
};

use crate::codec::RawFrame;

fn f32_at(p: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]])
}
fn i32_at(p: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]])
}
fn u16_at(p: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([p[at], p[at + 1]])
}

/// A command from COMMAND_LONG or COMMAND_INT, with any MAV_CMD value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawCommand {
    /// MAV_CMD value.
    pub command: u16,
    /// param1..param7 (COMMAND_INT: x, y as f32 of the integer in params 5, 6).
    pub params: [f32; 7],
    /// COMMAND_INT x, y (degE7) when the command came as COMMAND_INT.
    pub int_xy: Option<(i32, i32)>,
    /// COMMAND_INT frame.
    pub frame: Option<u8>,
    /// Target system.
    pub target_system: u8,
    /// Target component.
    pub target_component: u8,
}

impl RawCommand {
    /// Decodes COMMAND_LONG (76) or COMMAND_INT (75); `None` for other ids.
    pub fn decode(f: &RawFrame) -> Option<RawCommand> {
        match f.message_id {
            COMMAND_LONG_DATA::ID => {
                let p = f.payload_padded(COMMAND_LONG_DATA::ENCODED_LEN);
                let mut params = [0.0; 7];
                for (i, v) in params.iter_mut().enumerate() {
                    *v = f32_at(&p, 4 * i);
                }
                Some(RawCommand {
                    command: u16_at(&p, 28),
                    params,
                    int_xy: None,
                    frame: None,
                    target_system: p[30],
                    target_component: p[31],
                })
            }
            COMMAND_INT_DATA::ID => {
                let p = f.payload_padded(COMMAND_INT_DATA::ENCODED_LEN);
                let x = i32_at(&p, 16);
                let y = i32_at(&p, 20);
                Some(RawCommand {
                    command: u16_at(&p, 28),
                    params: [
                        f32_at(&p, 0),
                        f32_at(&p, 4),
                        f32_at(&p, 8),
                        f32_at(&p, 12),
                        x as f32,
                        y as f32,
                        f32_at(&p, 24),
                    ],
                    int_xy: Some((x, y)),
                    frame: Some(p[32]),
                    target_system: p[30],
                    target_component: p[31],
                })
            }
            _ => None,
        }
    }

    /// Latitude, longitude in degrees from params 5/6 (COMMAND_LONG: degrees;
    /// COMMAND_INT: degE7).
    pub fn lat_lon_deg(&self) -> (f64, f64) {
        match self.int_xy {
            Some((x, y)) => (f64::from(x) * 1e-7, f64::from(y) * 1e-7),
            None => (f64::from(self.params[4]), f64::from(self.params[5])),
        }
    }
}

/// A mission item from MISSION_ITEM_INT (73) or MISSION_ITEM (39), any command/frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawMissionItem {
    /// Sequence number.
    pub seq: u16,
    /// The item (x/y converted to degE7 for MISSION_ITEM).
    pub item: autopilot::vehicle::MissionItem,
    /// MAV_MISSION_TYPE (0 when the MAVLink 1 form has no extension).
    pub mission_type: u8,
    /// Target system.
    pub target_system: u8,
    /// Target component.
    pub target_component: u8,
}

impl RawMissionItem {
    /// Decodes MISSION_ITEM_INT or MISSION_ITEM; `None` for other ids.
    pub fn decode(f: &RawFrame) -> Option<RawMissionItem> {
        let (p, int) = match f.message_id {
            MISSION_ITEM_INT_DATA::ID => {
                (f.payload_padded(MISSION_ITEM_INT_DATA::ENCODED_LEN), true)
            }
            MISSION_ITEM_DATA::ID => (f.payload_padded(MISSION_ITEM_DATA::ENCODED_LEN), false),
            _ => return None,
        };
        let (x, y) = if int {
            (i32_at(&p, 16), i32_at(&p, 20))
        } else {
            let to_e7 = |v: f32| {
                let d = (f64::from(v) * 1e7).round();
                if d.is_finite() && d.abs() <= f64::from(i32::MAX) {
                    d as i32
                } else {
                    i32::MAX
                }
            };
            (to_e7(f32_at(&p, 16)), to_e7(f32_at(&p, 20)))
        };
        Some(RawMissionItem {
            seq: u16_at(&p, 28),
            item: autopilot::vehicle::MissionItem {
                command: u16_at(&p, 30),
                frame: p[34],
                params: [f32_at(&p, 0), f32_at(&p, 4), f32_at(&p, 8), f32_at(&p, 12)],
                x,
                y,
                z: f32_at(&p, 24),
                autocontinue: p[36] != 0,
            },
            mission_type: p[37],
            target_system: p[32],
            target_component: p[33],
        })
    }
}

/// COMMAND_ACK payload for any command value.
pub fn command_ack_payload(
    command: u16,
    result: u8,
    target_system: u8,
    target_component: u8,
) -> Vec<u8> {
    let mut p = vec![0u8; COMMAND_ACK_DATA::ENCODED_LEN];
    p[0..2].copy_from_slice(&command.to_le_bytes());
    p[2] = result;
    p[3] = 0; // progress
    p[4..8].copy_from_slice(&0i32.to_le_bytes()); // result_param2
    p[8] = target_system;
    p[9] = target_component;
    p
}

/// PARAM_SET (23) read field by field, whatever its param_type byte says
/// (taken as REAL32, the only type this vehicle has).
pub fn param_set(f: &RawFrame) -> Option<mavlink::dialects::common::PARAM_SET_DATA> {
    use mavlink::dialects::common::{MavParamType, PARAM_SET_DATA};
    if f.message_id != PARAM_SET_DATA::ID {
        return None;
    }
    let p = f.payload_padded(PARAM_SET_DATA::ENCODED_LEN);
    let mut id = [0u8; 16];
    id.copy_from_slice(&p[6..22]);
    Some(PARAM_SET_DATA {
        param_value: f32_at(&p, 0),
        target_system: p[4],
        target_component: p[5],
        param_id: id.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}
