//! Shared harness: a vehicle, a running GcsServer on ports bound to 0, and a
//! raw MAVLink client over UDP or TCP that waits with timeouts.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::time::Duration;

use autopilot::VesselState;
use autopilot::geo::GeoPoint;
use autopilot::model::VesselParams;
use autopilot::params::Params;
use autopilot::vehicle::{NavStatus, Observation, Vehicle, VehicleHandle};
use mavlink::dialects::common::*;
use mavlink_bridge::codec::{FrameDecoder, RawFrame, encode_v1, encode_v2, encode_v2_raw};
use mavlink_bridge::gcs::{GcsConfig, GcsServer};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};

/// Every wait is bounded by this.
pub const WAIT: Duration = Duration::from_secs(5);

pub const ORIGIN: GeoPoint = GeoPoint {
    lat_deg: 47.0,
    lon_deg: 8.0,
    alt_m: 0.0,
};

pub fn healthy(north_m: f64, east_m: f64) -> Observation {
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

pub fn vehicle() -> VehicleHandle {
    let mut v = Vehicle::new(ORIGIN, Params::default(), VesselParams::default());
    v.observe(0.0, &healthy(0.0, 0.0));
    VehicleHandle::new(v)
}

/// The HEARTBEAT a ground station sends.
pub fn gcs_heartbeat_msg() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A raw client: sends frames as GCS 255/190, receives our frames.
pub enum Transport {
    Udp(UdpSocket, SocketAddr),
    Tcp(TcpStream),
}

pub struct Client {
    pub t: Transport,
    pub dec: FrameDecoder,
    seq: u8,
    buf: Vec<u8>,
}

impl Client {
    pub async fn udp(server: SocketAddr) -> Client {
        let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        Client {
            t: Transport::Udp(s, server),
            dec: FrameDecoder::new(),
            seq: 0,
            buf: vec![0; 65536],
        }
    }

    pub async fn tcp(server: SocketAddr) -> Client {
        let s = tokio::time::timeout(WAIT, TcpStream::connect(server))
            .await
            .unwrap()
            .unwrap();
        Client {
            t: Transport::Tcp(s),
            dec: FrameDecoder::new(),
            seq: 0,
            buf: vec![0; 65536],
        }
    }

    pub async fn send_bytes(&mut self, b: &[u8]) {
        match &mut self.t {
            Transport::Udp(s, to) => {
                s.send_to(b, *to).await.unwrap();
            }
            Transport::Tcp(s) => s.write_all(b).await.unwrap(),
        }
    }

    pub async fn send(&mut self, m: &MavMessage) {
        self.seq = self.seq.wrapping_add(1);
        let b = encode_v2(self.seq, 255, 190, m);
        self.send_bytes(&b).await;
    }

    pub async fn send_v1(&mut self, m: &MavMessage) {
        self.seq = self.seq.wrapping_add(1);
        let b = encode_v1(self.seq, 255, 190, m).unwrap();
        self.send_bytes(&b).await;
    }

    pub async fn send_raw(&mut self, id: u32, extra_crc: u8, payload: &[u8]) {
        self.seq = self.seq.wrapping_add(1);
        let b = encode_v2_raw(self.seq, 255, 190, id, extra_crc, payload);
        self.send_bytes(&b).await;
    }

    pub async fn gcs_heartbeat(&mut self) {
        self.send(&gcs_heartbeat_msg()).await;
    }

    /// Next frame from the server, or None after `WAIT`.
    pub async fn next_frame(&mut self) -> Option<RawFrame> {
        let deadline = tokio::time::Instant::now() + WAIT;
        loop {
            if let Some(f) = self.dec.next_frame() {
                return Some(f);
            }
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            let n = match &mut self.t {
                Transport::Udp(s, _) => {
                    tokio::time::timeout(left, s.recv_from(&mut self.buf))
                        .await
                        .ok()?
                        .ok()?
                        .0
                }
                Transport::Tcp(s) => tokio::time::timeout(left, s.read(&mut self.buf))
                    .await
                    .ok()?
                    .ok()?,
            };
            self.dec.push(&self.buf[..n]);
        }
    }

    /// Waits for the first frame satisfying `pick`; panics naming `what` after `WAIT`.
    pub async fn wait_for<T>(
        &mut self,
        what: &str,
        mut pick: impl FnMut(&RawFrame) -> Option<T>,
    ) -> T {
        let deadline = tokio::time::Instant::now() + WAIT;
        while tokio::time::Instant::now() < deadline {
            let Some(f) = self.next_frame().await else {
                break;
            };
            assert_eq!(
                (f.system_id, f.component_id),
                (1, 1),
                "frames come from system 1 component 1"
            );
            assert_eq!(
                f.version,
                mavlink::MavlinkVersion::V2,
                "answers are MAVLink 2"
            );
            if let Some(t) = pick(&f) {
                return t;
            }
        }
        panic!("timed out after {WAIT:?} waiting for {what}");
    }

    /// Waits for a typed message selected by `pick`.
    pub async fn wait_msg<T>(
        &mut self,
        what: &str,
        mut pick: impl FnMut(MavMessage) -> Option<T>,
    ) -> T {
        self.wait_for(what, |f| f.parse().ok().and_then(&mut pick))
            .await
    }

    /// Waits for the COMMAND_ACK of `command` (raw: works for unknown ids); returns the result byte.
    pub async fn wait_ack(&mut self, command: u16) -> u8 {
        self.wait_for(&format!("COMMAND_ACK for {command}"), |f| {
            if f.message_id != 77 {
                return None;
            }
            let p = f.payload_padded(10);
            (u16::from_le_bytes([p[0], p[1]]) == command).then_some(p[2])
        })
        .await
    }

    pub async fn command_long(&mut self, command: MavCmd, params: [f32; 7]) -> u8 {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }))
        .await;
        self.wait_ack(command as u16).await
    }
}

pub async fn server(endpoints: &[&str], vehicle: VehicleHandle) -> GcsServer {
    let eps: Vec<String> = endpoints.iter().map(|s| s.to_string()).collect();
    GcsServer::spawn(&eps, vehicle, GcsConfig::default())
        .await
        .unwrap()
}

/// A UDP server and a connected client (heartbeat sent so the server knows it).
pub async fn udp_pair() -> (GcsServer, Client, VehicleHandle) {
    let v = vehicle();
    let s = server(&["udpin:127.0.0.1:0"], v.clone()).await;
    let mut c = Client::udp(s.local_addrs()[0]).await;
    c.gcs_heartbeat().await;
    (s, c, v)
}

pub fn mission_item(seq: u16, lat_e7: i32, lon_e7: i32, command: MavCmd) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        x: lat_e7,
        y: lon_e7,
        z: 0.0,
        seq,
        command,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}
