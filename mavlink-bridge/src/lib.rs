//! MAVLink side of the USV autopilot: links, framing and the ground-station
//! microservices (heartbeat, parameters, commands, missions, telemetry).
//!
//! - [`codec`]: a frame decoder that resynchronises and counts what it drops
//!   (CRC errors, unknown ids, truncated frames, garbage), MAVLink 1 and 2 in,
//!   MAVLink 2 out.
//! - [`link`]: endpoints `udpout:`, `udpin:`, `tcpin:`, `tcpout:`,
//!   `serial:`; `tcpin` accepts any number of clients (the mavlink crate's
//!   accepts one); a serial port is reopened whenever it vanishes.
//! - [`signing`]: MAVLink 2 message signing (keys, signatures, replay
//!   checks) for the ground-station links.
//! - [`gcs`]: the protocol state machine ([`gcs::Service`], synchronous and
//!   clock-free, so tests and the fuzzer drive it directly) and
//!   [`gcs::GcsServer`], the tokio task that runs it over the links.
//!
//! The bridge reaches the vehicle only through
//! [`autopilot::vehicle::VehicleHandle`].
//!
//! Wiring (what the composition root does):
//! ```no_run
//! # async fn wire(vehicle: autopilot::vehicle::VehicleHandle, sim_now: std::sync::Arc<dyn Fn() -> f64 + Send + Sync>) -> Result<(), mavlink_bridge::BridgeError> {
//! use mavlink_bridge::gcs::{GcsConfig, GcsServer};
//! let endpoints: Vec<String> = mavlink_bridge::link::DEFAULT_ENDPOINTS.iter().map(|s| s.to_string()).collect();
//! let config = GcsConfig { clock: Some(sim_now), ..GcsConfig::default() };
//! let server = GcsServer::spawn(&endpoints, vehicle, config).await?;
//! println!("ground stations on {:?}", server.local_addrs());
//! // ... the control loop calls vehicle.lock().observe(t, &obs) and
//! // vehicle.lock().reference_at(t) every tick; the server runs until dropped.
//! # Ok(()) }
//! ```

pub mod board;
pub mod codec;
pub mod fuzzing;
// Legacy messages (SET_MODE, MISSION_REQUEST, MISSION_ITEM, REQUEST_DATA_STREAM)
// are deprecated in the dialect but still sent by MAVProxy and pymavlink.
#[allow(deprecated)]
pub mod gcs;
pub mod link;
pub mod signing;

use thiserror::Error;

/// Errors of the bridge's set-up (run-time receive errors are counted, not returned).
#[derive(Debug, Error)]
pub enum BridgeError {
    /// An endpoint string did not parse.
    #[error("endpoint {endpoint:?}: {reason}")]
    Endpoint {
        /// The string given.
        endpoint: String,
        /// What is wrong, and the accepted forms.
        reason: String,
    },
    /// A ground-station endpoint reachable from the network, with no
    /// signing key: anyone who can send it a packet could command the vehicle.
    #[error(
        "endpoint {endpoint}: refusing an unsigned ground-station link on non-loopback address {addr} (anyone on the network could command the vehicle): set a MAVLink 2 signing key, or use a loopback address (127.0.0.1)"
    )]
    Unsigned {
        /// The endpoint.
        endpoint: String,
        /// The non-loopback address it binds or reaches.
        addr: String,
    },
    /// A serial ground-station link (not a pseudo-terminal) with no signing
    /// key: a telemetry radio is an over-the-air link.
    #[error(
        "endpoint {endpoint}: refusing an unsigned ground-station link on serial device {path} (a telemetry radio is an over-the-air link: any radio on its frequency and net id could command the vehicle): set a MAVLink 2 signing key (a pseudo-terminal, /dev/pts/N, needs none)"
    )]
    UnsignedSerial {
        /// The endpoint.
        endpoint: String,
        /// The device path.
        path: String,
    },
    /// A socket could not be opened.
    #[error("endpoint {endpoint}: {source}")]
    Io {
        /// The endpoint.
        endpoint: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}
