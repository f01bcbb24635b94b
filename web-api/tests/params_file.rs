//! `PUT /api/params/file`: a parameter file loaded over HTTP, all or
//! nothing, each line through `Params::set_in_range`, errors naming the line
//! and the parameter. The vehicle is the real one
//! (`web_api::lockstep::LockstepVehicle`, the autopilot's own validation).

use axum::body::{Body, to_bytes};
use axum::http::{Method, Request, StatusCode, header};
use serde_json::Value;
use tower::ServiceExt;
use web_api::lockstep::LockstepVehicle;
use web_api::{ApiConfig, ApiToken, VehicleApi};

const TOKEN: &str = "test-token-0123456789";

async fn put(
    app: &axum::Router,
    token: Option<&str>,
    content_type: Option<&str>,
    body: &str,
) -> (StatusCode, Value) {
    let mut req = Request::builder()
        .method(Method::PUT)
        .uri("/api/params/file");
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    if let Some(ct) = content_type {
        req = req.header(header::CONTENT_TYPE, ct);
    }
    let resp = app
        .clone()
        .oneshot(req.body(Body::from(body.to_string())).unwrap())
        .await
        .unwrap();
    let status = resp.status();
    let bytes = to_bytes(resp.into_body(), 1 << 20).await.unwrap();
    let v = serde_json::from_slice(&bytes)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&bytes)));
    (status, v)
}

fn app() -> (axum::Router, std::sync::Arc<LockstepVehicle>) {
    let fake = LockstepVehicle::new(None);
    let cfg = ApiConfig::with_token(ApiToken::new(TOKEN).unwrap());
    (web_api::router(fake.clone(), cfg), fake)
}

#[tokio::test]
async fn a_usv_tune_file_applies_every_line_kd_pair_included() {
    let (app, fake) = app();
    // As `usv tune --out` writes it (MAVProxy form, a comment header).
    let text = "# usv tune: ida-pbc gains\nIDA_DELTA 0.7\nIDA_KD1 0.9\nIDA_KD2 0.9\n\
                OBS_ALPHA_U 2\nOBS_ALPHA_V 2\nOBS_ALPHA_R 2\n";
    let (status, body) = put(&app, Some(TOKEN), Some("text/plain"), text).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let names: Vec<&str> = body["applied"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "IDA_DELTA",
            "IDA_KD1",
            "IDA_KD2",
            "OBS_ALPHA_U",
            "OBS_ALPHA_V",
            "OBS_ALPHA_R"
        ]
    );
    assert_eq!(body["applied"][1]["line"], 3);
    let g = fake.gains();
    assert_eq!(g.get("IDA_KD1"), Some(f64::from(0.9_f32)));
    assert_eq!(g.get("IDA_KD2"), Some(f64::from(0.9_f32)));
    assert_eq!(g.get("IDA_DELTA"), Some(f64::from(0.7_f32)));
    assert_eq!(g.observer.alpha_r, 2.0);
    // QGroundControl's export loads too.
    let qgc = "# Onboard parameters\n1\t1\tIDA_DELTA\t0.8\t9\n";
    let (status, body) = put(&app, Some(TOKEN), None, qgc).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(fake.gains().get("IDA_DELTA"), Some(f64::from(0.8_f32)));
}

#[tokio::test]
async fn a_bad_line_is_a_422_naming_line_and_parameter_and_nothing_changes() {
    let (app, fake) = app();
    let before = fake.gains();
    for (text, line, parameter) in [
        // Out of range on line 3, after two good lines: none of them applied.
        (
            "IDA_DELTA 0.7\nOBS_ALPHA_U 2\nIDA_KD1 99\n",
            3,
            Some("IDA_KD1"),
        ),
        // Unknown name.
        ("IDA_DELTA 0.7\nNOT_A_PARAM 1\n", 2, Some("NOT_A_PARAM")),
        // Not a parameter line.
        ("IDA_DELTA 0.7\n\nIDA_KD1 = 1\n", 3, None),
        // In range alone, but the set fails the sampled-data/pole check: S22_u
        // at -1e5 N s/m is far past 2 m11 / Ts at 50 Hz.
        ("IDA_DELTA 0.7\nIDA_S22_U -100000\n", 2, Some("IDA_S22_U")),
    ] {
        let (status, body) = put(&app, Some(TOKEN), Some("text/plain"), text).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{text}: {body}");
        assert_eq!(body["line"], line, "{text}: {body}");
        let msg = body["error"].as_str().unwrap();
        assert!(msg.starts_with(&format!("line {line}")), "{msg}");
        if let Some(p) = parameter {
            assert!(msg.contains(p), "{msg}");
        }
        assert_eq!(fake.gains(), before, "{text}: nothing applied");
    }
}

#[tokio::test]
async fn auth_media_type_and_empty_files_are_refused() {
    let (app, _) = app();
    let (status, _) = put(&app, None, Some("text/plain"), "IDA_DELTA 0.7\n").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let (status, _) = put(&app, Some(TOKEN), Some("application/json"), "{}").await;
    assert_eq!(status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let (status, body) = put(&app, Some(TOKEN), Some("text/plain"), "# only a comment\n").await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
}

#[test]
fn the_endpoint_is_in_the_openapi_document() {
    let doc = serde_json::to_value(web_api::openapi()).unwrap();
    assert!(
        doc["paths"]["/api/params/file"]["put"].is_object(),
        "{}",
        doc["paths"]
    );
}
