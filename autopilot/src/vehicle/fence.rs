//! Geofence geometry: inclusion and exclusion polygons and circles in the
//! local North-East frame, built from the FENCE mission type.
//!
//! Semantics as ArduPilot's polygon fences: the boat must be inside every
//! inclusion zone and outside every exclusion zone; a margin (FENCE_MARGIN)
//! shrinks inclusion zones and grows exclusion zones.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// One zone of the fence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Zone {
    /// A simple polygon, vertices [north, east] in metres, at least 3.
    Polygon {
        /// True: the boat must stay inside; false: it must stay outside.
        inclusion: bool,
        /// Vertices in order (either orientation).
        vertices_m: Vec<Vector2<f64>>,
    },
    /// A circle.
    Circle {
        /// True: the boat must stay inside; false: it must stay outside.
        inclusion: bool,
        /// Centre [north, east], m.
        center_m: Vector2<f64>,
        /// Radius, m (> 0).
        radius_m: f64,
    },
}

/// The whole fence.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Fence {
    /// Zones in upload order.
    pub zones: Vec<Zone>,
}

/// Signed distance from `p` to the boundary of `poly`: positive inside.
fn polygon_signed_distance(p: Vector2<f64>, poly: &[Vector2<f64>]) -> f64 {
    let n = poly.len();
    let mut inside = false;
    let mut dmin = f64::INFINITY;
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        // Ray casting along +east.
        if (a.x > p.x) != (b.x > p.x) {
            let e = a.y + (p.x - a.x) / (b.x - a.x) * (b.y - a.y);
            if p.y < e {
                inside = !inside;
            }
        }
        let ab = b - a;
        let l2 = ab.norm_squared();
        let s = if l2 > 0.0 {
            ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        dmin = dmin.min((p - (a + ab * s)).norm());
    }
    if inside { dmin } else { -dmin }
}

impl Zone {
    /// Signed distance to the allowed side's boundary, m: positive when the
    /// point is allowed (inside an inclusion, outside an exclusion).
    pub fn clearance_m(&self, p: Vector2<f64>) -> f64 {
        match self {
            Zone::Polygon {
                inclusion,
                vertices_m,
            } => {
                if vertices_m.len() < 3 {
                    return f64::INFINITY;
                }
                let d = polygon_signed_distance(p, vertices_m);
                if *inclusion { d } else { -d }
            }
            Zone::Circle {
                inclusion,
                center_m,
                radius_m,
            } => {
                let d = radius_m - (p - center_m).norm();
                if *inclusion { d } else { -d }
            }
        }
    }
}

impl Fence {
    /// True when there are no zones.
    pub fn is_empty(&self) -> bool {
        self.zones.is_empty()
    }

    /// Smallest clearance over all zones, m (`None` without zones). Below
    /// `margin_m` the fence is breached.
    pub fn clearance_m(&self, p: Vector2<f64>) -> Option<f64> {
        self.zones.iter().map(|z| z.clearance_m(p)).reduce(f64::min)
    }

    /// True when `p` is closer than `margin_m` to a boundary or on the wrong side.
    pub fn breached(&self, p: Vector2<f64>, margin_m: f64) -> bool {
        self.clearance_m(p).is_some_and(|c| c < margin_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(inclusion: bool, half: f64) -> Zone {
        Zone::Polygon {
            inclusion,
            vertices_m: vec![
                Vector2::new(-half, -half),
                Vector2::new(-half, half),
                Vector2::new(half, half),
                Vector2::new(half, -half),
            ],
        }
    }

    #[test]
    fn inside_inclusion_square_has_distance_to_nearest_edge() {
        let f = Fence {
            zones: vec![square(true, 10.0)],
        };
        let c = f.clearance_m(Vector2::new(7.0, 0.0)).unwrap();
        assert!((c - 3.0).abs() < 1e-12, "3 m to the north edge, got {c}");
        assert!(!f.breached(Vector2::new(7.0, 0.0), 2.0));
        assert!(f.breached(Vector2::new(7.0, 0.0), 4.0));
    }

    #[test]
    fn outside_inclusion_is_breach() {
        let f = Fence {
            zones: vec![square(true, 10.0)],
        };
        assert!(f.breached(Vector2::new(12.0, 0.0), 0.0));
        assert!((f.clearance_m(Vector2::new(12.0, 0.0)).unwrap() + 2.0).abs() < 1e-12);
    }

    #[test]
    fn inside_exclusion_is_breach() {
        let f = Fence {
            zones: vec![square(true, 50.0), square(false, 5.0)],
        };
        assert!(f.breached(Vector2::new(0.0, 0.0), 0.0));
        assert!(!f.breached(Vector2::new(20.0, 0.0), 1.0));
    }

    #[test]
    fn circle_zone_clearance() {
        let z = Zone::Circle {
            inclusion: true,
            center_m: Vector2::new(0.0, 0.0),
            radius_m: 10.0,
        };
        assert!((z.clearance_m(Vector2::new(0.0, 4.0)) - 6.0).abs() < 1e-12);
    }

    #[test]
    fn empty_fence_never_breached() {
        assert!(!Fence::default().breached(Vector2::new(1e6, 0.0), 100.0));
    }
}
