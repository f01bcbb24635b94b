//! The fixed-rate autopilot loop, one code path for `usv sitl` and `usv run`.
//!
//! Each tick at t_k = k / LOOP_RATE_HZ on the injected [`Clock`]:
//! 1. board events up to t_k go to the estimator (IMU predict, GNSS update);
//!    in lockstep (SITL) the loop first waits for the board's end-of-tick
//!    marker (ACTUATOR_OUTPUT_STATUS stamped >= t_k), so it sees exactly the
//!    sensor frames up to t_k whatever the wall-clock speed;
//! 2. the vehicle observes estimate, health, board liveness and the
//!    controller's signals (failsafes, mission progress) and gives the
//!    reference for t_k (`None` = neutral);
//! 3. the pipeline runs observer -> IDA-PBC -> allocation;
//! 4. the thrusts go to the board as SET_ACTUATOR_CONTROL_TARGET, stamped
//!    with the tick's board time; the heartbeat (armed bit) once a second.
//!
//! Motors are neutral when disarmed or without a reference, when the board is
//! silent for FS_BOARD_TMO or gone, and when the estimate is not healthy.
//! A vanished board resets the estimator (its state is stale on replug).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use autopilot::nav::{GnssSample, ImuSample};
use autopilot::pipeline::{Pipeline, PipelineConfig, PipelineError, StateSource, TickOutput};
use autopilot::vehicle::{Battery, Severity};
use autopilot::vehicle::{GnssFixReport, NavStatus, Observation, VehicleHandle};
use mavlink::dialects::common::MavSeverity;
use mavlink_bridge::board::{
    BatteryReading, BoardEvent, BoardLink, BoardVersion, GnssReading, ImuReading, PROTOCOL_VERSION,
    thrust_to_command,
};
use serde::Serialize;
use thiserror::Error;
use tokio::sync::{mpsc, watch};

use crate::clock::Clock;
use crate::flight_log::{FlightLogger, RawSamples, Row};

/// Errors that stop the loop from starting.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// The control pipeline rejected its configuration.
    #[error("control pipeline: {0}")]
    Pipeline(#[from] PipelineError),
    /// The loop rate is out of range.
    #[error("LOOP_RATE_HZ = {0} is invalid: must be in [1, 1000] Hz")]
    Rate(f64),
}

/// Fixed settings of the loop.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// Tick rate, Hz. Range [1, 1000]. Default 50.
    pub rate_hz: f64,
    /// Wait for the board's end-of-tick marker before each tick (SITL lockstep).
    pub lockstep: bool,
    /// Longest wait for that marker, wall s (only hit when the board is wedged).
    pub barrier_timeout_s: f64,
    /// Forward thrust of one thruster at command 1.0 (nominal model), N.
    pub thrust_fwd_max_n: f64,
    /// Reverse thrust of one thruster at command -1.0 (nominal model), N.
    pub thrust_rev_max_n: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            lockstep: false,
            barrier_timeout_s: 2.0,
            thrust_fwd_max_n: 119.7,
            thrust_rev_max_n: 66.7,
        }
    }
}

/// What the loop shares with the rest of the process.
pub struct LoopIo {
    /// The time base (wall or simulated).
    pub clock: Arc<dyn Clock>,
    /// The board link's command side.
    pub board: BoardLink,
    /// The board link's events.
    pub events: mpsc::Receiver<BoardEvent>,
    /// The vehicle shared with the ground-station and REST front ends.
    pub vehicle: VehicleHandle,
    /// SITL only: the plant's shore-contact counter (a collision sensor).
    pub collisions: Option<Arc<AtomicU64>>,
    /// Set to true to stop the loop.
    pub shutdown: watch::Receiver<bool>,
    /// Receives the latest tick for logging and dashboards.
    pub status: Option<watch::Sender<LoopStatus>>,
    /// Runs at the start of every tick with the tick time (scripted scenarios, tests).
    pub hook: Option<TickHook>,
    /// The run folder's flight log (one row per tick, [`crate::flight_log`]).
    pub flight_log: Option<FlightLogger>,
}

/// A function run at the start of every tick: `(t_s, vehicle)`.
pub type TickHook = Box<dyn FnMut(f64, &mut autopilot::vehicle::Vehicle) + Send>;

/// One tick, as published to loggers.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct LoopStatus {
    /// Tick time, s.
    pub t_s: f64,
    /// What the pipeline decided.
    pub output: TickOutput,
    /// Thrust sent [left, right], N (after the neutral rules).
    pub thrust_n: [f64; 2],
    /// Board alive this tick.
    pub board_alive: bool,
    /// The pipeline steers by the estimate this tick (healthy, or dead
    /// reckoning within NAV_DR_MAX_STD).
    pub nav_ok: bool,
}

/// Timing figures of a finished loop.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LoopReport {
    /// Ticks run.
    pub ticks: u64,
    /// Lockstep waits for the board's marker that timed out.
    pub barrier_misses: u64,
    /// Lockstep resynchronisations (the board waited at a tick the loop had passed).
    pub resyncs: u64,
    /// Ticks skipped because the loop fell more than one period behind (wall clock only).
    pub overruns: u64,
    /// Wall clock only: tick interval minus the nominal period (sensor-triggered
    /// ticks), or wake-up lateness against the schedule (timer ticks), s.
    pub jitter_s: Percentiles,
    /// Compute time of one tick (pipeline and vehicle), s.
    pub compute_s: Percentiles,
    /// Simulated seconds per wall second over the whole run.
    pub sim_speed: f64,
    /// Flight-log rows written.
    pub flight_log_rows: u64,
    /// Flight-log rows dropped because the disk was behind.
    pub flight_log_dropped: u64,
    /// Board resets detected (its clock restarted without the link closing).
    pub board_resets: u64,
    /// Board crystal rate error against the loop clock, ppm (positive: the
    /// board's clock runs fast); from a line fit of the least-delayed clock
    /// offsets over the last 2 minutes, `None` before 10 s of data.
    pub board_clock_skew_ppm: Option<f64>,
    /// Sensor samples dropped because they mapped to a time before an
    /// earlier one of the same sensor (the estimator never goes back).
    pub samples_out_of_order: u64,
}

/// Order statistics of a sample.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Percentiles {
    /// Number of samples.
    pub n: usize,
    /// Median.
    pub median: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl Percentiles {
    /// Statistics of `xs` (all zero when empty).
    pub fn of(xs: &[f64]) -> Self {
        if xs.is_empty() {
            return Self::default();
        }
        let mut v = xs.to_vec();
        v.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Self {
            n: v.len(),
            median: q(0.5),
            p99: q(0.99),
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
        }
    }
}

const SAMPLES_MAX: usize = 200_000;

/// A board stamp this far (s) behind the time the mapping expects is a
/// board reset: its clock restarted. IMU and end-of-tick stamps are "now"
/// on the board (transport delay is milliseconds), so 0.5 s is unambiguous.
const BOARD_RESET_JUMP_S: f64 = 0.5;

/// Offset fit window: one least-delayed offset sample per this many s.
const SKEW_BIN_S: f64 = 1.0;
/// Offset fit: bins kept (the fit spans this many s).
const SKEW_BINS: usize = 120;

/// Maps board timestamps (µs since board boot) onto the loop clock, detects
/// board resets (the clock restarting) and estimates the board crystal's skew.
#[derive(Debug, Clone)]
struct BoardTime {
    /// SITL: the board's clock is the simulated clock (identity), until a
    /// board reset moves its zero; from then on the mapping is filtered.
    identical: bool,
    /// Loop time minus board time, s: the smallest seen (least transport
    /// delay), allowed to grow by 100 ppm of elapsed time plus the measured
    /// skew of a slow board, to follow drift.
    offset_s: Option<f64>,
    last_update_s: f64,
    /// Board resets detected (clock jumped back).
    resets: u64,
    /// Least offset sample of each [`SKEW_BIN_S`] bin: (loop time, offset).
    bins: std::collections::VecDeque<(f64, f64)>,
    /// Offset slope from the fit, s/s (positive: the board's clock is slow).
    slope: Option<f64>,
}

impl BoardTime {
    fn new(identical: bool) -> Self {
        Self {
            identical,
            offset_s: None,
            last_update_s: 0.0,
            resets: 0,
            bins: std::collections::VecDeque::new(),
            slope: None,
        }
    }
    /// Forgets the mapping (link reopened: maybe another board).
    fn reset(&mut self) {
        self.offset_s = None;
        self.bins.clear();
        self.slope = None;
    }
    /// Takes a stamp that was "now" on the board when sent (IMU sample, end
    /// of tick). Returns true when it shows a board reset; the mapping is
    /// then re-anchored on it.
    fn observe_now(&mut self, board_us: u64, now_s: f64) -> bool {
        let sample = now_s - board_us as f64 * 1e-6;
        let expected = if self.identical {
            Some(0.0)
        } else {
            self.predicted(now_s)
        };
        let reset = expected.is_some_and(|o| sample - o > BOARD_RESET_JUMP_S);
        if reset {
            self.resets += 1;
            // A new zero: the identity no longer holds, and the old bins
            // belong to the old boot (the crystal is the same: keep the slope).
            self.identical = false;
            self.offset_s = None;
            self.bins.clear();
        }
        self.observe(board_us, now_s);
        reset
    }
    /// The offset the filter allows now (the last one grown by the drift allowance).
    fn predicted(&self, now_s: f64) -> Option<f64> {
        let rate = 1e-4 + self.slope.unwrap_or(0.0).max(0.0);
        self.offset_s
            .map(|o| o + rate * (now_s - self.last_update_s).max(0.0))
    }
    /// Takes any stamp (GNSS fixes are stamped when valid, which is earlier).
    fn observe(&mut self, board_us: u64, now_s: f64) {
        let sample = now_s - board_us as f64 * 1e-6;
        self.fit(now_s, sample);
        if self.identical {
            return;
        }
        let grown = self.predicted(now_s);
        self.offset_s = Some(grown.map_or(sample, |g| g.min(sample)));
        self.last_update_s = now_s;
    }
    /// Skew fit: the least offset of each bin, a least-squares line through
    /// the bins (transport delay only ever adds, so the minima sit on the line).
    fn fit(&mut self, now_s: f64, sample: f64) {
        let bin = (now_s / SKEW_BIN_S).floor();
        match self.bins.back_mut() {
            Some(b) if (b.0 / SKEW_BIN_S).floor() == bin => {
                if sample < b.1 {
                    *b = (now_s, sample);
                }
                return;
            }
            _ => self.bins.push_back((now_s, sample)),
        }
        while self.bins.len() > SKEW_BINS {
            self.bins.pop_front();
        }
        // Fit over complete bins (the newest is still filling).
        let n = self.bins.len() - 1;
        if n < 10 {
            return;
        }
        let pts = self.bins.iter().take(n);
        let (mx, my) = pts
            .clone()
            .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x, b + y));
        let (mx, my) = (mx / n as f64, my / n as f64);
        let (sxy, sxx) = pts.fold((0.0, 0.0), |(a, b), &(x, y)| {
            (a + (x - mx) * (y - my), b + (x - mx) * (x - mx))
        });
        if sxx > 0.0 {
            self.slope = Some(sxy / sxx);
        }
    }
    /// The board crystal's rate error, ppm (positive: the board's clock runs
    /// fast), once the fit spans 10 s.
    fn skew_ppm(&self) -> Option<f64> {
        self.slope.map(|s| -s * 1e6)
    }
    fn loop_time_s(&self, board_us: u64) -> Option<f64> {
        let b = board_us as f64 * 1e-6;
        if self.identical {
            Some(b)
        } else {
            self.offset_s.map(|o| b + o)
        }
    }
    fn board_time_us(&self, loop_s: f64) -> u64 {
        let b = if self.identical {
            loop_s
        } else {
            self.offset_s.map_or(0.0, |o| loop_s - o)
        };
        (b.max(0.0) * 1e6).round() as u64
    }
}

/// The board's GNSS reading as the vehicle reports it (GPS_RAW_INT).
fn gnss_report(g: &GnssReading, age_s: f64) -> GnssFixReport {
    GnssFixReport {
        fix_type: g.fix_type,
        satellites: g.satellites,
        hdop: g.hdop,
        lat_deg: g.lat_deg,
        lon_deg: g.lon_deg,
        h_acc_m: g.h_acc_m,
        vel_ne_m_s: g.vel_north_m_s.zip(g.vel_east_m_s).map(|(n, e)| [n, e]),
        age_s: age_s.max(0.0),
    }
}

struct State {
    /// The whole cascade, estimator included: a gain change goes through
    /// `Pipeline::set_params`, which keeps the estimate and the disturbance
    /// estimate running.
    pipeline: Pipeline,
    pipeline_config: PipelineConfig,
    connected: bool,
    board_rx_s: Option<f64>,
    board_fault: bool,
    /// The receiver's latest fix and when it arrived (loop clock, s), for GPS_RAW_INT.
    last_gnss: Option<(GnssReading, f64)>,
    marker_us: Option<u64>,
    last_imu_arrival: Option<Instant>,
    time: BoardTime,
    /// A board reset was detected: send the heartbeat (armed bit) at once,
    /// the board forgot it.
    board_rebooted: bool,
    /// Loop time of the newest IMU and GNSS sample given to the estimator, s.
    newest_sample_s: [f64; 2],
    /// Samples dropped because they mapped to a time before an earlier one.
    out_of_order: u64,
    /// The board's AUTOPILOT_VERSION (the handshake); motors stay neutral
    /// without it, or with another protocol major.
    version: Option<BoardVersion>,
    /// The board's kill switch (HEARTBEAT SAFETY_ARMED).
    kill_switch: Option<bool>,
    /// The board's battery monitor.
    battery: Option<BatteryReading>,
    /// Board texts for the ground stations, forwarded at the next tick.
    texts: Vec<(Severity, String)>,
    /// Loop time the link (re)opened, s, until the handshake warning is given.
    handshake_wait_from_s: Option<f64>,
    nav_errors: u64,
    /// Sensor samples since the last tick, for the flight log.
    raw: RawSamples,
}

impl State {
    fn on_event(&mut self, ev: BoardEvent, now_s: f64) {
        match ev {
            BoardEvent::Connected => {
                tracing::info!(t_s = now_s, "board connected");
                self.connected = true;
                self.handshake_wait_from_s = Some(now_s);
                self.time.reset();
            }
            BoardEvent::Disconnected { reason } => {
                tracing::warn!(t_s = now_s, %reason, "board lost: motors neutral, estimator reset until the board is back");
                self.connected = false;
                self.marker_us = None;
                self.board_rx_s = None;
                self.last_imu_arrival = None;
                self.reset_pipeline();
                self.newest_sample_s = [f64::NEG_INFINITY; 2];
                // Whatever is plugged in next says again who it is.
                self.version = None;
                self.kill_switch = None;
                self.battery = None;
            }
            BoardEvent::Imu(r, at) => {
                self.heard_now(r.time_usec, now_s);
                self.last_imu_arrival = Some(at);
                if let Some(s) = self.imu_sample(&r)
                    && self.in_order(0, s.time_s)
                {
                    self.raw.imu(&s);
                    if let Err(e) = self.pipeline.on_imu(&s) {
                        self.nav_error("IMU", &e);
                    }
                }
            }
            BoardEvent::Gnss(g) => {
                self.heard(g.time_usec, now_s);
                self.last_gnss = Some((g, now_s));
                if let Some(s) = self.gnss_sample(&g)
                    && self.in_order(1, s.time_s)
                {
                    self.raw.gnss(&s);
                    if let Err(e) = self.pipeline.on_gnss(&s) {
                        self.nav_error("GNSS", &e);
                    }
                }
            }
            BoardEvent::Applied(a) => {
                self.heard_now(a.time_usec, now_s);
                // The measured thrust corrects the thruster model (and its
                // time constant) at the next tick.
                self.pipeline.on_thrust_feedback(a.left_n, a.right_n);
                self.marker_us = Some(self.marker_us.map_or(a.time_usec, |m| m.max(a.time_usec)));
            }
            BoardEvent::Heartbeat(h) => {
                self.board_rx_s = Some(now_s);
                if h.fault != self.board_fault {
                    tracing::warn!(fault = h.fault, "board reports a fault state change");
                }
                self.board_fault = h.fault;
                self.kill_switch = Some(h.kill_switch_closed);
            }
            BoardEvent::Version(v) => {
                if self.version != Some(v) {
                    if v.compatible() {
                        tracing::info!(t_s = now_s, board = %v, "board handshake");
                    } else {
                        let (a, b, _) = PROTOCOL_VERSION;
                        let text = format!(
                            "protocol {}.{} refused: this autopilot speaks {a}.x; motors stay neutral (update the board firmware or the autopilot)",
                            v.protocol.0, v.protocol.1
                        );
                        tracing::error!(t_s = now_s, board = %v, "{text} (autopilot protocol {a}.{b})");
                        self.texts.push((Severity::Critical, text));
                    }
                }
                self.version = Some(v);
            }
            BoardEvent::Text(t) => {
                tracing::info!(t_s = now_s, severity = ?t.severity, "board says: {}", t.text);
                self.texts.push((severity(t.severity), t.text));
            }
            BoardEvent::Battery(b) => self.battery = Some(b),
        }
    }

    /// The board may drive the thrusters: it said who it is, in a protocol we speak.
    fn handshake_ok(&self) -> bool {
        self.version.is_some_and(|v| v.compatible())
    }

    fn heard(&mut self, board_us: u64, now_s: f64) {
        self.board_rx_s = Some(now_s);
        self.time.observe(board_us, now_s);
    }

    /// A stamp that was "now" on the board: also the board-reset detector.
    fn heard_now(&mut self, board_us: u64, now_s: f64) {
        self.board_rx_s = Some(now_s);
        if self.time.observe_now(board_us, now_s) {
            tracing::warn!(
                t_s = now_s,
                board_s = board_us as f64 * 1e-6,
                resets = self.time.resets,
                "board reset detected (its clock restarted): board clock re-anchored, heartbeat resent"
            );
            // The end-of-tick marker of the old boot is meaningless now.
            self.marker_us = None;
            self.board_rebooted = true;
        }
    }

    /// The estimator never sees time go backwards: a sample mapped before
    /// the newest one (e.g. still in flight across a reset) is dropped.
    /// `which`: 0 IMU, 1 GNSS (each stream in its own order).
    fn in_order(&mut self, which: usize, t_s: f64) -> bool {
        if t_s < self.newest_sample_s[which] {
            self.out_of_order += 1;
            return false;
        }
        self.newest_sample_s[which] = t_s;
        true
    }

    /// The loop time of the newest end-of-tick marker, µs.
    fn marker_loop_us(&self) -> Option<u64> {
        let m = self.marker_us?;
        let t = self.time.loop_time_s(m)?;
        Some((t.max(0.0) * 1e6).round() as u64)
    }

    fn nav_error(&mut self, what: &str, e: &dyn std::fmt::Display) {
        self.nav_errors += 1;
        if self.nav_errors <= 10 || self.nav_errors.is_multiple_of(1000) {
            tracing::debug!(error = %e, count = self.nav_errors, "{what} sample refused by the estimator");
        }
    }

    fn reset_pipeline(&mut self) {
        match Pipeline::new(self.pipeline_config.clone()) {
            Ok(p) => self.pipeline = p,
            Err(e) => {
                // Cannot happen: the same configuration built the first one.
                tracing::error!(error = %e, "pipeline rebuild failed; keeping the old one, reset");
                self.pipeline.reset();
            }
        }
    }

    fn imu_sample(&self, r: &ImuReading) -> Option<ImuSample> {
        Some(ImuSample {
            time_s: self.time.loop_time_s(r.time_usec)?,
            gyro_z_rad_s: r.yaw_rate_rad_s,
            accel_fwd_m_s2: r.accel_x_m_s2,
            accel_stbd_m_s2: r.accel_y_m_s2,
        })
    }

    fn gnss_sample(&self, g: &GnssReading) -> Option<GnssSample> {
        let (north_m, east_m) = (g.north_m?, g.east_m?);
        Some(GnssSample {
            time_s: self.time.loop_time_s(g.time_usec)?,
            north_m,
            east_m,
            // A receiver that does not say is treated as a plain 3D fix.
            horizontal_accuracy_m: g.h_acc_m.unwrap_or(2.5),
            velocity_ne_m_s: g.vel_north_m_s.zip(g.vel_east_m_s).map(|(n, e)| [n, e]),
            speed_accuracy_m_s: g.speed_acc_m_s.unwrap_or(0.5),
            heading_rad: g.yaw_rad,
        })
    }
}

/// MAVLink severity to the vehicle's.
fn severity(s: MavSeverity) -> Severity {
    match s {
        MavSeverity::MAV_SEVERITY_EMERGENCY => Severity::Emergency,
        MavSeverity::MAV_SEVERITY_ALERT => Severity::Alert,
        MavSeverity::MAV_SEVERITY_CRITICAL => Severity::Critical,
        MavSeverity::MAV_SEVERITY_ERROR => Severity::Error,
        MavSeverity::MAV_SEVERITY_WARNING => Severity::Warning,
        MavSeverity::MAV_SEVERITY_NOTICE => Severity::Notice,
        MavSeverity::MAV_SEVERITY_INFO => Severity::Info,
        MavSeverity::MAV_SEVERITY_DEBUG => Severity::Debug,
    }
}

/// True when a parameter the control pipeline uses changed (controller
/// choice, IDA-PBC, observer and baseline gains). Failsafe, mission and
/// fence parameters live in the vehicle only and never touch the pipeline.
fn control_params_differ(a: &autopilot::params::Params, b: &autopilot::params::Params) -> bool {
    a.controller != b.controller
        || a.ida_pbc != b.ida_pbc
        || a.observer != b.observer
        || a.los_pid != b.los_pid
}

/// The estimator's report for the vehicle, whether the pipeline steers by
/// it (healthy, or dead reckoning within NAV_DR_MAX_STD), and the state.
fn vehicle_health(
    pipeline: &Pipeline,
    t_s: f64,
) -> (NavStatus, bool, Option<autopilot::VesselState>) {
    let nav = pipeline.estimator();
    let h = nav.health(t_s);
    let est = nav.estimate(t_s);
    (
        NavStatus::from_nav(h, est.as_ref()),
        pipeline.steering_estimate(t_s).is_some(),
        est.map(|e| e.state),
    )
}

/// The flight-log row of one tick: the estimate, what the controller sent; the
/// truth columns stay NaN (SITL writes the truth to `truth.csv`).
fn flight_row(
    t_s: f64,
    pipeline: &Pipeline,
    out: &TickOutput,
    thrust_n: [f64; 2],
    reference: Option<autopilot::guidance::RefSample>,
    (mode, armed, ident_phase): (autopilot::vehicle::Mode, bool, &'static str),
    raw: &RawSamples,
) -> Row {
    // The filter's own estimate, not the steering output whose fix
    // corrections lag by fix_smoothing_s (`usv identify` fits this log);
    // the exact state when the tick had no estimator behind it.
    let est = out.state.and_then(|_| pipeline.estimator().estimate(t_s));
    let s = out.state.map(|st| est.map_or(st, |e| e.state));
    let nan = f64::NAN;
    let engaged = !out.neutral && reference.is_some();
    let mut row = Row {
        t_s,
        est_north_m: s.map_or(nan, |s| s.north_m),
        est_east_m: s.map_or(nan, |s| s.east_m),
        est_psi_rad: s.map_or(nan, |s| s.psi_rad),
        ref_north_m: reference.map_or(nan, |r| r.pos_m.x),
        ref_east_m: reference.map_or(nan, |r| r.pos_m.y),
        lookahead_error_m: if engaged {
            out.control.tracking_error_m.norm()
        } else {
            nan
        },
        cmd_left_n: thrust_n[0],
        cmd_right_n: thrust_n[1],
        applied_left_n: out.applied_n.0,
        applied_right_n: out.applied_n.1,
        tau_hat_u_n: out.disturbance_n.x,
        tau_hat_v_n: out.disturbance_n.y,
        tau_hat_r_n_m: out.disturbance_n.z,
        hd_j: if engaged { out.control.hd_j } else { nan },
        saturated: out.saturated,
        neutral: thrust_n == [0.0, 0.0],
        contacts: 0,
        est_u_m_s: s.map_or(nan, |s| s.u_m_s),
        est_v_m_s: s.map_or(nan, |s| s.v_m_s),
        est_r_rad_s: s.map_or(nan, |s| s.r_rad_s),
        est_pos_std_m: est.map_or(nan, |e| e.position_std_m),
        est_psi_std_rad: est.map_or(nan, |e| e.heading_std_rad),
        mode: mode.name(),
        armed,
        ident_phase,
        thruster_tau_est_s: pipeline.thruster_time_constant_s(),
        ..Row::default()
    };
    raw.fill(&mut row);
    row
}

/// Runs the loop until `io.shutdown` turns true.
pub async fn run(
    config: LoopConfig,
    pipeline_config: PipelineConfig,
    io: LoopIo,
) -> Result<LoopReport, RuntimeError> {
    let mut l = Loop::new(config, pipeline_config, io)?;
    tracing::info!(
        rate_hz = l.config.rate_hz,
        lockstep = l.config.lockstep,
        simulated = l.simulated,
        "autopilot loop running"
    );
    while let Some((t, tick_dt)) = l.wait_for_tick().await {
        // Anything else already queued (real time: the newest samples).
        l.drain_events();
        let started = Instant::now();
        if let Some(h) = l.io.hook.as_mut() {
            l.io.vehicle.with(|v| h(t, v));
        }
        let seen = l.vehicle_tick(t);
        let (out, cmd) = l.control(t, tick_dt, &seen);
        l.write_command(t, cmd.thrust, seen.armed);
        l.record_compute(started);
        l.last_thrust = cmd.thrust;
        l.last_signals = Some(out);
        l.log(t, &out, &cmd, &seen);
        l.publish(t, &out, &cmd, &seen);
        l.next_tick();
    }
    Ok(l.finish())
}

/// What the vehicle said for one tick (step 2), and the board and
/// estimate verdicts it was given.
struct VehicleSays {
    /// The reference to track (`None`: neutral).
    reference: Option<autopilot::guidance::RefSample>,
    /// The identification manoeuvres' open-loop command.
    ident: Option<autopilot::ident::IdentCommand>,
    /// The joystick's thrust in MANUAL.
    manual: Option<[f64; 2]>,
    armed: bool,
    mode: autopilot::vehicle::Mode,
    board_alive: bool,
    nav_ok: bool,
}

/// What the control step (3) decided to send.
struct Command {
    /// Thrust [left, right], N, after the neutral rules.
    thrust: [f64; 2],
    /// The reference tracked (`None` without a healthy board and estimate).
    reference: Option<autopilot::guidance::RefSample>,
    /// The identification manoeuvres' command actually flown.
    ident: Option<autopilot::ident::IdentCommand>,
}

/// The loop's state between ticks: the board side ([`State`]), the tick
/// schedule and the figures for the [`LoopReport`].
struct Loop {
    config: LoopConfig,
    io: LoopIo,
    st: State,
    clock: Arc<dyn Clock>,
    /// Period, s.
    dt: f64,
    simulated: bool,
    /// Wall clock without lockstep (`usv run`, real-time SITL): sensor-triggered ticks.
    sensor_triggered: bool,
    report: LoopReport,
    jitter: Vec<f64>,
    compute: Vec<f64>,
    /// Index of the next tick on the schedule (timer ticks).
    k: u64,
    next_heartbeat_s: f64,
    last_thrust: [f64; 2],
    last_sent_us: Option<u64>,
    last_heartbeat_armed: Option<bool>,
    was_connected: bool,
    last_tick_s: Option<f64>,
    last_signals: Option<TickOutput>,
    collisions_seen: u64,
    wall0: Instant,
    sim0: f64,
}

impl Loop {
    fn new(
        config: LoopConfig,
        pipeline_config: PipelineConfig,
        io: LoopIo,
    ) -> Result<Self, RuntimeError> {
        if !(config.rate_hz.is_finite() && (1.0..=1000.0).contains(&config.rate_hz)) {
            return Err(RuntimeError::Rate(config.rate_hz));
        }
        pipeline_config.validate()?;
        let dt = 1.0 / config.rate_hz;
        let st = State {
            pipeline: Pipeline::new(pipeline_config.clone())?,
            pipeline_config,
            connected: false,
            board_rx_s: None,
            board_fault: false,
            last_gnss: None,
            marker_us: None,
            last_imu_arrival: None,
            time: BoardTime::new(io.clock.is_simulated()),
            board_rebooted: false,
            newest_sample_s: [f64::NEG_INFINITY; 2],
            out_of_order: 0,
            version: None,
            kill_switch: None,
            battery: None,
            texts: Vec::new(),
            handshake_wait_from_s: None,
            nav_errors: 0,
            raw: RawSamples::default(),
        };
        let clock = io.clock.clone();
        let simulated = clock.is_simulated();
        let collisions_seen = io
            .collisions
            .as_ref()
            .map_or(0, |c| c.load(Ordering::Relaxed));
        Ok(Self {
            k: (clock.now_s() / dt).ceil() as u64,
            sensor_triggered: !simulated && !config.lockstep,
            wall0: Instant::now(),
            sim0: clock.now_s(),
            config,
            io,
            st,
            clock,
            dt,
            simulated,
            report: LoopReport::default(),
            jitter: Vec::new(),
            compute: Vec::new(),
            next_heartbeat_s: f64::NEG_INFINITY,
            last_thrust: [0.0; 2],
            last_sent_us: None,
            last_heartbeat_armed: None,
            was_connected: false,
            last_tick_s: None,
            last_signals: None,
            collisions_seen,
        })
    }

    /// Step 1: waits for the next tick, feeding board events meanwhile;
    /// returns its time and the step to integrate over, s (`None`: stop).
    async fn wait_for_tick(&mut self) -> Option<(f64, f64)> {
        if self.sensor_triggered {
            self.wait_sensor_tick().await
        } else {
            let t = self.wait_timer_tick().await?;
            self.lockstep_barrier(t, self.dt).await
        }
    }

    /// Real time: tick on the IMU sample that arrives once at least 3/4 of
    /// a period has passed (phase-locked to the board, so a sample waits
    /// microseconds, not up to a period, for its command); without samples,
    /// tick anyway after 5/4 of a period.
    async fn wait_sensor_tick(&mut self) -> Option<(f64, f64)> {
        let (clock, dt) = (self.clock.clone(), self.dt);
        let now0 = clock.now_s();
        let earliest = self.last_tick_s.map_or(now0, |l| l + 0.75 * dt);
        let fallback = self.last_tick_s.map_or(now0 + dt, |l| l + 1.25 * dt);
        let sleep = clock.sleep_until(fallback);
        tokio::pin!(sleep);
        loop {
            tokio::select! {
                biased;
                _ = self.io.shutdown.changed() => return None,
                ev = self.io.events.recv() => match ev {
                    Some(ev) => {
                        let imu = matches!(ev, BoardEvent::Imu(..));
                        self.st.on_event(ev, clock.now_s());
                        if imu && clock.now_s() >= earliest {
                            break;
                        }
                    }
                    None => return None,
                },
                _ = &mut sleep => break,
            }
        }
        let now = clock.now_s();
        let interval = self.last_tick_s.map_or(dt, |l| now - l);
        if self.last_tick_s.is_some() {
            self.jitter.push(interval - dt);
        }
        self.last_tick_s = Some(now);
        Some((now, interval.clamp(0.5 * dt, 2.0 * dt)))
    }

    /// Timer ticks at k / LOOP_RATE_HZ (simulated clock, or lockstep);
    /// returns the tick time (`None`: stop).
    async fn wait_timer_tick(&mut self) -> Option<f64> {
        let clock = self.clock.clone();
        let t = self.k as f64 * self.dt;
        let sleep = clock.sleep_until(t);
        tokio::pin!(sleep);
        let t_us = (t * 1e6).round() as u64;
        loop {
            tokio::select! {
                biased;
                _ = self.io.shutdown.changed() => return None,
                ev = self.io.events.recv() => match ev {
                    Some(ev) => self.st.on_event(ev, clock.now_s()),
                    None => return None,
                },
                _ = &mut sleep => break,
            }
            // Lockstep resync: the board waits at an earlier tick than
            // ours (it came up, or came back, after we passed it). Answer
            // that tick with neutral so both sides meet again.
            if self.st.board_rebooted {
                // Stamps of the old boot mean nothing to the new one.
                self.last_sent_us = None;
            }
            if self.config.lockstep
                && self.st.connected
                && let Some(m) = self.st.marker_us
                && self.st.marker_loop_us().is_some_and(|ml| ml < t_us)
                && self.last_sent_us.is_none_or(|s| s < m)
            {
                self.io.board.send_motors(m, 0.0, 0.0, None);
                self.last_sent_us = Some(m);
                self.report.resyncs += 1;
            }
        }
        if !self.simulated {
            self.jitter.push(clock.now_s() - t);
        }
        Some(t)
    }

    /// Lockstep: waits for everything the board sent up to `t` (its
    /// end-of-tick marker); returns the tick's time and step, moved on
    /// when the board waits at a later tick (`None`: stop).
    async fn lockstep_barrier(&mut self, mut t: f64, mut tick_dt: f64) -> Option<(f64, f64)> {
        if !(self.config.lockstep && self.st.connected) {
            return Some((t, tick_dt));
        }
        let (clock, dt) = (self.clock.clone(), self.dt);
        let target_us = (t * 1e6).round() as u64;
        let deadline =
            tokio::time::Instant::now() + Duration::from_secs_f64(self.config.barrier_timeout_s);
        while self.st.connected && self.st.marker_loop_us().is_none_or(|m| m < target_us) {
            tokio::select! {
                biased;
                _ = self.io.shutdown.changed() => return None,
                ev = self.io.events.recv() => match ev {
                    Some(ev) => self.st.on_event(ev, clock.now_s()),
                    None => return None,
                },
                _ = tokio::time::sleep_until(deadline) => {
                    self.report.barrier_misses += 1;
                    break;
                }
            }
        }
        // The board ran on alone (it rebooted, or paused lockstep) and
        // waits at a later tick: jump there instead of replaying the
        // missed ticks with its newer samples (the estimator would see
        // samples from after the tick it is asked about).
        if let Some(m) = self.st.marker_loop_us()
            && m as f64 > (t + 0.5 * dt) * 1e6
        {
            let k_board = (m as f64 * 1e-6 / dt).round() as u64;
            if k_board > self.k {
                self.report.resyncs += 1;
                tick_dt = ((k_board - self.k) as f64 + 1.0) * dt;
                tick_dt = tick_dt.min(2.0 * dt);
                self.k = k_board;
                t = self.k as f64 * dt;
            }
        }
        Some((t, tick_dt))
    }

    /// Feeds the board events already queued to the estimator.
    fn drain_events(&mut self) {
        while let Ok(ev) = self.io.events.try_recv() {
            self.st.on_event(ev, self.clock.now_s());
        }
    }

    /// The board may drive the thrusters at `t`: connected, no fault,
    /// handshake done, heard within FS_BOARD_TMO (range-checked by the
    /// params table). Warns once when the handshake is 3 s late.
    fn board_alive(&mut self, t: f64) -> bool {
        let board_timeout_s = self
            .io
            .vehicle
            .with(|v| v.params().failsafe.board_timeout_s);
        let st = &mut self.st;
        if st.version.is_some() {
            st.handshake_wait_from_s = None;
        } else if st.connected
            && let Some(t0) = st.handshake_wait_from_s
            && t - t0 > 3.0
        {
            tracing::warn!(
                t_s = t,
                "no AUTOPILOT_VERSION from the board within 3 s (the handshake of board protocol 1.1): motors stay neutral"
            );
            st.handshake_wait_from_s = None;
        }
        st.connected
            && !st.board_fault
            && st.handshake_ok()
            && st.board_rx_s.is_some_and(|r| t - r <= board_timeout_s)
    }

    /// SITL: a shore contact since the last tick.
    fn collided(&mut self) -> bool {
        match &self.io.collisions {
            Some(c) => {
                let n = c.load(Ordering::Relaxed);
                let hit = n > self.collisions_seen;
                self.collisions_seen = n;
                hit
            }
            None => false,
        }
    }

    /// Step 2: the vehicle sees this tick's situation (estimate, board,
    /// last tick's controller signals, board texts) and says what to track;
    /// changed gains go to the pipeline.
    fn vehicle_tick(&mut self, t: f64) -> VehicleSays {
        let board_alive = self.board_alive(t);
        let (nav, nav_ok, estimate) = vehicle_health(&self.st.pipeline, t);
        let collision = self.collided();
        let (st, last) = (&mut self.st, self.last_signals);
        let obs = Observation {
            estimate,
            nav,
            board_alive,
            thrust_n: self.last_thrust,
            tracking_error_m: last
                .filter(|o| !o.neutral)
                .map(|o| o.control.tracking_error_m),
            disturbance_n: last.map(|o| o.disturbance_n),
            hd_j: last.filter(|o| !o.neutral).map(|o| o.control.hd_j),
            collision,
            kill_switch: st.kill_switch.filter(|_| board_alive),
            battery: st.battery.filter(|_| board_alive).map(|b| Battery {
                voltage_v: b.voltage_v,
                current_a: b.current_a,
                consumed_mah: b.consumed_mah,
                remaining_pct: b.remaining_pct,
            }),
            gnss: st.last_gnss.map(|(g, at)| gnss_report(&g, t - at)),
        };
        let texts = std::mem::take(&mut st.texts);
        let (says, params_changed) = self.io.vehicle.with(|v| {
            for (sev, text) in &texts {
                v.board_text(t, *sev, text);
            }
            v.observe(t, &obs);
            let changed = control_params_differ(v.params(), &st.pipeline_config.params);
            (
                VehicleSays {
                    reference: v.reference_at(t),
                    ident: v.ident_command(),
                    manual: v.manual_thrust(t),
                    armed: v.armed(),
                    mode: v.mode(),
                    board_alive,
                    nav_ok,
                },
                changed.then(|| v.params().clone()),
            )
        });
        if let Some(p) = params_changed {
            self.apply_params(t, p);
        }
        says
    }

    /// New gains rebuild the controller: applied at once, armed or not.
    /// The estimator and the disturbance estimate keep running
    /// (Pipeline::set_params).
    fn apply_params(&mut self, t: f64, mut p: autopilot::params::Params) {
        let st = &mut self.st;
        if p.loop_rate_hz != self.config.rate_hz {
            tracing::warn!(
                asked = p.loop_rate_hz,
                running = self.config.rate_hz,
                "LOOP_RATE_HZ takes effect at the next start"
            );
            p.loop_rate_hz = self.config.rate_hz;
        }
        let next = PipelineConfig {
            params: p,
            ..st.pipeline_config.clone()
        };
        match st.pipeline.set_params(next.params.clone()) {
            Ok(()) => {
                tracing::info!(
                    t_s = t,
                    "parameters changed: controller rebuilt, estimates kept"
                );
                st.pipeline_config = next;
            }
            Err(e) => {
                tracing::warn!(error = %e, "parameter change not applied to the pipeline");
                // Do not retry every tick: remember the refused set.
                st.pipeline_config.params = next.params;
            }
        }
    }

    /// Step 3: the pipeline (closed loop on the reference, or open loop for
    /// the manoeuvres and the joystick) and the neutral rules.
    fn control(&mut self, t: f64, tick_dt: f64, s: &VehicleSays) -> (TickOutput, Command) {
        let (board_alive, nav_ok) = (s.board_alive, s.nav_ok);
        let reference = if board_alive && nav_ok {
            s.reference
        } else {
            None
        };
        // Identification manoeuvres: open loop in thrust, under the same
        // board and estimate rules.
        let ident = s.ident.filter(|_| board_alive && nav_ok);
        // The joystick in MANUAL: open loop, needs the board only (MANUAL
        // is what is left when the estimate is not).
        let manual = s.manual.filter(|_| board_alive && ident.is_none());
        let open_loop = ident.map(|c| [c.left_n, c.right_n]).or(manual);
        // Without a healthy estimate the pipeline goes neutral by itself.
        let pipeline = &mut self.st.pipeline;
        let out = match open_loop {
            Some([l, r]) => pipeline.tick_open_loop(t, tick_dt, StateSource::Estimator, l, r),
            None => pipeline.tick(t, tick_dt, StateSource::Estimator, reference),
        };
        let thrust = if let Some(m) = manual {
            // Open loop in thrust: what the joystick asks for, even without
            // an estimate (the pipeline would go neutral).
            m
        } else if out.neutral || (reference.is_none() && ident.is_none()) {
            [0.0, 0.0]
        } else {
            [out.left_n, out.right_n]
        };
        // What goes to the board is what the thruster model integrates.
        pipeline.set_sent_command(thrust[0], thrust[1]);
        (
            out,
            Command {
                thrust,
                reference,
                ident,
            },
        )
    }

    /// Step 4: the heartbeat (armed bit) when due, then the thrust command
    /// stamped with the tick's board time.
    fn write_command(&mut self, t: f64, thrust: [f64; 2], armed: bool) {
        let st = &mut self.st;
        if st.connected {
            let (fwd, rev) = (self.config.thrust_fwd_max_n, self.config.thrust_rev_max_n);
            let cl = thrust_to_command(thrust[0], fwd, rev);
            let cr = thrust_to_command(thrust[1], fwd, rev);
            // Heartbeat first: in lockstep the board steps as soon as the
            // command arrives, so the armed bit must already be there. Sent
            // once a second, and at once when the armed state changes.
            if t >= self.next_heartbeat_s
                || self.last_heartbeat_armed != Some(armed)
                || !self.was_connected
                || st.board_rebooted
            {
                st.board_rebooted = false;
                self.io.board.send_heartbeat(armed);
                self.next_heartbeat_s = t + 1.0;
                self.last_heartbeat_armed = Some(armed);
            }
            let stamp = st.time.board_time_us(t);
            self.io
                .board
                .send_motors(stamp, cl, cr, st.last_imu_arrival.take());
            self.last_sent_us = Some(stamp);
        }
        self.was_connected = st.connected;
    }

    /// The tick's compute time (bounded memory: the older half is dropped).
    fn record_compute(&mut self, started: Instant) {
        self.compute.push(started.elapsed().as_secs_f64());
        if self.compute.len() > SAMPLES_MAX {
            self.compute.drain(..SAMPLES_MAX / 2);
            self.jitter.drain(..self.jitter.len().min(SAMPLES_MAX / 2));
        }
    }

    /// The flight-log row (and the tick's raw sensor samples).
    fn log(&mut self, t: f64, out: &TickOutput, cmd: &Command, s: &VehicleSays) {
        if let Some(log) = self.io.flight_log.as_mut() {
            let raw = std::mem::take(&mut self.st.raw);
            log.log(flight_row(
                t,
                &self.st.pipeline,
                out,
                cmd.thrust,
                cmd.reference,
                (s.mode, s.armed, cmd.ident.map_or("", |c| c.phase.name())),
                &raw,
            ));
        } else {
            self.st.raw = RawSamples::default();
        }
    }

    /// The tick for loggers and dashboards ([`LoopIo::status`]).
    fn publish(&self, t: f64, out: &TickOutput, cmd: &Command, s: &VehicleSays) {
        if let Some(tx) = &self.io.status {
            let _ = tx.send(LoopStatus {
                t_s: t,
                output: *out,
                thrust_n: cmd.thrust,
                board_alive: s.board_alive,
                nav_ok: s.nav_ok,
            });
        }
    }

    /// Counts the tick and moves the schedule on.
    fn next_tick(&mut self) {
        self.report.ticks += 1;
        self.k += 1;
        // Real time: if the loop fell a whole period behind, skip ticks instead of bursting.
        if !self.simulated && !self.sensor_triggered {
            let behind = (self.clock.now_s() / self.dt).floor() as u64;
            if behind > self.k {
                self.report.overruns += behind - self.k;
                self.k = behind;
            }
        }
    }

    /// Closes the flight log and fills in the report.
    fn finish(mut self) -> LoopReport {
        let mut report = std::mem::take(&mut self.report);
        if let Some(log) = self.io.flight_log.take() {
            report.flight_log_dropped = log.dropped();
            report.flight_log_rows = log.finish();
        }
        report.board_resets = self.st.time.resets;
        report.board_clock_skew_ppm = self.st.time.skew_ppm();
        report.samples_out_of_order = self.st.out_of_order;
        report.jitter_s = Percentiles::of(&self.jitter.iter().map(|x| x.abs()).collect::<Vec<_>>());
        report.compute_s = Percentiles::of(&self.compute);
        let wall = self.wall0.elapsed().as_secs_f64();
        report.sim_speed = if wall > 0.0 {
            (self.clock.now_s() - self.sim0) / wall
        } else {
            0.0
        };
        tracing::info!(
            ticks = report.ticks,
            barrier_misses = report.barrier_misses,
            overruns = report.overruns,
            "autopilot loop stopped"
        );
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_known_sample() {
        let xs: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = Percentiles::of(&xs);
        assert_eq!(s.n, 100);
        assert!((s.median - 50.5).abs() <= 0.5);
        assert!((s.p99 - 99.0).abs() <= 1.0);
        assert_eq!(s.max, 100.0);
    }

    #[test]
    fn board_time_follows_the_least_delayed_sample() {
        let mut b = BoardTime::new(false);
        b.observe(1_000_000, 11.003); // 3 ms transport delay
        b.observe(1_100_000, 11.101); // 1 ms
        let t = b.loop_time_s(1_200_000).unwrap();
        assert!((t - 11.201).abs() < 1e-4, "{t}");
        assert_eq!(b.board_time_us(11.201), 1_200_000);
    }

    /// A board whose crystal runs `ppm` fast, sampled at 100 Hz over a link
    /// with 0.2 ms + 0..2 ms of delay: (host receive time, board stamp).
    fn skewed_board(ppm: f64, from_s: f64, secs: f64) -> Vec<(f64, u64)> {
        let mut x: u64 = 0x2545_F491_4F6C_DD1D;
        (0..(secs * 100.0) as u64)
            .map(|i| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let jitter = (x % 2000) as f64 * 1e-6;
                let sent = from_s + i as f64 * 0.01;
                let board = 7.0 + (sent - from_s) * (1.0 + ppm * 1e-6);
                (sent + 2e-4 + jitter, (board * 1e6).round() as u64)
            })
            .collect()
    }

    #[test]
    fn board_clock_skew_is_measured_and_followed() {
        for ppm in [80.0, -300.0, 0.0] {
            let mut b = BoardTime::new(false);
            let samples = skewed_board(ppm, 100.0, 90.0);
            let mut worst_after_30s = 0.0f64;
            for &(host, board) in &samples {
                assert!(!b.observe_now(board, host), "no reset at {ppm} ppm");
                // The mapped time of the stamp against when it was really sent.
                let sent = 100.0 + (board as f64 * 1e-6 - 7.0) / (1.0 + ppm * 1e-6);
                if host > 130.0 {
                    worst_after_30s =
                        worst_after_30s.max((b.loop_time_s(board).unwrap() - sent).abs());
                }
            }
            let est = b.skew_ppm().expect("skew after 90 s");
            // Each bin's least delay is within ~20 us of 0.2 ms: over a
            // 90 s line that is a fraction of a ppm.
            assert!((est - ppm).abs() < 2.0, "{ppm} ppm estimated as {est:.2}");
            // Mapped within the least transport delay plus a little.
            assert!(
                worst_after_30s < 1e-3,
                "{ppm} ppm: mapping off by {worst_after_30s:.6} s"
            );
        }
    }

    #[test]
    fn board_reset_is_detected_once_and_delayed_fixes_are_not_resets() {
        let mut b = BoardTime::new(false);
        for i in 0..500u64 {
            assert!(!b.observe_now(10_000_000 + i * 10_000, 50.0 + i as f64 * 0.01));
            // A GNSS fix stamped when valid, 0.3 s before it arrives.
            b.observe(10_000_000 + i * 10_000 - 300_000, 50.0 + i as f64 * 0.01);
        }
        // Reset at host 55 s: the board's clock restarts near 0.
        assert!(b.observe_now(20_000, 55.1));
        assert_eq!(b.resets, 1);
        assert!((b.loop_time_s(20_000).unwrap() - 55.1).abs() < 1e-9);
        assert!(!b.observe_now(30_000, 55.11));
        assert_eq!(b.board_time_us(55.12), 40_000);
        // In SITL the identity holds until a reset, then the new zero is found.
        let mut s = BoardTime::new(true);
        assert!(!s.observe_now(6_000_000, 6.0));
        assert!(s.observe_now(20_000, 6.12));
        assert!((s.loop_time_s(40_000).unwrap() - 6.14).abs() < 1e-9);
        assert_eq!(s.board_time_us(6.14), 40_000);
    }

    #[test]
    fn board_time_is_identity_in_sitl() {
        let b = BoardTime::new(true);
        assert_eq!(b.loop_time_s(2_500_000), Some(2.5));
        assert_eq!(b.board_time_us(2.5), 2_500_000);
    }
}
