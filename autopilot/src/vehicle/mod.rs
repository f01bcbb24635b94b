//! The vehicle state machine that ground stations and the REST API talk to:
//! modes, arming, failsafes, parameters and the mission store.
//!
//! Pure: no I/O and no clock; every call takes the vehicle time `t_s`
//! (seconds on the same clock the control loop uses). The control loop calls
//! [`Vehicle::observe`] once per tick with what it measured, then
//! [`Vehicle::reference_at`] for the reference to track (`None` = motors
//! neutral). Front ends call the command methods and read
//! [`Vehicle::telemetry`], [`Vehicle::status`] and [`Vehicle::events_since`].
//! [`VehicleHandle`] shares one vehicle between threads and tasks.
//!
//! Behaviour follows ArduPilot Rover where a ground-station user would notice:
//! custom_mode numbers, force-arm magic 21196, FS_GCS_ENABLE/FS_ACTION/
//! FS_TIMEOUT, FENCE_ENABLE/FENCE_ACTION/FENCE_MARGIN, WP_SPEED/WP_RADIUS,
//! "PreArm:" refusal texts, mission done = station keeping at the last
//! waypoint (ArduPilot's MIS_DONE_BEHAV = Loiter).

pub mod deps;
pub mod events;
pub mod fence;
pub mod mission;
pub mod mode;

mod arming;
mod executor;
mod failsafe;
mod guided;
mod ident;
mod parameters;
mod plan;
mod status;
mod store;

use std::sync::{Arc, Mutex, MutexGuard};

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use arming::{FORCE_ARM_MAGIC, HEADING_NOT_ALIGNED, PREARM_REPORT_PERIOD_S};
pub use deps::GeoPoint;
pub use events::{Event, EventKind, EventLog, Severity};
pub use fence::{Fence, Zone};
pub use guided::{GUIDED_VEL_TIMEOUT_S, MANUAL_TIMEOUT_S, SAME_TARGET_M, SAME_VELOCITY_M_S};
pub use mission::{MissionError, MissionItem, MissionType};
pub use mode::Mode;
pub use parameters::ParamRefusal;
pub use plan::{PathTarget, Plan, PlanKind, PursuitState};
pub use status::{
    Battery, Failsafes, GnssFixReport, MissionProgress, MissionState, NavStatus, Observation,
    SensorHealth, SystemState, Telemetry, VehicleStatus,
};
pub use store::StoredPlans;

use crate::guidance::{RefSample, TrajectorySpec};
use crate::ident::{IdentCommand, IdentSequence};
use crate::model::VesselParams;
use crate::params::Params;
use executor::MissionRun;

/// Largest distance of a mission item or target from the local origin, m
/// (the flat-earth frame's range, [`crate::geo::to_global`]).
pub const MAX_RANGE_M: f64 = 100_000.0;

/// Why a command was refused. The text is what STATUSTEXT says.
#[derive(Clone, Debug, PartialEq, Error, Serialize)]
pub enum VehicleError {
    /// An arming check failed (COMMAND_ACK DENIED).
    #[error("PreArm: {0}")]
    PreArm(String),
    /// The command cannot be done in the current state, retrying later may
    /// work (COMMAND_ACK TEMPORARILY_REJECTED).
    #[error("{0}")]
    NotNow(String),
    /// The command is invalid (COMMAND_ACK DENIED).
    #[error("{0}")]
    Denied(String),
    /// A mission item or list was refused.
    #[error("{0}")]
    Mission(#[from] MissionError),
}

/// The vehicle.
#[derive(Debug, Serialize, Deserialize)]
pub struct Vehicle {
    mode: Mode,
    armed: bool,
    params: Params,
    /// Why `params` fail [`Params::validate`] against `model` (None: they
    /// pass), kept from the last change: the check linearises the sampled
    /// loop and is too costly for every status read.
    params_invalid: Option<String>,
    /// Nominal model the parameter validation checks gains against.
    model: VesselParams,
    /// Local frame origin (the estimator's), lat/lon.
    origin: GeoPoint,
    /// Home (RTL target).
    home: GeoPoint,
    mission: Vec<MissionItem>,
    fence_items: Vec<MissionItem>,
    rally_items: Vec<MissionItem>,
    fence: Fence,
    run: MissionRun,
    /// Speed set by DO_CHANGE_SPEED, m/s (`None` = WP_SPEED).
    speed_override_m_s: Option<f64>,
    guided_target_m: Option<Vector2<f64>>,
    /// GUIDED velocity target [north, east], m/s, and when it was last given, s.
    #[serde(default)]
    guided_vel: Option<(Vector2<f64>, f64)>,
    /// GUIDED cruise speed a position target asked for, m/s (`None` = path speed).
    #[serde(default)]
    guided_speed_m_s: Option<f64>,
    /// Joystick input in MANUAL: when it came, s, and [left, right]
    /// normalised thruster commands in [-1, 1].
    #[serde(default)]
    manual: Option<(f64, [f64; 2])>,
    /// Trajectory uploaded over the REST API, waiting to be started.
    #[serde(default)]
    pending_trajectory: Option<TrajectorySpec>,
    /// Started REST trajectory: AUTO tracks it instead of the mission until
    /// a mission command (MISSION_START, set-current, upload) takes over.
    #[serde(default)]
    active_trajectory: Option<TrajectorySpec>,
    /// Increases with every trajectory upload or start.
    #[serde(default)]
    trajectory_revision: u64,
    plan: Option<Plan>,
    /// A new plan must be built at the next observation (mode change, arming,
    /// mission change, deserialisation).
    #[serde(default = "yes")]
    replan: bool,
    failsafes: Failsafes,
    /// The estimate has been usable at least once since start.
    #[serde(default)]
    nav_was_usable: bool,
    /// Vehicle time of the last ground-station heartbeat, s.
    last_gcs_s: Option<f64>,
    /// When the last periodic "PreArm:" text went out, s.
    #[serde(default)]
    last_prearm_report_s: Option<f64>,
    /// Fence breaches since start, and the time of the latest, s (FENCE_STATUS).
    #[serde(default)]
    fence_breaches: (u16, Option<f64>),
    telemetry: Telemetry,
    events: EventLog,
    /// Number of mission uploads accepted (MISSION_CURRENT.mission_id style).
    mission_version: u32,
    /// Identification manoeuvres running (GUIDED, open loop in thrust).
    #[serde(default)]
    ident: Option<IdentSequence>,
    /// This tick's open-loop command of `ident`.
    #[serde(default)]
    ident_command: Option<IdentCommand>,
    /// Since when the battery has been below BATT_LOW_VOLT, s.
    batt_low_since_s: Option<f64>,
    /// The kill-switch state last reported (for the change messages).
    kill_switch_seen: Option<bool>,
}

fn yes() -> bool {
    true
}

impl Vehicle {
    /// A disarmed vehicle in MANUAL with `origin` as local frame origin and
    /// home, parameters `params` (validated against `model` on every change).
    pub fn new(origin: GeoPoint, params: Params, model: VesselParams) -> Self {
        let params_invalid = params.validate(&model).err().map(|e| e.to_string());
        Self {
            mode: Mode::Manual,
            armed: false,
            params,
            params_invalid,
            model,
            origin,
            home: origin,
            mission: Vec::new(),
            fence_items: Vec::new(),
            rally_items: Vec::new(),
            fence: Fence::default(),
            run: MissionRun::default(),
            speed_override_m_s: None,
            guided_target_m: None,
            guided_vel: None,
            guided_speed_m_s: None,
            manual: None,
            pending_trajectory: None,
            active_trajectory: None,
            trajectory_revision: 0,
            plan: None,
            replan: true,
            failsafes: Failsafes::default(),
            nav_was_usable: false,
            last_gcs_s: None,
            last_prearm_report_s: None,
            fence_breaches: (0, None),
            telemetry: Telemetry::default(),
            events: EventLog::default(),
            mission_version: 0,
            ident: None,
            ident_command: None,
            batt_low_since_s: None,
            kill_switch_seen: None,
        }
    }

    fn say(&mut self, t_s: f64, severity: Severity, text: impl Into<String>) {
        self.events.push(
            t_s,
            EventKind::StatusText {
                severity,
                text: text.into(),
            },
        );
    }

    /// Forwards a text from the motor/sensor board to the ground stations,
    /// prefixed `board: `.
    pub fn board_text(&mut self, t_s: f64, severity: Severity, text: &str) {
        self.say(t_s, severity, format!("board: {text}"));
    }

    /// Current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// True while armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Local frame origin.
    pub fn origin(&self) -> GeoPoint {
        self.origin
    }

    /// Home position (RTL target).
    pub fn home(&self) -> GeoPoint {
        self.home
    }

    /// Home in local [north, east] metres.
    pub fn home_ne_m(&self) -> Vector2<f64> {
        deps::to_ne(&self.origin, &self.home).unwrap_or_default()
    }

    /// Active failsafes.
    pub fn failsafes(&self) -> Failsafes {
        self.failsafes
    }

    /// The geofence built from the FENCE mission.
    pub fn fence(&self) -> &Fence {
        &self.fence
    }

    /// Latest telemetry snapshot.
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// Events after `cursor` and the new cursor (see [`EventLog::since`]).
    pub fn events_since(&self, cursor: u64) -> (Vec<Event>, u64) {
        self.events.since(cursor)
    }

    /// Sequence number of the newest event.
    pub fn latest_event_seq(&self) -> u64 {
        self.events.latest_seq()
    }

    /// Adds a STATUSTEXT event from a front end (e.g. a refusal it decided itself).
    pub fn announce(&mut self, t_s: f64, severity: Severity, text: impl Into<String>) {
        self.say(t_s, severity, text);
    }

    /// The active plan (for the dashboard).
    pub fn plan(&self) -> Option<&Plan> {
        self.plan.as_ref()
    }

    /// DO_SET_HOME: `None` = the current position estimate.
    pub fn set_home(&mut self, t_s: f64, home: Option<GeoPoint>) -> Result<(), VehicleError> {
        let h = match home {
            Some(h) => {
                if let Err(e) = h.validate() {
                    return Err(VehicleError::Denied(format!("home: {e}")));
                }
                h
            }
            None => self
                .telemetry
                .position_geo
                .ok_or_else(|| VehicleError::NotNow("no position estimate for home".into()))?,
        };
        self.home = h;
        if self.mode == Mode::Rtl {
            self.replan = true;
        }
        self.say(
            t_s,
            Severity::Info,
            format!("Home set to {:.7}, {:.7}", h.lat_deg, h.lon_deg),
        );
        Ok(())
    }

    /// DO_CHANGE_SPEED: speed for AUTO, RTL and GUIDED paths, m/s, within
    /// (0, SPEED_MAX]; -1 = no change, -2 = back to WP_SPEED (the command's
    /// definition); other negative values are refused.
    pub fn change_speed(&mut self, t_s: f64, speed_m_s: f64) -> Result<(), VehicleError> {
        if !speed_m_s.is_finite() {
            return Err(VehicleError::Denied(format!("speed {speed_m_s} invalid")));
        }
        if speed_m_s == -1.0 {
            return Ok(());
        }
        if speed_m_s == -2.0 {
            self.speed_override_m_s = None;
        } else if speed_m_s < 0.0 {
            return Err(VehicleError::Denied(format!(
                "speed {speed_m_s} invalid: -1 = no change, -2 = default"
            )));
        } else if speed_m_s == 0.0 {
            return Err(VehicleError::Denied(
                "speed 0 m/s: use HOLD or LOITER".into(),
            ));
        } else {
            let max = self.params.mission.speed_max_m_s;
            if speed_m_s > max {
                return Err(VehicleError::Denied(format!(
                    "speed {speed_m_s:.2} m/s above SPEED_MAX {max:.2} m/s"
                )));
            }
            self.speed_override_m_s = Some(speed_m_s);
        }
        self.replan = true;
        self.say(
            t_s,
            Severity::Info,
            format!("Speed {:.2} m/s", self.path_speed_m_s()),
        );
        Ok(())
    }

    fn path_speed_m_s(&self) -> f64 {
        self.speed_override_m_s
            .unwrap_or(self.params.mission.wp_speed_m_s)
    }

    /// The reference the controller tracks at `t_s`; `None` means motors
    /// neutral (disarmed, MANUAL, HOLD, board or sensor failsafe, or no plan
    /// yet) or open loop (identification manoeuvres, [`Vehicle::ident_command`]).
    pub fn reference_at(&self, t_s: f64) -> Option<RefSample> {
        if self.ident.is_some()
            || !self.armed
            || !self.mode.is_autonomous()
            || self.failsafes.board
            || self.failsafes.sensors
        {
            return None;
        }
        let plan = self.plan.as_ref()?;
        let r = plan.reference.as_ref()?;
        Some(r.sample(t_s - plan.t0_s))
    }

    /// Takes one tick's observation: updates telemetry, evaluates failsafes,
    /// advances the mission and (re)builds the plan when needed.
    pub fn observe(&mut self, t_s: f64, obs: &Observation) {
        let mut obs = *obs;
        if let Some(s) = obs.estimate
            && !s.is_finite()
        {
            obs.estimate = None;
            obs.nav.health = None;
        }
        self.telemetry.t_s = t_s;
        self.telemetry.observation = obs;
        self.telemetry.position_geo = obs
            .estimate
            .and_then(|s| deps::from_ne(&self.origin, s.position()));
        if let Some(s) = obs.estimate {
            let v = s.velocity_ne();
            self.telemetry.ground_speed_m_s = v.norm();
            self.telemetry.course_rad = v.y.atan2(v.x);
        }
        self.update_failsafes(t_s);
        self.report_prearm(t_s);
        self.expire_guided_velocity(t_s);
        self.step_ident(t_s);
        if self.replan || self.plan.as_ref().is_some_and(|p| p.reference.is_none()) {
            self.build_plan(t_s);
        }
        self.step_pursuit(t_s);
        self.advance_mission(t_s);
        self.telemetry.reference = self.reference_at(t_s);
    }
}

/// A vehicle shared by the control loop, the MAVLink service and the REST
/// API (std mutex: every critical section is short and never awaits).
#[derive(Clone, Debug)]
pub struct VehicleHandle(Arc<Mutex<Vehicle>>);

impl VehicleHandle {
    /// Wraps a vehicle.
    pub fn new(vehicle: Vehicle) -> Self {
        Self(Arc::new(Mutex::new(vehicle)))
    }

    /// Locks the vehicle. A panic in another holder poisons the mutex; the
    /// vehicle state is still consistent (every method leaves it so), so the
    /// poison is cleared rather than propagated.
    pub fn lock(&self) -> MutexGuard<'_, Vehicle> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Runs `f` with the vehicle locked.
    pub fn with<R>(&self, f: impl FnOnce(&mut Vehicle) -> R) -> R {
        f(&mut self.lock())
    }
}

#[cfg(test)]
mod tests;
