//! `PUT /api/trajectory` and `GET /api/trajectory`: bodies, and the mapping
//! of guidance errors to 422 bodies that name the row, the field, the bound
//! and the value. The OpenAPI schema of the spec is the autopilot's own
//! (`autopilot` feature `utoipa`), checked against the validation by
//! `tests/schema.rs`.
//!
//! Uploading and starting are separate, so an upload never disturbs the
//! trajectory being tracked: `PUT /api/trajectory` validates and stores the
//! new one as *pending*; `POST /api/trajectory/start` makes it *active*
//! (its t = 0 is then); `PUT /api/trajectory?start=true` does both at once.
//!
//! CSV bodies (`Content-Type: text/csv`) have the header `t,north,east` and
//! become a `samples` spec ([`TrajectorySpec::from_csv`]); the samples are
//! interpolated by the guidance module's C2 natural cubic spline, so the
//! velocity and acceleration the controller gets are its first and second
//! derivatives (continuous across rows).

use std::sync::Arc;

use autopilot::guidance::{GuidanceError, Reference, TrajectorySpec};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::ToSchema;

use crate::api::{TrajectoryEntry, TrajectorySource, TrajectoryState};
use crate::error::{ApiError, ErrorBody};
use crate::routes::json_number;

/// One point of a preview: where the reference is at `t_s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PreviewPoint {
    /// Time from the reference's start, s.
    pub t_s: f64,
    /// North, m.
    pub north_m: f64,
    /// East, m.
    pub east_m: f64,
}

/// A trajectory as `GET /api/trajectory` shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrajectoryInfo {
    /// The `kind` of the spec (`bow`, `samples`, ...), or `path` / `hold`
    /// for references the vehicle built itself.
    pub kind: String,
    /// Where it came from.
    pub source: TrajectorySource,
    /// The spec as uploaded (`null` for mission legs, RTL, station keeping).
    #[schema(value_type = Option<TrajectorySpec>)]
    pub spec: Option<serde_json::Value>,
    /// Increases with every upload and start.
    pub revision: u64,
    /// Seconds since it was started (`null` while pending).
    pub elapsed_s: Option<f64>,
    /// Length in time of a finite reference, s.
    pub duration_s: Option<f64>,
    /// Period of a periodic reference, s.
    pub period_s: Option<f64>,
    /// Positions evenly spaced in time over the duration (or one period, or
    /// 60 s), both ends included.
    pub preview: Vec<PreviewPoint>,
}

/// Body of `GET /api/trajectory` and of successful uploads.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrajectoryView {
    /// The trajectory tracked now (in AUTO), `null` when none.
    pub active: Option<TrajectoryInfo>,
    /// Uploaded, valid, not started yet.
    pub pending: Option<TrajectoryInfo>,
}

fn finite(x: Option<f64>) -> Option<f64> {
    x.filter(|v| v.is_finite())
}

fn info(entry: &TrajectoryEntry, points: usize) -> TrajectoryInfo {
    let r: &Arc<dyn Reference> = &entry.reference;
    let span = r.preview_span_s();
    let n = points.clamp(2, 10_000);
    let preview = (0..n)
        .filter_map(|i| {
            let t = span * i as f64 / (n - 1) as f64;
            let p = r.sample(t).pos_m;
            (p.x.is_finite() && p.y.is_finite()).then_some(PreviewPoint {
                t_s: t,
                north_m: p.x,
                east_m: p.y,
            })
        })
        .collect();
    let kind = match (&entry.spec, entry.source) {
        (Some(s), _) => s.kind().to_owned(),
        (None, TrajectorySource::Hold) => "hold".to_owned(),
        (None, _) => "path".to_owned(),
    };
    TrajectoryInfo {
        kind,
        source: entry.source,
        spec: entry
            .spec
            .as_ref()
            .and_then(|s| serde_json::to_value(s).ok()),
        revision: entry.revision,
        elapsed_s: finite(entry.elapsed_s),
        duration_s: finite(r.duration_s()),
        period_s: finite(r.period_s()),
        preview,
    }
}

impl TrajectoryView {
    /// The view of `state`, previews of `points` points each.
    pub fn of(state: &TrajectoryState, points: usize) -> Self {
        Self {
            active: state.active.as_ref().map(|e| info(e, points)),
            pending: state.pending.as_ref().map(|e| info(e, points)),
        }
    }
}

/// The `kind` names `PUT /api/trajectory` takes.
pub const KINDS: [&str; 6] = ["bow", "circle", "lissajous", "line", "waypoints", "samples"];

fn inner<T: serde::de::DeserializeOwned>(v: Value) -> Result<T, ApiError> {
    serde_path_to_error::deserialize(v).map_err(crate::error::from_json_error)
}

/// Parses a JSON trajectory spec, naming the offending field on error.
///
/// `TrajectorySpec` is tagged by `kind`; serde buffers a tagged enum's
/// content and loses the path inside it, so the kind is read first and the
/// content parsed as that kind's own struct (the same autopilot types).
pub fn parse_spec(bytes: &[u8]) -> Result<TrajectorySpec, ApiError> {
    use autopilot::guidance::{
        BowSpec, CircleSpec, LineSpec, LissajousSpec, SamplesSpec, WaypointsSpec,
    };
    let mut v: Value = crate::error::parse_json(bytes)?;
    let Some(obj) = v.as_object_mut() else {
        return Err(ApiError::invalid(
            "a trajectory spec must be a JSON object with a `kind`",
            None,
            Some("a JSON object".into()),
            None,
        ));
    };
    let kind = match obj.remove("kind") {
        Some(Value::String(k)) => k,
        other => {
            return Err(ApiError::invalid(
                format!("`kind` must be one of {}", KINDS.join(", ")),
                Some("kind".into()),
                Some(format!("one of {}", KINDS.join(", "))),
                other,
            ));
        }
    };
    Ok(match kind.as_str() {
        "bow" => TrajectorySpec::Bow(inner::<BowSpec>(v)?),
        "circle" => TrajectorySpec::Circle(inner::<CircleSpec>(v)?),
        "lissajous" => TrajectorySpec::Lissajous(inner::<LissajousSpec>(v)?),
        "line" => TrajectorySpec::Line(inner::<LineSpec>(v)?),
        "waypoints" => TrajectorySpec::Waypoints(inner::<WaypointsSpec>(v)?),
        "samples" => TrajectorySpec::Samples(inner::<SamplesSpec>(v)?),
        _ => {
            return Err(ApiError::invalid(
                format!(
                    "unknown kind `{kind}`: expected one of {}",
                    KINDS.join(", ")
                ),
                Some("kind".into()),
                Some(format!("one of {}", KINDS.join(", "))),
                Some(Value::String(kind)),
            ));
        }
    })
}

/// The 0-based list index in a field path such as `samples[3].t`,
/// `points[2]` or `samples 4..5` (the first index named).
fn row_of(path: &str) -> Option<usize> {
    for key in ["samples", "points"] {
        if let Some(rest) = path.strip_prefix(key) {
            let digits: String = rest
                .trim_start_matches(['[', ' '])
                .chars()
                .take_while(char::is_ascii_digit)
                .collect();
            return digits.parse().ok();
        }
    }
    None
}

/// The 1-based line of data row `row` of a CSV document, counted as
/// [`TrajectorySpec::from_csv`] counts (blank and `#` lines skipped).
pub fn csv_line_of_row(text: &str, row: usize) -> Option<usize> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.lines()
        .enumerate()
        .filter(|(_, l)| {
            let l = l.trim();
            !l.is_empty() && !l.starts_with('#')
        })
        .nth(row + 1)
        .map(|(k, _)| k + 1)
}

/// The 422 body for a guidance error: field, row, bound, value. `csv` is the
/// uploaded document when the body was CSV, to add its line number.
pub fn invalid_trajectory(e: &GuidanceError, csv: Option<&str>) -> ApiError {
    let field = e.field();
    let (bound, value) = match e {
        GuidanceError::NotFinite { value, .. } => {
            (Some("finite".to_owned()), Some(json_number(*value)))
        }
        GuidanceError::OutOfRange {
            value, expected, ..
        } => (Some((*expected).to_owned()), Some(json_number(*value))),
        GuidanceError::TooFew { count, min, .. } => (
            Some(format!("at least {min} entries")),
            Some((*count).into()),
        ),
        GuidanceError::TooMany { count, max, .. } => (
            Some(format!("at most {max} entries")),
            Some((*count).into()),
        ),
        GuidanceError::TimeNotIncreasing { t_s, prev_t_s, .. } => (
            Some(format!("> {prev_t_s} s (the time of the row before)")),
            Some(json_number(*t_s)),
        ),
        GuidanceError::PointsTooClose {
            distance_m, min_m, ..
        } => (
            Some(format!(">= {min_m} m")),
            Some(json_number(*distance_m)),
        ),
        GuidanceError::SpeedAboveLimit {
            speed_m_s,
            limit_m_s,
            ..
        } => (
            Some(format!("speed <= {limit_m_s} m/s (vessel limit)")),
            Some(json_number(*speed_m_s)),
        ),
        GuidanceError::AccelAboveLimit {
            accel_m_s2,
            limit_m_s2,
            ..
        } => (
            Some(format!("acceleration <= {limit_m_s2} m/s^2 (vessel limit)")),
            Some(json_number(*accel_m_s2)),
        ),
        _ => (None, None),
    };
    let row = match e {
        GuidanceError::TimeNotIncreasing { index, .. } => Some(*index),
        _ => field.as_deref().and_then(row_of),
    };
    let line = match e {
        GuidanceError::Csv { line, .. } => Some(*line),
        _ => csv.zip(row).and_then(|(text, r)| csv_line_of_row(text, r)),
    };
    ApiError::Invalid(Box::new(ErrorBody {
        error: e.to_string(),
        code: "invalid_value".into(),
        field,
        bound,
        value,
        row,
        line,
        ..ErrorBody::default()
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The contract's shapes (`PUT /api/trajectory`) and one of every kind.
    const EXAMPLES: &[&str] = &[
        r#"{"kind":"bow","amplitude_m":5,"period_s":40,"center":{"north":0,"east":5}}"#,
        r#"{"kind":"circle","radius_m":10,"period_s":60,"center":{"north":0,"east":0},"direction":"ccw","start_angle_deg":90}"#,
        r#"{"kind":"lissajous","amplitude_north_m":5,"amplitude_east_m":5,"period_north_s":40,"period_east_s":20}"#,
        r#"{"kind":"line","from":{"north":0,"east":0},"to":{"lat":59.1,"lon":10.2},"speed_m_s":1.0}"#,
        r#"{"kind":"waypoints","speed_m_s":1.0,"points":[{"north":0,"east":0},{"lat":59.1,"lon":10.2,"speed_m_s":0.5}]}"#,
        r#"{"kind":"samples","samples":[{"t":0,"north":0,"east":0},{"t":1,"north":0.5,"east":0}]}"#,
    ];

    #[test]
    fn parse_spec_agrees_with_serde_on_the_contract_shapes() {
        for ex in EXAMPLES {
            let ours = parse_spec(ex.as_bytes()).expect(ex);
            let serde: TrajectorySpec = serde_json::from_str(ex).unwrap();
            assert_eq!(ours, serde, "{ex}");
        }
    }

    #[test]
    fn row_is_read_from_field_paths() {
        assert_eq!(row_of("samples[3].t"), Some(3));
        assert_eq!(row_of("points[12]"), Some(12));
        assert_eq!(row_of("samples 4..5"), Some(4));
        assert_eq!(row_of("center.north"), None);
    }

    #[test]
    fn csv_lines_skip_blank_and_comment_lines() {
        let text = "# my path\nt,north,east\n0,0,0\n\n1,1,0\n";
        assert_eq!(csv_line_of_row(text, 0), Some(3));
        assert_eq!(csv_line_of_row(text, 1), Some(5));
        assert_eq!(csv_line_of_row(text, 2), None);
    }
}
