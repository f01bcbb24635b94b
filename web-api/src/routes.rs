//! The handlers of `/api/...`, each with its OpenAPI description.
//!
//! Bodies are taken as raw bytes and parsed here, so every malformed or
//! oversized body becomes one of our JSON errors (axum's own rejections are
//! plain text and would not match the documented schema).

use std::sync::Arc;

use axum::Json;
use axum::body::{Body, Bytes};
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, Uri, header};
use axum::response::sse::{KeepAlive, Sse};
use axum::response::{IntoResponse, Response};

use crate::api::{GainsRejection, TrajectoryRejection, VehicleApi};
use crate::config::ApiConfig;
use crate::dto::{ArmRequest, CommandResult, MapInfo, ModeRequest, StatusSnapshot};
use crate::error::{ApiError, ErrorBody, parse_json};
use crate::gains::{Gains, first_missing_member, invalid_gain, merge_patch};
use crate::runs::{RunInfo, RunsDir};
use crate::trajectory::{TrajectoryView, invalid_trajectory, parse_spec};
use autopilot::guidance::TrajectorySpec;

/// Shared state of the handlers.
#[derive(Clone)]
pub struct AppState {
    /// The vehicle.
    pub api: Arc<dyn VehicleApi>,
    /// Limits and token.
    pub config: Arc<ApiConfig>,
    /// Becomes true when the server shuts down (ends the SSE streams).
    pub stop: tokio::sync::watch::Receiver<bool>,
    /// The last minute of status snapshots.
    pub history: crate::history::History,
}

/// A finite f64 as a JSON number, a non-finite one as its name (`NaN`,
/// `inf`, `-inf`): JSON has no such numbers, and the error must still show
/// the value.
pub fn json_number(x: f64) -> serde_json::Value {
    serde_json::Number::from_f64(x)
        .map(serde_json::Value::Number)
        .unwrap_or_else(|| serde_json::Value::String(x.to_string()))
}

/// The body bytes, or 413 / 400 as our JSON error.
pub(crate) fn body_bytes(
    body: Result<Bytes, BytesRejection>,
    config: &ApiConfig,
) -> Result<Bytes, ApiError> {
    body.map_err(|rej| {
        if rej.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge {
                limit_bytes: config.max_body_bytes,
            }
        } else {
            ApiError::BadRequest(format!("cannot read the request body: {rej}"))
        }
    })
}

/// The media type of the request (lower case, without parameters), `None`
/// when there is no Content-Type header.
pub(crate) fn media_type(headers: &HeaderMap) -> Option<String> {
    headers.get(header::CONTENT_TYPE).map(|v| {
        String::from_utf8_lossy(v.as_bytes())
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase()
    })
}

fn is_json(mt: &str) -> bool {
    mt == "application/json" || (mt.starts_with("application/") && mt.ends_with("+json"))
}

/// Refuses a body that is not JSON by its Content-Type (none is taken as JSON).
fn require_json(headers: &HeaderMap) -> Result<(), ApiError> {
    match media_type(headers) {
        None => Ok(()),
        Some(mt) if is_json(&mt) => Ok(()),
        Some(mt) => Err(ApiError::UnsupportedMediaType {
            got: mt,
            expected: "application/json",
        }),
    }
}

fn command_result(api: &dyn VehicleApi) -> CommandResult {
    let s = api.status().sanitized();
    CommandResult {
        mode: s.mode,
        armed: s.armed,
    }
}

/// Current status of the vehicle.
#[utoipa::path(get, path = "/api/status", tag = "vehicle",
    responses((status = 200, description = "Latest snapshot", body = StatusSnapshot)))]
pub async fn get_status(State(s): State<AppState>) -> Json<StatusSnapshot> {
    Json(s.api.status().sanitized())
}

/// Static map data for the dashboard: hull size, shore, fence, home.
#[utoipa::path(get, path = "/api/map", tag = "vehicle",
    responses((status = 200, description = "Map data", body = MapInfo)))]
pub async fn get_map(State(s): State<AppState>) -> Json<MapInfo> {
    Json(s.api.map_info().sanitized())
}

/// The gains and limits in force.
#[utoipa::path(get, path = "/api/gains", tag = "gains",
    responses((status = 200, description = "Gains in force", body = ref("#/components/schemas/Gains"))))]
pub async fn get_gains(State(s): State<AppState>) -> Json<Gains> {
    Json(s.api.gains())
}

fn set_gains(api: &dyn VehicleApi, gains: Gains) -> Result<Json<Gains>, ApiError> {
    match api.set_gains(gains) {
        Ok(g) => Ok(Json(g)),
        Err(GainsRejection::Invalid(e)) => Err(invalid_gain(&e)),
        Err(GainsRejection::Refused(e)) => Err(ApiError::Refused(e.to_string())),
    }
}

/// Replaces the whole gain set. A bad value is a 422 naming the field, the
/// bound and the value, and changes nothing.
#[utoipa::path(put, path = "/api/gains", tag = "gains", request_body(content = ref("#/components/schemas/Gains"), content_type = "application/json",
        description = "The whole gain set: every member"),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Gains now in force", body = ref("#/components/schemas/Gains")),
        (status = 400, description = "Body is not JSON", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Refused by the vehicle in its state", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 415, description = "Not application/json", body = ErrorBody),
        (status = 422, description = "A field is missing, unknown or out of bounds", body = ErrorBody)))]
pub async fn put_gains(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<Gains>, ApiError> {
    require_json(&headers)?;
    let bytes = body_bytes(body, &s.config)?;
    let value: serde_json::Value = parse_json(&bytes)?;
    // A gain left out is refused, not silently reset to its default.
    if let Some(field) = first_missing_member(&value) {
        return Err(ApiError::invalid(
            format!("missing field `{field}`: PUT takes the whole gain set (PATCH changes some)"),
            Some(field),
            Some("required".into()),
            None,
        ));
    }
    let gains: Gains = parse_json(value.to_string().as_bytes())?;
    set_gains(s.api.as_ref(), gains)
}

/// Changes some gains: a JSON merge patch (RFC 7396) of the current set,
/// validated as a whole; a bad value is a 422 naming the field, the bound
/// and the value, and changes nothing.
#[utoipa::path(patch, path = "/api/gains", tag = "gains",
    request_body(content = ref("#/components/schemas/GainsPatch"), content_type = "application/json",
        description = "Members of the gain set to change (JSON merge patch, RFC 7396)"),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Gains now in force", body = ref("#/components/schemas/Gains")),
        (status = 400, description = "Body is not JSON", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Refused by the vehicle in its state", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 415, description = "Not application/json", body = ErrorBody),
        (status = 422, description = "A field is unknown, of the wrong type or out of bounds", body = ErrorBody)))]
pub async fn patch_gains(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<Gains>, ApiError> {
    require_json(&headers)?;
    let bytes = body_bytes(body, &s.config)?;
    let patch: serde_json::Value = parse_json(&bytes)?;
    if !patch.is_object() {
        return Err(ApiError::invalid(
            "a PATCH body must be a JSON object of the members to change",
            None,
            Some("a JSON object".into()),
            Some(patch),
        ));
    }
    let mut merged = serde_json::to_value(s.api.gains())
        .map_err(|e| ApiError::Internal(format!("gains do not serialise: {e}")))?;
    merge_patch(&mut merged, &patch);
    let gains: Gains = parse_json(merged.to_string().as_bytes())?;
    set_gains(s.api.as_ref(), gains)
}

/// The active trajectory and the pending one, each with a sampled preview.
#[utoipa::path(get, path = "/api/trajectory", tag = "trajectory",
    responses((status = 200, description = "Active and pending trajectories", body = TrajectoryView)))]
pub async fn get_trajectory(State(s): State<AppState>) -> Json<TrajectoryView> {
    Json(TrajectoryView::of(
        &s.api.trajectory(),
        s.config.preview_points,
    ))
}

/// `start` from the query string: absent = false.
fn start_flag(uri: &Uri) -> Result<bool, ApiError> {
    let mut start = false;
    for pair in uri
        .query()
        .unwrap_or("")
        .split('&')
        .filter(|p| !p.is_empty())
    {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        if k != "start" {
            continue;
        }
        start = match v {
            "true" | "1" => true,
            "false" | "0" => false,
            _ => {
                return Err(ApiError::invalid(
                    format!("query parameter start = `{v}` is not a boolean"),
                    Some("start".into()),
                    Some("true or false".into()),
                    Some(serde_json::Value::String(v.chars().take(64).collect())),
                ));
            }
        };
    }
    Ok(start)
}

/// Uploads a trajectory as the *pending* one; the trajectory being tracked
/// is not disturbed until the new one is started (`?start=true` here, or
/// `POST /api/trajectory/start`). JSON: a `TrajectorySpec`, tagged by
/// `kind`. CSV (`Content-Type: text/csv`): header `t,north,east`, one row
/// per sample, interpolated by a C2 cubic spline (velocity and acceleration
/// are its derivatives). A 422 names the first offending row and field, and
/// for limits the sample and the limit.
#[utoipa::path(put, path = "/api/trajectory", tag = "trajectory",
    params(("start" = Option<bool>, Query, description = "Start the new trajectory at once (default false)")),
    request_body(description = "A trajectory spec (JSON) or samples (CSV, header t,north,east)",
        content(
            (autopilot::guidance::TrajectorySpec = "application/json"),
            (String = "text/csv", example = "t,north,east\n0,0,0\n10,5,0\n20,5,5\n"))),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Accepted; the view after the upload", body = TrajectoryView),
        (status = 400, description = "Body is not JSON / not UTF-8", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Refused by the vehicle in its state", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 415, description = "Neither application/json nor text/csv", body = ErrorBody),
        (status = 422, description = "Invalid: names the row, field, bound and value", body = ErrorBody)))]
pub async fn put_trajectory(
    State(s): State<AppState>,
    headers: HeaderMap,
    uri: Uri,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<TrajectoryView>, ApiError> {
    let start = start_flag(&uri)?;
    let bytes = body_bytes(body, &s.config)?;
    let mt = media_type(&headers);
    let (spec, csv_text) = match mt.as_deref() {
        Some("text/csv") => {
            let text = std::str::from_utf8(&bytes)
                .map_err(|e| ApiError::BadRequest(format!("CSV body is not UTF-8: {e}")))?;
            let spec =
                TrajectorySpec::from_csv(text).map_err(|e| invalid_trajectory(&e, Some(text)))?;
            (spec, Some(text))
        }
        None => (parse_spec(&bytes)?, None),
        Some(m) if is_json(m) => (parse_spec(&bytes)?, None),
        Some(m) => {
            return Err(ApiError::UnsupportedMediaType {
                got: m.to_owned(),
                expected: "application/json or text/csv",
            });
        }
    };
    match s.api.upload_trajectory(spec, start) {
        Ok(()) => Ok(Json(TrajectoryView::of(
            &s.api.trajectory(),
            s.config.preview_points,
        ))),
        Err(TrajectoryRejection::Invalid(e)) => Err(invalid_trajectory(&e, csv_text)),
        Err(TrajectoryRejection::Refused(e)) => Err(ApiError::Refused(e.to_string())),
    }
}

/// Starts the pending trajectory: it becomes the active one, its t = 0 now.
#[utoipa::path(post, path = "/api/trajectory/start", tag = "trajectory",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Started; the view after", body = TrajectoryView),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Nothing pending, or refused", body = ErrorBody)))]
pub async fn start_trajectory(State(s): State<AppState>) -> Result<Json<TrajectoryView>, ApiError> {
    s.api
        .start_trajectory()
        .map_err(|e| ApiError::Refused(e.to_string()))?;
    Ok(Json(TrajectoryView::of(
        &s.api.trajectory(),
        s.config.preview_points,
    )))
}

/// Arms, with the arming checks of MAVLink's COMPONENT_ARM_DISARM.
/// Optional body `{"force": true}` skips them (force-arm).
#[utoipa::path(post, path = "/api/arm", tag = "vehicle",
    request_body(content = Option<ArmRequest>, content_type = "application/json"),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Armed", body = CommandResult),
        (status = 400, description = "Body is not JSON", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "An arming check failed: the reason", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 415, description = "Not application/json", body = ErrorBody),
        (status = 422, description = "Unknown field or wrong type", body = ErrorBody)))]
pub async fn arm(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<CommandResult>, ApiError> {
    let bytes = body_bytes(body, &s.config)?;
    // No body, or JSON `null`, is a plain arm.
    let req = if bytes.iter().all(u8::is_ascii_whitespace) {
        ArmRequest::default()
    } else {
        require_json(&headers)?;
        parse_json::<Option<ArmRequest>>(&bytes)?.unwrap_or_default()
    };
    s.api
        .arm(req.force)
        .map_err(|e| ApiError::Refused(e.to_string()))?;
    Ok(Json(command_result(s.api.as_ref())))
}

/// Disarms: motors neutral.
#[utoipa::path(post, path = "/api/disarm", tag = "vehicle",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Disarmed", body = CommandResult),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Refused: the reason", body = ErrorBody)))]
pub async fn disarm(State(s): State<AppState>) -> Result<Json<CommandResult>, ApiError> {
    s.api
        .disarm()
        .map_err(|e| ApiError::Refused(e.to_string()))?;
    Ok(Json(command_result(s.api.as_ref())))
}

/// Starts the identification manoeuvres (surge steps, turning circles,
/// 20/20 zig-zag; amplitudes IDENT_* in `/api/gains`' `ident`), as
/// MAVLink's MAV_CMD_USER_1: GUIDED, open loop in thrust. Fence and
/// failsafes stay active; any mode change stops them.
#[utoipa::path(post, path = "/api/ident", tag = "vehicle",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Started", body = CommandResult),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Refused (disarmed, no position estimate, failsafe): the reason", body = ErrorBody)))]
pub async fn start_ident(State(s): State<AppState>) -> Result<Json<CommandResult>, ApiError> {
    s.api
        .start_ident()
        .map_err(|e| ApiError::Refused(e.to_string()))?;
    Ok(Json(command_result(s.api.as_ref())))
}

/// Changes mode, with the checks of MAVLink's DO_SET_MODE.
#[utoipa::path(put, path = "/api/mode", tag = "vehicle", request_body = ModeRequest,
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Mode changed", body = CommandResult),
        (status = 400, description = "Body is not JSON", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Refused: the reason", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 415, description = "Not application/json", body = ErrorBody),
        (status = 422, description = "Unknown mode or field", body = ErrorBody)))]
pub async fn put_mode(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<CommandResult>, ApiError> {
    require_json(&headers)?;
    let bytes = body_bytes(body, &s.config)?;
    let req: ModeRequest = parse_json(&bytes)?;
    s.api
        .set_mode(req.mode.into())
        .map_err(|e| ApiError::Refused(e.to_string()))?;
    Ok(Json(command_result(s.api.as_ref())))
}

/// Live telemetry as server-sent events: `status` events (a StatusSnapshot
/// as JSON, at most 10 per second) and `event` events (STATUSTEXT lines and
/// mission progress).
#[utoipa::path(get, path = "/api/telemetry", tag = "vehicle",
    responses((status = 200, description = "text/event-stream of `status` and `event` events",
        content_type = "text/event-stream", body = String)))]
pub async fn telemetry(State(s): State<AppState>) -> impl IntoResponse {
    Sse::new(crate::telemetry::stream(
        s.api.clone(),
        s.config.telemetry_hz,
        s.stop.clone(),
    ))
    .keep_alive(KeepAlive::default())
}

/// The last minute of status snapshots (vehicle time), oldest first: what
/// a dashboard draws before the live stream starts.
#[utoipa::path(get, path = "/api/telemetry/history", tag = "vehicle",
    responses((status = 200, description = "Status snapshots of the last 60 s, oldest first",
        body = Vec<StatusSnapshot>)))]
pub async fn telemetry_history(State(s): State<AppState>) -> Json<Vec<StatusSnapshot>> {
    Json(s.history.snapshots())
}

fn runs_dir(api: &dyn VehicleApi) -> Option<RunsDir> {
    api.runs_dir().map(RunsDir::new)
}

/// Past runs and their files (newest first).
#[utoipa::path(get, path = "/api/runs", tag = "runs",
    responses(
        (status = 200, description = "Runs", body = Vec<RunInfo>),
        (status = 500, description = "The runs directory cannot be read", body = ErrorBody)))]
pub async fn list_runs(State(s): State<AppState>) -> Result<Json<Vec<RunInfo>>, ApiError> {
    match runs_dir(s.api.as_ref()) {
        Some(d) => Ok(Json(
            tokio::task::spawn_blocking(move || d.list())
                .await
                .map_err(|e| ApiError::Internal(format!("listing runs: {e}")))??,
        )),
        None => Ok(Json(Vec::new())),
    }
}

/// One file of a run: CSV, .tlog, SVG, JSON. Names are plain names only:
/// anything else (`..`, `/`, a leading dot) is a 400. The `pattern` of both
/// path parameters is `runs::check_plain_name`'s rule (a router test holds
/// the two together).
#[utoipa::path(get, path = "/api/runs/{id}/{file}", tag = "runs",
    params(("id" = String, Path, description = "Run id (folder name)",
            pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$"),
        ("file" = String, Path, description = "File name, e.g. run.csv",
            pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$")),
    responses(
        (status = 200, description = "The file", content(
            (String = "text/csv"), (Vec<u8> = "application/octet-stream"),
            (String = "image/svg+xml"), (Object = "application/json"), (String = "text/plain"))),
        (status = 400, description = "Not a plain name", body = ErrorBody),
        (status = 404, description = "No such run or file", body = ErrorBody),
        (status = 500, description = "The file cannot be read", body = ErrorBody)))]
pub async fn run_file(
    State(s): State<AppState>,
    Path((id, file)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let dir = runs_dir(s.api.as_ref()).ok_or_else(|| ApiError::NotFound(format!("no run {id}")))?;
    let (path, ctype) = dir.locate(&id, &file)?;
    let f = tokio::fs::File::open(&path)
        .await
        .map_err(|e| ApiError::NotFound(format!("run {id} file {file}: {e}")))?;
    let stream = futures::stream::unfold(f, |mut f| async move {
        use tokio::io::AsyncReadExt;
        let mut buf = vec![0u8; 64 * 1024];
        match f.read(&mut buf).await {
            Ok(0) => None,
            Ok(n) => {
                buf.truncate(n);
                Some((Ok::<_, std::io::Error>(Bytes::from(buf)), f))
            }
            Err(e) => Some((Err(e), f)),
        }
    });
    let mut resp = Response::new(Body::from_stream(stream));
    let h = resp.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        header::HeaderValue::from_static(ctype),
    );
    // No Content-Length: the file of a run in progress may grow while sent.
    h.insert(
        header::CACHE_CONTROL,
        header::HeaderValue::from_static("no-cache"),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        header::HeaderValue::from_static("nosniff"),
    );
    if ctype == "image/svg+xml" {
        // SVG can carry script: never run it in our origin.
        h.insert(
            header::CONTENT_SECURITY_POLICY,
            header::HeaderValue::from_static(
                "default-src 'none'; style-src 'unsafe-inline'; sandbox",
            ),
        );
    }
    Ok(resp)
}
