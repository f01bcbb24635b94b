//! REST API and live dashboard of the USV autopilot (docs/architecture.md).
//!
//! The crate reaches the vehicle only through [`VehicleApi`], which the
//! composition root implements on the same vehicle handle the MAVLink side
//! uses. What the composition root calls:
//!
//! 1. [`ApiConfig::for_address`]`(addr, data_dir)`: token from
//!    `USV_API_TOKEN`, or `data_dir/api-token`, or generated (loopback only,
//!    stored with mode 0600, printed once); refuses a non-loopback address
//!    without a token.
//! 2. [`serve`]`(addr, api, config, shutdown)` (or [`bind`] then
//!    [`serve_on`] to learn the port first), or [`router`] to embed.
//!
//! Endpoints (all JSON unless said): `GET /api/openapi.json`, Swagger UI at
//! `/api/docs`, `GET /api/status`, `GET /api/map`, `GET|PUT|PATCH
//! /api/gains`, `GET|PUT /api/trajectory` (JSON or `text/csv`),
//! `POST /api/trajectory/start`, `POST /api/arm`, `POST /api/disarm`, `POST /api/ident`,
//! `PUT /api/mode`, `GET /api/telemetry` (server-sent events), `GET
//! /api/runs`, `GET /api/runs/{id}/{file}`, and the dashboard at `GET /`.
//!
//! Security: GET/HEAD/OPTIONS are open; every other method needs
//! `Authorization: Bearer <token>` (401 otherwise). Bodies above
//! [`ApiConfig::max_body_bytes`] get 413. Errors are [`ErrorBody`] JSON.

pub mod api;
pub mod auth;
pub mod config;
pub mod dashboard;
pub mod dto;
pub mod error;
pub mod gains;
pub mod handle;
pub mod history;
pub mod lockstep;
pub mod params_file;
pub mod routes;
pub mod runs;
pub mod telemetry;
pub mod trajectory;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;

use axum::extract::DefaultBodyLimit;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use utoipa_swagger_ui::SwaggerUi;

pub use api::{
    GainsRejection, TrajectoryEntry, TrajectoryRejection, TrajectorySource, TrajectoryState,
    VehicleApi,
};
pub use config::{ApiConfig, ApiToken, StartError, TokenSource, check_bind_policy, resolve_token};
pub use dto::{MapInfo, StatusSnapshot};
pub use error::{ApiError, ErrorBody};
pub use runs::RunsDir;

/// Adds the bearer scheme the protected operations refer to, and the gains
/// schema built from the autopilot's parameter table.
struct BearerScheme;

impl Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        type Schema = utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>;
        for (name, whole) in [
            (gains::GAINS_SCHEMA, true),
            (gains::GAINS_PATCH_SCHEMA, false),
        ] {
            match serde_json::from_value::<Schema>(gains::gains_schema(whole)) {
                Ok(schema) => {
                    components.schemas.insert(name.to_owned(), schema);
                }
                Err(e) => tracing::error!("gains schema {name} does not convert: {e}"),
            }
        }
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "Token from USV_API_TOKEN, or printed by usv at first start and stored \
                         in <data dir>/api-token",
                    ))
                    .build(),
            ),
        );
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "USV autopilot API",
        description = "Upload trajectories and gains, command the vehicle and watch it. \
            Reads are open; state-changing requests need a bearer token. \
            Errors are JSON bodies naming the offending field, row, bound and value."
    ),
    modifiers(&BearerScheme),
    tags(
        (name = "vehicle", description = "Status, arming, modes, telemetry"),
        (name = "gains", description = "Controller gains and limits"),
        (name = "trajectory", description = "Reference trajectories: upload, then start"),
        (name = "runs", description = "Logs and plots of past runs")
    )
)]
struct ApiDoc;

/// The OpenAPI document and the API routes (without Swagger UI and dashboard).
fn api_router() -> (axum::Router<routes::AppState>, utoipa::openapi::OpenApi) {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(routes::get_status))
        .routes(routes!(routes::get_map))
        .routes(routes!(
            routes::get_gains,
            routes::put_gains,
            routes::patch_gains
        ))
        .routes(routes!(params_file::put_params_file))
        .routes(routes!(routes::get_trajectory, routes::put_trajectory))
        .routes(routes!(routes::start_trajectory))
        .routes(routes!(routes::arm))
        .routes(routes!(routes::disarm))
        .routes(routes!(routes::start_ident))
        .routes(routes!(routes::put_mode))
        .routes(routes!(routes::telemetry))
        .routes(routes!(routes::telemetry_history))
        .routes(routes!(routes::list_runs))
        .routes(routes!(routes::run_file))
        .split_for_parts()
}

/// The OpenAPI document the server publishes at `/api/openapi.json`.
pub fn openapi() -> utoipa::openapi::OpenApi {
    api_router().1
}

/// The whole application: API, OpenAPI document, Swagger UI, dashboard.
/// Its SSE streams end only when the vehicle drops its telemetry sender;
/// [`serve_on`] also ends them at shutdown.
pub fn router(api: Arc<dyn VehicleApi>, config: ApiConfig) -> axum::Router {
    let (tx, rx) = tokio::sync::watch::channel(false);
    // The sender lives as long as the router: dropping it would read as "stop".
    let keep = Arc::new(tx);
    router_with_stop(api, config, rx).layer(axum::Extension(keep))
}

fn router_with_stop(
    api: Arc<dyn VehicleApi>,
    config: ApiConfig,
    stop: tokio::sync::watch::Receiver<bool>,
) -> axum::Router {
    let (routes, doc) = api_router();
    let token = Arc::new(config.token.clone());
    let limit = config.max_body_bytes;
    let history = history::History::record(&api);
    let state = routes::AppState {
        api,
        history,
        config: Arc::new(config),
        stop,
    };
    routes
        .merge(dashboard::routes())
        .fallback(dashboard::not_found)
        .with_state(state)
        .merge(SwaggerUi::new("/api/docs").url("/api/openapi.json", doc))
        .layer(DefaultBodyLimit::max(limit))
        .layer(axum::middleware::from_fn_with_state(
            token,
            auth::require_token,
        ))
}

/// Binds `addr` after checking the bind policy ([`check_bind_policy`]):
/// the composition root calls this, then [`serve_on`].
pub async fn bind(
    addr: SocketAddr,
    config: &ApiConfig,
) -> Result<tokio::net::TcpListener, StartError> {
    check_bind_policy(addr, config)?;
    tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| StartError::Bind { addr, source })
}

/// Serves the application on `listener` until `shutdown` completes.
pub async fn serve_on(
    listener: tokio::net::TcpListener,
    api: Arc<dyn VehicleApi>,
    config: ApiConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), StartError> {
    let addr = listener.local_addr().map_err(|source| StartError::Serve {
        addr: SocketAddr::from(([0, 0, 0, 0], 0)),
        source,
    })?;
    tracing::info!("HTTP API and dashboard on http://{addr}/ (OpenAPI at /api/openapi.json)");
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let app = router_with_stop(api, config, stop_rx);
    axum::serve(listener, app)
        .with_graceful_shutdown(async move {
            shutdown.await;
            // End the event streams, or graceful shutdown would wait on them.
            stop_tx.send_replace(true);
        })
        .await
        .map_err(|source| StartError::Serve { addr, source })
}

/// [`bind`] then [`serve_on`].
pub async fn serve(
    addr: SocketAddr,
    api: Arc<dyn VehicleApi>,
    config: ApiConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), StartError> {
    let listener = bind(addr, &config).await?;
    serve_on(listener, api, config, shutdown).await
}
