//! The few things the vehicle takes from its sibling modules (parameters,
//! geodesy, guidance), gathered in one place.

use nalgebra::Vector2;

use crate::guidance::{RefSample, Reference};

pub use crate::geo::GeoPoint;

/// Local [north, east] of `p` in the plane of `origin`, m; `None` when a
/// coordinate is out of range (see [`crate::geo::to_local`]).
pub fn to_ne(origin: &GeoPoint, p: &GeoPoint) -> Option<Vector2<f64>> {
    crate::geo::to_local(origin, p)
        .ok()
        .map(|(n, e)| Vector2::new(n, e))
}

/// The geodetic point at local `ne_m` in the plane of `origin`; `None` when
/// not finite or beyond 100 km.
pub fn from_ne(origin: &GeoPoint, ne_m: Vector2<f64>) -> Option<GeoPoint> {
    crate::geo::to_global(origin, ne_m.x, ne_m.y).ok()
}

/// A constant reference: station keeping at one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HoldPoint(pub Vector2<f64>);

impl Reference for HoldPoint {
    fn sample(&self, _t_s: f64) -> RefSample {
        RefSample {
            pos_m: self.0,
            ..Default::default()
        }
    }
    fn duration_s(&self) -> Option<f64> {
        Some(0.0)
    }
}

/// Largest distance between a rounded corner and its waypoint, m (the
/// guidance default; WP_RADIUS is the acceptance radius on top).
pub const CORNER_TOLERANCE_M: f64 = crate::guidance::waypoints::DEFAULT_CORNER_TOLERANCE_M;

/// Builds the smooth path a mission run, RTL or GUIDED follows: from `start`
/// through `points`, `speeds_m_s[i]` the cruise speed of the leg ending at
/// `points[i]`, accelerations within `accel_m_s2`; starts and ends at rest
/// (guidance's clothoid-cornered waypoint path). `None` when every point
/// coincides with the start (nothing to drive).
pub fn build_path(
    start: Vector2<f64>,
    points: &[Vector2<f64>],
    speeds_m_s: &[f64],
    accel_m_s2: f64,
) -> Option<Box<dyn Reference>> {
    let mut all = Vec::with_capacity(points.len() + 1);
    all.push(start);
    all.extend_from_slice(points);
    // guidance: speeds[i] is the leg leaving point i (last entry unused).
    let mut speeds: Vec<f64> = speeds_m_s.to_vec();
    speeds.push(speeds.last().copied().unwrap_or(1.0));
    crate::guidance::waypoints::build_waypoint_path(&all, &speeds, accel_m_s2, CORNER_TOLERANCE_M)
        .ok()
        .map(|r| Box::new(r) as Box<dyn Reference>)
}
