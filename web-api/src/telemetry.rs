//! `GET /api/telemetry`: server-sent events, at most [`crate::config::MAX_TELEMETRY_HZ`].
//!
//! Two event types:
//! - `status`: data is a [`crate::dto::StatusSnapshot`] (JSON), sent when the
//!   vehicle publishes a new one, no faster than the configured rate;
//! - `event`: data is an `autopilot::vehicle::Event` (a STATUSTEXT line or a
//!   mission item reached), in order, each once; the stream starts with the
//!   last few kept so a new page shows recent refusals.
//!
//! The `id` of a `status` event is its sequence number in this stream.
//! The stream ends when the vehicle drops its publisher or the server
//! shuts down (so a graceful shutdown never waits on an open dashboard).

use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::response::sse::Event as SseEvent;
use futures::Stream;
use tokio::sync::watch;
use tokio::time::Instant;

use crate::api::VehicleApi;
use crate::dto::StatusSnapshot;

/// How many recent vehicle events a new stream starts with.
pub const BACKLOG_EVENTS: usize = 20;
/// How often vehicle events are looked for while the status is unchanged.
const EVENT_POLL: Duration = Duration::from_millis(500);

struct StreamState {
    api: Arc<dyn VehicleApi>,
    rx: watch::Receiver<StatusSnapshot>,
    min_gap: Duration,
    last_sent: Option<Instant>,
    cursor: u64,
    queue: VecDeque<SseEvent>,
    seq: u64,
    first: bool,
    /// Becomes true when the server shuts down.
    stop: watch::Receiver<bool>,
}

impl StreamState {
    fn status_event(&mut self) -> SseEvent {
        let snap = self.rx.borrow_and_update().clone().sanitized();
        self.seq += 1;
        self.last_sent = Some(Instant::now());
        json_event("status", &snap).id(self.seq.to_string())
    }

    fn poll_vehicle_events(&mut self) {
        let (events, cursor) = self.api.events_since(self.cursor);
        self.cursor = cursor;
        for e in events {
            self.queue.push_back(json_event("event", &e));
        }
    }
}

/// What woke a waiting stream.
enum Wake {
    /// Shutdown, or the publisher is gone.
    Stop,
    /// A new snapshot.
    Status,
    /// Time to look for vehicle events.
    Poll,
}

fn json_event<T: serde::Serialize>(name: &str, value: &T) -> SseEvent {
    match serde_json::to_string(value) {
        Ok(data) => SseEvent::default().event(name).data(data),
        // Only non-string map keys can fail here; none of our types have them.
        Err(e) => SseEvent::default().comment(format!("serialisation failed: {e}")),
    }
}

/// The event stream of one client: `rate_hz` in (0, 10], clamped.
pub fn stream(
    api: Arc<dyn VehicleApi>,
    rate_hz: f64,
    stop: watch::Receiver<bool>,
) -> impl Stream<Item = Result<SseEvent, Infallible>> + Send {
    let rate = if rate_hz.is_finite() {
        rate_hz.clamp(0.1, crate::config::MAX_TELEMETRY_HZ)
    } else {
        crate::config::MAX_TELEMETRY_HZ
    };
    // A 10% slack so a producer at exactly the rate is not throttled by jitter.
    let min_gap = Duration::from_secs_f64(0.9 / rate);
    let rx = api.subscribe_telemetry();
    let latest = api.latest_event_seq();
    let state = StreamState {
        rx,
        min_gap,
        last_sent: None,
        cursor: latest.saturating_sub(BACKLOG_EVENTS as u64),
        queue: VecDeque::new(),
        seq: 0,
        first: true,
        stop,
        api,
    };
    futures::stream::unfold(state, |mut st| async move {
        loop {
            if let Some(ev) = st.queue.pop_front() {
                return Some((Ok(ev), st));
            }
            if *st.stop.borrow() {
                return None;
            }
            if st.first {
                st.first = false;
                st.poll_vehicle_events();
                let ev = st.status_event();
                return Some((Ok(ev), st));
            }
            if let Some(last) = st.last_sent {
                tokio::time::sleep_until(last + st.min_gap).await;
            }
            let wake = {
                let (stop, rx) = (&mut st.stop, &mut st.rx);
                tokio::select! {
                    _ = stop.wait_for(|stop| *stop) => Wake::Stop,
                    changed = rx.changed() => if changed.is_ok() { Wake::Status } else { Wake::Stop },
                    _ = tokio::time::sleep(EVENT_POLL) => Wake::Poll,
                }
            };
            match wake {
                Wake::Stop => return None,
                Wake::Status => {
                    st.poll_vehicle_events();
                    let ev = st.status_event();
                    st.queue.push_back(ev);
                }
                Wake::Poll => st.poll_vehicle_events(),
            }
        }
    })
}
