//! Pure control core of the USV autopilot.
//!
//! Everything here is a deterministic function of its inputs: no sockets, no
//! threads, no clock. Each stage takes the time step as an argument, so the
//! same code runs at 5 Hz on the boat, at 1000x in batch simulation, and in
//! unit tests. Modules follow the cascade of one control tick:
//!
//! `nav` (state estimate) -> `observer` (disturbance estimate) ->
//! `guidance` (reference p_d, pd_dot, pd_ddot at t) -> `control` (IDA-PBC or
//! the LOS+PID baseline) -> `allocation` (forces to the two thrusters).
//!
//! `vehicle` holds modes, arming, failsafes, parameters and the mission
//! store; the ground-station and REST front ends only talk to it.
//!
//! Frames: local North-East-Down tangent plane (x north, y east, heading psi
//! from north, clockwise positive); body frame u forward, v starboard, r yaw
//! rate (positive turning to starboard). Units are SI throughout.

pub mod allocation;
pub mod control;
pub mod geo;
pub mod guidance;
pub mod ident;
pub mod model;
pub mod nav;
pub mod observer;
pub mod param_text;
pub mod params;
pub mod pipeline;
pub mod state;
pub mod vehicle;

pub use state::VesselState;
