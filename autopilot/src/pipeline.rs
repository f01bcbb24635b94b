//! One control tick, in the cascade's order: state (estimator or exact) ->
//! disturbance observer -> controller -> allocation.
//!
//! The same [`Pipeline`] runs in `usv sim` (lockstep batch), in `usv sitl`
//! and on the boat (`usv run`): it never reads a clock, every call carries
//! the time. What the thrusters were asked in one tick is held until the next
//! (zero-order hold), and the observer is fed the thrust the thruster model
//! says was really produced over that interval (docs/paper-notes.md, applied thrust: feeding the
//! command instead makes the estimator diverge when the thrusters lag).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::VesselState;
use crate::allocation::{Allocator, LagEstimator, ThrusterLag, lag_lead};
use crate::control::ida_pbc::IdaPbcController;
use crate::control::los_pid::LosPidController;
use crate::control::{ControlError, ControlInput, ControlOutput, Controller, ControllerKind};
use crate::guidance::RefSample;
use crate::model::{ModelError, VesselParams};
use crate::nav::{
    Estimator, GnssSample, ImuSample, InitStage, NavConfig, NavError, NavEstimate, NavHealth,
};

/// Longest heading alignment run (NAV_ALIGN_THR), s: about 5 m at the
/// default thrust, so a boat that cannot align does not run far blind.
pub const ALIGN_RUN_MAX_S: f64 = 5.0;
use crate::observer::{AppliedThrust, DisturbanceObserver, ObserverError};
use crate::params::{ParamError, Params};

/// Largest measured thrust taken from the board, as a share of the model's
/// larger thrust limit: beyond it the reading is a fault, and leading the
/// command from it would drive the thrusters to their limits.
pub const THRUST_FEEDBACK_MAX_SHARE: f64 = 1.5;

/// Everything a [`Pipeline`] is built from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// The controller's nominal vessel model.
    pub model: VesselParams,
    /// Controller choice, gains, observer, loop rate: the same parameter set
    /// a ground station or the REST API reads and writes.
    pub params: Params,
    /// No thrust limits and no lag in the controller's thruster model (the
    /// paper's ideal case).
    pub ideal_thrusters: bool,
    /// State estimator configuration.
    pub nav: NavConfig,
}

impl PipelineConfig {
    /// Validates model and parameters with the one validation used by
    /// start-up, MAVLink PARAM_SET and the REST API ([`Params::validate`]:
    /// ranges, Kd1 = Kd2, velocity-loop poles at the loop rate), then the
    /// estimator configuration.
    pub fn validate(&self) -> Result<(), PipelineError> {
        self.params.validate(&self.model)?;
        self.nav.validate()?;
        Ok(())
    }

    /// Control period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.params.loop_rate_hz
    }
}

/// Why a pipeline could not be built; names the part that is wrong.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PipelineError {
    /// The nominal model is invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A parameter is out of range or unstable at the loop rate.
    #[error(transparent)]
    Params(#[from] ParamError),
    /// A controller gain is invalid.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// The observer gain is invalid.
    #[error(transparent)]
    Observer(#[from] ObserverError),
    /// The estimator configuration is invalid.
    #[error(transparent)]
    Nav(#[from] NavError),
}

/// What one tick decided.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TickOutput {
    /// Thrust command of the left (port) thruster F1, N.
    pub left_n: f64,
    /// Thrust command of the right (starboard) thruster F2, N.
    pub right_n: f64,
    /// The state the controller used (None: no usable estimate, motors neutral).
    pub state: Option<VesselState>,
    /// The controller's output (zero when neutral).
    pub control: ControlOutput,
    /// Disturbance estimate tauhat [N, N, N m] (zero when the observer is off).
    pub disturbance_n: Vector3<f64>,
    /// Mean thrust [F1, F2] the thruster model says was produced over the last interval, N.
    pub applied_n: (f64, f64),
    /// The allocator had to limit the request.
    pub saturated: bool,
    /// Motors are neutral this tick (no reference, no estimate, or bad input).
    pub neutral: bool,
    /// A heading alignment run this tick (single antenna, NAV_ALIGN_THR):
    /// straight ahead at fixed thrust, no state yet.
    pub aligning: bool,
}

/// Where the tick takes the vessel state from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StateSource {
    /// The state estimator fed by [`Pipeline::on_imu`] and [`Pipeline::on_gnss`].
    Estimator,
    /// An exact state (simulation studies that isolate the control maths).
    Exact(VesselState),
}

/// The estimator -> observer -> controller -> allocation cascade.
pub struct Pipeline {
    config: PipelineConfig,
    nav: Estimator,
    observer: Option<DisturbanceObserver>,
    controller: Box<dyn Controller>,
    allocator: Allocator,
    lag: ThrusterLag,
    held_command_n: (f64, f64),
    /// Time spent in the heading alignment run, s.
    align_run_s: f64,
    /// The board's measured thrust not yet used by a tick, N.
    measured_n: Option<(f64, f64)>,
    /// The measurement the last tick used (the start of the next interval), N.
    last_measured_n: Option<(f64, f64)>,
    /// Thruster time constant from the measurements (ALLOC_LAG_EST > 0).
    lag_est: Option<LagEstimator>,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("controller", &self.controller.kind())
            .field("observer", &self.observer)
            .field("held_command_n", &self.held_command_n)
            .finish_non_exhaustive()
    }
}

impl Pipeline {
    /// Builds the cascade; every part validates its own configuration.
    pub fn new(config: PipelineConfig) -> Result<Self, PipelineError> {
        config.validate()?;
        let stages = Stages::build(&config)?;
        let lag = if config.ideal_thrusters {
            ThrusterLag::ideal()
        } else {
            ThrusterLag::new(&config.model)
        };
        let nav = Estimator::new(config.nav.clone())?;
        let lag_est = Self::lag_estimator(&config);
        Ok(Self {
            config,
            nav,
            observer: stages.observer,
            controller: stages.controller,
            allocator: stages.allocator,
            lag,
            held_command_n: (0.0, 0.0),
            align_run_s: 0.0,
            measured_n: None,
            last_measured_n: None,
            lag_est,
        })
    }

    fn lag_estimator(config: &PipelineConfig) -> Option<LagEstimator> {
        let w = config.params.alloc_lag_est_s;
        (w > 0.0 && !config.ideal_thrusters)
            .then(|| LagEstimator::new(config.model.thruster_tau_s, config.dt_s(), w))
    }

    /// The thrust (left, right, N) the board measured at the end of the
    /// period that just ended (ACTUATOR_OUTPUT_STATUS), before that tick.
    /// With ALLOC_LAG_EST > 0 the thruster model starts each tick from it,
    /// the observer's applied thrust follows it, and the thrusters' time
    /// constant is estimated from it ([`LagEstimator`]). Without it (or with
    /// ALLOC_LAG_EST = 0) the model runs open loop on the nominal time
    /// constant.
    ///
    /// A value beyond [`THRUST_FEEDBACK_MAX_SHARE`] of the larger thrust
    /// limit (or not finite) is not a thrust: the tick runs on the model.
    pub fn on_thrust_feedback(&mut self, left_n: f64, right_n: f64) {
        let m = &self.config.model;
        let max = THRUST_FEEDBACK_MAX_SHARE * m.thrust_fwd_max_n.max(m.thrust_rev_max_n);
        if left_n.abs() <= max && right_n.abs() <= max {
            self.measured_n = Some((left_n, right_n));
        }
    }

    /// The thrust (left, right, N) the board was really sent this tick, when
    /// the vehicle's rules sent something else than this tick's output (the
    /// joystick in MANUAL without an estimate, where the pipeline is
    /// neutral): the thruster model and the lag estimate integrate what the
    /// thrusters were asked, not what the pipeline proposed. Non-finite
    /// input is ignored.
    pub fn set_sent_command(&mut self, left_n: f64, right_n: f64) {
        if left_n.is_finite() && right_n.is_finite() {
            self.held_command_n = (left_n, right_n);
        }
    }

    /// The thruster time constant in use, s (the nominal one, or the
    /// estimate from the measured thrust).
    pub fn thruster_time_constant_s(&self) -> f64 {
        self.lag.time_constant_s()
    }

    /// The configuration in use.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// The disturbance observer in use (None when OBS_ENABLE is off).
    pub fn observer(&self) -> Option<&DisturbanceObserver> {
        self.observer.as_ref()
    }

    /// The state estimator (for health and covariance).
    pub fn estimator(&self) -> &Estimator {
        &self.nav
    }

    /// Feeds one IMU sample to the estimator.
    pub fn on_imu(&mut self, imu: &ImuSample) -> Result<(), NavError> {
        self.nav.predict_imu(imu)
    }

    /// Feeds one GNSS sample to the estimator.
    pub fn on_gnss(&mut self, gnss: &GnssSample) -> Result<(), NavError> {
        self.nav.update_gnss(gnss).map(|_| ())
    }

    /// Estimator health at `t_s`.
    pub fn nav_health(&self, t_s: f64) -> NavHealth {
        self.nav.health(t_s)
    }

    /// The estimate the controller steers by at `t_s`: with
    /// [`NavHealth::Ok`], or through a GNSS outage
    /// ([`NavHealth::DeadReckoning`]) while the position std stays at or
    /// below NAV_DR_MAX_STD; None otherwise (motors neutral).
    pub fn steering_estimate(&self, t_s: f64) -> Option<NavEstimate> {
        let est = self.nav.steering_estimate(t_s, self.config.dt_s())?;
        match self.nav.health(t_s) {
            NavHealth::Ok => Some(est),
            NavHealth::DeadReckoning { .. }
                if est.position_std_m <= self.config.params.nav.dr_max_std_m =>
            {
                Some(est)
            }
            _ => None,
        }
    }

    /// Applies a new parameter set while running: the controller is rebuilt
    /// with the new gains (its integrators start afresh), while the estimator,
    /// the thruster model and the disturbance estimate carry on, so a gain
    /// change from a ground station does not throw away what the observer has
    /// learnt. The observer restarts only if it is switched on or its alpha
    /// changes. On error nothing changes.
    pub fn set_params(&mut self, params: Params) -> Result<(), PipelineError> {
        let next = PipelineConfig {
            params,
            ..self.config.clone()
        };
        next.validate()?;
        let mut stages = Stages::build(&next)?;
        let (old, new) = (&self.config.params.observer, &next.params.observer);
        let keep = new.enable && old.enable && old.alpha_per_s() == new.alpha_per_s();
        if let (true, Some(from), Some(to)) =
            (keep, self.observer.as_ref(), stages.observer.as_mut())
        {
            let mut snap = from.snapshot();
            if old.current_gain_per_s <= 0.0 && new.current_gain_per_s > 0.0 {
                // The current variant filters what the current does not explain.
                snap.body_n = snap.estimate_n;
            }
            to.restore(&snap);
        }
        self.observer = stages.observer;
        self.controller = stages.controller;
        self.allocator = stages.allocator;
        let (w0, w1) = (
            self.config.params.alloc_lag_est_s,
            next.params.alloc_lag_est_s,
        );
        if w0 != w1 || self.config.params.loop_rate_hz != next.params.loop_rate_hz {
            self.lag_est = Self::lag_estimator(&next);
            let t = self
                .lag_est
                .as_ref()
                .map_or(next.model.thruster_tau_s, LagEstimator::time_constant_s);
            if !next.ideal_thrusters {
                self.lag.set_time_constant(t);
            }
        }
        self.config = next;
        Ok(())
    }

    /// Clears controller, observer and thruster-model state (on disarm, on a
    /// mode change, after a failsafe), so nothing stale carries over.
    pub fn reset(&mut self) {
        self.controller.reset();
        if let Some(o) = self.observer.as_mut() {
            o.reset();
        }
        self.lag.reset();
        self.held_command_n = (0.0, 0.0);
        self.align_run_s = 0.0;
    }

    /// One control tick at time `t_s`, `dt_s` after the previous one.
    ///
    /// `reference` None means "no setpoint": motors neutral and the
    /// controller reset. With [`StateSource::Estimator`], control runs on
    /// [`Pipeline::steering_estimate`]: healthy, or dead reckoning within
    /// NAV_DR_MAX_STD (the observer held, not reset); otherwise neutral
    /// motors and the observer reset.
    pub fn tick(
        &mut self,
        t_s: f64,
        dt_s: f64,
        source: StateSource,
        reference: Option<RefSample>,
    ) -> TickOutput {
        let (state, disturbance_n, applied_n) = self.state_and_disturbance(t_s, dt_s, source);
        if state.is_none()
            && reference.is_some()
            && source == StateSource::Estimator
            && let Some(out) = self.alignment_run(t_s, dt_s, applied_n)
        {
            return out;
        }
        let (Some(s), Some(reference)) = (state, reference) else {
            return self.neutral(state, disturbance_n, applied_n);
        };
        let h = self.config.params.nav.predict_share * dt_s;
        let (s, reference) = if h > 0.0 && h.is_finite() {
            (
                predict_state(&self.config.model, &s, applied_n, &disturbance_n, h),
                predict_reference(&reference, h),
            )
        } else {
            (s, reference)
        };
        let control = self.controller.step(
            &ControlInput {
                state: s,
                reference,
                disturbance_n,
            },
            dt_s,
        );
        match self.allocator.allocate(control.tau_u_n, control.tau_r_n_m) {
            Ok(a) => {
                let m = &self.config.model;
                let (left_n, right_n) = lag_lead(
                    (a.left_n, a.right_n),
                    self.lag.applied(),
                    self.lag.time_constant_s(),
                    dt_s,
                    self.config.params.alloc_lag_comp,
                    (m.thrust_rev_max_n, m.thrust_fwd_max_n),
                );
                self.held_command_n = (left_n, right_n);
                TickOutput {
                    left_n,
                    right_n,
                    state,
                    control,
                    disturbance_n,
                    applied_n,
                    saturated: a.saturated,
                    neutral: false,
                    aligning: false,
                }
            }
            Err(_) => self.neutral(state, disturbance_n, applied_n),
        }
    }

    /// The first half of a tick, shared by [`Pipeline::tick`] and
    /// [`Pipeline::tick_open_loop`]: the thrust produced while last tick's
    /// command was held, the state to use and the observer's step on it.
    fn state_and_disturbance(
        &mut self,
        t_s: f64,
        dt_s: f64,
        source: StateSource,
    ) -> (Option<VesselState>, Vector3<f64>, (f64, f64)) {
        // ALLOC_LAG_EST = 0 (or ideal thrusters): the model runs open loop.
        let measured = self.measured_n.take().filter(|_| self.lag_est.is_some());
        let lag = match (self.last_measured_n, measured, self.lag_est.as_mut()) {
            (Some(start), Some(end), Some(est)) => {
                est.update(start, self.held_command_n, end, dt_s);
                self.lag.set_time_constant(est.time_constant_s());
                self.lag
                    .advance_measured(self.held_command_n, dt_s, start, end)
            }
            (_, Some(end), _) => {
                let interval = self.lag.advance_interval(self.held_command_n, dt_s);
                self.lag.set_applied(end);
                interval
            }
            _ => self.lag.advance_interval(self.held_command_n, dt_s),
        };
        // A tick without a measurement breaks the pair: the next interval
        // starts from the model.
        self.last_measured_n = measured;
        let applied = AppliedThrust::from_lag(&self.config.model, &lag);
        // A dead-reckoned velocity is not differenced: it jumps when the
        // fixes return, so the observer holds what it learnt meanwhile.
        let (state, dead_reckoning) = match source {
            StateSource::Exact(s) => (Some(s), false),
            StateSource::Estimator => self
                .steering_estimate(t_s)
                .map_or((None, false), |e| (Some(e.state), e.dead_reckoning)),
        };
        let state = state.filter(VesselState::is_finite);
        let disturbance_n = match (state, self.observer.as_mut()) {
            (Some(s), Some(o)) if dead_reckoning => o.hold_at(s.psi_rad, &s.nu()),
            (Some(s), Some(o)) => o.step_interval_at(s.psi_rad, &s.nu(), &applied, dt_s),
            (None, Some(o)) => {
                o.reset();
                Vector3::zeros()
            }
            (_, None) => Vector3::zeros(),
        };
        (state, disturbance_n, lag.mean_n)
    }

    /// One open-loop tick (identification manoeuvres, [`crate::ident`]):
    /// the thrusts `left_n`, `right_n` go out as asked (within the thruster
    /// limits) instead of the controller's, while the estimator, the thruster
    /// model and the disturbance observer run as in [`Pipeline::tick`]. With
    /// no usable estimate the motors go neutral (the bad-estimate rule holds
    /// open loop too).
    pub fn tick_open_loop(
        &mut self,
        t_s: f64,
        dt_s: f64,
        source: StateSource,
        left_n: f64,
        right_n: f64,
    ) -> TickOutput {
        let (state, disturbance_n, applied_n) = self.state_and_disturbance(t_s, dt_s, source);
        if state.is_none() || !(left_n.is_finite() && right_n.is_finite()) {
            return self.neutral(state, disturbance_n, applied_n);
        }
        let m = &self.config.model;
        let clamp = |f: f64| f.clamp(-m.thrust_rev_max_n, m.thrust_fwd_max_n);
        let (l, r) = (clamp(left_n), clamp(right_n));
        // The controller is not running: it restarts from rest afterwards.
        self.controller.reset();
        self.held_command_n = (l, r);
        TickOutput {
            left_n: l,
            right_n: r,
            state,
            disturbance_n,
            applied_n,
            saturated: l != left_n || r != right_n,
            ..Default::default()
        }
    }

    /// Single-antenna GNSS with the heading not yet aligned and a setpoint
    /// given: straight ahead at NAV_ALIGN_THR of the forward thrust limit on
    /// both sides, so the estimator sees a forward speed-up under own thrust
    /// and aligns (never from drift); at most [`ALIGN_RUN_MAX_S`]. None when
    /// no run applies (motors neutral).
    fn alignment_run(&mut self, t_s: f64, dt_s: f64, applied_n: (f64, f64)) -> Option<TickOutput> {
        let frac = self.config.params.nav.align_thrust_frac;
        let waiting = self.nav.health(t_s)
            == NavHealth::Initialising {
                waiting_for: InitStage::Heading,
            };
        if !waiting || frac <= 0.0 || self.align_run_s >= ALIGN_RUN_MAX_S {
            return None;
        }
        self.align_run_s += dt_s;
        let f = frac * self.config.model.thrust_fwd_max_n;
        self.controller.reset();
        self.held_command_n = (f, f);
        Some(TickOutput {
            left_n: f,
            right_n: f,
            applied_n,
            aligning: true,
            ..Default::default()
        })
    }

    fn neutral(
        &mut self,
        state: Option<VesselState>,
        disturbance_n: Vector3<f64>,
        applied_n: (f64, f64),
    ) -> TickOutput {
        self.controller.reset();
        self.held_command_n = (0.0, 0.0);
        TickOutput {
            state,
            disturbance_n,
            applied_n,
            neutral: true,
            ..Default::default()
        }
    }
}

/// The state `h_s` ahead on the nominal model (eq. 6) with the thrust
/// (left, right) and the disturbance estimate held, midpoint rule
/// (NAV_PREDICT).
pub fn predict_state(
    model: &VesselParams,
    s: &VesselState,
    thrust_n: (f64, f64),
    disturbance_n: &Vector3<f64>,
    h_s: f64,
) -> VesselState {
    let tau = model.thrust_to_tau(thrust_n.0, thrust_n.1) + disturbance_n;
    let rate = |st: &VesselState| {
        let nu = st.nu();
        let acc = model.acceleration(&nu, &tau);
        let (sn, cs) = st.psi_rad.sin_cos();
        [
            st.u_m_s * cs - st.v_m_s * sn,
            st.u_m_s * sn + st.v_m_s * cs,
            st.r_rad_s,
            acc.x,
            acc.y,
            acc.z,
        ]
    };
    let step = |st: &VesselState, d: [f64; 6], k: f64| VesselState {
        north_m: st.north_m + k * d[0],
        east_m: st.east_m + k * d[1],
        psi_rad: st.psi_rad + k * d[2],
        u_m_s: st.u_m_s + k * d[3],
        v_m_s: st.v_m_s + k * d[4],
        r_rad_s: st.r_rad_s + k * d[5],
    };
    let mid = step(s, rate(s), 0.5 * h_s);
    let out = step(s, rate(&mid), h_s);
    if out.is_finite() { out } else { *s }
}

/// The reference `h_s` ahead by its own derivatives (Taylor to the jerk).
pub fn predict_reference(r: &RefSample, h_s: f64) -> RefSample {
    RefSample {
        pos_m: r.pos_m
            + h_s * r.vel_m_s
            + 0.5 * h_s * h_s * r.acc_m_s2
            + h_s * h_s * h_s / 6.0 * r.jerk_m_s3,
        vel_m_s: r.vel_m_s + h_s * r.acc_m_s2 + 0.5 * h_s * h_s * r.jerk_m_s3,
        acc_m_s2: r.acc_m_s2 + h_s * r.jerk_m_s3,
        jerk_m_s3: r.jerk_m_s3,
    }
}

/// The stages a parameter set decides: the one place `Params` become a
/// running controller, observer and allocator (at start and on every change).
struct Stages {
    controller: Box<dyn Controller>,
    observer: Option<DisturbanceObserver>,
    allocator: Allocator,
}

impl Stages {
    fn build(config: &PipelineConfig) -> Result<Self, PipelineError> {
        let p = &config.params;
        let allocator = if config.ideal_thrusters {
            Allocator::ideal(&config.model)
        } else {
            Allocator::new(&config.model)
        }
        .with_surge_share(p.alloc_surge_min);
        let controller: Box<dyn Controller> = match p.controller {
            ControllerKind::IdaPbc => {
                Box::new(IdaPbcController::new(p.ida_pbc, config.model.clone())?)
            }
            ControllerKind::LosPid => Box::new(
                LosPidController::new(p.los_pid, config.model.clone())?
                    .with_limits(allocator.limits()),
            ),
        };
        let observer = if p.observer.enable {
            Some(
                DisturbanceObserver::new(p.observer.alpha_per_s(), config.model.clone())?
                    .with_current_gain(p.observer.current_gain_per_s)?,
            )
        } else {
            None
        };
        Ok(Self {
            controller,
            observer,
            allocator,
        })
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector2;

    use super::*;

    #[test]
    fn prediction_follows_a_steady_run_and_a_polynomial_reference_exactly() {
        // Straight at u with thrust balancing the nominal drag: the
        // prediction moves the boat u h along its heading and keeps nu.
        let m = VesselParams::default();
        let u = 1.5;
        let f = 0.5 * m.d11_n_s_m * u;
        let s = VesselState {
            north_m: 2.0,
            east_m: -1.0,
            psi_rad: 0.5,
            u_m_s: u,
            ..Default::default()
        };
        let p = predict_state(&m, &s, (f, f), &Vector3::zeros(), 0.1);
        assert!(
            (p.north_m - (2.0 + 0.15 * 0.5_f64.cos())).abs() < 1e-12,
            "{p:?}"
        );
        assert!(
            (p.east_m - (-1.0 + 0.15 * 0.5_f64.sin())).abs() < 1e-12,
            "{p:?}"
        );
        assert!(
            (p.u_m_s - u).abs() < 1e-12 && p.r_rad_s.abs() < 1e-12,
            "{p:?}"
        );
        // A yaw moment N from rest in yaw: the midpoint rule gives
        // r(h) = N h / m33 (1 - d33 h / (2 m33)).
        let q = predict_state(&m, &s, (f + 10.0, f - 10.0), &Vector3::zeros(), 0.1);
        let n = m.thruster_spacing_m * 10.0;
        let want = n * 0.1 / m.m33_kg_m2 * (1.0 - m.d33_n_m_s * 0.1 / (2.0 * m.m33_kg_m2));
        assert!((q.r_rad_s - want).abs() < 1e-12, "{q:?} vs {want}");
        // Zero horizon: the state itself.
        assert_eq!(predict_state(&m, &s, (f, f), &Vector3::zeros(), 0.0), s);
        // A cubic reference is predicted exactly by its Taylor terms.
        let r = RefSample {
            pos_m: nalgebra::Vector2::new(1.0, 2.0),
            vel_m_s: nalgebra::Vector2::new(0.5, -0.2),
            acc_m_s2: nalgebra::Vector2::new(0.1, 0.3),
            jerk_m_s3: nalgebra::Vector2::new(-0.6, 0.6),
        };
        let h = 0.2;
        let at = |t: f64, k: usize| -> nalgebra::Vector2<f64> {
            let (p, v, a, j) = (r.pos_m, r.vel_m_s, r.acc_m_s2, r.jerk_m_s3);
            match k {
                0 => p + v * t + a * t * t / 2.0 + j * t * t * t / 6.0,
                1 => v + a * t + j * t * t / 2.0,
                _ => a + j * t,
            }
        };
        let pr = predict_reference(&r, h);
        assert!((pr.pos_m - at(h, 0)).norm() < 1e-12);
        assert!((pr.vel_m_s - at(h, 1)).norm() < 1e-12);
        assert!((pr.acc_m_s2 - at(h, 2)).norm() < 1e-12);
    }
    use crate::control::test_plant::rk4_step;

    fn ideal_config() -> PipelineConfig {
        let mut params = Params::default();
        params.observer.alpha_u = 5.0;
        params.observer.alpha_v = 5.0;
        params.observer.alpha_r = 5.0;
        PipelineConfig {
            ideal_thrusters: true,
            params,
            ..Default::default()
        }
    }

    fn still_reference() -> RefSample {
        RefSample {
            pos_m: Vector2::new(5.0, 0.0),
            vel_m_s: Vector2::new(0.5, 0.0),
            ..Default::default()
        }
    }

    #[test]
    fn implausible_measured_thrust_is_ignored_and_plausible_thrust_is_used() {
        // A board reporting 1e6 N (a fault) must not steer the lead: the
        // commands are those of a pipeline that gets no measurement. A
        // plausible measurement moves the thruster model.
        let s = VesselState {
            u_m_s: 0.5,
            ..Default::default()
        };
        let (mut fed, mut plain, mut real) = (
            Pipeline::new(PipelineConfig::default()).unwrap(),
            Pipeline::new(PipelineConfig::default()).unwrap(),
            Pipeline::new(PipelineConfig::default()).unwrap(),
        );
        let on_path = RefSample {
            vel_m_s: Vector2::new(0.5, 0.0),
            ..Default::default()
        };
        for k in 0..50 {
            let t = f64::from(k) * 0.02;
            fed.on_thrust_feedback(1e6, -1e6);
            fed.on_thrust_feedback(f64::NAN, 0.0);
            real.on_thrust_feedback(5.0, -5.0);
            let a = fed.tick(t, 0.02, StateSource::Exact(s), Some(on_path));
            let b = plain.tick(t, 0.02, StateSource::Exact(s), Some(on_path));
            let c = real.tick(t, 0.02, StateSource::Exact(s), Some(on_path));
            assert_eq!((a.left_n, a.right_n), (b.left_n, b.right_n), "tick {k}");
            if k > 0 {
                assert_ne!((c.left_n, c.right_n), (b.left_n, b.right_n), "tick {k}");
            }
        }
    }

    #[test]
    fn the_thruster_model_integrates_the_command_really_sent() {
        // Neutral pipeline (no estimate yet) while the vehicle sends the
        // joystick's 60 N: the next interval's modelled thrust is the lag's
        // response to 60 N, not to the pipeline's 0.
        let mut p = Pipeline::new(PipelineConfig::default()).unwrap();
        let out = p.tick(0.0, 0.02, StateSource::Estimator, None);
        assert!(out.neutral);
        p.set_sent_command(60.0, 60.0);
        let out = p.tick(0.02, 0.02, StateSource::Estimator, None);
        let tau = p.thruster_time_constant_s();
        let want = 60.0 * (1.0 - tau / 0.02 * (1.0 - (-0.02 / tau).exp()));
        assert!(
            (out.applied_n.0 - want).abs() < 1e-9,
            "{:?} vs {want}",
            out.applied_n
        );
        p.set_sent_command(f64::NAN, 0.0);
        let out = p.tick(0.04, 0.02, StateSource::Estimator, None);
        assert!(out.applied_n.0.is_finite());
    }

    #[test]
    fn no_reference_means_neutral_motors() {
        let mut p = Pipeline::new(ideal_config()).unwrap();
        let out = p.tick(0.0, 0.02, StateSource::Exact(VesselState::default()), None);
        assert!(
            out.neutral && out.left_n == 0.0 && out.right_n == 0.0,
            "{out:?}"
        );
    }

    #[test]
    fn estimator_without_samples_means_neutral_motors() {
        let mut p = Pipeline::new(ideal_config()).unwrap();
        let out = p.tick(1.0, 0.02, StateSource::Estimator, Some(still_reference()));
        assert!(
            out.neutral && out.state.is_none(),
            "no IMU/GNSS yet must give no thrust: {out:?}"
        );
    }

    #[test]
    fn non_finite_state_means_neutral_motors() {
        let mut p = Pipeline::new(ideal_config()).unwrap();
        let s = VesselState {
            u_m_s: f64::NAN,
            ..Default::default()
        };
        let out = p.tick(0.0, 0.02, StateSource::Exact(s), Some(still_reference()));
        assert!(out.neutral, "{out:?}");
    }

    #[test]
    fn limited_thrusters_are_never_asked_beyond_their_limits() {
        let mut p = Pipeline::new(PipelineConfig::default()).unwrap();
        let far = RefSample {
            pos_m: Vector2::new(100.0, 100.0),
            vel_m_s: Vector2::new(3.0, 0.0),
            ..Default::default()
        };
        let out = p.tick(
            0.0,
            0.02,
            StateSource::Exact(VesselState::default()),
            Some(far),
        );
        let m = VesselParams::default();
        assert!(out.saturated);
        for f in [out.left_n, out.right_n] {
            assert!(
                (-m.thrust_rev_max_n - 1e-9..=m.thrust_fwd_max_n + 1e-9).contains(&f),
                "thrust {f} N"
            );
        }
    }

    /// Closed loop on the nominal RK4 plant with a constant push: the observer
    /// inside the pipeline learns it (error e^{-alpha t}), and a gain change
    /// through `set_params` keeps what it learnt.
    #[test]
    fn observer_learns_a_constant_force_and_keeps_it_across_a_gain_change() {
        let config = ideal_config();
        let model = config.model.clone();
        let tau_d = Vector3::new(8.0, -5.0, 2.0);
        let mut p = Pipeline::new(config.clone()).unwrap();
        let (dt, mut s, mut cmd) = (0.02, VesselState::default(), (0.0, 0.0));
        let reference = |t: f64| RefSample {
            pos_m: Vector2::new(0.5 * t, 0.0),
            vel_m_s: Vector2::new(0.5, 0.0),
            ..Default::default()
        };
        let run = |p: &mut Pipeline,
                   from: usize,
                   to: usize,
                   s: &mut VesselState,
                   cmd: &mut (f64, f64)| {
            for k in from..to {
                let t = k as f64 * dt;
                let out = p.tick(t, dt, StateSource::Exact(*s), Some(reference(t)));
                *cmd = (out.left_n, out.right_n);
                let c = *cmd;
                *s = rk4_step(&model, s, t, dt, &|_| model.thrust_to_tau(c.0, c.1) + tau_d);
            }
        };
        run(&mut p, 0, 250, &mut s, &mut cmd); // 5 s = 25 time constants of alpha = 5 /s
        let learnt = p
            .tick(5.0, dt, StateSource::Exact(s), Some(reference(5.0)))
            .disturbance_n;
        assert!(
            (learnt - tau_d).norm() < 0.05,
            "observer estimate {learnt} vs true {tau_d}"
        );

        let mut params = config.params.clone();
        params.ida_pbc.kd1 = 1.5;
        params.ida_pbc.kd2 = 1.5;
        p.set_params(params).unwrap();
        assert_eq!(p.config().params.ida_pbc.kd1, 1.5);
        let after = p
            .tick(5.02, dt, StateSource::Exact(s), Some(reference(5.02)))
            .disturbance_n;
        assert!(
            (after - tau_d).norm() < 0.05,
            "estimate lost on a gain change: {after}"
        );
    }

    /// Every parameter acts when set at run time: the current gain (once
    /// lost by a second builder) and the allocator's surge share.
    #[test]
    fn current_gain_and_surge_share_act_when_set_at_run_time() {
        let mut p = Pipeline::new(PipelineConfig::default()).unwrap();
        assert!(p.observer().unwrap().current_ne_m_s().is_none());
        let mut params = p.config().params.clone();
        params.observer.current_gain_per_s = 0.2;
        params.alloc_surge_min = 0.0;
        p.set_params(params).unwrap();
        assert!(p.observer().unwrap().current_ne_m_s().is_some());
        // A point far ahead-left: full yaw and forward surge asked at once.
        let far_left = RefSample {
            pos_m: Vector2::new(30.0, -30.0),
            vel_m_s: Vector2::new(1.0, 0.0),
            ..Default::default()
        };
        let at_rest = StateSource::Exact(VesselState::default());
        let out0 = p.tick(0.0, 0.02, at_rest, Some(far_left));
        let mut params = p.config().params.clone();
        params.alloc_surge_min = 0.5;
        p.set_params(params).unwrap();
        let out1 = p.tick(0.02, 0.02, at_rest, Some(far_left));
        let surge = |o: &TickOutput| o.left_n + o.right_n;
        assert!(
            surge(&out1) > surge(&out0) + 10.0,
            "{} vs {}",
            surge(&out1),
            surge(&out0)
        );
    }

    #[test]
    fn refused_params_change_nothing() {
        let mut p = Pipeline::new(ideal_config()).unwrap();
        let mut bad = p.config().params.clone();
        bad.ida_pbc.kd2 = 3.0; // Kd1 != Kd2 is refused (eq. 41 needs equality)
        assert!(p.set_params(bad).is_err());
        assert_eq!(p.config().params, ideal_config().params);
    }

    /// Feeds a boat at rest at the origin, heading north (dual antenna
    /// unless `single_antenna`), IMU at 50 Hz and GNSS at 5 Hz on
    /// [from_s, to_s), GNSS only while `gnss(t)`.
    fn feed_still(
        p: &mut Pipeline,
        from_s: f64,
        to_s: f64,
        gnss: impl Fn(f64) -> bool,
        single_antenna: bool,
    ) {
        let n = ((to_s - from_s) / 0.02).round() as usize;
        for k in 0..n {
            let t = from_s + k as f64 * 0.02;
            p.on_imu(&ImuSample {
                time_s: t,
                gyro_z_rad_s: 0.0,
                accel_fwd_m_s2: 0.0,
                accel_stbd_m_s2: 0.0,
            })
            .unwrap();
            if k % 10 == 0 && gnss(t) {
                p.on_gnss(&GnssSample {
                    time_s: t,
                    north_m: 0.0,
                    east_m: 0.0,
                    horizontal_accuracy_m: 0.02,
                    velocity_ne_m_s: Some([0.0, 0.0]),
                    speed_accuracy_m_s: 0.02,
                    heading_rad: (!single_antenna).then_some(0.0),
                })
                .unwrap();
            }
        }
    }

    /// Regression: a GNSS outage past the 1 s GNSS timeout cut the motors
    /// (only `NavHealth::Ok` was steered by) and reset the observer. Now
    /// control runs on dead reckoning while the position std is within
    /// NAV_DR_MAX_STD, the observer's estimate is held (not reset, not fed
    /// the dead-reckoned velocity), and past the limit the motors go neutral.
    #[test]
    fn gnss_outage_flies_on_dead_reckoning_with_the_observer_held_then_neutral() {
        let mut p = Pipeline::new(ideal_config()).unwrap();
        let dt = 0.02;
        // 10 s with fixes: the observer learns the thrust the still boat
        // "resists" (its plant never moves: a disturbance of -thrust).
        let mut learnt = Vector3::zeros();
        for k in 0..500 {
            let t = k as f64 * dt;
            feed_still(&mut p, t, t + dt, |_| true, false);
            let out = p.tick(t, dt, StateSource::Estimator, Some(still_reference()));
            assert!(k < 10 || !out.neutral, "t {t}: {out:?}");
            learnt = out.disturbance_n;
        }
        assert!(
            learnt.norm() > 1.0,
            "the observer has learnt something: {learnt}"
        );
        // GNSS lost from 10 s on.
        let mut held_ticks = 0;
        let mut neutral_at = None;
        for k in 500..4000 {
            let t = k as f64 * dt;
            feed_still(&mut p, t, t + dt, |_| false, false);
            let est = p.estimator().estimate(t).unwrap();
            let out = p.tick(t, dt, StateSource::Estimator, Some(still_reference()));
            let limit = p.config().params.nav.dr_max_std_m;
            if est.position_std_m <= limit {
                assert!(
                    !out.neutral,
                    "t {t}: std {} within the limit",
                    est.position_std_m
                );
                if est.dead_reckoning {
                    held_ticks += 1;
                    assert_eq!(out.disturbance_n, learnt, "t {t}: observer held");
                } else {
                    learnt = out.disturbance_n;
                }
            } else {
                assert!(out.neutral && out.state.is_none(), "t {t}: past the limit");
                neutral_at.get_or_insert(t);
            }
        }
        let neutral_at = neutral_at.expect("the std passes NAV_DR_MAX_STD in 70 s");
        eprintln!("held for {held_ticks} ticks, neutral from t {neutral_at:.2} s");
        // A 3 s outage (2 s past the GNSS timeout) is flown through.
        assert!(
            held_ticks as f64 * dt > 2.0 && neutral_at > 13.0,
            "{held_ticks} {neutral_at}"
        );
        assert!(!p.nav_health(neutral_at).is_ok());
    }

    /// Single antenna, heading unknown, a setpoint given: a straight run at
    /// NAV_ALIGN_THR of the forward limit on both sides, for at most
    /// ALIGN_RUN_MAX_S; with NAV_ALIGN_THR = 0, neutral.
    #[test]
    fn unaligned_single_antenna_runs_straight_at_the_alignment_thrust_for_a_bounded_time() {
        let mut p = Pipeline::new(PipelineConfig::default()).unwrap();
        let dt = 0.02;
        let f = p.config().params.nav.align_thrust_frac * p.config().model.thrust_fwd_max_n;
        let mut run_ticks = 0;
        for k in 0..400 {
            let t = k as f64 * dt;
            // The boat never speeds up here (a plant that does not move): no alignment.
            feed_still(&mut p, t, t + dt, |_| true, true);
            let out = p.tick(t, dt, StateSource::Estimator, Some(still_reference()));
            if out.aligning {
                run_ticks += 1;
                assert!(
                    out.left_n == f && out.right_n == f && !out.neutral && out.state.is_none(),
                    "{out:?}"
                );
            } else if k > 0 {
                assert!(out.neutral && out.left_n == 0.0, "t {t}: {out:?}");
            }
        }
        let run_s = run_ticks as f64 * dt;
        assert!((run_s - ALIGN_RUN_MAX_S).abs() < 0.03, "run {run_s} s");
        let mut params = p.config().params.clone();
        params.nav.align_thrust_frac = 0.0;
        let mut q = Pipeline::new(PipelineConfig {
            params,
            ..Default::default()
        })
        .unwrap();
        feed_still(&mut q, 0.0, 1.0, |_| true, true);
        let out = q.tick(1.0, dt, StateSource::Estimator, Some(still_reference()));
        assert!(out.neutral && !out.aligning, "{out:?}");
    }
}
