//! Mission store: items as the MAVLink mission protocol carries them, the
//! checks that decide MISSION_ACK codes, and the fence built from the FENCE
//! mission type.
//!
//! Items are stored exactly as uploaded (MISSION_ITEM_INT fields), so a
//! download returns what was sent. Indices here are list indices: item 0 is
//! the first item to fly. The MAVLink layer numbers them as ArduPilot does,
//! with home at seq 0 and item k at seq k + 1.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::fence::{Fence, Zone};

/// MAV_CMD numbers this store knows.
pub mod cmd {
    /// MAV_CMD_NAV_WAYPOINT: go to x/y; param2 acceptance radius (m, 0 = WP_RADIUS).
    pub const NAV_WAYPOINT: u16 = 16;
    /// MAV_CMD_NAV_LOITER_UNLIM: go to x/y and station-keep forever.
    pub const NAV_LOITER_UNLIM: u16 = 17;
    /// MAV_CMD_NAV_LOITER_TURNS: go to x/y, circle param1 turns of radius param3.
    pub const NAV_LOITER_TURNS: u16 = 18;
    /// MAV_CMD_NAV_LOITER_TIME: go to x/y and station-keep param1 seconds.
    pub const NAV_LOITER_TIME: u16 = 19;
    /// MAV_CMD_NAV_RETURN_TO_LAUNCH: go home, station-keep there (mission ends).
    pub const NAV_RETURN_TO_LAUNCH: u16 = 20;
    /// MAV_CMD_NAV_DELAY: station-keep where the boat is for param1 seconds
    /// (time-of-day delays, param1 = -1, are refused).
    pub const NAV_DELAY: u16 = 93;
    /// MAV_CMD_CONDITION_DELAY: the DO items after it (up to the next NAV
    /// item) run param1 seconds later, as ArduPilot's conditions gate DO
    /// commands; the boat keeps driving.
    pub const CONDITION_DELAY: u16 = 112;
    /// MAV_CMD_DO_JUMP: go to the item at wire seq param1 (home = 0, so the
    /// list index param1 - 1), param2 times (-1 = forever).
    pub const DO_JUMP: u16 = 177;
    /// MAV_CMD_DO_CHANGE_SPEED: param2 speed m/s; -1 (or 0) = no change,
    /// -2 = back to the default (WP_SPEED), as the command's definition says.
    pub const DO_CHANGE_SPEED: u16 = 178;
    /// MAV_CMD_DO_SET_HOME: param1 1 = current position, else x/y.
    pub const DO_SET_HOME: u16 = 179;
    /// MAV_CMD_NAV_FENCE_RETURN_POINT (accepted in FENCE missions, unused).
    pub const NAV_FENCE_RETURN_POINT: u16 = 5000;
    /// MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: param1 vertex count.
    pub const NAV_FENCE_POLYGON_VERTEX_INCLUSION: u16 = 5001;
    /// MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: param1 vertex count.
    pub const NAV_FENCE_POLYGON_VERTEX_EXCLUSION: u16 = 5002;
    /// MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: param1 radius m.
    pub const NAV_FENCE_CIRCLE_INCLUSION: u16 = 5003;
    /// MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: param1 radius m.
    pub const NAV_FENCE_CIRCLE_EXCLUSION: u16 = 5004;
}

/// MAV_FRAME numbers accepted for positions (global, lat/lon in degE7).
const GLOBAL_FRAMES: [u8; 6] = [0, 3, 5, 6, 10, 11];
/// MAV_FRAME_MISSION: frame of items without a position.
const FRAME_MISSION: u8 = 2;

/// Largest number of items per mission type.
pub const MAX_ITEMS: usize = 500;

/// Which list (MAV_MISSION_TYPE).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MissionType {
    /// MAV_MISSION_TYPE_MISSION (0).
    Mission,
    /// MAV_MISSION_TYPE_FENCE (1).
    Fence,
    /// MAV_MISSION_TYPE_RALLY (2): stored so clients can round-trip it; unused.
    Rally,
}

impl MissionType {
    /// From MAV_MISSION_TYPE; `None` for ALL (255) and unknown values.
    pub fn from_mav(n: u8) -> Option<MissionType> {
        match n {
            0 => Some(MissionType::Mission),
            1 => Some(MissionType::Fence),
            2 => Some(MissionType::Rally),
            _ => None,
        }
    }

    /// MAV_MISSION_TYPE number.
    pub fn to_mav(self) -> u8 {
        match self {
            MissionType::Mission => 0,
            MissionType::Fence => 1,
            MissionType::Rally => 2,
        }
    }
}

/// One mission item, MISSION_ITEM_INT's fields (seq is the list index).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MissionItem {
    /// MAV_CMD.
    pub command: u16,
    /// MAV_FRAME.
    pub frame: u8,
    /// param1..param4.
    pub params: [f32; 4],
    /// Latitude, degrees * 1e7 (global frames).
    pub x: i32,
    /// Longitude, degrees * 1e7.
    pub y: i32,
    /// Altitude, m (ignored on a boat).
    pub z: f32,
    /// MISSION_ITEM_INT.autocontinue.
    pub autocontinue: bool,
}

impl MissionItem {
    /// A NAV_WAYPOINT at (lat, lon) in degrees, frame GLOBAL_RELATIVE_ALT.
    pub fn waypoint(lat_deg: f64, lon_deg: f64) -> Self {
        MissionItem {
            command: cmd::NAV_WAYPOINT,
            frame: 3,
            x: (lat_deg * 1e7).round() as i32,
            y: (lon_deg * 1e7).round() as i32,
            autocontinue: true,
            ..Default::default()
        }
    }

    /// Latitude in degrees.
    pub fn lat_deg(&self) -> f64 {
        f64::from(self.x) * 1e-7
    }

    /// Longitude in degrees.
    pub fn lon_deg(&self) -> f64 {
        f64::from(self.y) * 1e-7
    }

    /// True for items that move the boat to a position (NAV_*).
    pub fn is_nav(&self) -> bool {
        matches!(
            self.command,
            cmd::NAV_WAYPOINT
                | cmd::NAV_LOITER_UNLIM
                | cmd::NAV_LOITER_TURNS
                | cmd::NAV_LOITER_TIME
                | cmd::NAV_RETURN_TO_LAUNCH
                | cmd::NAV_DELAY
        )
    }

    /// True for items whose x/y is a position.
    fn has_position(&self) -> bool {
        matches!(
            self.command,
            cmd::NAV_WAYPOINT
                | cmd::NAV_LOITER_UNLIM
                | cmd::NAV_LOITER_TURNS
                | cmd::NAV_LOITER_TIME
                | cmd::NAV_FENCE_RETURN_POINT
                | cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION
                | cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION
                | cmd::NAV_FENCE_CIRCLE_INCLUSION
                | cmd::NAV_FENCE_CIRCLE_EXCLUSION
        ) || (self.command == cmd::DO_SET_HOME && self.params[0] < 0.5)
    }
}

/// Why an item or a list was refused; each maps to one MAV_MISSION_RESULT.
#[derive(Clone, Debug, PartialEq, Error, Serialize)]
pub enum MissionError {
    /// The command is not supported in this mission type (MAV_MISSION_UNSUPPORTED).
    #[error("item {seq}: command {command} not supported in {mission_type:?} missions")]
    UnsupportedCommand {
        /// Item index.
        seq: u16,
        /// MAV_CMD value.
        command: u16,
        /// The list it was sent for.
        mission_type: MissionType,
    },
    /// Frame not global (MAV_MISSION_UNSUPPORTED_FRAME).
    #[error("item {seq}: frame {frame} not supported (use a global frame)")]
    UnsupportedFrame {
        /// Item index.
        seq: u16,
        /// MAV_FRAME value.
        frame: u8,
    },
    /// A parameter outside its range (MAV_MISSION_INVALID_PARAMn, n = `param`).
    #[error("item {seq}: param{param} = {value} invalid: {reason}")]
    InvalidParam {
        /// Item index.
        seq: u16,
        /// 1..=4 for param1..4, 5 for x (lat), 6 for y (lon), 7 for z.
        param: u8,
        /// The bad value.
        value: f64,
        /// What is allowed.
        reason: &'static str,
    },
    /// More than [`MAX_ITEMS`] items (MAV_MISSION_NO_SPACE).
    #[error("{count} items exceed the limit of {MAX_ITEMS}")]
    NoSpace {
        /// Requested count.
        count: usize,
    },
    /// Set-current past the end (MAV_MISSION_INVALID_SEQUENCE).
    #[error("sequence {seq} out of range (mission has {count} items)")]
    InvalidSequence {
        /// Requested sequence.
        seq: u16,
        /// Items in the mission.
        count: usize,
    },
    /// The list as a whole is malformed, e.g. an incomplete polygon (MAV_MISSION_INVALID).
    #[error("{0}")]
    Invalid(String),
}

/// Checks one item for `mission_type` (called as each item arrives, so the
/// upload is refused with the right code at the first bad item).
pub fn check_item(
    seq: u16,
    item: &MissionItem,
    mission_type: MissionType,
) -> Result<(), MissionError> {
    let supported: &[u16] = match mission_type {
        MissionType::Mission => &[
            cmd::NAV_WAYPOINT,
            cmd::NAV_LOITER_UNLIM,
            cmd::NAV_LOITER_TURNS,
            cmd::NAV_LOITER_TIME,
            cmd::NAV_RETURN_TO_LAUNCH,
            cmd::NAV_DELAY,
            cmd::CONDITION_DELAY,
            cmd::DO_JUMP,
            cmd::DO_CHANGE_SPEED,
            cmd::DO_SET_HOME,
        ],
        MissionType::Fence => &[
            cmd::NAV_FENCE_RETURN_POINT,
            cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
            cmd::NAV_FENCE_CIRCLE_INCLUSION,
            cmd::NAV_FENCE_CIRCLE_EXCLUSION,
        ],
        MissionType::Rally => &[],
    };
    if !supported.contains(&item.command) {
        return Err(MissionError::UnsupportedCommand {
            seq,
            command: item.command,
            mission_type,
        });
    }
    // NaN means "unused" in the mission protocol; infinities are never valid.
    if let Some((i, v)) = item
        .params
        .iter()
        .enumerate()
        .find(|(_, p)| p.is_infinite())
    {
        return Err(MissionError::InvalidParam {
            seq,
            param: i as u8 + 1,
            value: f64::from(*v),
            reason: "must be finite",
        });
    }
    if item.has_position() {
        if !GLOBAL_FRAMES.contains(&item.frame) {
            return Err(MissionError::UnsupportedFrame {
                seq,
                frame: item.frame,
            });
        }
        if !(-90.0..=90.0).contains(&item.lat_deg()) || item.x == 0 && item.y == 0 {
            return Err(MissionError::InvalidParam {
                seq,
                param: 5,
                value: item.lat_deg(),
                reason: "latitude in [-90, 90] degrees, not 0,0",
            });
        }
        if !(-180.0..=180.0).contains(&item.lon_deg()) {
            return Err(MissionError::InvalidParam {
                seq,
                param: 6,
                value: item.lon_deg(),
                reason: "longitude in [-180, 180] degrees",
            });
        }
    } else if !GLOBAL_FRAMES.contains(&item.frame) && item.frame != FRAME_MISSION {
        return Err(MissionError::UnsupportedFrame {
            seq,
            frame: item.frame,
        });
    }
    let p = item.params;
    let bad = |param: u8, value: f32, reason: &'static str| MissionError::InvalidParam {
        seq,
        param,
        value: f64::from(value),
        reason,
    };
    match item.command {
        cmd::NAV_WAYPOINT if p[0].is_finite() && p[0] < 0.0 => {
            Err(bad(1, p[0], "hold time >= 0 s"))
        }
        cmd::NAV_WAYPOINT if p[1].is_nan() || p[1] < 0.0 => {
            Err(bad(2, p[1], "acceptance radius >= 0 m"))
        }
        cmd::NAV_DELAY if p[0].is_nan() || p[0] < 0.0 => Err(bad(
            1,
            p[0],
            "delay >= 0 s (time-of-day delays are not supported)",
        )),
        cmd::CONDITION_DELAY if p[0].is_nan() || p[0] < 0.0 => Err(bad(1, p[0], "delay >= 0 s")),
        cmd::DO_JUMP if p[0].is_nan() || p[0] < 1.0 || p[0].fract() != 0.0 => {
            Err(bad(1, p[0], "target seq, an integer >= 1 (seq 0 is home)"))
        }
        cmd::DO_JUMP if p[1].is_nan() || p[1] < -1.0 || p[1].fract() != 0.0 => Err(bad(
            2,
            p[1],
            "repeat count, an integer >= 0, or -1 for forever",
        )),
        cmd::NAV_LOITER_TIME if p[0].is_nan() || p[0] < 0.0 => {
            Err(bad(1, p[0], "loiter time >= 0 s"))
        }
        cmd::NAV_LOITER_TURNS if p[0].is_nan() || p[0] <= 0.0 => Err(bad(1, p[0], "turns > 0")),
        cmd::DO_CHANGE_SPEED if p[1].is_nan() || (p[1] < 0.0 && p[1] != -1.0 && p[1] != -2.0) => {
            Err(bad(
                2,
                p[1],
                "speed >= 0 m/s, -1 for no change or -2 for the default",
            ))
        }
        cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION | cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION
            if p[0].is_nan() || p[0] < 3.0 || p[0].fract() != 0.0 =>
        {
            Err(bad(1, p[0], "vertex count, an integer >= 3"))
        }
        cmd::NAV_FENCE_CIRCLE_INCLUSION | cmd::NAV_FENCE_CIRCLE_EXCLUSION
            if p[0].is_nan() || p[0] <= 0.0 =>
        {
            Err(bad(1, p[0], "radius > 0 m"))
        }
        _ => Ok(()),
    }
}

/// Checks a whole list (every item, then list-level structure).
pub fn check_list(items: &[MissionItem], mission_type: MissionType) -> Result<(), MissionError> {
    if items.len() > MAX_ITEMS {
        return Err(MissionError::NoSpace { count: items.len() });
    }
    for (i, it) in items.iter().enumerate() {
        check_item(i as u16, it, mission_type)?;
        if it.command == cmd::DO_JUMP {
            let target = jump_target(it);
            if usize::from(target) >= items.len() || target == i as u16 {
                return Err(MissionError::InvalidParam {
                    seq: i as u16,
                    param: 1,
                    value: f64::from(it.params[0]),
                    reason: "jump target must be another item of the mission",
                });
            }
        }
    }
    if mission_type == MissionType::Fence {
        // Polygon groups must be complete: n consecutive items of the same kind.
        let mut i = 0;
        while i < items.len() {
            let it = &items[i];
            if matches!(
                it.command,
                cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION | cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION
            ) {
                let n = it.params[0] as usize;
                let group = &items[i..(i + n).min(items.len())];
                if group.len() < n
                    || group
                        .iter()
                        .any(|g| g.command != it.command || g.params[0] as usize != n)
                {
                    return Err(MissionError::Invalid(format!(
                        "fence polygon starting at item {i} needs {n} vertices of the same kind"
                    )));
                }
                i += n;
            } else {
                i += 1;
            }
        }
    }
    Ok(())
}

/// The list index a DO_JUMP goes to (param1 is a wire seq, home = 0).
pub fn jump_target(item: &MissionItem) -> u16 {
    (item.params[0].max(1.0) as u16).saturating_sub(1)
}

/// Executions done so far of each DO_JUMP, by list index.
pub type JumpCounts = std::collections::BTreeMap<u16, u16>;

/// Most items [`walk`] visits before it gives up (a jump loop without a NAV item).
const WALK_LIMIT: usize = 100_000;

/// Walks the non-NAV items from index `from` as a mission run does: follows
/// DO_JUMPs while their repeat count lasts (counting in `jumps`), collects
/// the other DO and CONDITION items in order, and stops at the next NAV
/// item. Returns (those items' indices, the NAV item's index; `None` at the
/// end of the mission or in a jump loop that never reaches a NAV item).
pub fn walk(items: &[MissionItem], from: u16, jumps: &mut JumpCounts) -> (Vec<u16>, Option<u16>) {
    let mut dos = Vec::new();
    let mut i = from;
    for _ in 0..WALK_LIMIT {
        let Some(it) = items.get(usize::from(i)) else {
            return (dos, None);
        };
        if it.is_nav() {
            return (dos, Some(i));
        }
        if it.command == cmd::DO_JUMP {
            let done = jumps.entry(i).or_insert(0);
            let repeat = it.params[1];
            if repeat < 0.0 || f32::from(*done) < repeat {
                *done = done.saturating_add(1);
                i = jump_target(it);
                continue;
            }
        } else {
            dos.push(i);
        }
        i += 1;
    }
    (dos, None)
}

/// Builds the fence zones from a checked FENCE list; `to_ne` maps
/// (lat_deg, lon_deg) to local [north, east] metres.
pub fn build_fence(items: &[MissionItem], to_ne: impl Fn(f64, f64) -> Vector2<f64>) -> Fence {
    let mut zones = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let it = &items[i];
        match it.command {
            cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION | cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                let n = (it.params[0] as usize).max(1);
                let verts = items[i..(i + n).min(items.len())]
                    .iter()
                    .map(|g| to_ne(g.lat_deg(), g.lon_deg()))
                    .collect();
                zones.push(Zone::Polygon {
                    inclusion: it.command == cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                    vertices_m: verts,
                });
                i += n;
            }
            cmd::NAV_FENCE_CIRCLE_INCLUSION | cmd::NAV_FENCE_CIRCLE_EXCLUSION => {
                zones.push(Zone::Circle {
                    inclusion: it.command == cmd::NAV_FENCE_CIRCLE_INCLUSION,
                    center_m: to_ne(it.lat_deg(), it.lon_deg()),
                    radius_m: f64::from(it.params[0]),
                });
                i += 1;
            }
            _ => i += 1,
        }
    }
    Fence { zones }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waypoint_accepted() {
        assert_eq!(
            check_item(0, &MissionItem::waypoint(47.0, 8.0), MissionType::Mission),
            Ok(())
        );
    }

    #[test]
    fn unsupported_command_refused_with_seq() {
        let it = MissionItem {
            command: 22, // NAV_TAKEOFF
            ..MissionItem::waypoint(47.0, 8.0)
        };
        assert!(matches!(
            check_item(3, &it, MissionType::Mission),
            Err(MissionError::UnsupportedCommand {
                seq: 3,
                command: 22,
                ..
            })
        ));
    }

    #[test]
    fn local_frame_refused() {
        let it = MissionItem {
            frame: 1,
            ..MissionItem::waypoint(47.0, 8.0)
        };
        assert!(matches!(
            check_item(0, &it, MissionType::Mission),
            Err(MissionError::UnsupportedFrame { frame: 1, .. })
        ));
    }

    #[test]
    fn latitude_out_of_range_refused_as_param5() {
        let it = MissionItem {
            x: 950_000_000,
            ..MissionItem::waypoint(47.0, 8.0)
        };
        assert!(matches!(
            check_item(0, &it, MissionType::Mission),
            Err(MissionError::InvalidParam { param: 5, .. })
        ));
    }

    #[test]
    fn waypoint_refused_in_fence_list() {
        assert!(matches!(
            check_item(0, &MissionItem::waypoint(47.0, 8.0), MissionType::Fence),
            Err(MissionError::UnsupportedCommand { .. })
        ));
    }

    fn vertex(inclusion: bool, n: f32, lat: f64, lon: f64) -> MissionItem {
        MissionItem {
            command: if inclusion {
                cmd::NAV_FENCE_POLYGON_VERTEX_INCLUSION
            } else {
                cmd::NAV_FENCE_POLYGON_VERTEX_EXCLUSION
            },
            params: [n, 0.0, 0.0, 0.0],
            ..MissionItem::waypoint(lat, lon)
        }
    }

    #[test]
    fn incomplete_polygon_refused() {
        let items = vec![
            vertex(true, 4.0, 1.0, 1.0),
            vertex(true, 4.0, 1.0, 2.0),
            vertex(true, 4.0, 2.0, 2.0),
        ];
        assert!(matches!(
            check_list(&items, MissionType::Fence),
            Err(MissionError::Invalid(_))
        ));
    }

    #[test]
    fn fence_polygon_built_in_local_metres() {
        let items = vec![
            vertex(true, 3.0, 1.0, 1.0),
            vertex(true, 3.0, 1.0, 2.0),
            vertex(true, 3.0, 2.0, 2.0),
        ];
        assert_eq!(check_list(&items, MissionType::Fence), Ok(()));
        let f = build_fence(&items, |lat, lon| Vector2::new(lat * 100.0, lon * 100.0));
        assert_eq!(f.zones.len(), 1);
        match &f.zones[0] {
            Zone::Polygon {
                inclusion,
                vertices_m,
            } => {
                assert!(*inclusion);
                assert_eq!(vertices_m.len(), 3);
                assert!((vertices_m[2] - Vector2::new(200.0, 200.0)).norm() < 1e-9);
            }
            z => panic!("expected polygon, got {z:?}"),
        }
    }

    #[test]
    fn too_many_items_is_no_space() {
        let items = vec![MissionItem::waypoint(47.0, 8.0); MAX_ITEMS + 1];
        assert!(matches!(
            check_list(&items, MissionType::Mission),
            Err(MissionError::NoSpace { .. })
        ));
    }
}
