//! `usv`: the autopilot service and its simulators.
//!
//! One binary, seven subcommands: `run` (real boat, board on a serial port),
//! `sitl` (rapier2d plant + emulated board + autopilot + ground-station links),
//! `sim` (headless lockstep batch run with CSV/JSON/SVG output), `sweep`
//! (several `sim` runs overlaid, the paper's Figs. 6-7), `envelope` (the
//! shipped gains over a box of truth boats, loop rates, starts and faults)
//! `identify` (the nominal model fitted to logs) and `tune` (robust gains
//! for a vessel file).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

mod board_emulator;
mod clock;
mod config;
mod envelope;
mod flight_log;
mod gcs_tlog;
mod identify;
mod logging;
mod param_file;
mod realtime;
mod runtime;
mod signing_key;
mod sim;
mod sitl;
mod tune;

/// Command line of the `usv` binary.
#[derive(Debug, Parser)]
#[command(
    name = "usv",
    version,
    about = "Energy-based (IDA-PBC) autopilot for under-actuated surface vessels"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Headless lockstep simulation of one scenario; prints a JSON summary.
    Sim(sim::SimArgs),
    /// Several simulations of one scenario with one key varied, overlaid in one plot.
    Sweep(sim::SweepArgs),
    /// The shipped gains over a box of truth boats, loop rates, starts and faults.
    Envelope(envelope::EnvelopeArgs),
    /// Fit the nominal vessel model to logs (estimates and asked thrust); writes a vessel TOML.
    Identify(identify::IdentifyArgs),
    /// Robust gains for a vessel file: CMA-ES on the p90 CG RMS over truth draws; writes a parameter file and a report.
    Tune(tune::TuneArgs),
    /// Software in the loop: simulated boat and board, real autopilot and links.
    Sitl(SitlArgs),
    /// The autopilot on a real boat: board on a serial port.
    Run(RunArgs),
}

/// Flags of `usv sitl` (a contract for outside tests, docs/architecture.md).
#[derive(Debug, Args)]
pub struct SitlArgs {
    /// Simulated seconds per wall-clock second (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Ground-station endpoint, repeatable: udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT, serial:PATH:BAUD (a telemetry radio; needs --signing-key unless PATH is a pseudo-terminal).
    #[arg(long = "gcs")]
    pub gcs: Vec<String>,
    /// Address of the REST API and dashboard, or `off` [default: the config
    /// file's `links.http`, else 127.0.0.1:8080]. Given here, it wins over the file.
    #[arg(long)]
    pub http: Option<String>,
    /// Home position as LAT,LON in degrees.
    #[arg(long)]
    pub home: Option<String>,
    /// Shore/obstacle map file (TOML) instead of the embedded one.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Seed of the simulated environment and sensors.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Configuration file (TOML): vessel, gains, links.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// MAVLink 2 signing on every ground-station link: FILE holds a passphrase, the key is its SHA-256 (MAVProxy's `signing setup PASSPHRASE`). Needed for a non-loopback --gcs and for a serial one that is not a pseudo-terminal.
    #[arg(long = "signing-key", value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Parameter file (MAVProxy `NAME VALUE` or QGroundControl `.params`)
    /// applied after the configuration and the stored parameter file.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Do not ask for real-time scheduling (SCHED_FIFO, mlockall) of the
    /// autopilot threads; by default it is asked for whenever the run is
    /// paced to the wall clock (`usv run`, `usv sitl` at --speedup 1).
    #[arg(long = "no-rt")]
    pub no_rt: bool,
}

/// Flags of `usv run` (a contract for outside tests, docs/architecture.md).
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Motor/sensor board link, e.g. serial:/dev/ttyUSB0:921600.
    #[arg(long)]
    pub board: String,
    /// Ground-station endpoint, repeatable (see `usv sitl --help`).
    #[arg(long = "gcs")]
    pub gcs: Vec<String>,
    /// Address of the REST API and dashboard, or `off` [default: the config
    /// file's `links.http`, else 127.0.0.1:8080]. Given here, it wins over the file.
    #[arg(long)]
    pub http: Option<String>,
    /// Configuration file (TOML): vessel, gains, links.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// MAVLink 2 signing key file (a passphrase; see `usv sitl --help`).
    #[arg(long = "signing-key", value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Parameter file (MAVProxy `NAME VALUE` or QGroundControl `.params`)
    /// applied after the configuration and the stored parameter file.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Do not ask for real-time scheduling (SCHED_FIFO, mlockall) of the
    /// autopilot threads; by default it is asked for whenever the run is
    /// paced to the wall clock (`usv run`, `usv sitl` at --speedup 1).
    #[arg(long = "no-rt")]
    pub no_rt: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => sim::run_sim(&args),
        Command::Sweep(args) => sim::run_sweep(&args),
        Command::Envelope(args) => envelope::run_envelope(&args),
        Command::Identify(args) => identify::run_identify(&args),
        Command::Tune(args) => tune::run_tune(&args),
        Command::Sitl(args) => sitl::run_sitl(&args),
        Command::Run(args) => sitl::run_real(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("usv: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
