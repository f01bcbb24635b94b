//! The tokio task that runs [`Service`] over the ground-station links.

use std::collections::BTreeMap;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use autopilot::vehicle::VehicleHandle;
use mavlink::MavlinkVersion;
use mavlink::dialects::common::MavMessage;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::{COMPONENT_ID, Dest, Out, Payload, Service, ServiceConfig, ServiceStats};
use crate::BridgeError;
use crate::codec::{LinkStats, RawFrame, encode_v2, encode_v2_raw};
use crate::link::{self, Endpoint, LinkCtx, LinkEvent, LocalEnd, PeerIds, PeerTx, SharedStats};
use crate::signing::{self, Refusal, SecretKey, Signer};

/// The vehicle clock: seconds, monotonic. The same clock the control loop
/// passes to the vehicle, so failsafe timers and mission times agree.
pub type Clock = Arc<dyn Fn() -> f64 + Send + Sync>;

/// A future that resolves once the vehicle clock reads at least the time
/// (s) it was made for; see [`GcsConfig::sleep_until`].
pub type SleepUntil = Arc<dyn Fn(f64) -> Pin<Box<dyn Future<Output = ()> + Send>> + Send + Sync>;

/// Which way a frame went, for [`GcsConfig::tap`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// Received from a ground station.
    Received,
    /// Sent by the service.
    Sent,
}

/// Sees the raw bytes of every frame in and out; see [`GcsConfig::tap`].
pub type FrameTap = Arc<dyn Fn(Direction, &[u8]) + Send + Sync>;

/// Stores a key a ground station set with SETUP_SIGNING; see
/// [`GcsConfig::on_new_key`]. Runs on the service task: it must be quick.
pub type KeySink = Arc<dyn Fn(&SecretKey) -> Result<(), String> + Send + Sync>;

/// SETUP_SIGNING's message id.
const SETUP_SIGNING_ID: u32 = 256;

/// Link id our signed frames carry.
const OUR_LINK_ID: u8 = 0;

/// Unsigned or refused frames on a signed link are logged at most this often
/// (with the count since the last line): a flood must not flood the log.
const DROP_LOG_EVERY: Duration = Duration::from_secs(10);

/// A running ground-station server.
///
/// Timing: the task wakes every `tick` (10 ms) of tokio time, or of
/// `clock()` when [`GcsConfig::sleep_until`] is given, and calls
/// [`Service::tick`] with `clock()`. Heartbeat and stream rates are in
/// `clock()` seconds: with the default clock (tokio time since spawn) they
/// are wall-clock rates, and a test on a paused tokio runtime
/// (`#[tokio::test(start_paused = true)]`) advances them deterministically;
/// a composition passing the SITL simulated clock and its `sleep_until`
/// gets rates in simulated time at any speedup (as ArduPilot SITL). With a
/// simulated clock but tokio-time ticks, a stream cannot exceed one message
/// per tick, i.e. 100 / speedup Hz of simulated time.
pub struct GcsServer {
    task: JoinHandle<()>,
    local_ends: Vec<LocalEnd>,
    local_addrs: Vec<SocketAddr>,
    link_stats: Arc<SharedStats>,
    service_stats: Arc<std::sync::Mutex<ServiceStats>>,
    links: Arc<LinkCounts>,
}

/// Peer counts the service task publishes.
#[derive(Debug)]
struct LinkCounts {
    /// Peers heard a GCS HEARTBEAT from within [`super::GCS_LINK_WINDOW_S`].
    gcs: AtomicUsize,
    /// Connected peers.
    peers: AtomicUsize,
    /// Age of the newest GCS HEARTBEAT from any peer, ms; `u64::MAX` = none yet.
    last_heartbeat_age_ms: AtomicU64,
}

impl Default for LinkCounts {
    fn default() -> Self {
        Self {
            gcs: AtomicUsize::new(0),
            peers: AtomicUsize::new(0),
            last_heartbeat_age_ms: AtomicU64::new(u64::MAX),
        }
    }
}

/// A cheap, cloneable view of a running server's ground-station links (for
/// a dashboard), updated by the service task every tick.
#[derive(Clone, Debug)]
pub struct LinkWatch(Arc<LinkCounts>);

impl LinkWatch {
    /// Peers that sent a GCS HEARTBEAT within the last
    /// [`super::GCS_LINK_WINDOW_S`] s of the vehicle clock.
    pub fn gcs_links(&self) -> usize {
        self.0.gcs.load(Ordering::Relaxed)
    }

    /// Seconds since the newest GCS HEARTBEAT on any link (vehicle clock);
    /// `None` before the first.
    pub fn last_heartbeat_age_s(&self) -> Option<f64> {
        match self.0.last_heartbeat_age_ms.load(Ordering::Relaxed) {
            u64::MAX => None,
            ms => Some(ms as f64 * 1e-3),
        }
    }
}

impl std::fmt::Debug for GcsServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GcsServer")
            .field("local_ends", &self.local_ends)
            .finish()
    }
}

/// Options of [`GcsServer::spawn`].
#[derive(Clone)]
pub struct GcsConfig {
    /// Protocol timing.
    pub service: ServiceConfig,
    /// Vehicle clock; `None` = tokio time since spawn.
    pub clock: Option<Clock>,
    /// Waits for a time of `clock`. When given (together with `clock`),
    /// the service ticks every `tick` of `clock()` instead of tokio time:
    /// the phase is kept, and after a stall (the clock jumped past several
    /// ticks) it ticks once and resumes from the clock's present. Needed
    /// when `clock` is simulated and runs faster than tokio time, so stream
    /// rates hold in simulated time. `None` = a tokio interval of `tick`
    /// (missed ticks skipped). Ignored, with a warning, when `clock` is `None`.
    pub sleep_until: Option<SleepUntil>,
    /// Period of the service's timer (tokio time, or `clock` time with
    /// `sleep_until`); at least 1 ms is used.
    pub tick: Duration,
    /// Called on the service task with the bytes of every frame received
    /// from a ground station ([`Direction::Received`]: re-encoded from the
    /// validated header and payload, so MAVLink 1 stays MAVLink 1 and a
    /// signature is not kept) and of every frame the service sends
    /// ([`Direction::Sent`]: once per frame, however many peers it goes to,
    /// and even with no peer connected). For a .tlog; it must not block.
    pub tap: Option<FrameTap>,
    /// MAVLink 2 signing key. `Some`: every link is signed: every frame we
    /// send carries a signature, and a received frame is handled only if it
    /// is signed with this key and its timestamp is new (unsigned, forged and
    /// replayed frames are dropped and counted in [`ServiceStats`]). `None`:
    /// links are unsigned, and only loopback endpoints may be opened
    /// ([`BridgeError::Unsigned`] otherwise).
    pub signing_key: Option<SecretKey>,
    /// Called when a ground station sets a new key with SETUP_SIGNING over a
    /// signed link (the key is in use at once; the sink stores it). `None`:
    /// the key lasts until the server stops.
    pub on_new_key: Option<KeySink>,
}

impl Default for GcsConfig {
    fn default() -> Self {
        Self {
            service: ServiceConfig::default(),
            clock: None,
            sleep_until: None,
            tick: Duration::from_millis(10),
            tap: None,
            signing_key: None,
            on_new_key: None,
        }
    }
}

impl std::fmt::Debug for GcsConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GcsConfig")
            .field("service", &self.service)
            .field("clock", &self.clock.as_ref().map(|_| "custom"))
            .field("sleep_until", &self.sleep_until.as_ref().map(|_| "custom"))
            .field("tick", &self.tick)
            .field("tap", &self.tap.as_ref().map(|_| "custom"))
            .field("signing", &self.signing_key.is_some())
            .field("on_new_key", &self.on_new_key.as_ref().map(|_| "custom"))
            .finish()
    }
}

impl GcsServer {
    /// Opens every endpoint (string form, e.g. `udpout:127.0.0.1:14550`,
    /// `serial:/dev/ttyUSB0:57600`) and starts the service task on the
    /// current tokio runtime. Fails if an endpoint does not parse, if one is
    /// not loopback (for serial: not a pseudo-terminal) while no signing key
    /// is given ([`BridgeError::Unsigned`], [`BridgeError::UnsignedSerial`]),
    /// or if a socket cannot be bound; a serial port that cannot be opened is
    /// logged and retried, never an error. Once running, receive errors are
    /// counted and never stop it.
    pub async fn spawn(
        endpoints: &[String],
        vehicle: VehicleHandle,
        config: GcsConfig,
    ) -> Result<GcsServer, BridgeError> {
        let eps = endpoints
            .iter()
            .map(|s| s.parse::<Endpoint>())
            .collect::<Result<Vec<_>, _>>()?;
        if config.signing_key.is_none() {
            for ep in &eps {
                link::refuse_unsigned_exposure(ep)?;
            }
        }
        let (ev_tx, ev_rx) = mpsc::channel::<LinkEvent>(4096);
        let link_stats = Arc::new(SharedStats::default());
        let ctx = LinkCtx {
            events: ev_tx,
            stats: link_stats.clone(),
            ids: Arc::new(PeerIds::default()),
        };
        let mut local_ends = Vec::new();
        for ep in &eps {
            let end = link::open(ep, ctx.clone()).await?;
            tracing::info!("ground-station link {ep} on {end}");
            local_ends.push(end);
        }
        let local_addrs = local_ends
            .iter()
            .filter_map(|e| match e {
                LocalEnd::Socket(a) => Some(*a),
                LocalEnd::Serial(_) => None,
            })
            .collect();
        drop(ctx);
        let tick = config.tick.max(Duration::from_millis(1));
        let (clock, ticker): (Clock, Ticker) = match (config.clock, config.sleep_until) {
            (Some(c), Some(sleep_until)) => {
                let period_s = tick.as_secs_f64();
                let next_s = c() + period_s;
                let sleep = sleep_until(next_s);
                let ticker = Ticker::Clock {
                    clock: c.clone(),
                    sleep_until,
                    period_s,
                    next_s,
                    sleep,
                };
                (c, ticker)
            }
            (clock, sleep_until) => {
                let c: Clock = clock.unwrap_or_else(|| {
                    if sleep_until.is_some() {
                        tracing::warn!(
                            "GcsConfig::sleep_until without a clock: ticking on tokio time"
                        );
                    }
                    let t0 = tokio::time::Instant::now();
                    Arc::new(move || t0.elapsed().as_secs_f64())
                });
                let mut timer = tokio::time::interval(tick);
                timer.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                (c, Ticker::Tokio(timer))
            }
        };
        let service = Service::new(vehicle, config.service, clock());
        let service_stats = Arc::new(std::sync::Mutex::new(ServiceStats::default()));
        let links = Arc::new(LinkCounts::default());
        if config.signing_key.is_some() {
            tracing::info!("MAVLink 2 signing on: unsigned frames are dropped on every link");
        }
        let sender = Sender {
            peers: BTreeMap::new(),
            tap_seq: 0,
            stats: link_stats.clone(),
            tap: config.tap,
            signer: config.signing_key.map(|k| Signer::new(k, OUR_LINK_ID)),
            on_new_key: config.on_new_key,
            drop_log: DropLog::default(),
        };
        let task = tokio::spawn(run(
            service,
            ev_rx,
            clock,
            ticker,
            sender,
            service_stats.clone(),
            links.clone(),
        ));
        Ok(GcsServer {
            task,
            local_ends,
            local_addrs,
            link_stats,
            service_stats,
            links,
        })
    }

    /// Local address of each socket endpoint, in the order given (the bound
    /// address for udpin/tcpin, the local socket for udpout, the target for
    /// tcpout); serial endpoints have none and are left out (see
    /// [`GcsServer::local_ends`]).
    pub fn local_addrs(&self) -> &[SocketAddr] {
        &self.local_addrs
    }

    /// The local end of every endpoint, in the order given: a socket
    /// address as in [`GcsServer::local_addrs`], or a serial device path.
    pub fn local_ends(&self) -> &[LocalEnd] {
        &self.local_ends
    }

    /// Framing counters of all links.
    pub fn link_stats(&self) -> LinkStats {
        self.link_stats.get()
    }

    /// Service counters (updated every tick).
    pub fn service_stats(&self) -> ServiceStats {
        *self.service_stats.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Ground-station links: peers that sent a GCS HEARTBEAT within the last
    /// [`super::GCS_LINK_WINDOW_S`] s of the vehicle clock (updated every tick).
    pub fn gcs_links(&self) -> usize {
        self.links.gcs.load(Ordering::Relaxed)
    }

    /// A view of the link counts that outlives borrows of the server.
    pub fn link_watch(&self) -> LinkWatch {
        LinkWatch(self.links.clone())
    }

    /// Connected peers (TCP clients, UDP sources not yet expired, udpout
    /// targets, serial ports), whether or not they sent a heartbeat.
    pub fn peers(&self) -> usize {
        self.links.peers.load(Ordering::Relaxed)
    }

    /// Outgoing frames dropped because a peer was too slow.
    pub fn tx_dropped(&self) -> u64 {
        self.link_stats
            .tx_dropped
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Stops the server.
    pub fn abort(&self) {
        self.task.abort();
    }

    /// True once the task ended (it only ends when aborted).
    pub fn is_finished(&self) -> bool {
        self.task.is_finished()
    }
}

impl Drop for GcsServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// When the service ticks.
enum Ticker {
    /// Every period of tokio time, missed ticks skipped.
    Tokio(tokio::time::Interval),
    /// Every `period_s` of `clock`; `sleep` waits for `next_s`.
    Clock {
        clock: Clock,
        sleep_until: SleepUntil,
        period_s: f64,
        next_s: f64,
        sleep: Pin<Box<dyn Future<Output = ()> + Send>>,
    },
}

impl Ticker {
    /// Waits for the next tick. Cancel-safe: a wait dropped by `select!`
    /// resumes where it was.
    async fn wait(&mut self) {
        match self {
            Ticker::Tokio(timer) => {
                timer.tick().await;
            }
            Ticker::Clock {
                clock,
                sleep_until,
                period_s,
                next_s,
                sleep,
            } => {
                sleep.as_mut().await;
                let now = clock();
                // Keep the phase; after a stall resume from now.
                *next_s = if *next_s + *period_s > now {
                    *next_s + *period_s
                } else {
                    now + *period_s
                };
                *sleep = sleep_until(*next_s);
            }
        }
    }
}

/// Rate limit of the log lines about frames a signed link refused.
#[derive(Default)]
struct DropLog {
    last: Option<std::time::Instant>,
    since_last: u64,
}

impl DropLog {
    fn note(&mut self, why: Refusal, f: &RawFrame) {
        self.since_last += 1;
        if self.last.is_some_and(|t| t.elapsed() < DROP_LOG_EVERY) {
            return;
        }
        let why = match why {
            Refusal::Unsigned => "unsigned",
            Refusal::BadSignature => "signature does not match the key",
            Refusal::Replay => "replayed (old timestamp)",
            Refusal::Stale => "timestamp more than a minute old",
        };
        tracing::warn!(
            "signed ground-station link: dropped {} frame(s) in the last {} s, latest message {} from {}/{}: {why}",
            self.since_last,
            DROP_LOG_EVERY.as_secs(),
            f.message_id,
            f.system_id,
            f.component_id
        );
        self.last = Some(std::time::Instant::now());
        self.since_last = 0;
    }
}

/// One connected peer: where its frames go and its own TX sequence (each
/// link counts its frames, so a client sees no gaps for frames that went
/// to others).
struct PeerOut {
    tx: PeerTx,
    seq: u8,
}

struct Sender {
    peers: BTreeMap<u64, PeerOut>,
    /// Sequence of frames tapped while no peer is connected.
    tap_seq: u8,
    stats: Arc<SharedStats>,
    tap: Option<FrameTap>,
    signer: Option<Signer>,
    on_new_key: Option<KeySink>,
    drop_log: DropLog,
}

/// Encodes (and signs) one message with a sequence number and system id.
fn encode(o: &Payload, seq: u8, sysid: u8, signer: Option<&mut Signer>) -> Vec<u8> {
    use mavlink::Message;
    let (mut bytes, extra) = match o {
        Payload::Msg(m) => (
            encode_v2(seq, sysid, COMPONENT_ID, m),
            MavMessage::extra_crc(m.message_id()),
        ),
        Payload::Raw {
            id,
            extra_crc,
            payload,
        } => (
            encode_v2_raw(seq, sysid, COMPONENT_ID, *id, *extra_crc, payload),
            *extra_crc,
        ),
    };
    if let Some(s) = signer {
        s.sign(&mut bytes, extra, signing::timestamp_now());
    }
    bytes
}

impl Sender {
    /// Sends each message to its peer(s), as system `sysid`: encoded once per
    /// peer with that peer's sequence; the tap gets the first encoding.
    fn send(&mut self, outs: Vec<Out>, sysid: u8) {
        for o in outs {
            let targets: Vec<u64> = match o.dest {
                Dest::Peer(p) => self
                    .peers
                    .contains_key(&p)
                    .then_some(p)
                    .into_iter()
                    .collect(),
                Dest::All => self.peers.keys().copied().collect(),
            };
            let mut tapped = false;
            for p in targets {
                let Some(peer) = self.peers.get_mut(&p) else {
                    continue;
                };
                let bytes = encode(&o.payload, peer.seq, sysid, self.signer.as_mut());
                peer.seq = peer.seq.wrapping_add(1);
                if let Some(tap) = &self.tap
                    && !tapped
                {
                    tap(Direction::Sent, &bytes);
                    tapped = true;
                }
                if !peer.tx.send(bytes, o.stream) {
                    self.stats.count_tx_drop();
                }
            }
            if let Some(tap) = &self.tap
                && !tapped
            {
                let bytes = encode(&o.payload, self.tap_seq, sysid, self.signer.as_mut());
                self.tap_seq = self.tap_seq.wrapping_add(1);
                tap(Direction::Sent, &bytes);
            }
        }
    }

    /// Checks a received frame against the signing key (if any); false when
    /// it is dropped (counted, logged at a limited rate).
    fn admit(&mut self, f: &RawFrame) -> bool {
        let Some(s) = self.signer.as_mut() else {
            return true;
        };
        match s.verify(f, signing::timestamp_now()) {
            Ok(()) => true,
            Err(why) => {
                self.drop_log.note(why, f);
                false
            }
        }
    }

    /// SETUP_SIGNING (id 256): a new key, accepted only over a signed link
    /// (the frame already passed [`Sender::admit`] with the current key).
    fn setup_signing(&mut self, f: &RawFrame, sysid: u8) {
        let Ok(MavMessage::SETUP_SIGNING(m)) = f.parse() else {
            return;
        };
        if !Service::for_us(sysid, m.target_system, m.target_component) {
            return;
        }
        let Some(s) = self.signer.as_mut() else {
            tracing::warn!(
                "SETUP_SIGNING from {}/{} refused: the link is not signed (start with a signing key; only a signed link may change it)",
                f.system_id,
                f.component_id
            );
            return;
        };
        if m.secret_key.iter().all(|&b| b == 0) {
            tracing::warn!(
                "SETUP_SIGNING from {}/{} with an all-zero key (disable signing) refused: restart without a key to disable signing",
                f.system_id,
                f.component_id
            );
            return;
        }
        s.set_key(m.secret_key, m.initial_timestamp);
        tracing::info!(
            "SETUP_SIGNING from {}/{}: new signing key in use",
            f.system_id,
            f.component_id
        );
        if let Some(sink) = &self.on_new_key {
            match sink(&m.secret_key) {
                Ok(()) => tracing::info!("new signing key stored"),
                Err(e) => tracing::error!("new signing key not stored: {e}"),
            }
        }
    }

    /// The service's counters with the signing counters filled in.
    fn stats_of(&self, service: &Service) -> ServiceStats {
        let mut st = service.stats();
        if let Some(s) = &self.signer {
            let g = s.stats();
            st.signed_frames = g.accepted;
            st.unsigned_dropped = g.unsigned_dropped;
            st.bad_signatures = g.bad_signatures;
            st.replays_refused = g.replays_refused;
        }
        st
    }
}

/// A received frame as bytes (MAVLink 1 stays MAVLink 1), for the tap.
fn frame_bytes(f: &RawFrame) -> Vec<u8> {
    use mavlink::Message;
    let extra = MavMessage::extra_crc(f.message_id);
    match f.version {
        MavlinkVersion::V2 => encode_v2_raw(
            f.sequence,
            f.system_id,
            f.component_id,
            f.message_id,
            extra,
            &f.payload,
        ),
        MavlinkVersion::V1 => {
            let mut out = vec![
                0xFE,
                f.payload.len() as u8,
                f.sequence,
                f.system_id,
                f.component_id,
                f.message_id as u8,
            ];
            out.extend_from_slice(&f.payload);
            let crc = mavlink::calculate_crc(&out[1..], extra);
            out.extend_from_slice(&crc.to_le_bytes());
            out
        }
    }
}

async fn run(
    mut service: Service,
    mut events: mpsc::Receiver<LinkEvent>,
    clock: Clock,
    mut ticker: Ticker,
    mut sender: Sender,
    service_stats: Arc<std::sync::Mutex<ServiceStats>>,
    links: Arc<LinkCounts>,
) {
    let publish = |sender: &Sender, service: &Service| {
        *service_stats.lock().unwrap_or_else(|p| p.into_inner()) = sender.stats_of(service);
        let now = clock();
        links.gcs.store(service.gcs_links(now), Ordering::Relaxed);
        let age_ms = service
            .last_gcs_heartbeat_s()
            .map_or(u64::MAX, |t| ((now - t).max(0.0) * 1e3) as u64);
        links.last_heartbeat_age_ms.store(age_ms, Ordering::Relaxed);
        links.peers.store(sender.peers.len(), Ordering::Relaxed);
    };
    loop {
        tokio::select! {
            ev = events.recv() => {
                let Some(ev) = ev else { return };
                match ev {
                    LinkEvent::Connected { peer, tx, description } => {
                        tracing::info!("ground station connected: {description}");
                        sender.peers.insert(peer, PeerOut { tx, seq: 0 });
                        // Its own streams; the first (a HEARTBEAT) goes at
                        // once so the client need not wait a second.
                        let now = clock();
                        service.peer_connected(now, peer);
                        let hb = Out { dest: Dest::Peer(peer), payload: Payload::Msg(Box::new(service.heartbeat())), stream: false };
                        sender.send(vec![hb], service.system_id());
                    }
                    LinkEvent::Disconnected { peer } => {
                        sender.peers.remove(&peer);
                        service.peer_disconnected(peer);
                        publish(&sender, &service);
                    }
                    LinkEvent::Frame { peer, frame } => {
                        if !sender.admit(&frame) {
                            publish(&sender, &service);
                        } else {
                            if let Some(tap) = &sender.tap {
                                tap(Direction::Received, &frame_bytes(&frame));
                            }
                            if frame.message_id == SETUP_SIGNING_ID {
                                sender.setup_signing(&frame, service.system_id());
                            }
                            let outs = service.handle_frame(clock(), peer, &frame);
                            // Published before the answer goes out, so whoever
                            // sees the answer also sees it counted.
                            publish(&sender, &service);
                            sender.send(outs, service.system_id());
                        }
                    }
                }
            }
            _ = ticker.wait() => {
                service.set_link_errors(sender.stats.get().errors());
                let outs = service.tick(clock());
                sender.send(outs, service.system_id());
                publish(&sender, &service);
            }
        }
    }
}
