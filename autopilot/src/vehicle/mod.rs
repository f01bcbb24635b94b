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

use std::sync::{Arc, Mutex, MutexGuard};

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use deps::GeoPoint;
pub use events::{Event, EventKind, EventLog, Severity};
pub use fence::{Fence, Zone};
pub use mission::{MissionError, MissionItem, MissionType};
pub use mode::Mode;

use crate::VesselState;
use crate::guidance::{GuidanceError, Limits, RefSample, Reference, TrajectorySpec};
use crate::ident::{IdentCommand, IdentSequence};
use crate::model::VesselParams;
use crate::nav::{InitStage, NavEstimate, NavHealth, NavInput};
use crate::params::{FailsafeAction, FenceAction, GcsFailsafe, ParamError, Params};
use deps::HoldPoint;
use mission::cmd;

/// Largest distance of a mission item or target from the local origin, m
/// (the flat-earth frame's range, [`crate::geo::to_global`]).
pub const MAX_RANGE_M: f64 = 100_000.0;

/// ArduPilot's force-arm / force-disarm magic number (COMPONENT_ARM_DISARM param2).
pub const FORCE_ARM_MAGIC: f32 = 21196.0;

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

/// Why a parameter set was refused (PARAM_SET answers the old value).
#[derive(Clone, Debug, PartialEq, Error)]
#[error("{error}")]
pub struct ParamRefusal {
    /// Parameter name as asked.
    pub name: String,
    /// The value kept (`None` for an unknown name).
    pub old_value: Option<f32>,
    /// The value asked for.
    pub value: f32,
    /// The validation's verdict, naming the parameter, bound and value.
    pub error: ParamError,
}

/// Pre-arm refusal while a single-antenna GNSS has not aligned the heading
/// (`crate::nav`, "Heading": only a forward speed-up under own thrust
/// aligns it, never drift, and a disarmed boat has no thrust).
pub const HEADING_NOT_ALIGNED: &str = "heading not aligned: single-antenna GNSS needs forward motion \
     under thrust; drift in a current does not align it: use a dual-antenna receiver";

/// The estimator's report as the vehicle reads it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NavStatus {
    /// The estimator's verdict ([`crate::nav::Estimator::health`]); `None`
    /// before the estimator reported anything.
    pub health: Option<NavHealth>,
    /// Position std along the worst axis, 1 sigma, m
    /// ([`crate::nav::NavEstimate::position_std_m`]).
    pub position_std_m: Option<f64>,
}

impl NavStatus {
    /// From the estimator's health and (if any) its estimate.
    pub fn from_nav(health: NavHealth, estimate: Option<&NavEstimate>) -> Self {
        Self {
            health: Some(health),
            position_std_m: estimate.map(|e| e.position_std_m),
        }
    }

    /// A healthy report with position std `position_std_m` (tests, replays).
    pub fn ok(position_std_m: f64) -> Self {
        Self {
            health: Some(NavHealth::Ok),
            position_std_m: Some(position_std_m),
        }
    }

    /// Good enough to arm on: [`NavHealth::Ok`].
    pub fn arm_ok(&self) -> bool {
        matches!(self.health, Some(NavHealth::Ok))
    }

    /// Good enough to steer by: Ok or dead reckoning within the limits.
    pub fn usable(&self) -> bool {
        matches!(
            self.health,
            Some(NavHealth::Ok | NavHealth::DeadReckoning { .. })
        )
    }

    /// IMU samples arriving.
    pub fn imu_ok(&self) -> bool {
        !matches!(
            self.health,
            None | Some(
                NavHealth::Initialising {
                    waiting_for: InitStage::Imu
                } | NavHealth::Stale {
                    input: NavInput::Imu,
                    ..
                }
            )
        )
    }

    /// GNSS fixes arriving and fused.
    pub fn gnss_ok(&self) -> bool {
        matches!(
            self.health,
            Some(
                NavHealth::Ok
                    | NavHealth::Initialising {
                        waiting_for: InitStage::Heading
                    }
            )
        )
    }
}

/// What the control loop observed in one tick.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// State estimate of the CG (`None` when the estimator has none).
    pub estimate: Option<VesselState>,
    /// Estimator report.
    pub nav: NavStatus,
    /// The motor/sensor board is talking (heartbeats and sensor frames fresh).
    pub board_alive: bool,
    /// Thrusts commanded [left, right], N.
    pub thrust_n: [f64; 2],
    /// Body-frame tracking error of the controlled point, m.
    pub tracking_error_m: Option<Vector2<f64>>,
    /// Disturbance estimate [surge N, sway N, yaw N m].
    pub disturbance_n: Option<Vector3<f64>>,
    /// Desired Hamiltonian H_d (eq. 40), J.
    pub hd_j: Option<f64>,
    /// The plant (SITL) or a bumper reported a collision with the shore this tick.
    pub collision: bool,
    /// The board's hardware kill switch: `Some(true)` closed (thrusters may
    /// run), `Some(false)` open (the board keeps them stopped), `None` not reported.
    pub kill_switch: Option<bool>,
    /// The board's battery monitor (`None`: not reported).
    pub battery: Option<Battery>,
}

/// The battery as the board measures it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Battery {
    /// Pack voltage, V.
    pub voltage_v: f64,
    /// Current drawn, A (`None`: not measured).
    pub current_a: Option<f64>,
    /// Charge consumed, mAh (`None`: not measured).
    pub consumed_mah: Option<f64>,
    /// State of charge, % (`None`: not estimated).
    pub remaining_pct: Option<u8>,
}

/// Active failsafes, each a reason the vehicle left its commanded behaviour.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Failsafes {
    /// Ground-station heartbeats stopped for longer than FS_TIMEOUT.
    pub gcs: bool,
    /// The board stopped talking: motors neutral at once.
    pub board: bool,
    /// IMU or estimator lost: motors neutral at once.
    pub sensors: bool,
    /// Position uncertainty above FS_EKF_THRESH.
    pub ekf: bool,
    /// Outside the geofence (or within FENCE_MARGIN of it).
    pub fence: bool,
    /// Collided with the shore.
    pub collision: bool,
    /// Battery below BATT_LOW_VOLT for BATT_LOW_TIMER (latched while armed).
    pub battery: bool,
}

impl Failsafes {
    /// True when any failsafe is active.
    pub fn any(&self) -> bool {
        self.gcs
            || self.board
            || self.sensors
            || self.ekf
            || self.fence
            || self.collision
            || self.battery
    }
}

/// MAVLink MAV_STATE for HEARTBEAT.system_status.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SystemState {
    /// Disarmed and no failsafe (MAV_STATE_STANDBY 3).
    Standby,
    /// Armed (MAV_STATE_ACTIVE 4).
    Active,
    /// A failsafe is active (MAV_STATE_CRITICAL 5).
    Critical,
}

/// Sensor presence and health for SYS_STATUS.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SensorHealth {
    /// IMU (gyro, accelerometer) healthy.
    pub imu: bool,
    /// GNSS healthy.
    pub gnss: bool,
    /// Estimator (AHRS/EKF) healthy and within FS_EKF_THRESH.
    pub estimator: bool,
    /// Motor outputs: the board is alive.
    pub motors: bool,
    /// Geofence enabled.
    pub fence_enabled: bool,
    /// Geofence not breached.
    pub fence_ok: bool,
    /// All arming checks pass (or armed).
    pub prearm_ok: bool,
}

/// Everything a front end shows about the vehicle's condition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VehicleStatus {
    /// Current mode.
    pub mode: Mode,
    /// Armed.
    pub armed: bool,
    /// Active failsafes.
    pub failsafes: Failsafes,
    /// For HEARTBEAT.system_status.
    pub system_state: SystemState,
    /// For SYS_STATUS.
    pub sensors: SensorHealth,
    /// The first failing arming check, if any.
    pub prearm_failure: Option<String>,
}

/// MISSION_CURRENT.mission_state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionState {
    /// No mission uploaded (MISSION_STATE_NO_MISSION 1).
    #[default]
    NoMission,
    /// Uploaded, not started (2).
    NotStarted,
    /// Executing in AUTO (3).
    Active,
    /// Started, currently not in AUTO (4).
    Paused,
    /// All items done (5).
    Complete,
}

/// Mission progress for MISSION_CURRENT.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissionProgress {
    /// Current item.
    pub current_seq: u16,
    /// Items in the mission.
    pub total: u16,
    /// State.
    pub state: MissionState,
}

/// Snapshot of the latest tick for telemetry.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Vehicle time of the last observation, s.
    pub t_s: f64,
    /// Latest observation.
    pub observation: Observation,
    /// Estimated position as latitude/longitude (`None` without estimate).
    pub position_geo: Option<GeoPoint>,
    /// Reference the loop was given at the last tick.
    pub reference: Option<RefSample>,
    /// Speed over ground of the estimate, m/s.
    pub ground_speed_m_s: f64,
    /// Course over ground, rad (north = 0, clockwise).
    pub course_rad: f64,
}

/// What the current reference is doing (serialisable description; the built
/// reference is rebuilt from it when needed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlanKind {
    /// Station keeping at a point.
    Hold {
        /// Point [north, east], m.
        point_m: Vector2<f64>,
    },
    /// Tracking a trajectory uploaded over the REST API, in AUTO.
    Trajectory {
        /// The spec (built against the origin and [`Vehicle::trajectory_limits`]).
        spec: TrajectorySpec,
    },
    /// Following a smooth path through targets.
    Path {
        /// Start [north, east], m.
        start_m: Vector2<f64>,
        /// The targets in order.
        targets: Vec<PathTarget>,
    },
}

/// One target of a path.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PathTarget {
    /// Position [north, east], m.
    pub pos_m: Vector2<f64>,
    /// The mission item it belongs to (`None` for RTL and GUIDED).
    pub seq: Option<u16>,
    /// Cruise speed of the leg ending here, m/s.
    pub speed_m_s: f64,
}

/// The active plan: what the reference is and when it started.
#[derive(Serialize, Deserialize)]
pub struct Plan {
    /// Description.
    pub kind: PlanKind,
    /// Vehicle time at which the reference's t = 0 is, s.
    pub t0_s: f64,
    /// Absolute reach time of each target, s.
    pub reach_s: Vec<f64>,
    /// Index of the next target not yet reached.
    pub next: usize,
    /// The built reference (rebuilt from `kind` after deserialisation).
    #[serde(skip)]
    reference: Option<Box<dyn Reference>>,
}

impl Plan {
    /// The reference sample at vehicle time `t_s` (`None` until rebuilt).
    pub fn sample(&self, t_s: f64) -> Option<RefSample> {
        self.reference.as_ref().map(|r| r.sample(t_s - self.t0_s))
    }

    /// The built reference, for previews.
    pub fn reference(&self) -> Option<&dyn Reference> {
        self.reference.as_deref()
    }
}

impl std::fmt::Debug for Plan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Plan")
            .field("kind", &self.kind)
            .field("t0_s", &self.t0_s)
            .field("next", &self.next)
            .finish()
    }
}

/// Mission execution state in AUTO.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct MissionRun {
    current: u16,
    started: bool,
    complete: bool,
    /// Station keeping at a loiter item until this time (`Some(inf)` = unlimited).
    loiter_until_s: Option<f64>,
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
            pending_trajectory: None,
            active_trajectory: None,
            trajectory_revision: 0,
            plan: None,
            replan: true,
            failsafes: Failsafes::default(),
            nav_was_usable: false,
            last_gcs_s: None,
            telemetry: Telemetry::default(),
            events: EventLog::default(),
            mission_version: 0,
            ident: None,
            ident_command: None,
            batt_low_since_s: None,
            kill_switch_seen: None,
        }
    }

    // ----- small accessors -------------------------------------------------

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

    // ----- parameters ------------------------------------------------------

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The vessel model the parameters are validated against.
    pub fn model(&self) -> &VesselParams {
        &self.model
    }

    /// Every parameter, MAVLink name and REAL32 value, in the schema's
    /// order (the MAVLink param_index).
    pub fn param_list(&self) -> Vec<(&'static str, f32)> {
        crate::params::specs()
            .map(|s| (s.name, self.params.get_f32(s.name).unwrap_or(0.0)))
            .collect()
    }

    /// One parameter's value.
    pub fn param_get(&self, name: &str) -> Option<f32> {
        self.params.get_f32(name)
    }

    /// Sets a parameter through the one validation ([`Params::set`]).
    /// Returns every parameter that changed (IDA_KD1 and IDA_KD2 move
    /// together); a refusal keeps the old value, is announced by STATUSTEXT
    /// and returned.
    pub fn param_set(
        &mut self,
        t_s: f64,
        name: &str,
        value: f32,
    ) -> Result<Vec<(&'static str, f32)>, ParamRefusal> {
        match self.params.set_f32(name, value, &self.model) {
            Ok(changed) => {
                // Params::set validated the whole set.
                self.params_invalid = None;
                if name.starts_with("WP_") || name == "SPEED_MAX" {
                    self.replan = self.replan || self.mode.is_autonomous();
                }
                Ok(changed.into_iter().map(|(n, v)| (n, v as f32)).collect())
            }
            Err(error) => {
                let r = ParamRefusal {
                    name: name.to_string(),
                    old_value: self.params.get_f32(name),
                    value,
                    error,
                };
                self.say(t_s, Severity::Error, format!("Param refused: {}", r.error));
                Err(r)
            }
        }
    }

    /// Replaces the whole parameter set (REST `PUT /api/gains`) after the
    /// one validation; on refusal nothing changes.
    pub fn replace_params(&mut self, t_s: f64, params: Params) -> Result<(), ParamError> {
        params.validate(&self.model)?;
        self.params = params;
        self.params_invalid = None;
        self.replan = self.replan || self.mode.is_autonomous();
        self.say(t_s, Severity::Info, "Parameters replaced");
        Ok(())
    }

    // ----- arming ----------------------------------------------------------

    /// The first failing arming check (`None` when all pass).
    pub fn prearm_failure(&self) -> Option<String> {
        let obs = &self.telemetry.observation;
        if self.params.arming_check == 0 {
            return None; // ARMING_CHECK = 0: checks disabled, as ArduPilot
        }
        if !obs.board_alive {
            return Some("board not responding".into());
        }
        if obs.kill_switch == Some(false) {
            return Some("kill switch off (the board keeps the thrusters stopped)".into());
        }
        let low = self.params.failsafe.batt_low_volt_v;
        if let Some(b) = obs.battery
            && low > 0.0
            && b.voltage_v < low
        {
            return Some(format!(
                "battery {:.2} V below BATT_LOW_VOLT {low:.2} V",
                b.voltage_v
            ));
        }
        if !obs.nav.imu_ok() {
            return Some("IMU not healthy".into());
        }
        if obs.nav.health
            == Some(NavHealth::Initialising {
                waiting_for: InitStage::Heading,
            })
        {
            return Some(HEADING_NOT_ALIGNED.into());
        }
        if !obs.nav.arm_ok() || obs.estimate.is_none() {
            return Some(match obs.nav.health {
                Some(h) if !h.is_ok() => format!("estimator not healthy: {h}"),
                _ => "estimator not healthy".into(),
            });
        }
        if let Some(std) = obs.nav.position_std_m
            && std > self.params.failsafe.ekf_thresh_m
        {
            return Some(format!(
                "position uncertainty {std:.2} m above FS_EKF_THRESH {:.2} m",
                self.params.failsafe.ekf_thresh_m
            ));
        }
        if let Some(e) = &self.params_invalid {
            return Some(format!("gains invalid: {e}"));
        }
        if self.mode == Mode::Auto
            && self.active_trajectory.is_none()
            && !self.mission.iter().any(MissionItem::is_nav)
        {
            return Some("AUTO needs a mission with a waypoint".into());
        }
        if self.params.fence.enable
            && let Some(pos) = obs.estimate.map(|s| s.position())
            && self.fence.breached(pos, 0.0)
        {
            return Some("outside the geofence".into());
        }
        if self.failsafes.board || self.failsafes.sensors {
            return Some("failsafe active".into());
        }
        None
    }

    /// Arms after the checks (skipped when `force`, ArduPilot's 21196).
    pub fn arm(&mut self, t_s: f64, force: bool) -> Result<(), VehicleError> {
        if self.armed {
            return Ok(());
        }
        if !force && let Some(reason) = self.prearm_failure() {
            let e = VehicleError::PreArm(reason);
            self.say(t_s, Severity::Critical, e.to_string());
            return Err(e);
        }
        self.armed = true;
        self.replan = true;
        self.say(
            t_s,
            Severity::Info,
            if force {
                "Arming motors (forced)"
            } else {
                "Arming motors"
            },
        );
        Ok(())
    }

    /// Disarms: motors neutral. Always allowed on a boat (no "landed" check);
    /// `force` is accepted for symmetry with ArduPilot's force-disarm.
    pub fn disarm(&mut self, t_s: f64, _force: bool) -> Result<(), VehicleError> {
        if self.armed {
            self.stop_ident(t_s, "disarmed");
            self.armed = false;
            self.plan = None;
            self.say(t_s, Severity::Info, "Disarming motors");
        }
        Ok(())
    }

    // ----- modes -----------------------------------------------------------

    fn position_ok(&self) -> bool {
        let o = &self.telemetry.observation;
        o.estimate.is_some() && o.nav.usable()
    }

    /// Changes mode. Autonomous modes need a position estimate; AUTO needs a
    /// mission with a waypoint.
    pub fn set_mode(&mut self, t_s: f64, mode: Mode) -> Result<(), VehicleError> {
        if mode.is_autonomous() && !self.position_ok() {
            let e = VehicleError::NotNow(format!(
                "Mode change to {} failed: no position estimate",
                mode.name()
            ));
            self.say(t_s, Severity::Error, e.to_string());
            return Err(e);
        }
        if mode == Mode::Auto
            && self.active_trajectory.is_none()
            && !self.mission.iter().any(MissionItem::is_nav)
        {
            let e = VehicleError::Denied("Mode change to AUTO failed: no mission".into());
            self.say(t_s, Severity::Error, e.to_string());
            return Err(e);
        }
        self.enter_mode(t_s, mode);
        Ok(())
    }

    fn enter_mode(&mut self, t_s: f64, mode: Mode) {
        // Any mode change, even to GUIDED again, stops the manoeuvres.
        self.stop_ident(t_s, "mode change");
        if mode == Mode::Guided && self.mode != Mode::Guided {
            self.guided_target_m = None;
        }
        if mode == Mode::Auto && self.mode != Mode::Auto && self.run.complete {
            // Re-entering AUTO after completion restarts the mission.
            self.run = MissionRun::default();
        }
        if mode != self.mode {
            self.say(t_s, Severity::Info, format!("Mode {}", mode.name()));
        }
        self.mode = mode;
        self.plan = None;
        self.replan = true;
    }

    /// MISSION_START: AUTO from the first item (or `first` when given).
    pub fn start_mission(&mut self, t_s: f64, first: Option<u16>) -> Result<(), VehicleError> {
        self.active_trajectory = None;
        if let Some(seq) = first {
            self.set_current(t_s, seq)?;
        } else {
            self.run = MissionRun::default();
        }
        self.set_mode(t_s, Mode::Auto)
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
    /// (0, WP_SPEED's upper bound]; negative = back to WP_SPEED.
    pub fn change_speed(&mut self, t_s: f64, speed_m_s: f64) -> Result<(), VehicleError> {
        if !speed_m_s.is_finite() {
            return Err(VehicleError::Denied(format!("speed {speed_m_s} invalid")));
        }
        if speed_m_s < 0.0 {
            self.speed_override_m_s = None;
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

    /// GUIDED go-to (DO_REPOSITION, SET_POSITION_TARGET_GLOBAL_INT). Switches
    /// to GUIDED when `switch_mode` (DO_REPOSITION's MAV_DO_REPOSITION_FLAGS_CHANGE_MODE);
    /// otherwise only accepted in GUIDED.
    pub fn guided_goto(
        &mut self,
        t_s: f64,
        target: GeoPoint,
        switch_mode: bool,
    ) -> Result<(), VehicleError> {
        if let Err(e) = target.validate() {
            return Err(VehicleError::Denied(format!("target: {e}")));
        }
        // A new target ends the manoeuvres (they fly no target).
        self.stop_ident(t_s, "new GUIDED target");
        if self.mode != Mode::Guided {
            if !switch_mode {
                return Err(VehicleError::NotNow("not in GUIDED".into()));
            }
            self.set_mode(t_s, Mode::Guided)?;
        }
        let Some(ne) = deps::to_ne(&self.origin, &target).filter(|ne| ne.norm() <= MAX_RANGE_M)
        else {
            let e = VehicleError::Denied(format!(
                "target farther than {MAX_RANGE_M} m from the origin"
            ));
            self.say(t_s, Severity::Error, e.to_string());
            return Err(e);
        };
        if self.params.fence.enable && self.fence.breached(ne, 0.0) {
            let e = VehicleError::Denied("target outside the geofence".into());
            self.say(t_s, Severity::Error, e.to_string());
            return Err(e);
        }
        self.guided_target_m = Some(ne);
        self.replan = true;
        Ok(())
    }

    // ----- identification manoeuvres ---------------------------------------

    /// Starts the identification manoeuvres ([`crate::ident`], amplitudes
    /// IDENT_*): GUIDED, open loop in thrust, from here. Needs the vehicle
    /// armed, a position estimate and no failsafe. They end by themselves
    /// (then GUIDED station-keeps where they ended), or on any mode change,
    /// a new GUIDED target, disarming or any failsafe (motors neutral, or
    /// the failsafe's mode).
    pub fn start_ident(&mut self, t_s: f64) -> Result<(), VehicleError> {
        let refuse = |v: &mut Self, why: &str| {
            let e = VehicleError::NotNow(format!("Identification refused: {why}"));
            v.say(t_s, Severity::Error, e.to_string());
            Err(e)
        };
        if !self.armed {
            return refuse(self, "disarmed");
        }
        if !self.position_ok() {
            return refuse(self, "no position estimate");
        }
        if self.failsafes.any() {
            return refuse(self, "failsafe active");
        }
        self.enter_mode(t_s, Mode::Guided);
        self.ident = Some(IdentSequence::new(self.params.ident, t_s, &self.model));
        self.say(t_s, Severity::Info, "Identification manoeuvres started");
        Ok(())
    }

    /// True while the identification manoeuvres run.
    pub fn ident_active(&self) -> bool {
        self.ident.is_some()
    }

    /// This tick's open-loop thrust of the identification manoeuvres
    /// (None: not running, or motors must be neutral).
    pub fn ident_command(&self) -> Option<IdentCommand> {
        if !self.armed || self.failsafes.board || self.failsafes.sensors {
            return None;
        }
        self.ident_command
    }

    fn stop_ident(&mut self, t_s: f64, why: &str) {
        if self.ident.take().is_some() {
            self.ident_command = None;
            self.say(
                t_s,
                Severity::Warning,
                format!("Identification stopped: {why}"),
            );
        }
    }

    /// One tick of the manoeuvres, after the failsafes.
    fn step_ident(&mut self, t_s: f64) {
        if self.ident.is_none() {
            return;
        }
        if self.failsafes.any() {
            self.stop_ident(t_s, "failsafe");
            return;
        }
        let psi_r = self
            .telemetry
            .observation
            .estimate
            .map(|s| (s.psi_rad, s.r_rad_s));
        self.ident_command = self.ident.as_mut().and_then(|q| q.step(t_s, psi_r));
        if self.ident_command.is_none() {
            self.ident = None;
            // GUIDED station-keeps where the manoeuvres ended.
            self.guided_target_m = None;
            self.plan = None;
            self.replan = true;
            self.say(t_s, Severity::Info, "Identification manoeuvres done");
        }
    }

    /// GCS heartbeat arrived (resets the GCS failsafe timer).
    pub fn gcs_heartbeat(&mut self, t_s: f64) {
        self.last_gcs_s = Some(t_s);
    }

    // ----- mission store ---------------------------------------------------

    /// The items of one list.
    pub fn mission(&self, mission_type: MissionType) -> &[MissionItem] {
        match mission_type {
            MissionType::Mission => &self.mission,
            MissionType::Fence => &self.fence_items,
            MissionType::Rally => &self.rally_items,
        }
    }

    /// Checks one incoming item (used by the upload protocol per item).
    pub fn check_mission_item(
        &self,
        seq: u16,
        item: &MissionItem,
        mission_type: MissionType,
    ) -> Result<(), MissionError> {
        mission::check_item(seq, item, mission_type)
    }

    /// Replaces a whole list after checking it; on refusal nothing changes.
    pub fn replace_mission(
        &mut self,
        t_s: f64,
        mission_type: MissionType,
        items: Vec<MissionItem>,
    ) -> Result<(), MissionError> {
        if mission_type == MissionType::Rally && !items.is_empty() {
            return Err(MissionError::UnsupportedCommand {
                seq: 0,
                command: items[0].command,
                mission_type,
            });
        }
        mission::check_list(&items, mission_type)?;
        self.check_range(&items)?;
        let n = items.len();
        match mission_type {
            MissionType::Mission => {
                self.active_trajectory = None;
                self.mission = items;
                self.run = MissionRun::default();
                self.mission_version = self.mission_version.wrapping_add(1);
                if self.mode == Mode::Auto {
                    self.replan = true;
                }
            }
            MissionType::Fence => {
                let origin = self.origin;
                self.fence = mission::build_fence(&items, |lat, lon| {
                    deps::to_ne(&origin, &GeoPoint::new(lat, lon, 0.0)).unwrap_or_default()
                });
                self.fence_items = items;
            }
            MissionType::Rally => self.rally_items = items,
        }
        self.say(
            t_s,
            Severity::Info,
            format!("{mission_type:?} received: {n} items"),
        );
        Ok(())
    }

    /// Every positioned item must map into the local frame within [`MAX_RANGE_M`].
    fn check_range(&self, items: &[MissionItem]) -> Result<(), MissionError> {
        for (i, it) in items.iter().enumerate() {
            if it.x == 0 && it.y == 0 {
                continue; // items without a position (checked per item)
            }
            let p = GeoPoint::new(it.lat_deg(), it.lon_deg(), 0.0);
            if deps::to_ne(&self.origin, &p).is_none_or(|ne| ne.norm() > MAX_RANGE_M) {
                return Err(MissionError::InvalidParam {
                    seq: i as u16,
                    param: 5,
                    value: it.lat_deg(),
                    reason: "position farther than 100 km from the origin",
                });
            }
        }
        Ok(())
    }

    /// MISSION_CLEAR_ALL for one list.
    pub fn clear_mission(&mut self, t_s: f64, mission_type: MissionType) {
        // An empty list always passes the checks.
        let _ = self.replace_mission(t_s, mission_type, Vec::new());
        if mission_type == MissionType::Mission && self.mode == Mode::Auto {
            // ArduPilot holds position when the mission disappears under it.
            self.enter_mode(t_s, Mode::Loiter);
        }
    }

    /// MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT.
    pub fn set_current(&mut self, t_s: f64, seq: u16) -> Result<(), VehicleError> {
        if usize::from(seq) >= self.mission.len() {
            return Err(MissionError::InvalidSequence {
                seq,
                count: self.mission.len(),
            }
            .into());
        }
        self.active_trajectory = None;
        self.run = MissionRun {
            current: seq,
            started: self.run.started,
            complete: false,
            loiter_until_s: None,
        };
        if self.mode == Mode::Auto {
            self.replan = true;
        }
        self.say(t_s, Severity::Info, format!("Mission current item {seq}"));
        Ok(())
    }

    /// Mission progress for MISSION_CURRENT.
    pub fn mission_progress(&self) -> MissionProgress {
        let total = self.mission.len() as u16;
        let state = if total == 0 {
            MissionState::NoMission
        } else if self.run.complete {
            MissionState::Complete
        } else if !self.run.started {
            MissionState::NotStarted
        } else if self.mode == Mode::Auto && self.armed {
            MissionState::Active
        } else {
            MissionState::Paused
        };
        MissionProgress {
            current_seq: self.run.current.min(total.saturating_sub(1)),
            total,
            state,
        }
    }

    /// Number of accepted mission uploads (changes whenever the mission does).
    pub fn mission_version(&self) -> u32 {
        self.mission_version
    }

    // ----- REST trajectories -------------------------------------------------

    /// Speed and acceleration limits REST trajectories are checked against:
    /// SPEED_MAX and 80 % of the hull's acceleration ceiling
    /// ([`Limits::ceiling_of`]), leaving a control margin.
    pub fn trajectory_limits(&self) -> Limits {
        let ceiling = Limits::ceiling_of(&self.model);
        Limits {
            max_speed_m_s: self.params.mission.speed_max_m_s.min(ceiling.max_speed_m_s),
            max_accel_m_s2: 0.8 * ceiling.max_accel_m_s2,
        }
    }

    /// Validates `spec` against the origin and [`Self::trajectory_limits`]
    /// and stores it as pending; what is being tracked is not disturbed.
    pub fn upload_trajectory(
        &mut self,
        t_s: f64,
        spec: TrajectorySpec,
    ) -> Result<(), GuidanceError> {
        spec.build(&self.trajectory_limits(), Some(self.origin))?;
        self.say(
            t_s,
            Severity::Info,
            format!("Trajectory uploaded: {}", spec.kind()),
        );
        self.pending_trajectory = Some(spec);
        self.trajectory_revision += 1;
        Ok(())
    }

    /// Makes the pending trajectory the active one, t = 0 now, tracked in
    /// AUTO (switching to AUTO; needs a position estimate).
    pub fn start_trajectory(&mut self, t_s: f64) -> Result<(), VehicleError> {
        let Some(spec) = self.pending_trajectory.clone() else {
            return Err(VehicleError::Denied("no trajectory uploaded".into()));
        };
        if !self.position_ok() {
            let e = VehicleError::NotNow("trajectory start failed: no position estimate".into());
            self.say(t_s, Severity::Error, e.to_string());
            return Err(e);
        }
        self.pending_trajectory = None;
        self.active_trajectory = Some(spec);
        self.trajectory_revision += 1;
        self.enter_mode(t_s, Mode::Auto);
        self.say(t_s, Severity::Info, "Trajectory started");
        Ok(())
    }

    /// The uploaded, not yet started REST trajectory.
    pub fn pending_trajectory(&self) -> Option<&TrajectorySpec> {
        self.pending_trajectory.as_ref()
    }

    /// The started REST trajectory (tracked while in AUTO).
    pub fn active_trajectory(&self) -> Option<&TrajectorySpec> {
        self.active_trajectory.as_ref()
    }

    /// Increases with every trajectory upload or start.
    pub fn trajectory_revision(&self) -> u64 {
        self.trajectory_revision
    }

    // ----- status ----------------------------------------------------------

    /// Status for HEARTBEAT and SYS_STATUS.
    pub fn status(&self) -> VehicleStatus {
        let o = &self.telemetry.observation;
        let prearm_failure = if self.armed {
            None
        } else {
            self.prearm_failure()
        };
        let system_state = if self.failsafes.any() {
            SystemState::Critical
        } else if self.armed {
            SystemState::Active
        } else {
            SystemState::Standby
        };
        VehicleStatus {
            mode: self.mode,
            armed: self.armed,
            failsafes: self.failsafes,
            system_state,
            sensors: SensorHealth {
                imu: o.nav.imu_ok(),
                gnss: o.nav.gnss_ok(),
                estimator: o.nav.usable() && !self.failsafes.ekf,
                motors: o.board_alive && o.kill_switch != Some(false),
                fence_enabled: self.params.fence.enable,
                fence_ok: !self.failsafes.fence,
                prearm_ok: prearm_failure.is_none(),
            },
            prearm_failure,
        }
    }

    // ----- the loop ----------------------------------------------------------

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
        self.step_ident(t_s);
        if self.replan || self.plan.as_ref().is_some_and(|p| p.reference.is_none()) {
            self.build_plan(t_s);
        }
        self.advance_mission(t_s);
        self.telemetry.reference = self.reference_at(t_s);
    }

    fn update_failsafes(&mut self, t_s: f64) {
        let o = self.telemetry.observation;
        let pos = o.estimate.map(|s| s.position());
        let before = self.kill_switch_seen;
        if o.kill_switch.is_some() && o.kill_switch != before {
            self.kill_switch_seen = o.kill_switch;
            match o.kill_switch {
                Some(false) => self.say(
                    t_s,
                    Severity::Critical,
                    "Kill switch off: the board keeps the thrusters stopped",
                ),
                _ if before.is_some() => {
                    self.say(t_s, Severity::Notice, "Kill switch on: thrusters enabled")
                }
                _ => {}
            }
        }
        self.update_battery_failsafe(t_s);

        // Board lost: motors neutral at once (reference_at is None), then HOLD.
        let board = !o.board_alive;
        if board != self.failsafes.board {
            self.failsafes.board = board;
            if board {
                self.say(
                    t_s,
                    Severity::Critical,
                    "Failsafe: board lost, motors neutral",
                );
                if self.armed {
                    self.enter_mode(t_s, Mode::Hold);
                }
            } else {
                self.say(t_s, Severity::Info, "Board link restored");
            }
        }
        // Sensors lost (IMU or estimator unusable).
        // Sensor and EKF failsafes start once the estimate was usable
        // (before that, the arming checks keep the motors off).
        if o.nav.usable() && o.estimate.is_some() {
            self.nav_was_usable = true;
        }
        let sensors =
            self.nav_was_usable && o.board_alive && (!o.nav.imu_ok() || o.estimate.is_none());
        if sensors != self.failsafes.sensors {
            self.failsafes.sensors = sensors;
            if sensors {
                self.say(
                    t_s,
                    Severity::Critical,
                    "Failsafe: sensors lost, motors neutral",
                );
                if self.armed {
                    self.enter_mode(t_s, Mode::Hold);
                }
            } else {
                self.say(t_s, Severity::Info, "Sensors restored");
            }
        }
        // Estimate too uncertain (FS_EKF_THRESH as a 1-sigma position, m).
        let thresh = self.params.failsafe.ekf_thresh_m;
        let ekf = self.nav_was_usable
            && o.estimate.is_some()
            && o.nav.imu_ok()
            && (!o.nav.usable() || o.nav.position_std_m.is_none_or(|s| s > thresh));
        if ekf != self.failsafes.ekf {
            self.failsafes.ekf = ekf;
            if ekf {
                self.say(
                    t_s,
                    Severity::Critical,
                    format!("Failsafe: EKF position uncertainty above {thresh:.2} m, HOLD"),
                );
                if self.armed && self.mode.is_autonomous() {
                    self.enter_mode(t_s, Mode::Hold);
                }
            } else {
                self.say(t_s, Severity::Info, "EKF failsafe cleared");
            }
        }
        // Ground station lost (only after one was seen, as ArduPilot).
        let gcs_enable = self.params.failsafe.gcs_enable;
        let gcs = gcs_enable != GcsFailsafe::Disabled
            && self
                .last_gcs_s
                .is_some_and(|last| t_s - last > self.params.failsafe.timeout_s);
        if gcs != self.failsafes.gcs {
            self.failsafes.gcs = gcs;
            if gcs {
                let continue_auto =
                    gcs_enable == GcsFailsafe::EnabledContinueAuto && self.mode == Mode::Auto;
                if self.armed && !continue_auto {
                    let action = match self.params.failsafe.action {
                        FailsafeAction::None => None,
                        FailsafeAction::Rtl => Some(Mode::Rtl),
                        FailsafeAction::Hold => Some(Mode::Hold),
                    };
                    self.failsafe_action(t_s, "GCS", action);
                } else {
                    self.say(t_s, Severity::Critical, "Failsafe: GCS lost, continuing");
                }
            } else {
                self.say(t_s, Severity::Info, "GCS failsafe cleared");
            }
        }
        // Geofence.
        let fence = self.params.fence.enable
            && pos.is_some_and(|p| self.fence.breached(p, self.params.fence.margin_m));
        if fence != self.failsafes.fence {
            self.failsafes.fence = fence;
            if fence {
                if self.armed {
                    let action = match self.params.fence.action {
                        FenceAction::Report => None,
                        FenceAction::Rtl => Some(Mode::Rtl),
                        FenceAction::Hold => Some(Mode::Hold),
                    };
                    self.failsafe_action(t_s, "fence breach", action);
                } else {
                    self.say(t_s, Severity::Critical, "Fence breached");
                }
            } else {
                self.say(t_s, Severity::Info, "Fence breach cleared");
            }
        }
        // Shore collision: latched until disarm or a mode change by the user.
        if o.collision && !self.failsafes.collision {
            self.failsafes.collision = true;
            self.say(
                t_s,
                Severity::Critical,
                "Failsafe: collision, motors neutral, HOLD",
            );
            if self.armed {
                self.enter_mode(t_s, Mode::Hold);
            }
        } else if !o.collision
            && self.failsafes.collision
            && (!self.armed || self.mode != Mode::Hold)
        {
            self.failsafes.collision = false;
        }
    }

    /// Low battery (ArduPilot's BATT_LOW_VOLT, BATT_LOW_TIMER,
    /// BATT_FS_LOW_ACT): below the voltage for the timer's length. Latched
    /// while armed: the voltage recovers as soon as the thrust (and its sag)
    /// stops, which must not flap the failsafe.
    fn update_battery_failsafe(&mut self, t_s: f64) {
        let fs = self.params.failsafe;
        let volts = self.telemetry.observation.battery.map(|b| b.voltage_v);
        let low_now = fs.batt_low_volt_v > 0.0 && volts.is_some_and(|v| v < fs.batt_low_volt_v);
        if low_now {
            self.batt_low_since_s.get_or_insert(t_s);
        } else {
            self.batt_low_since_s = None;
        }
        let low = self
            .batt_low_since_s
            .is_some_and(|t0| t_s - t0 >= fs.batt_low_timer_s);
        if low && !self.failsafes.battery {
            self.failsafes.battery = true;
            let what = format!(
                "battery low {:.2} V < BATT_LOW_VOLT {:.2} V",
                volts.unwrap_or(f64::NAN),
                fs.batt_low_volt_v
            );
            if self.armed {
                let action = match fs.batt_fs_low_act {
                    FailsafeAction::None => None,
                    FailsafeAction::Rtl => Some(Mode::Rtl),
                    FailsafeAction::Hold => Some(Mode::Hold),
                };
                self.failsafe_action(t_s, &what, action);
            } else {
                self.say(t_s, Severity::Critical, format!("Failsafe: {what}"));
            }
        } else if self.failsafes.battery && !low_now && !self.armed {
            self.failsafes.battery = false;
            self.say(t_s, Severity::Info, "Battery failsafe cleared");
        }
    }

    /// ArduPilot Rover's FS_ACTION / FENCE_ACTION: 0 report only, 1 RTL,
    /// 2 Hold, 3 SmartRTL-or-RTL (= RTL here), 4 SmartRTL-or-Hold (= Hold).
    /// Takes a failsafe's action: `None` reports only.
    fn failsafe_action(&mut self, t_s: f64, what: &str, mode: Option<Mode>) {
        let name = match mode {
            Some(Mode::Rtl) => "RTL",
            Some(Mode::Hold) => "HOLD",
            _ => "report only",
        };
        self.say(t_s, Severity::Critical, format!("Failsafe: {what}, {name}"));
        if let Some(m) = mode {
            if m == Mode::Rtl && !self.position_ok() {
                self.enter_mode(t_s, Mode::Hold);
            } else if self.mode != m {
                self.enter_mode(t_s, m);
            }
        }
    }

    fn current_pos(&self) -> Option<Vector2<f64>> {
        self.telemetry.observation.estimate.map(|s| s.position())
    }

    /// Position where a new plan starts: the current reference point if one
    /// is being tracked (continuity of position), else the estimate.
    fn plan_start(&self, t_s: f64) -> Option<Vector2<f64>> {
        self.reference_at(t_s)
            .map(|r| r.pos_m)
            .or_else(|| self.current_pos())
    }

    fn set_plan(&mut self, t_s: f64, kind: PlanKind) {
        let accel = self.params.mission.wp_accel_m_s2;
        let built = match &kind {
            PlanKind::Hold { point_m } => Some((
                Box::new(HoldPoint(*point_m)) as Box<dyn Reference>,
                Vec::new(),
            )),
            PlanKind::Trajectory { spec } => spec
                .build(&self.trajectory_limits(), Some(self.origin))
                .ok()
                .map(|r| (r, Vec::new())),
            PlanKind::Path { start_m, targets } => {
                let pts: Vec<Vector2<f64>> = targets.iter().map(|t| t.pos_m).collect();
                let speeds: Vec<f64> = targets.iter().map(|t| t.speed_m_s).collect();
                deps::build_path(*start_m, &pts, &speeds, accel).map(|r| {
                    // One reach time per input point, the start first.
                    let reach = r
                        .waypoint_times_s()
                        .iter()
                        .skip(1)
                        .map(|t| t + t_s)
                        .collect();
                    (r, reach)
                })
            }
        };
        let (kind, (reference, reach_s)) = match built {
            Some(b) => (kind, b),
            None => {
                // Every target on the start: nothing to drive, all reached now.
                let (p, n) = match &kind {
                    PlanKind::Path { targets, start_m } => {
                        (targets.last().map_or(*start_m, |t| t.pos_m), targets.len())
                    }
                    PlanKind::Hold { point_m } => (*point_m, 0),
                    PlanKind::Trajectory { .. } => (self.current_pos().unwrap_or_default(), 0),
                };
                (
                    kind,
                    (Box::new(HoldPoint(p)) as Box<dyn Reference>, vec![t_s; n]),
                )
            }
        };
        self.plan = Some(Plan {
            kind,
            t0_s: t_s,
            reach_s,
            next: 0,
            reference: Some(reference),
        });
    }

    fn build_plan(&mut self, t_s: f64) {
        if !self.armed || !self.mode.is_autonomous() {
            self.plan = None;
            // Plan when armed (AUTO waits for arming, as ArduPilot Rover).
            self.replan = self.mode.is_autonomous();
            return;
        }
        // A deserialised plan: rebuild its reference with the same origin in time.
        if !self.replan
            && let Some(p) = self.plan.take()
        {
            let (kind, t0, next) = (p.kind, p.t0_s, p.next);
            self.set_plan(t0, kind);
            if let Some(np) = self.plan.as_mut() {
                np.next = next;
            }
            return;
        }
        let Some(start) = self.plan_start(t_s) else {
            self.plan = None;
            return; // keep `replan`: build once an estimate arrives
        };
        self.replan = false;
        let speed = self.path_speed_m_s();
        let to = |pos_m| PathTarget {
            pos_m,
            seq: None,
            speed_m_s: speed,
        };
        match self.mode {
            Mode::Loiter => self.set_plan(t_s, PlanKind::Hold { point_m: start }),
            Mode::Guided => match self.guided_target_m {
                Some(tg) => self.set_plan(
                    t_s,
                    PlanKind::Path {
                        start_m: start,
                        targets: vec![to(tg)],
                    },
                ),
                None => self.set_plan(t_s, PlanKind::Hold { point_m: start }),
            },
            Mode::Rtl => {
                let home = self.home_ne_m();
                self.set_plan(
                    t_s,
                    PlanKind::Path {
                        start_m: start,
                        targets: vec![to(home)],
                    },
                )
            }
            Mode::Auto => self.build_auto_plan(t_s, start),
            Mode::Manual | Mode::Hold => self.plan = None,
        }
    }

    fn item_position(&self, item: &MissionItem) -> Option<Vector2<f64>> {
        if item.command == cmd::NAV_RETURN_TO_LAUNCH {
            return Some(self.home_ne_m());
        }
        deps::to_ne(
            &self.origin,
            &GeoPoint::new(item.lat_deg(), item.lon_deg(), 0.0),
        )
    }

    /// AUTO: execute the DO items at the current index, then follow the run
    /// of NAV items from there up to and including the first loiter/RTL item
    /// (or the end). DO_CHANGE_SPEED items inside the run set the speed of
    /// the legs after them, so the path does not stop for them.
    fn build_auto_plan(&mut self, t_s: f64, start: Vector2<f64>) {
        if let Some(spec) = self.active_trajectory.clone() {
            self.set_plan(t_s, PlanKind::Trajectory { spec });
            return;
        }
        self.run.started = true;
        if self.run.complete || self.run.loiter_until_s.is_some() {
            self.set_plan(t_s, PlanKind::Hold { point_m: start });
            return;
        }
        while let Some(item) = self.mission.get(usize::from(self.run.current)).copied() {
            if item.is_nav() {
                break;
            }
            self.execute_do_item(t_s, &item);
            self.run.current += 1;
        }
        let mut targets = Vec::new();
        let mut speed = self.path_speed_m_s();
        let max = self.params.mission.speed_max_m_s;
        let mut seq = self.run.current;
        while let Some(item) = self.mission.get(usize::from(seq)).copied() {
            if item.command == cmd::DO_CHANGE_SPEED {
                let v = f64::from(item.params[1]);
                if v > 0.0 {
                    speed = v.min(max);
                }
            } else if item.is_nav() {
                let p = self.item_position(&item).unwrap_or(start);
                targets.push(PathTarget {
                    pos_m: p,
                    seq: Some(seq),
                    speed_m_s: speed,
                });
                if item.command != cmd::NAV_WAYPOINT {
                    break;
                }
            }
            seq += 1;
        }
        if targets.is_empty() {
            self.finish_mission(t_s);
            self.set_plan(t_s, PlanKind::Hold { point_m: start });
            return;
        }
        self.set_plan(
            t_s,
            PlanKind::Path {
                start_m: start,
                targets,
            },
        );
    }

    fn execute_do_item(&mut self, t_s: f64, item: &MissionItem) {
        match item.command {
            cmd::DO_CHANGE_SPEED => {
                let v = f64::from(item.params[1]);
                if v > 0.0 {
                    self.speed_override_m_s = Some(v.min(self.params.mission.speed_max_m_s));
                }
            }
            cmd::DO_SET_HOME => {
                let h = if item.params[0] >= 0.5 {
                    None
                } else {
                    Some(GeoPoint::new(item.lat_deg(), item.lon_deg(), 0.0))
                };
                let _ = self.set_home(t_s, h);
            }
            _ => {}
        }
    }

    fn finish_mission(&mut self, t_s: f64) {
        if !self.run.complete {
            self.run.complete = true;
            self.run.current = (self.mission.len() as u16).saturating_sub(1);
            self.say(t_s, Severity::Info, "Mission complete");
        }
    }

    /// Reach detection and item sequencing. A target is reached when the CG
    /// is within its acceptance radius (the item's param2, else WP_RADIUS),
    /// or when the reference has passed its reach time (the smooth path cuts
    /// corners within the corner tolerance, so the CG may never enter a
    /// small radius; the reference's time is the mission's clock).
    fn advance_mission(&mut self, t_s: f64) {
        let Some(pos) = self.current_pos() else {
            return;
        };
        if !self.armed {
            return;
        }
        if self.mode == Mode::Auto
            && let Some(until) = self.run.loiter_until_s
        {
            if t_s >= until {
                self.run.loiter_until_s = None;
                self.run.current += 1;
                self.replan = true;
                self.build_plan(t_s);
            }
            return;
        }
        let wp_radius = self.params.mission.wp_radius_m;
        // Several targets may fall due in one tick (coinciding points).
        for _ in 0..8 {
            let Some(plan) = self.plan.as_mut() else {
                return;
            };
            let PlanKind::Path { targets, .. } = &plan.kind else {
                return;
            };
            let Some(target) = targets.get(plan.next).copied() else {
                return;
            };
            let n_targets = targets.len();
            let radius = target
                .seq
                .and_then(|s| self.mission.get(usize::from(s)))
                .map(|it| f64::from(it.params[1]))
                .filter(|r| *r > 0.0)
                .unwrap_or(wp_radius);
            let due = plan.reach_s.get(plan.next).is_some_and(|t| t_s >= *t);
            if (pos - target.pos_m).norm() > radius && !due {
                return;
            }
            plan.next += 1;
            let last_of_plan = plan.next >= n_targets;
            let Some(seq) = target.seq else {
                return; // RTL / GUIDED: the path ends at rest on the target
            };
            if self.mode != Mode::Auto {
                return;
            }
            self.events.push(t_s, EventKind::MissionItemReached { seq });
            // DO items between this waypoint and the next take effect now.
            let mut next = seq + 1;
            let item = self.mission[usize::from(seq)];
            match item.command {
                cmd::NAV_LOITER_TIME | cmd::NAV_LOITER_TURNS | cmd::NAV_LOITER_UNLIM => {
                    let dur = match item.command {
                        cmd::NAV_LOITER_TIME => f64::from(item.params[0]),
                        cmd::NAV_LOITER_TURNS => {
                            // Station keeping for the time the turns would
                            // take at path speed (no orbit reference yet).
                            let r = f64::from(item.params[2].abs()).max(wp_radius);
                            f64::from(item.params[0]) * std::f64::consts::TAU * r
                                / self.path_speed_m_s()
                        }
                        _ => f64::INFINITY,
                    };
                    self.run.current = seq;
                    self.run.loiter_until_s = Some(t_s + dur);
                    self.set_plan(
                        t_s,
                        PlanKind::Hold {
                            point_m: target.pos_m,
                        },
                    );
                    return;
                }
                cmd::NAV_RETURN_TO_LAUNCH => {
                    self.run.current = seq;
                    self.finish_mission(t_s);
                    self.set_plan(
                        t_s,
                        PlanKind::Hold {
                            point_m: target.pos_m,
                        },
                    );
                    return;
                }
                _ => {}
            }
            while let Some(it) = self.mission.get(usize::from(next)).copied() {
                if it.is_nav() {
                    break;
                }
                self.execute_do_item(t_s, &it);
                next += 1;
            }
            self.run.current = next;
            if usize::from(next) >= self.mission.len() {
                self.finish_mission(t_s);
                self.set_plan(
                    t_s,
                    PlanKind::Hold {
                        point_m: target.pos_m,
                    },
                );
                return;
            }
            if last_of_plan {
                self.replan = true;
                self.build_plan(t_s);
                return;
            }
        }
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
