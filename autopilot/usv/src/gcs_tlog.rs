//! The ground-station server on the session's clock, with a .tlog of every
//! frame in and out.
//!
//! [`mavlink_bridge::gcs::GcsServer`] does the work; this module wires its
//! frame tap to [`Tlog::record`] (frames received are re-encoded from their
//! validated header and payload, so signatures are not kept) and its ticks
//! to the session's [`Clock`]: with a simulated clock the service ticks
//! every 10 ms of simulated time, so heartbeat and stream rates hold in
//! vehicle time at any `--speedup` (a wall-clock tick capped every stream
//! at 100 / speedup Hz of vehicle time).

use std::sync::Arc;
use std::time::Duration;

use autopilot::vehicle::VehicleHandle;
use mavlink_bridge::BridgeError;
use mavlink_bridge::gcs::{FrameTap, GcsConfig, GcsServer, KeySink, SleepUntil};
use mavlink_bridge::signing::SecretKey;
use tokio::task::JoinHandle;

use crate::clock::Clock;
use crate::logging::Tlog;

/// How often buffered .tlog records are pushed to the file (wall time).
const TLOG_FLUSH: Duration = Duration::from_secs(1);

/// A running ground-station server; stops when dropped.
#[derive(Debug)]
pub struct GcsTlogServer {
    server: GcsServer,
    flusher: Option<JoinHandle<()>>,
    tlog: Option<Tlog>,
}

impl GcsTlogServer {
    /// Opens every endpoint and starts the service on `clock`'s time,
    /// recording every frame into `tlog` if given; with `signing_key` every
    /// link is signed, and `on_new_key` stores a key set by SETUP_SIGNING.
    pub async fn spawn(
        endpoints: &[String],
        vehicle: VehicleHandle,
        clock: Arc<dyn Clock>,
        tlog: Option<Tlog>,
        signing_key: Option<SecretKey>,
        on_new_key: Option<KeySink>,
    ) -> Result<Self, BridgeError> {
        let now = {
            let c = clock.clone();
            Arc::new(move || c.now_s())
        };
        let sleep_until: Option<SleepUntil> = if clock.is_simulated() {
            let c = clock.clone();
            Some(Arc::new(move |t_s: f64| {
                let c = c.clone();
                Box::pin(async move { c.sleep_until(t_s).await })
            }))
        } else {
            None
        };
        let tap = tlog
            .clone()
            .map(|t| -> FrameTap { Arc::new(move |_, bytes| t.record(bytes)) });
        let config = GcsConfig {
            clock: Some(now),
            sleep_until,
            tick: Duration::from_millis(10),
            tap,
            signing_key,
            on_new_key,
            ..GcsConfig::default()
        };
        let server = GcsServer::spawn(endpoints, vehicle, config).await?;
        let flusher = tlog.clone().map(|t| {
            tokio::spawn(async move {
                let mut every = tokio::time::interval(TLOG_FLUSH);
                loop {
                    every.tick().await;
                    t.flush();
                }
            })
        });
        Ok(Self {
            server,
            flusher,
            tlog,
        })
    }

    /// The local end of every endpoint, in the order given (socket address
    /// or serial device path).
    pub fn local_ends(&self) -> &[mavlink_bridge::link::LocalEnd] {
        self.server.local_ends()
    }

    /// The ground-station link counts, for the dashboard.
    pub fn link_watch(&self) -> mavlink_bridge::gcs::LinkWatch {
        self.server.link_watch()
    }

    /// Stops the server and flushes the .tlog.
    pub fn abort(&self) {
        self.server.abort();
        if let Some(f) = &self.flusher {
            f.abort();
        }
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
