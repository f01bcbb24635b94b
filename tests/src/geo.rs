//! Flat-earth geodesy for test geometry: offsets of a few hundred metres
//! about a home point, independent of the product's own `geo` module (the
//! test oracle must not share code with what it checks).

/// WGS-84 equatorial radius, m (the sphere the tangent-plane maps use).
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// A latitude/longitude in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LatLon {
    /// Latitude, degrees, -90..90.
    pub lat_deg: f64,
    /// Longitude, degrees, -180..180.
    pub lon_deg: f64,
}

impl LatLon {
    /// A point from degrees.
    pub const fn new(lat_deg: f64, lon_deg: f64) -> Self {
        Self { lat_deg, lon_deg }
    }

    /// A point from MAVLink's degE7 integers.
    pub fn from_e7(lat_e7: i32, lon_e7: i32) -> Self {
        Self::new(f64::from(lat_e7) * 1e-7, f64::from(lon_e7) * 1e-7)
    }

    /// MAVLink degE7 integers (rounded).
    pub fn to_e7(self) -> (i32, i32) {
        (
            (self.lat_deg * 1e7).round() as i32,
            (self.lon_deg * 1e7).round() as i32,
        )
    }

    /// The point `north_m`, `east_m` from this one (tangent plane, valid to
    /// well under 1 mm over a few hundred metres).
    pub fn offset(self, north_m: f64, east_m: f64) -> Self {
        let lat = self.lat_deg + (north_m / EARTH_RADIUS_M).to_degrees();
        let lon = self.lon_deg
            + (east_m / (EARTH_RADIUS_M * self.lat_deg.to_radians().cos())).to_degrees();
        Self::new(lat, lon)
    }

    /// [north, east] of `other` relative to this point, m.
    pub fn ne_to(self, other: LatLon) -> [f64; 2] {
        let n = (other.lat_deg - self.lat_deg).to_radians() * EARTH_RADIUS_M;
        let e = (other.lon_deg - self.lon_deg).to_radians()
            * EARTH_RADIUS_M
            * self.lat_deg.to_radians().cos();
        [n, e]
    }

    /// Horizontal distance to `other`, m.
    pub fn distance_m(self, other: LatLon) -> f64 {
        let [n, e] = self.ne_to(other);
        n.hypot(e)
    }
}

/// Distance from point `p` to the segment `a`-`b` in a plane, m, and the
/// signed cross-track (positive to the right of a->b, i.e. starboard when
/// travelling a->b with x north, y east).
pub fn cross_track_m(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let ap = [p[0] - a[0], p[1] - a[1]];
    if len2 <= f64::EPSILON {
        return (ap[0].hypot(ap[1]), 0.0);
    }
    let t = ((ap[0] * d[0] + ap[1] * d[1]) / len2).clamp(0.0, 1.0);
    let q = [a[0] + t * d[0], a[1] + t * d[1]];
    let dist = (p[0] - q[0]).hypot(p[1] - q[1]);
    // z of d x ap: with x north / y east, positive means p is to starboard.
    let cross = (d[0] * ap[1] - d[1] * ap[0]) / len2.sqrt();
    (dist, cross)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_and_ne_to_are_inverse_within_a_millimetre() {
        let home = LatLon::new(47.397742, 8.545594);
        let p = home.offset(120.0, -75.0);
        let [n, e] = home.ne_to(p);
        assert!((n - 120.0).abs() < 1e-3, "north {n}");
        assert!((e + 75.0).abs() < 1e-3, "east {e}");
    }

    #[test]
    fn cross_track_sign_is_positive_to_starboard() {
        // Heading north from the origin, a point to the east is to starboard.
        let (d, c) = cross_track_m([5.0, 2.0], [0.0, 0.0], [10.0, 0.0]);
        assert!((d - 2.0).abs() < 1e-12);
        assert!((c - 2.0).abs() < 1e-12);
    }

    #[test]
    fn cross_track_past_the_segment_end_is_the_distance_to_the_end() {
        let (d, _) = cross_track_m([13.0, 4.0], [0.0, 0.0], [10.0, 0.0]);
        assert!((d - 5.0).abs() < 1e-12);
    }
}
