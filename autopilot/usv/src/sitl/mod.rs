//! `usv sitl` and `usv run`: the composition root of the autopilot service.
//!
//! Both build the same pieces: vehicle (parameters reloaded from the
//! parameter file), board link, ground-station server, the fixed-rate loop,
//! logs. `sitl` adds the board emulator that owns the physics plant and
//! drives the simulated clock; `run` uses the wall clock and a real port.
//!
//! This module is the simulator session (`usv sitl`, [`start_sitl`] for
//! tests and scripted scenarios); `session` holds what both share, `run`
//! the hardware session.

mod run;
mod session;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use autopilot::geo::GeoPoint;
use autopilot::vehicle::VehicleHandle;
use mavlink_bridge::board::{BoardAddress, BoardLink, BoardLinkConfig};
use physics::{BodyState, ShoreMap, WorldConfig};
use tokio::sync::watch;

pub use run::run_real;
use session::{
    ParamSaver, RunFiles, build_vehicle, cfg_err, data_dir, flight_log, http_address, loop_config,
    open_run, parse_http, pipeline_config, print_signing, report_timing, runtime_with,
    shutdown_on_signal, spawn_param_saver, start_gcs, start_http,
};

use crate::SitlArgs;
use crate::board_emulator::{self, EmulatorConfig, EmulatorTransport, TruthRow};
use crate::clock::{Clock, WallClock};
use crate::config::{BoardLinkKind, UsvConfig, parse_home};
use crate::gcs_tlog::GcsTlogServer;
use crate::logging::TruthCsv;
use crate::param_file;
use crate::realtime::Realtime;
use crate::runtime::{self, LoopIo, LoopReport};
use crate::signing_key::SigningKey;
use crate::sim::CliError;

/// Home when neither `--home` nor `[sitl] home` is given: the Aussenalster,
/// Hamburg (open water, about 1.6 km x 0.6 km).
pub const DEFAULT_HOME: [f64; 2] = [53.5650, 10.0050];

/// Ground-station endpoints when no `--gcs` is given (ArduPilot SITL's habits).
pub const DEFAULT_GCS: [&str; 2] = ["udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760"];

/// The embedded harbor map (local North-East metres about home).
pub const DEFAULT_MAP: &str = include_str!("harbor.toml");

/// Environment variable naming the parameter file.
pub const PARAM_FILE_ENV: &str = "USV_PARAM_FILE";

/// Baud rate of the emulated serial link (the real board's default).
pub const SITL_BAUD: u32 = 921_600;

/// `usv sitl`.
pub fn run_sitl(args: &SitlArgs) -> Result<(), CliError> {
    // Real-time priority only when paced to the wall clock at 1x: a
    // SCHED_FIFO simulation running flat out would starve the machine.
    // (A config that does not load is reported by sitl_main.)
    let lockstep = UsvConfig::load(args.config.as_deref()).map_or(true, |c| c.sitl.lockstep);
    let paced = !lockstep || args.speedup == 1.0;
    let why_not = if args.no_rt {
        Some("--no-rt")
    } else if !paced {
        Some("not paced to the wall clock (lockstep at --speedup other than 1)")
    } else {
        None
    };
    let realtime = Realtime::new(why_not.is_none(), why_not);
    let rt = runtime_with(&realtime)?;
    rt.block_on(sitl_main(args, realtime))
}

/// `--speedup N`: N simulated seconds per wall second; 0, inf or >= 1e6
/// mean as fast as possible (still lockstep).
pub fn parse_speedup(x: f64) -> Result<Option<f64>, CliError> {
    if x == 0.0 || x.is_infinite() && x > 0.0 || x >= 1e6 {
        Ok(None)
    } else if x.is_finite() && x > 0.0 {
        Ok(Some(x))
    } else {
        Err(CliError::Usage(format!(
            "--speedup {x}: must be > 0 (0 or inf = as fast as possible)"
        )))
    }
}

/// The default simulated world: calm harbor, RTK GNSS with dual-antenna
/// heading (so the estimator aligns at rest), the embedded map.
pub fn default_world(seed: u64) -> Result<WorldConfig, CliError> {
    let mut w = WorldConfig {
        seed,
        ..WorldConfig::default()
    };
    w.sensors.gnss.dual_antenna_heading = true;
    w.shore = ShoreMap::from_toml_str(DEFAULT_MAP).map_err(cfg_err)?;
    Ok(w)
}

/// SIGUSR1 / SIGUSR2 streams, installed at once (before the session starts)
/// so an early signal is never the default action (termination).
#[cfg(unix)]
type BoardSignals = Option<(tokio::signal::unix::Signal, tokio::signal::unix::Signal)>;
#[cfg(not(unix))]
type BoardSignals = Option<()>;

fn board_signals() -> BoardSignals {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match (
            signal(SignalKind::user_defined1()),
            signal(SignalKind::user_defined2()),
        ) {
            (Ok(a), Ok(b)) => Some((a, b)),
            _ => {
                tracing::warn!(
                    "cannot install SIGUSR1/SIGUSR2 handlers; board unplug and garbage hooks off"
                );
                None
            }
        }
    }
    #[cfg(not(unix))]
    None
}

/// SITL test hooks for outside harnesses: SIGUSR1 toggles the emulated board's
/// USB plug (unplug, then replug on the next signal); SIGUSR2 writes a burst of
/// garbage (random bytes, CRC-broken, truncated, MAVLink 1, unknown id) onto the board link.
fn spawn_board_signals(emu: board_emulator::EmulatorHandle, signals: BoardSignals) {
    #[cfg(unix)]
    tokio::spawn(async move {
        let Some((mut usr1, mut usr2)) = signals else {
            return;
        };
        let mut bursts = 0u64;
        loop {
            tokio::select! {
                _ = usr1.recv() => {
                    if emu.stats().plugged.load(std::sync::atomic::Ordering::Relaxed) {
                        tracing::warn!("SIGUSR1: unplugging the emulated board");
                        emu.unplug();
                    } else {
                        tracing::warn!("SIGUSR1: replugging the emulated board");
                        emu.replug();
                    }
                }
                _ = usr2.recv() => {
                    bursts += 1;
                    tracing::warn!(burst = bursts, "SIGUSR2: garbage on the board link");
                    emu.inject_garbage(board_emulator::garbage_burst(bursts));
                }
            }
        }
    });
    #[cfg(not(unix))]
    let _ = (emu, signals);
}

/// Everything a SITL session is started from (the CLI flags, resolved).
#[derive(Debug, Clone)]
pub struct SitlOptions {
    /// The configuration file's content.
    pub cfg: UsvConfig,
    /// Simulated seconds per wall second; `None` = as fast as possible.
    pub speedup: Option<f64>,
    /// Seed of the world.
    pub seed: u64,
    /// Home [lat, lon], deg.
    pub home: [f64; 2],
    /// Shore map file replacing the world's.
    pub map: Option<PathBuf>,
    /// Ground-station endpoints (may be empty).
    pub gcs: Vec<String>,
    /// REST address, `None` = off.
    pub http: Option<SocketAddr>,
    /// The run folder (already created).
    pub run_dir: PathBuf,
    /// The parameter file.
    pub param_path: PathBuf,
    /// MAVLink 2 signing key of the ground-station links (`None`: unsigned,
    /// loopback endpoints only).
    pub signing: Option<SigningKey>,
    /// `--params FILE`, applied after the configuration and the stored file.
    pub params_file: Option<PathBuf>,
}

/// A running SITL session.
pub struct SitlSession {
    /// The vehicle shared with the front ends (tests and scripted scenarios reach it here).
    #[cfg_attr(not(test), allow(dead_code))]
    pub vehicle: VehicleHandle,
    /// The board emulator (clock, truth, unplug/replug).
    pub emulator: board_emulator::EmulatorHandle,
    /// The autopilot side of the board link.
    pub board: BoardLink,
    /// The ground-station server.
    pub gcs: GcsTlogServer,
    /// Where the REST API listens, if on.
    pub http: Option<SocketAddr>,
    /// The board link address the autopilot opened.
    pub board_addr: BoardAddress,
    /// The loop's rate, Hz.
    pub rate_hz: f64,
    shutdown: watch::Sender<bool>,
    main_loop: tokio::task::JoinHandle<Result<LoopReport, runtime::RuntimeError>>,
    truth_task: tokio::task::JoinHandle<()>,
    saver: ParamSaver,
}

/// Builds and starts every part of a SITL session; `hook` runs at the start
/// of every tick with the tick time (scripted scenarios and tests).
pub async fn start_sitl(
    opts: SitlOptions,
    hook: Option<runtime::TickHook>,
) -> Result<SitlSession, CliError> {
    let cfg = &opts.cfg;
    let mut world = match &cfg.sitl.world {
        Some(w) => w.clone(),
        None => default_world(opts.seed)?,
    };
    world.seed = opts.seed;
    if let Some(map) = &opts.map {
        world.shore = ShoreMap::from_file(map)
            .map_err(|e| CliError::Config(format!("--map {}: {e}", map.display())))?;
    }
    world.validate().map_err(cfg_err)?;
    let shore = world.shore.clone();
    let home_geo = GeoPoint::new(opts.home[0], opts.home[1], 0.0);
    let (vehicle, params_now) =
        build_vehicle(home_geo, cfg, &opts.param_path, opts.params_file.as_deref())?;
    let pcfg = pipeline_config(cfg, &vehicle)?;
    let lcfg = loop_config(&pcfg, cfg.sitl.lockstep);

    // The board emulator owns the plant and the clock.
    let (truth_tx, mut truth_rx) = tokio::sync::mpsc::unbounded_channel::<TruthRow>();
    let tty = opts.run_dir.join("board.tty");
    let transport = match cfg.sitl.board_link {
        BoardLinkKind::Pty => EmulatorTransport::Pty {
            link_path: tty.clone(),
        },
        BoardLinkKind::Udp => EmulatorTransport::Udp {
            bind: "127.0.0.1:0".parse().expect("literal"),
        },
    };
    let emu = board_emulator::spawn(EmulatorConfig {
        thrust_fwd_max_n: world.thrusters.forward_max_n,
        thrust_rev_max_n: world.thrusters.reverse_max_n,
        gnss_h_acc_m: world.sensors.gnss.position_sigma_m.max(0.01),
        world,
        initial: BodyState {
            north_m: cfg.sitl.initial[0],
            east_m: cfg.sitl.initial[1],
            psi_rad: cfg.sitl.initial[2],
            ..Default::default()
        },
        home: home_geo,
        loop_rate_hz: lcfg.rate_hz,
        // Without lockstep the board runs like hardware, in real time.
        speedup: if cfg.sitl.lockstep {
            opts.speedup
        } else {
            Some(1.0)
        },
        lockstep: cfg.sitl.lockstep,
        lockstep_timeout_s: 5.0,
        transport,
        truth: Some(truth_tx),
        battery: cfg.sitl.battery,
        version: board_emulator::emulated_board_version(),
    })
    .map_err(|e| CliError::Run(e.to_string()))?;
    // Lockstep: everyone on the plant's clock. Otherwise the autopilot runs
    // on the wall clock exactly as `usv run` does (board time mapped, jitter measured).
    let clock: Arc<dyn Clock> = if cfg.sitl.lockstep {
        Arc::new(emu.clock())
    } else {
        if opts.speedup != Some(1.0) {
            tracing::warn!("[sitl] lockstep = false runs in real time; --speedup ignored");
        }
        Arc::new(WallClock::new())
    };

    let board_addr = match cfg.sitl.board_link {
        BoardLinkKind::Pty => BoardAddress::Serial {
            path: tty.display().to_string(),
            baud: SITL_BAUD,
        },
        BoardLinkKind::Udp => BoardAddress::UdpOut(
            emu.udp_addr()
                .ok_or_else(|| CliError::Run("emulator has no UDP address".into()))?,
        ),
    };
    let (board, events) = BoardLink::spawn(BoardLinkConfig::new(board_addr.clone(), home_geo));
    let gcs = start_gcs(
        &opts.gcs,
        &vehicle,
        clock.clone(),
        &opts.run_dir,
        opts.signing.as_ref(),
        data_dir(&opts.param_path),
    )
    .await?;
    let http = start_http(
        opts.http,
        &vehicle,
        &shore,
        data_dir(&opts.param_path),
        opts.run_dir.parent().map(Path::to_path_buf),
        gcs.link_watch(),
    )
    .await?;

    let truth_path = opts.run_dir.join("truth.csv");
    let mut truth_csv = TruthCsv::create(&truth_path).map_err(|e| CliError::Io(e.to_string()))?;
    let truth_task = tokio::spawn(async move {
        let mut n: u64 = 0;
        while let Some(r) = truth_rx.recv().await {
            truth_csv.write(&r);
            n += 1;
            if n.is_multiple_of(500) {
                truth_csv.flush();
            }
        }
        truth_csv.flush();
    });
    let saver = spawn_param_saver(vehicle.clone(), opts.param_path.clone(), params_now);
    // Scripted unplugs, on simulated time.
    for &[t0, t1] in &cfg.sitl.unplug_windows_s {
        let (e, c) = (emu.clone(), emu.clock());
        tokio::spawn(async move {
            c.sleep_until(t0).await;
            e.unplug();
            c.sleep_until(t1).await;
            e.replug();
        });
    }
    // Scripted board resets (clock restart without re-enumeration).
    for &t in &cfg.sitl.board_resets_s {
        let (e, c) = (emu.clone(), emu.clock());
        tokio::spawn(async move {
            c.sleep_until(t).await;
            e.reset_board();
        });
    }
    let (shutdown, shutdown_rx) = watch::channel(false);
    let rate_hz = lcfg.rate_hz;
    let main_loop = tokio::spawn(runtime::run(
        lcfg,
        pcfg,
        LoopIo {
            clock,
            board: board.clone(),
            events,
            vehicle: vehicle.clone(),
            collisions: Some(emu.contact_counter()),
            shutdown: shutdown_rx,
            status: None,
            hook,
            flight_log: Some(flight_log(&opts.run_dir)?),
        },
    ));
    Ok(SitlSession {
        vehicle,
        emulator: emu,
        board,
        gcs,
        http,
        board_addr,
        rate_hz,
        shutdown,
        main_loop,
        truth_task,
        saver,
    })
}

impl SitlSession {
    /// Stops the loop and the emulator, saves the parameters, flushes the logs.
    pub async fn stop(self) -> Result<LoopReport, CliError> {
        let _ = self.shutdown.send(true);
        let report = match self.main_loop.await {
            Ok(r) => r.map_err(|e| CliError::Run(e.to_string()))?,
            Err(e) => return Err(CliError::Run(format!("autopilot loop task: {e}"))),
        };
        self.emulator.stop();
        self.saver.finish().await;
        let _ = tokio::time::timeout(Duration::from_secs(2), self.truth_task).await;
        self.gcs.abort();
        Ok(report)
    }
}

async fn sitl_main(args: &SitlArgs, realtime: Arc<Realtime>) -> Result<(), CliError> {
    let mut stop = shutdown_on_signal();
    let signals = board_signals();
    let cfg = UsvConfig::load(args.config.as_deref()).map_err(cfg_err)?;
    // A bad --params file is refused before anything starts.
    if let Some(p) = &args.params {
        param_file::load_user_file(p).map_err(CliError::Config)?;
    }
    let speedup = parse_speedup(args.speedup)?;
    let http = parse_http(http_address(
        args.http.as_deref(),
        cfg.links.http.as_deref(),
    ))?;
    let home = match &args.home {
        Some(h) => parse_home(h).map_err(cfg_err)?,
        None => cfg.sitl.home.unwrap_or(DEFAULT_HOME),
    };
    let RunFiles {
        run_dir,
        param_path,
        gcs,
        signing,
    } = open_run(&cfg, &args.gcs, args.signing_key.as_deref())?;
    let lockstep = cfg.sitl.lockstep;
    let opts = SitlOptions {
        cfg,
        speedup,
        seed: args.seed,
        home,
        map: args.map.clone(),
        gcs: gcs.clone(),
        http,
        run_dir: run_dir.clone(),
        param_path: param_path.clone(),
        signing: signing.clone(),
        params_file: args.params.clone(),
    };
    let session = start_sitl(opts, None).await?;

    println!(
        "usv sitl: home {:.6},{:.6}, seed {}, speedup {}, loop {} Hz, lockstep {}",
        home[0],
        home[1],
        args.seed,
        speedup.map_or("max".to_string(), |s| s.to_string()),
        session.rate_hz,
        lockstep
    );
    for (ep, a) in gcs.iter().zip(session.gcs.local_ends()) {
        println!("usv sitl: ground station {ep} (local {a})");
    }
    print_signing("usv sitl", signing.as_ref());
    match session.http {
        Some(a) => println!("usv sitl: REST API http://{a}/"),
        None => println!("usv sitl: REST API off"),
    }
    println!(
        "usv sitl: board link {} (emulated board)",
        session.board_addr
    );
    println!(
        "usv sitl: logs in {} (session.tlog, flight_log.csv, truth.csv, usv.log, timing.json), parameters in {}",
        run_dir.display(),
        param_path.display()
    );

    spawn_board_signals(session.emulator.clone(), signals);
    let _ = stop.wait_for(|&s| s).await;
    let board = session.board.clone();
    let report = session.stop().await?;
    report_timing(&run_dir, &report, &board, &realtime.status());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::session::{DEFAULT_HTTP, spawn_gcs_link_feed};
    use super::*;

    /// The dashboard counts ground stations heard a GCS heartbeat from
    /// within 3 s: a pymavlink-like client sending one shows as 1, a second
    /// as 2, and the count falls back once they stop.
    #[tokio::test(start_paused = true)]
    async fn dashboard_counts_ground_stations_heard() {
        use mavlink::dialects::common::*;
        use web_api::VehicleApi;
        let vehicle = VehicleHandle::new(autopilot::vehicle::Vehicle::new(
            GeoPoint::new(47.0, 8.0, 0.0),
            autopilot::params::Params::default(),
            autopilot::model::VesselParams::default(),
        ));
        let gcs = mavlink_bridge::gcs::GcsServer::spawn(
            &["udpin:127.0.0.1:0".to_string()],
            vehicle.clone(),
            mavlink_bridge::gcs::GcsConfig::default(),
        )
        .await
        .unwrap();
        let api = web_api::handle::HandleApi::new(vehicle, None, Vec::new());
        let _feed = spawn_gcs_link_feed(&api, gcs.link_watch());
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let frame = mavlink_bridge::codec::encode_v2(1, 255, 190, &hb);
        let to = gcs.local_addrs()[0];
        let a = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let b = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let count = |api: &web_api::handle::HandleApi| api.status().link.gcs_count;
        assert_eq!(count(&api), 0, "nobody heard yet");
        a.send_to(&frame, to).await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(count(&api), 1);
        let age = api.status().link.gcs_last_heartbeat_s.unwrap();
        assert!((0.0..=0.6).contains(&age), "last heartbeat {age} s ago");
        for _ in 0..4 {
            a.send_to(&frame, to).await.unwrap();
            b.send_to(&frame, to).await.unwrap();
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
        assert_eq!(count(&api), 2, "two ground stations at 1 Hz");
        // Both stop: after more than 3 s neither counts.
        tokio::time::sleep(Duration::from_secs(4)).await;
        assert_eq!(count(&api), 0);
    }

    #[test]
    fn speedup_zero_and_infinity_mean_flat_out() {
        assert_eq!(parse_speedup(0.0).unwrap(), None);
        assert_eq!(parse_speedup(f64::INFINITY).unwrap(), None);
        assert_eq!(parse_speedup(10.0).unwrap(), Some(10.0));
        assert!(parse_speedup(-1.0).is_err());
        assert!(parse_speedup(f64::NAN).is_err());
    }

    #[test]
    fn embedded_map_and_world_are_valid() {
        let w = default_world(7).unwrap();
        w.validate().unwrap();
        assert!(!w.shore.is_empty());
        assert_eq!(w.seed, 7);
    }

    #[test]
    fn http_off_and_addresses_parse() {
        assert_eq!(parse_http("off").unwrap(), None);
        assert!(parse_http("127.0.0.1:0").unwrap().is_some());
        assert!(parse_http("localhost").is_err());
    }

    #[test]
    fn an_explicit_http_flag_wins_over_the_config_even_at_the_default() {
        let cfg = Some("0.0.0.0:9000");
        assert_eq!(http_address(Some(DEFAULT_HTTP), cfg), DEFAULT_HTTP);
        assert_eq!(http_address(Some("off"), cfg), "off");
        assert_eq!(http_address(None, cfg), "0.0.0.0:9000");
        assert_eq!(http_address(None, None), DEFAULT_HTTP);
    }
}

#[cfg(test)]
mod link_tests;
#[cfg(test)]
mod serial_gcs_tests;
