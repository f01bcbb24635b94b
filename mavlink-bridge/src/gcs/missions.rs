//! Mission protocol (MISSION and FENCE types; RALLY downloads as empty).
//!
//! Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n) -> MISSION_ITEM_INT ...
//! -> MISSION_ACK. Items are collected aside and handed to the vehicle only
//! when all have arrived and passed the checks, so an interrupted or refused
//! upload leaves the current mission untouched. A missing item is
//! re-requested after `mission_item_timeout_s`, up to `mission_retries`
//! times, then the upload is cancelled (MISSION_ACK OPERATION_CANCELLED).
//! Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then each
//! MISSION_REQUEST_INT (or the legacy MISSION_REQUEST, answered with
//! MISSION_ITEM as ArduPilot does) is answered with the item.
//!
//! Partial write (MISSION_WRITE_PARTIAL_LIST start..=end, as ArduPilot:
//! start and end at most the list's wire count, so one item may be
//! appended): those items are requested, then replace their seqs in a copy
//! of the list, checked and stored as a whole. MISSION_REQUEST_PARTIAL_LIST
//! is answered with the items of the range. Each list has its own opaque id
//! ([`autopilot::vehicle::Vehicle::plan_id`]) in MISSION_ACK and MISSION_COUNT.
//!
//! MISSION lists number items as ArduPilot does: seq 0 is home. An upload's
//! seq 0 (QGC sends its planned home there, absolute frame) is taken and
//! dropped; a download's seq 0 is the current home (NAV_WAYPOINT, frame
//! GLOBAL); the vehicle's item k is seq k + 1. FENCE and RALLY lists have
//! no home item.

use autopilot::vehicle::{MissionError, MissionItem, MissionType, mission::MAX_ITEMS};
use mavlink::MessageData;
use mavlink::dialects::common::{
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, MISSION_REQUEST_PARTIAL_LIST_DATA,
    MISSION_WRITE_PARTIAL_LIST_DATA, MavCmd, MavFrame, MavMessage, MavMissionResult,
    MavMissionType,
};
use num_traits::FromPrimitive;

use super::raw::RawMissionItem;
use super::{Out, Service};
use crate::codec::RawFrame;
use crate::link::PeerId;

/// An upload in progress.
#[derive(Clone, Debug)]
pub(super) struct Upload {
    mission_type: MissionType,
    /// Items announced by MISSION_COUNT (wire count, home included).
    count: u16,
    /// Wire items received so far (home included).
    received: u16,
    /// Wire seq of the first item requested (0 for a whole upload).
    first_seq: u16,
    /// A partial write: the list it updates (items before and after the range kept).
    base: Option<Vec<MissionItem>>,
    items: Vec<MissionItem>,
    target_system: u8,
    target_component: u8,
    last_request_s: f64,
    retries: u32,
}

/// Wire seqs before the vehicle's first item: 1 for MISSION (home is seq 0).
fn home_offset(t: MissionType) -> u16 {
    u16::from(t == MissionType::Mission)
}

fn mav_type(t: MissionType) -> MavMissionType {
    match t {
        MissionType::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
        MissionType::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
        MissionType::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
    }
}

/// MAV_MISSION_RESULT for a refusal.
pub fn mission_result(e: &MissionError) -> MavMissionResult {
    use MavMissionResult as R;
    match e {
        MissionError::UnsupportedCommand { .. } => R::MAV_MISSION_UNSUPPORTED,
        MissionError::UnsupportedFrame { .. } => R::MAV_MISSION_UNSUPPORTED_FRAME,
        MissionError::InvalidParam { param, .. } => match param {
            1 => R::MAV_MISSION_INVALID_PARAM1,
            2 => R::MAV_MISSION_INVALID_PARAM2,
            3 => R::MAV_MISSION_INVALID_PARAM3,
            4 => R::MAV_MISSION_INVALID_PARAM4,
            5 => R::MAV_MISSION_INVALID_PARAM5_X,
            6 => R::MAV_MISSION_INVALID_PARAM6_Y,
            _ => R::MAV_MISSION_INVALID_PARAM7,
        },
        MissionError::NoSpace { .. } => R::MAV_MISSION_NO_SPACE,
        MissionError::InvalidSequence { .. } => R::MAV_MISSION_INVALID_SEQUENCE,
        MissionError::Invalid(_) => R::MAV_MISSION_INVALID,
    }
}

impl Service {
    fn mission_ack(
        &self,
        peer: PeerId,
        ts: u8,
        tc: u8,
        t: MavMissionType,
        r: MavMissionResult,
    ) -> Out {
        Out::to(
            peer,
            MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: ts,
                target_component: tc,
                mavtype: r,
                mission_type: t,
                opaque_id: MissionType::from_mav(t as u8)
                    .map_or(0, |mt| self.vehicle.lock().plan_id(mt)),
            }),
        )
    }

    /// MISSION_ACK(UNSUPPORTED) for a mission type we do not store, echoing
    /// the type when the dialect knows it (else MAV_MISSION_TYPE_ALL).
    fn unsupported_type(&self, peer: PeerId, f: &RawFrame, mission_type: u8) -> Out {
        let t =
            MavMissionType::from_u8(mission_type).unwrap_or(MavMissionType::MAV_MISSION_TYPE_ALL);
        self.mission_ack(
            peer,
            f.system_id,
            f.component_id,
            t,
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
        )
    }

    fn request_item(&self, peer: PeerId, up: &Upload, seq: u16) -> Out {
        Out::to(
            peer,
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: up.target_system,
                target_component: up.target_component,
                mission_type: mav_type(up.mission_type),
            }),
        )
    }

    pub(super) fn mission_count(
        &mut self,
        now_s: f64,
        peer: PeerId,
        f: &RawFrame,
        m: &MISSION_COUNT_DATA,
    ) -> Vec<Out> {
        let (ts, tc) = (f.system_id, f.component_id);
        let Some(mt) = MissionType::from_mav(m.mission_type as u8) else {
            return vec![self.mission_ack(
                peer,
                ts,
                tc,
                m.mission_type,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            )];
        };
        // A new count replaces any upload in progress from this peer.
        self.uploads.remove(&peer);
        let offset = home_offset(mt);
        if usize::from(m.count.saturating_sub(offset)) > MAX_ITEMS {
            self.vehicle.lock().announce(
                now_s,
                autopilot::vehicle::Severity::Error,
                format!(
                    "Mission upload refused: {} items, limit {MAX_ITEMS}",
                    m.count
                ),
            );
            return vec![self.mission_ack(
                peer,
                ts,
                tc,
                m.mission_type,
                MavMissionResult::MAV_MISSION_NO_SPACE,
            )];
        }
        if mt == MissionType::Rally && m.count > offset {
            return vec![self.mission_ack(
                peer,
                ts,
                tc,
                m.mission_type,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            )];
        }
        if m.count == 0 {
            // Nothing to transfer (a home-only mission still sends its seq 0).
            let r = self.vehicle.lock().replace_mission(now_s, mt, Vec::new());
            let code = r
                .as_ref()
                .map_or_else(mission_result, |_| MavMissionResult::MAV_MISSION_ACCEPTED);
            return vec![self.mission_ack(peer, ts, tc, m.mission_type, code)];
        }
        let up = Upload {
            mission_type: mt,
            count: m.count,
            received: 0,
            first_seq: 0,
            base: None,
            items: Vec::with_capacity(usize::from(m.count)),
            target_system: ts,
            target_component: tc,
            last_request_s: now_s,
            retries: 0,
        };
        let out = vec![self.request_item(peer, &up, 0)];
        self.uploads.insert(peer, up);
        out
    }

    pub(super) fn handle_mission_item(
        &mut self,
        now_s: f64,
        peer: PeerId,
        f: &RawFrame,
        it: &RawMissionItem,
    ) -> Vec<Out> {
        let (ts, tc) = (f.system_id, f.component_id);
        let Some(mut up) = self.uploads.remove(&peer) else {
            // Not uploading: ArduPilot answers a stray item with an error ACK.
            return vec![
                self.mission_ack(
                    peer,
                    ts,
                    tc,
                    MavMissionType::from_u8(it.mission_type)
                        .unwrap_or(MavMissionType::MAV_MISSION_TYPE_MISSION),
                    MavMissionResult::MAV_MISSION_ERROR,
                ),
            ];
        };
        let expected = up.first_seq + up.received;
        let mt_wire = mav_type(up.mission_type);
        if it.seq != expected {
            // Duplicate or out of order: ask again for the one we need.
            let out = vec![self.request_item(peer, &up, expected)];
            up.last_request_s = now_s;
            self.uploads.insert(peer, up);
            return out;
        }
        let is_home = it.seq < home_offset(up.mission_type);
        if !is_home {
            let check = self
                .vehicle
                .lock()
                .check_mission_item(it.seq, &it.item, up.mission_type);
            if let Err(e) = check {
                self.vehicle.lock().announce(
                    now_s,
                    autopilot::vehicle::Severity::Error,
                    format!("Mission upload refused: {e}"),
                );
                return vec![self.mission_ack(peer, ts, tc, mt_wire, mission_result(&e))];
            }
            up.items.push(it.item);
        }
        // Seq 0 of a mission is the client's home: taken, not stored (as
        // ArduPilot, home stays what the vehicle has; DO_SET_HOME sets it).
        up.received += 1;
        up.retries = 0;
        up.last_request_s = now_s;
        if up.received < up.count {
            let out = vec![self.request_item(peer, &up, up.first_seq + up.received)];
            self.uploads.insert(peer, up);
            return out;
        }
        let items = match up.base.take() {
            None => up.items,
            Some(mut base) => {
                // List indices of the range (a home seq 0 in it is skipped).
                let off = home_offset(up.mission_type);
                let from = usize::from(up.first_seq.max(off) - off).min(base.len());
                let to = (from + up.items.len()).min(base.len());
                base.splice(from..to, up.items);
                base
            }
        };
        let r = self
            .vehicle
            .lock()
            .replace_mission(now_s, up.mission_type, items);
        match r {
            Ok(()) => vec![self.mission_ack(
                peer,
                ts,
                tc,
                mt_wire,
                MavMissionResult::MAV_MISSION_ACCEPTED,
            )],
            Err(e) => {
                self.vehicle.lock().announce(
                    now_s,
                    autopilot::vehicle::Severity::Error,
                    format!("Mission upload refused: {e}"),
                );
                vec![self.mission_ack(peer, ts, tc, mt_wire, mission_result(&e))]
            }
        }
    }

    pub(super) fn upload_timeouts(&mut self, now_s: f64, out: &mut Vec<Out>) {
        let timeout = self.config.mission_item_timeout_s;
        let max = self.config.mission_retries;
        let peers: Vec<PeerId> = self
            .uploads
            .iter()
            .filter(|(_, u)| now_s - u.last_request_s >= timeout)
            .map(|(p, _)| *p)
            .collect();
        for peer in peers {
            let Some(mut up) = self.uploads.remove(&peer) else {
                continue;
            };
            if up.retries >= max {
                self.vehicle.lock().announce(
                    now_s,
                    autopilot::vehicle::Severity::Warning,
                    format!(
                        "Mission upload timed out at item {} of {}; mission unchanged",
                        up.received, up.count
                    ),
                );
                out.push(self.mission_ack(
                    peer,
                    up.target_system,
                    up.target_component,
                    mav_type(up.mission_type),
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                ));
                continue;
            }
            up.retries += 1;
            up.last_request_s = now_s;
            out.push(self.request_item(peer, &up, up.first_seq + up.received));
            self.uploads.insert(peer, up);
        }
    }

    pub(super) fn mission_request_list(
        &mut self,
        peer: PeerId,
        f: &RawFrame,
        mission_type: u8,
    ) -> Vec<Out> {
        let (ts, tc) = (f.system_id, f.component_id);
        let Some(mt) = MissionType::from_mav(mission_type) else {
            return vec![self.unsupported_type(peer, f, mission_type)];
        };
        let v = self.vehicle.lock();
        let count = v.mission(mt).len() as u16 + home_offset(mt);
        let opaque_id = v.plan_id(mt);
        drop(v);
        vec![Out::to(
            peer,
            MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count,
                target_system: ts,
                target_component: tc,
                mission_type: mav_type(mt),
                opaque_id,
            }),
        )]
    }

    pub(super) fn mission_request(
        &mut self,
        peer: PeerId,
        f: &RawFrame,
        seq: u16,
        mission_type: u8,
        int: bool,
    ) -> Vec<Out> {
        let (ts, tc) = (f.system_id, f.component_id);
        let Some(mt) = MissionType::from_mav(mission_type) else {
            return vec![self.unsupported_type(peer, f, mission_type)];
        };
        let offset = home_offset(mt);
        let item = if seq < offset {
            Some(self.home_item())
        } else {
            self.vehicle
                .lock()
                .mission(mt)
                .get(usize::from(seq - offset))
                .copied()
        };
        let Some(it) = item else {
            return vec![self.mission_ack(
                peer,
                ts,
                tc,
                mav_type(mt),
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
            )];
        };
        let current = u8::from(
            mt == MissionType::Mission
                && seq >= offset
                && self.vehicle.lock().mission_progress().current_seq == seq - offset,
        );
        // Stored items passed the checks, so command and frame are known values.
        let command = MavCmd::from_u16(it.command).unwrap_or(MavCmd::MAV_CMD_NAV_WAYPOINT);
        let frame = MavFrame::from_u8(it.frame).unwrap_or(MavFrame::MAV_FRAME_GLOBAL);
        let msg = if int {
            MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
                param1: it.params[0],
                param2: it.params[1],
                param3: it.params[2],
                param4: it.params[3],
                x: it.x,
                y: it.y,
                z: it.z,
                seq,
                command,
                target_system: ts,
                target_component: tc,
                frame,
                current,
                autocontinue: u8::from(it.autocontinue),
                mission_type: mav_type(mt),
            })
        } else {
            MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
                param1: it.params[0],
                param2: it.params[1],
                param3: it.params[2],
                param4: it.params[3],
                x: it.lat_deg() as f32,
                y: it.lon_deg() as f32,
                z: it.z,
                seq,
                command,
                target_system: ts,
                target_component: tc,
                frame,
                current,
                autocontinue: u8::from(it.autocontinue),
                mission_type: mav_type(mt),
            })
        };
        vec![Out::to(peer, msg)]
    }

    pub(super) fn mission_clear(
        &mut self,
        now_s: f64,
        peer: PeerId,
        f: &RawFrame,
        mission_type: u8,
    ) -> Vec<Out> {
        let (ts, tc) = (f.system_id, f.component_id);
        let types: Vec<MissionType> = if mission_type == 255 {
            vec![MissionType::Mission, MissionType::Fence, MissionType::Rally]
        } else if let Some(t) = MissionType::from_mav(mission_type) {
            vec![t]
        } else {
            return vec![self.unsupported_type(peer, f, mission_type)];
        };
        let mut v = self.vehicle.lock();
        for t in types {
            v.clear_mission(now_s, t);
        }
        drop(v);
        let t =
            MavMissionType::from_u8(mission_type).unwrap_or(MavMissionType::MAV_MISSION_TYPE_ALL);
        vec![self.mission_ack(peer, ts, tc, t, MavMissionResult::MAV_MISSION_ACCEPTED)]
    }

    /// Mission seq 0 as a download gives it: the current home, a
    /// NAV_WAYPOINT in the absolute frame (MAV_FRAME_GLOBAL), as ArduPilot.
    fn home_item(&self) -> MissionItem {
        let h = self.vehicle.lock().home();
        MissionItem {
            command: autopilot::vehicle::mission::cmd::NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_GLOBAL as u8,
            params: [0.0; 4],
            x: (h.lat_deg * 1e7).round() as i32,
            y: (h.lon_deg * 1e7).round() as i32,
            z: h.alt_m as f32,
            autocontinue: true,
        }
    }

    pub(super) fn mission_set_current(&mut self, now_s: f64, _peer: PeerId, seq: u16) -> Vec<Out> {
        let r = self
            .vehicle
            .lock()
            .set_current(now_s, super::commands::wire_to_item(seq));
        if let Err(e) = r {
            self.vehicle.lock().announce(
                now_s,
                autopilot::vehicle::Severity::Error,
                format!("MISSION_SET_CURRENT refused: {e}"),
            );
        }
        // MISSION_CURRENT whether or not the item changed, as the message's
        // definition asks (the GCS sees the refusal as an unchanged seq).
        self.stream_message(now_s, MISSION_CURRENT_DATA::ID)
            .into_iter()
            .map(Out::all)
            .collect()
    }

    /// MISSION_WRITE_PARTIAL_LIST: requests the items start..=end (wire
    /// seqs), then stores them over those of the current list; refused with
    /// MAV_MISSION_ERROR when the range is outside the list, as ArduPilot.
    pub(super) fn mission_write_partial(
        &mut self,
        now_s: f64,
        peer: PeerId,
        f: &RawFrame,
        m: &MISSION_WRITE_PARTIAL_LIST_DATA,
    ) -> Vec<Out> {
        let (ts, tc) = (f.system_id, f.component_id);
        let Some(mt) = MissionType::from_mav(m.mission_type as u8) else {
            return vec![self.unsupported_type(peer, f, m.mission_type as u8)];
        };
        let base = self.vehicle.lock().mission(mt).to_vec();
        let wire_count = base.len() as i32 + i32::from(home_offset(mt));
        let (start, end) = (i32::from(m.start_index), i32::from(m.end_index));
        if start < 0 || end < start || start > wire_count || end > wire_count {
            self.vehicle.lock().announce(
                now_s,
                autopilot::vehicle::Severity::Warning,
                format!(
                    "Partial mission write {start}..{end} refused: the list has {wire_count} items"
                ),
            );
            return vec![self.mission_ack(
                peer,
                ts,
                tc,
                mav_type(mt),
                MavMissionResult::MAV_MISSION_ERROR,
            )];
        }
        self.uploads.remove(&peer);
        let up = Upload {
            mission_type: mt,
            count: (end - start + 1) as u16,
            received: 0,
            first_seq: start as u16,
            base: Some(base),
            items: Vec::new(),
            target_system: ts,
            target_component: tc,
            last_request_s: now_s,
            retries: 0,
        };
        let out = vec![self.request_item(peer, &up, up.first_seq)];
        self.uploads.insert(peer, up);
        out
    }

    /// MISSION_REQUEST_PARTIAL_LIST: the items start..=end (end -1 = to the
    /// end of the list), each as MISSION_ITEM_INT.
    pub(super) fn mission_request_partial(
        &mut self,
        peer: PeerId,
        f: &RawFrame,
        m: &MISSION_REQUEST_PARTIAL_LIST_DATA,
    ) -> Vec<Out> {
        let (ts, tc) = (f.system_id, f.component_id);
        let Some(mt) = MissionType::from_mav(m.mission_type as u8) else {
            return vec![self.unsupported_type(peer, f, m.mission_type as u8)];
        };
        let wire_count = self.vehicle.lock().mission(mt).len() as i32 + i32::from(home_offset(mt));
        let start = i32::from(m.start_index);
        let end = if m.end_index < 0 {
            wire_count - 1
        } else {
            i32::from(m.end_index)
        };
        if start < 0 || end < start || end >= wire_count {
            return vec![self.mission_ack(
                peer,
                ts,
                tc,
                mav_type(mt),
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
            )];
        }
        (start..=end)
            .flat_map(|seq| self.mission_request(peer, f, seq as u16, mt.to_mav(), true))
            .collect()
    }
}
