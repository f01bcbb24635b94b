//! Router tests: every endpoint with good input, bad input (each 422 names
//! the field), auth (401), the body limit (413), path traversal and SSE.
//! The vehicle is the real `autopilot::vehicle::Vehicle` behind the adapter
//! `usv` serves (`web_api::lockstep::LockstepVehicle`: a kinematic boat for
//! a plant, time advanced only by the test).

use std::sync::Arc;

use autopilot::nav::{InitStage, NavHealth};
use autopilot::vehicle::NavStatus;
use axum::Router;
use axum::body::{Body, to_bytes};
use axum::http::{Method, Request, StatusCode, header};
use futures::StreamExt;
use serde_json::{Value, json};
use tower::ServiceExt;
use web_api::lockstep::LockstepVehicle;
use web_api::{ApiConfig, ApiToken, VehicleApi};

const TOKEN: &str = "test-token-0123456789";
const RUN: &str = "2026-12-13T16-00-00";

struct Fixture {
    app: Router,
    vehicle: Arc<LockstepVehicle>,
    _dir: tempfile::TempDir,
}

fn fixture_with(config: impl FnOnce(&mut ApiConfig)) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let run = runs.join(RUN);
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("run.csv"), "t,north,east\n0,0,0\n").unwrap();
    std::fs::write(run.join("session.tlog"), [0xfdu8, 1, 2, 3]).unwrap();
    std::fs::write(
        run.join("trajectory.svg"),
        "<svg xmlns='http://www.w3.org/2000/svg'/>",
    )
    .unwrap();
    std::fs::write(dir.path().join("secret.csv"), "do not serve").unwrap();
    let vehicle = LockstepVehicle::new(Some(runs));
    let mut cfg = ApiConfig::with_token(ApiToken::new(TOKEN).unwrap());
    config(&mut cfg);
    let app = web_api::router(vehicle.clone(), cfg);
    Fixture {
        app,
        vehicle,
        _dir: dir,
    }
}

fn fixture() -> Fixture {
    fixture_with(|_| {})
}

struct Resp {
    status: StatusCode,
    headers: axum::http::HeaderMap,
    bytes: Vec<u8>,
}

impl Resp {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.bytes)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.bytes)))
    }
    fn content_type(&self) -> &str {
        self.headers
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
    }
}

async fn send(
    app: &Router,
    method: Method,
    uri: &str,
    token: Option<&str>,
    content_type: Option<&str>,
    body: impl Into<Body>,
) -> Resp {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    if let Some(ct) = content_type {
        req = req.header(header::CONTENT_TYPE, ct);
    }
    let resp = app
        .clone()
        .oneshot(req.body(body.into()).unwrap())
        .await
        .unwrap();
    let status = resp.status();
    let headers = resp.headers().clone();
    let bytes = to_bytes(resp.into_body(), 64 << 20).await.unwrap().to_vec();
    Resp {
        status,
        headers,
        bytes,
    }
}

async fn get(app: &Router, uri: &str) -> Resp {
    send(app, Method::GET, uri, None, None, Body::empty()).await
}

async fn json_req(app: &Router, method: Method, uri: &str, body: &Value) -> Resp {
    send(
        app,
        method,
        uri,
        Some(TOKEN),
        Some("application/json"),
        body.to_string(),
    )
    .await
}

/// Asserts a 422 whose body names `field`.
fn assert_422_names(r: &Resp, field: &str) -> Value {
    assert_eq!(
        r.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{}",
        String::from_utf8_lossy(&r.bytes)
    );
    let b = r.json();
    assert_eq!(b["code"], "invalid_value", "{b}");
    assert_eq!(b["field"], field, "{b}");
    assert!(b["error"].as_str().is_some_and(|s| !s.is_empty()), "{b}");
    b
}

// ------------------------------------------------------------------ status

#[tokio::test]
async fn status_is_open_and_complete() {
    let f = fixture();
    let r = get(&f.app, "/api/status").await;
    assert_eq!(r.status, StatusCode::OK);
    let b = r.json();
    assert_eq!(b["mode"], "MANUAL");
    assert_eq!(b["armed"], false);
    assert_eq!(b["estimate"]["north_m"], 2.0);
    // lat/lon of (2 m N, -4 m E) of home at 59.9 N: within 1e-4 deg of home.
    let lat = b["estimate"]["lat_deg"].as_f64().unwrap();
    assert!((lat - 59.9).abs() < 1e-4 && lat > 59.9, "{lat}");
    for key in [
        "tracking_error",
        "disturbance",
        "thrust",
        "failsafes",
        "link",
        "reference",
    ] {
        assert!(b.get(key).is_some(), "{key} missing: {b}");
    }
}

#[tokio::test]
async fn map_lists_hull_shore_and_fence() {
    let f = fixture();
    let b = get(&f.app, "/api/map").await.json();
    assert_eq!(b["hull_length_m"], 1.5);
    assert_eq!(b["shore"][0]["closed"], true);
    assert_eq!(b["fence"][0]["kind"], "polygon");
}

// ------------------------------------------------------------------ auth

#[tokio::test]
async fn state_changes_without_token_are_401() {
    let f = fixture();
    let cases: &[(Method, &str)] = &[
        (Method::PUT, "/api/gains"),
        (Method::PATCH, "/api/gains"),
        (Method::PUT, "/api/trajectory"),
        (Method::POST, "/api/trajectory/start"),
        (Method::POST, "/api/arm"),
        (Method::POST, "/api/disarm"),
        (Method::PUT, "/api/mode"),
    ];
    for (m, uri) in cases {
        for token in [None, Some("wrong-token"), Some("")] {
            let r = send(
                &f.app,
                m.clone(),
                uri,
                token,
                Some("application/json"),
                "{}",
            )
            .await;
            assert_eq!(
                r.status,
                StatusCode::UNAUTHORIZED,
                "{m} {uri} token {token:?}"
            );
            assert_eq!(r.json()["code"], "unauthorized");
            assert_eq!(r.headers[header::WWW_AUTHENTICATE], "Bearer");
        }
    }
    // Nothing happened.
    assert!(!f.vehicle.status().armed);
}

#[tokio::test]
async fn basic_auth_scheme_is_401() {
    let f = fixture();
    let req = Request::post("/api/arm")
        .header(header::AUTHORIZATION, format!("Basic {TOKEN}"))
        .body(Body::empty())
        .unwrap();
    let r = f.app.clone().oneshot(req).await.unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
}

// ------------------------------------------------------------------ gains

#[tokio::test]
async fn gains_get_put_round_trip() {
    let f = fixture();
    let mut g = get(&f.app, "/api/gains").await.json();
    let shipped = web_api::gains::Gains::default().ida_pbc;
    assert_eq!(g["ida_pbc"]["kd1"], shipped.kd1);
    g["observer"]["alpha_u"] = json!(3.0);
    let r = json_req(&f.app, Method::PUT, "/api/gains", &g).await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.bytes)
    );
    assert_eq!(r.json()["observer"]["alpha_u"], 3.0);
    assert_eq!(f.vehicle.gains().observer.alpha_u, 3.0);
}

#[tokio::test]
async fn gains_put_out_of_range_names_field_bound_value_and_changes_nothing() {
    let f = fixture();
    let before = f.vehicle.gains();
    let mut g = get(&f.app, "/api/gains").await.json();
    g["observer"]["alpha_v"] = json!(5000.0);
    g["observer"]["alpha_u"] = json!(3.0);
    let r = json_req(&f.app, Method::PUT, "/api/gains", &g).await;
    let b = assert_422_names(&r, "observer.alpha_v");
    assert_eq!(b["parameter"], "OBS_ALPHA_V");
    assert_eq!(b["bound"], "[0, 1000]");
    assert_eq!(b["value"], 5000.0);
    assert_eq!(
        f.vehicle.gains(),
        before,
        "a refused set must change nothing"
    );
}

#[tokio::test]
async fn gains_put_with_a_member_left_out_is_refused_naming_it() {
    let f = fixture();
    let before = f.vehicle.gains();
    let mut g = get(&f.app, "/api/gains").await.json();
    g["ida_pbc"].as_object_mut().unwrap().remove("delta_m");
    g["observer"]["alpha_u"] = json!(3.0);
    let r = json_req(&f.app, Method::PUT, "/api/gains", &g).await;
    assert_422_names(&r, "ida_pbc.delta_m");
    assert_eq!(f.vehicle.gains(), before);
}

#[tokio::test]
async fn gains_patch_changes_only_the_given_member() {
    let f = fixture();
    let before = f.vehicle.gains();
    let r = json_req(
        &f.app,
        Method::PATCH,
        "/api/gains",
        &json!({"mission": {"wp_radius_m": 2.5}}),
    )
    .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.bytes)
    );
    let after = f.vehicle.gains();
    assert_eq!(after.mission.wp_radius_m, 2.5);
    let mut expect = before;
    expect.mission.wp_radius_m = 2.5;
    assert_eq!(after, expect);
}

#[tokio::test]
async fn gains_patch_cross_check_refusal_names_the_parameter() {
    let f = fixture();
    // Kd1 != Kd2 breaks the H_d argument (eq. 40): refused naming IDA_KD2.
    let r = json_req(
        &f.app,
        Method::PATCH,
        "/api/gains",
        &json!({"ida_pbc": {"kd2": 2.0}}),
    )
    .await;
    let b = assert_422_names(&r, "ida_pbc.kd2");
    assert_eq!(b["parameter"], "IDA_KD2");
    assert_eq!(b["value"], 2.0);
    assert_eq!(
        f.vehicle.gains().ida_pbc.kd2,
        web_api::gains::Gains::default().ida_pbc.kd2
    );
}

#[tokio::test]
async fn gains_patch_unstable_yaw_gain_names_the_stable_range() {
    let f = fixture();
    // Pole 1 + S22_r Ts / m33 at 50 Hz with m33 = 44.5: S22_r = -5000 gives
    // 1 - 100/44.5 = -1.25, outside (-1, 1): stable range is (-4450, 0).
    let r = json_req(
        &f.app,
        Method::PATCH,
        "/api/gains",
        &json!({"ida_pbc": {"s22_r": -5000.0}}),
    )
    .await;
    let b = assert_422_names(&r, "ida_pbc.s22_r");
    assert!(b["bound"].as_str().unwrap().contains("-4450.0"), "{b}");
}

#[tokio::test]
async fn gains_patch_unknown_member_is_named() {
    let f = fixture();
    let r = json_req(
        &f.app,
        Method::PATCH,
        "/api/gains",
        &json!({"ida_pbc": {"kd9": 1.0}}),
    )
    .await;
    assert_422_names(&r, "ida_pbc.kd9");
}

#[tokio::test]
async fn gains_patch_wrong_type_is_named() {
    let f = fixture();
    let r = json_req(
        &f.app,
        Method::PATCH,
        "/api/gains",
        &json!({"observer": {"alpha_u": "fast"}}),
    )
    .await;
    assert_422_names(&r, "observer.alpha_u");
}

#[tokio::test]
async fn gains_patch_must_be_an_object() {
    let f = fixture();
    let r = json_req(&f.app, Method::PATCH, "/api/gains", &json!([1, 2])).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
}

#[tokio::test]
async fn gains_put_bad_json_is_400_and_wrong_type_415() {
    let f = fixture();
    let r = send(
        &f.app,
        Method::PUT,
        "/api/gains",
        Some(TOKEN),
        Some("application/json"),
        "{\"mission\":",
    )
    .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    assert_eq!(r.json()["code"], "invalid_json");
    let r = send(
        &f.app,
        Method::PUT,
        "/api/gains",
        Some(TOKEN),
        Some("text/plain"),
        "{}",
    )
    .await;
    assert_eq!(r.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    assert_eq!(r.json()["field"], "Content-Type");
}

// ------------------------------------------------------------------ trajectory

fn bow() -> Value {
    json!({"kind":"bow","amplitude_m":5,"period_s":40,"center":{"north":0,"east":5}})
}

#[tokio::test]
async fn trajectory_upload_is_pending_until_started() {
    let f = fixture();
    let r = json_req(&f.app, Method::PUT, "/api/trajectory", &bow()).await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.bytes)
    );
    let v = get(&f.app, "/api/trajectory").await.json();
    assert!(v["active"].is_null(), "upload must not start: {v}");
    assert_eq!(v["pending"]["kind"], "bow");
    assert_eq!(v["pending"]["period_s"], 40.0);
    let preview = v["pending"]["preview"].as_array().unwrap();
    assert_eq!(preview.len(), 400);
    // eq. 48 at t = 0: (c_n, c_e) = (0, 5); at T/4: north = A = 5, east = 5 - A sin(pi) = 5.
    assert!((preview[0]["north_m"].as_f64().unwrap()).abs() < 1e-9);
    assert!((preview[0]["east_m"].as_f64().unwrap() - 5.0).abs() < 1e-9);
    let r = send(
        &f.app,
        Method::POST,
        "/api/trajectory/start",
        Some(TOKEN),
        None,
        Body::empty(),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK);
    let v = r.json();
    assert_eq!(v["active"]["kind"], "bow");
    assert!(v["pending"].is_null());
    assert_eq!(v["active"]["spec"]["amplitude_m"], 5.0);
}

#[tokio::test]
async fn second_upload_does_not_disturb_the_active_trajectory() {
    let f = fixture();
    json_req(&f.app, Method::PUT, "/api/trajectory?start=true", &bow()).await;
    let circle = json!({"kind":"circle","radius_m":10,"period_s":60});
    let r = json_req(&f.app, Method::PUT, "/api/trajectory", &circle).await;
    assert_eq!(r.status, StatusCode::OK);
    let v = r.json();
    assert_eq!(v["active"]["kind"], "bow");
    assert_eq!(v["pending"]["kind"], "circle");
}

#[tokio::test]
async fn start_without_pending_is_409() {
    let f = fixture();
    let r = send(
        &f.app,
        Method::POST,
        "/api/trajectory/start",
        Some(TOKEN),
        None,
        Body::empty(),
    )
    .await;
    assert_eq!(r.status, StatusCode::CONFLICT);
    assert!(
        r.json()["error"]
            .as_str()
            .unwrap()
            .contains("no trajectory uploaded")
    );
}

#[tokio::test]
async fn every_contract_shape_is_accepted() {
    let f = fixture();
    for spec in [
        bow(),
        json!({"kind":"circle","radius_m":10,"period_s":60,"center":{"north":0,"east":0}}),
        json!({"kind":"lissajous","amplitude_north_m":5,"amplitude_east_m":5,"period_north_s":40,"period_east_s":20}),
        json!({"kind":"line","from":{"north":0,"east":0},"to":{"north":20,"east":0},"speed_m_s":1.0}),
        json!({"kind":"waypoints","speed_m_s":1.0,"points":[{"north":0,"east":0},{"north":10,"east":0},{"north":10,"east":10}]}),
        json!({"kind":"waypoints","speed_m_s":1.0,"points":[{"lat":59.9,"lon":10.7},{"lat":59.9001,"lon":10.7}]}),
        json!({"kind":"samples","samples":[{"t":0,"north":0,"east":0},{"t":10,"north":5,"east":0},{"t":20,"north":5,"east":5}]}),
    ] {
        let r = json_req(&f.app, Method::PUT, "/api/trajectory", &spec).await;
        assert_eq!(
            r.status,
            StatusCode::OK,
            "{spec}: {}",
            String::from_utf8_lossy(&r.bytes)
        );
        assert_eq!(r.json()["pending"]["kind"], spec["kind"]);
    }
}

#[tokio::test]
async fn trajectory_csv_is_accepted() {
    let f = fixture();
    let csv = "t,north,east\n0,0,0\n10,5,0\n20,5,5\n30,0,5\n";
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("text/csv"),
        csv,
    )
    .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.bytes)
    );
    let v = r.json();
    assert_eq!(v["pending"]["kind"], "samples");
    assert_eq!(v["pending"]["duration_s"], 30.0);
    let p = v["pending"]["preview"].as_array().unwrap();
    // The spline passes through the samples: last preview point is row 3.
    let last = p.last().unwrap();
    assert!((last["north_m"].as_f64().unwrap()).abs() < 1e-9);
    assert!((last["east_m"].as_f64().unwrap() - 5.0).abs() < 1e-9);
}

#[tokio::test]
async fn csv_with_decreasing_time_names_row_field_and_line() {
    let f = fixture();
    let csv = "t,north,east\n0,0,0\n10,1,0\n# comment\n5,2,0\n";
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("text/csv; charset=utf-8"),
        csv,
    )
    .await;
    let b = assert_422_names(&r, "samples[2].t");
    assert_eq!(b["row"], 2);
    assert_eq!(b["line"], 5);
    assert_eq!(b["value"], 5.0);
}

#[tokio::test]
async fn csv_with_nan_names_the_cell() {
    let f = fixture();
    let csv = "t,north,east\n0,0,0\n1,NaN,0\n";
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("text/csv"),
        csv,
    )
    .await;
    let b = assert_422_names(&r, "samples[1].north");
    assert_eq!(b["row"], 1);
    assert_eq!(b["line"], 3);
    assert_eq!(b["value"], "NaN");
}

#[tokio::test]
async fn csv_with_bad_header_names_line_1() {
    let f = fixture();
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("text/csv"),
        "time,x,y\n0,0,0\n",
    )
    .await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.json()["line"], 1);
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("text/csv"),
        "t,north,east\n0,abc,0\n",
    )
    .await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.json()["line"], 2);
}

#[tokio::test]
async fn too_fast_samples_name_the_sample_and_the_limit() {
    let f = fixture();
    // 100 m in 1 s is 100 m/s, far above SPEED_MAX = 2.5 m/s.
    let spec = json!({"kind":"samples","samples":[
        {"t":0,"north":0,"east":0},{"t":10,"north":1,"east":0},{"t":11,"north":101,"east":0},{"t":20,"north":102,"east":0}]});
    let r = json_req(&f.app, Method::PUT, "/api/trajectory", &spec).await;
    assert_eq!(
        r.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{}",
        String::from_utf8_lossy(&r.bytes)
    );
    let b = r.json();
    // The jump is between rows 1 and 2; the C2 spline's support is global,
    // so the first interval over the limit may be the one before it.
    let row = b["row"].as_u64().unwrap();
    assert!(row <= 2, "the offending interval is at most rows 2..3: {b}");
    assert!(b["field"].as_str().unwrap().starts_with("samples"), "{b}");
    assert!(b["bound"].as_str().unwrap().contains("2.5 m/s"), "{b}");
    assert!(b["value"].as_f64().unwrap() > 2.5, "{b}");
    assert!(get(&f.app, "/api/trajectory").await.json()["pending"].is_null());
}

#[tokio::test]
async fn infeasible_bow_names_the_limit() {
    let f = fixture();
    // The paper's full-speed bow: A = 5, T = 20 -> peak east speed 4 pi A / T = 3.14 m/s > 2.5.
    let spec = json!({"kind":"bow","amplitude_m":5,"period_s":20});
    let r = json_req(&f.app, Method::PUT, "/api/trajectory", &spec).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    let b = r.json();
    assert!(b["bound"].as_str().unwrap().contains("2.5"), "{b}");
    assert!(b["value"].as_f64().unwrap() > 3.0, "{b}");
}

#[tokio::test]
async fn bad_trajectory_fields_are_named() {
    let f = fixture();
    let cases = [
        (
            json!({"kind":"bow","amplitude_m":-1,"period_s":40}),
            "amplitude_m",
        ),
        (
            json!({"kind":"bow","amplitude_m":5,"period_s":40,"center":{"north":"x","east":0}}),
            "center.north",
        ),
        (
            json!({"kind":"bow","amplitude_m":5,"period_s":40,"colour":"red"}),
            "colour",
        ),
        (json!({"kind":"samples","samples":[]}), "samples"),
        (
            json!({"kind":"waypoints","speed_m_s":1.0,"points":[{"north":0,"east":0}]}),
            "points",
        ),
        (
            json!({"kind":"line","from":{"north":0,"east":0},"to":{"north":0,"east":0},"speed_m_s":1}),
            "to",
        ),
        (
            json!({"kind":"samples","samples":[{"t":0,"north":0,"east":0},{"t":0,"north":1,"east":0}]}),
            "samples[1].t",
        ),
    ];
    for (spec, field) in cases {
        let r = json_req(&f.app, Method::PUT, "/api/trajectory", &spec).await;
        assert_422_names(&r, field);
    }
}

#[tokio::test]
async fn unknown_kind_is_422() {
    let f = fixture();
    let r = json_req(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        &json!({"kind":"spiral"}),
    )
    .await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
}

#[tokio::test]
async fn bad_start_flag_is_named() {
    let f = fixture();
    let r = json_req(&f.app, Method::PUT, "/api/trajectory?start=maybe", &bow()).await;
    assert_422_names(&r, "start");
}

#[tokio::test]
async fn trajectory_other_content_type_is_415() {
    let f = fixture();
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("application/xml"),
        "<x/>",
    )
    .await;
    assert_eq!(r.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
}

#[tokio::test]
async fn body_over_the_limit_is_413() {
    let f = fixture_with(|c| c.max_body_bytes = 1024);
    let mut csv = String::from("t,north,east\n");
    for i in 0..200 {
        csv.push_str(&format!("{i},{},0\n", 0.1 * i as f64));
    }
    assert!(csv.len() > 1024);
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("text/csv"),
        csv,
    )
    .await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
    let b = r.json();
    assert_eq!(b["code"], "payload_too_large");
    assert_eq!(b["bound"], "<= 1024 bytes");
    let r = json_req(
        &f.app,
        Method::PUT,
        "/api/gains",
        &json!({"pad": "x".repeat(2000)}),
    )
    .await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
}

#[tokio::test]
async fn default_limit_takes_a_large_csv() {
    // 20 000 rows at 0.5 m/s is about 500 kB, well under the 2 MiB default.
    let f = fixture();
    let mut csv = String::from("t,north,east\n");
    for i in 0..20_000 {
        csv.push_str(&format!("{i},{:.3},0\n", 0.5 * (i as f64)));
    }
    let r = send(
        &f.app,
        Method::PUT,
        "/api/trajectory",
        Some(TOKEN),
        Some("text/csv"),
        csv,
    )
    .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.bytes)
    );
}

// ------------------------------------------------------------------ arm, mode

#[tokio::test]
async fn arm_and_disarm() {
    let f = fixture();
    let r = send(
        &f.app,
        Method::POST,
        "/api/arm",
        Some(TOKEN),
        None,
        Body::empty(),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.json()["armed"], true);
    let r = send(
        &f.app,
        Method::POST,
        "/api/disarm",
        Some(TOKEN),
        None,
        Body::empty(),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.json()["armed"], false);
}

#[tokio::test]
async fn refused_arm_is_409_with_the_reason_and_force_overrides() {
    let f = fixture();
    // The estimator has no GNSS fix yet: the vehicle's own arming check refuses.
    f.vehicle.set_nav(NavStatus {
        health: Some(NavHealth::Initialising {
            waiting_for: InitStage::GnssFix,
        }),
        position_std_m: None,
    });
    let r = send(
        &f.app,
        Method::POST,
        "/api/arm",
        Some(TOKEN),
        None,
        Body::empty(),
    )
    .await;
    assert_eq!(r.status, StatusCode::CONFLICT);
    let b = r.json();
    assert_eq!(b["code"], "refused");
    assert_eq!(
        b["error"],
        "PreArm: estimator not healthy: nav init: waiting for GNSS fix"
    );
    assert!(!f.vehicle.status().armed);
    let r = json_req(&f.app, Method::POST, "/api/arm", &json!({"force": true})).await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(f.vehicle.status().armed);
}

#[tokio::test]
async fn arm_with_unknown_member_is_named() {
    let f = fixture();
    let r = json_req(&f.app, Method::POST, "/api/arm", &json!({"forse": true})).await;
    assert_422_names(&r, "forse");
}

#[tokio::test]
async fn mode_change_and_refusal() {
    let f = fixture();
    let r = json_req(&f.app, Method::PUT, "/api/mode", &json!({"mode":"HOLD"})).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.json()["mode"], "HOLD");
    let r = json_req(&f.app, Method::PUT, "/api/mode", &json!({"mode":"AUTO"})).await;
    assert_eq!(r.status, StatusCode::CONFLICT);
    assert!(
        r.json()["error"]
            .as_str()
            .unwrap()
            .contains("Mode change to AUTO failed: no mission")
    );
    assert_eq!(f.vehicle.status().mode, web_api::dto::ModeName::Hold);
}

#[tokio::test]
async fn unknown_mode_is_named() {
    let f = fixture();
    let r = json_req(&f.app, Method::PUT, "/api/mode", &json!({"mode":"ACRO"})).await;
    assert_422_names(&r, "mode");
    let r = json_req(&f.app, Method::PUT, "/api/mode", &json!({})).await;
    assert_422_names(&r, "mode");
}

#[tokio::test]
async fn auto_tracks_the_started_trajectory() {
    let f = fixture();
    json_req(&f.app, Method::PUT, "/api/trajectory?start=true", &bow()).await;
    send(
        &f.app,
        Method::POST,
        "/api/arm",
        Some(TOKEN),
        None,
        Body::empty(),
    )
    .await;
    let r = json_req(&f.app, Method::PUT, "/api/mode", &json!({"mode":"AUTO"})).await;
    assert_eq!(r.status, StatusCode::OK);
    let start = f.vehicle.status().estimate.unwrap();
    for _ in 0..50 {
        f.vehicle.step(0.1);
    }
    let s = get(&f.app, "/api/status").await.json();
    let moved = (s["estimate"]["north_m"].as_f64().unwrap() - start.north_m)
        .hypot(s["estimate"]["east_m"].as_f64().unwrap() - start.east_m);
    assert!(
        moved > 1.0,
        "the boat closes on the reference: moved {moved} m"
    );
    // The vehicle builds the plan on the first tick after the start
    // (t = 0.1 s): 5 s later it is 4.9 s into the trajectory.
    assert_eq!(
        s["reference"]["t_s"].as_f64().map(|t| (t * 10.0).round()),
        Some(49.0)
    );
}

// ------------------------------------------------------------------ runs

#[tokio::test]
async fn runs_are_listed_and_files_served_with_their_type() {
    let f = fixture();
    let b = get(&f.app, "/api/runs").await.json();
    assert_eq!(b[0]["id"], RUN);
    assert_eq!(b[0]["files"].as_array().unwrap().len(), 3);
    for (file, ctype) in [
        ("run.csv", "text/csv; charset=utf-8"),
        ("session.tlog", "application/octet-stream"),
        ("trajectory.svg", "image/svg+xml"),
    ] {
        let r = get(&f.app, &format!("/api/runs/{RUN}/{file}")).await;
        assert_eq!(r.status, StatusCode::OK, "{file}");
        assert_eq!(r.content_type(), ctype);
    }
    let r = get(&f.app, &format!("/api/runs/{RUN}/session.tlog")).await;
    assert_eq!(r.bytes, [0xfd, 1, 2, 3]);
}

#[test]
fn run_name_pattern_of_the_document_is_the_servers_rule() {
    // schemathesis generates path parameters from the pattern: names it may
    // send must be exactly the names the server takes.
    let doc = serde_json::to_value(web_api::openapi()).unwrap();
    let params = doc["paths"]["/api/runs/{id}/{file}"]["get"]["parameters"]
        .as_array()
        .unwrap();
    let long = "a".repeat(128);
    let too_long = "a".repeat(129);
    let names = [
        "run.csv",
        RUN,
        "a",
        "_x",
        "-x",
        "x..y",
        "..",
        ".",
        ".hidden",
        "a/b",
        "a\\b",
        "",
        "a b",
        "run%2Ecsv",
        "é",
        "x\n",
        &long,
        &too_long,
    ];
    for p in params {
        let field = p["name"].as_str().unwrap();
        let pattern = p["schema"]["pattern"]
            .as_str()
            .unwrap_or_else(|| panic!("{field} has no pattern: {p}"));
        let re = regex::Regex::new(pattern).unwrap();
        let field: &'static str = if field == "id" { "id" } else { "file" };
        for n in names {
            assert_eq!(
                re.is_match(n),
                web_api::runs::check_plain_name(field, n).is_ok(),
                "{field} {n:?} against {pattern}"
            );
        }
    }
}

#[tokio::test]
async fn path_traversal_is_refused() {
    let f = fixture();
    for uri in [
        format!("/api/runs/{RUN}/..%2F..%2Fsecret.csv"),
        format!("/api/runs/{RUN}/%2e%2e%2fsecret.csv"),
        "/api/runs/../secret.csv".to_string(),
        "/api/runs/..%2F/secret.csv".to_string(),
        "/api/runs/%2E%2E/secret.csv".to_string(),
        format!("/api/runs/{RUN}/.hidden.csv"),
        format!("/api/runs/{RUN}/%5C..%5Csecret.csv"),
    ] {
        let r = get(&f.app, &uri).await;
        assert!(
            r.status == StatusCode::BAD_REQUEST || r.status == StatusCode::NOT_FOUND,
            "{uri}: {}",
            r.status
        );
        assert!(
            !String::from_utf8_lossy(&r.bytes).contains("do not serve"),
            "{uri} leaked"
        );
        assert!(r.json().get("code").is_some(), "{uri}: JSON error body");
    }
    let r = get(&f.app, &format!("/api/runs/{RUN}/..%2Fsecret.csv")).await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    assert_eq!(r.json()["field"], "file");
}

#[tokio::test]
async fn missing_run_file_is_404() {
    let f = fixture();
    assert_eq!(
        get(&f.app, &format!("/api/runs/{RUN}/nope.csv"))
            .await
            .status,
        StatusCode::NOT_FOUND
    );
    assert_eq!(
        get(&f.app, "/api/runs/no-such-run/run.csv").await.status,
        StatusCode::NOT_FOUND
    );
}

// ------------------------------------------------------------------ telemetry

#[tokio::test]
async fn sse_yields_status_and_event_events() {
    let f = fixture();
    let req = Request::get("/api/telemetry").body(Body::empty()).unwrap();
    let resp = f.app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(
        resp.headers()[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("text/event-stream")
    );
    let mut body = resp.into_body().into_data_stream();
    let vehicle = f.vehicle.clone();
    tokio::spawn(async move {
        vehicle.arm(false).unwrap();
        for _ in 0..20 {
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            vehicle.step(0.1);
        }
    });
    let mut text = String::new();
    while text.matches("event: status").count() < 5 {
        let chunk = tokio::time::timeout(std::time::Duration::from_secs(10), body.next())
            .await
            .expect("an SSE frame within 10 s")
            .expect("stream open")
            .unwrap();
        text.push_str(&String::from_utf8_lossy(&chunk));
    }
    let statuses: Vec<Value> = text
        .split("\n\n")
        .filter(|frame| frame.contains("event: status"))
        .map(|frame| {
            let data = frame
                .lines()
                .find_map(|l| l.strip_prefix("data: "))
                .unwrap();
            serde_json::from_str(data).unwrap()
        })
        .collect();
    assert!(statuses.len() >= 5);
    let times: Vec<f64> = statuses
        .iter()
        .map(|s| s["time_s"].as_f64().unwrap())
        .collect();
    assert!(
        times.windows(2).all(|w| w[1] > w[0]),
        "each status is newer: {times:?}"
    );
    assert!(
        text.contains("event: event"),
        "the arm announcement is streamed: {text}"
    );
    assert!(text.contains("\"text\":\"Arming motors\""));
}

// ------------------------------------------------------------------ docs, dashboard

#[tokio::test]
async fn openapi_documents_every_endpoint_and_protection() {
    let f = fixture();
    let doc = get(&f.app, "/api/openapi.json").await.json();
    let paths = doc["paths"].as_object().unwrap();
    for (p, methods) in [
        ("/api/status", &["get"][..]),
        ("/api/map", &["get"]),
        ("/api/gains", &["get", "put", "patch"]),
        ("/api/trajectory", &["get", "put"]),
        ("/api/trajectory/start", &["post"]),
        ("/api/arm", &["post"]),
        ("/api/disarm", &["post"]),
        ("/api/mode", &["put"]),
        ("/api/telemetry", &["get"]),
        ("/api/runs", &["get"]),
        ("/api/runs/{id}/{file}", &["get"]),
    ] {
        for m in methods {
            let op = &paths[p][*m];
            assert!(op.is_object(), "{m} {p} undocumented");
            if *m != "get" {
                assert!(
                    op["responses"]["401"].is_object(),
                    "{m} {p}: 401 undocumented"
                );
                assert_eq!(op["security"][0]["bearer"], json!([]), "{m} {p}");
            }
        }
    }
    assert!(doc["components"]["schemas"]["Gains"]["properties"]["ida_pbc"].is_object());
    assert!(doc["components"]["securitySchemes"]["bearer"].is_object());
    let csv = &paths["/api/trajectory"]["put"]["requestBody"]["content"];
    assert!(csv["text/csv"].is_object() && csv["application/json"].is_object());
}

#[tokio::test]
async fn swagger_ui_is_served() {
    let f = fixture();
    let r = get(&f.app, "/api/docs/").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(String::from_utf8_lossy(&r.bytes).contains("swagger"));
}

#[tokio::test]
async fn dashboard_and_assets_are_served_without_external_urls() {
    let f = fixture();
    let r = get(&f.app, "/").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.content_type().starts_with("text/html"));
    let html = String::from_utf8_lossy(&r.bytes).to_string();
    assert!(html.contains("id=\"boat\""));
    for asset in ["/assets/dashboard.js", "/assets/dashboard.css"] {
        let r = get(&f.app, asset).await;
        assert_eq!(r.status, StatusCode::OK, "{asset}");
        let text = String::from_utf8_lossy(&r.bytes).to_string();
        // No CDN: the only absolute URL allowed is the SVG namespace.
        let external =
            text.matches("http").count() - text.matches("http://www.w3.org/2000/svg").count();
        assert_eq!(external, 0, "{asset} references an external URL");
    }
}

#[tokio::test]
async fn unknown_path_is_json_404() {
    let f = fixture();
    let r = get(&f.app, "/api/nope").await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert_eq!(r.json()["code"], "not_found");
}

// ------------------------------------------------------------------ serving

#[tokio::test]
async fn graceful_shutdown_ends_open_event_streams() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let vehicle = LockstepVehicle::new(None);
    let cfg = ApiConfig::with_token(ApiToken::new(TOKEN).unwrap());
    let listener = web_api::bind("127.0.0.1:0".parse().unwrap(), &cfg)
        .await
        .unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(web_api::serve_on(listener, vehicle, cfg, async {
        let _ = rx.await;
    }));
    let mut sock = tokio::net::TcpStream::connect(addr).await.unwrap();
    sock.write_all(b"GET /api/telemetry HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut buf = vec![0u8; 4096];
    let n = tokio::time::timeout(std::time::Duration::from_secs(10), sock.read(&mut buf))
        .await
        .expect("the stream starts")
        .unwrap();
    assert!(String::from_utf8_lossy(&buf[..n]).contains("text/event-stream"));
    tx.send(()).unwrap();
    let result = tokio::time::timeout(std::time::Duration::from_secs(10), server)
        .await
        .expect("serve_on returns although a dashboard is connected");
    result.unwrap().unwrap();
}

#[tokio::test]
async fn history_holds_the_last_minute_oldest_first() {
    let f = fixture();
    // 100 s of vehicle time at the publisher's 10 Hz; each step lets the
    // recorder (a task on this single-threaded runtime) take the snapshot.
    for _ in 0..1000 {
        f.vehicle.step(0.1);
        tokio::task::yield_now().await;
    }
    let r = get(&f.app, "/api/telemetry/history").await;
    assert_eq!(r.status, StatusCode::OK);
    let list = r.json();
    let times: Vec<f64> = list
        .as_array()
        .expect("an array")
        .iter()
        .map(|s| s["time_s"].as_f64().expect("time_s"))
        .collect();
    assert!(
        times.len() >= 500,
        "about 600 snapshots kept, got {}",
        times.len()
    );
    assert!(times.windows(2).all(|w| w[0] < w[1]), "oldest first");
    let now = f.vehicle.status().time_s;
    assert!(
        (times.last().unwrap() - now).abs() < 1e-6,
        "ends at the latest snapshot"
    );
    assert!(
        now - times[0] <= web_api::history::HISTORY_S + 1e-6,
        "only the last minute"
    );
    assert!(
        now - times[0] > web_api::history::HISTORY_S - 1.0,
        "the whole minute"
    );
}
