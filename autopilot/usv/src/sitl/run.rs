//! `usv run`: the autopilot on real hardware, on the wall clock, with the
//! board on a serial port or UDP.

use std::path::Path;
use std::sync::Arc;

use autopilot::geo::GeoPoint;
use mavlink_bridge::board::{BoardAddress, BoardLink, BoardLinkConfig};
use physics::ShoreMap;

use super::session::{
    RunFiles, build_vehicle, cfg_err, data_dir, flight_log, http_address, loop_config, open_run,
    parse_http, pipeline_config, print_signing, report_timing, runtime_with, shutdown_on_signal,
    spawn_param_saver, start_gcs, start_http,
};
use crate::RunArgs;
use crate::clock::{Clock, WallClock};
use crate::config::UsvConfig;
use crate::param_file;
use crate::realtime::Realtime;
use crate::runtime::{self, LoopIo};
use crate::sim::CliError;

/// `usv run`.
pub fn run_real(args: &RunArgs) -> Result<(), CliError> {
    let why_not = args.no_rt.then_some("--no-rt");
    let realtime = Realtime::new(why_not.is_none(), why_not);
    let rt = runtime_with(&realtime)?;
    rt.block_on(run_main(args, realtime))
}

async fn run_main(args: &RunArgs, realtime: Arc<Realtime>) -> Result<(), CliError> {
    let stop = shutdown_on_signal();
    let cfg = UsvConfig::load(args.config.as_deref()).map_err(cfg_err)?;
    // A bad --params file is refused before waiting for the board.
    if let Some(p) = &args.params {
        param_file::load_user_file(p).map_err(CliError::Config)?;
    }
    let http = parse_http(http_address(
        args.http.as_deref(),
        cfg.links.http.as_deref(),
    ))?;
    let board_addr: BoardAddress = args
        .board
        .parse()
        .map_err(|e| CliError::Usage(format!("--board: {e}")))?;
    let RunFiles {
        run_dir,
        param_path,
        gcs: eps,
        signing,
    } = open_run(&cfg, &args.gcs, args.signing_key.as_deref())?;
    let home = match cfg.sitl.home {
        Some(h) => h,
        None => {
            println!(
                "usv run: waiting for the board's first GNSS fix to set the local origin (set `home = [LAT, LON]` under [sitl] in --config to skip)"
            );
            let mut stop = stop.clone();
            tokio::select! {
                h = first_fix(&board_addr) => h,
                _ = stop.wait_for(|&s| s) => return Ok(()),
            }
        }
    };
    let home_geo = GeoPoint::new(home[0], home[1], 0.0);
    let (vehicle, params_now) = build_vehicle(home_geo, &cfg, &param_path, args.params.as_deref())?;
    let pcfg = pipeline_config(&cfg, &vehicle)?;
    let lcfg = loop_config(&pcfg, false);
    let clock: Arc<dyn Clock> = Arc::new(WallClock::new());
    let (board, events) = BoardLink::spawn(BoardLinkConfig::new(board_addr.clone(), home_geo));
    let gcs = start_gcs(
        &eps,
        &vehicle,
        clock.clone(),
        &run_dir,
        signing.as_ref(),
        data_dir(&param_path),
    )
    .await?;
    let http_addr = start_http(
        http,
        &vehicle,
        &ShoreMap::default(),
        data_dir(&param_path),
        run_dir.parent().map(Path::to_path_buf),
        gcs.link_watch(),
    )
    .await?;
    let saver = spawn_param_saver(vehicle.clone(), param_path.clone(), params_now);
    for (ep, a) in eps.iter().zip(gcs.local_ends()) {
        println!("usv run: ground station {ep} (local {a})");
    }
    print_signing("usv run", signing.as_ref());
    match http_addr {
        Some(a) => println!("usv run: REST API http://{a}/"),
        None => println!("usv run: REST API off"),
    }
    println!("usv run: board link {board_addr}, loop {} Hz", lcfg.rate_hz);
    println!(
        "usv run: logs in {}, parameters in {}",
        run_dir.display(),
        param_path.display()
    );
    let shutdown = stop;
    let report = runtime::run(
        lcfg,
        pcfg,
        LoopIo {
            clock,
            board: board.clone(),
            events,
            vehicle: vehicle.clone(),
            collisions: None,
            shutdown,
            status: None,
            hook: None,
            flight_log: Some(flight_log(&run_dir)?),
        },
    )
    .await
    .map_err(|e| CliError::Run(e.to_string()))?;
    saver.finish().await;
    report_timing(&run_dir, &report, &board, &realtime.status());
    drop(gcs);
    Ok(())
}

/// Latitude and longitude of the first GNSS fix the board reports (the local
/// origin of `usv run` when no home is configured).
pub(super) async fn first_fix(addr: &BoardAddress) -> [f64; 2] {
    let (link, mut events) = BoardLink::spawn(BoardLinkConfig::new(
        addr.clone(),
        GeoPoint::new(0.0, 0.0, 0.0),
    ));
    while let Some(ev) = events.recv().await {
        if let mavlink_bridge::board::BoardEvent::Gnss(g) = ev
            && g.fix != mavlink_bridge::board::GnssFix::None
        {
            tracing::info!(
                lat_deg = g.lat_deg,
                lon_deg = g.lon_deg,
                "local origin from the first GNSS fix"
            );
            return [g.lat_deg, g.lon_deg];
        }
    }
    drop(link);
    std::future::pending().await
}
