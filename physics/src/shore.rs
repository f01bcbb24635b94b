//! Static shore and obstacles in local North-East metres, loaded from TOML:
//!
//! ```toml
//! [[polygon]]
//! name = "pier"
//! points = [[10.0, -2.0], [10.0, 2.0], [14.0, 2.0], [14.0, -2.0]]
//!
//! [[polyline]]
//! name = "boom"
//! points = [[0.0, 20.0], [30.0, 20.0]]
//! ```
//! Points are `[north_m, east_m]`. Polygons are solid (any winding, convex
//! or not, not self-intersecting); polylines are thin two-sided walls.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::PhysicsError;

/// A solid obstacle (land, pier, moored hull).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShorePolygon {
    /// Name used in error messages and collision reports.
    #[serde(default)]
    pub name: String,
    /// Vertices `[north_m, east_m]`, at least 3, not closed (the last
    /// connects back to the first), |coordinate| <= 1e6 m.
    pub points: Vec<[f64; 2]>,
}

/// A thin wall (quay edge, boom, net).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShorePolyline {
    /// Name used in error messages and collision reports.
    #[serde(default)]
    pub name: String,
    /// Vertices `[north_m, east_m]`, at least 2, |coordinate| <= 1e6 m.
    pub points: Vec<[f64; 2]>,
}

/// The static obstacles of a world.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShoreMap {
    /// Solid polygons (`[[polygon]]` tables).
    pub polygon: Vec<ShorePolygon>,
    /// Thin polylines (`[[polyline]]` tables).
    pub polyline: Vec<ShorePolyline>,
}

const MAX_COORD_M: f64 = 1e6;
const MIN_EDGE_M: f64 = 1e-6;

impl ShoreMap {
    /// Parses and validates a map from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, PhysicsError> {
        let map: Self = toml::from_str(text).map_err(|e| PhysicsError::Parse {
            origin: "shore map".into(),
            message: e.to_string(),
        })?;
        map.validate()?;
        Ok(map)
    }

    /// Reads, parses and validates a map file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, PhysicsError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| PhysicsError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let map: Self = toml::from_str(&text).map_err(|e| PhysicsError::Parse {
            origin: path.display().to_string(),
            message: e.to_string(),
        })?;
        map.validate()?;
        Ok(map)
    }

    /// Checks every polygon and polyline (count, finiteness, degenerate or
    /// self-intersecting outlines); the error names the obstacle.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        for (i, p) in self.polygon.iter().enumerate() {
            triangulate(&p.points).map_err(|reason| PhysicsError::Shore {
                kind: "polygon",
                index: i,
                name: p.name.clone(),
                reason,
            })?;
        }
        for (i, l) in self.polyline.iter().enumerate() {
            check_polyline(&l.points).map_err(|reason| PhysicsError::Shore {
                kind: "polyline",
                index: i,
                name: l.name.clone(),
                reason,
            })?;
        }
        Ok(())
    }

    /// True when the map has no obstacle.
    pub fn is_empty(&self) -> bool {
        self.polygon.is_empty() && self.polyline.is_empty()
    }
}

fn check_points(points: &[[f64; 2]], min: usize) -> Result<(), String> {
    if points.len() < min {
        return Err(format!("has {} points, needs at least {min}", points.len()));
    }
    for (k, p) in points.iter().enumerate() {
        if !(p[0].is_finite()
            && p[1].is_finite()
            && p[0].abs() <= MAX_COORD_M
            && p[1].abs() <= MAX_COORD_M)
        {
            return Err(format!(
                "point {k} = [{}, {}] is not finite or beyond 1e6 m",
                p[0], p[1]
            ));
        }
    }
    Ok(())
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

pub(crate) fn check_polyline(points: &[[f64; 2]]) -> Result<(), String> {
    check_points(points, 2)?;
    for k in 1..points.len() {
        if dist(points[k - 1], points[k]) < MIN_EDGE_M {
            return Err(format!(
                "points {} and {k} coincide (zero-length segment)",
                k - 1
            ));
        }
    }
    Ok(())
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let (d1, d2) = (cross(a, b, c), cross(a, b, d));
    let (d3, d4) = (cross(c, d, a), cross(c, d, b));
    let on = |o: [f64; 2], p: [f64; 2], q: [f64; 2]| {
        q[0] >= o[0].min(p[0])
            && q[0] <= o[0].max(p[0])
            && q[1] >= o[1].min(p[1])
            && q[1] <= o[1].max(p[1])
    };
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on(a, b, c))
        || (d2 == 0.0 && on(a, b, d))
        || (d3 == 0.0 && on(c, d, a))
        || (d4 == 0.0 && on(c, d, b))
}

/// Validates a simple polygon and splits it into triangles (ear clipping);
/// returns index triples into `points`, counter-clockwise in (north, east).
pub(crate) fn triangulate(points: &[[f64; 2]]) -> Result<Vec<[u32; 3]>, String> {
    check_points(points, 3)?;
    let n = points.len();
    for k in 0..n {
        if dist(points[k], points[(k + 1) % n]) < MIN_EDGE_M {
            return Err(format!(
                "points {k} and {} coincide (zero-length edge)",
                (k + 1) % n
            ));
        }
    }
    for i in 0..n {
        for j in (i + 1)..n {
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if !adjacent
                && segments_cross(
                    points[i],
                    points[(i + 1) % n],
                    points[j],
                    points[(j + 1) % n],
                )
            {
                return Err(format!(
                    "edges {i} and {j} intersect (self-intersecting outline)"
                ));
            }
        }
    }
    let area2: f64 = (0..n)
        .map(|k| cross([0.0, 0.0], points[k], points[(k + 1) % n]))
        .sum();
    if area2.abs() < 1e-9 {
        return Err(format!("has zero area ({:.3e} m^2)", area2 / 2.0));
    }
    let mut idx: Vec<usize> = (0..n).collect();
    if area2 < 0.0 {
        idx.reverse();
    }
    let mut tris = Vec::with_capacity(n - 2);
    let mut guard = 0;
    while idx.len() > 3 {
        let m = idx.len();
        let mut clipped = false;
        for k in 0..m {
            let (ia, ib, ic) = (idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]);
            let (a, b, c) = (points[ia], points[ib], points[ic]);
            if cross(a, b, c) <= 0.0 {
                continue; // reflex or flat vertex: not an ear
            }
            let inside = idx.iter().any(|&j| {
                j != ia && j != ib && j != ic && {
                    let p = points[j];
                    cross(a, b, p) >= 0.0 && cross(b, c, p) >= 0.0 && cross(c, a, p) >= 0.0
                }
            });
            if !inside {
                tris.push([ia as u32, ib as u32, ic as u32]);
                idx.remove(k);
                clipped = true;
                break;
            }
        }
        guard += 1;
        if !clipped || guard > n {
            return Err("cannot be triangulated (collinear or degenerate outline)".into());
        }
    }
    tris.push([idx[0] as u32, idx[1] as u32, idx[2] as u32]);
    Ok(tris)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_map_parses() {
        let m = ShoreMap::from_toml_str(
            r#"
            [[polygon]]
            name = "pier"
            points = [[10.0, -2.0], [10.0, 2.0], [14.0, 2.0], [14.0, -2.0]]
            [[polyline]]
            points = [[0.0, 20.0], [30.0, 20.0]]
            "#,
        )
        .unwrap();
        assert_eq!(m.polygon.len(), 1);
        assert_eq!(m.polyline[0].points.len(), 2);
    }

    #[test]
    fn concave_polygon_triangulates_into_n_minus_2_triangles_covering_its_area() {
        // An L shape, area 3 m^2.
        let pts = [
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
        ];
        let tris = triangulate(&pts).unwrap();
        assert_eq!(tris.len(), 4);
        let area: f64 = tris
            .iter()
            .map(|t| cross(pts[t[0] as usize], pts[t[1] as usize], pts[t[2] as usize]) / 2.0)
            .sum();
        assert!((area - 3.0).abs() < 1e-12);
    }

    #[test]
    fn two_point_polygon_is_rejected_naming_it() {
        let e = ShoreMap::from_toml_str(
            "[[polygon]]\nname = \"rock\"\npoints = [[0.0, 0.0], [1.0, 1.0]]",
        )
        .unwrap_err();
        match e {
            PhysicsError::Shore {
                kind,
                index,
                name,
                reason,
            } => {
                assert_eq!((kind, index, name.as_str()), ("polygon", 0, "rock"));
                assert!(reason.contains("2 points"), "{reason}");
            }
            e => panic!("unexpected {e}"),
        }
    }

    #[test]
    fn bow_tie_polygon_is_rejected_as_self_intersecting() {
        let pts = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]];
        assert!(triangulate(&pts).unwrap_err().contains("intersect"));
    }

    #[test]
    fn non_finite_point_is_rejected() {
        let m = ShoreMap {
            polyline: vec![ShorePolyline {
                name: "x".into(),
                points: vec![[0.0, 0.0], [f64::INFINITY, 1.0]],
            }],
            ..Default::default()
        };
        assert!(matches!(
            m.validate(),
            Err(PhysicsError::Shore {
                kind: "polyline",
                ..
            })
        ));
    }

    #[test]
    fn unknown_key_is_a_parse_error_naming_the_key() {
        let e = ShoreMap::from_toml_str("[[polygon]]\npoint = [[0.0, 0.0]]").unwrap_err();
        assert!(
            matches!(&e, PhysicsError::Parse { message, .. } if message.contains("point")),
            "{e}"
        );
    }

    #[test]
    fn map_file_loads_and_missing_file_names_the_path() {
        let path = std::env::temp_dir().join(format!("physics-shore-{}.toml", std::process::id()));
        std::fs::write(
            &path,
            "[[polyline]]\nname = \"quay\"\npoints = [[0.0, 0.0], [5.0, 0.0]]\n",
        )
        .unwrap();
        let m = ShoreMap::from_file(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(m.polyline[0].name, "quay");
        let e = ShoreMap::from_file("/nonexistent/shore.toml").unwrap_err();
        assert!(
            matches!(&e, PhysicsError::Io { path, .. } if path == "/nonexistent/shore.toml"),
            "{e}"
        );
    }

    #[test]
    fn collinear_polygon_is_rejected_as_zero_area() {
        assert!(
            triangulate(&[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
                .unwrap_err()
                .contains("area")
        );
    }
}
