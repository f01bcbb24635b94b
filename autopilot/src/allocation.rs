//! Thrust allocation: generalised force [tau_u, tau_r] to the two stern
//! thrusters, with asymmetric forward/reverse limits, and a first-order
//! thruster model that tells the observer what was really applied.
//!
//! Unconstrained allocation (paper sec. 5.3, inverse of eq. 9):
//! F1 = tau_u / 2 + tau_r / B (left, port), F2 = tau_u / 2 - tau_r / B (right).
//!
//! Saturation policy, yaw priority (like ArduPilot Rover's steering
//! priority): write F1 = c + d, F2 = c - d with the common part c = tau_u / 2
//! and the differential d = tau_r / B. Each side must lie in [-rev, fwd].
//! 1. The differential is kept if any c makes it feasible, i.e. if
//!    |d| <= (fwd + rev) / 2; otherwise it is clipped to that bound (the
//!    largest yaw moment the pair can give, [`VesselParams::max_yaw_moment_n_m`]).
//! 2. The common part is then clipped to [-rev + |d|, fwd - |d|]: surge is
//!    shrunk, never the yaw moment.
//! 3. A final per-side clip guards against rounding.
//!
//! A minimum surge share s ([`Allocator::with_surge_share`], parameter
//! ALLOC_SURGE_MIN) bends step 1 when forward surge is asked: the common
//! part min(tau_u / 2, s fwd) is kept feasible first, so the differential is
//! limited to fwd - min(tau_u / 2, s fwd). Without it a boat turning at
//! full yaw moment keeps only fwd - (fwd + rev) / 2 per side (53 N on the
//! default boat, 0.7 m/s) and never catches a reference that runs away from it.
//!
//! Turning is what keeps an under-actuated boat on its path; a lost surge
//! force only slows it down.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::VesselParams;
use nalgebra::Vector3;

/// Relative slack below which a clip does not count as saturation (rounding).
const SAT_EPS: f64 = 1e-9;

/// A non-finite force or time step given to the allocator or thruster model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AllocationError {
    /// An input is NaN or infinite; the caller should command zero thrust.
    #[error("allocation input `{input}` = {value} is not finite")]
    NonFinite {
        /// `tau_u_n`, `tau_r_n_m`, `left_n` or `right_n`.
        input: &'static str,
        /// The rejected value.
        value: f64,
    },
}

/// Per-side thrust limits, N. Infinite limits give "ideal thrusters".
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ThrustLimits {
    /// Largest forward thrust of one side, N, > 0 (may be infinite).
    pub fwd_max_n: f64,
    /// Largest reverse thrust of one side (magnitude), N, >= 0 (may be infinite).
    pub rev_max_n: f64,
}

impl ThrustLimits {
    /// The limits of the vessel model (`thrust_fwd_max_n`, `thrust_rev_max_n`).
    pub fn from_params(model: &VesselParams) -> Self {
        Self {
            fwd_max_n: model.thrust_fwd_max_n,
            rev_max_n: model.thrust_rev_max_n,
        }
    }

    /// No limits (the paper's simulation, sec. 5.1).
    pub fn unlimited() -> Self {
        Self {
            fwd_max_n: f64::INFINITY,
            rev_max_n: f64::INFINITY,
        }
    }

    /// Largest yaw moment the pair can give with spacing `spacing_m`, N m.
    pub fn max_yaw_moment_n_m(&self, spacing_m: f64) -> f64 {
        spacing_m * (self.fwd_max_n + self.rev_max_n) / 2.0
    }
}

/// Result of one allocation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Allocation {
    /// Commanded left (port) thrust F1, N, within the limits.
    pub left_n: f64,
    /// Commanded right (starboard) thrust F2, N, within the limits.
    pub right_n: f64,
    /// Unconstrained left thrust the controller asked for, N.
    pub requested_left_n: f64,
    /// Unconstrained right thrust the controller asked for, N.
    pub requested_right_n: f64,
    /// Generalised force the commanded thrusts give, [N, 0, N m] (eq. 9).
    pub tau_n: Vector3<f64>,
    /// True when any limit changed the request.
    pub saturated: bool,
    /// True when even the yaw moment had to be reduced (step 1 of the policy).
    pub yaw_limited: bool,
}

/// Allocator for one vessel: spacing B and per-side limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Allocator {
    spacing_m: f64,
    limits: ThrustLimits,
    #[serde(default)]
    surge_share: f64,
}

impl Allocator {
    /// Allocator with the vessel's spacing and thrust limits.
    pub fn new(model: &VesselParams) -> Self {
        Self::with_limits(model, ThrustLimits::from_params(model))
    }

    /// Allocator with the vessel's spacing and no thrust limits.
    pub fn ideal(model: &VesselParams) -> Self {
        Self::with_limits(model, ThrustLimits::unlimited())
    }

    /// Allocator with the vessel's spacing and the given limits.
    pub fn with_limits(model: &VesselParams, limits: ThrustLimits) -> Self {
        Self {
            spacing_m: model.thruster_spacing_m,
            limits,
            surge_share: 0.0,
        }
    }

    /// Keeps at least `share` (in [0, 0.9], clamped; NaN is 0) of the forward
    /// limit per side for surge when forward surge is asked (module docs).
    pub fn with_surge_share(mut self, share: f64) -> Self {
        self.surge_share = if share.is_nan() {
            0.0
        } else {
            share.clamp(0.0, 0.9)
        };
        self
    }

    /// The limits in use.
    pub fn limits(&self) -> ThrustLimits {
        self.limits
    }

    /// Maps [tau_u (N), tau_r (N m)] to per-side thrusts with the yaw-priority
    /// policy of the module docs. Non-finite input is an error (command zero).
    pub fn allocate(&self, tau_u_n: f64, tau_r_n_m: f64) -> Result<Allocation, AllocationError> {
        if !tau_u_n.is_finite() {
            return Err(AllocationError::NonFinite {
                input: "tau_u_n",
                value: tau_u_n,
            });
        }
        if !tau_r_n_m.is_finite() {
            return Err(AllocationError::NonFinite {
                input: "tau_r_n_m",
                value: tau_r_n_m,
            });
        }
        let b = self.spacing_m;
        let (fwd, rev) = (self.limits.fwd_max_n, self.limits.rev_max_n);
        let c_req = tau_u_n / 2.0;
        let d_req = tau_r_n_m / b;
        // Step 1: yaw moment (differential) first.
        let mut d_max = (fwd + rev) / 2.0;
        if c_req > 0.0 && self.surge_share > 0.0 && fwd.is_finite() {
            let c_min = c_req.min(self.surge_share * fwd);
            d_max = d_max.min(fwd - c_min).max(0.0);
        }
        let d = d_req.clamp(-d_max, d_max);
        // Step 2: surge (common part) in what is left.
        let (lo, hi) = (-rev + d.abs(), fwd - d.abs());
        let c = if lo <= hi {
            c_req.clamp(lo, hi)
        } else {
            (lo + hi) / 2.0
        };
        // Step 3: rounding guard.
        let left = (c + d).clamp(-rev, fwd);
        let right = (c - d).clamp(-rev, fwd);
        let (req_l, req_r) = (c_req + d_req, c_req - d_req);
        let tol = |x: f64| SAT_EPS * (1.0 + x.abs());
        let saturated = (left - req_l).abs() > tol(req_l) || (right - req_r).abs() > tol(req_r);
        let yaw_limited = (d - d_req).abs() > tol(d_req);
        Ok(Allocation {
            left_n: left,
            right_n: right,
            requested_left_n: req_l,
            requested_right_n: req_r,
            tau_n: Vector3::new(left + right, 0.0, b * (left - right) / 2.0),
            saturated,
            yaw_limited,
        })
    }
}

/// Command per side that leads the first-order thruster model: the
/// allocated thrust `target_n` plus `k` times the step that would bring the
/// modelled thrust from `applied_n` (its value now) to the target in one
/// period `dt_s` of a command held: c = F* + k (F* - F) e / (1 - e),
/// e = exp(-dt / T). k = 1 inverts the model (deadbeat), k = 0 sends the
/// target; in between the thrust reaches the target as a lag of roughly
/// (1 - k) T. Clamped to [-`rev_max_n`, `fwd_max_n`]. T = 0, a bad dt or a
/// non-finite input leave the target unchanged.
pub fn lag_lead(
    target_n: (f64, f64),
    applied_n: (f64, f64),
    time_constant_s: f64,
    dt_s: f64,
    k: f64,
    (rev_max_n, fwd_max_n): (f64, f64),
) -> (f64, f64) {
    if !(k > 0.0 && time_constant_s > 0.0 && dt_s > 0.0 && dt_s.is_finite()) {
        return target_n;
    }
    let x = dt_s / time_constant_s;
    // e / (1 - e) = 1 / (e^x - 1).
    let gain = k / x.exp_m1();
    let lead = |t: f64, f: f64| {
        let c = t + gain * (t - f);
        if c.is_finite() {
            c.clamp(-rev_max_n, fwd_max_n)
        } else {
            t
        }
    };
    (lead(target_n.0, applied_n.0), lead(target_n.1, applied_n.1))
}

/// Thrust per side (left, right), N, over one interval of [`ThrusterLag`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LagInterval {
    /// Mean over the interval, N.
    pub mean_n: (f64, f64),
    /// Value at the start of the interval, N.
    pub start_n: (f64, f64),
    /// Value at the end of the interval, N.
    pub end_n: (f64, f64),
}

/// First-order thruster lag, T F_dot = F_cmd - F per side, discretised
/// exactly for a command held over each interval (zero-order hold):
/// F_k = e^{-dt/T} F_{k-1} + (1 - e^{-dt/T}) F_cmd, and the mean over the
/// interval is F_cmd + (F_{k-1} - F_cmd) (T / dt) (1 - e^{-dt/T}).
///
/// It is the controller's model of the thrusters: its mean output is what the
/// observer must be fed as "thrust actually applied" (docs/paper-notes.md, applied thrust: feeding the
/// command with lagging thrusters diverges). T = 0 gives ideal thrusters
/// (applied = commanded).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ThrusterLag {
    time_constant_s: f64,
    applied_n: (f64, f64),
}

impl ThrusterLag {
    /// Lag with the vessel's `thruster_tau_s`, thrusters at rest.
    pub fn new(model: &VesselParams) -> Self {
        Self::with_time_constant(model.thruster_tau_s)
    }

    /// Ideal thrusters: zero lag.
    pub fn ideal() -> Self {
        Self::with_time_constant(0.0)
    }

    /// Lag with time constant `time_constant_s` (s, >= 0; negative or NaN is
    /// taken as 0 = ideal), thrusters at rest.
    pub fn with_time_constant(time_constant_s: f64) -> Self {
        let t = if time_constant_s.is_finite() && time_constant_s > 0.0 {
            time_constant_s
        } else {
            0.0
        };
        Self {
            time_constant_s: t,
            applied_n: (0.0, 0.0),
        }
    }

    /// Time constant in use, s (0 = ideal).
    pub fn time_constant_s(&self) -> f64 {
        self.time_constant_s
    }

    /// Thrust (left, right) the model believes is produced now, N.
    pub fn applied(&self) -> (f64, f64) {
        self.applied_n
    }

    /// Sets the thrust (left, right) the model believes is produced now, N
    /// (restoring a snapshot; the linearisation of [`crate::control::stability`]).
    pub fn set_applied(&mut self, applied_n: (f64, f64)) {
        self.applied_n = applied_n;
    }

    /// Thrusters back to rest.
    pub fn reset(&mut self) {
        self.applied_n = (0.0, 0.0);
    }

    /// Advances over an interval of `dt_s` seconds during which `held_command_n`
    /// (left, right, N) was held; returns the mean thrust per side over that
    /// interval. A non-finite command or dt <= 0 leaves the state unchanged and
    /// returns the current thrust.
    pub fn advance(&mut self, held_command_n: (f64, f64), dt_s: f64) -> (f64, f64) {
        self.advance_interval(held_command_n, dt_s).mean_n
    }

    /// As [`advance`](Self::advance), also giving the thrust at the start and
    /// the end of the interval (what the observer's end-corrected quadrature
    /// uses, [`crate::observer::AppliedThrust::from_lag`]).
    pub fn advance_interval(&mut self, held_command_n: (f64, f64), dt_s: f64) -> LagInterval {
        let (cl, cr) = held_command_n;
        let start = self.applied_n;
        if !(cl.is_finite() && cr.is_finite() && dt_s.is_finite() && dt_s > 0.0) {
            return LagInterval {
                mean_n: start,
                start_n: start,
                end_n: start,
            };
        }
        let (l0, r0) = start;
        if self.time_constant_s == 0.0 {
            self.applied_n = (cl, cr);
            return LagInterval {
                mean_n: (cl, cr),
                start_n: (cl, cr),
                end_n: (cl, cr),
            };
        }
        let x = dt_s / self.time_constant_s;
        let e = (-x).exp();
        // (1 - e^-x) / x, stable for small x.
        let g = if x < 1e-6 {
            1.0 - x / 2.0
        } else {
            -(-x).exp_m1() / x
        };
        self.applied_n = (cl + (l0 - cl) * e, cr + (r0 - cr) * e);
        LagInterval {
            mean_n: (cl + (l0 - cl) * g, cr + (r0 - cr) * g),
            start_n: start,
            end_n: self.applied_n,
        }
    }

    /// Sets the time constant, s (negative or NaN is taken as 0 = ideal);
    /// the thrust state is kept.
    pub fn set_time_constant(&mut self, time_constant_s: f64) {
        self.time_constant_s = Self::with_time_constant(time_constant_s).time_constant_s;
    }

    /// The interval `dt_s` long whose ends the board measured, `start_n` and
    /// `end_n` (left, right, N): the mean is that of the first-order
    /// response with this time constant through both ends (its target,
    /// (end - e start) / (1 - e) with e = exp(-dt / T), takes up the real
    /// thrust scale and deadband), and the model's state becomes `end_n`.
    /// Non-finite input falls back to [`advance_interval`](Self::advance_interval).
    pub fn advance_measured(
        &mut self,
        held_command_n: (f64, f64),
        dt_s: f64,
        start_n: (f64, f64),
        end_n: (f64, f64),
    ) -> LagInterval {
        let finite = [start_n.0, start_n.1, end_n.0, end_n.1]
            .iter()
            .all(|x| x.is_finite());
        if !(finite && dt_s.is_finite() && dt_s > 0.0) {
            return self.advance_interval(held_command_n, dt_s);
        }
        self.applied_n = end_n;
        // Through both ends, E = c + (S - c) e fixes the target c, and the
        // mean c + (S - c) g (g = (1 - e) / x, as in `advance_interval`)
        // is E + (S - E) h with h = (g - e) / (1 - e): 0 for ideal thrusters
        // (x = inf), 1/2 (the trapezoid) as x -> 0.
        let x = dt_s / self.time_constant_s;
        let h = if x < 1e-3 {
            0.5
        } else {
            let e = (-x).exp();
            (-(-x).exp_m1() / x - e) / (1.0 - e)
        };
        let mean = |s: f64, e_n: f64| e_n + (s - e_n) * h;
        LagInterval {
            mean_n: (mean(start_n.0, end_n.0), mean(start_n.1, end_n.1)),
            start_n,
            end_n,
        }
    }
}

/// Online estimate of the thrusters' first-order time constant from the
/// thrust the board measures (ACTUATOR_OUTPUT_STATUS, from the ESCs' speed),
/// so the lead ([`lag_lead`]) and the observer's applied thrust follow the
/// thrusters the boat really has, not the nominal `thruster_tau_s`.
///
/// Over a period Ts with the command c held, a first-order thruster with
/// scale s and deadband offset gives F_end = a F_start + b c + d sgn(c),
/// a = exp(-Ts / T), b = (1 - a) s. Per side, (a, b, d) is fitted by
/// exponentially weighted least squares (memory `window_s`) with a prior at
/// the nominal model worth [`LagEstimator::PRIOR_SAMPLES`] samples of 10 N;
/// T = -Ts / ln a, the mean of both sides, within [0, [`LAG_EST_MAX_S`]]. A
/// steady command adds information only along a F + b c = F, which every
/// (a, b) of the same scale meets, so holding still does not bias it; it
/// moves where the thrust is changing. Intervals whose ends the board
/// reports as exactly 0 (neutral, kill switch) are skipped.
#[derive(Clone, Debug, PartialEq)]
pub struct LagEstimator {
    dt_s: f64,
    /// exp(-Ts / window): the weight one period leaves on the past.
    forget: f64,
    /// The prior's information and information-weighted value.
    prior_info: nalgebra::Matrix3<f64>,
    prior_rhs: nalgebra::Vector3<f64>,
    info: [nalgebra::Matrix3<f64>; 2],
    rhs: [nalgebra::Vector3<f64>; 2],
    time_constant_s: f64,
}

/// Share of the period an interval may differ by and still be fitted
/// (real-time ticks jitter by up to a quarter period; a lost tick is
/// another model).
pub const LAG_EST_PERIOD_TOLERANCE: f64 = 0.25;

/// Largest time constant the estimate may take, s.
pub const LAG_EST_MAX_S: f64 = 2.0;

impl LagEstimator {
    /// Weight of the prior, in samples of 10 N excitation.
    pub const PRIOR_SAMPLES: f64 = 10.0;

    /// Starts at `nominal_s` for a loop period `dt_s`, memory `window_s`.
    pub fn new(nominal_s: f64, dt_s: f64, window_s: f64) -> Self {
        let nominal_s = nominal_s.clamp(0.0, LAG_EST_MAX_S);
        let a = if nominal_s > 0.0 {
            (-dt_s / nominal_s).exp()
        } else {
            0.0
        };
        let prior = nalgebra::Vector3::new(a, 1.0 - a, 0.0);
        // PRIOR_SAMPLES samples of 10 N on F_start and c, of 1 on sgn(c).
        let prior_info = Self::PRIOR_SAMPLES
            * nalgebra::Matrix3::from_diagonal(&Vector3::new(100.0, 100.0, 1.0));
        let prior_rhs = prior_info * prior;
        Self {
            dt_s,
            forget: (-dt_s / window_s).exp(),
            prior_info,
            prior_rhs,
            info: [prior_info; 2],
            rhs: [prior_rhs; 2],
            time_constant_s: nominal_s,
        }
    }

    /// The estimate, s.
    pub fn time_constant_s(&self) -> f64 {
        self.time_constant_s
    }

    /// One measured interval: `start_n` and `end_n` the board's thrust at
    /// its ends, `held_command_n` what was commanded, `dt_s` its length (an
    /// interval more than [`LAG_EST_PERIOD_TOLERANCE`] of the estimator's
    /// period off is skipped).
    pub fn update(
        &mut self,
        start_n: (f64, f64),
        held_command_n: (f64, f64),
        end_n: (f64, f64),
        dt_s: f64,
    ) {
        let fits = (dt_s - self.dt_s).abs() <= LAG_EST_PERIOD_TOLERANCE * self.dt_s;
        if !fits {
            return;
        }
        let sides = [
            (start_n.0, held_command_n.0, end_n.0),
            (start_n.1, held_command_n.1, end_n.1),
        ];
        let (mut sum, mut n) = (0.0, 0.0);
        for (i, (f0, c, f1)) in sides.into_iter().enumerate() {
            if f0.is_finite() && c.is_finite() && f1.is_finite() && !(f0 == 0.0 && f1 == 0.0) {
                let x = nalgebra::Vector3::new(f0, c, c.signum());
                // The prior decays with the data toward a floor of itself, so
                // a long quiet stretch cannot leave the fit singular.
                let k = self.forget;
                self.info[i] = k * self.info[i] + x * x.transpose() + (1.0 - k) * self.prior_info;
                self.rhs[i] = k * self.rhs[i] + x * f1 + (1.0 - k) * self.prior_rhs;
            }
            let a = self.info[i].cholesky().map(|ch| ch.solve(&self.rhs[i]).x);
            if let Some(a) = a.filter(|a| a.is_finite()) {
                sum += if a <= 0.0 {
                    0.0
                } else if a >= 1.0 {
                    LAG_EST_MAX_S
                } else {
                    (-self.dt_s / a.ln()).min(LAG_EST_MAX_S)
                };
                n += 1.0;
            }
        }
        if n > 0.0 {
            self.time_constant_s = sum / n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_lag_lead_brings_the_modelled_thrust_to_the_target_in_one_period() {
        // k = 1 inverts the first-order model: after one held period the
        // model's thrust is the target, at 50 Hz (dt / T = 0.2) and at 5 Hz
        // (dt / T = 2), while the plain command gets only 1 - e^{-dt/T} of the way.
        for dt in [0.02, 0.2] {
            let mut lag = ThrusterLag::with_time_constant(0.1);
            lag.set_applied((10.0, -5.0));
            let target = (40.0, 20.0);
            let c = lag_lead(target, lag.applied(), 0.1, dt, 1.0, (1e9, 1e9));
            let end = lag.advance_interval(c, dt).end_n;
            assert!(
                (end.0 - 40.0).abs() < 1e-9 && (end.1 - 20.0).abs() < 1e-9,
                "{dt}: {end:?}"
            );
            let mut plain = ThrusterLag::with_time_constant(0.1);
            plain.set_applied((10.0, -5.0));
            let end = plain.advance_interval(target, dt).end_n;
            assert!(
                (end.0 - 40.0).abs() > 1.0,
                "{dt}: the plain command {end:?}"
            );
        }
    }

    #[test]
    fn lag_lead_is_clamped_and_off_at_zero_share_ideal_thrusters_or_bad_input() {
        let limits = (60.0, 120.0);
        // A large step at 50 Hz asks ~5x the step: clamped to the limits.
        let c = lag_lead((100.0, -50.0), (0.0, 0.0), 0.1, 0.02, 1.0, limits);
        assert_eq!(c, (120.0, -60.0));
        // Half the share leads by about half as much.
        let half = lag_lead((20.0, 0.0), (10.0, 0.0), 0.1, 0.02, 0.5, limits).0;
        let full = lag_lead((20.0, 0.0), (10.0, 0.0), 0.1, 0.02, 1.0, limits).0;
        assert!(
            (half - 20.0 - 0.5 * (full - 20.0)).abs() < 1e-9,
            "{half} {full}"
        );
        for (t, dt, k) in [
            (0.1, 0.02, 0.0),
            (0.0, 0.02, 1.0),
            (0.1, 0.0, 1.0),
            (0.1, f64::NAN, 1.0),
        ] {
            assert_eq!(
                lag_lead((20.0, 5.0), (0.0, 0.0), t, dt, k, limits),
                (20.0, 5.0)
            );
        }
        assert_eq!(
            lag_lead((20.0, 5.0), (f64::NAN, 0.0), 0.1, 0.02, 1.0, limits).0,
            20.0,
            "a non-finite model state sends the target"
        );
    }

    fn boat() -> VesselParams {
        VesselParams::default()
    }

    /// A thruster as the simulator's: first-order lag `t` toward
    /// scale * (|c| - deadband) with the sign of c.
    fn real_thruster(f: f64, c: f64, t: f64, dt: f64, scale: f64) -> f64 {
        let target = if c.abs() <= 3.0 {
            0.0
        } else {
            scale * c.signum() * (c.abs() - 3.0)
        };
        target + (f - target) * (-dt / t).exp()
    }

    #[test]
    fn lag_estimate_finds_the_real_time_constant_from_measured_thrust() {
        // Nominal 0.1 s; the real thrusters 0.05 s or 0.35 s, 8 % weak and
        // with a 3 N deadband, commands that change every 2 s with noise on
        // the measurement. After 30 s the estimate is within 10 % at 5 and
        // 50 Hz (the lead's gain then matches the real lag).
        use rand::{Rng, SeedableRng};
        for (t_real, hz) in [(0.05, 50.0), (0.35, 50.0), (0.05, 5.0), (0.35, 5.0)] {
            let dt = 1.0 / hz;
            let mut est = LagEstimator::new(0.1, dt, 20.0);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let (mut f, mut c) = ((0.0, 0.0), (0.0, 0.0));
            for k in 0..(30.0 * hz) as usize {
                if k % (2.0 * hz) as usize == 0 {
                    c = (
                        rng.random_range(-60.0..110.0),
                        rng.random_range(-60.0..110.0),
                    );
                }
                let next = (
                    real_thruster(f.0, c.0, t_real, dt, 0.92),
                    real_thruster(f.1, c.1, t_real, dt, 1.0),
                );
                let noisy = |x: f64, r: &mut rand_chacha::ChaCha8Rng| x + r.random_range(-0.3..0.3);
                let (m0, m1) = (
                    (noisy(f.0, &mut rng), noisy(f.1, &mut rng)),
                    (noisy(next.0, &mut rng), noisy(next.1, &mut rng)),
                );
                est.update(m0, c, m1, dt);
                f = next;
            }
            let e = est.time_constant_s();
            assert!(
                (e / t_real - 1.0).abs() < 0.1,
                "real {t_real} s at {hz} Hz: estimate {e} s"
            );
        }
    }

    #[test]
    fn lag_estimate_learns_from_real_time_ticks_that_jitter() {
        // A real-time loop ticks 0.75-1.25 periods apart (sensor-triggered):
        // those intervals are fitted, and a 0.3 s thruster is found within
        // 10 % at 50 Hz; a lost tick (two periods) is skipped.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut est = LagEstimator::new(0.1, 0.02, 20.0);
        let (mut f, mut c) = (0.0, 0.0);
        for k in 0..1500 {
            if k % 100 == 0 {
                c = rng.random_range(-60.0..110.0);
            }
            let dt = 0.02 * rng.random_range(0.8..1.2);
            let next = real_thruster(f, c, 0.3, dt, 1.0);
            est.update((f, f), (c, c), (next, next), dt);
            f = next;
        }
        let e = est.time_constant_s();
        assert!((e / 0.3 - 1.0).abs() < 0.1, "estimate {e} s of 0.3 s");
        est.update((0.0, 0.0), (100.0, 100.0), (99.0, 99.0), 0.04);
        assert_eq!(est.time_constant_s(), e, "a lost tick is not fitted");
    }

    #[test]
    fn lag_estimate_holds_the_nominal_without_excitation_or_on_neutral() {
        // A steady command (thrust settled) and a stopped board (both ends
        // reported 0 while a command is held: kill switch) leave the nominal.
        let mut est = LagEstimator::new(0.1, 0.02, 20.0);
        for _ in 0..5000 {
            est.update((40.0, 40.0), (40.0, 40.0), (40.0, 40.0), 0.02);
            est.update((0.0, 0.0), (80.0, 80.0), (0.0, 0.0), 0.02);
        }
        assert!(
            (est.time_constant_s() - 0.1).abs() < 1e-3,
            "{}",
            est.time_constant_s()
        );
        // An interval of another length is not this estimator's.
        est.update((0.0, 0.0), (100.0, 100.0), (99.0, 99.0), 0.2);
        assert!((est.time_constant_s() - 0.1).abs() < 1e-3);
    }

    #[test]
    fn measured_interval_mean_is_the_first_order_mean_through_both_ends() {
        // Ends of a real first-order response (T = 0.3 s, 5 Hz, weaker
        // thruster): the mean from the two measured ends with the right T is
        // the exact mean of that response, whatever the command was.
        let (t, dt, f0, target): (f64, f64, f64, f64) = (0.3, 0.2, 10.0, 55.0);
        let e = (-dt / t).exp();
        let f1 = target + (f0 - target) * e;
        let exact = target + (f0 - target) * (t / dt) * (1.0 - e);
        let mut lag = ThrusterLag::with_time_constant(t);
        let i = lag.advance_measured((80.0, 80.0), dt, (f0, f0), (f1, f1));
        assert!((i.mean_n.0 - exact).abs() < 1e-9, "{} {exact}", i.mean_n.0);
        assert_eq!(lag.applied(), (f1, f1));
        // Ideal thrusters: the end all through; a bad sample falls back to the model.
        let mut ideal = ThrusterLag::ideal();
        assert_eq!(
            ideal
                .advance_measured((5.0, 5.0), dt, (0.0, 0.0), (4.0, 4.0))
                .mean_n,
            (4.0, 4.0)
        );
        let i = lag.advance_measured((80.0, 80.0), dt, (f64::NAN, 0.0), (f1, f1));
        assert!(i.mean_n.0.is_finite());
    }

    #[test]
    fn surge_share_keeps_forward_thrust_at_full_yaw() {
        let m = boat();
        let plain = Allocator::new(&m).allocate(200.0, 500.0).unwrap();
        let shared = Allocator::new(&m)
            .with_surge_share(0.4)
            .allocate(200.0, 500.0)
            .unwrap();
        // Yaw priority alone: (119.7 - 93.2) per side = 53 N of surge.
        assert!((plain.tau_n.x - 53.0).abs() < 0.1, "{plain:?}");
        // With 40 %: 2 x 0.4 x 119.7 = 95.8 N, yaw moment reduced to fit.
        assert!((shared.tau_n.x - 95.76).abs() < 0.01, "{shared:?}");
        assert!(shared.yaw_limited && shared.tau_n.z > 0.0);
        // Reverse surge and small requests are not affected.
        let back = Allocator::new(&m).with_surge_share(0.4);
        assert_eq!(
            back.allocate(-50.0, 500.0).unwrap(),
            Allocator::new(&m).allocate(-50.0, 500.0).unwrap()
        );
        let small = back.allocate(20.0, 10.0).unwrap();
        assert!(!small.saturated);
    }

    #[test]
    fn unsaturated_allocation_inverts_eq_9() {
        let m = boat();
        let a = Allocator::new(&m).allocate(60.0, 10.0).unwrap();
        assert!(!a.saturated && !a.yaw_limited);
        let tau = m.thrust_to_tau(a.left_n, a.right_n);
        assert!(
            (tau.x - 60.0).abs() < 1e-12 && (tau.z - 10.0).abs() < 1e-12,
            "{tau}"
        );
        assert_eq!(tau, a.tau_n);
        // Positive tau_r (turn to starboard) pushes harder on the port side.
        assert!(a.left_n > a.right_n);
    }

    #[test]
    fn saturation_keeps_yaw_moment_and_shrinks_surge() {
        let m = boat();
        // 230 N surge plus 30 N m yaw: left would need 115 + 38 = 153 N > 119.7 N.
        let a = Allocator::new(&m).allocate(230.0, 30.0).unwrap();
        assert!(a.saturated && !a.yaw_limited);
        assert!(
            (a.tau_n.z - 30.0).abs() < 1e-9,
            "yaw moment kept: {}",
            a.tau_n.z
        );
        // Surge shrinks to what is left: 2 (fwd - |d|) = 2 (119.7 - 30/0.79).
        let expect_u = 2.0 * (119.7 - 30.0 / 0.79);
        assert!(
            (a.tau_n.x - expect_u).abs() < 1e-9,
            "{} vs {expect_u}",
            a.tau_n.x
        );
        assert!(a.left_n <= 119.7 + 1e-12 && a.right_n >= -66.7 - 1e-12);
    }

    #[test]
    fn infeasible_yaw_is_clipped_to_the_largest_moment() {
        let m = boat();
        let a = Allocator::new(&m).allocate(100.0, -500.0).unwrap();
        assert!(a.saturated && a.yaw_limited);
        assert!(
            (a.tau_n.z + m.max_yaw_moment_n_m()).abs() < 1e-9,
            "{}",
            a.tau_n.z
        );
        // All authority went to yaw: right full forward, left full reverse.
        assert!((a.right_n - 119.7).abs() < 1e-9 && (a.left_n + 66.7).abs() < 1e-9);
    }

    #[test]
    fn reverse_limit_is_asymmetric() {
        let m = boat();
        let a = Allocator::new(&m).allocate(-1000.0, 0.0).unwrap();
        assert!((a.left_n + 66.7).abs() < 1e-12 && (a.right_n + 66.7).abs() < 1e-12);
        let b = Allocator::new(&m).allocate(1000.0, 0.0).unwrap();
        assert!((b.left_n - 119.7).abs() < 1e-12);
    }

    #[test]
    fn ideal_allocator_never_saturates() {
        let m = boat();
        let a = Allocator::ideal(&m).allocate(1e4, -3e3).unwrap();
        assert!(!a.saturated);
        assert!((a.tau_n.x - 1e4).abs() < 1e-6 && (a.tau_n.z + 3e3).abs() < 1e-6);
    }

    #[test]
    fn no_reverse_thrust_boat_still_turns() {
        let m = VesselParams {
            thrust_rev_max_n: 0.0,
            ..boat()
        };
        let a = Allocator::new(&m).allocate(0.0, 20.0).unwrap();
        // c must be >= |d| so the right side stays >= 0: surge is added, not lost.
        assert!(a.right_n >= 0.0 && (a.tau_n.z - 20.0).abs() < 1e-9);
    }

    #[test]
    fn nan_force_is_an_error_naming_it() {
        let e = Allocator::new(&boat()).allocate(1.0, f64::NAN).unwrap_err();
        assert!(matches!(
            e,
            AllocationError::NonFinite {
                input: "tau_r_n_m",
                ..
            }
        ));
    }

    #[test]
    fn lag_mean_matches_analytic_integral() {
        // Step from 0 to 100 N with T = 0.1 s over dt = 0.05 s:
        // mean = 100 (1 - (T/dt)(1 - e^{-dt/T})).
        let mut lag = ThrusterLag::with_time_constant(0.1);
        let mean = lag.advance((100.0, -50.0), 0.05);
        let g = (0.1 / 0.05) * (1.0 - (-0.5f64).exp());
        assert!((mean.0 - 100.0 * (1.0 - g)).abs() < 1e-12);
        assert!((mean.1 + 50.0 * (1.0 - g)).abs() < 1e-12);
        assert!((lag.applied().0 - 100.0 * (1.0 - (-0.5f64).exp())).abs() < 1e-12);
    }

    #[test]
    fn lag_is_stable_for_any_step() {
        let mut lag = ThrusterLag::with_time_constant(0.1);
        let m = lag.advance((50.0, 50.0), 100.0);
        assert!((m.0 - 50.0).abs() < 0.1 && (lag.applied().0 - 50.0).abs() < 1e-9);
    }

    #[test]
    fn ideal_lag_passes_command_through() {
        let mut lag = ThrusterLag::ideal();
        assert_eq!(lag.advance((3.0, 4.0), 0.02), (3.0, 4.0));
        assert_eq!(lag.advance((f64::NAN, 4.0), 0.02), (3.0, 4.0));
    }
}
