//! What the vehicle reports: the estimator's verdict, one tick's
//! observation, failsafe flags, HEARTBEAT/SYS_STATUS state, mission progress
//! and the telemetry snapshot.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::{GeoPoint, Mode, Vehicle};
use crate::VesselState;
use crate::guidance::RefSample;
use crate::nav::{InitStage, NavEstimate, NavHealth, NavInput};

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

impl Vehicle {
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
}
