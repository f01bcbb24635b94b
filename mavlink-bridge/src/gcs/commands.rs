//! COMMAND_LONG / COMMAND_INT: every command is answered with COMMAND_ACK.

use autopilot::vehicle::{FORCE_ARM_MAGIC, GeoPoint, Mode, Severity, VehicleError};
use mavlink::MessageData;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, MANUAL_CONTROL_DATA, MavFrame, MavMessage, MavModeFlag,
    REQUEST_DATA_STREAM_DATA, SET_MODE_DATA, SET_POSITION_TARGET_GLOBAL_INT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, TIMESYNC_DATA,
};
use nalgebra::Vector2;

/// POSITION_TARGET_TYPEMASK bits: x and y ignored.
const MASK_POS: u16 = 0b11;
/// vx and vy ignored.
const MASK_VEL: u16 = 0b1_1000;
/// yaw and yaw rate ignored.
const MASK_YAW: u16 = 0b1100_0000_0000;
/// Least time between two announcements of a refused position target, s.
const TARGET_REFUSAL_PERIOD_S: f64 = 5.0;

use super::raw::{RawCommand, command_ack_payload};
use super::{Out, Payload, Service, statustext};
use crate::codec::RawFrame;
use crate::link::PeerId;

/// MAV_CMD numbers handled here.
pub mod id {
    /// MAV_CMD_NAV_RETURN_TO_LAUNCH.
    pub const NAV_RETURN_TO_LAUNCH: u16 = 20;
    /// MAV_CMD_DO_SET_MODE.
    pub const DO_SET_MODE: u16 = 176;
    /// MAV_CMD_DO_CHANGE_SPEED.
    pub const DO_CHANGE_SPEED: u16 = 178;
    /// MAV_CMD_DO_SET_HOME.
    pub const DO_SET_HOME: u16 = 179;
    /// MAV_CMD_DO_REPOSITION.
    pub const DO_REPOSITION: u16 = 192;
    /// MAV_CMD_DO_FENCE_ENABLE: param1 0 off, 1 on, 2 "floor off" (no floor on a boat).
    pub const DO_FENCE_ENABLE: u16 = 207;
    /// MAV_CMD_DO_SET_MISSION_CURRENT.
    pub const DO_SET_MISSION_CURRENT: u16 = 224;
    /// MAV_CMD_MISSION_START.
    pub const MISSION_START: u16 = 300;
    /// MAV_CMD_COMPONENT_ARM_DISARM.
    pub const COMPONENT_ARM_DISARM: u16 = 400;
    /// MAV_CMD_GET_HOME_POSITION.
    pub const GET_HOME_POSITION: u16 = 410;
    /// MAV_CMD_GET_MESSAGE_INTERVAL.
    pub const GET_MESSAGE_INTERVAL: u16 = 510;
    /// MAV_CMD_SET_MESSAGE_INTERVAL.
    pub const SET_MESSAGE_INTERVAL: u16 = 511;
    /// MAV_CMD_REQUEST_MESSAGE.
    pub const REQUEST_MESSAGE: u16 = 512;
    /// MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES.
    pub const REQUEST_AUTOPILOT_CAPABILITIES: u16 = 520;
    /// MAV_CMD_USER_1: start the identification manoeuvres
    /// (`autopilot::ident`; params ignored, IDENT_* set the amplitudes).
    pub const USER_1: u16 = 31010;
}

/// MAV_RESULT values.
pub mod result {
    /// MAV_RESULT_ACCEPTED.
    pub const ACCEPTED: u8 = 0;
    /// MAV_RESULT_TEMPORARILY_REJECTED.
    pub const TEMPORARILY_REJECTED: u8 = 1;
    /// MAV_RESULT_DENIED.
    pub const DENIED: u8 = 2;
    /// MAV_RESULT_UNSUPPORTED.
    pub const UNSUPPORTED: u8 = 3;
    /// MAV_RESULT_FAILED.
    pub const FAILED: u8 = 4;
}

/// COMPONENT_ARM_DISARM param2 values that skip the checks: ArduPilot's
/// force-arm 2989 (what QGC's "Force Arm" sends, Vehicle::forceArm) and its
/// force-disarm 21196 (MAVSDK's arm_force and QGC's emergency stop); either
/// forces arming and disarming alike.
const FORCE_MAGIC: [f32; 2] = [2989.0, FORCE_ARM_MAGIC];

/// The SET_MODE message id, echoed as the command of its COMMAND_ACK as
/// ArduPilot does (GCS_MAVLINK::handle_set_mode).
const SET_MODE_ACK_COMMAND: u16 = 11;

/// A mission seq on the wire (home = 0) as the vehicle's item index: seq 0,
/// home, is never flown, so it means the first item, as seq 1 does.
pub(super) fn wire_to_item(seq: u16) -> u16 {
    seq.saturating_sub(1)
}

/// DO_REPOSITION param2 bit: switch to GUIDED.
const MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: u32 = 1;

fn result_of(e: &VehicleError) -> u8 {
    match e {
        VehicleError::NotNow(_) => result::TEMPORARILY_REJECTED,
        VehicleError::PreArm(_) | VehicleError::Denied(_) | VehicleError::Mission(_) => {
            result::DENIED
        }
    }
}

impl Service {
    fn ack(&self, peer: PeerId, frame: &RawFrame, command: u16, res: u8) -> Out {
        Out {
            dest: super::Dest::Peer(peer),
            payload: Payload::Raw {
                id: COMMAND_ACK_DATA::ID,
                extra_crc: COMMAND_ACK_DATA::EXTRA_CRC,
                payload: command_ack_payload(command, res, frame.system_id, frame.component_id),
            },
            stream: false,
        }
    }

    /// Announces a refusal the vehicle did not announce itself.
    fn refuse_text(&self, now_s: f64, text: &str) {
        self.vehicle.lock().announce(now_s, Severity::Error, text);
    }

    pub(super) fn handle_command(
        &mut self,
        now_s: f64,
        peer: PeerId,
        frame: &RawFrame,
        c: &RawCommand,
    ) -> Vec<Out> {
        let mut out = Vec::new();
        let p = c.params;
        let res: Result<(), VehicleError> = match c.command {
            id::COMPONENT_ARM_DISARM => {
                let force = FORCE_MAGIC.iter().any(|m| (p[1] - m).abs() < 0.5);
                let mut v = self.vehicle.lock();
                if p[0] >= 0.5 {
                    v.arm(now_s, force)
                } else {
                    v.disarm(now_s, force)
                }
            }
            id::DO_SET_MODE => {
                let base = p[0].max(0.0) as u32;
                let custom = p[1].max(0.0) as u32;
                if base & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32 == 0 {
                    Err(VehicleError::Denied(format!(
                        "DO_SET_MODE: base mode {base} without CUSTOM_MODE_ENABLED"
                    )))
                } else if p[2].is_finite() && p[2] != 0.0 {
                    // A sub-mode (PX4's encoding: param2 main mode, param3
                    // sub-mode) means another mode than the Rover number
                    // param2 names: refused rather than guessed.
                    Err(VehicleError::Denied(format!(
                        "DO_SET_MODE: sub-mode {} not supported (ArduPilot Rover modes have none)",
                        p[2]
                    )))
                } else {
                    self.set_custom_mode(now_s, custom)
                }
            }
            id::MISSION_START => {
                // param1 is a wire seq (home = 0): 0 and 1 both start at the first item.
                let first = (p[0] >= 1.5).then(|| wire_to_item(p[0] as u16));
                self.vehicle.lock().start_mission(now_s, first)
            }
            id::NAV_RETURN_TO_LAUNCH => self.vehicle.lock().set_mode(now_s, Mode::Rtl),
            id::USER_1 => self.vehicle.lock().start_ident(now_s),
            id::DO_SET_HOME => {
                let home = if p[0] >= 0.5 {
                    None
                } else {
                    let (lat, lon) = c.lat_lon_deg();
                    Some(GeoPoint {
                        lat_deg: lat,
                        lon_deg: lon,
                        ..Default::default()
                    })
                };
                let r = self.vehicle.lock().set_home(now_s, home);
                if r.is_ok() {
                    out.extend(
                        self.stream_message(
                            now_s,
                            mavlink::dialects::common::HOME_POSITION_DATA::ID,
                        )
                        .into_iter()
                        .map(Out::all),
                    );
                }
                r
            }
            id::DO_CHANGE_SPEED => self.vehicle.lock().change_speed(now_s, f64::from(p[1])),
            id::DO_FENCE_ENABLE => {
                // Through FENCE_ENABLE, so it is validated, saved and shown
                // like a parameter change (ArduPilot's AC_Fence::enable).
                let x = p[0];
                if (x - 2.0).abs() < 0.5 {
                    Ok(()) // "disable floor only": a boat has no floor
                } else if x.abs() < 0.5 || (x - 1.0).abs() < 0.5 {
                    let on = x >= 0.5;
                    let mut v = self.vehicle.lock();
                    match v.param_set(now_s, "FENCE_ENABLE", f32::from(u8::from(on))) {
                        Ok(_) => {
                            let text = if on {
                                "Fence enabled"
                            } else {
                                "Fence disabled"
                            };
                            v.announce(now_s, Severity::Info, text);
                            Ok(())
                        }
                        Err(e) => Err(VehicleError::Denied(e.to_string())),
                    }
                } else {
                    Err(VehicleError::Denied(format!(
                        "DO_FENCE_ENABLE: param1 {x} invalid (0 off, 1 on, 2 floor off)"
                    )))
                }
            }
            id::DO_REPOSITION => {
                let (lat, lon) = c.lat_lon_deg();
                let flags = if p[1].is_finite() {
                    p[1].max(0.0) as u32
                } else {
                    0
                };
                let mut v = self.vehicle.lock();
                let r = v.guided_goto(
                    now_s,
                    GeoPoint {
                        lat_deg: lat,
                        lon_deg: lon,
                        ..Default::default()
                    },
                    flags & MAV_DO_REPOSITION_FLAGS_CHANGE_MODE != 0,
                );
                if r.is_ok() && p[0].is_finite() && p[0] > 0.0 {
                    let _ = v.change_speed(now_s, f64::from(p[0]));
                }
                r
            }
            id::DO_SET_MISSION_CURRENT => {
                // param1 -1 = the current item (a reset only), param2 1 =
                // reset DO_JUMP counters and a completed mission.
                let seq = (p[0] >= -0.5).then(|| wire_to_item(p[0].max(0.0) as u16));
                let reset = p[1] >= 0.5;
                let r = self.vehicle.lock().set_current_reset(now_s, seq, reset);
                // MISSION_CURRENT whether or not it changed (the command's definition).
                let current: Vec<Out> = self
                    .stream_message(now_s, mavlink::dialects::common::MISSION_CURRENT_DATA::ID)
                    .into_iter()
                    .map(Out::all)
                    .collect();
                if let Err(e) = r {
                    // Out of range: MAV_RESULT_FAILED, as the command defines.
                    self.refuse_text(now_s, &format!("DO_SET_MISSION_CURRENT: {e}"));
                    let mut o = vec![self.ack(peer, frame, c.command, result::FAILED)];
                    o.extend(current);
                    return o;
                }
                out.extend(current);
                Ok(())
            }
            id::GET_HOME_POSITION => {
                out.extend(
                    self.stream_message(now_s, mavlink::dialects::common::HOME_POSITION_DATA::ID)
                        .into_iter()
                        .map(|m| Out::to(peer, m)),
                );
                Ok(())
            }
            id::REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(Out::to(peer, self.autopilot_version()));
                Ok(())
            }
            id::REQUEST_MESSAGE => {
                let msg_id = p[0].max(0.0) as u32;
                let msgs = self.requested_message(now_s, msg_id, p[1]);
                if msgs.is_empty() {
                    // The ACK says it; a STATUSTEXT would put a red line in
                    // QGC for every probe (COMPONENT_INFORMATION, ...).
                    self.stats.unsupported_commands += 1;
                    tracing::debug!("REQUEST_MESSAGE {msg_id}: not available");
                    out.insert(0, self.ack(peer, frame, c.command, result::UNSUPPORTED));
                    return out;
                }
                // ACK first, then the message, as the protocol asks.
                out.push(self.ack(peer, frame, c.command, result::ACCEPTED));
                out.extend(msgs.into_iter().map(|m| Out::to(peer, m)));
                return out;
            }
            id::SET_MESSAGE_INTERVAL => {
                let msg_id = p[0].max(0.0) as u32;
                match self
                    .streams_of(now_s, peer)
                    .set_interval(now_s, msg_id, p[1])
                {
                    Ok(()) => Ok(()),
                    Err(reason) => Err(VehicleError::Denied(format!(
                        "SET_MESSAGE_INTERVAL: {reason}"
                    ))),
                }
            }
            id::GET_MESSAGE_INTERVAL => {
                let msg_id = p[0].max(0.0) as u32;
                let mi = self.streams_of(now_s, peer).message_interval(msg_id);
                out.push(Out::to(peer, mi));
                Ok(())
            }
            other => {
                self.stats.unsupported_commands += 1;
                tracing::debug!("unsupported command {other}");
                return vec![self.ack(peer, frame, other, result::UNSUPPORTED)];
            }
        };
        if res.is_ok() && c.command == id::DO_SET_MODE {
            // The new mode at once: QGC's _setFlightModeAndValidate waits
            // only 1.3 s for a HEARTBEAT showing it.
            out.push(Out::all(self.heartbeat()));
        }
        let code = match &res {
            Ok(()) => result::ACCEPTED,
            Err(e) => {
                // Vehicle methods announce their own refusals; the ones made
                // here (or silent in the vehicle) are announced now.
                if !matches!(e, VehicleError::PreArm(_)) {
                    self.refuse_text(now_s, &e.to_string());
                }
                result_of(e)
            }
        };
        out.insert(0, self.ack(peer, frame, c.command, code));
        out
    }

    fn set_custom_mode(&mut self, now_s: f64, custom: u32) -> Result<(), VehicleError> {
        match Mode::from_custom_mode(custom) {
            Some(m) => self.vehicle.lock().set_mode(now_s, m),
            None => Err(VehicleError::Denied(format!("mode {custom} not available"))),
        }
    }

    /// SET_MODE (legacy; pymavlink's `set_mode` and MAVProxy send it):
    /// answered as ArduPilot does, with COMMAND_ACK whose command is the
    /// message id 11, then a HEARTBEAT showing the mode at once; refusals
    /// also go out as STATUSTEXT.
    pub(super) fn set_mode_msg(
        &mut self,
        now_s: f64,
        peer: PeerId,
        frame: &RawFrame,
        m: &SET_MODE_DATA,
    ) -> Vec<Out> {
        let code = if !m
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        {
            self.refuse_text(now_s, "SET_MODE without CUSTOM_MODE_ENABLED");
            result::DENIED
        } else {
            match self.set_custom_mode(now_s, m.custom_mode) {
                Ok(()) => result::ACCEPTED,
                Err(e) => {
                    if matches!(e, VehicleError::Denied(_)) {
                        self.refuse_text(now_s, &e.to_string());
                    }
                    result_of(&e)
                }
            }
        };
        vec![
            self.ack(peer, frame, SET_MODE_ACK_COMMAND, code),
            Out::all(self.heartbeat()),
        ]
    }

    /// SET_POSITION_TARGET_GLOBAL_INT in GUIDED, type_mask honoured: a
    /// position goes there (at the speed of the velocity, when one is given
    /// too); a velocity alone is driven (NED) until it is 3 s old; the same
    /// target again changes nothing, a new one continues the velocity.
    pub(super) fn position_target(
        &mut self,
        now_s: f64,
        _peer: PeerId,
        m: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
    ) -> Vec<Out> {
        let mask = m.type_mask.bits();
        let target = (mask & MASK_POS == 0).then(|| GeoPoint {
            lat_deg: f64::from(m.lat_int) * 1e-7,
            lon_deg: f64::from(m.lon_int) * 1e-7,
            ..Default::default()
        });
        let vel = (mask & MASK_VEL == 0).then(|| Vector2::new(f64::from(m.vx), f64::from(m.vy)));
        self.apply_target(now_s, mask, target, vel);
        Vec::new()
    }

    /// SET_POSITION_TARGET_LOCAL_NED: as the global one, in MAV_FRAME_LOCAL_NED
    /// (metres from the local origin), LOCAL_OFFSET_NED (from the boat),
    /// BODY_NED (velocity in the body frame) or BODY_OFFSET_NED (position
    /// offset and velocity in the body frame); other frames are refused.
    pub(super) fn position_target_local(
        &mut self,
        now_s: f64,
        m: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    ) -> Vec<Out> {
        let mask = m.type_mask.bits();
        let (origin, est) = {
            let v = self.vehicle.lock();
            (v.origin(), v.telemetry().observation.estimate)
        };
        let (pos, psi) = est.map_or((None, 0.0), |s| (Some(s.position()), s.psi_rad));
        let rot = |x: f64, y: f64| {
            let (sn, cs) = psi.sin_cos();
            Vector2::new(cs * x - sn * y, sn * x + cs * y)
        };
        let (px, py) = (f64::from(m.x), f64::from(m.y));
        let (vx, vy) = (f64::from(m.vx), f64::from(m.vy));
        let (p_ne, v_ne) = match m.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_NED => (Some(Vector2::new(px, py)), Vector2::new(vx, vy)),
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => {
                (pos.map(|p| p + Vector2::new(px, py)), Vector2::new(vx, vy))
            }
            MavFrame::MAV_FRAME_BODY_NED => (pos.map(|p| p + rot(px, py)), rot(vx, vy)),
            MavFrame::MAV_FRAME_BODY_OFFSET_NED => (pos.map(|p| p + rot(px, py)), rot(vx, vy)),
            f => {
                self.target_refused(now_s, &format!("position target frame {f:?} not supported"));
                return Vec::new();
            }
        };
        let target = if mask & MASK_POS == 0 {
            match p_ne.and_then(|ne| autopilot::vehicle::deps::from_ne(&origin, ne)) {
                Some(g) => Some(g),
                None => {
                    self.target_refused(now_s, "position target refused: no position estimate");
                    return Vec::new();
                }
            }
        } else {
            None
        };
        let vel = (mask & MASK_VEL == 0).then_some(v_ne);
        self.apply_target(now_s, mask, target, vel);
        Vec::new()
    }

    fn apply_target(
        &mut self,
        now_s: f64,
        mask: u16,
        target: Option<GeoPoint>,
        vel: Option<Vector2<f64>>,
    ) {
        let r = match (target, vel) {
            (Some(g), v) => {
                let speed = v.map(|v| v.norm()).filter(|s| *s > 0.01);
                self.vehicle.lock().guided_goto_at(now_s, g, false, speed)
            }
            (None, Some(v)) => self.vehicle.lock().guided_velocity(now_s, v),
            (None, None) if mask & MASK_YAW != MASK_YAW => Err(VehicleError::Denied(
                "yaw-only targets not supported: the heading follows the path".into(),
            )),
            (None, None) => Err(VehicleError::Denied(
                "target without position or velocity".into(),
            )),
        };
        if let Err(e) = r {
            self.target_refused(now_s, &format!("position target refused: {e}"));
        }
    }

    /// Announces a refused position target at most every 5 s (clients
    /// stream them at 10 Hz or more).
    fn target_refused(&mut self, now_s: f64, text: &str) {
        if self
            .target_refusal_s
            .is_some_and(|t| now_s - t < TARGET_REFUSAL_PERIOD_S && now_s >= t)
        {
            return;
        }
        self.target_refusal_s = Some(now_s);
        self.refuse_text(now_s, text);
    }

    /// MANUAL_CONTROL (a joystick in QGC) in MANUAL: x throttle, r yaw
    /// (clockwise positive), each -1000..1000 (INT16_MAX = axis unused);
    /// outside MANUAL it is ignored (QGC sends it in every mode).
    pub(super) fn manual_control(&mut self, now_s: f64, m: &MANUAL_CONTROL_DATA) -> Vec<Out> {
        if m.target != 0 && m.target != super::SYSTEM_ID {
            self.stats.not_for_us += 1;
            return Vec::new();
        }
        let axis = |a: i16| {
            if a == i16::MAX {
                0.0
            } else {
                f64::from(a) / 1000.0
            }
        };
        if let Err(e) = self
            .vehicle
            .lock()
            .manual_control(now_s, axis(m.x), axis(m.r))
        {
            tracing::trace!("MANUAL_CONTROL ignored: {e}");
        }
        Vec::new()
    }

    /// TIMESYNC: a request (tc1 = 0) is answered with tc1 = our time since
    /// boot in ns and ts1 echoed, as the message defines; replies to
    /// requests of others (tc1 != 0) are ignored (we send none).
    pub(super) fn timesync(
        &mut self,
        now_s: f64,
        peer: PeerId,
        frame: &RawFrame,
        m: &TIMESYNC_DATA,
    ) -> Vec<Out> {
        if m.tc1 != 0 {
            return Vec::new();
        }
        let ns = ((now_s - self.boot_s).max(0.0) * 1e9) as i64;
        vec![Out::to(
            peer,
            MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: ns.max(1),
                ts1: m.ts1,
                target_system: frame.system_id,
                target_component: frame.component_id,
            }),
        )]
    }

    /// REQUEST_DATA_STREAM (legacy, MAVProxy still sends it): rates per group.
    pub(super) fn request_data_stream(
        &mut self,
        now_s: f64,
        peer: PeerId,
        m: &REQUEST_DATA_STREAM_DATA,
    ) -> Vec<Out> {
        self.streams_of(now_s, peer).request_data_stream(
            now_s,
            m.req_stream_id as u8,
            m.req_message_rate,
            m.start_stop != 0,
        );
        Vec::new()
    }

    /// Messages REQUEST_MESSAGE can ask for; empty when not available.
    fn requested_message(&mut self, now_s: f64, msg_id: u32, param2: f32) -> Vec<MavMessage> {
        use mavlink::dialects::common::{
            AUTOPILOT_VERSION_DATA, AVAILABLE_MODES_DATA, PROTOCOL_VERSION_DATA,
        };
        match msg_id {
            AUTOPILOT_VERSION_DATA::ID => vec![self.autopilot_version()],
            PROTOCOL_VERSION_DATA::ID => vec![self.protocol_version()],
            AVAILABLE_MODES_DATA::ID => self.available_modes(param2),
            _ => self.stream_message(now_s, msg_id),
        }
    }

    /// STATUSTEXT frames for a text, to every peer (used by the server for
    /// link-level notices).
    pub fn notice(text: &str) -> Vec<Out> {
        statustext(Severity::Notice, text)
            .into_iter()
            .map(Out::all)
            .collect()
    }
}
