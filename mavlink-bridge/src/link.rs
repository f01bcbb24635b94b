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
//!
//! Each link decodes with its own [`FrameDecoder`] and sends
//! [`LinkEvent`]s to the service task; outgoing bytes go through a
//! [`PeerTx`]. Receive errors are counted, logged and never end a task.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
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
}

/// Default ground-station endpoints, as ArduPilot's SITL.
pub const DEFAULT_ENDPOINTS: [&str; 2] = ["udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760"];

impl std::str::FromStr for Endpoint {
    type Err = BridgeError;
    fn from_str(s: &str) -> Result<Self, BridgeError> {
        let bad = |reason: &str| BridgeError::Endpoint {
            endpoint: s.to_string(),
            reason: format!(
                "{reason}; expected udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT or tcpout:HOST:PORT"
            ),
        };
        let (kind, addr) = s.split_once(':').ok_or_else(|| bad("no ':'"))?;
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
        }
    }
}

impl Endpoint {
    /// The HOST:PORT part.
    pub fn address(&self) -> &str {
        match self {
            Endpoint::UdpOut(a) | Endpoint::UdpIn(a) | Endpoint::TcpIn(a) | Endpoint::TcpOut(a) => {
                a
            }
        }
    }
}

/// Refuses an endpoint that could carry traffic from off this machine, for
/// a server without a signing key: udpin/tcpin binding a non-loopback
/// address (0.0.0.0 included), udpout/tcpout to a non-loopback host (a
/// udpout socket then binds every interface and takes replies from anyone).
/// The host is resolved (blocking, as at start-up); a name that does not
/// resolve is left to [`open`] to report.
pub fn refuse_unsigned_exposure(endpoint: &Endpoint) -> Result<(), BridgeError> {
    use std::net::ToSocketAddrs;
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
    /// A TCP writer task's queue (bounded; a slow client loses frames, never
    /// blocks the service).
    Stream(mpsc::Sender<Vec<u8>>),
}

impl PeerTx {
    /// Queues one frame; returns false when it was dropped.
    pub fn send(&self, bytes: Vec<u8>) -> bool {
        match self {
            PeerTx::Udp(sock, addr) => sock.try_send_to(&bytes, *addr).is_ok(),
            PeerTx::Stream(tx) => tx.try_send(bytes).is_ok(),
        }
    }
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

/// Opens an endpoint and spawns its task(s). Returns the local address it
/// bound (useful with port 0) for udp/tcpin, or the target for tcpout.
pub async fn open(endpoint: &Endpoint, ctx: LinkCtx) -> Result<SocketAddr, BridgeError> {
    match endpoint {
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
    let (mut rd, mut wr) = stream.into_split();
    let (tx, mut rx) = mpsc::channel::<Vec<u8>>(1024);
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
        return;
    }
    let writer = tokio::spawn(async move {
        while let Some(b) = rx.recv().await {
            if wr.write_all(&b).await.is_err() {
                break;
            }
        }
    });
    let mut dec = FrameDecoder::new();
    let mut buf = vec![0u8; 4096];
    loop {
        match rd.read(&mut buf).await {
            Ok(0) => break,
            Ok(n) => {
                dec.push(&buf[..n]);
                if !forward(&mut dec, peer, &ctx).await {
                    break;
                }
            }
            Err(e) => {
                tracing::debug!("tcp read: {e}");
                let d = LinkStats {
                    io_errors: 1,
                    ..Default::default()
                };
                ctx.stats.add(&d);
                break;
            }
        }
    }
    writer.abort();
    let _ = ctx.events.send(LinkEvent::Disconnected { peer }).await;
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

    #[tokio::test]
    async fn udpout_to_loopback_binds_loopback() {
        let (events, _rx) = mpsc::channel(8);
        let ctx = LinkCtx {
            events,
            stats: Arc::new(SharedStats::default()),
            ids: Arc::new(PeerIds::default()),
        };
        let ep: Endpoint = "udpout:127.0.0.1:14550".parse().unwrap();
        let local = open(&ep, ctx).await.expect("udpout opens");
        assert!(
            local.ip().is_loopback(),
            "a udpout link to 127.0.0.1 must not listen on every interface: bound {local}"
        );
    }

    #[test]
    fn bad_endpoints_name_the_problem() {
        for s in [
            "serial:/dev/ttyUSB0:57600",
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
    fn display_round_trips() {
        for s in DEFAULT_ENDPOINTS {
            assert_eq!(s.parse::<Endpoint>().unwrap().to_string(), s);
        }
    }
}
