//! State estimator: IMU (50-100 Hz) and RTK GNSS (5-10 Hz, optional
//! dual-antenna heading) fused by an extended Kalman filter into
//! [`VesselState`] (x, y, psi, u, v, r) with covariance (docs/architecture.md, "One
//! control tick"; docs/paper-notes.md, "Source": the real platform).
//!
//! # Filter
//! Eight states in the local North-East frame: position, heading, velocity
//! over ground, gyro bias, and the two horizontal accelerometer biases (the
//! accelerometer biases make dead reckoning through a GNSS dropout an order
//! of magnitude better). The IMU drives the prediction (strapdown
//! mechanisation, [`ekf`] module doc); GNSS position, velocity and heading
//! are measurements. The GNSS antenna lever arm is modelled
//! ([`NavConfig::gnss_antenna_body_m`]); the IMU is taken to sit at the CG,
//! level.
//!
//! Outputs: x, y, psi from the filter; u, v = R(psi)^T v_ne; r = the newest
//! gyro sample minus the filter's bias estimate, unfiltered (a low-pass in
//! the control loop's state adds a delay that, with the observer's momentum
//! differences and the CG compensation, makes 5 Hz control oscillate). A
//! low-passed copy ([`NavConfig::yaw_rate_lowpass_s`]) is
//! [`NavEstimate::yaw_rate_filtered_rad_s`], for displays.
//!
//! # Heading
//! - Dual-antenna heading in a sample: the first one sets psi, later ones are
//!   heading measurements.
//! - Single antenna, first alignment: only under own thrust, by velocity
//!   matching ([`ekf`]'s `Alignment`): a GNSS velocity change of at least
//!   [`NavConfig::align_min_speed_change_m_s`] within
//!   [`NavConfig::align_window_s`], on a straight run (gyro turn below
//!   [`NavConfig::align_max_turn_rad`]), that the accelerometer confirms as a
//!   mostly forward acceleration of the hull, sets psi by velocity
//!   matching (the change over ground against the specific force integrated
//!   in the body frame). A constant current moves the boat but does not
//!   accelerate it, so drift never aligns, whatever its speed, and the
//!   alignment is not biased by the current. Never from the course itself: in a current the
//!   course of a drifting boat says nothing about its heading.
//! - Once aligned, when the GNSS speed is above [`NavConfig::course_min_speed_m_s`],
//!   the course over ground is a heading measurement whose noise covers
//!   the unknown sideslip and current ([`NavConfig::course_sideslip_std_rad`]
//!   plus [`NavConfig::course_sideslip_per_yaw_rate_s`] times |r|, plus the
//!   velocity noise and [`NavConfig::course_current_m_s`] over the speed).
//!   In turns and speed changes the accelerometer also makes heading
//!   observable through the filter (the measured acceleration must rotate
//!   into the GNSS velocity change).
//! - Else the gyro integrates. Until psi has been set once, health is
//!   [`NavHealth::Initialising`] with [`InitStage::Heading`]: a boat without
//!   dual antenna must speed up under its own thrust before it can arm
//!   (`crate::pipeline` runs a short straight alignment run for that).
//!   Without dual antenna, true sideslip cannot be told from a heading error
//!   on a straight course: u, v and psi carry a bias of up to the sideslip
//!   angle there (stated, measured in the tests).
//!
//! # Time and latency
//! Every sample carries its time of validity; nothing reads a clock. The
//! estimator keeps an event log of the last [`NavConfig::latency_buffer_s`]
//! seconds (IMU samples and GNSS samples, each with the filter state before
//! it). A GNSS sample older than the newest IMU sample is inserted at its own
//! time and the later events are replayed: the result is identical to
//! having received it without latency. A GNSS sample newer than the newest
//! IMU sample waits in a queue until the IMU passes its time; if the IMU is
//! stale it is applied after coasting (constant velocity and yaw rate). A
//! sample older than the log is refused with [`NavError::TooLate`].
//!
//! # Smoothed output
//! Each GNSS fix corrects the filter by a step (about 1 cm and 0.02 m/s with
//! RTK), at the fix rate. A controller running faster than the fixes sees
//! that step once per fix; the thruster lead (ALLOC_LAG_COMP, whose gain is
//! T / dt, 4.5 at 50 Hz with a 0.1 s thruster) turns it into a command spike
//! every fix. [`Estimator::steering_estimate`], what the controller steers
//! by, hands each correction out over [`NavConfig::fix_smoothing_s`]
//! instead: the output keeps where it was at the fix and the difference to
//! the filter decays as exp(-t / tau) (the idea of the output predictors of
//! the PX4 and ArduPilot EKFs, reduced to an offset since both outputs run
//! on the same IMU). The filter itself, [`Estimator::estimate`] and the
//! covariance are untouched. With fewer than two control ticks per fix
//! (5 Hz control on 5 Hz GNSS) there is nothing to spread and the output is
//! the filter's. A correction beyond a metre, 0.2 rad or 0.5 m/s (an
//! alignment, a re-set) is handed out at once. On `bow` at 50 Hz the
//! command's change per tick drops from 23 N to 10 N RMS at the same CG
//! error (`rms_command_step_n` in the run summary).
//!
//! # Health
//! [`Estimator::health`] is the single verdict for arming and failsafes:
//! `Ok` only with fresh IMU, a fused GNSS position within
//! [`NavLimits::gnss_timeout_s`], aligned heading and uncertainty below the
//! limits. A GNSS outage is `DeadReckoning` (the filter integrates the IMU
//! and its covariance grows) until the position or heading std passes its
//! limit: then `Uncertain`. No IMU for [`NavLimits::imu_timeout_s`] is
//! `Stale { input: Imu }`. Never NaN: bad samples are refused with a
//! [`NavError`] that names the input and field.
//!
//! # Example
//! ```
//! use autopilot::nav::{Estimator, GnssSample, ImuSample, NavConfig, NavHealth};
//! let mut nav = Estimator::new(NavConfig::default()).unwrap();
//! for k in 0..=100 {
//!     let t = k as f64 * 0.02;
//!     nav.predict_imu(&ImuSample { time_s: t, gyro_z_rad_s: 0.0, accel_fwd_m_s2: 0.0, accel_stbd_m_s2: 0.0 }).unwrap();
//!     if k % 10 == 0 {
//!         nav.update_gnss(&GnssSample {
//!             time_s: t, north_m: 1.0, east_m: 2.0, horizontal_accuracy_m: 0.02,
//!             velocity_ne_m_s: Some([0.0, 0.0]), speed_accuracy_m_s: 0.02,
//!             heading_rad: Some(0.5),
//!         }).unwrap();
//!     }
//! }
//! assert_eq!(nav.health(2.0), NavHealth::Ok);
//! let est = nav.estimate(2.0).unwrap();
//! assert!((est.state.north_m - 1.0).abs() < 0.05 && est.position_std_m < 0.05);
//! ```

mod ekf;
#[cfg(test)]
mod tests;

use std::collections::VecDeque;
use std::fmt;

use nalgebra::{Matrix6, SMatrix, Vector2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::state::{VesselState, rotation};
use ekf::{
    Applied, BAX, BAY, BG, Core, E, IMU_GAP_PERIODS, IMU_STEP_CAP_S, IntervalLog, N, NX, PSI, Part,
    VE, VN,
};

/// Largest correction [north m, east m, psi rad, vn m/s, ve m/s] a fix
/// may make and still be smoothed ([`NavConfig::fix_smoothing_s`]): a
/// bigger one (a heading alignment, a position re-set) is handed out at once.
const FIX_SMOOTHING_MAX_JUMP: [f64; 5] = [1.0, 1.0, 0.2, 0.5, 0.5];
/// Ticks per fix below which the output is not smoothed
/// ([`Estimator::steering_estimate`]).
const FIX_SMOOTHING_MIN_TICKS: f64 = 2.0;

/// Most GNSS samples held while waiting for the IMU to catch up.
const MAX_PENDING_GNSS: usize = 64;
/// Most events kept in the latency log, whatever the IMU rate.
const MAX_LOG_EVENTS: usize = 10_000;

/// The estimator's inputs, named in errors and in [`NavHealth::Stale`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum NavInput {
    /// The inertial measurement unit (gyro and accelerometer).
    Imu,
    /// The GNSS receiver (position, velocity, dual-antenna heading).
    Gnss,
}

impl fmt::Display for NavInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NavInput::Imu => "IMU",
            NavInput::Gnss => "GNSS",
        })
    }
}

/// Why a sample or a configuration was refused. Carries the bad value.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum NavError {
    /// A field is NaN or infinite.
    #[error("{input} sample field `{field}` is not finite ({value})")]
    NonFinite {
        /// Which input.
        input: NavInput,
        /// Field name as spelled in the sample struct.
        field: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A field is outside its physical range.
    #[error("{input} sample field `{field}` = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// Which input.
        input: NavInput,
        /// Field name as spelled in the sample struct.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
    /// An IMU sample not after the previous one, or a GNSS sample whose time
    /// was already fused (duplicate).
    #[error("{input} sample at t = {time_s} s is not after the previous one at {last_time_s} s")]
    OutOfOrder {
        /// Which input.
        input: NavInput,
        /// Time of validity of the refused sample, s.
        time_s: f64,
        /// Time of the sample it collides with, s.
        last_time_s: f64,
    },
    /// A GNSS sample older than the latency log: it cannot be placed.
    #[error(
        "{input} sample at t = {time_s} s is older than the latency buffer (oldest {oldest_s} s)"
    )]
    TooLate {
        /// Which input.
        input: NavInput,
        /// Time of validity of the refused sample, s.
        time_s: f64,
        /// Oldest time the log can still take, s.
        oldest_s: f64,
    },
    /// A configuration value is out of range.
    #[error("nav config `{field}` = {value} is invalid: {reason}")]
    InvalidConfig {
        /// Field name as spelled in the TOML file.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
}

/// One IMU sample: yaw gyro and horizontal specific force, body frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    /// Time of validity, s: the instant of the values, or the end of the
    /// interval they average over ([`NavConfig::imu_point_samples`]).
    /// Strictly increasing from sample to sample.
    pub time_s: f64,
    /// Gyro about the body z (down) axis, rad/s, positive turning to
    /// starboard, bias included. |value| <= [`NavConfig::gyro_range_rad_s`].
    pub gyro_z_rad_s: f64,
    /// Specific force along the body x (forward) axis, m/s^2, level (no
    /// gravity component). |value| <= [`NavConfig::accel_range_m_s2`].
    pub accel_fwd_m_s2: f64,
    /// Specific force along the body y (starboard) axis, m/s^2, level.
    /// |value| <= [`NavConfig::accel_range_m_s2`].
    pub accel_stbd_m_s2: f64,
}

/// One GNSS sample in the local North-East frame (the caller converts
/// latitude and longitude, see `crate::geo`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GnssSample {
    /// Time of validity, s, on the same time base as the IMU. May lag the
    /// IMU by up to [`NavConfig::latency_buffer_s`].
    pub time_s: f64,
    /// North position of the antenna, m. |value| <= [`NavConfig::position_range_m`].
    pub north_m: f64,
    /// East position of the antenna, m. |value| <= [`NavConfig::position_range_m`].
    pub east_m: f64,
    /// Horizontal position accuracy, 1 sigma per axis, m, in [0, 10000];
    /// raised to [`NavConfig::gnss_position_std_floor_m`].
    pub horizontal_accuracy_m: f64,
    /// Velocity over ground [north, east] of the antenna, m/s, if the
    /// receiver gives it. Each |component| <= [`NavConfig::velocity_range_m_s`].
    pub velocity_ne_m_s: Option<[f64; 2]>,
    /// Velocity accuracy, 1 sigma per axis, m/s, in [0, 100]; raised to
    /// [`NavConfig::gnss_velocity_std_floor_m_s`]. Unused without velocity.
    pub speed_accuracy_m_s: f64,
    /// Dual-antenna heading of the hull's forward axis, rad, from north,
    /// clockwise, in [-2 pi, 2 pi]; None when the receiver has none.
    pub heading_rad: Option<f64>,
}

/// Timeouts and uncertainty limits behind [`NavHealth`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavLimits {
    /// No IMU sample for longer than this is [`NavHealth::Stale`], s. Range (0, 10].
    pub imu_timeout_s: f64,
    /// No fused GNSS position for longer than this is
    /// [`NavHealth::DeadReckoning`], s. Range (0, 60].
    pub gnss_timeout_s: f64,
    /// Position std (worst axis, 1 sigma) above this is
    /// [`NavHealth::Uncertain`] (failsafe), m. Range (0, 1000].
    pub max_position_std_m: f64,
    /// Heading std above this is [`NavHealth::Uncertain`], rad. Range (0, pi].
    pub max_heading_std_rad: f64,
}

impl Default for NavLimits {
    fn default() -> Self {
        Self {
            imu_timeout_s: 0.2,
            gnss_timeout_s: 1.0,
            max_position_std_m: 1.0,
            max_heading_std_rad: 0.2,
        }
    }
}

/// Estimator configuration: sensor noise, GNSS geometry, latency, limits.
///
/// Defaults: a MEMS IMU on a small boat (noise densities a few times the
/// datasheet values of consumer parts, to cover vibration) and an RTK
/// receiver (2 cm, 2 cm/s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavConfig {
    /// Gyro white noise density, rad/s/sqrt(Hz). Range (0, 1].
    pub gyro_noise_rad_s_sqrt_hz: f64,
    /// Accelerometer white noise density, m/s^2/sqrt(Hz). Range (0, 10].
    pub accel_noise_m_s2_sqrt_hz: f64,
    /// Gyro bias random walk, rad/s/sqrt(s). Range [0, 1].
    pub gyro_bias_walk_rad_s_sqrt_s: f64,
    /// Accelerometer bias random walk, m/s^2/sqrt(s). Range [0, 10].
    pub accel_bias_walk_m_s2_sqrt_s: f64,
    /// Gyro bias std at start, rad/s. Range (0, 1].
    pub gyro_bias_init_std_rad_s: f64,
    /// Accelerometer bias std at start, m/s^2. Range (0, 10].
    pub accel_bias_init_std_m_s2: f64,
    /// Smallest GNSS position std used, m. Range (0, 100].
    pub gnss_position_std_floor_m: f64,
    /// Smallest GNSS velocity std used, m/s. Range (0, 10].
    pub gnss_velocity_std_floor_m_s: f64,
    /// Dual-antenna heading std, rad. Range (0, 1].
    pub gnss_heading_std_rad: f64,
    /// GNSS antenna position relative to the CG, [forward, starboard], m.
    /// Each in [-50, 50].
    pub gnss_antenna_body_m: [f64; 2],
    /// Below this GNSS speed the course is not used as heading, m/s. Range (0, 20].
    pub course_min_speed_m_s: f64,
    /// Std of course minus heading on a straight run (sideslip, current), rad. Range (0, 1].
    pub course_sideslip_std_rad: f64,
    /// Extra course-minus-heading std per rad/s of yaw rate (sideslip grows in turns), s. Range [0, 10].
    pub course_sideslip_per_yaw_rate_s: f64,
    /// Largest current the course over ground may contain, m/s. Range [0, 5].
    /// Adds (this / speed)^2 to the course's heading variance: in a current
    /// the course differs from the heading by up to asin(current / speed),
    /// a bias no number of fixes averages out. Default 0.5 m/s, the
    /// strongest current of the envelope (with 0.3 m/s a single-antenna boat
    /// in 0.6 m/s of current held up to 11.2 deg of heading error once
    /// aligned, 7.8 deg with 0.5).
    pub course_current_m_s: f64,
    /// Thrust alignment (single antenna): the smallest change of GNSS
    /// velocity over a straight forward speed-up that sets the heading, m/s.
    /// Range (0, 10].
    pub align_min_speed_change_m_s: f64,
    /// Thrust alignment: longest run the speed-up is looked for in, s. Range (0, 30].
    pub align_window_s: f64,
    /// Thrust alignment: largest gyro-integrated turn during the run, rad. Range (0, 1].
    pub align_max_turn_rad: f64,
    /// Thrust alignment: std of the heading it sets, beyond the velocity
    /// noise and the accelerometer bias (sideslip during the run), rad. Range (0, 1].
    pub align_sideslip_std_rad: f64,
    /// Thrust alignment: accelerometer bias assumed when it sets the heading
    /// (not yet estimated then), m/s^2: adds (this x span / |dv|)^2 to the
    /// heading variance, so a slow speed-up gives a poor heading. Range [0, 10].
    pub align_accel_bias_m_s2: f64,
    /// Innovation gate: a measurement whose normalised innovation squared
    /// exceeds the square of this is refused. Range [1, 100].
    pub innovation_gate_sigma: f64,
    /// After this many consecutive refused GNSS positions the position is
    /// re-set from GNSS. Range [1, 1000].
    pub gnss_reject_reset_count: u32,
    /// Acceleration noise density while coasting without IMU, m/s^2/sqrt(Hz). Range (0, 100].
    pub coast_accel_noise_m_s2_sqrt_hz: f64,
    /// Yaw-rate noise density while coasting without IMU, rad/s/sqrt(Hz). Range (0, 10].
    pub coast_yaw_rate_noise_rad_s_sqrt_hz: f64,
    /// IMU steps longer than this are coasted (the sample is not integrated
    /// across a gap), s. Range (0, 1]. Raised to 2.5 observed IMU periods,
    /// at most 0.5 s ([`Estimator::imu_step_limit_s`]), so a 5 Hz IMU is
    /// integrated. Bounded error: a step of dt integrates the sample's rate
    /// and specific force as constant, so one step errs by at most
    /// r_dot_max dt^2 / 2 in heading and a_dot_max dt^2 / 2 in velocity
    /// (the default boat: 1.65 rad/s^2 full yaw moment over m33, 0.03 rad at
    /// dt = 0.2 s), an error the next GNSS fix corrects and the process
    /// noise covers: the filter does not drift on it.
    pub imu_max_step_s: f64,
    /// IMU values are instantaneous at their time (true: a MEMS data-ready
    /// sample; each strapdown step then integrates the trapezoid of the
    /// previous and the new sample) or means over the interval ending at it
    /// (false: delta-angle / delta-velocity outputs).
    pub imu_point_samples: bool,
    /// Length of the event log that absorbs GNSS latency, s. Range [0, 5].
    pub latency_buffer_s: f64,
    /// Time constant of the low-pass behind [`NavEstimate::yaw_rate_filtered_rad_s`]
    /// (displays, coasting through IMU gaps, the course noise), s; 0 = none.
    /// Range [0, 1]. The state's r is never filtered.
    pub yaw_rate_lowpass_s: f64,
    /// Time constant over which a GNSS fix's correction reaches the
    /// estimate the controller steers by ([`Estimator::steering_estimate`]),
    /// s; 0 = at once. Range [0, 1]. The filter itself takes the whole
    /// correction at the fix (module doc, "Smoothed output").
    pub fix_smoothing_s: f64,
    /// Gyro samples beyond +-this are refused, rad/s. Range (0, 100].
    pub gyro_range_rad_s: f64,
    /// Accelerometer samples beyond +-this are refused, m/s^2. Range (0, 1000].
    pub accel_range_m_s2: f64,
    /// GNSS positions beyond +-this from the local origin are refused, m. Range (0, 1e7].
    pub position_range_m: f64,
    /// GNSS velocity components beyond +-this are refused, m/s. Range (0, 1000].
    pub velocity_range_m_s: f64,
    /// Health timeouts and uncertainty limits.
    pub limits: NavLimits,
}

impl Default for NavConfig {
    fn default() -> Self {
        Self {
            gyro_noise_rad_s_sqrt_hz: 1.0e-3,
            accel_noise_m_s2_sqrt_hz: 0.03,
            gyro_bias_walk_rad_s_sqrt_s: 1.0e-4,
            accel_bias_walk_m_s2_sqrt_s: 1.0e-3,
            gyro_bias_init_std_rad_s: 0.02,
            accel_bias_init_std_m_s2: 0.2,
            gnss_position_std_floor_m: 0.01,
            gnss_velocity_std_floor_m_s: 0.01,
            gnss_heading_std_rad: 0.01,
            gnss_antenna_body_m: [0.0, 0.0],
            course_min_speed_m_s: 0.5,
            course_sideslip_std_rad: 0.1,
            course_sideslip_per_yaw_rate_s: 0.5,
            course_current_m_s: 0.5,
            align_min_speed_change_m_s: 0.3,
            align_window_s: 3.0,
            align_max_turn_rad: 0.15,
            align_sideslip_std_rad: 0.05,
            align_accel_bias_m_s2: 0.05,
            innovation_gate_sigma: 5.0,
            gnss_reject_reset_count: 10,
            coast_accel_noise_m_s2_sqrt_hz: 0.5,
            coast_yaw_rate_noise_rad_s_sqrt_hz: 0.1,
            imu_max_step_s: 0.1,
            imu_point_samples: true,
            latency_buffer_s: 0.5,
            yaw_rate_lowpass_s: 0.05,
            fix_smoothing_s: 0.1,
            gyro_range_rad_s: 35.0,
            accel_range_m_s2: 160.0,
            position_range_m: 1.0e6,
            velocity_range_m_s: 50.0,
            limits: NavLimits::default(),
        }
    }
}

fn check_range(
    field: &'static str,
    value: f64,
    min: f64,
    max: f64,
    open_min: bool,
) -> Result<(), NavError> {
    let ok = value.is_finite() && value <= max && if open_min { value > min } else { value >= min };
    if ok {
        Ok(())
    } else {
        Err(NavError::InvalidConfig {
            field,
            value,
            reason: if open_min {
                "must be finite, above the minimum and at most the maximum of its documented range"
            } else {
                "must be finite and within its documented range"
            },
        })
    }
}

impl NavLimits {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), NavError> {
        check_range("limits.imu_timeout_s", self.imu_timeout_s, 0.0, 10.0, true)?;
        check_range(
            "limits.gnss_timeout_s",
            self.gnss_timeout_s,
            0.0,
            60.0,
            true,
        )?;
        check_range(
            "limits.max_position_std_m",
            self.max_position_std_m,
            0.0,
            1000.0,
            true,
        )?;
        check_range(
            "limits.max_heading_std_rad",
            self.max_heading_std_rad,
            0.0,
            std::f64::consts::PI,
            true,
        )
    }
}

impl NavConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), NavError> {
        check_range(
            "gyro_noise_rad_s_sqrt_hz",
            self.gyro_noise_rad_s_sqrt_hz,
            0.0,
            1.0,
            true,
        )?;
        check_range(
            "accel_noise_m_s2_sqrt_hz",
            self.accel_noise_m_s2_sqrt_hz,
            0.0,
            10.0,
            true,
        )?;
        check_range(
            "gyro_bias_walk_rad_s_sqrt_s",
            self.gyro_bias_walk_rad_s_sqrt_s,
            0.0,
            1.0,
            false,
        )?;
        check_range(
            "accel_bias_walk_m_s2_sqrt_s",
            self.accel_bias_walk_m_s2_sqrt_s,
            0.0,
            10.0,
            false,
        )?;
        check_range(
            "gyro_bias_init_std_rad_s",
            self.gyro_bias_init_std_rad_s,
            0.0,
            1.0,
            true,
        )?;
        check_range(
            "accel_bias_init_std_m_s2",
            self.accel_bias_init_std_m_s2,
            0.0,
            10.0,
            true,
        )?;
        check_range(
            "gnss_position_std_floor_m",
            self.gnss_position_std_floor_m,
            0.0,
            100.0,
            true,
        )?;
        check_range(
            "gnss_velocity_std_floor_m_s",
            self.gnss_velocity_std_floor_m_s,
            0.0,
            10.0,
            true,
        )?;
        check_range(
            "gnss_heading_std_rad",
            self.gnss_heading_std_rad,
            0.0,
            1.0,
            true,
        )?;
        check_range(
            "gnss_antenna_body_m[0]",
            self.gnss_antenna_body_m[0],
            -50.0,
            50.0,
            false,
        )?;
        check_range(
            "gnss_antenna_body_m[1]",
            self.gnss_antenna_body_m[1],
            -50.0,
            50.0,
            false,
        )?;
        check_range(
            "course_min_speed_m_s",
            self.course_min_speed_m_s,
            0.0,
            20.0,
            true,
        )?;
        check_range(
            "course_sideslip_std_rad",
            self.course_sideslip_std_rad,
            0.0,
            1.0,
            true,
        )?;
        check_range(
            "course_sideslip_per_yaw_rate_s",
            self.course_sideslip_per_yaw_rate_s,
            0.0,
            10.0,
            false,
        )?;
        check_range(
            "course_current_m_s",
            self.course_current_m_s,
            0.0,
            5.0,
            false,
        )?;
        check_range(
            "align_min_speed_change_m_s",
            self.align_min_speed_change_m_s,
            0.0,
            10.0,
            true,
        )?;
        check_range("align_window_s", self.align_window_s, 0.0, 30.0, true)?;
        check_range(
            "align_max_turn_rad",
            self.align_max_turn_rad,
            0.0,
            1.0,
            true,
        )?;
        check_range(
            "align_sideslip_std_rad",
            self.align_sideslip_std_rad,
            0.0,
            1.0,
            true,
        )?;
        check_range(
            "align_accel_bias_m_s2",
            self.align_accel_bias_m_s2,
            0.0,
            10.0,
            false,
        )?;
        check_range(
            "innovation_gate_sigma",
            self.innovation_gate_sigma,
            1.0,
            100.0,
            false,
        )?;
        check_range(
            "gnss_reject_reset_count",
            f64::from(self.gnss_reject_reset_count),
            1.0,
            1000.0,
            false,
        )?;
        check_range(
            "coast_accel_noise_m_s2_sqrt_hz",
            self.coast_accel_noise_m_s2_sqrt_hz,
            0.0,
            100.0,
            true,
        )?;
        check_range(
            "coast_yaw_rate_noise_rad_s_sqrt_hz",
            self.coast_yaw_rate_noise_rad_s_sqrt_hz,
            0.0,
            10.0,
            true,
        )?;
        check_range("imu_max_step_s", self.imu_max_step_s, 0.0, 1.0, true)?;
        check_range("latency_buffer_s", self.latency_buffer_s, 0.0, 5.0, false)?;
        check_range(
            "yaw_rate_lowpass_s",
            self.yaw_rate_lowpass_s,
            0.0,
            1.0,
            false,
        )?;
        check_range("fix_smoothing_s", self.fix_smoothing_s, 0.0, 1.0, false)?;
        check_range("gyro_range_rad_s", self.gyro_range_rad_s, 0.0, 100.0, true)?;
        check_range("accel_range_m_s2", self.accel_range_m_s2, 0.0, 1000.0, true)?;
        check_range("position_range_m", self.position_range_m, 0.0, 1.0e7, true)?;
        check_range(
            "velocity_range_m_s",
            self.velocity_range_m_s,
            0.0,
            1000.0,
            true,
        )?;
        self.limits.validate()
    }
}

/// What the estimator still waits for before it can be healthy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum InitStage {
    /// No IMU sample yet.
    Imu,
    /// No GNSS fix yet.
    GnssFix,
    /// Heading unknown: needs a dual-antenna heading, or a straight forward
    /// speed-up under own thrust (module doc, "Heading").
    Heading,
}

/// The estimator's verdict at a time: arm only on `Ok`; `Stale` and
/// `Uncertain` are failsafe conditions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum NavHealth {
    /// Fresh inputs, heading aligned, uncertainty within the limits.
    Ok,
    /// Not yet usable; names what is missing.
    Initialising {
        /// The first missing piece.
        waiting_for: InitStage,
    },
    /// No fused GNSS position for longer than [`NavLimits::gnss_timeout_s`]:
    /// position from the IMU alone, uncertainty still within the limits.
    DeadReckoning {
        /// Time of the last fused GNSS position, s.
        since_s: f64,
    },
    /// An input stopped: no sample for longer than its timeout. In practice
    /// the IMU: a GNSS outage is [`NavHealth::DeadReckoning`], because the
    /// filter still has a valid estimate with a growing covariance.
    Stale {
        /// The silent input.
        input: NavInput,
        /// Time since its last sample, s.
        age_s: f64,
    },
    /// Position or heading std above its limit (after a long dropout, or a
    /// poor fix).
    Uncertain {
        /// Position std, worst axis, 1 sigma, m.
        position_std_m: f64,
        /// Heading std, 1 sigma, rad.
        heading_std_rad: f64,
    },
}

impl NavHealth {
    /// True only for [`NavHealth::Ok`] (the arming check).
    pub fn is_ok(&self) -> bool {
        matches!(self, NavHealth::Ok)
    }

    /// True for the failsafe conditions: [`NavHealth::Stale`] and [`NavHealth::Uncertain`].
    pub fn is_failsafe(&self) -> bool {
        matches!(self, NavHealth::Stale { .. } | NavHealth::Uncertain { .. })
    }
}

/// One line for a STATUSTEXT: at most 50 characters (MAVLink's limit).
impl fmt::Display for NavHealth {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NavHealth::Ok => write!(f, "nav ok"),
            NavHealth::Initialising { waiting_for } => f.write_str(match waiting_for {
                InitStage::Imu => "nav init: waiting for IMU",
                InitStage::GnssFix => "nav init: waiting for GNSS fix",
                InitStage::Heading => "nav init: no heading: speed up under thrust",
            }),
            NavHealth::DeadReckoning { since_s } => {
                write!(f, "nav dead reckoning since t={since_s:.1} s")
            }
            NavHealth::Stale { input, age_s } => {
                write!(f, "nav: {input} stale for {:.2} s", age_s.min(9999.0))
            }
            NavHealth::Uncertain {
                position_std_m,
                heading_std_rad,
            } => write!(
                f,
                "nav uncertain: pos std {:.2} m, hdg {:.1} deg",
                position_std_m.min(9999.0),
                heading_std_rad.to_degrees()
            ),
        }
    }
}

/// The state estimate at a requested time, with its uncertainty.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NavEstimate {
    /// Time the estimate is for, s (as asked).
    pub time_s: f64,
    /// Time of validity of the filter state it was extrapolated from, s
    /// (the newest IMU sample, or coasting point).
    pub filter_time_s: f64,
    /// x, y, psi (wrapped to (-pi, pi]), u, v over ground, r.
    pub state: VesselState,
    /// Covariance of [north, east, psi, u, v, r] (the order of
    /// [`VesselState`]'s fields), SI units squared.
    pub covariance: Matrix6<f64>,
    /// Position std along the worst axis, 1 sigma, m.
    pub position_std_m: f64,
    /// Heading std, 1 sigma, rad.
    pub heading_std_rad: f64,
    /// Velocity-over-ground std along the worst axis, 1 sigma, m/s.
    pub velocity_std_m_s: f64,
    /// Yaw-rate std, 1 sigma, rad/s.
    pub yaw_rate_std_rad_s: f64,
    /// The yaw rate through the low-pass of [`NavConfig::yaw_rate_lowpass_s`],
    /// rad/s: for displays and logs, never for control (`state.r_rad_s` is
    /// the unfiltered, bias-corrected gyro).
    pub yaw_rate_filtered_rad_s: f64,
    /// Velocity over ground [north, east], m/s.
    pub velocity_ne_m_s: [f64; 2],
    /// Estimated gyro bias, rad/s.
    pub gyro_bias_rad_s: f64,
    /// Estimated accelerometer bias [forward, starboard], m/s^2.
    pub accel_bias_m_s2: [f64; 2],
    /// The heading has been set (dual antenna or course); before that psi,
    /// u and v are meaningless (heading std is pi).
    pub heading_aligned: bool,
    /// No GNSS position fused for longer than [`NavLimits::gnss_timeout_s`]:
    /// position and velocity come from the IMU alone (the state
    /// [`NavHealth::DeadReckoning`] reports). Consumers that difference the
    /// velocity (the disturbance observer) hold meanwhile.
    pub dead_reckoning: bool,
}

/// What [`Estimator::update_gnss`] did with a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum GnssOutcome {
    /// First fix: position (and velocity) set from this sample.
    Initialised,
    /// Fused; each flag is true when the innovation gate refused that part
    /// (an absent part is never gated).
    Fused {
        /// Position refused by the gate.
        position_gated: bool,
        /// Velocity refused by the gate.
        velocity_gated: bool,
        /// Heading (dual antenna or course) refused by the gate.
        heading_gated: bool,
    },
    /// Position re-set from GNSS after
    /// [`NavConfig::gnss_reject_reset_count`] consecutive gated positions.
    Reinitialised,
    /// Newer than the newest IMU sample: held until the IMU passes its time.
    Queued,
}

impl From<Applied> for GnssOutcome {
    fn from(a: Applied) -> Self {
        match a {
            Applied::Initialised => GnssOutcome::Initialised,
            Applied::Reinitialised => GnssOutcome::Reinitialised,
            Applied::Fused {
                position,
                velocity,
                heading,
            } => GnssOutcome::Fused {
                position_gated: position == Part::Gated,
                velocity_gated: velocity == Part::Gated,
                heading_gated: heading == Part::Gated,
            },
        }
    }
}

/// The filter-state components the output smoothing acts on, in the order
/// of [`FixOffset::x`].
const SMOOTHED: [usize; 5] = [N, E, PSI, VN, VE];

/// Those components of `x`.
fn output_part(x: &ekf::Vx) -> [f64; 5] {
    SMOOTHED.map(|k| x[k])
}

/// One entry of the latency log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
enum Event {
    Imu(ImuSample),
    Coast { time_s: f64 },
    Gnss(GnssSample),
}

impl Event {
    fn time_s(&self) -> f64 {
        match self {
            Event::Imu(s) => s.time_s,
            Event::Coast { time_s } => *time_s,
            Event::Gnss(g) => g.time_s,
        }
    }
}

/// An event and the filter state just before it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Logged {
    before: Core,
    event: Event,
}

/// The IMU + GNSS extended Kalman filter (module doc). Serialisable: a
/// snapshot restores it exactly, latency log included.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimator {
    config: NavConfig,
    core: Core,
    log: VecDeque<Logged>,
    pending: Vec<GnssSample>,
    last_imu_s: Option<f64>,
    /// Intervals between the last accepted IMU samples (observed IMU period).
    #[serde(default)]
    imu_intervals: IntervalLog,
    /// The part of the GNSS corrections not yet handed out.
    #[serde(default)]
    fix_offset: FixOffset,
    /// Intervals between fused GNSS samples (observed fix period).
    #[serde(default)]
    fix_intervals: IntervalLog,
    /// Time of the newest fused GNSS sample, s.
    #[serde(default)]
    last_fix_s: Option<f64>,
}

/// What the output still lags the filter by after GNSS corrections
/// ([`NavConfig::fix_smoothing_s`]): north, east, heading, velocity north,
/// east, decaying from `time_s`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct FixOffset {
    /// Offset at `time_s` [north m, east m, psi rad, vn m/s, ve m/s].
    x: [f64; 5],
    /// Time the offset was set, s.
    time_s: f64,
}

impl FixOffset {
    /// The offset at `t_s` (never grows: before `time_s` it is the full one).
    fn at(&self, t_s: f64, tau_s: f64) -> [f64; 5] {
        if tau_s <= 0.0 {
            return [0.0; 5];
        }
        let k = (-(t_s - self.time_s).max(0.0) / tau_s).exp();
        self.x.map(|v| v * k)
    }

    /// The offset after a fix at `t_s` moved the filter's [`output_part`]
    /// from `before` to `after`: the output stays where it was and takes the
    /// jump over `tau_s`. None when a component jumped beyond
    /// [`FIX_SMOOTHING_MAX_JUMP`] (handed out at once).
    fn after_fix(&self, before: [f64; 5], after: [f64; 5], t_s: f64, tau_s: f64) -> Option<Self> {
        let jump: [f64; 5] = std::array::from_fn(|i| {
            let d = after[i] - before[i];
            if SMOOTHED[i] == PSI {
                crate::state::wrap_pi(d)
            } else {
                d
            }
        });
        if jump
            .iter()
            .zip(FIX_SMOOTHING_MAX_JUMP)
            .any(|(j, m)| j.abs() > m)
        {
            return None;
        }
        let held = self.at(t_s, tau_s);
        Some(Self {
            x: std::array::from_fn(|i| held[i] - jump[i]),
            time_s: t_s,
        })
    }
}

fn finite(input: NavInput, field: &'static str, value: f64) -> Result<(), NavError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(NavError::NonFinite {
            input,
            field,
            value,
        })
    }
}

fn in_range(
    input: NavInput,
    field: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), NavError> {
    finite(input, field, value)?;
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(NavError::OutOfRange {
            input,
            field,
            value,
            min,
            max,
        })
    }
}

impl Estimator {
    /// A fresh estimator (health `Initialising`) after validating `config`.
    pub fn new(config: NavConfig) -> Result<Self, NavError> {
        config.validate()?;
        Ok(Self {
            config,
            core: Core::new(),
            log: VecDeque::new(),
            pending: Vec::new(),
            last_imu_s: None,
            imu_intervals: IntervalLog::default(),
            fix_offset: FixOffset::default(),
            fix_intervals: IntervalLog::default(),
            last_fix_s: None,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &NavConfig {
        &self.config
    }

    /// Replaces the health limits (e.g. from a PARAM_SET) after validation.
    pub fn set_limits(&mut self, limits: NavLimits) -> Result<(), NavError> {
        limits.validate()?;
        self.config.limits = limits;
        Ok(())
    }

    /// Forgets everything but the configuration: back to `Initialising`.
    pub fn reset(&mut self) {
        self.core = Core::new();
        self.log.clear();
        self.pending.clear();
        self.last_imu_s = None;
        self.imu_intervals = IntervalLog::default();
        self.fix_offset = FixOffset::default();
        self.fix_intervals = IntervalLog::default();
        self.last_fix_s = None;
    }

    /// Median interval of the last accepted IMU samples, s (None before
    /// the second sample).
    pub fn imu_period_s(&self) -> Option<f64> {
        self.imu_intervals.median_s()
    }

    /// Longest IMU step integrated as one strapdown step, s:
    /// [`NavConfig::imu_max_step_s`], raised to 2.5 observed IMU periods
    /// (a 5 Hz IMU is integrated, not taken for gaps; two lost samples in
    /// a row are a gap), never above 0.5 s.
    pub fn imu_step_limit_s(&self) -> f64 {
        let observed = self
            .imu_period_s()
            .map_or(0.0, |p| (IMU_GAP_PERIODS * p).min(IMU_STEP_CAP_S));
        self.config.imu_max_step_s.max(observed)
    }

    /// Age of the newest IMU sample beyond which the IMU is stale, s:
    /// `limits.imu_timeout_s`, raised to 2.5 observed IMU periods (never
    /// above 0.5 s by that rule), so a 5 Hz IMU is not stale between samples.
    pub fn imu_timeout_s(&self, limits: &NavLimits) -> f64 {
        let observed = self
            .imu_period_s()
            .map_or(0.0, |p| (IMU_GAP_PERIODS * p).min(IMU_STEP_CAP_S));
        limits.imu_timeout_s.max(observed)
    }

    /// Time of the newest accepted IMU sample, s.
    pub fn last_imu_time_s(&self) -> Option<f64> {
        self.last_imu_s
    }

    /// Time of the newest GNSS position fused into the filter, s.
    pub fn last_gnss_fused_time_s(&self) -> Option<f64> {
        self.core.last_gnss_fused_s
    }

    fn validate_imu(&self, s: &ImuSample) -> Result<(), NavError> {
        let c = &self.config;
        let i = NavInput::Imu;
        finite(i, "time_s", s.time_s)?;
        in_range(
            i,
            "gyro_z_rad_s",
            s.gyro_z_rad_s,
            -c.gyro_range_rad_s,
            c.gyro_range_rad_s,
        )?;
        in_range(
            i,
            "accel_fwd_m_s2",
            s.accel_fwd_m_s2,
            -c.accel_range_m_s2,
            c.accel_range_m_s2,
        )?;
        in_range(
            i,
            "accel_stbd_m_s2",
            s.accel_stbd_m_s2,
            -c.accel_range_m_s2,
            c.accel_range_m_s2,
        )?;
        if let Some(last) = self.last_imu_s.filter(|last| s.time_s <= *last) {
            return Err(NavError::OutOfOrder {
                input: i,
                time_s: s.time_s,
                last_time_s: last,
            });
        }
        Ok(())
    }

    fn validate_gnss(&self, g: &GnssSample) -> Result<(), NavError> {
        let c = &self.config;
        let i = NavInput::Gnss;
        finite(i, "time_s", g.time_s)?;
        in_range(
            i,
            "north_m",
            g.north_m,
            -c.position_range_m,
            c.position_range_m,
        )?;
        in_range(
            i,
            "east_m",
            g.east_m,
            -c.position_range_m,
            c.position_range_m,
        )?;
        in_range(
            i,
            "horizontal_accuracy_m",
            g.horizontal_accuracy_m,
            0.0,
            1.0e4,
        )?;
        if let Some([vn, ve]) = g.velocity_ne_m_s {
            let vr = c.velocity_range_m_s;
            in_range(i, "velocity_ne_m_s[0]", vn, -vr, vr)?;
            in_range(i, "velocity_ne_m_s[1]", ve, -vr, vr)?;
            in_range(i, "speed_accuracy_m_s", g.speed_accuracy_m_s, 0.0, 100.0)?;
        }
        if let Some(h) = g.heading_rad {
            in_range(
                i,
                "heading_rad",
                h,
                -std::f64::consts::TAU,
                std::f64::consts::TAU,
            )?;
        }
        Ok(())
    }

    /// Fuses one IMU sample: strapdown prediction from the previous sample's
    /// time to this one's, then any queued GNSS sample the IMU has now
    /// passed. Refuses non-finite or out-of-range values and samples not
    /// after the previous one, leaving the estimator unchanged.
    pub fn predict_imu(&mut self, imu: &ImuSample) -> Result<(), NavError> {
        self.validate_imu(imu)?;
        if let Some(last) = self.last_imu_s {
            self.imu_intervals.push(imu.time_s - last);
        }
        self.last_imu_s = Some(imu.time_s);
        let max_step = self.imu_step_limit_s();
        if !self.core.started || imu.time_s > self.core.t_s {
            self.log.push_back(Logged {
                before: self.core.clone(),
                event: Event::Imu(*imu),
            });
            self.core.predict_imu(imu, &self.config, max_step);
        } else {
            // The filter was coasted past this time while the IMU was away.
            self.core.predict_imu(imu, &self.config, max_step);
        }
        // Queued GNSS that the IMU has now reached, oldest first.
        while self.pending.first().is_some_and(|g| g.time_s <= imu.time_s) {
            let g = self.pending.remove(0);
            // A queued sample can only be late by less than one IMU step, so
            // the log always covers it; an error here would mean a bug.
            let _ = self.insert_gnss(g);
        }
        self.trim_log();
        Ok(())
    }

    /// Fuses one GNSS sample at its time of validity (module doc, "Time and
    /// latency"). Refuses non-finite or out-of-range values, duplicates, and
    /// samples older than the latency log, leaving the estimator unchanged.
    pub fn update_gnss(&mut self, gnss: &GnssSample) -> Result<GnssOutcome, NavError> {
        self.validate_gnss(gnss)?;
        let duplicate = self
            .pending
            .iter()
            .map(|p| p.time_s)
            .chain(self.log.iter().filter_map(|l| match &l.event {
                Event::Gnss(o) => Some(o.time_s),
                _ => None,
            }));
        if let Some(dup) = duplicate.into_iter().find(|t| *t == gnss.time_s) {
            return Err(NavError::OutOfOrder {
                input: NavInput::Gnss,
                time_s: gnss.time_s,
                last_time_s: dup,
            });
        }
        if !self.core.started || gnss.time_s > self.core.t_s {
            let timeout = self.imu_timeout_s(&self.config.limits);
            let imu_alive = self.last_imu_s.is_some_and(|t| gnss.time_s - t <= timeout);
            if imu_alive {
                let at = self.pending.partition_point(|p| p.time_s < gnss.time_s);
                self.pending.insert(at, *gnss);
                if self.pending.len() > MAX_PENDING_GNSS {
                    self.pending.remove(0);
                }
                return Ok(GnssOutcome::Queued);
            }
            // No IMU to wait for: fuse what was queued for it, then this
            // sample, each after coasting to its time.
            let older = self.pending.partition_point(|p| p.time_s < gnss.time_s);
            let queued: Vec<GnssSample> = self.pending.drain(..older).collect();
            for g in queued {
                self.coast_to(g.time_s);
                // At the core's time: always placeable.
                let _ = self.insert_gnss(g);
            }
            self.coast_to(gnss.time_s);
        }
        let out = self.insert_gnss(*gnss)?;
        self.trim_log();
        Ok(out)
    }

    /// Logs and applies a constant-velocity step to `t_s` (no IMU data).
    fn coast_to(&mut self, t_s: f64) {
        if self.core.started && t_s <= self.core.t_s {
            return;
        }
        self.log.push_back(Logged {
            before: self.core.clone(),
            event: Event::Coast { time_s: t_s },
        });
        self.core.coast(t_s, &self.config);
    }

    /// Places a GNSS sample with time <= the core's time into the log and
    /// replays everything after it.
    fn insert_gnss(&mut self, g: GnssSample) -> Result<GnssOutcome, NavError> {
        let (was_initialised, t_before) = (self.core.initialised, self.core.t_s);
        let before = output_part(&self.core.x);
        let out = self.insert_gnss_now(g)?;
        let tau = self.config.fix_smoothing_s;
        let fused = matches!(out, GnssOutcome::Fused { .. });
        let smoothed = if fused && tau > 0.0 && was_initialised && self.core.t_s == t_before {
            let after = output_part(&self.core.x);
            self.fix_offset.after_fix(before, after, t_before, tau)
        } else {
            None
        };
        self.fix_offset = smoothed.unwrap_or_default();
        if fused {
            if let Some(last) = self.last_fix_s.filter(|l| g.time_s > *l) {
                self.fix_intervals.push(g.time_s - last);
            }
            self.last_fix_s = Some(self.last_fix_s.map_or(g.time_s, |l| l.max(g.time_s)));
        }
        Ok(out)
    }

    /// [`Estimator::insert_gnss`] without the output smoothing's bookkeeping.
    fn insert_gnss_now(&mut self, g: GnssSample) -> Result<GnssOutcome, NavError> {
        if g.time_s >= self.core.t_s {
            // Exactly now (the newest event's time).
            self.log.push_back(Logged {
                before: self.core.clone(),
                event: Event::Gnss(g),
            });
            return Ok(self.core.apply_gnss(&g, &self.config).into());
        }
        // First event after the sample's time.
        let idx = self.log.partition_point(|l| l.event.time_s() <= g.time_s);
        let covered = idx < self.log.len() && self.log[idx].before.t_s <= g.time_s;
        if !covered {
            let oldest_s = self.log.front().map_or(self.core.t_s, |l| l.before.t_s);
            return Err(NavError::TooLate {
                input: NavInput::Gnss,
                time_s: g.time_s,
                oldest_s,
            });
        }
        let tail: Vec<Logged> = self.log.drain(idx..).collect();
        let mut core = tail[0].before.clone();
        let mut events = Vec::with_capacity(tail.len() + 2);
        // Split the step that contains the sample's time.
        let first = &tail[0].event;
        if core.t_s < g.time_s {
            match first {
                Event::Imu(s) => {
                    events.push(Event::Imu(split_sample(&core, s, g.time_s, &self.config)))
                }
                Event::Coast { .. } => events.push(Event::Coast { time_s: g.time_s }),
                Event::Gnss(_) => {}
            }
        }
        events.push(Event::Gnss(g));
        events.extend(tail.into_iter().map(|l| l.event));
        let mut outcome = None;
        let max_step = self.imu_step_limit_s();
        for event in events {
            self.log.push_back(Logged {
                before: core.clone(),
                event: event.clone(),
            });
            match &event {
                Event::Imu(s) => core.predict_imu(s, &self.config, max_step),
                Event::Coast { time_s } => core.coast(*time_s, &self.config),
                Event::Gnss(o) => {
                    let applied = core.apply_gnss(o, &self.config);
                    if o.time_s == g.time_s {
                        outcome = Some(applied.into());
                    }
                }
            }
        }
        self.core = core;
        Ok(outcome.unwrap_or(GnssOutcome::Fused {
            position_gated: false,
            velocity_gated: false,
            heading_gated: false,
        }))
    }

    /// Drops log entries no GNSS sample within the latency buffer can need.
    fn trim_log(&mut self) {
        let horizon = self.core.t_s - self.config.latency_buffer_s;
        while self.log.len() > 1
            && (self.log[1].before.t_s <= horizon || self.log.len() > MAX_LOG_EVENTS)
        {
            self.log.pop_front();
        }
        if self.log.len() == 1 && self.log[0].event.time_s() < horizon {
            self.log.clear();
        }
    }

    /// The state at `t_s`, extrapolated from the filter's time at constant
    /// velocity and yaw rate (by at most [`NavLimits::imu_timeout_s`] either
    /// way; past that the IMU is stale anyway and `health` says so). None
    /// before the first GNSS fix.
    pub fn estimate(&self, t_s: f64) -> Option<NavEstimate> {
        self.estimate_with(t_s, [0.0; 5])
    }

    /// The estimate a controller running every `loop_period_s` steers by:
    /// [`Estimator::estimate`] with each GNSS fix's correction handed out
    /// over [`NavConfig::fix_smoothing_s`] instead of at once, when the loop
    /// ticks at least twice per observed fix interval (module doc,
    /// "Smoothed output"). A slower loop gets the filter's state as it is:
    /// every tick is a fix there, and a delayed correction would only be a
    /// delay.
    pub fn steering_estimate(&self, t_s: f64, loop_period_s: f64) -> Option<NavEstimate> {
        let tau = self.config.fix_smoothing_s;
        let spread = self
            .fix_intervals
            .median_s()
            .is_some_and(|fix| fix >= FIX_SMOOTHING_MIN_TICKS * loop_period_s);
        let off = if spread {
            self.fix_offset.at(t_s, tau)
        } else {
            [0.0; 5]
        };
        self.estimate_with(t_s, off)
    }

    /// [`Estimator::estimate`] with `off` added to [north, east, psi, vn, ve].
    fn estimate_with(&self, t_s: f64, off: [f64; 5]) -> Option<NavEstimate> {
        let c = &self.core;
        if !c.initialised || !t_s.is_finite() {
            return None;
        }
        let lim = self.imu_timeout_s(&self.config.limits);
        let dt = (t_s - c.t_s).clamp(-lim, lim);
        let mut x = c.x;
        for (k, o) in SMOOTHED.into_iter().zip(off) {
            x[k] += o;
        }
        // The bias-corrected gyro, unfiltered: a low-pass here would put its
        // delay inside the control loop (with the observer's momentum
        // differences and the CG compensation it destabilises 5 Hz).
        let r = c.yaw_rate_rad_s();
        let psi = crate::state::wrap_pi(x[PSI] + r * dt);
        let vne = Vector2::new(x[VN], x[VE]);
        let uv = rotation(psi).transpose() * vne;
        let state = VesselState {
            north_m: x[N] + vne.x * dt,
            east_m: x[E] + vne.y * dt,
            psi_rad: psi,
            u_m_s: uv.x,
            v_m_s: uv.y,
            r_rad_s: r,
        };
        // Jacobian of [x, y, psi, u, v, r] with respect to the filter state.
        let (s, co) = psi.sin_cos();
        let mut g = SMatrix::<f64, 6, NX>::zeros();
        g[(0, N)] = 1.0;
        g[(1, E)] = 1.0;
        g[(2, PSI)] = 1.0;
        g[(3, VN)] = co;
        g[(3, VE)] = s;
        g[(3, PSI)] = uv.y;
        g[(4, VN)] = -s;
        g[(4, VE)] = co;
        g[(4, PSI)] = -uv.x;
        g[(5, BG)] = -1.0;
        let mut cov = g * c.p * g.transpose();
        // Gyro white noise of one sample: q / dt.
        let dt_imu = c.imu_dt_s.max(2.0e-3);
        cov[(5, 5)] += self.config.gyro_noise_rad_s_sqrt_hz.powi(2) / dt_imu;
        let pos = worst_axis_std(c.p[(N, N)], c.p[(N, E)], c.p[(E, E)]);
        let vel = worst_axis_std(c.p[(VN, VN)], c.p[(VN, VE)], c.p[(VE, VE)]);
        Some(NavEstimate {
            time_s: t_s,
            filter_time_s: c.t_s,
            state,
            covariance: cov,
            position_std_m: pos,
            heading_std_rad: c.p[(PSI, PSI)].max(0.0).sqrt().min(std::f64::consts::PI),
            velocity_std_m_s: vel,
            yaw_rate_std_rad_s: cov[(5, 5)].max(0.0).sqrt(),
            yaw_rate_filtered_rad_s: c.r_filt_rad_s,
            velocity_ne_m_s: [vne.x, vne.y],
            gyro_bias_rad_s: x[BG],
            accel_bias_m_s2: [x[BAX], x[BAY]],
            heading_aligned: c.heading_aligned,
            dead_reckoning: c
                .last_gnss_fused_s
                .is_none_or(|g| t_s - g > self.config.limits.gnss_timeout_s),
        })
    }

    /// Health at `t_s` against the configured limits.
    pub fn health(&self, t_s: f64) -> NavHealth {
        self.health_with(t_s, &self.config.limits)
    }

    /// Health at `t_s` against the given limits (a caller-side threshold).
    /// A non-finite `t_s` reports the IMU stale (age `f64::MAX`).
    /// Order of precedence: Initialising(IMU), Stale(IMU),
    /// Initialising(GNSS fix, heading), Uncertain, DeadReckoning, Ok.
    pub fn health_with(&self, t_s: f64, limits: &NavLimits) -> NavHealth {
        let Some(last_imu) = self.last_imu_s else {
            return NavHealth::Initialising {
                waiting_for: InitStage::Imu,
            };
        };
        let imu_age = t_s - last_imu;
        if !imu_age.is_finite() || imu_age > self.imu_timeout_s(limits) {
            return NavHealth::Stale {
                input: NavInput::Imu,
                age_s: if imu_age.is_finite() {
                    imu_age
                } else {
                    f64::MAX
                },
            };
        }
        let c = &self.core;
        if !c.initialised {
            return NavHealth::Initialising {
                waiting_for: InitStage::GnssFix,
            };
        }
        if !c.heading_aligned {
            return NavHealth::Initialising {
                waiting_for: InitStage::Heading,
            };
        }
        let pos = worst_axis_std(c.p[(N, N)], c.p[(N, E)], c.p[(E, E)]);
        let hdg = c.p[(PSI, PSI)].max(0.0).sqrt();
        if pos > limits.max_position_std_m || hdg > limits.max_heading_std_rad {
            return NavHealth::Uncertain {
                position_std_m: pos,
                heading_std_rad: hdg,
            };
        }
        let since = c.last_gnss_fused_s.unwrap_or(c.t_s);
        if t_s - since > limits.gnss_timeout_s {
            return NavHealth::DeadReckoning { since_s: since };
        }
        NavHealth::Ok
    }
}

/// The IMU sample `s` cut at `t_s` inside its step from `before`'s time:
/// point samples are interpolated linearly between the step's ends (so the
/// two halves integrate the same trapezoid as the whole step); interval
/// means keep their values.
fn split_sample(before: &Core, s: &ImuSample, t_s: f64, cfg: &NavConfig) -> ImuSample {
    if !(cfg.imu_point_samples && before.have_last_sample && s.time_s > before.t_s) {
        return ImuSample { time_s: t_s, ..*s };
    }
    let k = (t_s - before.t_s) / (s.time_s - before.t_s);
    let lerp = |a: f64, b: f64| a + k * (b - a);
    ImuSample {
        time_s: t_s,
        gyro_z_rad_s: lerp(before.gyro_last_rad_s, s.gyro_z_rad_s),
        accel_fwd_m_s2: lerp(before.accel_last_m_s2[0], s.accel_fwd_m_s2),
        accel_stbd_m_s2: lerp(before.accel_last_m_s2[1], s.accel_stbd_m_s2),
    }
}

/// Square root of the largest eigenvalue of [[a, b], [b, d]].
fn worst_axis_std(a: f64, b: f64, d: f64) -> f64 {
    let mean = 0.5 * (a + d);
    let half = 0.5 * (a - d);
    (mean + (half * half + b * b).sqrt()).max(0.0).sqrt()
}
