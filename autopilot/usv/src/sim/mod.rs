//! `usv sim` and `usv sweep`: headless, lockstep, deterministic for a seed.
//!
//! The loop order of one control period (STYLE.md: spelled out):
//! 1. drain the sensor readings the plant produced since the last tick and
//!    feed them to the estimator (or take the exact state);
//! 2. sample the reference at t and run the pipeline (observer, controller,
//!    allocation);
//! 3. log the row (truth, estimate, reference, errors, thrust, disturbance, H_d);
//! 4. hold the command and advance the plant by one control period.

mod output;
pub mod overrides;
pub(crate) mod plot;
pub mod scenario;

use std::path::PathBuf;
use std::time::Instant;

use autopilot::VesselState;
use autopilot::guidance::{Limits, Reference};
use autopilot::ident::IdentSequence;
use autopilot::nav::{GnssSample, ImuSample};
use autopilot::pipeline::{Pipeline, StateSource};
use autopilot::vehicle::Mode;
use clap::Args;
use nalgebra::Vector2;
use thiserror::Error;

pub use output::{Row, Summary};

use crate::flight_log::RawSamples;
use scenario::{Scenario, StateFrom};

/// Errors of the command line; each maps to an exit code.
#[derive(Debug, Error)]
pub enum CliError {
    /// Bad flags.
    #[error("{0}")]
    Usage(String),
    /// A scenario, key or value is wrong: says what to set.
    #[error("{0}")]
    Config(String),
    /// Writing the results failed.
    #[error("{0}")]
    Io(String),
    /// The simulation itself failed (plant error, NaN).
    #[error("{0}")]
    Run(String),
}

/// The worker pool of a batch command (`envelope`, `tune`): `jobs` threads,
/// every core when not given; returns the count with the pool.
pub fn job_pool(jobs: Option<usize>) -> Result<(usize, rayon::ThreadPool), CliError> {
    let jobs = jobs.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| CliError::Run(format!("cannot start {jobs} worker threads: {e}")))?;
    Ok((jobs, pool))
}

impl CliError {
    /// Exit code: 2 for anything the user must fix in the command or files, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Usage(_) | CliError::Config(_) => 2,
            CliError::Io(_) | CliError::Run(_) => 1,
        }
    }
}

/// Flags of `usv sim` (a contract for outside tests, docs/architecture.md).
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Built-in scenario name (paper, bow, circle, harbor, beach, ident) or a scenario TOML file.
    #[arg(long)]
    pub scenario: String,
    /// Controller: ida-pbc or los-pid (default: the scenario's).
    #[arg(long)]
    pub controller: Option<String>,
    /// Simulated duration, s (default: the scenario's).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seed of the environment and sensor noise (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Folder for run.csv, summary.json and the SVG plots (created).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override any scenario key, e.g. `--set kd=2.5 --set world.environment.current.speed_m_s=0.5`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Parameter file (MAVLink names; MAVProxy `NAME VALUE` or QGroundControl
    /// `.params`) applied after the scenario, before `--set`.
    #[arg(long)]
    pub params: Option<PathBuf>,
}

/// Flags of `usv sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Built-in scenario name or scenario TOML file.
    #[arg(long)]
    pub scenario: String,
    /// The key to vary and its values, e.g. `kd=0.5,2.5` or `s22=-500,-1500`.
    #[arg(long)]
    pub vary: String,
    /// Controller: ida-pbc or los-pid (default: the scenario's).
    #[arg(long)]
    pub controller: Option<String>,
    /// Simulated duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Folder for sweep.json and the overlay plots (created).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Further overrides applied to every run.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Parameter file applied to every run, after the scenario, before `--set`.
    #[arg(long)]
    pub params: Option<PathBuf>,
}

fn scenario_sets(
    controller: &Option<String>,
    duration: Option<f64>,
    seed: Option<u64>,
    set: &[String],
) -> Vec<String> {
    let mut sets = Vec::new();
    if let Some(c) = controller {
        sets.push(format!("controller={c}"));
    }
    if let Some(d) = duration {
        sets.push(format!("duration_s={d:?}"));
    }
    if let Some(s) = seed {
        sets.push(format!("world.seed={s}"));
    }
    sets.extend(set.iter().cloned());
    sets
}

fn check_controller(c: &Option<String>) -> Result<(), CliError> {
    match c.as_deref() {
        None | Some("ida-pbc") | Some("los-pid") => Ok(()),
        Some(other) => Err(CliError::Usage(format!(
            "--controller `{other}`: use ida-pbc or los-pid"
        ))),
    }
}

/// `usv sim`: runs one scenario, writes the outputs, prints the summary.
pub fn run_sim(args: &SimArgs) -> Result<(), CliError> {
    check_controller(&args.controller)?;
    let sets = scenario_sets(&args.controller, args.duration, args.seed, &args.set);
    let scenario = Scenario::load_with_params(&args.scenario, args.params.as_deref(), &sets)?;
    let run = simulate(&scenario)?;
    if let Some(dir) = &args.out {
        output::write_run(dir, &scenario, &run)?;
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&run.summary).map_err(|e| CliError::Io(e.to_string()))?
    );
    if let Some(why) = &run.summary.diverged_reason {
        return Err(CliError::Run(format!("scenario `{}` {why}", scenario.name)));
    }
    if run.summary.engaged_fraction == 0.0 {
        return Err(CliError::Run(format!(
            "scenario `{}`: the controller never engaged (motors neutral on every tick: \
             no usable state estimate or reference)",
            scenario.name
        )));
    }
    Ok(())
}

/// `usv sweep`: one run per value of the varied key, overlaid.
pub fn run_sweep(args: &SweepArgs) -> Result<(), CliError> {
    check_controller(&args.controller)?;
    let (key, values) = args.vary.split_once('=').ok_or_else(|| {
        CliError::Usage(format!("--vary `{}`: expected key=v1,v2,...", args.vary))
    })?;
    let values: Vec<&str> = values
        .split(',')
        .map(str::trim)
        .filter(|v| !v.is_empty())
        .collect();
    if values.is_empty() {
        return Err(CliError::Usage(format!(
            "--vary `{}`: no values",
            args.vary
        )));
    }
    let base = scenario_sets(&args.controller, args.duration, args.seed, &args.set);
    let mut runs = Vec::new();
    for v in &values {
        let mut sets = base.clone();
        sets.push(format!("{key}={v}"));
        let scenario = Scenario::load_with_params(&args.scenario, args.params.as_deref(), &sets)?;
        let run = simulate(&scenario)?;
        runs.push((format!("{key}={v}"), scenario, run));
    }
    if let Some(dir) = &args.out {
        output::write_sweep(dir, &runs)?;
    }
    let summaries: Vec<serde_json::Value> = runs
        .iter()
        .map(|(label, _, r)| serde_json::json!({ "label": label, "summary": r.summary }))
        .collect();
    println!(
        "{}",
        serde_json::to_string_pretty(&summaries).map_err(|e| CliError::Io(e.to_string()))?
    );
    Ok(())
}

/// A finished run: every logged row and the summary.
pub struct Run {
    /// One row per control tick.
    pub rows: Vec<Row>,
    /// The summary printed on stdout.
    pub summary: Summary,
}

fn to_body(s: &physics::BodyState) -> VesselState {
    VesselState {
        north_m: s.north_m,
        east_m: s.east_m,
        psi_rad: s.psi_rad,
        u_m_s: s.u_m_s,
        v_m_s: s.v_m_s,
        r_rad_s: s.r_rad_s,
    }
}

/// Runs one scenario in lockstep: the plant advances one control period per tick.
pub fn simulate(scenario: &Scenario) -> Result<Run, CliError> {
    simulate_with(scenario, true)
}

/// [`simulate`] with the plant's contact gate on or off (off: rapier steps
/// on every internal step, as before the gate; for the benchmark).
pub fn simulate_with(scenario: &Scenario, contact_gate: bool) -> Result<Run, CliError> {
    let started = Instant::now();
    let model = &scenario.pipeline.model;
    let limits = Limits::ceiling_of(model);
    let reference: Option<Box<dyn Reference>> = match &scenario.reference {
        Some(spec) => Some(spec.build(&limits, None).map_err(|e| {
            CliError::Config(format!("scenario `{}`: reference: {e}", scenario.name))
        })?),
        None => None,
    };
    let mut ident = scenario
        .ident
        .then(|| IdentSequence::new(scenario.pipeline.params.ident, 0.0, model));
    let mut pipeline = Pipeline::new(scenario.pipeline.clone())
        .map_err(|e| CliError::Config(format!("scenario `{}`: pipeline: {e}", scenario.name)))?;
    let i = &scenario.initial;
    let initial = physics::BodyState {
        north_m: i.north_m,
        east_m: i.east_m,
        psi_rad: i.psi_deg.to_radians(),
        u_m_s: i.u_m_s,
        v_m_s: i.v_m_s,
        r_rad_s: i.r_rad_s,
    };
    let mut plant = physics::Plant::new(scenario.world.clone(), initial)
        .map_err(|e| CliError::Config(format!("scenario `{}`: world: {e}", scenario.name)))?;
    plant.set_contact_gate(contact_gate);

    let dt = scenario.pipeline.dt_s();
    let steps = (scenario.duration_s / dt).round() as u64;
    let bounds = Bounds::of(model, scenario.pipeline.ideal_thrusters);
    let mut diverged = None;
    let mut rows = Vec::with_capacity(steps as usize + 1);
    for k in 0..=steps {
        let t = k as f64 * dt;
        let readings = plant.drain_sensor_readings();
        let mut raw = RawSamples::default();
        for imu in &readings.imu {
            let m = imu_sample(imu);
            raw.imu(&m);
            if scenario.state == StateFrom::Estimator {
                // A rejected sample is logged by the estimator's health; the run goes on.
                let _ = pipeline.on_imu(&m);
            }
        }
        for g in &readings.gnss {
            let g = gnss_sample(g, &scenario.world.sensors.gnss);
            raw.gnss(&g);
            if scenario.state == StateFrom::Estimator {
                let _ = pipeline.on_gnss(&g);
            }
        }
        let truth = plant.truth();
        let r = reference.as_ref().map(|r| r.sample(t));
        // Without a reference (ident) the bound is the distance from the start.
        let anchor = r.map_or(Vector2::new(initial.north_m, initial.east_m), |r| r.pos_m);
        if let Some(why) = bounds.violated(&truth, anchor) {
            diverged = Some(format!("diverged at t = {t:.3} s: {why}"));
            break;
        }
        let source = match scenario.state {
            StateFrom::Exact => StateSource::Exact(to_body(&truth)),
            StateFrom::Estimator => StateSource::Estimator,
        };
        // The manoeuvre switches on the heading the vehicle would see.
        let psi = match source {
            StateSource::Exact(s) => Some((s.psi_rad, s.r_rad_s)),
            StateSource::Estimator => pipeline
                .steering_estimate(t)
                .map(|e| (e.state.psi_rad, e.state.r_rad_s)),
        };
        let command = ident.as_mut().and_then(|seq| seq.step(t, psi));
        // What the board reports at the end of the period (ACTUATOR_OUTPUT_STATUS).
        let measured = plant.applied_thrust_n();
        pipeline.on_thrust_feedback(measured[0], measured[1]);
        let out = match command {
            Some(c) => pipeline.tick_open_loop(t, dt, source, c.left_n, c.right_n),
            None => pipeline.tick(t, dt, source, r),
        };
        let applied = plant.applied_thrust_n();
        let tau_d = plant.disturbance_body();
        let cg = Vector2::new(truth.north_m, truth.east_m);
        // The estimate logged: the filter's own (not the steering output,
        // whose fix corrections lag by fix_smoothing_s: a fit on it would
        // read that lag as the hull's), with its stds; exact: the state.
        let (logged, pos_std, psi_std) = match (scenario.state, out.state) {
            (_, None) => (None, f64::NAN, f64::NAN),
            (StateFrom::Exact, Some(s)) => (Some(s), 0.0, 0.0),
            (StateFrom::Estimator, Some(_)) => pipeline
                .estimator()
                .estimate(t)
                .map_or((None, f64::NAN, f64::NAN), |e| {
                    (Some(e.state), e.position_std_m, e.heading_std_rad)
                }),
        };
        let mut row = Row {
            t_s: t,
            north_m: truth.north_m,
            east_m: truth.east_m,
            psi_rad: truth.psi_rad,
            u_m_s: truth.u_m_s,
            v_m_s: truth.v_m_s,
            r_rad_s: truth.r_rad_s,
            est_north_m: logged.map_or(f64::NAN, |s| s.north_m),
            est_east_m: logged.map_or(f64::NAN, |s| s.east_m),
            est_psi_rad: logged.map_or(f64::NAN, |s| s.psi_rad),
            ref_north_m: r.map_or(f64::NAN, |r| r.pos_m.x),
            ref_east_m: r.map_or(f64::NAN, |r| r.pos_m.y),
            cg_error_m: r.map_or(f64::NAN, |r| (cg - r.pos_m).norm()),
            lookahead_error_m: if r.is_some() {
                out.control.tracking_error_m.norm()
            } else {
                f64::NAN
            },
            cmd_left_n: out.left_n,
            cmd_right_n: out.right_n,
            applied_left_n: applied[0],
            applied_right_n: applied[1],
            tau_d_u_n: tau_d.x,
            tau_d_v_n: tau_d.y,
            tau_d_r_n_m: tau_d.z,
            tau_hat_u_n: out.disturbance_n.x,
            tau_hat_v_n: out.disturbance_n.y,
            tau_hat_r_n_m: out.disturbance_n.z,
            hd_j: out.control.hd_j,
            saturated: out.saturated,
            neutral: out.neutral,
            contacts: plant.contact_stats().events,
            est_u_m_s: logged.map_or(f64::NAN, |s| s.u_m_s),
            est_v_m_s: logged.map_or(f64::NAN, |s| s.v_m_s),
            est_r_rad_s: logged.map_or(f64::NAN, |s| s.r_rad_s),
            est_pos_std_m: pos_std,
            est_psi_std_rad: psi_std,
            mode: if scenario.ident {
                Mode::Guided.name()
            } else {
                Mode::Auto.name()
            },
            armed: true,
            ident_phase: command.map_or("", |c| c.phase.name()),
            thruster_tau_est_s: pipeline.thruster_time_constant_s(),
            ..Row::default()
        };
        raw.fill(&mut row);
        rows.push(row);
        if k < steps {
            match plant.step(out.left_n, out.right_n, dt) {
                Ok(()) => {}
                Err(e @ physics::PhysicsError::Diverged { .. }) => {
                    diverged = Some(format!("diverged in the plant step at t = {t:.3} s: {e}"));
                    break;
                }
                Err(e) => return Err(CliError::Run(format!("plant step at t = {t:.3} s: {e}"))),
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let ticks = rows.len().saturating_sub(1) as u64;
    let summary = Summary::from_rows(
        scenario,
        &rows,
        ticks,
        wall,
        &scenario.world.thrusters,
        diverged,
    );
    Ok(Run { rows, summary })
}

/// Physical bounds of the state: beyond them a run has diverged (the hull
/// cannot get there under its own thrust), and the simulation stops.
#[derive(Clone, Copy, Debug)]
pub struct Bounds {
    /// Largest |u| and |v|: 3x the model's top speed, m/s (infinite with ideal thrusters).
    pub speed_m_s: f64,
    /// Largest |r|: 3x the steady yaw rate of the largest yaw moment, rad/s
    /// (infinite with ideal thrusters).
    pub yaw_rate_rad_s: f64,
    /// Largest distance of the CG from p_d(t), m: four times the farthest
    /// start `usv envelope` samples (25 m).
    pub distance_m: f64,
}

impl Bounds {
    /// The bounds for the controller's nominal model. Ideal thrusters have
    /// no limits, hence no top speed or yaw rate (the paper's start asks up
    /// to 180 kN for a few milliseconds and spins the hull at 50 rad/s before
    /// it converges): there only the distance and finiteness bound the state.
    pub fn of(model: &autopilot::model::VesselParams, ideal_thrusters: bool) -> Self {
        let top = model.max_speed_m_s();
        let r_top = model.max_yaw_moment_n_m() / model.d33_n_m_s.max(1e-9);
        if ideal_thrusters {
            return Self {
                speed_m_s: f64::INFINITY,
                yaw_rate_rad_s: f64::INFINITY,
                distance_m: 100.0,
            };
        }
        Self {
            speed_m_s: 3.0 * if top.is_finite() { top } else { 10.0 },
            yaw_rate_rad_s: 3.0 * if r_top.is_finite() { r_top } else { 5.0 },
            distance_m: 100.0,
        }
    }

    /// Why `truth` is outside the bounds (None when inside).
    pub fn violated(
        &self,
        truth: &physics::BodyState,
        reference_m: Vector2<f64>,
    ) -> Option<String> {
        if !truth.is_finite() {
            return Some("the plant state is not finite".into());
        }
        let far = (Vector2::new(truth.north_m, truth.east_m) - reference_m).norm();
        if truth.u_m_s.abs() > self.speed_m_s {
            Some(format!(
                "|u| = {:.2} m/s beyond {:.2} m/s (3x top speed)",
                truth.u_m_s.abs(),
                self.speed_m_s
            ))
        } else if truth.v_m_s.abs() > self.speed_m_s {
            Some(format!(
                "|v| = {:.2} m/s beyond {:.2} m/s (3x top speed)",
                truth.v_m_s.abs(),
                self.speed_m_s
            ))
        } else if truth.r_rad_s.abs() > self.yaw_rate_rad_s {
            Some(format!(
                "|r| = {:.2} rad/s beyond {:.2} rad/s",
                truth.r_rad_s.abs(),
                self.yaw_rate_rad_s
            ))
        } else if far > self.distance_m {
            Some(format!(
                "CG {far:.1} m from the reference, beyond {:.0} m",
                self.distance_m
            ))
        } else {
            None
        }
    }
}

fn imu_sample(r: &physics::ImuReading) -> ImuSample {
    ImuSample {
        time_s: r.time_of_validity_s,
        gyro_z_rad_s: r.yaw_rate_rad_s,
        accel_fwd_m_s2: r.accel_forward_m_s2,
        accel_stbd_m_s2: r.accel_starboard_m_s2,
    }
}

fn gnss_sample(r: &physics::GnssReading, cfg: &physics::GnssConfig) -> GnssSample {
    GnssSample {
        time_s: r.time_of_validity_s,
        north_m: r.north_m,
        east_m: r.east_m,
        horizontal_accuracy_m: cfg.position_sigma_m,
        velocity_ne_m_s: Some([r.velocity_north_m_s, r.velocity_east_m_s]),
        speed_accuracy_m_s: cfg.velocity_sigma_m_s,
        heading_rad: r.heading_rad,
    }
}
