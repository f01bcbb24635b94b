//! Guidance: references p_d(t) with velocity, acceleration and jerk at any time.
//!
//! The IDA-PBC law (eq. 38) needs pd_dot and pd_ddot; the CG-offset
//! compensation of [`crate::control`] needs the jerk as well. Every reference
//! therefore gives all four analytically (or from a smooth spline).

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// The reference at one instant, local North-East frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RefSample {
    /// Desired position p_d [north, east], m.
    pub pos_m: Vector2<f64>,
    /// pd_dot, m/s.
    pub vel_m_s: Vector2<f64>,
    /// pd_ddot, m/s^2.
    pub acc_m_s2: Vector2<f64>,
    /// Third derivative, m/s^3 (zero where the reference does not define it).
    pub jerk_m_s3: Vector2<f64>,
}

/// A time-parametrised reference path.
pub trait Reference: Send + Sync + std::fmt::Debug {
    /// The reference at time `t_s` seconds after the reference started.
    /// Defined for every finite t; before 0 it holds the start, after the end
    /// (if any) it holds the end point at rest.
    fn sample(&self, t_s: f64) -> RefSample;

    /// Length in time of a finite reference (waypoints, samples), `None` for
    /// periodic ones.
    fn duration_s(&self) -> Option<f64>;
}
