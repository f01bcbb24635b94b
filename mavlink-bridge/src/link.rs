//! Ground-station links: endpoint strings and the tasks that move bytes.
//!
//! Endpoints use the mavlink crate's address syntax:
//! - `udpout:HOST:PORT`: send to HOST:PORT (QGroundControl, pymavlink listen
//!   on 14550); replies from any source are accepted.
//! - `udpin:HOST:PORT`: bind and serve every sender (each source address is
//!   a peer; the mavlink crate's udpin answers only the last sender).
//! - `tcpin:HOST:PORT`: listen; every accepted client is a peer (the mavlink
//!   crate's tcpin accepts a single client, so this module has its own
//!   listener).
//! - `tcpout:HOST:PORT`: connect, reconnecting with back-off (0.5 s doubling
//!   to 8 s) while the server is away.
//! - `serial:PATH:BAUD`: a serial port (a SiK/RFD900 telemetry radio, a USB
//!   cable, a pseudo-terminal) as one peer. A port missing at start or
//!   unplugged later is logged and reopened with back-off (50 ms doubling to
//!   1 s), as the board link does; each reopening is a new peer (fresh
//!   stream rates), the old one is reported gone.
//!
//! Each link decodes with its own [`FrameDecoder`] and sends
//! [`LinkEvent`]s to the service task; outgoing bytes go through a
//! [`PeerTx`]. Receive errors are counted, logged and never end a task.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;

use crate::BridgeError;
use crate::codec::{FrameDecoder, LinkStats, RawFrame};

/// A parsed endpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpout:HOST:PORT`.
    UdpOut(String),
    /// `udpin:HOST:PORT`.
    UdpIn(String),
    /// `tcpin:HOST:PORT`.
    TcpIn(String),
    /// `tcpout:HOST:PORT`.
    TcpOut(String),
    /// `serial:PATH:BAUD`.
    Serial {
        /// Device path (or a symlink to one, e.g. /dev/serial/by-id/...).
        path: String,
        /// Baud rate, 1..=12_000_000.
        baud: u32,
    },
}

/// Splits the `PATH:BAUD` of a `serial:PATH:BAUD` address (the board link's
/// and the ground-station links' one syntax): a non-empty device path and a
/// baud rate in 1..=12_000_000; the error says which part is wrong.
pub fn parse_serial(rest: &str) -> Result<(String, u32), &'static str> {
    let (path, baud) = rest.rsplit_once(':').ok_or("missing :BAUD")?;
    if path.is_empty() {
        return Err("empty device path");
    }
    let baud: u32 = baud.parse().map_err(|_| "baud is not a number")?;
    if baud == 0 || baud > 12_000_000 {
        return Err("baud must be in 1..=12000000");
    }
    Ok((path.to_string(), baud))
}

/// Default ground-station endpoints, as ArduPilot's SITL.
pub const DEFAULT_ENDPOINTS: [&str; 2] = ["udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760"];

impl std::str::FromStr for Endpoint {
    type Err = BridgeError;
    fn from_str(s: &str) -> Result<Self, BridgeError> {
        let bad = |reason: &str| BridgeError::Endpoint {
            endpoint: s.to_string(),
            reason: format!(
                "{reason}; expected udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or serial:PATH:BAUD"
            ),
        };
        let (kind, addr) = s.split_once(':').ok_or_else(|| bad("no ':'"))?;
        if kind == "serial" {
            let (path, baud) = parse_serial(addr).map_err(bad)?;
            return Ok(Endpoint::Serial { path, baud });
        }
        let (host, port) = addr.rsplit_once(':').ok_or_else(|| bad("no port"))?;
        if host.is_empty() {
            return Err(bad("empty host"));
        }
        port.parse::<u16>()
            .map_err(|_| bad("port is not 0..65535"))?;
        let addr = addr.to_string();
        match kind {
            "udpout" | "udp" => Ok(Endpoint::UdpOut(addr)),
            "udpin" => Ok(Endpoint::UdpIn(addr)),
            "tcpin" => Ok(Endpoint::TcpIn(addr)),
            "tcpout" | "tcp" => Ok(Endpoint::TcpOut(addr)),
            _ => Err(bad("unknown kind")),
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::UdpOut(a) => write!(f, "udpout:{a}"),
            Endpoint::UdpIn(a) => write!(f, "udpin:{a}"),
            Endpoint::TcpIn(a) => write!(f, "tcpin:{a}"),
            Endpoint::TcpOut(a) => write!(f, "tcpout:{a}"),
            Endpoint::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

impl Endpoint {
    /// The HOST:PORT part, or the device path of a serial endpoint.
    pub fn address(&self) -> &str {
        match self {
            Endpoint::UdpOut(a) | Endpoint::UdpIn(a) | Endpoint::TcpIn(a) | Endpoint::TcpOut(a) => {
                a
            }
            Endpoint::Serial { path, .. } => path,
        }
    }
}

/// True when `path` is (a symlink to) a Unix98 pseudo-terminal, /dev/pts/N:
/// only processes on this machine can open its other side. A path that
/// does not exist (yet) is judged by its name, a dangling symlink by its
/// target's name.
fn is_pseudo_terminal(path: &str) -> bool {
    let p = std::path::Path::new(path);
    let real = std::fs::canonicalize(p)
        .or_else(|_| std::fs::read_link(p))
        .unwrap_or_else(|_| p.to_path_buf());
    real.starts_with("/dev/pts/") && real != std::path::Path::new("/dev/pts/ptmx")
}

/// Refuses an endpoint that could carry traffic from off this machine, for
/// a server without a signing key: udpin/tcpin binding a non-loopback
/// address (0.0.0.0 included), udpout/tcpout to a non-loopback host (a
/// udpout socket then binds every interface and takes replies from anyone),
/// and a serial port that is not a pseudo-terminal: a telemetry radio is an
/// over-the-air link (any radio on its frequency and net id can send to
/// it), and the port cannot tell a radio from a cable, so every real serial
/// device counts as off-machine; a pty (/dev/pts/N, after symlinks) is the
/// loopback of serial links. The host is resolved (blocking, as at
/// start-up); a name that does not resolve is left to [`open`] to report.
pub fn refuse_unsigned_exposure(endpoint: &Endpoint) -> Result<(), BridgeError> {
    use std::net::ToSocketAddrs;
    if let Endpoint::Serial { path, .. } = endpoint {
        if is_pseudo_terminal(path) {
            return Ok(());
        }
        return Err(BridgeError::UnsignedSerial {
            endpoint: endpoint.to_string(),
            path: path.clone(),
        });
    }
    let Ok(addrs) = endpoint.address().to_socket_addrs() else {
        return Ok(());
    };
    for a in addrs {
        if !a.ip().is_loopback() {
            return Err(BridgeError::Unsigned {
                endpoint: endpoint.to_string(),
                addr: a.to_string(),
            });
        }
    }
    Ok(())
}

/// Identifies one peer (a UDP source, a TCP connection) for the life of the server.
pub type PeerId = u64;

/// Where outgoing frames for one peer go.
#[derive(Clone, Debug)]
pub enum PeerTx {
    /// A UDP socket and the peer's address (non-blocking send; a full
    /// socket buffer drops the datagram, as UDP would).
    Udp(Arc<UdpSocket>, SocketAddr),
    /// A byte-stream writer task's queue (TCP, serial; bounded: a slow
    /// client loses frames, never blocks the service).
    Stream(StreamTx),
}

impl PeerTx {
    /// Queues one frame; returns false when it was dropped. A `droppable`
    /// frame (periodic telemetry) also yields to the peer's byte limit.
    pub fn send(&self, bytes: Vec<u8>, droppable: bool) -> bool {
        match self {
            PeerTx::Udp(sock, addr) => sock.try_send_to(&bytes, *addr).is_ok(),
            PeerTx::Stream(tx) => tx.send(bytes, droppable),
        }
    }
}

/// Frames a TCP peer's writer queue holds at most.
pub const STREAM_QUEUE_FRAMES: usize = 1024;

/// Line time a serial peer's writer queue holds at most, s. A telemetry radio
/// that stalls (a fade, a full air buffer) would otherwise collect seconds
/// of stale telemetry that then arrives late, ahead of fresh frames;
/// ArduPilot likewise sends a message only when the UART has room for it.
pub const SERIAL_QUEUE_S: f64 = 0.25;

/// The writer queue of one byte-stream peer, bounded in frames, and for
/// periodic telemetry also in bytes (replies such as a parameter list may
/// fill it past the byte limit: the ground station asked for them, and
/// telemetry then waits until they are out).
#[derive(Clone, Debug)]
pub struct StreamTx {
    tx: mpsc::Sender<Vec<u8>>,
    /// Bytes queued and not yet written.
    queued: Arc<AtomicUsize>,
    /// Most bytes queued at once.
    limit_bytes: usize,
}

impl StreamTx {
    /// A queue of at most [`STREAM_QUEUE_FRAMES`] frames that takes
    /// droppable ones only while it holds less than `limit_bytes`, and the
    /// writer's end of it.
    pub fn bounded(limit_bytes: usize) -> (Self, StreamRx) {
        let (tx, rx) = mpsc::channel(STREAM_QUEUE_FRAMES);
        let queued = Arc::new(AtomicUsize::new(0));
        (
            Self {
                tx,
                queued: queued.clone(),
                limit_bytes,
            },
            StreamRx { rx, queued },
        )
    }

    /// Queues one frame; false (dropped) when the queue is full in frames,
    /// or in bytes for a `droppable` one.
    pub fn send(&self, bytes: Vec<u8>, droppable: bool) -> bool {
        let n = bytes.len();
        let before = self.queued.fetch_add(n, Ordering::AcqRel);
        if (droppable && before.saturating_add(n) > self.limit_bytes)
            || self.tx.try_send(bytes).is_err()
        {
            self.queued.fetch_sub(n, Ordering::AcqRel);
            return false;
        }
        true
    }
}

/// The writer task's end of a [`StreamTx`].
#[derive(Debug)]
pub struct StreamRx {
    rx: mpsc::Receiver<Vec<u8>>,
    queued: Arc<AtomicUsize>,
}

impl StreamRx {
    /// The next frame to write, or `None` when every sender is gone. Its
    /// bytes stop counting against the limit once taken.
    pub async fn recv(&mut self) -> Option<Vec<u8>> {
        let b = self.rx.recv().await?;
        self.queued.fetch_sub(b.len(), Ordering::AcqRel);
        Some(b)
    }
}

/// Byte limit of a serial peer's queue at `baud` (8N1: 10 bits a byte):
/// [`SERIAL_QUEUE_S`] of line time, never less than one largest MAVLink 2
/// frame (280 bytes).
pub fn serial_queue_bytes(baud: u32) -> usize {
    ((f64::from(baud) / 10.0 * SERIAL_QUEUE_S) as usize).max(280)
}

/// What links tell the service.
#[derive(Debug)]
pub enum LinkEvent {
    /// A new peer (UDP source seen, TCP client accepted or connected).
    Connected {
        /// Its id.
        peer: PeerId,
        /// How to reach it.
        tx: PeerTx,
        /// Human-readable description for logs.
        description: String,
    },
    /// A valid frame from a peer.
    Frame {
        /// Sender.
        peer: PeerId,
        /// The frame.
        frame: RawFrame,
    },
    /// The peer went away (TCP closed, UDP source silent for
    /// [`UDP_PEER_TIMEOUT`]).
    Disconnected {
        /// Its id.
        peer: PeerId,
    },
}

/// Counters shared by all links of a server.
#[derive(Debug, Default)]
pub struct SharedStats {
    stats: Mutex<LinkStats>,
    /// Frames dropped because a peer's queue was full.
    pub tx_dropped: AtomicU64,
}

impl SharedStats {
    /// Adds a link's counters.
    pub fn add(&self, delta: &LinkStats) {
        self.stats
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .add(delta);
    }
    /// A copy of the totals.
    pub fn get(&self) -> LinkStats {
        *self.stats.lock().unwrap_or_else(|p| p.into_inner())
    }
    /// Counts one dropped outgoing frame.
    pub fn count_tx_drop(&self) {
        self.tx_dropped.fetch_add(1, Ordering::Relaxed);
    }
}

/// Allocates peer ids.
#[derive(Debug, Default)]
pub struct PeerIds(AtomicU64);

impl PeerIds {
    /// The next unused id.
    pub fn next(&self) -> PeerId {
        self.0.fetch_add(1, Ordering::Relaxed) + 1
    }
}

/// Context every link task gets.
#[derive(Clone, Debug)]
pub struct LinkCtx {
    /// To the service.
    pub events: mpsc::Sender<LinkEvent>,
    /// Shared counters.
    pub stats: Arc<SharedStats>,
    /// Peer id allocator.
    pub ids: Arc<PeerIds>,
}

/// Drains a decoder into events, publishing its counters.
async fn forward(dec: &mut FrameDecoder, peer: PeerId, ctx: &LinkCtx) -> bool {
    while let Some(frame) = dec.next_frame() {
        if ctx
            .events
            .send(LinkEvent::Frame { peer, frame })
            .await
            .is_err()
        {
            return false;
        }
    }
    publish(dec, ctx);
    true
}

/// Adds a decoder's counters to the shared ones (logging what was dropped).
fn publish(dec: &mut FrameDecoder, ctx: &LinkCtx) {
    let d = dec.stats;
    if d.errors() > 0 || d.bytes_skipped > 0 {
        tracing::debug!(
            "ground-station link dropped: {} CRC, {} unknown id, {} truncated, {} bad flags, {} garbage bytes",
            d.crc_errors,
            d.unknown_ids,
            d.truncated,
            d.bad_flags,
            d.bytes_skipped
        );
    }
    ctx.stats.add(&d);
    dec.stats = LinkStats::default();
}

fn io_err(endpoint: &Endpoint, source: std::io::Error) -> BridgeError {
    BridgeError::Io {
        endpoint: endpoint.to_string(),
        source,
    }
}

/// The local end of an opened endpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LocalEnd {
    /// The socket address bound (udp/tcpin; useful with port 0), or the
    /// target of a tcpout.
    Socket(SocketAddr),
    /// A serial port's device path (it may be absent and is then retried).
    Serial(String),
}

impl std::fmt::Display for LocalEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LocalEnd::Socket(a) => write!(f, "{a}"),
            LocalEnd::Serial(p) => write!(f, "{p}"),
        }
    }
}

/// Opens an endpoint and spawns its task(s). Returns the local address it
/// bound (useful with port 0) for udp/tcpin, the target for tcpout, the
/// device path for a serial port. A serial port is not opened here: its task
/// opens it and keeps retrying while it is missing, so a radio plugged in
/// after start is picked up.
pub async fn open(endpoint: &Endpoint, ctx: LinkCtx) -> Result<LocalEnd, BridgeError> {
    if let Endpoint::Serial { path, baud } = endpoint {
        tokio::spawn(serial_task(path.clone(), *baud, ctx));
        return Ok(LocalEnd::Serial(path.clone()));
    }
    open_socket(endpoint, ctx).await.map(LocalEnd::Socket)
}

async fn open_socket(endpoint: &Endpoint, ctx: LinkCtx) -> Result<SocketAddr, BridgeError> {
    match endpoint {
        Endpoint::Serial { .. } => unreachable!("serial endpoints are opened by open()"),
        Endpoint::UdpOut(addr) => {
            let target = tokio::net::lookup_host(addr)
                .await
                .map_err(|e| io_err(endpoint, e))?
                .next()
                .ok_or_else(|| io_err(endpoint, std::io::ErrorKind::AddrNotAvailable.into()))?;
            // A loopback target gets a loopback socket: nothing off the
            // machine can then reach the vehicle through this link.
            let bind: SocketAddr = match (target.is_ipv4(), target.ip().is_loopback()) {
                (true, true) => "127.0.0.1:0".parse().expect("literal"),
                (true, false) => "0.0.0.0:0".parse().expect("literal"),
                (false, true) => "[::1]:0".parse().expect("literal"),
                (false, false) => "[::]:0".parse().expect("literal"),
            };
            let sock = Arc::new(
                UdpSocket::bind(bind)
                    .await
                    .map_err(|e| io_err(endpoint, e))?,
            );
            let local = sock.local_addr().map_err(|e| io_err(endpoint, e))?;
            let peer = ctx.ids.next();
            let _ = ctx
                .events
                .send(LinkEvent::Connected {
                    peer,
                    tx: PeerTx::Udp(sock.clone(), target),
                    description: endpoint.to_string(),
                })
                .await;
            tokio::spawn(udp_task(sock, Some((target, peer)), ctx));
            Ok(local)
        }
        Endpoint::UdpIn(addr) => {
            let sock = Arc::new(
                UdpSocket::bind(addr)
                    .await
                    .map_err(|e| io_err(endpoint, e))?,
            );
            let local = sock.local_addr().map_err(|e| io_err(endpoint, e))?;
            tokio::spawn(udp_task(sock, None, ctx));
            Ok(local)
        }
        Endpoint::TcpIn(addr) => {
            let listener = TcpListener::bind(addr)
                .await
                .map_err(|e| io_err(endpoint, e))?;
            let local = listener.local_addr().map_err(|e| io_err(endpoint, e))?;
            tokio::spawn(async move {
                loop {
                    match listener.accept().await {
                        Ok((stream, from)) => {
                            tokio::spawn(tcp_peer(
                                stream,
                                format!("tcp client {from}"),
                                ctx.clone(),
                            ));
                        }
                        Err(e) => {
                            tracing::warn!("tcpin accept failed: {e}");
                            ctx.stats.add(&LinkStats {
                                io_errors: 1,
                                ..Default::default()
                            });
                            tokio::time::sleep(Duration::from_millis(100)).await;
                        }
                    }
                    if ctx.events.is_closed() {
                        return;
                    }
                }
            });
            Ok(local)
        }
        Endpoint::TcpOut(addr) => {
            let target = tokio::net::lookup_host(addr)
                .await
                .map_err(|e| io_err(endpoint, e))?
                .next()
                .ok_or_else(|| io_err(endpoint, std::io::ErrorKind::AddrNotAvailable.into()))?;
            tokio::spawn(async move {
                let mut backoff = Duration::from_millis(500);
                loop {
                    match TcpStream::connect(target).await {
                        Ok(stream) => {
                            backoff = Duration::from_millis(500);
                            tcp_peer(stream, format!("tcpout {target}"), ctx.clone()).await;
                        }
                        Err(e) => tracing::debug!("tcpout {target}: {e}"),
                    }
                    if ctx.events.is_closed() {
                        return;
                    }
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(8));
                }
            });
            Ok(target)
        }
    }
}

/// A udpin source that sends nothing for this long is forgotten (the
/// service stops streaming to it): a ground station that went away, or a
/// client that changed its source port.
pub const UDP_PEER_TIMEOUT: Duration = Duration::from_secs(10);

/// One UDP source of a udp task.
struct UdpPeer {
    id: PeerId,
    dec: FrameDecoder,
    last_rx: tokio::time::Instant,
}

/// UDP receive loop; `fixed` is the udpout target and its peer id (that
/// peer is the configured target: it never expires).
async fn udp_task(sock: Arc<UdpSocket>, fixed: Option<(SocketAddr, PeerId)>, ctx: LinkCtx) {
    let mut buf = vec![0u8; 65_536];
    let mut peers: std::collections::HashMap<SocketAddr, UdpPeer> =
        std::collections::HashMap::new();
    let mut sweep = tokio::time::interval(Duration::from_secs(1));
    sweep.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        let received = tokio::select! {
            r = sock.recv_from(&mut buf) => r,
            _ = sweep.tick() => {
                let now = tokio::time::Instant::now();
                let gone: Vec<SocketAddr> = peers
                    .iter()
                    .filter(|(_, p)| now.duration_since(p.last_rx) >= UDP_PEER_TIMEOUT)
                    .map(|(a, _)| *a)
                    .collect();
                for a in gone {
                    let Some(p) = peers.remove(&a) else { continue };
                    if fixed.is_some_and(|(_, id)| id == p.id) {
                        continue; // udpout: the target stays the peer
                    }
                    tracing::info!(
                        "ground station udp peer {a} silent for {} s: forgotten",
                        UDP_PEER_TIMEOUT.as_secs()
                    );
                    if ctx.events.send(LinkEvent::Disconnected { peer: p.id }).await.is_err() {
                        return;
                    }
                }
                continue;
            }
        };
        let (n, from) = match received {
            Ok(x) => x,
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                // ICMP port unreachable on udpout while no GCS listens: normal,
                // not a link error.
                tracing::trace!("udp recv: {e}");
                continue;
            }
            Err(e) => {
                tracing::debug!("udp recv: {e}");
                let d = LinkStats {
                    io_errors: 1,
                    ..Default::default()
                };
                ctx.stats.add(&d);
                if ctx.events.is_closed() {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
                continue;
            }
        };
        let entry = match peers.get_mut(&from) {
            Some(e) => e,
            None => {
                // udpout: replies from the target (or anyone) are the one peer.
                let id = match fixed {
                    Some((_, id)) => id,
                    None => {
                        let id = ctx.ids.next();
                        if ctx
                            .events
                            .send(LinkEvent::Connected {
                                peer: id,
                                tx: PeerTx::Udp(sock.clone(), from),
                                description: format!("udp peer {from}"),
                            })
                            .await
                            .is_err()
                        {
                            return;
                        }
                        id
                    }
                };
                if peers.len() > 64 {
                    // A flood of sources: forget them all (each is told to
                    // the service, so it stops streaming to them).
                    for (_, p) in peers.drain() {
                        if fixed.is_none_or(|(_, id)| id != p.id) {
                            let _ = ctx
                                .events
                                .send(LinkEvent::Disconnected { peer: p.id })
                                .await;
                        }
                    }
                }
                peers.entry(from).or_insert(UdpPeer {
                    id,
                    dec: FrameDecoder::new(),
                    last_rx: tokio::time::Instant::now(),
                })
            }
        };
        entry.last_rx = tokio::time::Instant::now();
        let (peer, dec) = (entry.id, &mut entry.dec);
        dec.push(&buf[..n]);
        if !forward(dec, peer, &ctx).await {
            return;
        }
        dec.end_of_datagram();
        publish(dec, &ctx);
    }
}

/// One TCP connection: a writer task and the read loop.
async fn tcp_peer(stream: TcpStream, description: String, ctx: LinkCtx) {
    let _ = stream.set_nodelay(true);
    let (rd, wr) = stream.into_split();
    if let Some(reason) = stream_peer(rd, wr, description.clone(), usize::MAX, &ctx).await {
        tracing::debug!("{description}: {reason}");
    }
}

/// One byte-stream peer (a TCP connection, an open serial port): announces
/// it, runs a writer task (its queue at most `limit_bytes`) and the read
/// loop, then reports it gone. Returns why it ended, or `None` when the
/// service is gone.
async fn stream_peer<R, W>(
    mut rd: R,
    mut wr: W,
    description: String,
    limit_bytes: usize,
    ctx: &LinkCtx,
) -> Option<String>
where
    R: tokio::io::AsyncRead + Unpin,
    W: tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let (tx, mut rx) = StreamTx::bounded(limit_bytes);
    let peer = ctx.ids.next();
    if ctx
        .events
        .send(LinkEvent::Connected {
            peer,
            tx: PeerTx::Stream(tx),
            description,
        })
        .await
        .is_err()
    {
        return None;
    }
    // Ends with the write error, or with None when the service dropped
    // its sender (the server stopped).
    let mut writer = tokio::spawn(async move {
        while let Some(b) = rx.recv().await {
            if let Err(e) = wr.write_all(&b).await {
                return Some(format!("write error: {e}"));
            }
        }
        None
    });
    let mut dec = FrameDecoder::new();
    let mut buf = vec![0u8; 4096];
    let reason = loop {
        tokio::select! {
            r = rd.read(&mut buf) => match r {
                Ok(0) => break Some("end of file".to_string()),
                Ok(n) => {
                    dec.push(&buf[..n]);
                    if !forward(&mut dec, peer, ctx).await {
                        break None;
                    }
                }
                Err(e) => {
                    ctx.stats.add(&LinkStats {
                        io_errors: 1,
                        ..Default::default()
                    });
                    break Some(format!("read error: {e}"));
                }
            },
            // A write error (a vanished device) ends the peer too.
            w = &mut writer => break w.unwrap_or_else(|e| Some(format!("writer task failed: {e}"))),
        }
    };
    writer.abort();
    let _ = ctx.events.send(LinkEvent::Disconnected { peer }).await;
    reason
}

/// First delay before reopening a serial port that is missing or vanished.
const SERIAL_RETRY_MIN: Duration = Duration::from_millis(50);
/// Longest delay between reopening attempts (a radio plugged back in is
/// picked up within a second, as the board link's).
const SERIAL_RETRY_MAX: Duration = Duration::from_secs(1);

/// A serial port as one peer: opens it, serves it until it fails, reopens
/// it with back-off, for the life of the server. Never ends on a device
/// error: a missing port and an unplugged one are logged and retried.
async fn serial_task(path: String, baud: u32, ctx: LinkCtx) {
    use tokio_serial::SerialPortBuilderExt;
    let name = format!("serial:{path}:{baud}");
    let mut backoff = SERIAL_RETRY_MIN;
    let mut failures: u64 = 0;
    loop {
        match tokio_serial::new(&path, baud).open_native_async() {
            Ok(port) => {
                tracing::info!("ground-station link {name}: port open");
                failures = 0;
                backoff = SERIAL_RETRY_MIN;
                let (rd, wr) = tokio::io::split(port);
                let description = format!("ground-station link {name}");
                match stream_peer(rd, wr, description, serial_queue_bytes(baud), &ctx).await {
                    None => return,
                    Some(reason) => tracing::warn!(
                        "ground-station link {name} lost ({reason}); reopening the port"
                    ),
                }
            }
            Err(e) => {
                failures += 1;
                // The first failure and then every 20th, so a missing radio
                // does not fill the log.
                if failures == 1 || failures.is_multiple_of(20) {
                    tracing::warn!(
                        "ground-station link {name}: cannot open {path}: {e}; retrying (at least every {} s, attempt {failures})",
                        SERIAL_RETRY_MAX.as_secs_f64()
                    );
                }
            }
        }
        if ctx.events.is_closed() {
            return;
        }
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(SERIAL_RETRY_MAX);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse() {
        assert_eq!(
            "udpout:127.0.0.1:14550".parse::<Endpoint>().unwrap(),
            Endpoint::UdpOut("127.0.0.1:14550".into())
        );
        assert_eq!(
            "tcpin:0.0.0.0:5760".parse::<Endpoint>().unwrap(),
            Endpoint::TcpIn("0.0.0.0:5760".into())
        );
        assert!("udpin:localhost:14551".parse::<Endpoint>().is_ok());
        assert!("tcpout:[::1]:5760".parse::<Endpoint>().is_ok());
    }

    #[test]
    fn a_serial_queue_holds_a_quarter_second_of_line_time() {
        // 57600 baud: 5760 bytes/s, 1440 bytes in 0.25 s; never below one frame.
        assert_eq!(serial_queue_bytes(57_600), 1440);
        assert_eq!(serial_queue_bytes(1200), 280);
        let (tx, _rx) = StreamTx::bounded(1000);
        let accepted = (0..20).filter(|_| tx.send(vec![0; 100], true)).count();
        assert_eq!(accepted, 10, "1000 bytes of 100-byte telemetry frames");
        // A reply (a parameter the ground station asked for) still goes in.
        assert!(tx.send(vec![0; 100], false));
        assert!(!tx.send(vec![0; 100], true), "telemetry waits behind it");
    }

    /// A stalled serial peer (nothing reads the other end): what the
    /// service can queue is bounded by the byte limit plus what the device
    /// and the writer hold, so a radio that comes back gets fresh frames,
    /// not seconds of old ones; once it reads again, frames are taken again.
    #[tokio::test]
    async fn a_stalled_stream_peer_queues_at_most_its_byte_limit() {
        const DEVICE_BUFFER: usize = 512;
        const LIMIT: usize = 1440;
        let (ev_tx, mut ev_rx) = mpsc::channel(16);
        let ctx = LinkCtx {
            events: ev_tx,
            stats: Arc::default(),
            ids: Arc::default(),
        };
        let (ours, mut theirs) = tokio::io::duplex(DEVICE_BUFFER);
        let (rd, wr) = tokio::io::split(ours);
        let task =
            tokio::spawn(
                async move { stream_peer(rd, wr, "stalled radio".into(), LIMIT, &ctx).await },
            );
        let Some(LinkEvent::Connected { tx, .. }) = ev_rx.recv().await else {
            panic!("no Connected event");
        };
        let frame = vec![0x55u8; 40];
        let mut accepted = 0usize;
        // Two seconds of 57600-baud telemetry (~290 frames of 40 bytes),
        // yielding so the writer runs as far as the device lets it.
        for _ in 0..290 {
            if tx.send(frame.clone(), true) {
                accepted += frame.len();
            }
            tokio::task::yield_now().await;
        }
        assert!(
            accepted <= LIMIT + DEVICE_BUFFER + 280,
            "{accepted} bytes accepted by a stalled link"
        );
        assert!(
            accepted >= LIMIT,
            "the queue fills before it drops: {accepted}"
        );
        // The radio reads again: the backlog drains and new frames are taken.
        let mut sink = vec![0u8; 4096];
        let mut drained = 0;
        while drained < accepted {
            drained += tokio::io::AsyncReadExt::read(&mut theirs, &mut sink)
                .await
                .unwrap();
        }
        assert_eq!(drained, accepted, "every accepted byte is written once");
        assert!(
            tx.send(frame.clone(), true),
            "a drained queue takes frames again"
        );
        drop(theirs);
        task.abort();
    }

    #[tokio::test]
    async fn udpout_to_loopback_binds_loopback() {
        let (events, _rx) = mpsc::channel(8);
        let ctx = LinkCtx {
            events,
            stats: Arc::new(SharedStats::default()),
            ids: Arc::new(PeerIds::default()),
        };
        let ep: Endpoint = "udpout:127.0.0.1:14550".parse().unwrap();
        let LocalEnd::Socket(local) = open(&ep, ctx).await.expect("udpout opens") else {
            panic!("a udpout link has a socket");
        };
        assert!(
            local.ip().is_loopback(),
            "a udpout link to 127.0.0.1 must not listen on every interface: bound {local}"
        );
    }

    #[test]
    fn bad_endpoints_name_the_problem() {
        for s in [
            "serial:",
            "serial:/dev/ttyUSB0",
            "serial::57600",
            "serial:/dev/x:abc",
            "serial:/dev/x:0",
            "serial:/dev/x:12000001",
            "udpout:127.0.0.1",
            "tcpin::5760",
            "udpin:h:99999",
            "nonsense",
        ] {
            let e = s.parse::<Endpoint>().unwrap_err();
            assert!(e.to_string().contains(s), "{e}");
        }
    }

    #[test]
    fn only_loopback_endpoints_pass_without_a_key() {
        for s in [
            "udpout:127.0.0.1:14550",
            "tcpin:127.0.0.1:5760",
            "udpin:localhost:14551",
            "tcpout:[::1]:5760",
        ] {
            let ep: Endpoint = s.parse().unwrap();
            assert!(refuse_unsigned_exposure(&ep).is_ok(), "{s}");
        }
        for (s, addr) in [
            ("tcpin:0.0.0.0:5760", "0.0.0.0:5760"),
            ("udpin:[::]:14550", "[::]:14550"),
            ("udpout:192.168.1.20:14550", "192.168.1.20:14550"),
            ("tcpout:10.0.0.2:5760", "10.0.0.2:5760"),
        ] {
            let ep: Endpoint = s.parse().unwrap();
            let e = refuse_unsigned_exposure(&ep).unwrap_err().to_string();
            assert!(
                e.contains(s) && e.contains(addr) && e.contains("signing key"),
                "{e}"
            );
        }
    }

    #[test]
    fn serial_endpoints_parse_and_name_what_is_wrong() {
        let ep: Endpoint = "serial:/dev/ttyUSB0:57600".parse().unwrap();
        assert_eq!(
            ep,
            Endpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57600
            }
        );
        assert_eq!(ep.to_string(), "serial:/dev/ttyUSB0:57600");
        assert_eq!(ep.address(), "/dev/ttyUSB0");
        for (s, why) in [
            ("serial:", "missing :BAUD"),
            ("serial:/dev/ttyUSB0", "missing :BAUD"),
            ("serial::57600", "empty device path"),
            ("serial:/dev/x:abc", "baud is not a number"),
            ("serial:/dev/x:0", "baud must be in 1..=12000000"),
            ("serial:/dev/x:-1", "baud is not a number"),
        ] {
            let e = s.parse::<Endpoint>().unwrap_err().to_string();
            assert!(
                e.contains(s) && e.contains(why) && e.contains("serial:PATH:BAUD"),
                "{s}: {e}"
            );
        }
    }

    #[test]
    fn only_pseudo_terminal_serial_ports_pass_without_a_key() {
        use std::os::fd::AsFd;
        let radio: Endpoint = "serial:/dev/ttyUSB0:57600".parse().unwrap();
        let e = refuse_unsigned_exposure(&radio).unwrap_err().to_string();
        assert!(
            e.contains("serial:/dev/ttyUSB0:57600")
                && e.contains("over-the-air")
                && e.contains("signing key"),
            "{e}"
        );
        let pty = nix::pty::openpty(None, None).unwrap();
        let slave = nix::unistd::ttyname(pty.slave.as_fd()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("radio.tty");
        std::os::unix::fs::symlink(&slave, &link).unwrap();
        // A dangling symlink (a pty that is not there yet) is judged by its target.
        let later = dir.path().join("later.tty");
        std::os::unix::fs::symlink("/dev/pts/999999", &later).unwrap();
        for p in [&slave, &link, &later] {
            let ep: Endpoint = format!("serial:{}:57600", p.display()).parse().unwrap();
            assert!(refuse_unsigned_exposure(&ep).is_ok(), "{ep}");
        }
        let file = dir.path().join("plain");
        std::fs::write(&file, b"").unwrap();
        let to_uart = dir.path().join("uart.tty");
        std::os::unix::fs::symlink("/dev/ttyS0", &to_uart).unwrap();
        for p in [
            file.as_path(),
            to_uart.as_path(),
            std::path::Path::new("/dev/pts/ptmx"),
        ] {
            let ep: Endpoint = format!("serial:{}:57600", p.display()).parse().unwrap();
            assert!(
                matches!(
                    refuse_unsigned_exposure(&ep),
                    Err(BridgeError::UnsignedSerial { .. })
                ),
                "{ep}"
            );
        }
    }

    #[test]
    fn display_round_trips() {
        for s in DEFAULT_ENDPOINTS {
            assert_eq!(s.parse::<Endpoint>().unwrap().to_string(), s);
        }
    }
}
