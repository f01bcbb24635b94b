//! The ground-station server with a .tlog of every frame in and out.
//!
//! Same behaviour as [`mavlink_bridge::gcs::GcsServer`] (it drives the same
//! [`Service`] over the same [`link`]s), plus the session's .tlog: every
//! frame received from a ground station (re-encoded from its validated
//! header and payload, so signatures are not kept) and every frame sent.
//! Kept here because the bridge's server has no frame tap yet; once it has
//! one, this module reduces to wiring the tap to [`Tlog::record`].

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use autopilot::vehicle::VehicleHandle;
use mavlink::MavlinkVersion;
use mavlink::dialects::common::MavMessage;
use mavlink_bridge::BridgeError;
use mavlink_bridge::codec::{encode_v2, encode_v2_raw};
use mavlink_bridge::gcs::{COMPONENT_ID, Dest, Out, Payload, SYSTEM_ID, Service, ServiceConfig};
use mavlink_bridge::link::{self, Endpoint, LinkCtx, LinkEvent, PeerIds, PeerTx, SharedStats};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use crate::clock::Clock;
use crate::logging::Tlog;

/// A running ground-station server; stops when dropped.
#[derive(Debug)]
pub struct GcsTlogServer {
    task: JoinHandle<()>,
    local_addrs: Vec<SocketAddr>,
    tlog: Option<Tlog>,
}

impl GcsTlogServer {
    /// Opens every endpoint and starts the service on `clock`'s time.
    pub async fn spawn(
        endpoints: &[String],
        vehicle: VehicleHandle,
        clock: Arc<dyn Clock>,
        tlog: Option<Tlog>,
    ) -> Result<Self, BridgeError> {
        let eps = endpoints
            .iter()
            .map(|s| s.parse::<Endpoint>())
            .collect::<Result<Vec<_>, _>>()?;
        let (ev_tx, ev_rx) = mpsc::channel::<LinkEvent>(4096);
        let stats = Arc::new(SharedStats::default());
        let ctx = LinkCtx {
            events: ev_tx,
            stats: stats.clone(),
            ids: Arc::new(PeerIds::default()),
        };
        let mut local_addrs = Vec::new();
        for ep in &eps {
            let a = link::open(ep, ctx.clone()).await?;
            tracing::info!("ground-station link {ep} on {a}");
            local_addrs.push(a);
        }
        drop(ctx);
        let service = Service::new(vehicle, ServiceConfig::default(), clock.now_s());
        let task = tokio::spawn(run(service, ev_rx, clock, stats, tlog.clone()));
        Ok(Self {
            task,
            local_addrs,
            tlog,
        })
    }

    /// Local address of each endpoint, in the order given.
    pub fn local_addrs(&self) -> &[SocketAddr] {
        &self.local_addrs
    }

    /// Stops the server and flushes the .tlog.
    pub fn abort(&self) {
        self.task.abort();
        if let Some(t) = &self.tlog {
            t.flush();
        }
    }
}

impl Drop for GcsTlogServer {
    fn drop(&mut self) {
        self.abort();
    }
}

struct Sender {
    peers: BTreeMap<u64, PeerTx>,
    seq: u8,
    stats: Arc<SharedStats>,
    tlog: Option<Tlog>,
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
            if let Some(t) = &self.tlog {
                t.record(&bytes);
            }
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

/// The received frame as bytes for the log (MAVLink 1 stays MAVLink 1).
fn frame_bytes(f: &mavlink_bridge::codec::RawFrame) -> Vec<u8> {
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
    clock: Arc<dyn Clock>,
    stats: Arc<SharedStats>,
    tlog: Option<Tlog>,
) {
    let mut sender = Sender {
        peers: BTreeMap::new(),
        seq: 0,
        stats,
        tlog: tlog.clone(),
    };
    // Service ticks every 10 ms of the session's clock. With a simulated
    // clock that is simulated time, so heartbeat and stream rates hold in
    // vehicle time at any --speedup (a wall-clock timer capped every stream
    // at 100 / speedup Hz of vehicle time).
    const TICK_S: f64 = 0.01;
    let simulated = clock.is_simulated();
    let mut timer = tokio::time::interval(Duration::from_secs_f64(TICK_S));
    timer.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut next_tick_s = clock.now_s() + TICK_S;
    let mut flush = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            ev = events.recv() => {
                let Some(ev) = ev else { return };
                match ev {
                    LinkEvent::Connected { peer, tx, description } => {
                        tracing::info!("ground station connected: {description}");
                        sender.peers.insert(peer, tx);
                        // Identify at once so the client need not wait a second.
                        sender.send(vec![Out { dest: Dest::Peer(peer), payload: Payload::Msg(Box::new(service.heartbeat())) }]);
                    }
                    LinkEvent::Disconnected { peer } => {
                        sender.peers.remove(&peer);
                        service.peer_disconnected(peer);
                    }
                    LinkEvent::Frame { peer, frame } => {
                        if let Some(t) = &tlog {
                            t.record(&frame_bytes(&frame));
                        }
                        let outs = service.handle_frame(clock.now_s(), peer, &frame);
                        sender.send(outs);
                    }
                }
            }
            _ = async {
                if simulated {
                    clock.sleep_until(next_tick_s).await;
                } else {
                    timer.tick().await;
                }
            } => {
                let now = clock.now_s();
                // Keep the phase; after a stall resume from now.
                next_tick_s = if next_tick_s + TICK_S > now { next_tick_s + TICK_S } else { now + TICK_S };
                service.set_link_errors(sender.stats.get().errors());
                let outs = service.tick(now);
                sender.send(outs);
            }
            _ = flush.tick() => {
                if let Some(t) = &tlog {
                    t.flush();
                }
            }
        }
    }
}
