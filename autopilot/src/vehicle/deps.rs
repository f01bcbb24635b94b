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

/// Constant velocity from a point (a GUIDED velocity target); with
/// `decel_m_s2`, slowing down along the same line to rest instead.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityRef {
    /// Start [north, east], m.
    pub p0_m: Vector2<f64>,
    /// Velocity at t = 0, m/s.
    pub v_m_s: Vector2<f64>,
    /// Deceleration to rest, m/s² (`None`: keep the velocity).
    pub decel_m_s2: Option<f64>,
}

impl Reference for VelocityRef {
    fn sample(&self, t_s: f64) -> RefSample {
        let t = t_s.max(0.0);
        match self.decel_m_s2.filter(|a| *a > 0.0) {
            None => RefSample {
                pos_m: self.p0_m + self.v_m_s * t,
                vel_m_s: self.v_m_s,
                ..Default::default()
            },
            Some(a) => {
                let speed = self.v_m_s.norm();
                if speed < 1e-9 {
                    return RefSample {
                        pos_m: self.p0_m,
                        ..Default::default()
                    };
                }
                let dir = self.v_m_s / speed;
                let stop = speed / a;
                if t >= stop {
                    RefSample {
                        pos_m: self.p0_m + dir * (speed * speed / (2.0 * a)),
                        ..Default::default()
                    }
                } else {
                    RefSample {
                        pos_m: self.p0_m + self.v_m_s * t - dir * (0.5 * a * t * t),
                        vel_m_s: self.v_m_s - dir * (a * t),
                        acc_m_s2: -dir * a,
                        ..Default::default()
                    }
                }
            }
        }
    }
    fn duration_s(&self) -> Option<f64> {
        self.decel_m_s2
            .filter(|a| *a > 0.0)
            .map(|a| self.v_m_s.norm() / a)
    }
}
