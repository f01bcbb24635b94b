//! The tokio task that runs [`Service`] over the ground-station links.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use autopilot::vehicle::VehicleHandle;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::{COMPONENT_ID, Dest, Out, Payload, SYSTEM_ID, Service, ServiceConfig, ServiceStats};
use crate::BridgeError;
use crate::codec::{LinkStats, encode_v2, encode_v2_raw};
use crate::link::{self, Endpoint, LinkCtx, LinkEvent, PeerIds, PeerTx, SharedStats};

/// The vehicle clock: seconds, monotonic. The same clock the control loop
/// passes to the vehicle, so failsafe timers and mission times agree.
pub type Clock = Arc<dyn Fn() -> f64 + Send + Sync>;

/// A running ground-station server.
///
/// Timing: the task wakes every `tick` (10 ms) of tokio time and calls
/// [`Service::tick`] with `clock()`. Heartbeat and stream rates are in
/// `clock()` seconds: with the default clock (tokio time since spawn) they
/// are wall-clock rates, and a test on a paused tokio runtime
/// (`#[tokio::test(start_paused = true)]`) advances them deterministically;
/// a composition passing the SITL simulated clock gets rates in simulated
/// time (as ArduPilot SITL with a speedup).
pub struct GcsServer {
    task: JoinHandle<()>,
    local_addrs: Vec<SocketAddr>,
    link_stats: Arc<SharedStats>,
    service_stats: Arc<std::sync::Mutex<ServiceStats>>,
}

impl std::fmt::Debug for GcsServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GcsServer")
            .field("local_addrs", &self.local_addrs)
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
    /// Period of the service's timer (tokio time).
    pub tick: Duration,
}

impl Default for GcsConfig {
    fn default() -> Self {
        Self {
            service: ServiceConfig::default(),
            clock: None,
            tick: Duration::from_millis(10),
        }
    }
}

impl std::fmt::Debug for GcsConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GcsConfig")
            .field("service", &self.service)
            .field("clock", &self.clock.as_ref().map(|_| "custom"))
            .field("tick", &self.tick)
            .finish()
    }
}

impl GcsServer {
    /// Opens every endpoint (string form, e.g. `udpout:127.0.0.1:14550`) and
    /// starts the service task on the current tokio runtime. Fails if an
    /// endpoint does not parse or a socket cannot be bound; once running,
    /// receive errors are counted and never stop it.
    pub async fn spawn(
        endpoints: &[String],
        vehicle: VehicleHandle,
        config: GcsConfig,
    ) -> Result<GcsServer, BridgeError> {
        let eps = endpoints
            .iter()
            .map(|s| s.parse::<Endpoint>())
            .collect::<Result<Vec<_>, _>>()?;
        let (ev_tx, ev_rx) = mpsc::channel::<LinkEvent>(4096);
        let link_stats = Arc::new(SharedStats::default());
        let ctx = LinkCtx {
            events: ev_tx,
            stats: link_stats.clone(),
            ids: Arc::new(PeerIds::default()),
        };
        let mut local_addrs = Vec::new();
        for ep in &eps {
            local_addrs.push(link::open(ep, ctx.clone()).await?);
            tracing::info!(
                "ground-station link {ep} on {}",
                local_addrs.last().expect("pushed")
            );
        }
        drop(ctx);
        let clock: Clock = match config.clock {
            Some(c) => c,
            None => {
                let t0 = tokio::time::Instant::now();
                Arc::new(move || t0.elapsed().as_secs_f64())
            }
        };
        let service = Service::new(vehicle, config.service, clock());
        let service_stats = Arc::new(std::sync::Mutex::new(ServiceStats::default()));
        let task = tokio::spawn(run(
            service,
            ev_rx,
            clock,
            config.tick,
            link_stats.clone(),
            service_stats.clone(),
        ));
        Ok(GcsServer {
            task,
            local_addrs,
            link_stats,
            service_stats,
        })
    }

    /// Local address of each endpoint, in the order given (the bound address
    /// for udpin/tcpin, the local socket for udpout, the target for tcpout).
    pub fn local_addrs(&self) -> &[SocketAddr] {
        &self.local_addrs
    }

    /// Framing counters of all links.
    pub fn link_stats(&self) -> LinkStats {
        self.link_stats.get()
    }

    /// Service counters (updated every tick).
    pub fn service_stats(&self) -> ServiceStats {
        *self.service_stats.lock().unwrap_or_else(|p| p.into_inner())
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

struct Sender {
    peers: BTreeMap<u64, PeerTx>,
    seq: u8,
    stats: Arc<SharedStats>,
}

impl Sender {
    fn send(&mut self, outs: Vec<Out>) {
        for o in outs {
            let bytes = match &o.payload {
                Payload::Msg(m) => encode_v2(self.seq, SYSTEM_ID, COMPONENT_ID, m),
                Payload::Raw {
                    id,
                    extra_crc,
                    payload,
                } => encode_v2_raw(self.seq, SYSTEM_ID, COMPONENT_ID, *id, *extra_crc, payload),
            };
            self.seq = self.seq.wrapping_add(1);
            match o.dest {
                Dest::Peer(p) => {
                    if let Some(tx) = self.peers.get(&p)
                        && !tx.send(bytes)
                    {
                        self.stats.count_tx_drop();
                    }
                }
                Dest::All => {
                    for tx in self.peers.values() {
                        if !tx.send(bytes.clone()) {
                            self.stats.count_tx_drop();
                        }
                    }
                }
            }
        }
    }
}

async fn run(
    mut service: Service,
    mut events: mpsc::Receiver<LinkEvent>,
    clock: Clock,
    tick: Duration,
    link_stats: Arc<SharedStats>,
    service_stats: Arc<std::sync::Mutex<ServiceStats>>,
) {
    let mut sender = Sender {
        peers: BTreeMap::new(),
        seq: 0,
        stats: link_stats,
    };
    let mut timer = tokio::time::interval(tick);
    timer.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            ev = events.recv() => {
                let Some(ev) = ev else { return };
                match ev {
                    LinkEvent::Connected { peer, tx, description } => {
                        tracing::info!("ground station connected: {description}");
                        sender.peers.insert(peer, tx);
                        // Identify at once so the client need not wait a second.
                        let hb = Out { dest: Dest::Peer(peer), payload: Payload::Msg(Box::new(service.heartbeat())) };
                        sender.send(vec![hb]);
                    }
                    LinkEvent::Disconnected { peer } => {
                        sender.peers.remove(&peer);
                        service.peer_disconnected(peer);
                    }
                    LinkEvent::Frame { peer, frame } => {
                        let outs = service.handle_frame(clock(), peer, &frame);
                        sender.send(outs);
                    }
                }
            }
            _ = timer.tick() => {
                service.set_link_errors(sender.stats.get().errors());
                let outs = service.tick(clock());
                sender.send(outs);
                *service_stats.lock().unwrap_or_else(|p| p.into_inner()) = service.stats();
            }
        }
    }
}
