//! One control tick, in the cascade's order: state (estimator or exact) ->
//! disturbance observer -> controller -> allocation.
//!
//! The same [`Pipeline`] runs in `usv sim` (lockstep batch), in `usv sitl`
//! and on the boat (`usv run`): it never reads a clock, every call carries
//! the time. What the thrusters were asked in one tick is held until the next
//! (zero-order hold), and the observer is fed the thrust the thruster model
//! says was really produced over that interval (NOTES.md: feeding the
//! command instead makes the estimator diverge when the thrusters lag).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::VesselState;
use crate::allocation::{Allocator, ThrusterLag};
use crate::control::ida_pbc::IdaPbcController;
use crate::control::los_pid::LosPidController;
use crate::control::{ControlError, ControlInput, ControlOutput, Controller, ControllerKind};
use crate::guidance::RefSample;
use crate::model::{ModelError, VesselParams};
use crate::nav::{Estimator, GnssSample, ImuSample, NavConfig, NavError, NavHealth};
use crate::observer::{AppliedThrust, DisturbanceObserver, ObserverError};
use crate::params::{ParamError, Params};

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
        let p = &config.params;
        let (allocator, lag) = if config.ideal_thrusters {
            (Allocator::ideal(&config.model), ThrusterLag::ideal())
        } else {
            (
                Allocator::new(&config.model),
                ThrusterLag::new(&config.model),
            )
        };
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
        let nav = Estimator::new(config.nav.clone())?;
        Ok(Self {
            config,
            nav,
            observer,
            controller,
            allocator,
            lag,
            held_command_n: (0.0, 0.0),
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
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

    /// Clears controller, observer and thruster-model state (on disarm, on a
    /// mode change, after a failsafe), so nothing stale carries over.
    pub fn reset(&mut self) {
        self.controller.reset();
        if let Some(o) = self.observer.as_mut() {
            o.reset();
        }
        self.lag.reset();
        self.held_command_n = (0.0, 0.0);
    }

    /// One control tick at time `t_s`, `dt_s` after the previous one.
    ///
    /// `reference` None means "no setpoint": motors neutral and the
    /// controller reset. With [`StateSource::Estimator`], an estimator that
    /// is not healthy also gives neutral motors.
    pub fn tick(
        &mut self,
        t_s: f64,
        dt_s: f64,
        source: StateSource,
        reference: Option<RefSample>,
    ) -> TickOutput {
        // Thrust actually produced while last tick's command was held.
        let lag = self.lag.advance_interval(self.held_command_n, dt_s);
        let applied_n = lag.mean_n;
        let applied = AppliedThrust::from_lag(&self.config.model, &lag);
        let state = match source {
            StateSource::Exact(s) => Some(s),
            StateSource::Estimator if self.nav.health(t_s).is_ok() => {
                self.nav.estimate(t_s).map(|e| e.state)
            }
            StateSource::Estimator => None,
        }
        .filter(VesselState::is_finite);

        let disturbance_n = match (state, self.observer.as_mut()) {
            (Some(s), Some(o)) => o.step_interval_at(s.psi_rad, &s.nu(), &applied, dt_s),
            (None, Some(o)) => {
                o.reset();
                Vector3::zeros()
            }
            (_, None) => Vector3::zeros(),
        };

        let (Some(s), Some(reference)) = (state, reference) else {
            return self.neutral(state, disturbance_n, applied_n);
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
                self.held_command_n = (a.left_n, a.right_n);
                TickOutput {
                    left_n: a.left_n,
                    right_n: a.right_n,
                    state,
                    control,
                    disturbance_n,
                    applied_n,
                    saturated: a.saturated,
                    neutral: false,
                }
            }
            Err(_) => self.neutral(state, disturbance_n, applied_n),
        }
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
