//! The "true" simulated world for `usv sim` and SITL.
//!
//! A rapier2d (f64) rigid body for the hull with Fossen 3-DOF hydrodynamics
//! (added mass, Coriolis, linear and quadratic damping), two thrusters with
//! limits and lag, current / wind / waves / a prescribed disturbance, GNSS and
//! IMU models, and shore obstacles as static colliders. Its parameters are
//! its own, deliberately separate from the controller's nominal model, so
//! that model mismatch can be tested. Deterministic for a given seed.
//!
//! ```
//! use physics::{BodyState, Plant, WorldConfig};
//! let mut plant = Plant::new(WorldConfig::default(), BodyState::default()).unwrap();
//! plant.step(50.0, 50.0, 0.2).unwrap(); // 40 internal steps of 5 ms
//! assert!(plant.truth().u_m_s > 0.0);
//! let readings = plant.drain_sensor_readings();
//! assert_eq!(readings.gnss.len(), 1); // 5 Hz: one fix at t = 0.2 s
//! ```
//!
//! Frames: local North-East (x north, y east), heading psi from north
//! clockwise, body u forward, v starboard, r to starboard. F1 = left (port),
//! F2 = right (starboard). SI units, f64.

#![deny(missing_docs)]

pub mod config;
pub mod environment;
pub mod error;
pub mod hull;
pub mod plant;
pub mod sensors;
pub mod shore;
pub mod thrusters;

pub use config::WorldConfig;
pub use environment::{CurrentConfig, EnvironmentConfig, PrescribedConfig, WaveConfig, WindConfig};
pub use error::PhysicsError;
pub use hull::HullParams;
pub use plant::{BodyState, ContactStats, Plant};
pub use sensors::{GnssConfig, GnssReading, ImuConfig, ImuReading, SensorConfig, SensorReadings};
pub use shore::{ShoreMap, ShorePolygon, ShorePolyline};
pub use thrusters::ThrusterParams;
