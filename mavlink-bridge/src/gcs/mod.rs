//! Ground-station microservices.
//!
//! [`Service`] is the protocol state machine: synchronous, no sockets, no
//! clock (every call takes `now_s`, the vehicle clock in seconds). It turns
//! each received frame into replies ([`Out`]) and, on [`Service::tick`],
//! emits heartbeats, telemetry streams, events and mission-upload retries.
//! [`GcsServer`] runs it in a tokio task over the [`crate::link`] links.
//!
//! Conventions (ArduPilot Rover's, so QGroundControl's APM plugin, MAVSDK and
//! MAVProxy treat the boat as a Rover boat): system SYSID_THISMAV (default 1),
//! component 1; mission
//! seq 0 is home (uploaded seq 0 is ignored, downloads give the current home,
//! it is never flown nor reported reached: the vehicle's item k is seq k + 1); messages addressed to target component 0 or 1 of
//! system 0 or 1 are ours; replies are MAVLink 2 even to MAVLink 1 senders.
//! Parameters are REAL32 with C-cast encoding (AUTOPILOT_VERSION advertises
//! MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST; for REAL32 both encodings
//! are the same bytes).
//!
//! Per-link state, as ArduPilot keeps per channel: each peer (a TCP client,
//! a UDP source, a serial port) has its own stream rates
//! (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM and the RADIO_STATUS slowdown
//! apply to the link they came on), its own TX sequence (in the server) and
//! its own last GCS heartbeat time ([`Service::gcs_links`]).

mod commands;
mod ftp;
mod missions;
mod params;
pub mod raw;
mod server;
mod telemetry;

use std::collections::{BTreeMap, HashMap};

use autopilot::vehicle::VehicleHandle;
use mavlink::dialects::common::{MavMessage, MavSeverity, STATUSTEXT_DATA};
use serde::Serialize;

use crate::codec::RawFrame;
use crate::link::PeerId;

pub use server::{
    Clock, Direction, FrameTap, GcsConfig, GcsServer, KeySink, LinkWatch, SleepUntil,
};
pub use telemetry::default_intervals;

/// Our default MAVLink system id (SYSID_THISMAV's default; the service
/// uses the parameter's current value, [`Service::system_id`]).
pub const SYSTEM_ID: u8 = 1;

/// A peer counts as a ground-station link while its last GCS HEARTBEAT
/// (1 Hz) is at most this old, s: one lost heartbeat is tolerated.
pub const GCS_LINK_WINDOW_S: f64 = 3.0;
/// Our component id (MAV_COMP_ID_AUTOPILOT1).
pub const COMPONENT_ID: u8 = 1;

/// Where a reply goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dest {
    /// The peer that sent the request.
    Peer(PeerId),
    /// Every connected peer.
    All,
}

/// An outgoing message.
#[derive(Clone, Debug, PartialEq)]
pub enum Payload {
    /// A typed message (boxed: the largest is 280 bytes).
    Msg(Box<MavMessage>),
    /// A hand-built payload (COMMAND_ACK echoing an unknown command).
    Raw {
        /// Message id.
        id: u32,
        /// Its CRC extra.
        extra_crc: u8,
        /// Payload bytes.
        payload: Vec<u8>,
    },
}

/// One reply or stream message.
#[derive(Clone, Debug, PartialEq)]
pub struct Out {
    /// Destination.
    pub dest: Dest,
    /// Content.
    pub payload: Payload,
    /// A periodic telemetry stream's message: a link short of line time (a
    /// serial radio) drops it rather than queue it behind stale ones.
    /// Replies, heartbeats and announcements are never dropped for that.
    pub stream: bool,
}

impl Out {
    fn to(peer: PeerId, msg: MavMessage) -> Out {
        Out {
            dest: Dest::Peer(peer),
            payload: Payload::Msg(Box::new(msg)),
            stream: false,
        }
    }
    fn all(msg: MavMessage) -> Out {
        Out {
            dest: Dest::All,
            payload: Payload::Msg(Box::new(msg)),
            stream: false,
        }
    }

    /// The typed message, if this is one.
    pub fn msg(&self) -> Option<&MavMessage> {
        match &self.payload {
            Payload::Msg(m) => Some(m),
            Payload::Raw { .. } => None,
        }
    }
}

/// Timing of the protocols.
#[derive(Clone, Debug, PartialEq)]
pub struct ServiceConfig {
    /// Mission upload: time to wait for an item before re-requesting it, s
    /// (the mission protocol's default is 1.5 s).
    pub mission_item_timeout_s: f64,
    /// Mission upload: re-requests before the upload is cancelled.
    pub mission_retries: u32,
    /// Flight software version in AUTOPILOT_VERSION (major << 24 | minor << 16
    /// | patch << 8 | FIRMWARE_VERSION_TYPE); ArduPilot Rover's by default.
    pub flight_sw_version: u32,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            mission_item_timeout_s: 1.5,
            mission_retries: 5,
            flight_sw_version: telemetry::ROVER_VERSION,
        }
    }
}

/// Counters of what the service saw (the codec counts framing errors).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ServiceStats {
    /// Frames handled.
    pub frames: u64,
    /// Frames whose payload did not parse (e.g. unknown enum values).
    pub parse_errors: u64,
    /// Frames addressed to another system or component (ignored).
    pub not_for_us: u64,
    /// Commands received.
    pub commands: u64,
    /// Commands answered UNSUPPORTED.
    pub unsupported_commands: u64,
    /// GCS heartbeats received.
    pub gcs_heartbeats: u64,
    /// Signed frames accepted (MAVLink 2 signing on; else 0).
    pub signed_frames: u64,
    /// Unsigned frames dropped on a signed link.
    pub unsigned_dropped: u64,
    /// Frames dropped because their signature did not match the key.
    pub bad_signatures: u64,
    /// Validly signed frames dropped for their timestamp (replays).
    pub replays_refused: u64,
}

/// The ground-station protocol state machine.
#[derive(Debug)]
pub struct Service {
    config: ServiceConfig,
    vehicle: VehicleHandle,
    uploads: HashMap<PeerId, missions::Upload>,
    /// Stream schedule per peer.
    streams: BTreeMap<PeerId, telemetry::Streams>,
    /// Last GCS HEARTBEAT time per peer (vehicle clock, s).
    gcs_heard: BTreeMap<PeerId, f64>,
    event_cursor: u64,
    boot_s: f64,
    stats: ServiceStats,
    /// Framing errors of the links (SYS_STATUS.errors_comm), set by the server.
    link_errors: u64,
    /// When a refused position target was last announced, s.
    target_refusal_s: Option<f64>,
}

impl Service {
    /// A service for `vehicle`; `now_s` is the boot time (time_boot_ms = 0).
    pub fn new(vehicle: VehicleHandle, config: ServiceConfig, now_s: f64) -> Self {
        let event_cursor = vehicle.lock().latest_event_seq();
        Self {
            config,
            vehicle,
            uploads: HashMap::new(),
            streams: BTreeMap::new(),
            gcs_heard: BTreeMap::new(),
            event_cursor,
            boot_s: now_s,
            stats: ServiceStats::default(),
            link_errors: 0,
            target_refusal_s: None,
        }
    }

    /// Counters.
    pub fn stats(&self) -> ServiceStats {
        self.stats
    }

    /// Tells the service the links' error count (shown in SYS_STATUS.errors_comm).
    pub fn set_link_errors(&mut self, errors: u64) {
        self.link_errors = errors;
    }

    /// The vehicle handle.
    pub fn vehicle(&self) -> &VehicleHandle {
        &self.vehicle
    }

    /// A new peer: it gets the default stream rates, starting at `now_s`
    /// (HEARTBEAT at once). A peer first seen in [`Service::handle_frame`]
    /// is added there.
    pub fn peer_connected(&mut self, now_s: f64, peer: PeerId) {
        self.streams
            .entry(peer)
            .or_insert_with(|| telemetry::Streams::new(now_s));
    }

    /// Forgets a disconnected peer (its streams, heartbeat time and
    /// unfinished upload).
    pub fn peer_disconnected(&mut self, peer: PeerId) {
        self.uploads.remove(&peer);
        self.streams.remove(&peer);
        self.gcs_heard.remove(&peer);
    }

    /// Peers the service streams to.
    pub fn peers(&self) -> impl Iterator<Item = PeerId> + '_ {
        self.streams.keys().copied()
    }

    /// Ground-station links: peers whose last GCS HEARTBEAT is at most
    /// [`GCS_LINK_WINDOW_S`] old at `now_s`.
    pub fn gcs_links(&self, now_s: f64) -> usize {
        self.gcs_heard
            .values()
            .filter(|t| now_s - **t <= GCS_LINK_WINDOW_S)
            .count()
    }

    /// Time of the newest GCS HEARTBEAT from a connected peer (vehicle clock, s).
    pub fn last_gcs_heartbeat_s(&self) -> Option<f64> {
        self.gcs_heard.values().copied().reduce(f64::max)
    }

    /// The RADIO_STATUS slowdown of a peer's streams, s (None: unknown peer).
    pub fn stream_slowdown_s(&self, peer: PeerId) -> Option<f64> {
        self.streams.get(&peer).map(telemetry::Streams::slowdown_s)
    }

    fn streams_of(&mut self, now_s: f64, peer: PeerId) -> &mut telemetry::Streams {
        self.streams
            .entry(peer)
            .or_insert_with(|| telemetry::Streams::new(now_s))
    }

    fn time_boot_ms(&self, now_s: f64) -> u32 {
        ((now_s - self.boot_s).max(0.0) * 1000.0) as u32
    }

    /// Our system id: the SYSID_THISMAV parameter, read at every frame and
    /// tick, so a change applies at once (the PARAM_VALUE confirming it
    /// already carries the new id; ArduPilot applies it at reboot).
    pub fn system_id(&self) -> u8 {
        self.vehicle.lock().params().sysid_thismav.max(1)
    }

    fn for_us(sysid: u8, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == sysid)
            && (target_component == 0 || target_component == COMPONENT_ID)
    }

    /// Handles one received frame.
    pub fn handle_frame(&mut self, now_s: f64, peer: PeerId, frame: &RawFrame) -> Vec<Out> {
        self.stats.frames += 1;
        self.peer_connected(now_s, peer);
        let sysid = self.system_id();
        if frame.system_id == sysid && frame.component_id == COMPONENT_ID {
            return Vec::new(); // our own echo (e.g. a looped-back UDP broadcast)
        }
        // Messages carrying values the typed parser may refuse: raw first.
        if let Some(cmd) = raw::RawCommand::decode(frame) {
            if !Self::for_us(sysid, cmd.target_system, cmd.target_component) {
                self.stats.not_for_us += 1;
                return Vec::new();
            }
            self.stats.commands += 1;
            return self.handle_command(now_s, peer, frame, &cmd);
        }
        if let Some(item) = raw::RawMissionItem::decode(frame) {
            if !Self::for_us(sysid, item.target_system, item.target_component) {
                self.stats.not_for_us += 1;
                return Vec::new();
            }
            return self.handle_mission_item(now_s, peer, frame, &item);
        }
        let msg = match frame.parse() {
            Ok(m) => m,
            // PARAM_SET with a param_type value the dialect does not know:
            // every parameter is REAL32 anyway, so it is still answered.
            Err(_) if frame.message_id == 23 => {
                self.stats.parse_errors += 1;
                match raw::param_set(frame) {
                    Some(m) if Self::for_us(sysid, m.target_system, m.target_component) => {
                        return self.param_set(now_s, peer, &m);
                    }
                    _ => return Vec::new(),
                }
            }
            Err(e) => {
                self.stats.parse_errors += 1;
                tracing::debug!("message {} from {}: {e}", frame.message_id, frame.system_id);
                return Vec::new();
            }
        };
        if let (Some(ts), Some(tc)) = (
            mavlink::Message::target_system_id(&msg),
            mavlink::Message::target_component_id(&msg),
        ) && !Self::for_us(sysid, ts, tc)
        {
            self.stats.not_for_us += 1;
            return Vec::new();
        }
        if let (Some(ts), None) = (
            mavlink::Message::target_system_id(&msg),
            mavlink::Message::target_component_id(&msg),
        ) && ts != 0
            && ts != sysid
        {
            self.stats.not_for_us += 1;
            return Vec::new();
        }
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                if hb.mavtype == mavlink::dialects::common::MavType::MAV_TYPE_GCS {
                    self.stats.gcs_heartbeats += 1;
                    self.gcs_heard.insert(peer, now_s);
                    self.vehicle.lock().gcs_heartbeat(now_s);
                }
                Vec::new()
            }
            MavMessage::PARAM_REQUEST_LIST(_) => self.param_list(peer),
            MavMessage::PARAM_REQUEST_READ(m) => self.param_read(now_s, peer, &m),
            MavMessage::PARAM_SET(m) => self.param_set(now_s, peer, &m),
            MavMessage::MISSION_COUNT(m) => self.mission_count(now_s, peer, frame, &m),
            MavMessage::MISSION_REQUEST_LIST(m) => {
                self.mission_request_list(peer, frame, m.mission_type as u8)
            }
            MavMessage::MISSION_REQUEST_INT(m) => {
                self.mission_request(peer, frame, m.seq, m.mission_type as u8, true)
            }
            MavMessage::MISSION_REQUEST(m) => {
                self.mission_request(peer, frame, m.seq, m.mission_type as u8, false)
            }
            MavMessage::MISSION_CLEAR_ALL(m) => {
                self.mission_clear(now_s, peer, frame, m.mission_type as u8)
            }
            MavMessage::MISSION_SET_CURRENT(m) => self.mission_set_current(now_s, peer, m.seq),
            MavMessage::MISSION_WRITE_PARTIAL_LIST(m) => {
                self.mission_write_partial(now_s, peer, frame, &m)
            }
            MavMessage::MISSION_REQUEST_PARTIAL_LIST(m) => {
                self.mission_request_partial(peer, frame, &m)
            }
            MavMessage::MISSION_ACK(_) => Vec::new(), // end of a download: nothing to do
            MavMessage::SET_MODE(m) => self.set_mode_msg(now_s, peer, frame, &m),
            MavMessage::FILE_TRANSFER_PROTOCOL(m) => self.ftp(peer, frame, &m),
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => self.position_target(now_s, peer, &m),
            MavMessage::REQUEST_DATA_STREAM(m) => self.request_data_stream(now_s, peer, &m),
            MavMessage::RADIO_STATUS(m) => {
                // From the telemetry radio on this link (SiK: system 51).
                self.streams_of(now_s, peer).radio_status(m.txbuf);
                Vec::new()
            }
            MavMessage::TIMESYNC(m) => self.timesync(now_s, peer, frame, &m),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => self.position_target_local(now_s, &m),
            MavMessage::MANUAL_CONTROL(m) => self.manual_control(now_s, &m),
            _ => Vec::new(),
        }
    }

    /// Periodic work: heartbeat, streams, events, upload timeouts. Call at
    /// least every 20 ms of `now_s`.
    pub fn tick(&mut self, now_s: f64) -> Vec<Out> {
        let mut out = Vec::new();
        self.drain_events(now_s, &mut out);
        self.upload_timeouts(now_s, &mut out);
        // Each peer on its own schedule; a message due on several links is
        // built once per tick.
        let mut built: BTreeMap<u32, Vec<MavMessage>> = BTreeMap::new();
        let mut due_per_peer = Vec::new();
        for (peer, streams) in self.streams.iter_mut() {
            due_per_peer.push((*peer, streams.due(now_s)));
        }
        for (peer, due) in due_per_peer {
            for id in due {
                let msgs = match built.get(&id) {
                    Some(m) => m,
                    None => built
                        .entry(id)
                        .or_insert_with(|| self.stream_message(now_s, id)),
                };
                out.extend(msgs.iter().map(|m| Out {
                    stream: true,
                    ..Out::to(peer, m.clone())
                }));
            }
        }
        out
    }

    fn drain_events(&mut self, now_s: f64, out: &mut Vec<Out>) {
        let (events, cursor) = self.vehicle.lock().events_since(self.event_cursor);
        self.event_cursor = cursor;
        let mut reached = false;
        for e in events {
            match e.kind {
                autopilot::vehicle::EventKind::StatusText { severity, text } => {
                    out.extend(statustext(severity, &text).into_iter().map(Out::all));
                }
                autopilot::vehicle::EventKind::MissionItemReached { seq } => {
                    // The vehicle's item k is seq k + 1 (home is seq 0).
                    out.push(Out::all(MavMessage::MISSION_ITEM_REACHED(
                        mavlink::dialects::common::MISSION_ITEM_REACHED_DATA { seq: seq + 1 },
                    )));
                    reached = true;
                }
            }
        }
        if reached {
            // The current item changed: say so at once, as ArduPilot does.
            let id = <mavlink::dialects::common::MISSION_CURRENT_DATA as mavlink::MessageData>::ID;
            out.extend(self.stream_message(now_s, id).into_iter().map(Out::all));
        }
    }
}

/// STATUSTEXT frames for `text` (split into 50-character chunks with an id
/// when longer, as MAVLink 2 allows).
pub fn statustext(severity: autopilot::vehicle::Severity, text: &str) -> Vec<MavMessage> {
    use autopilot::vehicle::Severity as S;
    let sev = match severity {
        S::Emergency => MavSeverity::MAV_SEVERITY_EMERGENCY,
        S::Alert => MavSeverity::MAV_SEVERITY_ALERT,
        S::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
        S::Error => MavSeverity::MAV_SEVERITY_ERROR,
        S::Warning => MavSeverity::MAV_SEVERITY_WARNING,
        S::Notice => MavSeverity::MAV_SEVERITY_NOTICE,
        S::Info => MavSeverity::MAV_SEVERITY_INFO,
        S::Debug => MavSeverity::MAV_SEVERITY_DEBUG,
    };
    let bytes = text.as_bytes();
    static NEXT_ID: std::sync::atomic::AtomicU16 = std::sync::atomic::AtomicU16::new(1);
    let chunks: Vec<&[u8]> = if bytes.is_empty() {
        vec![&[][..]]
    } else {
        bytes.chunks(50).collect()
    };
    let id = if chunks.len() > 1 {
        NEXT_ID
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            .max(1)
    } else {
        0
    };
    chunks
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let mut t = [0u8; 50];
            t[..c.len()].copy_from_slice(c);
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: sev,
                text: t.into(),
                id,
                chunk_seq: i as u8,
            })
        })
        .collect()
}
