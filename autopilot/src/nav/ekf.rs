//! The filter core: an 8-state extended Kalman filter in the local
//! North-East frame, and the maths of one prediction or one measurement.
//!
//! State x = [north_m, east_m, psi_rad, vel_n_m_s, vel_e_m_s,
//! gyro_bias_rad_s, accel_bias_fwd_m_s2, accel_bias_stbd_m_s2].
//!
//! Heading is a plain angle (2-D attitude has one degree of freedom, so the
//! error-state and the direct formulation coincide); it is wrapped after every
//! change and every heading innovation is wrapped to (-pi, pi].
//!
//! Strapdown mechanisation over one IMU interval dt (the values over the
//! interval are the trapezoid of the previous and this sample for point
//! samples, or this sample for interval means, `NavConfig::imu_point_samples`):
//!   w = gyro - b_g, f = accel - b_a (body forward/starboard specific force),
//!   psi_mid = psi + w dt / 2, a = R(psi_mid) f,
//!   p += v dt + a dt^2 / 2, v += a dt, psi += w dt.
//! The boat is assumed level: the accelerometer's horizontal axes carry no
//! gravity (tilt leakage in waves must be covered by the accelerometer noise
//! density, or levelled upstream).

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use super::{GnssSample, ImuSample, NavConfig};
use crate::state::{rotation, wrap_pi};

/// Number of filter states.
pub(crate) const NX: usize = 8;
pub(crate) const N: usize = 0;
pub(crate) const E: usize = 1;
pub(crate) const PSI: usize = 2;
pub(crate) const VN: usize = 3;
pub(crate) const VE: usize = 4;
pub(crate) const BG: usize = 5;
pub(crate) const BAX: usize = 6;
pub(crate) const BAY: usize = 7;

pub(crate) type Vx = SVector<f64, NX>;
pub(crate) type Px = SMatrix<f64, NX, NX>;

/// Heading variance used before the heading is known: a uniform angle.
const UNALIGNED_HEADING_VAR: f64 = std::f64::consts::PI * std::f64::consts::PI;
/// Velocity std assumed at the first fix when the sample has no velocity, m/s.
const INIT_VELOCITY_STD_M_S: f64 = 3.0;
/// An IMU step longer than this many observed IMU periods is a gap (two
/// samples lost in a row), not one step.
pub(crate) const IMU_GAP_PERIODS: f64 = 2.5;
/// Longest IMU step ever integrated, s (2.5 periods of a 5 Hz IMU).
pub(crate) const IMU_STEP_CAP_S: f64 = 0.5;
/// Number of IMU intervals the observed period is the median of.
const IMU_INTERVALS: usize = 9;

/// The last few intervals between samples (the observed IMU period, the
/// observed GNSS fix period).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct IntervalLog {
    intervals_s: Vec<f64>,
}

impl IntervalLog {
    pub(crate) fn push(&mut self, dt_s: f64) {
        if self.intervals_s.len() == IMU_INTERVALS {
            self.intervals_s.remove(0);
        }
        self.intervals_s.push(dt_s);
    }

    /// Median of the kept intervals, s (None before the second sample).
    /// A median, so lost samples (long intervals) and bursts (short ones)
    /// do not move it.
    pub(crate) fn median_s(&self) -> Option<f64> {
        // On the stack: the steering estimate asks every control tick.
        let n = self.intervals_s.len().min(IMU_INTERVALS);
        if n == 0 {
            return None;
        }
        let mut v = [0.0; IMU_INTERVALS];
        v[..n].copy_from_slice(&self.intervals_s[..n]);
        v[..n].sort_by(f64::total_cmp);
        Some(v[n / 2])
    }
}

/// J = [[0, -1], [1, 0]]: d/dpsi R(psi) = J R(psi) (a quarter turn to starboard).
fn quarter_turn(v: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(-v.y, v.x)
}

/// What the innovation gate did with one measurement part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Part {
    /// Not in the sample (or not applicable).
    Absent,
    /// Fused.
    Fused,
    /// Refused by the innovation gate.
    Gated,
}

/// Result of applying one GNSS sample to the core.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Applied {
    Initialised,
    Reinitialised,
    Fused {
        position: Part,
        velocity: Part,
        heading: Part,
    },
}

/// Everything the replay of the event log must restore: the filter, the
/// yaw-rate low-pass, alignment and gate bookkeeping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Core {
    /// Time of validity of `x` and `p`, s (meaningless until `started`).
    pub t_s: f64,
    /// A first sample has set the time.
    pub started: bool,
    /// State vector (layout in the module doc).
    pub x: Vx,
    /// State covariance.
    pub p: Px,
    /// A GNSS fix has set the position.
    pub initialised: bool,
    /// The heading has been set from a dual-antenna heading or a course.
    pub heading_aligned: bool,
    /// Low-passed, bias-corrected gyro rate, rad/s (display, coasting and
    /// the course noise only: never the state's r, whose delay would sit in
    /// the control loop).
    pub r_filt_rad_s: f64,
    /// Newest gyro sample as measured (bias included), rad/s: the state's r
    /// is this minus the current bias estimate.
    #[serde(default)]
    pub gyro_last_rad_s: f64,
    /// Newest accelerometer sample as measured [forward, starboard], m/s^2.
    #[serde(default)]
    pub accel_last_m_s2: [f64; 2],
    /// `gyro_last_rad_s` and `accel_last_m_s2` hold a sample integrated
    /// up to `t_s` (false at the start and after a gap).
    #[serde(default)]
    pub have_last_sample: bool,
    /// Length of the last IMU step, s (sets the rate noise of `r`).
    pub imu_dt_s: f64,
    /// Time of the last GNSS position that passed the gate (or reset), s.
    pub last_gnss_fused_s: Option<f64>,
    /// Consecutive GNSS positions refused by the gate.
    pub gnss_rejects: u32,
    /// The thrust alignment's integrals (single antenna, until aligned).
    #[serde(default)]
    pub align: Alignment,
}

/// One GNSS velocity kept for the thrust alignment, with the IMU integrals
/// at its time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct AlignAnchor {
    time_s: f64,
    velocity_ne_m_s: Vector2<f64>,
    psi_rel_rad: f64,
    force_int_m_s: Vector2<f64>,
}

/// Heading alignment under own thrust (single-antenna GNSS), by velocity
/// matching: a constant current moves the boat but does not accelerate it,
/// so the change of the GNSS velocity over a short straight run,
/// dv = v(t1) - v(t0), is the hull's own acceleration integrated, which the
/// accelerometer measures in the body frame (integrated in a frame that
/// follows the gyro) as f: the heading at t0 is angle(dv) - angle(f). It is
/// accepted only for a speed-up that is mostly forward (under own thrust):
/// drift never aligns (it has no dv), nor does a push from aside or astern
/// (wave, gust, bump) or a deceleration. The error is at most the
/// accelerometer bias times the span over |dv| (a hard speed-up keeps it
/// small), plus the velocity noise over |dv|.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct Alignment {
    /// Gyro-integrated heading since the integrals started, rad.
    psi_rel_rad: f64,
    /// Specific force integrated in the frame rotated by `psi_rel_rad`, m/s.
    force_int_m_s: Vector2<f64>,
    /// GNSS velocities of the last [`NavConfig::align_window_s`], oldest first.
    anchors: Vec<AlignAnchor>,
}

impl Alignment {
    fn clear(&mut self) {
        *self = Self::default();
    }

    fn integrate(&mut self, w_rad_s: f64, f_body_m_s2: Vector2<f64>, dt: f64) {
        let mid = self.psi_rel_rad + 0.5 * w_rad_s * dt;
        self.force_int_m_s += rotation(mid) * f_body_m_s2 * dt;
        self.psi_rel_rad += w_rad_s * dt;
    }

    /// Adds the GNSS velocity at `time_s`; returns (heading now, variance)
    /// when some anchor in the window shows a straight forward speed-up.
    fn observe(
        &mut self,
        time_s: f64,
        v_ne: Vector2<f64>,
        cfg: &NavConfig,
        v_var: f64,
    ) -> Option<(f64, f64)> {
        self.anchors
            .retain(|a| time_s - a.time_s <= cfg.align_window_s);
        let mut best: Option<(f64, f64)> = None;
        for a in &self.anchors {
            let dv = v_ne - a.velocity_ne_m_s;
            let speed_up = dv.norm();
            let span_s = time_s - a.time_s;
            let turn = self.psi_rel_rad - a.psi_rel_rad;
            // Specific force since the anchor, in the anchor's body frame:
            // dv = R(psi_anchor) f (velocity matching; the current adds
            // nothing to dv, the hull's own acceleration is all of it).
            let f = rotation(-a.psi_rel_rad) * (self.force_int_m_s - a.force_int_m_s);
            let forward = f.x > 0.5 * speed_up && f.y.abs() <= ALIGN_MAX_SIDE_RATIO * f.x;
            if speed_up >= cfg.align_min_speed_change_m_s
                && turn.abs() <= cfg.align_max_turn_rad
                && forward
            {
                let psi_anchor = dv.y.atan2(dv.x) - f.y.atan2(f.x);
                // Unknown accelerometer bias b over the span T turns f by
                // up to b T / |dv|; sideslip and velocity noise add theirs.
                let var = cfg.align_sideslip_std_rad.powi(2)
                    + 2.0 * v_var / (speed_up * speed_up)
                    + (cfg.align_accel_bias_m_s2 * span_s / speed_up).powi(2);
                if best.is_none_or(|b| var < b.1) {
                    best = Some((psi_anchor + turn, var));
                }
            }
        }
        self.anchors.push(AlignAnchor {
            time_s,
            velocity_ne_m_s: v_ne,
            psi_rel_rad: self.psi_rel_rad,
            force_int_m_s: self.force_int_m_s,
        });
        best
    }
}

/// Largest sideways-to-forward ratio of the integrated specific force that
/// still counts as a forward speed-up (27 deg off the bow).
const ALIGN_MAX_SIDE_RATIO: f64 = 0.5;

impl Core {
    /// An empty, uninitialised core.
    pub fn new() -> Self {
        Self {
            t_s: 0.0,
            started: false,
            x: Vx::zeros(),
            p: Px::zeros(),
            initialised: false,
            heading_aligned: false,
            r_filt_rad_s: 0.0,
            gyro_last_rad_s: 0.0,
            accel_last_m_s2: [0.0, 0.0],
            have_last_sample: false,
            imu_dt_s: 0.0,
            last_gnss_fused_s: None,
            gnss_rejects: 0,
            align: Alignment::default(),
        }
    }

    fn symmetrise(&mut self) {
        self.p = (self.p + self.p.transpose()) * 0.5;
    }

    fn psi(&self) -> f64 {
        self.x[PSI]
    }

    /// Low-pass the bias-corrected rate over `dt` (exact first-order filter).
    fn filter_rate(&mut self, w_rad_s: f64, dt: f64, cfg: &NavConfig) {
        let alpha = if cfg.yaw_rate_lowpass_s > 0.0 {
            1.0 - (-dt / cfg.yaw_rate_lowpass_s).exp()
        } else {
            1.0
        };
        self.r_filt_rad_s += alpha * (w_rad_s - self.r_filt_rad_s);
    }

    /// Bias-corrected yaw rate of the newest gyro sample, rad/s: the
    /// state's r (unfiltered; the bias is the filter's current estimate).
    pub fn yaw_rate_rad_s(&self) -> f64 {
        self.gyro_last_rad_s - self.x[BG]
    }

    /// One strapdown step over (t_s, imu.time_s] with the sample's values;
    /// a step longer than `max_step_s` is a gap and is coasted
    /// ([`super::Estimator::imu_step_limit_s`]).
    pub fn predict_imu(&mut self, imu: &ImuSample, cfg: &NavConfig, max_step_s: f64) {
        let dt = imu.time_s - self.t_s;
        // The sample over the step: with point samples the trapezoid of the
        // previous and this one (exact for a linearly changing rate and
        // force; the end value alone lags the heading by r dt / 2, 0.03 rad
        // at 0.3 rad/s and 5 Hz), with interval means this one.
        let (gyro, accel) = if cfg.imu_point_samples && self.have_last_sample {
            (
                0.5 * (self.gyro_last_rad_s + imu.gyro_z_rad_s),
                [
                    0.5 * (self.accel_last_m_s2[0] + imu.accel_fwd_m_s2),
                    0.5 * (self.accel_last_m_s2[1] + imu.accel_stbd_m_s2),
                ],
            )
        } else {
            (imu.gyro_z_rad_s, [imu.accel_fwd_m_s2, imu.accel_stbd_m_s2])
        };
        self.gyro_last_rad_s = imu.gyro_z_rad_s;
        self.accel_last_m_s2 = [imu.accel_fwd_m_s2, imu.accel_stbd_m_s2];
        self.have_last_sample = true;
        if !self.initialised || !self.started {
            // Nothing to integrate yet: follow the time and the rate only.
            self.t_s = imu.time_s;
            self.started = true;
            self.r_filt_rad_s = imu.gyro_z_rad_s - self.x[BG];
            return;
        }
        if dt <= 0.0 {
            // The filter was coasted past this sample's time: keep the rate.
            self.filter_rate(imu.gyro_z_rad_s - self.x[BG], 0.0, cfg);
            return;
        }
        if dt > max_step_s {
            // A gap: the sample says nothing about the motion inside it.
            self.align.clear();
            self.coast(imu.time_s, cfg);
            self.r_filt_rad_s = imu.gyro_z_rad_s - self.x[BG];
            return;
        }
        let w = gyro - self.x[BG];
        let f = Vector2::new(accel[0] - self.x[BAX], accel[1] - self.x[BAY]);
        let psi_mid = self.psi() + 0.5 * w * dt;
        let rot = rotation(psi_mid);
        let a = rot * f;
        let dt2 = 0.5 * dt * dt;

        self.x[N] += self.x[VN] * dt + a.x * dt2;
        self.x[E] += self.x[VE] * dt + a.y * dt2;
        self.x[VN] += a.x * dt;
        self.x[VE] += a.y * dt;
        self.x[PSI] = wrap_pi(self.x[PSI] + w * dt);

        // Jacobian F = d x_k+1 / d x_k.
        let mut fm = Px::identity();
        fm[(N, VN)] = dt;
        fm[(E, VE)] = dt;
        fm[(PSI, BG)] = -dt;
        let ja = quarter_turn(a); // d a / d psi
        if self.heading_aligned {
            fm[(N, PSI)] = ja.x * dt2;
            fm[(E, PSI)] = ja.y * dt2;
            fm[(VN, PSI)] = ja.x * dt;
            fm[(VE, PSI)] = ja.y * dt;
            // Through psi_mid: d a / d b_g = -dt/2 J a.
            fm[(VN, BG)] = -ja.x * dt2;
            fm[(VE, BG)] = -ja.y * dt2;
        }
        // d a / d b_a = -R(psi_mid); meaningless while psi is unknown (the
        // correlations would be built with a wrong rotation and survive the
        // alignment), so the biases wait for the heading.
        if self.heading_aligned {
            for (col, k) in [(BAX, 0), (BAY, 1)] {
                fm[(N, col)] = -rot[(0, k)] * dt2;
                fm[(E, col)] = -rot[(1, k)] * dt2;
                fm[(VN, col)] = -rot[(0, k)] * dt;
                fm[(VE, col)] = -rot[(1, k)] * dt;
            }
        }
        self.p = fm * self.p * fm.transpose();

        // Discrete process noise: white acceleration (exact blocks), white
        // rate, bias random walks.
        let qa = cfg.accel_noise_m_s2_sqrt_hz.powi(2);
        self.add_accel_noise(qa, dt);
        if !self.heading_aligned {
            // Unknown heading: the velocity increment has an unknown direction.
            let k = 0.5 * (a.norm() * dt).powi(2);
            self.p[(VN, VN)] += k;
            self.p[(VE, VE)] += k;
        }
        self.p[(PSI, PSI)] += cfg.gyro_noise_rad_s_sqrt_hz.powi(2) * dt;
        self.add_bias_walk(dt, cfg);
        self.symmetrise();

        if !self.heading_aligned {
            self.align.integrate(w, f, dt);
        }
        self.t_s = imu.time_s;
        self.imu_dt_s = dt;
        self.filter_rate(imu.gyro_z_rad_s - self.x[BG], dt, cfg);
    }

    fn add_accel_noise(&mut self, q: f64, dt: f64) {
        let qpp = q * dt.powi(3) / 3.0;
        let qpv = q * dt * dt / 2.0;
        let qvv = q * dt;
        for (pi, vi) in [(N, VN), (E, VE)] {
            self.p[(pi, pi)] += qpp;
            self.p[(pi, vi)] += qpv;
            self.p[(vi, pi)] += qpv;
            self.p[(vi, vi)] += qvv;
        }
    }

    fn add_bias_walk(&mut self, dt: f64, cfg: &NavConfig) {
        self.p[(BG, BG)] += cfg.gyro_bias_walk_rad_s_sqrt_s.powi(2) * dt;
        let qb = cfg.accel_bias_walk_m_s2_sqrt_s.powi(2) * dt;
        self.p[(BAX, BAX)] += qb;
        self.p[(BAY, BAY)] += qb;
    }

    /// Constant velocity and yaw rate to `t_to_s`, without IMU data, with the
    /// coasting noise densities of the config.
    pub fn coast(&mut self, t_to_s: f64, cfg: &NavConfig) {
        let dt = t_to_s - self.t_s;
        if !self.initialised || !self.started {
            self.t_s = t_to_s;
            self.started = true;
            return;
        }
        if dt <= 0.0 {
            return;
        }
        // No IMU: the alignment integrals have a hole, and the last sample
        // is no longer the start of the next step.
        self.align.clear();
        self.have_last_sample = false;
        self.x[N] += self.x[VN] * dt;
        self.x[E] += self.x[VE] * dt;
        self.x[PSI] = wrap_pi(self.x[PSI] + self.r_filt_rad_s * dt);
        let mut fm = Px::identity();
        fm[(N, VN)] = dt;
        fm[(E, VE)] = dt;
        self.p = fm * self.p * fm.transpose();
        self.add_accel_noise(cfg.coast_accel_noise_m_s2_sqrt_hz.powi(2), dt);
        self.p[(PSI, PSI)] += cfg.coast_yaw_rate_noise_rad_s_sqrt_hz.powi(2) * dt;
        self.add_bias_walk(dt, cfg);
        self.symmetrise();
        self.t_s = t_to_s;
    }

    /// Linear Kalman update with a gate on the normalised innovation squared;
    /// Joseph form keeps P symmetric positive semi-definite. Returns false
    /// (and changes nothing) when gated or when S is singular.
    fn update<const M: usize>(
        &mut self,
        y: SVector<f64, M>,
        h: SMatrix<f64, M, NX>,
        r: SMatrix<f64, M, M>,
        gate_sigma: f64,
    ) -> bool {
        let pht = self.p * h.transpose();
        let s = h * pht + r;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        let nis = (y.transpose() * s_inv * y)[(0, 0)];
        if !nis.is_finite() || nis > gate_sigma * gate_sigma {
            return false;
        }
        let k = pht * s_inv;
        self.x += k * y;
        self.x[PSI] = wrap_pi(self.x[PSI]);
        let ikh = Px::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        self.symmetrise();
        true
    }

    /// Sets the heading outright (first alignment): no cross-correlations.
    fn align_heading(&mut self, psi_rad: f64, var: f64) {
        self.x[PSI] = wrap_pi(psi_rad);
        for i in 0..NX {
            self.p[(PSI, i)] = 0.0;
            self.p[(i, PSI)] = 0.0;
        }
        self.p[(PSI, PSI)] = var;
        self.heading_aligned = true;
        self.align.clear();
    }

    /// Feeds the thrust alignment with a sample's velocity; aligns the
    /// heading when it shows a straight forward speed-up ([`Alignment`]).
    /// True when it aligned.
    fn try_thrust_alignment(&mut self, g: &GnssSample, cfg: &NavConfig) -> bool {
        let Some(v) = g.velocity_ne_m_s else {
            return false;
        };
        let found = self
            .align
            .observe(g.time_s, Vector2::from(v), cfg, velocity_var(g, cfg));
        if let Some((psi, var)) = found {
            self.align_heading(psi, var);
            return true;
        }
        false
    }

    /// Antenna offset in North-East, m, at the current heading.
    fn lever_ne(&self, cfg: &NavConfig) -> Vector2<f64> {
        rotation(self.psi()) * Vector2::from(cfg.gnss_antenna_body_m)
    }

    /// Sets position (and velocity if given) from a GNSS sample; keeps
    /// heading and biases. Used at the first fix and after repeated gating.
    fn set_position_from(&mut self, g: &GnssSample, cfg: &NavConfig) {
        let lever = self.lever_ne(cfg);
        let sp2 = position_var(g, cfg)
            + if self.heading_aligned {
                0.0
            } else {
                lever.norm_squared()
            };
        self.x[N] = g.north_m - lever.x;
        self.x[E] = g.east_m - lever.y;
        let (vel, sv2) = match g.velocity_ne_m_s {
            Some(v) => (
                Vector2::from(v) - self.yaw_rate_rad_s() * quarter_turn(lever),
                velocity_var(g, cfg),
            ),
            None => (Vector2::zeros(), INIT_VELOCITY_STD_M_S.powi(2)),
        };
        self.x[VN] = vel.x;
        self.x[VE] = vel.y;
        for i in [N, E, VN, VE] {
            for j in 0..NX {
                self.p[(i, j)] = 0.0;
                self.p[(j, i)] = 0.0;
            }
        }
        self.p[(N, N)] = sp2;
        self.p[(E, E)] = sp2;
        self.p[(VN, VN)] = sv2;
        self.p[(VE, VE)] = sv2;
        self.last_gnss_fused_s = Some(g.time_s);
        self.gnss_rejects = 0;
    }

    /// Heading measurement from the course over ground, when fast enough:
    /// (course, variance). Sideslip and current make course differ from
    /// heading; the variance covers that (see [`NavConfig`]). The course
    /// comes from the same GNSS velocity the velocity update used; that
    /// correlation is ignored (documented approximation; the sideslip term
    /// dominates the variance, so the double use adds little information).
    fn course_measurement(&self, g: &GnssSample, cfg: &NavConfig) -> Option<(f64, f64)> {
        let v = Vector2::from(g.velocity_ne_m_s?);
        let speed = v.norm();
        if speed < cfg.course_min_speed_m_s {
            return None;
        }
        let slip = cfg.course_sideslip_std_rad
            + cfg.course_sideslip_per_yaw_rate_s * self.r_filt_rad_s.abs();
        let var =
            slip * slip + (velocity_var(g, cfg) + cfg.course_current_m_s.powi(2)) / (speed * speed);
        Some((v.y.atan2(v.x), var))
    }

    /// Applies one GNSS sample at the core's current time.
    pub fn apply_gnss(&mut self, g: &GnssSample, cfg: &NavConfig) -> Applied {
        let dual = g.heading_rad;
        let dual_var = cfg.gnss_heading_std_rad.powi(2);
        if !self.initialised {
            self.x = Vx::zeros();
            self.p = Px::zeros();
            self.p[(BG, BG)] = cfg.gyro_bias_init_std_rad_s.powi(2);
            self.p[(BAX, BAX)] = cfg.accel_bias_init_std_m_s2.powi(2);
            self.p[(BAY, BAY)] = cfg.accel_bias_init_std_m_s2.powi(2);
            self.heading_aligned = false;
            self.p[(PSI, PSI)] = UNALIGNED_HEADING_VAR;
            self.align.clear();
            if let Some(h) = dual {
                self.align_heading(h, dual_var);
            } else {
                // The first velocity of a thrust alignment; never the
                // course itself (it may be the drift in a current).
                self.try_thrust_alignment(g, cfg);
            }
            self.initialised = true;
            self.started = true;
            self.t_s = g.time_s;
            self.set_position_from(g, cfg);
            return Applied::Initialised;
        }
        let gate = cfg.innovation_gate_sigma;

        // Heading: dual antenna first (aligns at once when unaligned).
        let mut heading = Part::Absent;
        if let Some(hd) = dual {
            if !self.heading_aligned {
                self.align_heading(hd, dual_var);
                heading = Part::Fused;
            } else {
                heading = self.heading_update(wrap_pi(hd - self.psi()), dual_var, gate);
            }
        }

        // Position of the antenna: p + R(psi) l.
        let lever = self.lever_ne(cfg);
        let zp = Vector2::new(g.north_m, g.east_m);
        let yp = zp - (Vector2::new(self.x[N], self.x[E]) + lever);
        let mut hp = SMatrix::<f64, 2, NX>::zeros();
        hp[(0, N)] = 1.0;
        hp[(1, E)] = 1.0;
        let mut rp = position_var(g, cfg);
        if self.heading_aligned {
            let dl = quarter_turn(lever);
            hp[(0, PSI)] = dl.x;
            hp[(1, PSI)] = dl.y;
        } else {
            rp += lever.norm_squared();
        }
        let position = if self.update(yp, hp, Matrix2::identity() * rp, gate) {
            self.last_gnss_fused_s = Some(g.time_s);
            self.gnss_rejects = 0;
            Part::Fused
        } else {
            self.gnss_rejects += 1;
            if self.gnss_rejects >= cfg.gnss_reject_reset_count {
                self.set_position_from(g, cfg);
                return Applied::Reinitialised;
            }
            Part::Gated
        };

        // Velocity of the antenna: v + r J R(psi) l.
        let mut velocity = Part::Absent;
        if let Some(zv) = g.velocity_ne_m_s {
            let lever = self.lever_ne(cfg);
            let jl = quarter_turn(lever);
            let r = self.yaw_rate_rad_s();
            let yv = Vector2::from(zv) - (Vector2::new(self.x[VN], self.x[VE]) + r * jl);
            let mut hv = SMatrix::<f64, 2, NX>::zeros();
            hv[(0, VN)] = 1.0;
            hv[(1, VE)] = 1.0;
            if self.heading_aligned {
                // d/dpsi (r J R l) = r J J R l = -r R l; d/db_g = -J R l.
                hv[(0, PSI)] = -r * lever.x;
                hv[(1, PSI)] = -r * lever.y;
            }
            hv[(0, BG)] = -jl.x;
            hv[(1, BG)] = -jl.y;
            let rv = Matrix2::identity() * velocity_var(g, cfg);
            velocity = if self.update(yv, hv, rv, gate) {
                Part::Fused
            } else {
                Part::Gated
            };
        }

        // Without a dual-antenna heading: aligned only by a speed-up under
        // own thrust; once aligned, the course over ground is a measurement.
        if dual.is_none() && !self.heading_aligned {
            if self.try_thrust_alignment(g, cfg) {
                heading = Part::Fused;
            }
        } else if let (None, Some((c, var))) = (dual, self.course_measurement(g, cfg)) {
            heading = self.heading_update(wrap_pi(c - self.psi()), var, gate);
        }
        Applied::Fused {
            position,
            velocity,
            heading,
        }
    }

    fn heading_update(&mut self, innovation: f64, var: f64, gate: f64) -> Part {
        let mut h = SMatrix::<f64, 1, NX>::zeros();
        h[(0, PSI)] = 1.0;
        let ok = self.update(
            SVector::<f64, 1>::new(innovation),
            h,
            SMatrix::<f64, 1, 1>::new(var),
            gate,
        );
        if ok { Part::Fused } else { Part::Gated }
    }
}

/// Position variance of a GNSS sample, m^2 (reported accuracy, floored).
fn position_var(g: &GnssSample, cfg: &NavConfig) -> f64 {
    g.horizontal_accuracy_m
        .max(cfg.gnss_position_std_floor_m)
        .powi(2)
}

/// Velocity variance of a GNSS sample, (m/s)^2 (reported accuracy, floored).
fn velocity_var(g: &GnssSample, cfg: &NavConfig) -> f64 {
    g.speed_accuracy_m_s
        .max(cfg.gnss_velocity_std_floor_m_s)
        .powi(2)
}
