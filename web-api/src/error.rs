//! The one error type of the API and its JSON body.
//!
//! Every failure a client can cause is a 4xx with a body
//! `{"error": "...", "code": "...", "field": "...", ...}`; the optional
//! members say which field, row, bound and value were wrong. A 5xx only ever
//! means a fault of the server itself (a run file that cannot be read).

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// JSON body of every error response.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    /// What went wrong, in words, for a person.
    pub error: String,
    /// Machine-readable class: `invalid_value`, `invalid_json`,
    /// `unauthorized`, `payload_too_large`, `unsupported_media_type`,
    /// `refused`, `not_found`, `bad_path`, `internal`.
    pub code: String,
    /// JSON path of the offending field (`kd_surge`, `samples[3].t`,
    /// `center.north`), when one field is to blame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// The MAVLink parameter name of that field (`IDA_KD1`), for gains.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameter: Option<String>,
    /// The bound the value broke, in words (`in (0, 50]`, `<= 3.08 m/s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bound: Option<String>,
    /// The offending value as it was received or computed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<serde_json::Value>,
    /// 0-based index of the offending sample or waypoint, when a list entry
    /// is to blame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub row: Option<usize>,
    /// 1-based line of an uploaded CSV document (the header is line 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub line: Option<usize>,
}

/// Everything a handler can fail with; each maps to one status code.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ApiError {
    /// A value is malformed or outside its bounds (422).
    #[error("{}", .0.error)]
    Invalid(Box<ErrorBody>),
    /// The body is not syntactically valid JSON/CSV (400).
    #[error("{0}")]
    BadRequest(String),
    /// No or wrong bearer token on a state-changing request (401).
    #[error("missing or wrong bearer token")]
    Unauthorized,
    /// The vehicle refused a command in its present state (409).
    #[error("{0}")]
    Refused(String),
    /// Nothing under that name (404).
    #[error("{0}")]
    NotFound(String),
    /// A path segment that is not a plain file name (400, no traversal).
    #[error("{field} `{value}` is not a plain name")]
    BadPath {
        /// `id` or `file`.
        field: &'static str,
        /// The segment as received.
        value: String,
    },
    /// Body larger than the configured limit (413).
    #[error("request body larger than {limit_bytes} bytes")]
    PayloadTooLarge {
        /// The configured limit, bytes.
        limit_bytes: usize,
    },
    /// A Content-Type the endpoint does not take (415).
    #[error("unsupported Content-Type `{got}`: send {expected}")]
    UnsupportedMediaType {
        /// The Content-Type header as received.
        got: String,
        /// What the endpoint takes.
        expected: &'static str,
    },
    /// A fault on the server side (500): never caused by client input.
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    /// A 422 naming `field`, with the broken `bound` and the `value`.
    pub fn invalid(
        message: impl Into<String>,
        field: Option<String>,
        bound: Option<String>,
        value: Option<serde_json::Value>,
    ) -> Self {
        Self::Invalid(Box::new(ErrorBody {
            error: message.into(),
            code: "invalid_value".into(),
            field,
            bound,
            value,
            ..ErrorBody::default()
        }))
    }

    /// HTTP status of this error.
    pub fn status(&self) -> StatusCode {
        match self {
            Self::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            Self::BadRequest(_) | Self::BadPath { .. } => StatusCode::BAD_REQUEST,
            Self::Unauthorized => StatusCode::UNAUTHORIZED,
            Self::Refused(_) => StatusCode::CONFLICT,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType { .. } => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The JSON body of this error.
    pub fn body(&self) -> ErrorBody {
        let plain = |code: &str| ErrorBody {
            error: self.to_string(),
            code: code.into(),
            ..ErrorBody::default()
        };
        match self {
            Self::Invalid(b) => (**b).clone(),
            Self::BadRequest(_) => plain("invalid_json"),
            Self::Unauthorized => plain("unauthorized"),
            Self::Refused(_) => plain("refused"),
            Self::NotFound(_) => plain("not_found"),
            Self::BadPath { field, value } => ErrorBody {
                field: Some((*field).into()),
                value: Some(serde_json::Value::String(value.clone())),
                ..plain("bad_path")
            },
            Self::PayloadTooLarge { limit_bytes } => ErrorBody {
                bound: Some(format!("<= {limit_bytes} bytes")),
                ..plain("payload_too_large")
            },
            Self::UnsupportedMediaType { got, .. } => ErrorBody {
                field: Some("Content-Type".into()),
                value: Some(serde_json::Value::String(got.clone())),
                ..plain("unsupported_media_type")
            },
            Self::Internal(_) => plain("internal"),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let Self::Internal(msg) = &self {
            tracing::error!("web-api internal error: {msg}");
        }
        let mut resp = (self.status(), axum::Json(self.body())).into_response();
        if matches!(self, Self::Unauthorized) {
            resp.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        resp
    }
}

/// Turns a serde error located by `serde_path_to_error` into a 422 (wrong
/// type, unknown or missing field) or a 400 (not JSON at all).
pub(crate) fn from_json_error(err: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    let path = err.path().to_string();
    let inner = err.into_inner();
    match inner.classify() {
        serde_json::error::Category::Syntax | serde_json::error::Category::Eof => {
            ApiError::BadRequest(format!("body is not valid JSON: {inner}"))
        }
        serde_json::error::Category::Io => ApiError::BadRequest(inner.to_string()),
        serde_json::error::Category::Data => {
            // For an unknown field the path already ends with it; for a
            // missing one it is the enclosing object.
            let field = missing_or_unknown_field(&inner.to_string())
                .map(|f| {
                    if path == "." {
                        f
                    } else if path == f || path.ends_with(&format!(".{f}")) {
                        path.clone()
                    } else {
                        format!("{path}.{f}")
                    }
                })
                .or_else(|| (path != ".").then_some(path.clone()));
            ApiError::invalid(inner.to_string(), field, None, None)
        }
    }
}

/// serde names a missing/unknown field only in its message (`missing field
/// `x``, `unknown field `x``): pull the name out so the body can name it.
fn missing_or_unknown_field(message: &str) -> Option<String> {
    for prefix in ["missing field `", "unknown field `"] {
        if let Some(rest) = message.strip_prefix(prefix) {
            return rest.split('`').next().map(str::to_owned);
        }
    }
    None
}

/// Parses JSON `bytes` into `T`, naming the offending field on failure.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(from_json_error)?;
    // Trailing garbage after the value is a syntax error, not a silent accept.
    de.end()
        .map_err(|e| ApiError::BadRequest(format!("body is not valid JSON: {e}")))?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Probe {
        a: f64,
        inner: Inner,
    }
    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        b: f64,
    }

    fn field_of(e: ApiError) -> Option<String> {
        e.body().field
    }

    #[test]
    fn wrong_type_names_the_nested_field() {
        let e = parse_json::<Probe>(br#"{"a":1,"inner":{"b":"x"}}"#).unwrap_err();
        assert_eq!(e.status(), StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(field_of(e).as_deref(), Some("inner.b"));
    }

    #[test]
    fn missing_field_is_named() {
        let e = parse_json::<Probe>(br#"{"inner":{"b":1}}"#).unwrap_err();
        assert_eq!(field_of(e).as_deref(), Some("a"));
    }

    #[test]
    fn unknown_nested_field_is_named() {
        let e = parse_json::<Probe>(br#"{"a":1,"inner":{"b":1,"c":2}}"#).unwrap_err();
        assert_eq!(field_of(e).as_deref(), Some("inner.c"));
    }

    #[test]
    fn syntax_error_is_400() {
        let e = parse_json::<Probe>(b"{\"a\":").unwrap_err();
        assert_eq!(e.status(), StatusCode::BAD_REQUEST);
        let e = parse_json::<Probe>(br#"{"a":1,"inner":{"b":1}} x"#).unwrap_err();
        assert_eq!(e.status(), StatusCode::BAD_REQUEST);
    }
}
