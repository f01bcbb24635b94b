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

/// Two GUIDED targets closer than this are the same one, m.
pub const SAME_TARGET_M: f64 = 0.01;
/// Two GUIDED velocity targets closer than this are the same one, m/s.
pub const SAME_VELOCITY_M_S: f64 = 0.01;
/// A GUIDED velocity target older than this is dropped and the boat slows
/// to rest, s (ArduPilot Rover's guided timeout).
pub const GUIDED_VEL_TIMEOUT_S: f64 = 3.0;
/// Joystick input older than this is dropped: motors neutral, s.
pub const MANUAL_TIMEOUT_S: f64 = 0.5;

/// Period of the "PreArm:" reports while disarmed, s (ArduPilot's PREARM_DISPLAY_PERIOD).
pub const PREARM_REPORT_PERIOD_S: f64 = 30.0;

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
    /// The GNSS receiver's latest fix as the board reported it (`None`
    /// before the first one).
    #[serde(default)]
    pub gnss: Option<GnssFixReport>,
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

/// A GNSS receiver's fix as the board reported it (GPS_INPUT), for GPS_RAW_INT.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GnssFixReport {
    /// GPS_FIX_TYPE number (0 no GPS, 1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed, ...).
    pub fix_type: u8,
    /// Satellites visible.
    pub satellites: u8,
    /// Horizontal dilution of precision (`None` when the receiver gives none).
    pub hdop: Option<f64>,
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Horizontal position accuracy, 1 sigma, m.
    pub h_acc_m: Option<f64>,
    /// Ground velocity [north, east], m/s.
    pub vel_ne_m_s: Option<[f64; 2]>,
    /// Seconds since the fix arrived (the loop's clock).
    pub age_s: f64,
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
    /// GUIDED pursuit: the reference point and velocity, stepped every tick
    /// towards the target (a velocity, a moving position, or rest) within
    /// WP_ACCEL and the path speed. Used when a target arrives while the
    /// reference moves, so targets streamed at 10 Hz never restart it.
    Pursuit {
        /// The state at `t_s`.
        state: PursuitState,
    },
    /// Following a smooth path through targets.
    Path {
        /// Start [north, east], m.
        start_m: Vector2<f64>,
        /// The targets in order.
        targets: Vec<PathTarget>,
    },
}

/// Reference state of a GUIDED pursuit ([`PlanKind::Pursuit`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PursuitState {
    /// Vehicle time of the state, s.
    pub t_s: f64,
    /// Reference point [north, east], m.
    pub pos_m: Vector2<f64>,
    /// Reference velocity, m/s.
    pub vel_m_s: Vector2<f64>,
}

impl PursuitState {
    /// Steps to `t_s` towards `goal`: a point to stop at (speed limited to
    /// `cruise` and to sqrt(2 a d) so it brakes in time) or a velocity.
    /// The velocity changes by at most `accel` per second: it is continuous
    /// whatever the goal does.
    fn step(&mut self, t_s: f64, goal: PursuitGoal, cruise: f64, accel: f64) {
        let dt = t_s - self.t_s;
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        self.t_s = t_s;
        let want = match goal {
            PursuitGoal::Point(p) => {
                let to = p - self.pos_m;
                let d = to.norm();
                if d < 0.02 && self.vel_m_s.norm() <= accel * dt {
                    self.pos_m = p;
                    self.vel_m_s = Vector2::zeros();
                    return;
                }
                let speed = cruise.min((2.0 * accel * d).sqrt());
                to.try_normalize(1e-9)
                    .map_or(Vector2::zeros(), |u| u * speed)
            }
            PursuitGoal::Velocity(v) => v,
        };
        let dv = want - self.vel_m_s;
        let max = accel * dt;
        self.vel_m_s += if dv.norm() > max {
            dv * (max / dv.norm())
        } else {
            dv
        };
        self.pos_m += self.vel_m_s * dt;
    }
}

/// What a pursuit steers to.
#[derive(Clone, Copy, Debug)]
enum PursuitGoal {
    Point(Vector2<f64>),
    Velocity(Vector2<f64>),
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
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct MissionRun {
    current: u16,
    started: bool,
    complete: bool,
    /// Station keeping at a loiter item, a waypoint's hold time or a
    /// NAV_DELAY until this time (`Some(inf)` = unlimited).
    loiter_until_s: Option<f64>,
    /// DO_JUMP executions so far (reset by a new mission or a mission reset).
    #[serde(default)]
    jumps: mission::JumpCounts,
    /// DO items held back by a CONDITION_DELAY: run at this time, s.
    #[serde(default)]
    deferred: Option<(f64, Vec<u16>)>,
}

/// Mission, fence, rally and home as stored across restarts.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StoredPlans {
    /// Home (RTL target).
    pub home: Option<GeoPoint>,
    /// MISSION items (home not included).
    #[serde(default)]
    pub mission: Vec<MissionItem>,
    /// FENCE items.
    #[serde(default)]
    pub fence: Vec<MissionItem>,
    /// RALLY items.
    #[serde(default)]
    pub rally: Vec<MissionItem>,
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

    /// While disarmed, the failing arming check is announced every
    /// [`PREARM_REPORT_PERIOD_S`] ("PreArm: ...", as ArduPilot's
    /// AP_Arming::update), so a ground station shows why it cannot arm.
    fn report_prearm(&mut self, t_s: f64) {
        if self.armed {
            self.last_prearm_report_s = None;
            return;
        }
        if self
            .last_prearm_report_s
            .is_some_and(|last| t_s - last < PREARM_REPORT_PERIOD_S)
        {
            return;
        }
        if let Some(reason) = self.prearm_failure() {
            self.last_prearm_report_s = Some(t_s);
            self.say(t_s, Severity::Critical, format!("PreArm: {reason}"));
        }
    }

    /// Fence breaches since start and the vehicle time of the latest (FENCE_STATUS).
    pub fn fence_breaches(&self) -> (u16, Option<f64>) {
        self.fence_breaches
    }

    /// The point the boat is heading for: the next target of the path, or
    /// the station-keeping point (NAV_CONTROLLER_OUTPUT's waypoint).
    pub fn nav_target_m(&self) -> Option<Vector2<f64>> {
        let plan = self.plan.as_ref()?;
        match &plan.kind {
            PlanKind::Hold { point_m } => Some(*point_m),
            PlanKind::Path { targets, .. } => {
                targets.get(plan.next).or(targets.last()).map(|t| t.pos_m)
            }
            PlanKind::Pursuit { .. } => self
                .guided_target_m
                .or(self.telemetry.reference.map(|r| r.pos_m)),
            PlanKind::Trajectory { .. } => self.telemetry.reference.map(|r| r.pos_m),
        }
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
            self.guided_vel = None;
            self.guided_speed_m_s = None;
        }
        if mode != self.mode {
            self.manual = None;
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

    /// GUIDED go-to (DO_REPOSITION, SET_POSITION_TARGET_GLOBAL_INT). Switches
    /// to GUIDED when `switch_mode` (DO_REPOSITION's MAV_DO_REPOSITION_FLAGS_CHANGE_MODE);
    /// otherwise only accepted in GUIDED.
    pub fn guided_goto(
        &mut self,
        t_s: f64,
        target: GeoPoint,
        switch_mode: bool,
    ) -> Result<(), VehicleError> {
        self.guided_goto_at(t_s, target, switch_mode, None)
    }

    /// [`Vehicle::guided_goto`] at cruise speed `speed_m_s` (`None` = the
    /// path speed). The same target again (within 1 cm, same speed) changes
    /// nothing, so a client streaming its target at 10 Hz does not restart
    /// the path; a new one is planned from the current reference point and
    /// velocity (no stop).
    pub fn guided_goto_at(
        &mut self,
        t_s: f64,
        target: GeoPoint,
        switch_mode: bool,
        speed_m_s: Option<f64>,
    ) -> Result<(), VehicleError> {
        if let Some(v) = speed_m_s
            && !(v.is_finite() && v > 0.0 && v <= self.params.mission.speed_max_m_s)
        {
            return Err(VehicleError::Denied(format!(
                "target speed {v} m/s outside (0, SPEED_MAX {:.2}]",
                self.params.mission.speed_max_m_s
            )));
        }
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
        let same = self.guided_vel.is_none()
            && self.guided_speed_m_s == speed_m_s
            && self
                .guided_target_m
                .is_some_and(|g| (g - ne).norm() < SAME_TARGET_M);
        if same {
            return Ok(());
        }
        self.guided_target_m = Some(ne);
        self.guided_vel = None;
        self.guided_speed_m_s = speed_m_s;
        self.replan = true;
        Ok(())
    }

    /// GUIDED velocity target [north, east], m/s (SET_POSITION_TARGET with
    /// only the velocity): driven until it is [`GUIDED_VEL_TIMEOUT_S`] old,
    /// then the boat slows to rest, as ArduPilot Rover's guided timeout.
    /// Only in GUIDED; the same velocity again just refreshes it.
    pub fn guided_velocity(&mut self, t_s: f64, vel_m_s: Vector2<f64>) -> Result<(), VehicleError> {
        if self.mode != Mode::Guided {
            return Err(VehicleError::NotNow("not in GUIDED".into()));
        }
        let max = self.params.mission.speed_max_m_s;
        if !(vel_m_s.x.is_finite() && vel_m_s.y.is_finite()) || vel_m_s.norm() > max {
            return Err(VehicleError::Denied(format!(
                "velocity target {:.2} m/s outside [0, SPEED_MAX {max:.2}]",
                vel_m_s.norm()
            )));
        }
        self.stop_ident(t_s, "new GUIDED target");
        if let Some((v, _)) = self.guided_vel
            && (v - vel_m_s).norm() < SAME_VELOCITY_M_S
        {
            self.guided_vel = Some((v, t_s));
            return Ok(());
        }
        self.guided_vel = Some((vel_m_s, t_s));
        self.guided_target_m = None;
        self.replan = true;
        Ok(())
    }

    /// Joystick input (MANUAL_CONTROL) in MANUAL: `throttle` forward
    /// positive and `yaw` clockwise positive, each in [-1, 1], mixed into
    /// [left, right] = throttle ± yaw (skid steering), clamped. Drives the
    /// thrusters while armed and the input is fresh ([`MANUAL_TIMEOUT_S`]),
    /// neutral otherwise. Refused outside MANUAL.
    pub fn manual_control(
        &mut self,
        t_s: f64,
        throttle: f64,
        yaw: f64,
    ) -> Result<(), VehicleError> {
        if self.mode != Mode::Manual {
            return Err(VehicleError::NotNow("manual control only in MANUAL".into()));
        }
        if !(throttle.is_finite() && yaw.is_finite()) {
            return Err(VehicleError::Denied(
                "manual control input not finite".into(),
            ));
        }
        let (x, r) = (throttle.clamp(-1.0, 1.0), yaw.clamp(-1.0, 1.0));
        self.manual = Some((t_s, [(x + r).clamp(-1.0, 1.0), (x - r).clamp(-1.0, 1.0)]));
        Ok(())
    }

    /// Thrust [left, right], N, the joystick asks for now (`None`: no fresh
    /// input, not MANUAL, disarmed or the board lost: motors neutral). A
    /// command c gives F_max c |c| (the board's propeller model, Fossen eq. 9.7).
    pub fn manual_thrust(&self, t_s: f64) -> Option<[f64; 2]> {
        if !self.armed || self.mode != Mode::Manual || self.failsafes.board {
            return None;
        }
        let (at, c) = self.manual?;
        if t_s - at > MANUAL_TIMEOUT_S || t_s < at - 1.0 {
            return None;
        }
        let m = &self.model;
        let f = |c: f64| {
            if c >= 0.0 {
                m.thrust_fwd_max_n * c * c
            } else {
                -m.thrust_rev_max_n * c * c
            }
        };
        Some([f(c[0]), f(c[1])])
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

    /// MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT without a reset: see
    /// [`Vehicle::set_current_reset`].
    pub fn set_current(&mut self, t_s: f64, seq: u16) -> Result<(), VehicleError> {
        self.set_current_reset(t_s, Some(seq), false)
    }

    /// DO_SET_MISSION_CURRENT as the command defines it: `seq` becomes the
    /// current item (`None` keeps the current one); the mode does not change,
    /// in AUTO the boat goes to it at once. DO_JUMP counters are kept unless
    /// `reset`, which also turns a completed mission back into a paused one.
    pub fn set_current_reset(
        &mut self,
        t_s: f64,
        seq: Option<u16>,
        reset: bool,
    ) -> Result<(), VehicleError> {
        let seq = seq.unwrap_or(self.run.current);
        if usize::from(seq) >= self.mission.len() {
            return Err(MissionError::InvalidSequence {
                seq,
                count: self.mission.len(),
            }
            .into());
        }
        self.active_trajectory = None;
        let jumps = if reset {
            Default::default()
        } else {
            std::mem::take(&mut self.run.jumps)
        };
        self.run = MissionRun {
            current: seq,
            started: self.run.started || reset,
            complete: false,
            loiter_until_s: None,
            jumps,
            deferred: None,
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

    /// The opaque id of one list (MISSION_ACK / MISSION_COUNT opaque_id,
    /// MISSION_CURRENT mission_id, fence_id, rally_points_id): a hash of its
    /// items, so it changes whenever the list does and stays the same across
    /// restarts; 0 = no list of this type, as the protocol defines.
    pub fn plan_id(&self, mission_type: MissionType) -> u32 {
        let items = self.mission(mission_type);
        if items.is_empty() {
            return 0;
        }
        // FNV-1a over the stored fields.
        let mut h: u32 = 0x811c_9dc5;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u32::from(*b);
                h = h.wrapping_mul(0x0100_0193);
            }
        };
        for it in items {
            eat(&it.command.to_le_bytes());
            eat(&[it.frame, u8::from(it.autocontinue)]);
            for p in it.params {
                eat(&p.to_bits().to_le_bytes());
            }
            eat(&it.x.to_le_bytes());
            eat(&it.y.to_le_bytes());
            eat(&it.z.to_bits().to_le_bytes());
        }
        h.max(1)
    }

    /// Mission, fence, rally and home, for storing across restarts.
    pub fn stored_plans(&self) -> StoredPlans {
        StoredPlans {
            // Only a home set apart from the origin (DO_SET_HOME) is kept.
            home: (self.home != self.origin).then_some(self.home),
            mission: self.mission.clone(),
            fence: self.fence_items.clone(),
            rally: self.rally_items.clone(),
        }
    }

    /// Restores what [`Vehicle::stored_plans`] gave, through the same checks
    /// as an upload; a list that fails them is skipped and named in the error.
    pub fn restore_plans(&mut self, t_s: f64, p: StoredPlans) -> Result<(), String> {
        let mut errors = Vec::new();
        if let Some(h) = p.home {
            match h.validate() {
                Ok(())
                    if deps::to_ne(&self.origin, &h).is_some_and(|ne| ne.norm() <= MAX_RANGE_M) =>
                {
                    self.home = h
                }
                Ok(()) => errors.push(format!(
                    "home {:.7}, {:.7} farther than {MAX_RANGE_M} m from the origin",
                    h.lat_deg, h.lon_deg
                )),
                Err(e) => errors.push(format!("home: {e}")),
            }
        }
        for (t, items) in [
            (MissionType::Mission, p.mission),
            (MissionType::Fence, p.fence),
            (MissionType::Rally, p.rally),
        ] {
            if !items.is_empty()
                && let Err(e) = self.replace_mission(t_s, t, items)
            {
                errors.push(format!("{t:?}: {e}"));
            }
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors.join("; "))
        }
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
        self.report_prearm(t_s);
        if let Some((_, at)) = self.guided_vel
            && (self.mode != Mode::Guided || t_s - at > GUIDED_VEL_TIMEOUT_S)
        {
            self.guided_vel = None;
            if self.mode == Mode::Guided {
                self.say(
                    t_s,
                    Severity::Warning,
                    "GUIDED velocity target timed out: stopping",
                );
                self.replan = true;
            }
        }
        self.step_ident(t_s);
        if self.replan || self.plan.as_ref().is_some_and(|p| p.reference.is_none()) {
            self.build_plan(t_s);
        }
        self.step_pursuit(t_s);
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
                self.fence_breaches = (self.fence_breaches.0.saturating_add(1), Some(t_s));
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

    /// One tick of a GUIDED pursuit: towards the velocity target, else the
    /// position target, else to rest; at rest on its point it becomes
    /// station keeping there.
    fn step_pursuit(&mut self, t_s: f64) {
        if self.mode != Mode::Guided {
            return;
        }
        let Some(PlanKind::Pursuit { mut state }) = self.plan.as_ref().map(|p| p.kind.clone())
        else {
            return;
        };
        let goal = match (self.guided_vel, self.guided_target_m) {
            (Some((v, _)), _) => PursuitGoal::Velocity(v),
            (None, Some(p)) => PursuitGoal::Point(p),
            (None, None) => PursuitGoal::Velocity(Vector2::zeros()),
        };
        let cruise = self.guided_speed_m_s.unwrap_or(self.path_speed_m_s());
        state.step(t_s, goal, cruise, self.params.mission.wp_accel_m_s2);
        if self.guided_vel.is_none() && state.vel_m_s == Vector2::zeros() {
            self.set_plan(
                t_s,
                PlanKind::Hold {
                    point_m: state.pos_m,
                },
            );
        } else {
            self.set_plan(t_s, PlanKind::Pursuit { state });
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
            PlanKind::Pursuit { state } => Some((
                Box::new(deps::VelocityRef {
                    p0_m: state.pos_m,
                    v_m_s: state.vel_m_s,
                    decel_m_s2: None,
                }) as Box<dyn Reference>,
                Vec::new(),
            )),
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
                    PlanKind::Pursuit { state } => (state.pos_m, 0),
                    PlanKind::Trajectory { .. } => (self.current_pos().unwrap_or_default(), 0),
                };
                (
                    kind,
                    (Box::new(HoldPoint(p)) as Box<dyn Reference>, vec![t_s; n]),
                )
            }
        };
        // A pursuit's reference starts at its state's time.
        let t0_s = match &kind {
            PlanKind::Pursuit { state } => state.t_s,
            _ => t_s,
        };
        self.plan = Some(Plan {
            kind,
            t0_s,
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
            Mode::Guided => {
                // Moving already, or a velocity target: pursuit from the
                // reference's point and velocity (continuous); from rest to a
                // point: the smooth path.
                let v0 = self
                    .reference_at(t_s)
                    .map_or(Vector2::zeros(), |r| r.vel_m_s);
                // A new target while a GUIDED path or pursuit runs is a retarget.
                let retarget = self.plan.as_ref().is_some_and(|p| {
                    matches!(p.kind, PlanKind::Path { .. } | PlanKind::Pursuit { .. })
                });
                let pursue = retarget || v0.norm() > 1e-3 || self.guided_vel.is_some();
                let pursuing = matches!(
                    self.plan.as_ref().map(|p| &p.kind),
                    Some(PlanKind::Pursuit { .. })
                );
                match self.guided_target_m {
                    // The pursuit steps on from its own state towards the new target.
                    _ if pursuing => {}
                    _ if pursue => self.set_plan(
                        t_s,
                        PlanKind::Pursuit {
                            state: PursuitState {
                                t_s,
                                pos_m: start,
                                vel_m_s: v0,
                            },
                        },
                    ),
                    Some(tg) => {
                        let mut target = to(tg);
                        if let Some(v) = self.guided_speed_m_s {
                            target.speed_m_s = v;
                        }
                        self.set_plan(
                            t_s,
                            PlanKind::Path {
                                start_m: start,
                                targets: vec![target],
                            },
                        )
                    }
                    None => self.set_plan(t_s, PlanKind::Hold { point_m: start }),
                }
            }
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

    /// AUTO: execute the DO items at the current index (following DO_JUMPs),
    /// then follow the run of NAV items from there up to and including the
    /// first item the boat stops at: a loiter, RTL, a waypoint with a hold
    /// time (param1), the item before a NAV_DELAY, or the end. DO_CHANGE_SPEED
    /// items inside the run set the speed of the legs after them, so the path
    /// does not stop for them.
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
        let Some(first) = self.run_do_items(t_s, self.run.current) else {
            self.finish_mission(t_s);
            self.set_plan(t_s, PlanKind::Hold { point_m: start });
            return;
        };
        self.run.current = first;
        let item = self.mission[usize::from(first)];
        if item.command == cmd::NAV_DELAY {
            // Station keeping where the boat is for the delay.
            self.run.loiter_until_s = Some(t_s + f64::from(item.params[0]));
            self.set_plan(t_s, PlanKind::Hold { point_m: start });
            return;
        }
        let mut targets = Vec::new();
        let mut speed = self.path_speed_m_s();
        let max = self.params.mission.speed_max_m_s;
        let default = self.params.mission.wp_speed_m_s;
        // Looking ahead uses a copy of the jump counters: the real ones count
        // as each item is reached (advance_mission), in the same order.
        let mut jumps = self.run.jumps.clone();
        let mut seq = first;
        // Bounded: an endless DO_JUMP loop of waypoints is planned in pieces.
        while targets.len() < 64 {
            let item = self.mission[usize::from(seq)];
            if item.command == cmd::NAV_DELAY {
                break;
            }
            let p = self.item_position(&item).unwrap_or(start);
            targets.push(PathTarget {
                pos_m: p,
                seq: Some(seq),
                speed_m_s: speed,
            });
            if item.command != cmd::NAV_WAYPOINT || hold_time_s(&item) > 0.0 {
                break;
            }
            let (dos, next) = mission::walk(&self.mission, seq + 1, &mut jumps);
            for d in dos {
                let it = self.mission[usize::from(d)];
                match it.command {
                    // The DO items after a condition run later (and replan).
                    cmd::CONDITION_DELAY => break,
                    cmd::DO_CHANGE_SPEED => {
                        speed = speed_item(&it, speed, default).min(max);
                    }
                    _ => {}
                }
            }
            match next {
                Some(n) => seq = n,
                None => break,
            }
        }
        self.set_plan(
            t_s,
            PlanKind::Path {
                start_m: start,
                targets,
            },
        );
    }

    /// Executes the DO items from `from` up to the next NAV item (a
    /// CONDITION_DELAY holds back the ones after it), following DO_JUMPs;
    /// returns that NAV item's index (`None`: the mission is at its end).
    fn run_do_items(&mut self, t_s: f64, from: u16) -> Option<u16> {
        let mut jumps = std::mem::take(&mut self.run.jumps);
        let (dos, next) = mission::walk(&self.mission, from, &mut jumps);
        self.run.jumps = jumps;
        self.execute_do_list(t_s, &dos);
        next
    }

    /// Runs DO items in order until a CONDITION_DELAY, which defers the rest.
    /// Returns true when one changed the path speed.
    fn execute_do_list(&mut self, t_s: f64, dos: &[u16]) -> bool {
        let mut speed_changed = false;
        for (k, d) in dos.iter().enumerate() {
            let it = self.mission[usize::from(*d)];
            if it.command == cmd::CONDITION_DELAY {
                let until = t_s + f64::from(it.params[0]);
                self.run.deferred = Some((until, dos[k + 1..].to_vec()));
                return speed_changed;
            }
            speed_changed |= self.execute_do_item(t_s, &it);
        }
        speed_changed
    }

    /// Executes one DO item; true when it changed the path speed.
    fn execute_do_item(&mut self, t_s: f64, item: &MissionItem) -> bool {
        match item.command {
            cmd::DO_CHANGE_SPEED => {
                let before = self.path_speed_m_s();
                let v = f64::from(item.params[1]);
                if v > 0.0 {
                    self.speed_override_m_s = Some(v.min(self.params.mission.speed_max_m_s));
                } else if v == -2.0 {
                    self.speed_override_m_s = None;
                }
                self.path_speed_m_s() != before
            }
            cmd::DO_SET_HOME => {
                let h = if item.params[0] >= 0.5 {
                    None
                } else {
                    Some(GeoPoint::new(item.lat_deg(), item.lon_deg(), 0.0))
                };
                let _ = self.set_home(t_s, h);
                false
            }
            _ => false,
        }
    }

    fn finish_mission(&mut self, t_s: f64) {
        if !self.run.complete {
            self.run.complete = true;
            self.run.current = (self.mission.len() as u16).saturating_sub(1);
            self.run.deferred = None;
            self.say(t_s, Severity::Info, "Mission complete");
        }
    }

    /// The NAV item `seq` is done: runs the DO items after it and makes the
    /// next NAV item current. Returns false when the mission ended.
    fn nav_done(&mut self, t_s: f64, seq: u16) -> bool {
        // Held-back items of the finished NAV item are dropped, as ArduPilot.
        self.run.deferred = None;
        match self.run_do_items(t_s, seq + 1) {
            Some(next) => {
                self.run.current = next;
                true
            }
            None => {
                self.finish_mission(t_s);
                false
            }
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
            && let Some((until, dos)) = self.run.deferred.clone()
            && t_s >= until
        {
            self.run.deferred = None;
            if self.execute_do_list(t_s, &dos) && self.run.loiter_until_s.is_none() {
                self.replan = true;
                self.build_plan(t_s);
            }
        }
        if self.mode == Mode::Auto
            && let Some(until) = self.run.loiter_until_s
        {
            if t_s >= until {
                self.run.loiter_until_s = None;
                let hold_at = self.plan.as_ref().and_then(|p| match &p.kind {
                    PlanKind::Hold { point_m } => Some(*point_m),
                    _ => None,
                });
                if self.nav_done(t_s, self.run.current) {
                    self.replan = true;
                    self.build_plan(t_s);
                } else if let Some(p) = hold_at {
                    self.set_plan(t_s, PlanKind::Hold { point_m: p });
                }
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
            let item = self.mission[usize::from(seq)];
            let hold = match item.command {
                cmd::NAV_LOITER_TIME => Some(f64::from(item.params[0])),
                cmd::NAV_LOITER_TURNS => {
                    // Station keeping for the time the turns would
                    // take at path speed (no orbit reference yet).
                    let r = f64::from(item.params[2].abs()).max(wp_radius);
                    Some(
                        f64::from(item.params[0]) * std::f64::consts::TAU * r
                            / self.path_speed_m_s(),
                    )
                }
                cmd::NAV_LOITER_UNLIM => Some(f64::INFINITY),
                cmd::NAV_WAYPOINT if hold_time_s(&item) > 0.0 => Some(hold_time_s(&item)),
                _ => None,
            };
            if let Some(dur) = hold {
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
            if item.command == cmd::NAV_RETURN_TO_LAUNCH {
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
            // DO items between this waypoint and the next take effect now.
            if !self.nav_done(t_s, seq) {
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

/// A NAV_WAYPOINT's hold time, s (param1; NaN = none).
fn hold_time_s(item: &MissionItem) -> f64 {
    let h = f64::from(item.params[0]);
    if h.is_finite() { h.max(0.0) } else { 0.0 }
}

/// The speed after a DO_CHANGE_SPEED item: param2 > 0 is the new speed,
/// -2 the default, anything else (-1, 0) no change.
fn speed_item(item: &MissionItem, current: f64, default: f64) -> f64 {
    let v = f64::from(item.params[1]);
    if v > 0.0 {
        v
    } else if v == -2.0 {
        default
    } else {
        current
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
