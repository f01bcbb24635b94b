//! What `usv sitl` and `usv run` share: the vehicle built with its
//! parameters and stored plans, the parameter and mission saver, the
//! ground-station and REST front ends, the loop's configuration, signals and
//! the timing report.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use autopilot::geo::GeoPoint;
use autopilot::pipeline::PipelineConfig;
use autopilot::vehicle::{Vehicle, VehicleHandle};
use mavlink_bridge::board::BoardLink;
use physics::ShoreMap;
use tokio::sync::watch;

use super::{DEFAULT_GCS, PARAM_FILE_ENV};
use crate::clock::Clock;
use crate::config::UsvConfig;
use crate::flight_log::{FLIGHT_LOG_NAME, FlightLogger};
use crate::gcs_tlog::GcsTlogServer;
use crate::logging::{self, Tlog};
use crate::param_file;
use crate::realtime::{Realtime, RtStatus};
use crate::runtime::{LoopConfig, LoopReport, Percentiles};
use crate::signing_key::{self, SigningKey};
use crate::sim::CliError;

pub(super) fn cfg_err(e: impl std::fmt::Display) -> CliError {
    CliError::Config(e.to_string())
}

/// The process's tokio runtime: two workers, each asking for real-time
/// priority as it starts when `realtime` says so ([`crate::realtime`]).
pub(super) fn runtime_with(realtime: &Arc<Realtime>) -> Result<tokio::runtime::Runtime, CliError> {
    let r = realtime.clone();
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .on_thread_start(move || r.on_thread_start())
        .build()
        .map_err(|e| CliError::Run(format!("tokio runtime: {e}")))
}

/// The folder of the parameter file (also holds the REST API token).
pub(super) fn data_dir(param_path: &Path) -> &Path {
    match param_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// The stored mission, fence and home: `mission.json` next to the parameter file.
pub const PLAN_FILE_NAME: &str = "mission.json";

/// Where the mission, fence and home are stored (next to the parameters).
pub fn plan_file_path(param_path: &Path) -> PathBuf {
    data_dir(param_path).join(PLAN_FILE_NAME)
}

/// Restores the stored mission, fence and home, if any. A file that does
/// not parse, or a list that fails the upload checks, is skipped with a
/// warning (the vehicle starts without it), never a failed start.
fn restore_plans(v: &mut Vehicle, path: &Path) {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return,
        Err(e) => {
            tracing::warn!(file = %path.display(), error = %e, "stored mission not read");
            return;
        }
    };
    match serde_json::from_str::<autopilot::vehicle::StoredPlans>(&text) {
        Ok(p) => {
            let n = (p.mission.len(), p.fence.len());
            match v.restore_plans(0.0, p) {
                Ok(()) => {
                    tracing::info!(file = %path.display(), mission = n.0, fence = n.1, "mission, fence and home reloaded")
                }
                Err(e) => {
                    tracing::warn!(file = %path.display(), error = %e, "stored mission partly refused")
                }
            }
        }
        Err(e) => {
            tracing::warn!(file = %path.display(), error = %e, "stored mission does not parse; ignored")
        }
    }
}

/// Where the parameter file lives: `[log] param_file`, `$USV_PARAM_FILE`,
/// `$USV_RUN_DIR/params.parm`, else `params.parm` next to the timestamped run folders.
pub fn param_file_path(cfg: &UsvConfig, run_dir: &Path, runs_base: &Path) -> PathBuf {
    if let Some(p) = &cfg.log.param_file {
        return p.clone();
    }
    if let Some(p) = std::env::var_os(PARAM_FILE_ENV).filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    if cfg.log.run_dir.is_some()
        || std::env::var_os(logging::RUN_DIR_ENV).is_some_and(|p| !p.is_empty())
    {
        return run_dir.join("params.parm");
    }
    runs_base.join("params.parm")
}

/// Builds the vehicle with parameters: defaults, then `[params]`, then the
/// stored file, then `--params FILE` (each line through the one
/// `Vehicle::param_set`, as a ground station's `param load` would).
pub(super) fn build_vehicle(
    home: GeoPoint,
    cfg: &UsvConfig,
    param_path: &Path,
    params_file: Option<&Path>,
) -> Result<(VehicleHandle, BTreeMap<String, f32>), CliError> {
    let mut v = Vehicle::new(
        home,
        cfg.pipeline.params.clone(),
        cfg.pipeline.model.clone(),
    );
    for (name, value) in &cfg.params {
        if let Err(r) = v.param_set(0.0, name, *value) {
            return Err(CliError::Config(format!(
                "config [params] {name} = {value}: {}",
                r.error
            )));
        }
    }
    let stored = param_file::load(param_path).map_err(cfg_err)?;
    for (name, value) in &stored {
        if let Err(r) = v.param_set(0.0, name, *value) {
            tracing::warn!(file = %param_path.display(), %name, value, reason = %r.error, "stored parameter refused; keeping the default");
        }
    }
    if !stored.is_empty() {
        tracing::info!(file = %param_path.display(), count = stored.len(), "parameters reloaded");
    }
    restore_plans(&mut v, &plan_file_path(param_path));
    if let Some(path) = params_file {
        let lines = param_file::load_user_file(path).map_err(CliError::Config)?;
        for l in &lines {
            v.param_set(0.0, &l.name, l.value_f32)
                .map_err(|r| CliError::Config(param_file::at_line(path, l, r.error)))?;
        }
        tracing::info!(file = %path.display(), count = lines.len(), "--params loaded");
    }
    let list: BTreeMap<String, f32> = v
        .param_list()
        .into_iter()
        .map(|(k, x)| (k.to_string(), x))
        .collect();
    Ok((VehicleHandle::new(v), list))
}

/// Saves the parameters, and the mission, fence and home
/// ([`PLAN_FILE_NAME`]), whenever they change (checked once a second, wall
/// time), and once more when the session stops; each file atomically.
pub(super) struct ParamSaver {
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
    vehicle: VehicleHandle,
    path: PathBuf,
}

fn save_plans(path: &Path, plans: &autopilot::vehicle::StoredPlans) -> Result<(), String> {
    let json = serde_json::to_string_pretty(plans).map_err(|e| e.to_string())?;
    param_file::write_atomic(path, json.as_bytes()).map_err(|e| e.to_string())
}

fn param_snapshot(vehicle: &VehicleHandle) -> BTreeMap<String, f32> {
    vehicle
        .with(|v| v.param_list())
        .into_iter()
        .map(|(k, x)| (k.to_string(), x))
        .collect()
}

pub(super) fn spawn_param_saver(
    vehicle: VehicleHandle,
    path: PathBuf,
    mut last: BTreeMap<String, f32>,
) -> ParamSaver {
    let (stop, mut stop_rx) = watch::channel(false);
    let (v, p) = (vehicle.clone(), path.clone());
    let plan_path = plan_file_path(&path);
    let mut last_plans = vehicle.with(|v| v.stored_plans());
    let task = tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_secs(1));
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            // A save in progress always completes: the stop is only seen between saves.
            tokio::select! {
                _ = every.tick() => {}
                _ = stop_rx.wait_for(|&s| s) => return,
            }
            let plans = v.with(|v| v.stored_plans());
            if plans != last_plans {
                let (pp, t) = (plan_path.clone(), plans.clone());
                match tokio::task::spawn_blocking(move || save_plans(&pp, &t)).await {
                    Ok(Ok(())) => {
                        tracing::info!(file = %plan_path.display(), "mission saved");
                        last_plans = plans;
                    }
                    Ok(Err(e)) => {
                        tracing::error!(error = %e, "saving the mission failed; will retry")
                    }
                    Err(e) => tracing::error!(error = %e, "mission saver task failed"),
                }
            }
            let now = param_snapshot(&v);
            if now != last {
                let (p2, t) = (p.clone(), now.clone());
                match tokio::task::spawn_blocking(move || param_file::save(&p2, &t)).await {
                    Ok(Ok(())) => {
                        tracing::info!(file = %p.display(), "parameters saved");
                        last = now;
                    }
                    Ok(Err(e)) => {
                        tracing::error!(error = %e, "saving parameters failed; will retry")
                    }
                    Err(e) => tracing::error!(error = %e, "parameter saver task failed"),
                }
            }
        }
    });
    ParamSaver {
        stop,
        task,
        vehicle,
        path,
    }
}

impl ParamSaver {
    /// Stops the periodic saver after its current save, then saves the final values.
    pub(super) async fn finish(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
        if let Err(e) = param_file::save(&self.path, &param_snapshot(&self.vehicle)) {
            tracing::error!(error = %e, "saving parameters failed");
        }
        let plans = self.vehicle.with(|v| v.stored_plans());
        if let Err(e) = save_plans(&plan_file_path(&self.path), &plans) {
            tracing::error!(error = %e, "saving the mission failed");
        }
    }
}

/// What `usv sitl` and `usv run` set up before anything starts.
pub(super) struct RunFiles {
    /// The run folder (the log goes into it from now on).
    pub run_dir: PathBuf,
    /// The parameter file.
    pub param_path: PathBuf,
    /// Ground-station endpoints (`--gcs`, else the config's, else the default).
    pub gcs: Vec<String>,
    /// The MAVLink signing key, if any.
    pub signing: Option<SigningKey>,
}

/// Creates the run folder under `runs/` (or the config's), logs into it,
/// finds the parameter file, the ground-station endpoints and the signing
/// key; an unsigned non-loopback endpoint is a usage error here, before
/// anything starts.
pub(super) fn open_run(
    cfg: &UsvConfig,
    gcs_flags: &[String],
    signing_flag: Option<&Path>,
) -> Result<RunFiles, CliError> {
    let runs_base = PathBuf::from("runs");
    let run_dir = logging::create_run_dir(cfg.log.run_dir.as_deref(), &runs_base)
        .map_err(|e| CliError::Io(e.to_string()))?;
    logging::init_tracing(Some(&run_dir));
    let param_path = param_file_path(cfg, &run_dir, &runs_base);
    let gcs = endpoints(gcs_flags, cfg);
    let signing = signing_key::resolve(signing_flag, cfg, data_dir(&param_path))?;
    signing_key::refuse_unsigned(&gcs, signing.as_ref())?;
    Ok(RunFiles {
        run_dir,
        param_path,
        gcs,
        signing,
    })
}

pub(super) fn endpoints(cli: &[String], cfg: &UsvConfig) -> Vec<String> {
    if !cli.is_empty() {
        cli.to_vec()
    } else if !cfg.links.gcs.is_empty() {
        cfg.links.gcs.clone()
    } else {
        DEFAULT_GCS.iter().map(|s| s.to_string()).collect()
    }
}

/// `--http ADDR|off`: parsed always; the REST API is started by [`start_http`].
/// The REST address when nothing names one.
pub(super) const DEFAULT_HTTP: &str = "127.0.0.1:8080";

/// The REST address to use: `--http` if given (even when it equals the
/// default), else the config file's `links.http`, else [`DEFAULT_HTTP`].
pub(super) fn http_address<'a>(flag: Option<&'a str>, config: Option<&'a str>) -> &'a str {
    flag.or(config).unwrap_or(DEFAULT_HTTP)
}

pub(super) fn parse_http(s: &str) -> Result<Option<SocketAddr>, CliError> {
    if s.eq_ignore_ascii_case("off") {
        return Ok(None);
    }
    s.parse().map(Some).map_err(|_| {
        CliError::Usage(format!(
            "--http {s}: expected HOST:PORT with a numeric host, or off"
        ))
    })
}

/// File name of the session's ground-station log in the run folder.
pub const TLOG_NAME: &str = "session.tlog";

/// The ground-station server on the loop's clock, logging to `<run dir>/session.tlog`;
/// signed with `signing` if given (a key set by SETUP_SIGNING is stored in `data_dir`).
pub(super) async fn start_gcs(
    endpoints: &[String],
    vehicle: &VehicleHandle,
    clock: Arc<dyn Clock>,
    run_dir: &Path,
    signing: Option<&SigningKey>,
    data_dir: &Path,
) -> Result<GcsTlogServer, CliError> {
    signing_key::refuse_unsigned(endpoints, signing)?;
    let tlog = Tlog::create(&run_dir.join(TLOG_NAME)).map_err(|e| CliError::Io(e.to_string()))?;
    let dir = data_dir.to_path_buf();
    let sink: mavlink_bridge::gcs::KeySink =
        Arc::new(move |k| signing_key::store(&dir, k).map_err(|e| e.to_string()));
    GcsTlogServer::spawn(
        endpoints,
        vehicle.clone(),
        clock,
        Some(tlog),
        signing.map(|s| s.key),
        Some(sink),
    )
    .await
    .map_err(|e| CliError::Usage(format!("--gcs: {e}")))
}

/// The pipeline as the vehicle's parameters (file and `[params]` applied) say.
pub(super) fn pipeline_config(
    cfg: &UsvConfig,
    vehicle: &VehicleHandle,
) -> Result<PipelineConfig, CliError> {
    let p = PipelineConfig {
        params: vehicle.with(|v| v.params().clone()),
        ..cfg.pipeline.clone()
    };
    p.validate().map_err(cfg_err)?;
    Ok(p)
}

pub(super) fn loop_config(cfg: &PipelineConfig, lockstep: bool) -> LoopConfig {
    LoopConfig {
        rate_hz: cfg.params.loop_rate_hz,
        lockstep,
        thrust_fwd_max_n: cfg.model.thrust_fwd_max_n,
        thrust_rev_max_n: cfg.model.thrust_rev_max_n,
        ..LoopConfig::default()
    }
}

/// Installs the SIGINT and SIGTERM handlers at once (call it first, so an
/// early signal is a clean stop, not a kill) and returns a receiver that
/// turns true on either.
pub(super) fn shutdown_on_signal() -> watch::Receiver<bool> {
    let (tx, rx) = watch::channel(false);
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let int = signal(SignalKind::interrupt()).ok();
        let term = signal(SignalKind::terminate()).ok();
        tokio::spawn(async move {
            let (mut int, mut term) = (int, term);
            let int_f = async {
                match int.as_mut() {
                    Some(s) => {
                        s.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            let term_f = async {
                match term.as_mut() {
                    Some(s) => {
                        s.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                _ = int_f => {}
                _ = term_f => {}
            }
            tracing::info!("shutting down");
            let _ = tx.send(true);
        });
    }
    #[cfg(not(unix))]
    tokio::spawn(async move {
        let _ = tokio::signal::ctrl_c().await;
        let _ = tx.send(true);
    });
    rx
}

/// Prints the timing figures and writes `timing.json` into the run folder.
pub(super) fn report_timing(run_dir: &Path, report: &LoopReport, board: &BoardLink, rt: &RtStatus) {
    let lat: Vec<f64> = board
        .stats()
        .latencies_ns()
        .iter()
        .map(|&n| n as f64 * 1e-9)
        .collect();
    let latency = Percentiles::of(&lat);
    let decode = board.stats().decode();
    let json = serde_json::json!({
        "loop": report,
        "sensor_to_command_latency_s": latency,
        "realtime": rt,
        "board_bad_frames": decode.bad_frames(),
        "board_bytes_skipped": decode.bytes_skipped,
        "board_frames_ok": decode.frames_ok,
    });
    eprintln!(
        "usv: {} ticks, sim speed {:.1}x; scheduling {}{}; sensor->command latency median {:.3} ms p99 {:.3} ms max {:.3} ms; jitter median {:.3} ms p99 {:.3} ms max {:.3} ms; tick compute median {:.3} ms; board bad frames {}",
        report.ticks,
        report.sim_speed,
        rt.policy,
        if rt.memory_locked { " + mlockall" } else { "" },
        latency.median * 1e3,
        latency.p99 * 1e3,
        latency.max * 1e3,
        report.jitter_s.median * 1e3,
        report.jitter_s.p99 * 1e3,
        report.jitter_s.max * 1e3,
        report.compute_s.median * 1e3,
        decode.bad_frames()
    );
    let _ = std::fs::write(
        run_dir.join("timing.json"),
        serde_json::to_string_pretty(&json).unwrap_or_default(),
    );
}

/// The run folder's flight log (`flight_log.csv`).
pub(super) fn flight_log(run_dir: &Path) -> Result<FlightLogger, CliError> {
    let path = run_dir.join(FLIGHT_LOG_NAME);
    FlightLogger::create(&path)
        .map_err(|e| CliError::Io(format!("cannot create {}: {e}", path.display())))
}

/// The start-up line about MAVLink 2 signing.
pub(super) fn print_signing(who: &str, signing: Option<&SigningKey>) {
    match signing {
        Some(k) => println!(
            "{who}: MAVLink 2 signing on every ground-station link ({}); unsigned frames are dropped",
            k.source
        ),
        None => println!(
            "{who}: MAVLink 2 signing off (loopback and pseudo-terminal ground-station links only)"
        ),
    }
}

/// Feeds the GCS server's link counts to the dashboard every publish period
/// (the task ends with the API).
pub(super) fn spawn_gcs_link_feed(
    api: &Arc<web_api::handle::HandleApi>,
    links: mavlink_bridge::gcs::LinkWatch,
) -> tokio::task::JoinHandle<()> {
    let weak = Arc::downgrade(api);
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(web_api::handle::PUBLISH_PERIOD);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tick.tick().await;
            let Some(api) = weak.upgrade() else { return };
            api.set_gcs_links(web_api::handle::GcsLinks {
                count: links.gcs_links() as u32,
                last_heartbeat_s: links.last_heartbeat_age_s(),
            });
        }
    })
}

/// Starts the REST API and dashboard (web-api) on the same vehicle handle the
/// ground stations use; `None` when `--http off`. The API token is taken from
/// `USV_API_TOKEN`, else `<data_dir>/api-token` (generated on loopback). The
/// dashboard's ground-station count comes from `links` (peers heard a GCS
/// heartbeat from within the last 3 s), refreshed with each snapshot.
pub(super) async fn start_http(
    addr: Option<SocketAddr>,
    vehicle: &VehicleHandle,
    shore: &ShoreMap,
    data_dir: &Path,
    runs_dir: Option<PathBuf>,
    links: mavlink_bridge::gcs::LinkWatch,
) -> Result<Option<SocketAddr>, CliError> {
    let Some(addr) = addr else { return Ok(None) };
    let config = web_api::ApiConfig::for_address(addr, data_dir)
        .map_err(|e| CliError::Usage(format!("--http {addr}: {e}")))?;
    let listener = web_api::bind(addr, &config)
        .await
        .map_err(|e| CliError::Usage(format!("--http {addr}: {e}")))?;
    let local = listener
        .local_addr()
        .map_err(|e| CliError::Io(format!("--http {addr}: {e}")))?;
    let shore_dto = shore
        .polygon
        .iter()
        .map(|p| web_api::dto::ShoreDto {
            name: Some(p.name.clone()).filter(|n| !n.is_empty()),
            points_m: p.points.clone(),
            closed: true,
        })
        .chain(shore.polyline.iter().map(|p| web_api::dto::ShoreDto {
            name: Some(p.name.clone()).filter(|n| !n.is_empty()),
            points_m: p.points.clone(),
            closed: false,
        }))
        .collect();
    let api = web_api::handle::HandleApi::new(vehicle.clone(), runs_dir, shore_dto);
    api.spawn_publisher();
    spawn_gcs_link_feed(&api, links);
    let api: Arc<dyn web_api::VehicleApi> = api;
    tokio::spawn(async move {
        if let Err(e) = web_api::serve_on(listener, api, config, std::future::pending()).await {
            tracing::error!(error = %e, "REST API stopped");
        }
    });
    Ok(Some(local))
}
