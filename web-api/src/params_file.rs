//! `PUT /api/params/file`: a parameter file, as `usv tune` or a ground
//! station writes it, loaded over HTTP.
//!
//! The body is the file's text (MAVProxy `NAME VALUE`, ArduPilot
//! `NAME,VALUE` or QGroundControl's `.params`; the one parser,
//! `autopilot::param_text`). Every line goes through `Params::set_in_range`
//! on a copy of the gains in force (the path `usv --params` uses), then the
//! whole set through [`VehicleApi::set_gains`] (`Params::validate`, the
//! function MAVLink PARAM_SET uses). All or nothing: a bad line is a 422
//! naming the line and the parameter, and nothing is applied. Values are
//! taken as MAVLink's REAL32, as a ground station sending the file line by
//! line with PARAM_SET would give them.

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::extract::rejection::BytesRejection;
use axum::http::HeaderMap;

use crate::api::GainsRejection;
use crate::error::{ApiError, ErrorBody};
use crate::gains::invalid_gain;
use crate::routes::{AppState, body_bytes, media_type};

/// One parameter the file set.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct AppliedParam {
    /// 1-based line of the file.
    pub line: usize,
    /// MAVLink name.
    pub name: String,
    /// Value now in force.
    pub value: f64,
}

/// What a loaded file changed.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ParamsFileResult {
    /// Every parameter line, in file order.
    pub applied: Vec<AppliedParam>,
}

/// A 422 about line `line`: the message starts with it, `line` is set.
fn at_line(line: usize, e: ApiError) -> ApiError {
    match e {
        ApiError::Invalid(mut body) => {
            body.error = format!("line {line}: {}", body.error);
            body.line = Some(line);
            ApiError::Invalid(body)
        }
        other => other,
    }
}

/// Loads a parameter file: every line checked, then the whole set
/// validated and applied at once; on any error nothing changes.
#[utoipa::path(put, path = "/api/params/file", tag = "gains",
    request_body(content = String, content_type = "text/plain",
        description = "A parameter file: `NAME VALUE` lines (MAVProxy `param save`, `usv tune --out`), `NAME,VALUE` (ArduPilot .parm) or QGroundControl's .params; `#` comments"),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Every line applied", body = ParamsFileResult),
        (status = 400, description = "Body is not UTF-8 text", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 409, description = "Refused by the vehicle in its state", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 415, description = "Not text/plain", body = ErrorBody),
        (status = 422, description = "A line is malformed, names an unknown parameter or a value out of bounds, or the set fails validation; `line` and `parameter` say which; nothing applied", body = ErrorBody)))]
pub async fn put_params_file(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<ParamsFileResult>, ApiError> {
    match media_type(&headers) {
        None => {}
        Some(mt) if mt == "text/plain" || mt == "application/octet-stream" => {}
        Some(got) => {
            return Err(ApiError::UnsupportedMediaType {
                got,
                expected: "text/plain",
            });
        }
    }
    let bytes = body_bytes(body, &s.config)?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| ApiError::BadRequest(format!("the parameter file is not UTF-8 text: {e}")))?;
    let lines = autopilot::param_text::parse_lines(text).map_err(|e| {
        ApiError::Invalid(Box::new(ErrorBody {
            error: e.to_string(),
            code: "invalid_value".into(),
            line: Some(e.line),
            ..ErrorBody::default()
        }))
    })?;
    if lines.is_empty() {
        return Err(ApiError::invalid(
            "the parameter file has no parameter lines",
            None,
            Some("at least one `NAME VALUE` line".into()),
            None,
        ));
    }
    let api = s.api.as_ref();
    let mut next = api.gains();
    for l in &lines {
        next.set_in_range(&l.name, f64::from(l.value_f32))
            .map_err(|e| at_line(l.line, invalid_gain(&e)))?;
    }
    let now = match api.set_gains(next) {
        Ok(g) => g,
        Err(GainsRejection::Invalid(e)) => {
            // The set as a whole fails (a cross-check): blame the line that
            // set the named parameter, if the file set it.
            let err = invalid_gain(&e);
            let name = match &err {
                ApiError::Invalid(b) => b.parameter.clone(),
                _ => None,
            };
            return Err(
                match lines.iter().rev().find(|l| Some(&l.name) == name.as_ref()) {
                    Some(l) => at_line(l.line, err),
                    None => err,
                },
            );
        }
        Err(GainsRejection::Refused(e)) => return Err(ApiError::Refused(e.to_string())),
    };
    let applied = lines
        .iter()
        .map(|l| AppliedParam {
            line: l.line,
            name: l.name.clone(),
            value: now.get(&l.name).unwrap_or(f64::from(l.value_f32)),
        })
        .collect();
    Ok(Json(ParamsFileResult { applied }))
}
