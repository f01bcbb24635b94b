//! [`TrajectorySpec`]: the serialisable description of a reference.
//!
//! The JSON shapes are the contract of `PUT /api/trajectory` (docs/architecture.md); the
//! same type is the `[reference]` table of scenario TOML files. Internally
//! tagged by `"kind"`:
//!
//! ```json
//! {"kind":"bow","amplitude_m":5,"period_s":40,"center":{"north":0,"east":5}}
//! {"kind":"circle","radius_m":10,"period_s":60,"center":{"north":0,"east":0},"direction":"cw","start_angle_deg":0}
//! {"kind":"lissajous","amplitude_north_m":5,"amplitude_east_m":5,"period_north_s":40,"period_east_s":20}
//! {"kind":"line","from":{"north":0,"east":0},"to":{"north":20,"east":0},"speed_m_s":1.0}
//! {"kind":"waypoints","speed_m_s":1.0,"points":[{"north":0,"east":0},{"lat":59.1,"lon":10.2}]}
//! {"kind":"samples","samples":[{"t":0,"north":0,"east":0},{"t":1,"north":0.5,"east":0}]}
//! ```
//!
//! Every kind also takes `"allow_infeasible": true`: build it even when it
//! asks more speed or acceleration than the vessel's [`Limits`] (the paper
//! scenario's full-speed bow needs this); the excess is still reported in
//! [`Built::infeasible`]. Unknown fields are refused.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::parametric::{Bow, Circle, Lissajous};
use super::path::PathReference;
use super::spline::SampledReference;
use super::waypoints::{DEFAULT_CORNER_TOLERANCE_M, build_waypoint_path};
use super::{GuidanceError, Limits, PeakDemand, Reference, check_positive, check_range};
use crate::geo::{GeoPoint, to_local};

/// Largest number of rows in a `samples` reference.
pub const MAX_SAMPLES: usize = 100_000;
/// Largest number of points in a `waypoints` reference.
pub const MAX_WAYPOINTS: usize = 10_000;
/// Largest |coordinate| of a local point, m (100 km).
const MAX_COORD_M: f64 = 100_000.0;
/// Largest period, s (about 11.6 days).
const MAX_PERIOD_S: f64 = 1e6;
/// Largest speed or acceleration a spec may state at all, m/s or m/s^2
/// (beyond any surface vessel; `allow_infeasible` does not lift it).
const MAX_RATE: f64 = 100.0;
/// Smallest distance between a line's ends, m.
const MIN_LINE_LENGTH_M: f64 = 0.01;

fn is_false(b: &bool) -> bool {
    !*b
}

/// A point in the local North-East frame, m.
// Named LocalPoint in the OpenAPI document: the web API has a `NePoint` of its own.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema), schema(as = LocalPoint))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NePoint {
    /// North, m. Range [-100000, 100000].
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub north: f64,
    /// East, m. Range [-100000, 100000].
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub east: f64,
}

impl NePoint {
    /// As a [north, east] vector.
    pub fn vector(&self) -> Vector2<f64> {
        Vector2::new(self.north, self.east)
    }

    fn check(&self, field: &str) -> Result<Vector2<f64>, GuidanceError> {
        check_coord(&format!("{field}.north"), self.north)?;
        check_coord(&format!("{field}.east"), self.east)?;
        Ok(self.vector())
    }
}

fn check_coord(field: &str, v: f64) -> Result<(), GuidanceError> {
    check_range(
        field,
        v,
        -MAX_COORD_M,
        MAX_COORD_M,
        "within 100 km of the origin",
    )
}

/// A WGS-84 point given as latitude and longitude, deg.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatLon {
    /// Latitude, deg. Range [-89, 89].
    #[cfg_attr(feature = "utoipa", schema(minimum = -89.0, maximum = 89.0))]
    pub lat: f64,
    /// Longitude, deg. Range [-180, 180].
    #[cfg_attr(feature = "utoipa", schema(minimum = -180.0, maximum = 180.0))]
    pub lon: f64,
}

impl LatLon {
    fn resolve(&self, field: &str, home: Option<GeoPoint>) -> Result<Vector2<f64>, GuidanceError> {
        check_range(
            &format!("{field}.lat"),
            self.lat,
            -89.0,
            89.0,
            "in [-89, 89] deg",
        )?;
        check_range(
            &format!("{field}.lon"),
            self.lon,
            -180.0,
            180.0,
            "in [-180, 180] deg",
        )?;
        let home = home.ok_or_else(|| GuidanceError::NoHome {
            field: field.into(),
        })?;
        let (n, e) =
            to_local(&home, &GeoPoint::new(self.lat, self.lon, home.alt_m)).map_err(|source| {
                GuidanceError::Geo {
                    field: field.into(),
                    source,
                }
            })?;
        let p = NePoint { north: n, east: e };
        p.check(field)
    }
}

/// A point either local (`{"north":..,"east":..}`, m) or geodetic
/// (`{"lat":..,"lon":..}`, deg, converted around the home position).
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Point {
    /// Local North-East metres.
    Local(NePoint),
    /// Latitude/longitude in degrees.
    Geo(LatLon),
}

impl Point {
    /// Local position [north, east], m; lat/lon needs `home`.
    pub fn resolve(
        &self,
        field: &str,
        home: Option<GeoPoint>,
    ) -> Result<Vector2<f64>, GuidanceError> {
        match self {
            Self::Local(p) => p.check(field),
            Self::Geo(g) => g.resolve(field, home),
        }
    }
}

/// Direction of travel on a circle, seen from above with north up.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Clockwise: the bearing from the centre grows (north, then east).
    #[default]
    Cw,
    /// Counter-clockwise.
    Ccw,
}

/// `kind = "bow"`: the paper's eq. 48 generalised,
/// north = c_n + A sin(2 pi t / T), east = c_e - A sin(4 pi t / T).
/// The paper: A = 5, T = 20, centre (0, 5).
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BowSpec {
    /// A, m. Range (0, 100000].
    #[cfg_attr(
        feature = "utoipa",
        schema(exclusive_minimum = 0.0, maximum = 100000.0)
    )]
    pub amplitude_m: f64,
    /// T, s. Range (0, 1e6].
    #[cfg_attr(
        feature = "utoipa",
        schema(exclusive_minimum = 0.0, maximum = 1000000.0)
    )]
    pub period_s: f64,
    /// Centre, m (default the origin).
    #[serde(default)]
    pub center: NePoint,
    /// Build even if it exceeds the vessel's limits.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_infeasible: bool,
}

/// `kind = "circle"`: constant speed around `center`. Give exactly one of
/// `period_s` and `speed_m_s`.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircleSpec {
    /// Radius, m. Range (0, 100000].
    #[cfg_attr(
        feature = "utoipa",
        schema(exclusive_minimum = 0.0, maximum = 100000.0)
    )]
    pub radius_m: f64,
    /// Time for one lap, s. Range (0, 1e6].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(
        feature = "utoipa",
        schema(exclusive_minimum = 0.0, maximum = 1000000.0)
    )]
    pub period_s: Option<f64>,
    /// Speed along the circle, m/s. Range (0, 100].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 100.0))]
    pub speed_m_s: Option<f64>,
    /// Centre, m (default the origin).
    #[serde(default)]
    pub center: NePoint,
    /// `"cw"` (default) or `"ccw"`.
    #[serde(default)]
    pub direction: Direction,
    /// Bearing of the start point from the centre, deg clockwise from north
    /// (default 0: start due north of the centre). Range [-360, 360].
    #[serde(default)]
    #[cfg_attr(feature = "utoipa", schema(minimum = -360.0, maximum = 360.0))]
    pub start_angle_deg: f64,
    /// Build even if it exceeds the vessel's limits.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_infeasible: bool,
}

/// `kind = "lissajous"`: north = c_n + A_n sin(2 pi t / T_n + phi_n),
/// east = c_e + A_e sin(2 pi t / T_e + phi_e).
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LissajousSpec {
    /// A_n, m (sign flips the axis). Range [-100000, 100000].
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub amplitude_north_m: f64,
    /// A_e, m. Range [-100000, 100000].
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub amplitude_east_m: f64,
    /// T_n, s. Range (0, 1e6].
    #[cfg_attr(
        feature = "utoipa",
        schema(exclusive_minimum = 0.0, maximum = 1000000.0)
    )]
    pub period_north_s: f64,
    /// T_e, s. Range (0, 1e6].
    #[cfg_attr(
        feature = "utoipa",
        schema(exclusive_minimum = 0.0, maximum = 1000000.0)
    )]
    pub period_east_s: f64,
    /// phi_n, rad (default 0). Range [-100, 100].
    #[serde(default)]
    #[cfg_attr(feature = "utoipa", schema(minimum = -100.0, maximum = 100.0))]
    pub phase_north_rad: f64,
    /// phi_e, rad (default 0). Range [-100, 100].
    #[serde(default)]
    #[cfg_attr(feature = "utoipa", schema(minimum = -100.0, maximum = 100.0))]
    pub phase_east_rad: f64,
    /// Centre, m (default the origin).
    #[serde(default)]
    pub center: NePoint,
    /// Build even if it exceeds the vessel's limits.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_infeasible: bool,
}

/// `kind = "line"`: `from` to `to` at `speed_m_s`, starting and ending at
/// rest with jerk-continuous ramps.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineSpec {
    /// Start point (local or lat/lon).
    pub from: Point,
    /// End point (local or lat/lon), at least 0.01 m from `from`.
    pub to: Point,
    /// Cruise speed, m/s. Range (0, 100]; must not exceed the vessel limit.
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 100.0))]
    pub speed_m_s: f64,
    /// Peak acceleration of the ramps, m/s^2 (default: the vessel limit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 100.0))]
    pub accel_m_s2: Option<f64>,
    /// Build even if it exceeds the vessel's limits.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_infeasible: bool,
}

/// A local waypoint, m, with an optional new cruise speed from here on.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalWaypoint {
    /// North, m.
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub north: f64,
    /// East, m.
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub east: f64,
    /// Cruise speed from this point on, m/s (like MAV_CMD_DO_CHANGE_SPEED).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 100.0))]
    pub speed_m_s: Option<f64>,
}

/// A lat/lon waypoint, deg, with an optional new cruise speed from here on.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoWaypoint {
    /// Latitude, deg.
    #[cfg_attr(feature = "utoipa", schema(minimum = -89.0, maximum = 89.0))]
    pub lat: f64,
    /// Longitude, deg.
    #[cfg_attr(feature = "utoipa", schema(minimum = -180.0, maximum = 180.0))]
    pub lon: f64,
    /// Cruise speed from this point on, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 100.0))]
    pub speed_m_s: Option<f64>,
}

/// One entry of `points`: `{"north","east"}` or `{"lat","lon"}`, each with an
/// optional `speed_m_s`.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum WaypointPoint {
    /// Local North-East metres.
    Local(LocalWaypoint),
    /// Latitude/longitude in degrees.
    Geo(GeoWaypoint),
}

impl WaypointPoint {
    /// A local waypoint at (north_m, east_m).
    pub fn local(north_m: f64, east_m: f64) -> Self {
        Self::Local(LocalWaypoint {
            north: north_m,
            east: east_m,
            speed_m_s: None,
        })
    }

    /// A geodetic waypoint at (lat_deg, lon_deg).
    pub fn geo(lat_deg: f64, lon_deg: f64) -> Self {
        Self::Geo(GeoWaypoint {
            lat: lat_deg,
            lon: lon_deg,
            speed_m_s: None,
        })
    }

    /// The same point with a new cruise speed (m/s) from here on.
    pub fn with_speed(self, speed_m_s: f64) -> Self {
        match self {
            Self::Local(p) => Self::Local(LocalWaypoint {
                speed_m_s: Some(speed_m_s),
                ..p
            }),
            Self::Geo(p) => Self::Geo(GeoWaypoint {
                speed_m_s: Some(speed_m_s),
                ..p
            }),
        }
    }

    /// The speed change at this point, if any.
    pub fn speed_m_s(&self) -> Option<f64> {
        match self {
            Self::Local(p) => p.speed_m_s,
            Self::Geo(p) => p.speed_m_s,
        }
    }

    fn point(&self) -> Point {
        match self {
            Self::Local(p) => Point::Local(NePoint {
                north: p.north,
                east: p.east,
            }),
            Self::Geo(p) => Point::Geo(LatLon {
                lat: p.lat,
                lon: p.lon,
            }),
        }
    }
}

/// `kind = "waypoints"`: a smooth path through `points` at `speed_m_s`,
/// corners rounded by clothoid pairs (within `corner_tolerance_m` of each
/// point), starting and ending at rest, within the speed and acceleration
/// limits (see [`super::waypoints`]).
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaypointsSpec {
    /// Cruise speed, m/s. Range (0, 100]; must not exceed the vessel limit.
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 100.0))]
    pub speed_m_s: f64,
    /// At least 2 points (at most 10000); consecutive duplicates (closer than
    /// 1 cm) are merged.
    #[cfg_attr(feature = "utoipa", schema(min_items = 2, max_items = 10000))]
    pub points: Vec<WaypointPoint>,
    /// Acceleration limit (tangential and centripetal), m/s^2 (default: the
    /// vessel limit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 100.0))]
    pub accel_m_s2: Option<f64>,
    /// Largest distance by which a rounded corner may miss its waypoint, m
    /// (default 1.0). Range (0, 1000].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "utoipa", schema(exclusive_minimum = 0.0, maximum = 1000.0))]
    pub corner_tolerance_m: Option<f64>,
    /// Build even if `speed_m_s` or `accel_m_s2` exceed the vessel's limits.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_infeasible: bool,
}

/// One row of a `samples` reference.
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleRow {
    /// Time, s; strictly increasing. The reference starts at the first row's
    /// time (times are shifted so that row 0 is reference time 0).
    #[cfg_attr(feature = "utoipa", schema(minimum = -10000000.0, maximum = 10000000.0))]
    pub t: f64,
    /// North, m.
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub north: f64,
    /// East, m.
    #[cfg_attr(feature = "utoipa", schema(minimum = -100000.0, maximum = 100000.0))]
    pub east: f64,
}

/// `kind = "samples"`: (t, north, east) rows interpolated by a C2 cubic
/// spline (see [`super::spline`]).
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplesSpec {
    /// 1 to 100000 rows.
    #[cfg_attr(feature = "utoipa", schema(min_items = 1, max_items = 100000))]
    pub samples: Vec<SampleRow>,
    /// Build even if the interpolant exceeds the vessel's limits.
    #[serde(default, skip_serializing_if = "is_false")]
    pub allow_infeasible: bool,
}

/// A reference as uploaded over HTTP or written in a scenario file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TrajectorySpec {
    /// The paper's bow (eq. 48).
    Bow(BowSpec),
    /// A circle.
    Circle(CircleSpec),
    /// A Lissajous curve.
    Lissajous(LissajousSpec),
    /// A straight line.
    Line(LineSpec),
    /// A smooth path through waypoints.
    Waypoints(WaypointsSpec),
    /// Interpolated (t, north, east) samples.
    Samples(SamplesSpec),
}

/// The OpenAPI schema of [`TrajectorySpec`] (feature `utoipa`): a `oneOf`
/// of one object per kind, each the derived schema of its spec struct with
/// the `kind` tag added. Deriving on the enum itself would give
/// `allOf[spec, {kind}]`, which the specs' `additionalProperties: false`
/// (serde's `deny_unknown_fields`) would make unsatisfiable.
#[cfg(feature = "utoipa")]
mod schema {
    use utoipa::openapi::schema::{Object, OneOf, Schema, Type};
    use utoipa::openapi::{RefOr, SchemaFormat};
    use utoipa::{PartialSchema, ToSchema};

    use super::*;

    /// `schema` of a spec struct with the required member `kind` = `tag`.
    fn tagged(tag: &str, schema: RefOr<Schema>) -> RefOr<Schema> {
        let RefOr::T(Schema::Object(mut obj)) = schema else {
            return schema;
        };
        let mut kind = Object::with_type(Type::String);
        kind.enum_values = Some(vec![tag.into()]);
        kind.description = Some(format!("`{tag}`"));
        kind.format = None::<SchemaFormat>;
        // `kind` first, as clients write it.
        let mut props = std::mem::take(&mut obj.properties);
        obj.properties
            .insert("kind".into(), RefOr::T(Schema::Object(kind)));
        obj.properties.append(&mut props);
        obj.required.insert(0, "kind".into());
        RefOr::T(Schema::Object(obj))
    }

    impl PartialSchema for TrajectorySpec {
        fn schema() -> RefOr<Schema> {
            let mut one = OneOf::new();
            one.items = vec![
                tagged("bow", BowSpec::schema()),
                tagged("circle", CircleSpec::schema()),
                tagged("lissajous", LissajousSpec::schema()),
                tagged("line", LineSpec::schema()),
                tagged("waypoints", WaypointsSpec::schema()),
                tagged("samples", SamplesSpec::schema()),
            ];
            one.description = Some(
                "A reference to track, tagged by `kind`. Every kind takes `allow_infeasible` \
                 (build it even beyond the vessel's speed and acceleration limits). Unknown \
                 members are refused. Beyond these ranges the vehicle refuses (422) what \
                 exceeds its speed or acceleration limits (unless `allow_infeasible`), \
                 lat/lon farther than 100 km from home, a line shorter than 0.01 m, sample \
                 times that do not increase, and a circle with both or neither of \
                 `period_s` and `speed_m_s`."
                    .into(),
            );
            RefOr::T(Schema::OneOf(one))
        }
    }

    impl ToSchema for TrajectorySpec {
        fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
            // The kinds are inlined above; what they refer to is listed.
            BowSpec::schemas(schemas);
            CircleSpec::schemas(schemas);
            LissajousSpec::schemas(schemas);
            LineSpec::schemas(schemas);
            WaypointsSpec::schemas(schemas);
            SamplesSpec::schemas(schemas);
        }
    }
}

/// A built reference with its peak demand.
#[derive(Debug)]
pub struct Built {
    /// The reference.
    pub reference: Box<dyn Reference>,
    /// Largest speed and acceleration it asks.
    pub peak: PeakDemand,
    /// The limit it breaks, when built with `allow_infeasible`.
    pub infeasible: Option<GuidanceError>,
}

impl TrajectorySpec {
    /// The `kind` tag: `bow`, `circle`, `lissajous`, `line`, `waypoints`, `samples`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Bow(_) => "bow",
            Self::Circle(_) => "circle",
            Self::Lissajous(_) => "lissajous",
            Self::Line(_) => "line",
            Self::Waypoints(_) => "waypoints",
            Self::Samples(_) => "samples",
        }
    }

    /// Whether the spec asks to be built beyond the vessel's limits.
    pub fn allow_infeasible(&self) -> bool {
        match self {
            Self::Bow(s) => s.allow_infeasible,
            Self::Circle(s) => s.allow_infeasible,
            Self::Lissajous(s) => s.allow_infeasible,
            Self::Line(s) => s.allow_infeasible,
            Self::Waypoints(s) => s.allow_infeasible,
            Self::Samples(s) => s.allow_infeasible,
        }
    }

    /// Builds the reference, refusing one that exceeds `limits` unless the
    /// spec says `allow_infeasible`. `home` converts lat/lon points.
    pub fn build(
        &self,
        limits: &Limits,
        home: Option<GeoPoint>,
    ) -> Result<Box<dyn Reference>, GuidanceError> {
        self.build_report(limits, home).map(|b| b.reference)
    }

    /// Like [`Self::build`], and also returns the peak demand and, for an
    /// `allow_infeasible` spec, the limit it breaks.
    pub fn build_report(
        &self,
        limits: &Limits,
        home: Option<GeoPoint>,
    ) -> Result<Built, GuidanceError> {
        limits.validate()?;
        let allow = self.allow_infeasible();
        // Stated rates above the limit: checked before building (clear
        // message naming the field), collected rather than returned when
        // allowed.
        let mut infeasible: Option<GuidanceError> = None;
        let mut flag = |e: GuidanceError| -> Result<(), GuidanceError> {
            if allow {
                infeasible.get_or_insert(e);
                Ok(())
            } else {
                Err(e)
            }
        };
        let (reference, what): (Box<dyn Reference>, &str) = match self {
            Self::Bow(s) => {
                check_positive(
                    "amplitude_m",
                    s.amplitude_m,
                    MAX_COORD_M,
                    "in (0, 100000] m",
                )?;
                check_positive("period_s", s.period_s, MAX_PERIOD_S, "in (0, 1e6] s")?;
                let c = s.center.check("center")?;
                (Box::new(Bow::new(s.amplitude_m, s.period_s, c)), "bow")
            }
            Self::Circle(s) => {
                check_positive("radius_m", s.radius_m, MAX_COORD_M, "in (0, 100000] m")?;
                let period = match (s.period_s, s.speed_m_s) {
                    (Some(p), None) => {
                        check_positive("period_s", p, MAX_PERIOD_S, "in (0, 1e6] s")?;
                        p
                    }
                    (None, Some(v)) => {
                        check_positive("speed_m_s", v, MAX_RATE, "in (0, 100] m/s")?;
                        std::f64::consts::TAU * s.radius_m / v
                    }
                    _ => {
                        return Err(GuidanceError::Conflict {
                            message: "circle: give exactly one of period_s and speed_m_s".into(),
                        });
                    }
                };
                check_positive(
                    "period_s",
                    period,
                    MAX_PERIOD_S,
                    "in (0, 1e6] s (from speed_m_s)",
                )?;
                check_range(
                    "start_angle_deg",
                    s.start_angle_deg,
                    -360.0,
                    360.0,
                    "in [-360, 360] deg",
                )?;
                let c = s.center.check("center")?;
                (
                    Box::new(Circle::new(
                        c,
                        s.radius_m,
                        period,
                        s.direction == Direction::Cw,
                        s.start_angle_deg.to_radians(),
                    )),
                    "circle",
                )
            }
            Self::Lissajous(s) => {
                let ex = "in [-100000, 100000] m";
                check_range(
                    "amplitude_north_m",
                    s.amplitude_north_m,
                    -MAX_COORD_M,
                    MAX_COORD_M,
                    ex,
                )?;
                check_range(
                    "amplitude_east_m",
                    s.amplitude_east_m,
                    -MAX_COORD_M,
                    MAX_COORD_M,
                    ex,
                )?;
                check_positive(
                    "period_north_s",
                    s.period_north_s,
                    MAX_PERIOD_S,
                    "in (0, 1e6] s",
                )?;
                check_positive(
                    "period_east_s",
                    s.period_east_s,
                    MAX_PERIOD_S,
                    "in (0, 1e6] s",
                )?;
                check_range(
                    "phase_north_rad",
                    s.phase_north_rad,
                    -100.0,
                    100.0,
                    "in [-100, 100] rad",
                )?;
                check_range(
                    "phase_east_rad",
                    s.phase_east_rad,
                    -100.0,
                    100.0,
                    "in [-100, 100] rad",
                )?;
                let c = s.center.check("center")?;
                (
                    Box::new(Lissajous::new(
                        c,
                        Vector2::new(s.amplitude_north_m, s.amplitude_east_m),
                        Vector2::new(s.period_north_s, s.period_east_s),
                        Vector2::new(s.phase_north_rad, s.phase_east_rad),
                    )),
                    "lissajous",
                )
            }
            Self::Line(s) => {
                let from = s.from.resolve("from", home)?;
                let to = s.to.resolve("to", home)?;
                let d = (to - from).norm();
                if d < MIN_LINE_LENGTH_M {
                    return Err(GuidanceError::PointsTooClose {
                        field: "to".into(),
                        other: "from".into(),
                        distance_m: d,
                        min_m: MIN_LINE_LENGTH_M,
                    });
                }
                let (v, a) =
                    check_rates(s.speed_m_s, "speed_m_s", s.accel_m_s2, limits, &mut flag)?;
                (Box::new(PathReference::line(from, to, v, a)), "line")
            }
            Self::Waypoints(s) => {
                let n = s.points.len();
                if n < 2 {
                    return Err(GuidanceError::TooFew {
                        field: "points".into(),
                        count: n,
                        min: 2,
                    });
                }
                if n > MAX_WAYPOINTS {
                    return Err(GuidanceError::TooMany {
                        field: "points".into(),
                        count: n,
                        max: MAX_WAYPOINTS,
                    });
                }
                let (v, a) =
                    check_rates(s.speed_m_s, "speed_m_s", s.accel_m_s2, limits, &mut flag)?;
                let tol = s.corner_tolerance_m.unwrap_or(DEFAULT_CORNER_TOLERANCE_M);
                check_positive("corner_tolerance_m", tol, 1000.0, "in (0, 1000] m")?;
                let mut pts = Vec::with_capacity(n);
                let mut speeds = Vec::with_capacity(n);
                let mut speed = v;
                for (i, wp) in s.points.iter().enumerate() {
                    pts.push(wp.point().resolve(&format!("points[{i}]"), home)?);
                    if let Some(sp) = wp.speed_m_s() {
                        let field = format!("points[{i}].speed_m_s");
                        check_positive(&field, sp, MAX_RATE, "in (0, 100] m/s")?;
                        if sp > limits.max_speed_m_s {
                            flag(GuidanceError::SpeedAboveLimit {
                                at: field,
                                speed_m_s: sp,
                                limit_m_s: limits.max_speed_m_s,
                            })?;
                        }
                        speed = sp;
                    }
                    speeds.push(speed);
                }
                (
                    Box::new(build_waypoint_path(&pts, &speeds, a, tol)?),
                    "waypoints",
                )
            }
            Self::Samples(s) => {
                let r = SampledReference::from_rows(&s.samples)?;
                if let Err(e) = r.check_limits(limits) {
                    flag(e)?;
                }
                (Box::new(r), "samples")
            }
        };
        let span = reference.preview_span_s();
        let n = ((span * 100.0) as usize).clamp(4001, 400_001);
        let peak = PeakDemand::scan(reference.as_ref(), 0.0, span, n);
        if !matches!(self, Self::Samples(_)) {
            // Samples were checked row by row above, with a better message.
            if let Err(e) = peak.check(what, limits) {
                flag(e)?;
            }
        }
        Ok(Built {
            reference,
            peak,
            infeasible,
        })
    }

    /// Parses CSV with the header `t,north,east` (columns in that order,
    /// surrounding whitespace ignored, blank lines and lines starting with
    /// `#` skipped, `\n` or `\r\n` line ends) into a `samples` spec. Values
    /// are checked later by [`Self::build`], which names `samples[i]` (row i
    /// is the i-th data line).
    pub fn from_csv(text: &str) -> Result<Self, GuidanceError> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut rows = Vec::new();
        let mut header_seen = false;
        for (k, raw) in text.lines().enumerate() {
            let line = k + 1;
            let l = raw.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            let cols: Vec<&str> = l.split(',').map(|c| c.trim().trim_matches('"')).collect();
            if !header_seen {
                if cols != ["t", "north", "east"] {
                    return Err(GuidanceError::Csv {
                        line,
                        message: format!("expected the header `t,north,east`, found `{l}`"),
                    });
                }
                header_seen = true;
                continue;
            }
            if cols.len() != 3 {
                return Err(GuidanceError::Csv {
                    line,
                    message: format!("expected 3 columns t,north,east, found {}", cols.len()),
                });
            }
            if rows.len() == MAX_SAMPLES {
                return Err(GuidanceError::TooMany {
                    field: "samples".into(),
                    count: MAX_SAMPLES + 1,
                    max: MAX_SAMPLES,
                });
            }
            let mut v = [0.0; 3];
            for (j, name) in ["t", "north", "east"].iter().enumerate() {
                v[j] = cols[j].parse::<f64>().map_err(|_| GuidanceError::Csv {
                    line,
                    message: format!("column {name}: `{}` is not a number", cols[j]),
                })?;
            }
            rows.push(SampleRow {
                t: v[0],
                north: v[1],
                east: v[2],
            });
        }
        if !header_seen {
            return Err(GuidanceError::Csv {
                line: 1,
                message: "empty document: expected the header `t,north,east`".into(),
            });
        }
        Ok(Self::Samples(SamplesSpec {
            samples: rows,
            allow_infeasible: false,
        }))
    }

    /// The spec as CSV (`samples` only, `None` for other kinds), the inverse
    /// of [`Self::from_csv`].
    pub fn to_csv(&self) -> Option<String> {
        let Self::Samples(s) = self else { return None };
        let mut out = String::from("t,north,east\n");
        for r in &s.samples {
            out.push_str(&format!("{},{},{}\n", r.t, r.north, r.east));
        }
        Some(out)
    }
}

/// Checks a stated cruise speed and optional acceleration against the
/// limits; returns (speed, accel) to build with.
fn check_rates(
    speed_m_s: f64,
    speed_field: &str,
    accel_m_s2: Option<f64>,
    limits: &Limits,
    flag: &mut impl FnMut(GuidanceError) -> Result<(), GuidanceError>,
) -> Result<(f64, f64), GuidanceError> {
    check_positive(speed_field, speed_m_s, MAX_RATE, "in (0, 100] m/s")?;
    if speed_m_s > limits.max_speed_m_s {
        flag(GuidanceError::SpeedAboveLimit {
            at: speed_field.into(),
            speed_m_s,
            limit_m_s: limits.max_speed_m_s,
        })?;
    }
    let accel = match accel_m_s2 {
        Some(a) => {
            check_positive("accel_m_s2", a, MAX_RATE, "in (0, 100] m/s^2")?;
            if a > limits.max_accel_m_s2 {
                flag(GuidanceError::AccelAboveLimit {
                    at: "accel_m_s2".into(),
                    accel_m_s2: a,
                    limit_m_s2: limits.max_accel_m_s2,
                })?;
            }
            a
        }
        None => limits.max_accel_m_s2,
    };
    Ok((speed_m_s, accel))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            max_speed_m_s: 2.5,
            max_accel_m_s2: 1.0,
        }
    }

    fn json(s: &str) -> TrajectorySpec {
        serde_json::from_str(s).unwrap_or_else(|e| panic!("{s}: {e}"))
    }

    /// The contract's shapes (`PUT /api/trajectory`), one per kind, plus the optional fields.
    const SHAPES: [&str; 8] = [
        r#"{"kind":"bow","amplitude_m":5,"period_s":40,"center":{"north":0,"east":5}}"#,
        r#"{"kind":"circle","radius_m":10,"period_s":60,"center":{"north":1,"east":2},"direction":"ccw","start_angle_deg":90}"#,
        r#"{"kind":"circle","radius_m":10,"speed_m_s":1.2}"#,
        r#"{"kind":"lissajous","amplitude_north_m":5,"amplitude_east_m":4,"period_north_s":40,"period_east_s":20,"phase_east_rad":0.5,"center":{"north":0,"east":0}}"#,
        r#"{"kind":"line","from":{"north":0,"east":0},"to":{"north":20,"east":5},"speed_m_s":1.0,"accel_m_s2":0.3}"#,
        r#"{"kind":"waypoints","speed_m_s":1.0,"points":[{"north":0,"east":0},{"north":20,"east":0,"speed_m_s":0.5},{"north":20,"east":20}]}"#,
        r#"{"kind":"waypoints","speed_m_s":1.0,"points":[{"lat":59.0,"lon":10.0},{"lat":59.0002,"lon":10.0}],"corner_tolerance_m":0.5}"#,
        r#"{"kind":"samples","samples":[{"t":0,"north":0,"east":0},{"t":1,"north":0.5,"east":0},{"t":2,"north":1.0,"east":0.2}]}"#,
    ];

    fn home() -> GeoPoint {
        GeoPoint::new(59.0, 10.0, 0.0)
    }

    #[test]
    fn every_issue_4_shape_parses_and_builds() {
        for s in SHAPES {
            let spec = json(s);
            let r = spec.build(&limits(), Some(home()));
            assert!(r.is_ok(), "{s}: {r:?}");
        }
        let TrajectorySpec::Bow(b) = json(SHAPES[0]) else {
            panic!()
        };
        assert_eq!((b.amplitude_m, b.period_s, b.center.east), (5.0, 40.0, 5.0));
    }

    #[test]
    fn every_shape_round_trips_through_json() {
        for s in SHAPES {
            let spec = json(s);
            let back: TrajectorySpec =
                serde_json::from_str(&serde_json::to_string(&spec).unwrap()).unwrap();
            assert_eq!(spec, back, "{s}");
        }
    }

    #[test]
    fn every_shape_round_trips_through_toml() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct Scenario {
            reference: TrajectorySpec,
        }
        for s in SHAPES {
            let sc = Scenario { reference: json(s) };
            let text = toml::to_string(&sc).unwrap_or_else(|e| panic!("{s}: {e}"));
            let back: Scenario = toml::from_str(&text).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(sc, back, "{text}");
        }
    }

    #[test]
    fn scenario_toml_table_with_integers_parses() {
        #[derive(Deserialize)]
        struct Scenario {
            reference: TrajectorySpec,
        }
        let sc: Scenario = toml::from_str(
            "[reference]\nkind = \"bow\"\namplitude_m = 5\nperiod_s = 20\ncenter = { north = 0, east = 5 }\nallow_infeasible = true\n",
        )
        .unwrap();
        assert!(sc.reference.allow_infeasible());
        assert_eq!(sc.reference.kind(), "bow");
    }

    #[test]
    fn unknown_field_and_unknown_kind_are_refused() {
        let e = serde_json::from_str::<TrajectorySpec>(
            r#"{"kind":"bow","amplitude_m":5,"period_s":40,"speed":1}"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("speed"), "{e}");
        let e = serde_json::from_str::<TrajectorySpec>(r#"{"kind":"spiral"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("spiral"), "{e}");
        let bad_toml = "kind = \"circle\"\nradius_m = 3\nperiod_s = 9\nradius = 4\n";
        let e = toml::from_str::<TrajectorySpec>(bad_toml)
            .unwrap_err()
            .to_string();
        assert!(e.contains("radius"), "{e}");
    }

    #[test]
    fn paper_bow_is_infeasible_unless_allowed() {
        // Eq. 48: peak speed 5 pi / 10 sqrt(5) = 3.512 m/s at t = 0.
        let lim = Limits {
            max_speed_m_s: 3.0,
            max_accel_m_s2: 3.6,
        };
        let mut spec = BowSpec {
            amplitude_m: 5.0,
            period_s: 20.0,
            center: NePoint {
                north: 0.0,
                east: 5.0,
            },
            allow_infeasible: false,
        };
        let err = TrajectorySpec::Bow(spec.clone())
            .build(&lim, None)
            .unwrap_err();
        match &err {
            GuidanceError::SpeedAboveLimit {
                speed_m_s,
                limit_m_s,
                ..
            } => {
                assert!(
                    (speed_m_s - 3.5124).abs() < 1e-3 && *limit_m_s == 3.0,
                    "{err}"
                );
            }
            other => panic!("{other}"),
        }
        assert!(err.to_string().contains("bow at t = "), "{err}");
        spec.allow_infeasible = true;
        let built = TrajectorySpec::Bow(spec).build_report(&lim, None).unwrap();
        assert!(matches!(
            built.infeasible,
            Some(GuidanceError::SpeedAboveLimit { .. })
        ));
        assert!((built.peak.max_speed_m_s - 3.5124).abs() < 1e-3);
        // Half frequency (period 40 s) peaks at 1.756 m/s and is feasible.
        let half = json(SHAPES[0]).build_report(&lim, None).unwrap();
        assert!(half.infeasible.is_none() && (half.peak.max_speed_m_s - 1.7562).abs() < 1e-3);
    }

    #[test]
    fn circle_acceleration_above_limit_is_reported() {
        // v^2 / R = 2^2 / 2 = 2 m/s^2 > 1.
        let spec = json(r#"{"kind":"circle","radius_m":2,"speed_m_s":2}"#);
        let err = spec.build(&limits(), None).unwrap_err();
        assert!(
            matches!(err, GuidanceError::AccelAboveLimit { accel_m_s2, .. } if (accel_m_s2 - 2.0).abs() < 1e-6),
            "{err}"
        );
    }

    #[test]
    fn circle_needs_exactly_one_of_period_and_speed() {
        for s in [
            r#"{"kind":"circle","radius_m":10}"#,
            r#"{"kind":"circle","radius_m":10,"period_s":60,"speed_m_s":1}"#,
        ] {
            let err = json(s).build(&limits(), None).unwrap_err();
            assert!(
                err.to_string()
                    .contains("exactly one of period_s and speed_m_s"),
                "{err}"
            );
        }
    }

    #[test]
    fn non_finite_and_out_of_range_fields_are_named() {
        let mut b = BowSpec {
            amplitude_m: f64::NAN,
            period_s: 40.0,
            center: NePoint::default(),
            allow_infeasible: false,
        };
        let e = TrajectorySpec::Bow(b.clone())
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(e.field().as_deref(), Some("amplitude_m"), "{e}");
        assert!(matches!(e, GuidanceError::NotFinite { .. }));
        b.amplitude_m = 5.0;
        b.period_s = -1.0;
        let e = TrajectorySpec::Bow(b.clone())
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "period_s = -1 is out of range: expected in (0, 1e6] s"
        );
        b.period_s = 40.0;
        b.center.east = f64::INFINITY;
        let e = TrajectorySpec::Bow(b).build(&limits(), None).unwrap_err();
        assert_eq!(e.field().as_deref(), Some("center.east"));
        let e = json(r#"{"kind":"lissajous","amplitude_north_m":5,"amplitude_east_m":4,"period_north_s":0,"period_east_s":20}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(e.field().as_deref(), Some("period_north_s"));
    }

    #[test]
    fn bad_limits_are_named() {
        let lim = Limits {
            max_speed_m_s: 0.0,
            max_accel_m_s2: 1.0,
        };
        let e = json(SHAPES[0]).build(&lim, None).unwrap_err();
        assert_eq!(e.field().as_deref(), Some("limits.max_speed_m_s"));
    }

    #[test]
    fn line_errors_name_the_field() {
        let e = json(r#"{"kind":"line","from":{"north":1,"east":1},"to":{"north":1,"east":1.001},"speed_m_s":1}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert!(matches!(e, GuidanceError::PointsTooClose { .. }), "{e}");
        let e = json(r#"{"kind":"line","from":{"north":0,"east":0},"to":{"north":10,"east":0},"speed_m_s":3}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "speed_m_s asks 3.000 m/s, above the limit 2.5 m/s"
        );
        let e = json(r#"{"kind":"line","from":{"north":0,"east":0},"to":{"north":10,"east":0},"speed_m_s":1,"accel_m_s2":2}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(e.field().as_deref(), Some("accel_m_s2"));
        let e = json(r#"{"kind":"line","from":{"lat":59,"lon":10},"to":{"north":10,"east":0},"speed_m_s":1}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "from is a lat/lon point but no home position is set"
        );
    }

    #[test]
    fn waypoint_errors_name_the_point() {
        let e = json(r#"{"kind":"waypoints","speed_m_s":1,"points":[{"north":0,"east":0}]}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert!(
            matches!(
                e,
                GuidanceError::TooFew {
                    count: 1,
                    min: 2,
                    ..
                }
            ),
            "{e}"
        );
        let e = json(r#"{"kind":"waypoints","speed_m_s":1,"points":[{"north":0,"east":0},{"north":1e9,"east":0}]}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(e.field().as_deref(), Some("points[1].north"));
        let e = json(r#"{"kind":"waypoints","speed_m_s":1,"points":[{"north":0,"east":0},{"north":5,"east":0,"speed_m_s":4}]}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "points[1].speed_m_s asks 4.000 m/s, above the limit 2.5 m/s"
        );
        let e = json(r#"{"kind":"waypoints","speed_m_s":1,"points":[{"north":0,"east":0},{"lat":95,"lon":0}]}"#)
            .build(&limits(), Some(home()))
            .unwrap_err();
        assert_eq!(e.field().as_deref(), Some("points[1].lat"));
        let e = json(r#"{"kind":"waypoints","speed_m_s":1,"points":[{"north":0,"east":0},{"north":0,"east":5}],"corner_tolerance_m":-1}"#)
            .build(&limits(), None)
            .unwrap_err();
        assert_eq!(e.field().as_deref(), Some("corner_tolerance_m"));
        let many = TrajectorySpec::Waypoints(WaypointsSpec {
            speed_m_s: 1.0,
            points: (0..=MAX_WAYPOINTS)
                .map(|i| WaypointPoint::local(i as f64, 0.0))
                .collect(),
            accel_m_s2: None,
            corner_tolerance_m: None,
            allow_infeasible: false,
        });
        assert!(matches!(
            many.build(&limits(), None),
            Err(GuidanceError::TooMany { .. })
        ));
        let both = serde_json::from_str::<TrajectorySpec>(
            r#"{"kind":"waypoints","speed_m_s":1,"points":[{"north":0,"east":0,"lat":1}]}"#,
        );
        assert!(both.is_err(), "a point with both north and lat is refused");
    }

    #[test]
    fn bad_home_is_a_geo_error_naming_the_point() {
        let e = json(SHAPES[6])
            .build(&limits(), Some(GeoPoint::new(91.0, 0.0, 0.0)))
            .unwrap_err();
        assert!(
            matches!(&e, GuidanceError::Geo { field, .. } if field == "points[0]"),
            "{e}"
        );
        assert!(e.to_string().contains("latitude 91"), "{e}");
    }

    #[test]
    fn lat_lon_waypoints_convert_around_home() {
        let spec = json(SHAPES[6]);
        let r = spec.build(&limits(), Some(home())).unwrap();
        // 0.0002 deg of latitude at 59 deg: 22.27 m north.
        let end = r.sample(r.duration_s().unwrap()).pos_m;
        assert!((end.x - 22.27).abs() < 0.01 && end.y.abs() < 1e-9, "{end}");
    }

    #[test]
    fn sample_time_order_error_names_both_rows() {
        let spec = json(
            r#"{"kind":"samples","samples":[{"t":0,"north":0,"east":0},{"t":1,"north":0,"east":0},{"t":2.5,"north":0,"east":0},{"t":2.0,"north":0,"east":0}]}"#,
        );
        let e = spec.build(&limits(), None).unwrap_err();
        assert_eq!(
            e.to_string(),
            "samples[3].t = 2 is not after samples[2].t = 2.5"
        );
        assert_eq!(e.field().as_deref(), Some("samples[3].t"));
    }

    #[test]
    fn sample_errors_empty_too_many_non_finite() {
        let empty = TrajectorySpec::Samples(SamplesSpec {
            samples: vec![],
            allow_infeasible: false,
        });
        assert!(matches!(
            empty.build(&limits(), None),
            Err(GuidanceError::TooFew { count: 0, .. })
        ));
        let many = TrajectorySpec::Samples(SamplesSpec {
            samples: (0..=MAX_SAMPLES)
                .map(|i| SampleRow {
                    t: i as f64,
                    north: 0.0,
                    east: 0.0,
                })
                .collect(),
            allow_infeasible: false,
        });
        assert!(matches!(
            many.build(&limits(), None),
            Err(GuidanceError::TooMany { count, max: MAX_SAMPLES, .. }) if count == MAX_SAMPLES + 1
        ));
        let nan = TrajectorySpec::Samples(SamplesSpec {
            samples: vec![
                SampleRow::default(),
                SampleRow {
                    t: 1.0,
                    north: f64::NAN,
                    east: 0.0,
                },
            ],
            allow_infeasible: false,
        });
        let e = nan.build(&limits(), None).unwrap_err();
        assert_eq!(e.field().as_deref(), Some("samples[1].north"));
    }

    #[test]
    fn sample_speed_and_accel_above_limit_name_the_interval() {
        // 3.2 m between t = 2 and 3: the chord asks 3.2 m/s > 2.5.
        let rows = [0.0, 1.0, 2.0, 5.2, 6.2, 7.2];
        let mk = |n: &[f64]| {
            TrajectorySpec::Samples(SamplesSpec {
                samples: n
                    .iter()
                    .enumerate()
                    .map(|(i, &x)| SampleRow {
                        t: i as f64,
                        north: x,
                        east: 0.0,
                    })
                    .collect(),
                allow_infeasible: false,
            })
        };
        let loose_accel = Limits {
            max_speed_m_s: 2.5,
            max_accel_m_s2: 50.0,
        };
        let e = mk(&rows).build(&loose_accel, None).unwrap_err();
        let GuidanceError::SpeedAboveLimit { at, speed_m_s, .. } = &e else {
            panic!("{e}")
        };
        assert!(at.starts_with("samples 2..3"), "{e}");
        assert!(*speed_m_s >= 3.2, "{e}");
        // A 0.8 m/s step in speed within a second: below 2.5 m/s but the
        // spline's acceleration at the knot exceeds 1 m/s^2.
        let e = mk(&[0.0, 0.0, 0.0, 0.0, 0.8, 1.6, 2.4])
            .build(&limits(), None)
            .unwrap_err();
        assert!(matches!(e, GuidanceError::AccelAboveLimit { .. }), "{e}");
        let mut allowed = mk(&rows);
        if let TrajectorySpec::Samples(s) = &mut allowed {
            s.allow_infeasible = true;
        }
        let built = allowed.build_report(&loose_accel, None).unwrap();
        assert!(matches!(
            built.infeasible,
            Some(GuidanceError::SpeedAboveLimit { .. })
        ));
        assert!(built.peak.max_speed_m_s >= 3.2, "{:?}", built.peak);
    }

    #[test]
    fn csv_parses_and_round_trips() {
        let text = "\u{feff}t,north,east\r\n0,0,0\r\n# comment\n\n1, 0.5 ,0\n2,1.0,0.25\n";
        let spec = TrajectorySpec::from_csv(text).unwrap();
        let TrajectorySpec::Samples(s) = &spec else {
            panic!()
        };
        assert_eq!(s.samples.len(), 3);
        assert_eq!(
            s.samples[2],
            SampleRow {
                t: 2.0,
                north: 1.0,
                east: 0.25
            }
        );
        let again = TrajectorySpec::from_csv(&spec.to_csv().unwrap()).unwrap();
        assert_eq!(spec, again);
        assert!(spec.build(&limits(), None).is_ok());
    }

    #[test]
    fn csv_errors_name_the_line() {
        let e = TrajectorySpec::from_csv("time,x,y\n0,0,0\n").unwrap_err();
        assert!(matches!(e, GuidanceError::Csv { line: 1, .. }), "{e}");
        let e = TrajectorySpec::from_csv("t,north,east\n0,0,0\n1,0\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "CSV line 3: expected 3 columns t,north,east, found 2"
        );
        let e = TrajectorySpec::from_csv("t,north,east\n0,abc,0\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "CSV line 2: column north: `abc` is not a number"
        );
        let e = TrajectorySpec::from_csv("").unwrap_err();
        assert!(matches!(e, GuidanceError::Csv { line: 1, .. }));
        // Parsed but not finite: named by build as samples[i].
        let spec = TrajectorySpec::from_csv("t,north,east\n0,0,0\n1,inf,0\n").unwrap();
        assert_eq!(
            spec.build(&limits(), None).unwrap_err().field().as_deref(),
            Some("samples[1].north")
        );
    }

    #[test]
    fn preview_covers_the_path() {
        let r = json(SHAPES[5]).build(&limits(), None).unwrap();
        let poly = r.preview(200);
        assert_eq!(poly.len(), 200);
        assert!((poly[0] - Vector2::zeros()).norm() < 1e-12);
        assert!((poly[199] - Vector2::new(20.0, 20.0)).norm() < 1e-9);
        let bow = json(SHAPES[0]).build(&limits(), None).unwrap();
        assert_eq!(bow.preview_span_s(), 40.0);
    }
}
