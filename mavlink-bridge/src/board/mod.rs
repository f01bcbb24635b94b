//! The autopilot side of the board link: MAVLink 2 to the STM32 motor/sensor
//! board (or its SITL emulator), as specified in `docs/board-protocol.md`.
//!
//! Three layers, each usable alone (the conversions in `convert.rs`,
//! re-exported here):
//! - Framing: the workspace's one decoder and encoder ([`crate::codec`]),
//!   restricted to MAVLink 2 ([`board_decoder`]): resyncs on anything that
//!   is not a valid frame and counts why ([`LinkStats`]); never panics on
//!   any input.
//! - Conversions: [`decode_imu`], [`decode_gnss`], [`decode_applied`] turn
//!   board messages into plain readings in SI units (GNSS in local metres
//!   about the home point); [`thrust_to_command`] / [`command_to_thrust`] are
//!   the propeller model both sides share.
//! - [`BoardLink::spawn`]: a tokio task that owns the serial port (or UDP
//!   socket), reconnects with back-off when the device vanishes, forwards
//!   [`BoardEvent`]s and writes motor commands and heartbeats.
//!
//! The link has no clock of its own beyond the reconnect back-off: the
//! autopilot loop decides when the board is "lost" from the time of the last
//! event it saw.

mod convert;

use std::net::SocketAddr;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use autopilot::geo::GeoPoint;
use mavlink::dialects::common::{MavMessage, MavModeFlag, MavState};
use mavlink::{MavHeader, MavlinkVersion};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;

pub use crate::codec::LinkStats;
use crate::codec::{FrameDecoder, VersionFilter, encode_v2};
pub use convert::{
    AppliedThrust, BatteryReading, BoardError, BoardStatus, BoardText, BoardVersion, GnssFix,
    GnssReading, ImuReading, autopilot_heartbeat, board_version_message, command_to_thrust,
    decode_applied, decode_battery, decode_gnss, decode_imu, decode_text, decode_version,
    motor_command_message, thrust_to_command, version_parts, version_word,
};

/// Component id the autopilot uses on the board link (MAV_COMP_ID_AUTOPILOT1),
/// the same as towards ground stations.
pub use crate::gcs::COMPONENT_ID as AUTOPILOT_COMPONENT_ID;
/// MAVLink system id of the autopilot (and of the board: both are one
/// vehicle); the vehicle's one id, [`crate::gcs::SYSTEM_ID`].
pub use crate::gcs::SYSTEM_ID;
/// Component id of the motor/sensor board (MAV_COMP_ID_PERIPHERAL).
pub const BOARD_COMPONENT_ID: u8 = 158;
/// Actuator group of SET_ACTUATOR_CONTROL_TARGET that carries the thrusters.
pub const ACTUATOR_GROUP: u8 = 0;
/// The board drives both thrusters to neutral when no command arrived for this long, ms.
pub const BOARD_NEUTRAL_TIMEOUT_MS: u64 = 300;
/// Index of the left (port, F1) thruster in `controls` and `actuator`.
pub const LEFT_INDEX: usize = 0;
/// Index of the right (starboard, F2) thruster in `controls` and `actuator`.
pub const RIGHT_INDEX: usize = 1;
/// The board protocol this autopilot speaks, (major, minor, patch). A board
/// reporting another major is refused (motors neutral); minors are compatible.
pub const PROTOCOL_VERSION: (u8, u8, u8) = (1, 1, 0);
/// Prefix of the board's STATUSTEXT when forwarded to ground stations.
pub const BOARD_TEXT_PREFIX: &str = "board: ";

// ---------------------------------------------------------------------------
// Framing

/// One decoded frame: the sender's header and the typed message.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sender system/component and sequence.
    pub header: MavHeader,
    /// The message.
    pub msg: MavMessage,
}

/// The decoder of the board link: the workspace's one frame decoder
/// ([`crate::codec::FrameDecoder`]), MAVLink 2 only (MAVLink 1 frames are
/// dropped and counted in `wrong_version`).
pub fn board_decoder() -> FrameDecoder {
    FrameDecoder::with_filter(VersionFilter::Exact(MavlinkVersion::V2))
}

/// The next typed frame of `decoder`, `None` when more bytes are needed
/// (frames that do not parse are counted in `parse_errors` and skipped).
pub fn next_board_frame(decoder: &mut FrameDecoder) -> Option<Frame> {
    decoder
        .next_message()
        .map(|(header, msg)| Frame { header, msg })
}

// ---------------------------------------------------------------------------
// The link task

/// Where the board is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BoardAddress {
    /// A serial device (or a symlink to one, e.g. /dev/serial/by-id/...), baud rate.
    Serial {
        /// Device path.
        path: String,
        /// Baud rate, 1..=12_000_000.
        baud: u32,
    },
    /// Listen on UDP; answer the last sender (the board sends first).
    UdpIn(SocketAddr),
    /// Send to a UDP address from an ephemeral port (the board answers the sender).
    UdpOut(SocketAddr),
}

impl FromStr for BoardAddress {
    type Err = BoardError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |reason| BoardError::Address {
            address: s.to_string(),
            reason,
        };
        if let Some(rest) = s.strip_prefix("serial:") {
            let (path, baud) = crate::link::parse_serial(rest).map_err(err)?;
            Ok(Self::Serial { path, baud })
        } else if let Some(rest) = s.strip_prefix("udpin:") {
            rest.parse()
                .map(Self::UdpIn)
                .map_err(|_| err("not HOST:PORT with a numeric host"))
        } else if let Some(rest) = s.strip_prefix("udpout:") {
            rest.parse()
                .map(Self::UdpOut)
                .map_err(|_| err("not HOST:PORT with a numeric host"))
        } else {
            Err(err("unknown scheme"))
        }
    }
}

impl std::fmt::Display for BoardAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
        }
    }
}

/// Configuration of [`BoardLink::spawn`].
#[derive(Debug, Clone)]
pub struct BoardLinkConfig {
    /// Where the board is.
    pub address: BoardAddress,
    /// Home point GNSS positions are converted about.
    pub home: GeoPoint,
    /// First reconnect delay after the device vanished, s (doubles up to `reconnect_max_s`).
    pub reconnect_min_s: f64,
    /// Longest reconnect delay, s.
    pub reconnect_max_s: f64,
}

impl BoardLinkConfig {
    /// Defaults: back-off 50 ms doubling to 1 s.
    pub fn new(address: BoardAddress, home: GeoPoint) -> Self {
        Self {
            address,
            home,
            reconnect_min_s: 0.05,
            reconnect_max_s: 1.0,
        }
    }
}

/// What the link reports to the autopilot loop.
#[derive(Debug, Clone)]
pub enum BoardEvent {
    /// The device opened (first time or after a replug).
    Connected,
    /// The device vanished or failed; the link retries with back-off.
    Disconnected {
        /// Why, for the log.
        reason: String,
    },
    /// An IMU sample and when its frame was decoded (for latency measurement).
    Imu(ImuReading, Instant),
    /// A GNSS sample.
    Gnss(GnssReading),
    /// Thrust the board applied.
    Applied(AppliedThrust),
    /// The board's heartbeat.
    Heartbeat(BoardStatus),
    /// The board's AUTOPILOT_VERSION (the handshake).
    Version(BoardVersion),
    /// A STATUSTEXT from the board.
    Text(BoardText),
    /// The board's battery monitor.
    Battery(BatteryReading),
}

/// Counters of the board link, shared with whoever wants to report them.
#[derive(Debug, Default)]
pub struct BoardStats {
    decode: Mutex<LinkStats>,
    /// Valid frames rejected by the conversions (bad values), count.
    pub rejected_messages: AtomicU64,
    /// Successful opens of the device.
    pub connects: AtomicU64,
    /// Times the device vanished or failed.
    pub disconnects: AtomicU64,
    /// Motor commands written.
    pub commands_sent: AtomicU64,
    /// Motor commands dropped because the device was not open or the queue was full.
    pub commands_dropped: AtomicU64,
    /// Events dropped because the loop did not keep up.
    pub events_dropped: AtomicU64,
    connected: AtomicBool,
    latency_ns: Mutex<Vec<u64>>,
}

const LATENCY_SAMPLES_MAX: usize = 100_000;

impl BoardStats {
    /// Decoder counters summed over every connection.
    pub fn decode(&self) -> LinkStats {
        *self.decode.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// True while the device is open.
    pub fn is_connected(&self) -> bool {
        self.connected.load(Ordering::Relaxed)
    }

    /// Latencies from an IMU frame being decoded to the motor command that
    /// answered it being written, nanoseconds (the last 100 000 at most).
    pub fn latencies_ns(&self) -> Vec<u64> {
        self.latency_ns
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    fn add_decode(&self, delta: &LinkStats) {
        self.decode
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .add(delta);
    }

    fn record_latency(&self, ns: u64) {
        let mut l = self.latency_ns.lock().unwrap_or_else(|e| e.into_inner());
        if l.len() >= LATENCY_SAMPLES_MAX {
            l.remove(0);
        }
        l.push(ns);
    }
}

/// A command for the writer.
#[derive(Debug, Clone, Copy)]
enum Outgoing {
    Motors {
        time_usec: u64,
        left: f32,
        right: f32,
        sensor_at: Option<Instant>,
    },
    Heartbeat {
        armed: bool,
    },
}

/// The autopilot's handle on the board link: send commands, read counters.
#[derive(Debug, Clone)]
pub struct BoardLink {
    tx: mpsc::Sender<Outgoing>,
    stats: Arc<BoardStats>,
}

impl BoardLink {
    /// Starts the link task on the current tokio runtime. Events arrive on the
    /// returned receiver; the task ends when every [`BoardLink`] clone is dropped.
    pub fn spawn(config: BoardLinkConfig) -> (Self, mpsc::Receiver<BoardEvent>) {
        let (tx, rx) = mpsc::channel(64);
        let (ev_tx, ev_rx) = mpsc::channel(4096);
        let stats = Arc::new(BoardStats::default());
        tokio::spawn(run_link(config, rx, ev_tx, stats.clone()));
        (Self { tx, stats }, ev_rx)
    }

    /// Queues a motor command: normalised left/right (-1..1, see
    /// [`thrust_to_command`]) stamped with the board time of the sensor data
    /// it answers; `sensor_at` is when that data arrived (latency statistics).
    /// Never blocks; dropped (and counted) while the device is not open.
    pub fn send_motors(&self, time_usec: u64, left: f32, right: f32, sensor_at: Option<Instant>) {
        if self
            .tx
            .try_send(Outgoing::Motors {
                time_usec,
                left,
                right,
                sensor_at,
            })
            .is_err()
        {
            self.stats.commands_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues the autopilot heartbeat (send once a second).
    pub fn send_heartbeat(&self, armed: bool) {
        let _ = self.tx.try_send(Outgoing::Heartbeat { armed });
    }

    /// The link's counters.
    pub fn stats(&self) -> Arc<BoardStats> {
        self.stats.clone()
    }
}

enum Transport {
    Serial(tokio_serial::SerialStream),
    Udp {
        sock: tokio::net::UdpSocket,
        peer: Option<SocketAddr>,
    },
}

/// The local address a udpout board link binds: loopback for a loopback
/// board (the SITL emulator), so nothing off the machine can reach the
/// board link; every interface otherwise.
fn udp_out_bind(board: &SocketAddr) -> SocketAddr {
    let ip: std::net::IpAddr = match (board.is_ipv4(), board.ip().is_loopback()) {
        (true, true) => std::net::Ipv4Addr::LOCALHOST.into(),
        (true, false) => std::net::Ipv4Addr::UNSPECIFIED.into(),
        (false, true) => std::net::Ipv6Addr::LOCALHOST.into(),
        (false, false) => std::net::Ipv6Addr::UNSPECIFIED.into(),
    };
    SocketAddr::new(ip, 0)
}

async fn open(addr: &BoardAddress) -> std::io::Result<Transport> {
    match addr {
        BoardAddress::Serial { path, baud } => {
            use tokio_serial::SerialPortBuilderExt;
            let s = tokio_serial::new(path, *baud)
                .open_native_async()
                .map_err(std::io::Error::other)?;
            Ok(Transport::Serial(s))
        }
        BoardAddress::UdpIn(a) => {
            let sock = tokio::net::UdpSocket::bind(a).await?;
            Ok(Transport::Udp { sock, peer: None })
        }
        BoardAddress::UdpOut(a) => {
            let sock = tokio::net::UdpSocket::bind(udp_out_bind(a)).await?;
            Ok(Transport::Udp {
                sock,
                peer: Some(*a),
            })
        }
    }
}

async fn run_link(
    config: BoardLinkConfig,
    mut rx: mpsc::Receiver<Outgoing>,
    events: mpsc::Sender<BoardEvent>,
    stats: Arc<BoardStats>,
) {
    let mut backoff_s = config.reconnect_min_s.max(0.001);
    let mut failures: u64 = 0;
    let mut seq: u8 = 0;
    loop {
        match open(&config.address).await {
            Ok(transport) => {
                tracing::info!(address = %config.address, "board link open");
                stats.connects.fetch_add(1, Ordering::Relaxed);
                stats.connected.store(true, Ordering::Relaxed);
                failures = 0;
                backoff_s = config.reconnect_min_s.max(0.001);
                // Commands queued while closed are stale: drop them.
                while let Ok(o) = rx.try_recv() {
                    if matches!(o, Outgoing::Motors { .. }) {
                        stats.commands_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                let _ = events.send(BoardEvent::Connected).await;
                let reason = serve(transport, &config, &mut rx, &events, &stats, &mut seq).await;
                stats.connected.store(false, Ordering::Relaxed);
                match reason {
                    None => return, // every handle dropped
                    Some(reason) => {
                        tracing::warn!(address = %config.address, %reason, "board link lost; motors neutral, reconnecting");
                        stats.disconnects.fetch_add(1, Ordering::Relaxed);
                        let _ = events.send(BoardEvent::Disconnected { reason }).await;
                    }
                }
            }
            Err(e) => {
                failures += 1;
                if failures == 1 || failures.is_multiple_of(20) {
                    tracing::warn!(address = %config.address, error = %e, attempts = failures, "cannot open board link; retrying");
                }
            }
        }
        // Back-off, dropping commands meanwhile (the board is neutral by its own timeout).
        let sleep = tokio::time::sleep(Duration::from_secs_f64(backoff_s));
        tokio::pin!(sleep);
        loop {
            tokio::select! {
                _ = &mut sleep => break,
                o = rx.recv() => match o {
                    None => return,
                    Some(Outgoing::Motors { .. }) => { stats.commands_dropped.fetch_add(1, Ordering::Relaxed); }
                    Some(Outgoing::Heartbeat { .. }) => {}
                },
            }
        }
        backoff_s = (backoff_s * 2.0).min(config.reconnect_max_s.max(backoff_s));
    }
}

/// Where the writer sends.
enum Writer {
    Serial(tokio::io::WriteHalf<tokio_serial::SerialStream>),
    Udp {
        sock: Arc<tokio::net::UdpSocket>,
        peer: Arc<Mutex<Option<SocketAddr>>>,
    },
}

/// Serves one open connection: a reader task decodes frames into events, this
/// task writes commands. Returns `None` when every handle was dropped,
/// `Some(reason)` when the device failed.
async fn serve(
    transport: Transport,
    config: &BoardLinkConfig,
    rx: &mut mpsc::Receiver<Outgoing>,
    events: &mpsc::Sender<BoardEvent>,
    stats: &Arc<BoardStats>,
    seq: &mut u8,
) -> Option<String> {
    let (mut writer, reader) = match transport {
        Transport::Serial(s) => {
            let (rd, wr) = tokio::io::split(s);
            let r = tokio::spawn(read_serial(rd, config.home, events.clone(), stats.clone()));
            (Writer::Serial(wr), r)
        }
        Transport::Udp { sock, peer } => {
            let sock = Arc::new(sock);
            let learn = matches!(config.address, BoardAddress::UdpIn(_));
            let peer = Arc::new(Mutex::new(peer));
            let r = tokio::spawn(read_udp(
                sock.clone(),
                peer.clone(),
                learn,
                config.home,
                events.clone(),
                stats.clone(),
            ));
            (Writer::Udp { sock, peer }, r)
        }
    };
    tokio::pin!(reader);
    // UDP out: the board learns our address from what we send; say hello
    // at once instead of waiting for the loop's first heartbeat.
    if let (Writer::Udp { sock, peer }, BoardAddress::UdpOut(_)) = (&writer, &config.address) {
        let p = *peer.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = p {
            let bytes = encode_v2(
                *seq,
                SYSTEM_ID,
                AUTOPILOT_COMPONENT_ID,
                &autopilot_heartbeat(false),
            );
            *seq = seq.wrapping_add(1);
            let _ = sock.send_to(&bytes, p).await;
        }
    }
    loop {
        tokio::select! {
            r = &mut reader => {
                return Some(r.unwrap_or_else(|e| format!("reader task failed: {e}")));
            }
            o = rx.recv() => {
                let Some(o) = o else {
                    reader.abort();
                    return None;
                };
                let (msg, latency_from) = match o {
                    Outgoing::Motors { time_usec, left, right, sensor_at } => (motor_command_message(time_usec, left, right), sensor_at),
                    Outgoing::Heartbeat { armed } => (autopilot_heartbeat(armed), None),
                };
                let is_motor = matches!(msg, MavMessage::SET_ACTUATOR_CONTROL_TARGET(_));
                let bytes = encode_v2(*seq, SYSTEM_ID, AUTOPILOT_COMPONENT_ID, &msg);
                *seq = seq.wrapping_add(1);
                let res = match &mut writer {
                    Writer::Serial(w) => w.write_all(&bytes).await,
                    Writer::Udp { sock, peer } => {
                        let p = *peer.lock().unwrap_or_else(|e| e.into_inner());
                        match p {
                            Some(p) => sock.send_to(&bytes, p).await.map(|_| ()),
                            None => Ok(()),
                        }
                    }
                };
                match res {
                    Ok(()) => {
                        if is_motor {
                            stats.commands_sent.fetch_add(1, Ordering::Relaxed);
                        }
                        if let Some(t0) = latency_from {
                            stats.record_latency(t0.elapsed().as_nanos() as u64);
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                    Err(e) => {
                        reader.abort();
                        return Some(format!("write error: {e}"));
                    }
                }
            }
        }
    }
}

fn handle_bytes(
    decoder: &mut FrameDecoder,
    bytes: &[u8],
    home: &GeoPoint,
    events: &mpsc::Sender<BoardEvent>,
    stats: &BoardStats,
) {
    decoder.push(bytes);
    let now = Instant::now();
    while let Some(frame) = next_board_frame(decoder) {
        if let Some(ev) = to_event(frame, home, now, stats)
            && events.try_send(ev).is_err()
        {
            stats.events_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
    let delta = std::mem::take(&mut decoder.stats);
    if delta.bad_frames() > 0 {
        tracing::debug!(bad = delta.bad_frames(), "board link: bad frames skipped");
    }
    stats.add_decode(&delta);
}

async fn read_serial(
    mut rd: tokio::io::ReadHalf<tokio_serial::SerialStream>,
    home: GeoPoint,
    events: mpsc::Sender<BoardEvent>,
    stats: Arc<BoardStats>,
) -> String {
    let mut decoder = board_decoder();
    let mut buf = vec![0u8; 4096];
    loop {
        match rd.read(&mut buf).await {
            Ok(0) => return "end of file on the serial device".into(),
            Ok(n) => handle_bytes(&mut decoder, &buf[..n], &home, &events, &stats),
            Err(e) => return format!("read error: {e}"),
        }
    }
}

async fn read_udp(
    sock: Arc<tokio::net::UdpSocket>,
    peer: Arc<Mutex<Option<SocketAddr>>>,
    learn_peer: bool,
    home: GeoPoint,
    events: mpsc::Sender<BoardEvent>,
    stats: Arc<BoardStats>,
) -> String {
    let mut decoder = board_decoder();
    let mut buf = vec![0u8; 65536];
    loop {
        match sock.recv_from(&mut buf).await {
            Ok((n, from)) => {
                if learn_peer {
                    *peer.lock().unwrap_or_else(|e| e.into_inner()) = Some(from);
                }
                handle_bytes(&mut decoder, &buf[..n], &home, &events, &stats);
            }
            // UDP reports an ICMP "port unreachable" as a refused receive: the peer is not up yet.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
            Err(e) => return format!("udp receive error: {e}"),
        }
    }
}

fn to_event(frame: Frame, home: &GeoPoint, now: Instant, stats: &BoardStats) -> Option<BoardEvent> {
    if frame.header.system_id != u32::from(SYSTEM_ID) {
        return None;
    }
    let r = match &frame.msg {
        MavMessage::HIGHRES_IMU(m) => decode_imu(m).map(|x| Some(BoardEvent::Imu(x, now))),
        MavMessage::GPS_INPUT(m) => decode_gnss(m, home).map(|x| Some(BoardEvent::Gnss(x))),
        MavMessage::ACTUATOR_OUTPUT_STATUS(m) => {
            decode_applied(m).map(|x| Some(BoardEvent::Applied(x)))
        }
        MavMessage::AUTOPILOT_VERSION(m) => Ok(Some(BoardEvent::Version(decode_version(m)))),
        MavMessage::STATUSTEXT(m) => Ok(Some(BoardEvent::Text(decode_text(m)))),
        MavMessage::BATTERY_STATUS(m) => decode_battery(m).map(|b| Some(BoardEvent::Battery(b))),
        MavMessage::HEARTBEAT(h) => Ok(Some(BoardEvent::Heartbeat(BoardStatus {
            kill_switch_closed: h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            fault: matches!(
                h.system_status,
                MavState::MAV_STATE_CRITICAL | MavState::MAV_STATE_EMERGENCY
            ),
        }))),
        _ => Ok(None),
    };
    match r {
        Ok(ev) => ev,
        Err(e) => {
            stats.rejected_messages.fetch_add(1, Ordering::Relaxed);
            tracing::debug!(error = %e, "board message rejected");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A udpout board link to 127.0.0.1 (SITL's emulator) binds 127.0.0.1,
    /// not every interface.
    #[tokio::test]
    async fn udpout_to_a_loopback_board_binds_loopback() {
        let board = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let addr = BoardAddress::UdpOut(board.local_addr().unwrap());
        let Transport::Udp { sock, peer } = open(&addr).await.expect("udpout opens") else {
            panic!("a udpout board link is a UDP socket");
        };
        let local = sock.local_addr().unwrap();
        assert!(
            local.ip().is_loopback(),
            "a udpout board link to 127.0.0.1 must not listen on every interface: bound {local}"
        );
        assert_eq!(peer, Some(board.local_addr().unwrap()));
        let remote: SocketAddr = "192.0.2.7:14600".parse().unwrap();
        assert!(udp_out_bind(&remote).ip().is_unspecified());
        let v6: SocketAddr = "[::1]:14600".parse().unwrap();
        assert!(udp_out_bind(&v6).ip().is_loopback());
    }

    #[test]
    fn board_addresses_parse() {
        assert_eq!(
            "serial:/dev/ttyUSB0:921600"
                .parse::<BoardAddress>()
                .unwrap(),
            BoardAddress::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 921_600
            }
        );
        assert!(matches!(
            "udpin:127.0.0.1:14600".parse::<BoardAddress>().unwrap(),
            BoardAddress::UdpIn(_)
        ));
        assert!("serial:/dev/ttyUSB0".parse::<BoardAddress>().is_err());
        assert!("serial:/dev/ttyUSB0:0".parse::<BoardAddress>().is_err());
        assert!("tcp:1.2.3.4:5".parse::<BoardAddress>().is_err());
    }
}
