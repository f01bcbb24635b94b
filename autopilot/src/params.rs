//! Every tunable of the autopilot in one typed struct, [`Params`], with ONE
//! validation ([`Params::validate`]) used alike by start-up (TOML), MAVLink
//! PARAM_SET ([`Params::set`] by name) and the REST API (the same struct as
//! JSON), and a schema ([`PARAMS`], like PX4's `module.yaml`) giving each
//! parameter's MAVLink name (<= 16 characters), unit, range, default and
//! description.
//!
//! JSON / TOML shape (snake_case, sections as below; every field optional in
//! TOML, unknown keys refused):
//! ```toml
//! controller = "ida-pbc"          # CTRL_TYPE: "ida-pbc" (0) or "los-pid" (1)
//! loop_rate_hz = 50.0             # LOOP_RATE_HZ
//! arming_check = 1                # ARMING_CHECK
//! sysid_thismav = 1               # SYSID_THISMAV
//! alloc_surge_min = 0.2           # ALLOC_SURGE_MIN
//! alloc_lag_comp = 1.0            # ALLOC_LAG_COMP
//! alloc_lag_est_s = 20.0          # ALLOC_LAG_EST
//! [ida_pbc]                       # IDA_*: kd1, kd2, s22_u, s22_r, delta_m, cg_comp, cg_comp_min_speed_m_s, cg_comp_sideslip,
//!                                 #   cg_comp_yaw_frac, cg_comp_heading_bw_rad_s, zeta_sat_m
//! [observer]                      # OBS_*: enable, alpha_u, alpha_v, alpha_r, current_gain_per_s
//! [los_pid]                       # LOS_*: see LosPidGains
//! [mission]                       # wp_speed_m_s, wp_accel_m_s2, wp_radius_m, speed_max_m_s
//! [failsafe]                      # gcs_enable, action, timeout_s, ekf_thresh_m, board_timeout_s,
//!                                 #   batt_low_volt_v, batt_low_timer_s, batt_fs_low_act
//! [fence]                         # enable, action, margin_m
//! [nav]                           # NAV_*: dr_max_std_m, align_thrust_frac
//! ```
//! Enumerations are strings in TOML/JSON (`gcs_enable = "enabled"`) and
//! integers in the parameter table (FS_GCS_ENABLE = 1), with ArduPilot
//! Rover's numbering.
//!
//! Loop-rate check: with the control sampled and held at Ts = 1 / LOOP_RATE_HZ,
//! a velocity loop m nu_dot = S nu~ has the discrete pole 1 + S Ts / m, which
//! must lie in (-1, 1) (docs/paper-notes.md, velocity-loop pole). It is checked for IDA-PBC's S22_11 (m11)
//! and S22_33 (m33), and for the baseline's speed and yaw-rate P gains
//! including the hull's own damping (1 - (P + d) Ts / m). The paper's yaw
//! S22 = -1700 is refused at 5 Hz (pole -6.6), accepted at 50 Hz (pole 0.24).
//!
//! Kd1 = Kd2 is required (see [`crate::control::ida_pbc`]); to keep MAVLink's
//! one-parameter-at-a-time PARAM_SET usable, setting IDA_KD1 or IDA_KD2 by
//! name sets both, and [`Params::set`] returns every parameter it changed.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::control::ControllerKind;
use crate::control::ida_pbc::IdaPbcGains;
use crate::control::los_pid::LosPidGains;
use crate::control::stability;
use crate::ident::IdentParams;
use crate::model::{ModelError, VesselParams};

/// Why a parameter set was refused; names the parameter, the bound and the value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParamError {
    /// No parameter has this name.
    #[error("unknown parameter `{name}`")]
    UnknownName {
        /// The name asked for.
        name: String,
    },
    /// NaN or infinite.
    #[error("parameter {name} = {value} is not a finite number")]
    NonFinite {
        /// MAVLink name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// Outside the schema's [min, max].
    #[error("parameter {name} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// MAVLink name.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// An integer, boolean or enumeration parameter given a fraction.
    #[error("parameter {name} = {value} must be an integer")]
    NotInteger {
        /// MAVLink name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A gain the sampled loop cannot make stable at the configured rate.
    #[error(
        "parameter {name} = {value} is unstable at LOOP_RATE_HZ = {loop_rate_hz}: the discrete \
         {loop_name} velocity-loop pole {pole:.3} is outside (-1, 1); stable range is ({min:.1}, {max:.1}) \
         at this rate, or raise LOOP_RATE_HZ"
    )]
    Unstable {
        /// MAVLink name.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// `surge` or `yaw`.
        loop_name: &'static str,
        /// The loop rate, Hz.
        loop_rate_hz: f64,
        /// The discrete pole the value gives.
        pole: f64,
        /// Lower end of the stable range at this rate.
        min: f64,
        /// Upper end of the stable range at this rate.
        max: f64,
    },
    /// The linearised sampled closed loop (nominal model, thruster lag,
    /// observer, the law at the loop rate) has too little stability margin
    /// ([`crate::control::stability`]).
    #[error(
        "parameter {name} = {value} leaves the sampled IDA-PBC loop at LOOP_RATE_HZ = {loop_rate_hz} \
         without margin: spectral radius {radius:.3} (per 0.2 s, must be < 0.9) at {speed_m_s:.2} m/s; \
         {name} is stable at this rate {range}"
    )]
    LoopRadius {
        /// MAVLink name of the parameter held responsible.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The loop rate, Hz.
        loop_rate_hz: f64,
        /// The normalised spectral radius.
        radius: f64,
        /// Reference speed of the worst case, m/s.
        speed_m_s: f64,
        /// The values of `name` that pass with everything else kept, as text
        /// ("in [a, b]", or "for no value in [min, max]").
        range: String,
    },
    /// A value that is in range but inconsistent with another parameter.
    #[error("parameter {name} = {value} is invalid: {reason}")]
    Inconsistent {
        /// MAVLink name.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// What it must satisfy.
        reason: &'static str,
    },
    /// The vessel model the check needs is itself invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// TOML that does not parse into [`Params`] (unknown key, wrong type).
    #[error("parameter file: {0}")]
    Toml(String),
}

/// Disturbance-observer settings (OBS_*).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverParams {
    /// OBS_ENABLE: run the observer (else tauhat = 0).
    pub enable: bool,
    /// OBS_ALPHA_U: surge gain alpha, 1/s, [0, 1000].
    pub alpha_u: f64,
    /// OBS_ALPHA_V: sway gain alpha, 1/s, [0, 1000].
    pub alpha_v: f64,
    /// OBS_ALPHA_R: yaw gain alpha, 1/s, [0, 1000].
    pub alpha_r: f64,
    /// OBS_CUR_GAIN: rate gamma of the world-frame current estimate, 1/s,
    /// [0, 10]; 0 (default) is the paper's observer (see [`crate::observer`]).
    pub current_gain_per_s: f64,
}

impl Default for ObserverParams {
    /// alpha = 1.5 /s per axis: docs/paper-notes.md's realistic case (1-2 /s) with sensor noise.
    fn default() -> Self {
        Self {
            enable: true,
            alpha_u: 1.5,
            alpha_v: 1.5,
            alpha_r: 1.5,
            current_gain_per_s: 0.0,
        }
    }
}

impl ObserverParams {
    /// [alpha_u, alpha_v, alpha_r] as a vector, 1/s.
    pub fn alpha_per_s(&self) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(self.alpha_u, self.alpha_v, self.alpha_r)
    }
}

/// Mission and speed limits (WP_*, SPEED_MAX).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionParams {
    /// WP_SPEED: cruise speed between waypoints, m/s, [0.1, 10], <= SPEED_MAX.
    pub wp_speed_m_s: f64,
    /// WP_ACCEL: acceleration limit of the waypoint trajectory, m/s^2, [0.05, 10].
    pub wp_accel_m_s2: f64,
    /// WP_RADIUS: waypoint acceptance radius, m, [0.1, 100].
    pub wp_radius_m: f64,
    /// SPEED_MAX: largest speed any reference may ask, m/s, [0.1, 20].
    pub speed_max_m_s: f64,
}

impl Default for MissionParams {
    /// 1.5 m/s cruise and 2.5 m/s cap for the default boat (top speed 3.1 m/s).
    fn default() -> Self {
        Self {
            wp_speed_m_s: 1.5,
            wp_accel_m_s2: 0.5,
            wp_radius_m: 1.0,
            speed_max_m_s: 2.5,
        }
    }
}

/// FS_GCS_ENABLE, ArduPilot Rover meaning.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GcsFailsafe {
    /// 0: no action on ground-station loss.
    Disabled,
    /// 1: FS_ACTION after FS_TIMEOUT without a GCS heartbeat.
    #[default]
    Enabled,
    /// 2: as 1, but a vehicle in AUTO continues its mission.
    EnabledContinueAuto,
}

/// FS_ACTION: what a failsafe does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FailsafeAction {
    /// 0: report only.
    None,
    /// 1: return to launch.
    Rtl,
    /// 2: hold position.
    #[default]
    Hold,
}

/// FENCE_ACTION: what a geofence breach does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FenceAction {
    /// 0: report only.
    Report,
    /// 1: return to launch.
    Rtl,
    /// 2: hold position.
    #[default]
    Hold,
}

/// Failsafes (FS_*).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeParams {
    /// FS_GCS_ENABLE: ground-station heartbeat failsafe.
    pub gcs_enable: GcsFailsafe,
    /// FS_ACTION: action of the GCS and estimator failsafes.
    pub action: FailsafeAction,
    /// FS_TIMEOUT: heartbeat silence before the GCS failsafe, s, [1, 120].
    pub timeout_s: f64,
    /// FS_EKF_THRESH: estimator position standard deviation above which the
    /// estimate is too uncertain to steer by, m, [0.05, 100].
    pub ekf_thresh_m: f64,
    /// FS_BOARD_TMO: motor/sensor board silence before motors go neutral, s, [0.05, 10].
    pub board_timeout_s: f64,
    /// BATT_LOW_VOLT: the board's battery voltage below which (for
    /// BATT_LOW_TIMER) the low-battery failsafe triggers, V, [0, 100]; 0 off.
    pub batt_low_volt_v: f64,
    /// BATT_LOW_TIMER: how long the voltage must stay below BATT_LOW_VOLT
    /// (thrust sags it for moments), s, [0, 120].
    pub batt_low_timer_s: f64,
    /// BATT_FS_LOW_ACT: action of the low-battery failsafe (ArduPilot
    /// Rover's numbering: 0 none, 1 RTL, 2 Hold).
    pub batt_fs_low_act: FailsafeAction,
}

impl Default for FailsafeParams {
    fn default() -> Self {
        Self {
            gcs_enable: GcsFailsafe::Enabled,
            action: FailsafeAction::Hold,
            timeout_s: 5.0,
            ekf_thresh_m: 2.0,
            board_timeout_s: 0.5,
            batt_low_volt_v: 0.0,
            batt_low_timer_s: 10.0,
            batt_fs_low_act: FailsafeAction::None,
        }
    }
}

/// Estimator use by the control loop (NAV_*).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavParams {
    /// NAV_DR_MAX_STD: through a GNSS outage the controller keeps steering
    /// by the dead-reckoned estimate while its position std (worst axis,
    /// 1 sigma) stays at or below this; above it the motors go neutral, m,
    /// [0.05, 100].
    pub dr_max_std_m: f64,
    /// NAV_ALIGN_THR: single-antenna GNSS, heading not yet aligned, a
    /// setpoint given: both thrusters at this fraction of their forward
    /// limit for a straight run (at most 5 s) until the speed-up aligns
    /// the heading; 0 = no run (motors neutral until aligned), [0, 0.5].
    pub align_thrust_frac: f64,
    /// NAV_PREDICT: the controller is fed the state (and the reference)
    /// predicted this share of a control period ahead on the nominal model
    /// with the thrust and disturbance now, so the held command is computed
    /// for the middle of its hold (0.5) rather than its start (0), [0, 1].
    pub predict_share: f64,
}

impl Default for NavParams {
    fn default() -> Self {
        Self {
            dr_max_std_m: 0.5,
            align_thrust_frac: 0.3,
            predict_share: 0.0,
        }
    }
}

/// Geofence (FENCE_*).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FenceParams {
    /// FENCE_ENABLE: check the fence polygons.
    pub enable: bool,
    /// FENCE_ACTION: action on breach.
    pub action: FenceAction,
    /// FENCE_MARGIN: distance inside the fence at which a breach is declared, m, [0, 100].
    pub margin_m: f64,
}

impl Default for FenceParams {
    fn default() -> Self {
        Self {
            enable: true,
            action: FenceAction::Hold,
            margin_m: 2.0,
        }
    }
}

/// Every tunable of the autopilot. See the module docs for the TOML/JSON shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// CTRL_TYPE: the tracker that runs.
    pub controller: ControllerKind,
    /// LOOP_RATE_HZ: control loop rate, Hz, [1, 1000].
    pub loop_rate_hz: f64,
    /// ARMING_CHECK: bitmask of pre-arm checks, ArduPilot meaning: 0 none, 1 all.
    pub arming_check: u32,
    /// SYSID_THISMAV: the vehicle's MAVLink system id, [1, 255]; every
    /// ground-station frame carries it, and only messages addressed to it
    /// (or to 0, broadcast) are obeyed. A change applies at once.
    pub sysid_thismav: u8,
    /// ALLOC_SURGE_MIN: share of each thruster's forward limit kept for
    /// surge when forward surge is asked, [0, 0.9] (see [`crate::allocation`]).
    pub alloc_surge_min: f64,
    /// ALLOC_LAG_COMP: share of the thruster model's lag the command leads
    /// by, [0, 1] (see [`crate::allocation::lag_lead`]): 0 sends the
    /// allocated thrust, 1 the command that brings the modelled thrust to it
    /// in one period.
    pub alloc_lag_comp: f64,
    /// ALLOC_LAG_EST: memory of the online thruster time-constant estimate
    /// from the board's measured thrust, s ([`crate::allocation::LagEstimator`]);
    /// the thruster model then also starts each tick from the measurement.
    /// 0: the measurement is not used, the model runs open loop on the
    /// nominal `thruster_tau_s`. [0, 600].
    pub alloc_lag_est_s: f64,
    /// IDA-PBC gains (IDA_*).
    pub ida_pbc: IdaPbcGains,
    /// Disturbance observer (OBS_*).
    pub observer: ObserverParams,
    /// Baseline gains (LOS_*).
    pub los_pid: LosPidGains,
    /// Mission and speed limits (WP_*, SPEED_MAX).
    pub mission: MissionParams,
    /// Failsafes (FS_*).
    pub failsafe: FailsafeParams,
    /// Geofence (FENCE_*).
    pub fence: FenceParams,
    /// Estimator use by the control loop (NAV_*).
    pub nav: NavParams,
    /// Identification manoeuvres (IDENT_*, [`crate::ident`]).
    pub ident: IdentParams,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            controller: ControllerKind::IdaPbc,
            loop_rate_hz: 50.0,
            arming_check: 1,
            sysid_thismav: 1,
            alloc_surge_min: 0.2,
            alloc_lag_comp: 1.0,
            alloc_lag_est_s: 20.0,
            ida_pbc: IdaPbcGains::default(),
            observer: ObserverParams::default(),
            los_pid: LosPidGains::default(),
            mission: MissionParams::default(),
            failsafe: FailsafeParams::default(),
            fence: FenceParams::default(),
            nav: NavParams::default(),
            ident: IdentParams::default(),
        }
    }
}

/// How a parameter's f64 value is interpreted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum ParamKind {
    /// A real number.
    Float,
    /// An integer (bitmask).
    Int,
    /// 0 or 1.
    Bool,
    /// An enumeration, values min..=max.
    Enum,
}

/// One row of the parameter schema.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ParamSpec {
    /// MAVLink name, <= 16 characters.
    pub name: &'static str,
    /// Dotted path of the field in [`Params`]' JSON/TOML, e.g. `ida_pbc.kd1`.
    pub field: &'static str,
    /// Unit (SI), empty for dimensionless.
    pub unit: &'static str,
    /// Smallest accepted value.
    pub min: f64,
    /// Largest accepted value.
    pub max: f64,
    /// Value in [`Params::default`].
    pub default: f64,
    /// Interpretation of the value.
    pub kind: ParamKind,
    /// One-line description (for ground stations and the REST schema).
    pub description: &'static str,
}

struct Entry {
    spec: ParamSpec,
    get: fn(&Params) -> f64,
    set: fn(&mut Params, f64),
}

macro_rules! float {
    ($name:literal, $field:literal, $unit:literal, $min:expr, $max:expr, $def:expr, $desc:literal, |$p:ident| $place:expr) => {
        Entry {
            spec: ParamSpec {
                name: $name,
                field: $field,
                unit: $unit,
                min: $min,
                max: $max,
                default: $def,
                kind: ParamKind::Float,
                description: $desc,
            },
            get: |$p: &Params| $place,
            set: |$p: &mut Params, v: f64| $place = v,
        }
    };
}

macro_rules! flag {
    ($name:literal, $field:literal, $def:expr, $desc:literal, |$p:ident| $place:expr) => {
        Entry {
            spec: ParamSpec {
                name: $name,
                field: $field,
                unit: "",
                min: 0.0,
                max: 1.0,
                default: $def,
                kind: ParamKind::Bool,
                description: $desc,
            },
            get: |$p: &Params| if $place { 1.0 } else { 0.0 },
            set: |$p: &mut Params, v: f64| $place = v != 0.0,
        }
    };
}

fn gcs_to(v: GcsFailsafe) -> f64 {
    match v {
        GcsFailsafe::Disabled => 0.0,
        GcsFailsafe::Enabled => 1.0,
        GcsFailsafe::EnabledContinueAuto => 2.0,
    }
}
fn gcs_from(v: f64) -> GcsFailsafe {
    match v as i64 {
        0 => GcsFailsafe::Disabled,
        1 => GcsFailsafe::Enabled,
        _ => GcsFailsafe::EnabledContinueAuto,
    }
}
fn fs_to(v: FailsafeAction) -> f64 {
    match v {
        FailsafeAction::None => 0.0,
        FailsafeAction::Rtl => 1.0,
        FailsafeAction::Hold => 2.0,
    }
}
fn fs_from(v: f64) -> FailsafeAction {
    match v as i64 {
        0 => FailsafeAction::None,
        1 => FailsafeAction::Rtl,
        _ => FailsafeAction::Hold,
    }
}
fn fence_to(v: FenceAction) -> f64 {
    match v {
        FenceAction::Report => 0.0,
        FenceAction::Rtl => 1.0,
        FenceAction::Hold => 2.0,
    }
}
fn fence_from(v: f64) -> FenceAction {
    match v as i64 {
        0 => FenceAction::Report,
        1 => FenceAction::Rtl,
        _ => FenceAction::Hold,
    }
}
fn ctrl_to(v: ControllerKind) -> f64 {
    match v {
        ControllerKind::IdaPbc => 0.0,
        ControllerKind::LosPid => 1.0,
    }
}
fn ctrl_from(v: f64) -> ControllerKind {
    if v == 1.0 {
        ControllerKind::LosPid
    } else {
        ControllerKind::IdaPbc
    }
}

/// Largest value an integer parameter may take (exact in f32, MAVLink REAL32).
const INT_MAX_F32_EXACT: f64 = 16_777_215.0;

static TABLE: &[Entry] = &[
    Entry {
        spec: enum_spec(
            "CTRL_TYPE",
            "controller",
            1.0,
            0.0,
            "Tracker: 0 IDA-PBC (paper), 1 LOS+PID baseline",
        ),
        get: |p| ctrl_to(p.controller),
        set: |p, v| p.controller = ctrl_from(v),
    },
    float!(
        "LOOP_RATE_HZ",
        "loop_rate_hz",
        "Hz",
        1.0,
        1000.0,
        50.0,
        "Control loop rate",
        |p| p.loop_rate_hz
    ),
    Entry {
        spec: ParamSpec {
            name: "ARMING_CHECK",
            field: "arming_check",
            unit: "",
            min: 0.0,
            max: INT_MAX_F32_EXACT,
            default: 1.0,
            kind: ParamKind::Int,
            description: "Pre-arm checks bitmask: 0 none, 1 all (ArduPilot meaning)",
        },
        get: |p| p.arming_check as f64,
        set: |p, v| p.arming_check = v as u32,
    },
    Entry {
        spec: ParamSpec {
            name: "SYSID_THISMAV",
            field: "sysid_thismav",
            unit: "",
            min: 1.0,
            max: 255.0,
            default: 1.0,
            kind: ParamKind::Int,
            description: "MAVLink system id of this vehicle (applies at once)",
        },
        get: |p| f64::from(p.sysid_thismav),
        set: |p, v| p.sysid_thismav = v.clamp(1.0, 255.0) as u8,
    },
    float!(
        "ALLOC_SURGE_MIN",
        "alloc_surge_min",
        "",
        0.0,
        0.9,
        0.2,
        "Share of the forward thrust per side kept for surge at full yaw",
        |p| p.alloc_surge_min
    ),
    float!(
        "ALLOC_LAG_COMP",
        "alloc_lag_comp",
        "",
        0.0,
        1.0,
        1.0,
        "Share of the thruster model's lag the command leads by (0 off, 1 one-period inversion)",
        |p| p.alloc_lag_comp
    ),
    float!(
        "ALLOC_LAG_EST",
        "alloc_lag_est_s",
        "s",
        0.0,
        600.0,
        20.0,
        "Memory of the thruster lag estimate from the board's measured thrust (0: measurement unused, nominal lag)",
        |p| p.alloc_lag_est_s
    ),
    float!(
        "IDA_KD1",
        "ida_pbc.kd1",
        "1/s",
        0.01,
        50.0,
        1.0,
        "IDA-PBC potential gain Kd1 (eq. 30); tied to IDA_KD2",
        |p| p.ida_pbc.kd1
    ),
    float!(
        "IDA_KD2",
        "ida_pbc.kd2",
        "1/s",
        0.01,
        50.0,
        1.0,
        "IDA-PBC potential gain Kd2 (eq. 30); tied to IDA_KD1",
        |p| p.ida_pbc.kd2
    ),
    float!(
        "IDA_S22_U",
        "ida_pbc.s22_u",
        "N s/m",
        -100000.0,
        -0.01,
        -500.0,
        "IDA-PBC surge damping injection S22_11 (eq. 38), < 0",
        |p| p.ida_pbc.s22_u
    ),
    float!(
        "IDA_S22_R",
        "ida_pbc.s22_r",
        "N m s",
        -100000.0,
        -0.01,
        -25.0,
        "IDA-PBC yaw damping injection S22_33 (eq. 38), < 0",
        |p| p.ida_pbc.s22_r
    ),
    float!(
        "IDA_DELTA",
        "ida_pbc.delta_m",
        "m",
        0.05,
        10.0,
        0.6,
        "Look-ahead distance delta ahead of the CG",
        |p| p.ida_pbc.delta_m
    ),
    flag!(
        "IDA_CG_COMP",
        "ida_pbc.cg_comp",
        1.0,
        "Shift the tracked point by delta along the path so the CG lands on it",
        |p| p.ida_pbc.cg_comp
    ),
    float!(
        "IDA_CG_VMIN",
        "ida_pbc.cg_comp_min_speed_m_s",
        "m/s",
        0.01,
        10.0,
        0.2,
        "Reference speed for the full CG shift (fades out at half)",
        |p| p.ida_pbc.cg_comp_min_speed_m_s
    ),
    flag!(
        "IDA_CG_SLIP",
        "ida_pbc.cg_comp_sideslip",
        1.0,
        "CG shift along the modelled heading (tangent minus sideslip)",
        |p| p.ida_pbc.cg_comp_sideslip
    ),
    float!(
        "IDA_CG_YAWFRAC",
        "ida_pbc.cg_comp_yaw_frac",
        "",
        0.0,
        1.0,
        0.8,
        "Share of the largest yaw moment the CG-shift heading may ask (0: unlimited)",
        |p| p.ida_pbc.cg_comp_yaw_frac
    ),
    float!(
        "IDA_CG_HDG_BW",
        "ida_pbc.cg_comp_heading_bw_rad_s",
        "rad/s",
        0.5,
        50.0,
        4.0,
        "Bandwidth of the CG-shift heading filter",
        |p| p.ida_pbc.cg_comp_heading_bw_rad_s
    ),
    float!(
        "IDA_ZETA_SAT",
        "ida_pbc.zeta_sat_m",
        "m",
        0.0,
        100.0,
        2.0,
        "Look-ahead error where the potential's gradient bends (bounded catch-up); 0 = quadratic",
        |p| p.ida_pbc.zeta_sat_m
    ),
    flag!(
        "OBS_ENABLE",
        "observer.enable",
        1.0,
        "Run the disturbance observer (eqs. 16-19)",
        |p| p.observer.enable
    ),
    float!(
        "OBS_ALPHA_U",
        "observer.alpha_u",
        "1/s",
        0.0,
        1000.0,
        1.5,
        "Observer gain alpha, surge",
        |p| p.observer.alpha_u
    ),
    float!(
        "OBS_ALPHA_V",
        "observer.alpha_v",
        "1/s",
        0.0,
        1000.0,
        1.5,
        "Observer gain alpha, sway",
        |p| p.observer.alpha_v
    ),
    float!(
        "OBS_ALPHA_R",
        "observer.alpha_r",
        "1/s",
        0.0,
        1000.0,
        1.5,
        "Observer gain alpha, yaw",
        |p| p.observer.alpha_r
    ),
    float!(
        "OBS_CUR_GAIN",
        "observer.current_gain_per_s",
        "1/s",
        0.0,
        10.0,
        0.0,
        "Observer: rate of the world-frame current estimate (0: paper's observer)",
        |p| p.observer.current_gain_per_s
    ),
    float!(
        "LOS_POS_P",
        "los_pid.pos_p",
        "1/s",
        0.0,
        20.0,
        LosPidGains::DEFAULT.pos_p,
        "Baseline: desired-velocity correction per metre of position error",
        |p| p.los_pid.pos_p
    ),
    float!(
        "LOS_SPD_MAX",
        "los_pid.speed_max_m_s",
        "m/s",
        0.1,
        20.0,
        LosPidGains::DEFAULT.speed_max_m_s,
        "Baseline: largest desired speed",
        |p| p.los_pid.speed_max_m_s
    ),
    float!(
        "LOS_SPD_FF",
        "los_pid.spd_ff",
        "N s/m",
        0.0,
        10000.0,
        LosPidGains::DEFAULT.spd_ff,
        "Baseline: surge force per m/s of desired speed",
        |p| p.los_pid.spd_ff
    ),
    float!(
        "LOS_SPD_AFF",
        "los_pid.spd_aff",
        "kg",
        0.0,
        10000.0,
        LosPidGains::DEFAULT.spd_aff,
        "Baseline: surge force per m/s^2 of desired acceleration",
        |p| p.los_pid.spd_aff
    ),
    float!(
        "LOS_SPD_P",
        "los_pid.spd_p",
        "N s/m",
        0.0,
        100000.0,
        LosPidGains::DEFAULT.spd_p,
        "Baseline: speed loop P",
        |p| p.los_pid.spd_p
    ),
    float!(
        "LOS_SPD_I",
        "los_pid.spd_i",
        "N/m",
        0.0,
        100000.0,
        LosPidGains::DEFAULT.spd_i,
        "Baseline: speed loop I",
        |p| p.los_pid.spd_i
    ),
    float!(
        "LOS_SPD_IMAX",
        "los_pid.spd_imax_n",
        "N",
        0.0,
        10000.0,
        LosPidGains::DEFAULT.spd_imax_n,
        "Baseline: speed integrator limit",
        |p| p.los_pid.spd_imax_n
    ),
    float!(
        "LOS_HDG_P",
        "los_pid.hdg_p",
        "1/s",
        0.0,
        50.0,
        LosPidGains::DEFAULT.hdg_p,
        "Baseline: desired yaw rate per rad of heading error",
        |p| p.los_pid.hdg_p
    ),
    float!(
        "LOS_RAT_MAX",
        "los_pid.rate_max_rad_s",
        "rad/s",
        0.05,
        10.0,
        LosPidGains::DEFAULT.rate_max_rad_s,
        "Baseline: largest desired yaw rate",
        |p| p.los_pid.rate_max_rad_s
    ),
    float!(
        "LOS_RAT_FF",
        "los_pid.rat_ff",
        "N m s",
        0.0,
        10000.0,
        LosPidGains::DEFAULT.rat_ff,
        "Baseline: yaw moment per rad/s of desired rate",
        |p| p.los_pid.rat_ff
    ),
    float!(
        "LOS_RAT_P",
        "los_pid.rat_p",
        "N m s",
        0.0,
        100000.0,
        LosPidGains::DEFAULT.rat_p,
        "Baseline: yaw-rate loop P",
        |p| p.los_pid.rat_p
    ),
    float!(
        "LOS_RAT_I",
        "los_pid.rat_i",
        "N m",
        0.0,
        100000.0,
        LosPidGains::DEFAULT.rat_i,
        "Baseline: yaw-rate loop I",
        |p| p.los_pid.rat_i
    ),
    float!(
        "LOS_RAT_D",
        "los_pid.rat_d",
        "N m s^2",
        0.0,
        10000.0,
        LosPidGains::DEFAULT.rat_d,
        "Baseline: yaw-rate loop D (on measurement)",
        |p| p.los_pid.rat_d
    ),
    float!(
        "LOS_RAT_IMAX",
        "los_pid.rat_imax_n_m",
        "N m",
        0.0,
        10000.0,
        LosPidGains::DEFAULT.rat_imax_n_m,
        "Baseline: yaw-rate integrator limit",
        |p| p.los_pid.rat_imax_n_m
    ),
    float!(
        "WP_SPEED",
        "mission.wp_speed_m_s",
        "m/s",
        0.1,
        10.0,
        1.5,
        "Cruise speed between waypoints (<= SPEED_MAX)",
        |p| p.mission.wp_speed_m_s
    ),
    float!(
        "WP_ACCEL",
        "mission.wp_accel_m_s2",
        "m/s^2",
        0.05,
        10.0,
        0.5,
        "Acceleration limit of waypoint trajectories",
        |p| p.mission.wp_accel_m_s2
    ),
    float!(
        "WP_RADIUS",
        "mission.wp_radius_m",
        "m",
        0.1,
        100.0,
        1.0,
        "Waypoint acceptance radius",
        |p| p.mission.wp_radius_m
    ),
    float!(
        "SPEED_MAX",
        "mission.speed_max_m_s",
        "m/s",
        0.1,
        20.0,
        2.5,
        "Largest speed any reference may ask",
        |p| p.mission.speed_max_m_s
    ),
    Entry {
        spec: enum_spec(
            "FS_GCS_ENABLE",
            "failsafe.gcs_enable",
            2.0,
            1.0,
            "GCS failsafe: 0 off, 1 on, 2 on but continue in AUTO",
        ),
        get: |p| gcs_to(p.failsafe.gcs_enable),
        set: |p, v| p.failsafe.gcs_enable = gcs_from(v),
    },
    Entry {
        spec: enum_spec(
            "FS_ACTION",
            "failsafe.action",
            2.0,
            2.0,
            "Failsafe action: 0 none, 1 RTL, 2 Hold",
        ),
        get: |p| fs_to(p.failsafe.action),
        set: |p, v| p.failsafe.action = fs_from(v),
    },
    float!(
        "FS_TIMEOUT",
        "failsafe.timeout_s",
        "s",
        1.0,
        120.0,
        5.0,
        "GCS heartbeat silence before the failsafe",
        |p| p.failsafe.timeout_s
    ),
    float!(
        "FS_EKF_THRESH",
        "failsafe.ekf_thresh_m",
        "m",
        0.05,
        100.0,
        2.0,
        "Estimator position std above which the estimate is unusable",
        |p| p.failsafe.ekf_thresh_m
    ),
    float!(
        "FS_BOARD_TMO",
        "failsafe.board_timeout_s",
        "s",
        0.05,
        10.0,
        0.5,
        "Board silence before motors go neutral",
        |p| p.failsafe.board_timeout_s
    ),
    float!(
        "BATT_LOW_VOLT",
        "failsafe.batt_low_volt_v",
        "V",
        0.0,
        100.0,
        0.0,
        "Battery voltage for the low-battery failsafe (0 off)",
        |p| p.failsafe.batt_low_volt_v
    ),
    float!(
        "BATT_LOW_TIMER",
        "failsafe.batt_low_timer_s",
        "s",
        0.0,
        120.0,
        10.0,
        "Time below BATT_LOW_VOLT before the failsafe",
        |p| p.failsafe.batt_low_timer_s
    ),
    Entry {
        spec: enum_spec(
            "BATT_FS_LOW_ACT",
            "failsafe.batt_fs_low_act",
            2.0,
            0.0,
            "Low-battery failsafe action: 0 none, 1 RTL, 2 Hold",
        ),
        get: |p| fs_to(p.failsafe.batt_fs_low_act),
        set: |p, v| p.failsafe.batt_fs_low_act = fs_from(v),
    },
    flag!(
        "FENCE_ENABLE",
        "fence.enable",
        1.0,
        "Check the geofence",
        |p| p.fence.enable
    ),
    Entry {
        spec: enum_spec(
            "FENCE_ACTION",
            "fence.action",
            2.0,
            2.0,
            "Fence breach action: 0 report, 1 RTL, 2 Hold",
        ),
        get: |p| fence_to(p.fence.action),
        set: |p, v| p.fence.action = fence_from(v),
    },
    float!(
        "FENCE_MARGIN",
        "fence.margin_m",
        "m",
        0.0,
        100.0,
        2.0,
        "Distance inside the fence at which a breach is declared",
        |p| p.fence.margin_m
    ),
    float!(
        "NAV_DR_MAX_STD",
        "nav.dr_max_std_m",
        "m",
        0.05,
        100.0,
        0.5,
        "Dead-reckoned position std up to which control continues in a GNSS outage",
        |p| p.nav.dr_max_std_m
    ),
    float!(
        "NAV_PREDICT",
        "nav.predict_share",
        "",
        0.0,
        1.0,
        0.0,
        "Share of a control period the state and reference are predicted ahead for the law",
        |p| p.nav.predict_share
    ),
    float!(
        "NAV_ALIGN_THR",
        "nav.align_thrust_frac",
        "",
        0.0,
        0.5,
        0.3,
        "Single-antenna heading alignment run: thrust per side, fraction of its limit (0 off)",
        |p| p.nav.align_thrust_frac
    ),
    float!(
        "IDENT_STEP_T",
        "ident.step_s",
        "s",
        2.0,
        60.0,
        6.0,
        "Identification: duration of each surge step, the coast and the zig-zag approach",
        |p| p.ident.step_s
    ),
    float!(
        "IDENT_SURGE_MAX",
        "ident.surge_max_frac",
        "",
        0.1,
        1.0,
        0.8,
        "Identification: largest surge step, fraction of the forward thrust limit",
        |p| p.ident.surge_max_frac
    ),
    float!(
        "IDENT_SURGE_N",
        "ident.surge_steps",
        "",
        1.0,
        6.0,
        3.0,
        "Identification: number of surge steps up to IDENT_SURGE_MAX (rounded)",
        |p| p.ident.surge_steps
    ),
    float!(
        "IDENT_ZZ_DEG",
        "ident.zigzag_deg",
        "deg",
        5.0,
        45.0,
        20.0,
        "Identification: zig-zag heading change that switches the differential thrust",
        |p| p.ident.zigzag_deg
    ),
    float!(
        "IDENT_ZZ_THR",
        "ident.zigzag_thrust_frac",
        "",
        0.1,
        0.8,
        0.4,
        "Identification: mean thrust per side in zig-zag and turns, fraction of the forward limit",
        |p| p.ident.zigzag_thrust_frac
    ),
    float!(
        "IDENT_ZZ_DIFF",
        "ident.zigzag_diff_frac",
        "",
        0.05,
        0.8,
        0.3,
        "Identification: differential thrust (rudder), +/- fraction of the forward limit per side",
        |p| p.ident.zigzag_diff_frac
    ),
    float!(
        "IDENT_ZZ_N",
        "ident.zigzag_switches",
        "",
        2.0,
        12.0,
        6.0,
        "Identification: zig-zag switches (rounded)",
        |p| p.ident.zigzag_switches
    ),
    float!(
        "IDENT_TURN_T",
        "ident.turn_s",
        "s",
        5.0,
        120.0,
        20.0,
        "Identification: duration of each turning circle (starboard, then port)",
        |p| p.ident.turn_s
    ),
];

const fn enum_spec(
    name: &'static str,
    field: &'static str,
    max: f64,
    default: f64,
    description: &'static str,
) -> ParamSpec {
    ParamSpec {
        name,
        field,
        unit: "",
        min: 0.0,
        max,
        default,
        kind: ParamKind::Enum,
        description,
    }
}

/// The parameter schema, in display order.
pub fn specs() -> impl Iterator<Item = &'static ParamSpec> {
    TABLE.iter().map(|e| &e.spec)
}

/// The schema row of `name` (case-sensitive, MAVLink spelling).
pub fn spec(name: &str) -> Option<&'static ParamSpec> {
    entry(name).map(|e| &e.spec)
}

/// Number of parameters (MAVLink `param_count`).
pub fn count() -> usize {
    TABLE.len()
}

/// The schema as a slice-like list of specs (alias of [`specs`], for MAVLink index access).
pub static PARAMS: std::sync::LazyLock<Vec<ParamSpec>> =
    std::sync::LazyLock::new(|| specs().copied().collect());

fn entry(name: &str) -> Option<&'static Entry> {
    TABLE.iter().find(|e| e.spec.name == name)
}

fn check_spec(spec: &ParamSpec, value: f64) -> Result<(), ParamError> {
    let name = spec.name;
    if !value.is_finite() {
        return Err(ParamError::NonFinite { name, value });
    }
    if value < spec.min || value > spec.max {
        return Err(ParamError::OutOfRange {
            name,
            value,
            min: spec.min,
            max: spec.max,
        });
    }
    if spec.kind != ParamKind::Float && value.fract() != 0.0 {
        return Err(ParamError::NotInteger { name, value });
    }
    Ok(())
}

/// Stable range of a velocity-loop gain g at sample time ts with inertia m
/// and hull damping d: pole 1 - (g + d) ts / m in (-1, 1), i.e.
/// g + d in (0, 2 m / ts).
fn loop_pole(gain_plus_damping: f64, ts: f64, m: f64) -> f64 {
    1.0 - gain_plus_damping * ts / m
}

/// Checks the fields of `p` under `prefix` (a dotted field path such as
/// `"ida_pbc."`) against their table rows. The controllers' own `validate`
/// call this, so a gain's range is written once, in [`TABLE`].
pub(crate) fn check_section(p: &Params, prefix: &str) -> Result<(), ParamError> {
    for e in TABLE.iter().filter(|e| e.spec.field.starts_with(prefix)) {
        check_spec(&e.spec, (e.get)(p))?;
    }
    Ok(())
}

impl Params {
    /// The one validation: every field against its schema row, then the
    /// cross-checks (Kd1 = Kd2, WP_SPEED <= SPEED_MAX, velocity-loop poles at
    /// LOOP_RATE_HZ for the model `model`). The error names the parameter.
    pub fn validate(&self, model: &VesselParams) -> Result<(), ParamError> {
        model.validate()?;
        self.check_spec_all()?;
        let ida = &self.ida_pbc;
        if ida.kd2 != ida.kd1 {
            return Err(ParamError::Inconsistent {
                name: "IDA_KD2",
                value: ida.kd2,
                reason: "must equal IDA_KD1: H_d (eq. 40) is non-increasing only for Kd1 = Kd2",
            });
        }
        if self.mission.wp_speed_m_s > self.mission.speed_max_m_s {
            return Err(ParamError::Inconsistent {
                name: "WP_SPEED",
                value: self.mission.wp_speed_m_s,
                reason: "must not exceed SPEED_MAX",
            });
        }
        let ts = 1.0 / self.loop_rate_hz;
        // IDA-PBC: m nu~_dot = S22 nu~ (eq. 39), sampled: pole 1 + S22 Ts / m.
        // The baseline: m nu_dot = -(P + d) nu + ..., pole 1 - (P + d) Ts / m.
        let loops: [(&'static str, &'static str, f64, f64, f64); 4] = [
            ("IDA_S22_U", "surge", -ida.s22_u, 0.0, model.m11_kg),
            ("IDA_S22_R", "yaw", -ida.s22_r, 0.0, model.m33_kg_m2),
            (
                "LOS_SPD_P",
                "surge",
                self.los_pid.spd_p,
                model.d11_n_s_m,
                model.m11_kg,
            ),
            (
                "LOS_RAT_P",
                "yaw",
                self.los_pid.rat_p,
                model.d33_n_m_s,
                model.m33_kg_m2,
            ),
        ];
        let flying = match self.controller {
            ControllerKind::IdaPbc => "IDA",
            ControllerKind::LosPid => "LOS",
        };
        for (name, loop_name, gain, damping, m) in loops {
            // Only the controller that flies is held to the loop rate: the
            // other one's gains are checked when it is switched in.
            if !name.starts_with(flying) {
                continue;
            }
            let pole = loop_pole(gain + damping, ts, m);
            if !(pole > -1.0 && pole < 1.0) {
                let value = if name.starts_with("IDA") { -gain } else { gain };
                let (lo, hi) = (-damping, 2.0 * m / ts - damping);
                let (min, max) = if name.starts_with("IDA") {
                    (-hi, -lo)
                } else {
                    (lo, hi)
                };
                return Err(ParamError::Unstable {
                    name,
                    value,
                    loop_name,
                    loop_rate_hz: self.loop_rate_hz,
                    pole,
                    min,
                    max,
                });
            }
        }
        if self.controller == ControllerKind::IdaPbc {
            self.check_loop_radius(model, None)?;
        }
        Ok(())
    }

    /// The sampled-data check of the IDA-PBC loop ([`crate::control::stability`]).
    /// `changed` names the parameter just set (it is then the one blamed);
    /// otherwise the first of the loop's parameters whose default value
    /// would make the loop pass is named, else LOOP_RATE_HZ.
    fn check_loop_radius(
        &self,
        model: &VesselParams,
        changed: Option<&'static str>,
    ) -> Result<(), ParamError> {
        let r = stability::radius(&self.loop_spec(model));
        if r.is_stable() {
            return Ok(());
        }
        let candidates = [
            "IDA_KD1",
            "IDA_S22_U",
            "IDA_S22_R",
            "IDA_DELTA",
            "OBS_ALPHA_U",
            "OBS_ALPHA_V",
            "OBS_ALPHA_R",
        ];
        let name = changed
            .filter(|n| candidates.contains(n) || *n == "LOOP_RATE_HZ" || *n == "IDA_KD2")
            .or_else(|| {
                candidates.into_iter().find(|n| {
                    let e = entry(n).expect("candidate in the table");
                    let mut p = self.clone();
                    Self::set_tied(&mut p, e, e.spec.default);
                    stability::radius(&p.loop_spec(model)).is_stable()
                })
            })
            .unwrap_or("LOOP_RATE_HZ");
        let e = entry(name).expect("named parameter in the table");
        Err(ParamError::LoopRadius {
            name: e.spec.name,
            value: (e.get)(self),
            loop_rate_hz: self.loop_rate_hz,
            radius: r.normalised,
            speed_m_s: r.speed_m_s,
            range: self.stable_range(model, e),
        })
    }

    /// What the stability check is run on: the loop these parameters fly on
    /// `model` (the nominal plant; set `truth` for another boat).
    pub fn loop_spec(&self, model: &VesselParams) -> stability::LoopSpec {
        stability::LoopSpec {
            gains: self.ida_pbc,
            alpha_per_s: self.observer.enable.then(|| self.observer.alpha_per_s()),
            model: model.clone(),
            loop_rate_hz: self.loop_rate_hz,
            // The estimator feeds the loop the bias-corrected, unfiltered rate.
            rate_filter_s: 0.0,
            truth: None,
            lag_comp: self.alloc_lag_comp,
            predict_share: self.nav.predict_share,
        }
    }

    /// Sets `e` to `value`, keeping Kd1 = Kd2.
    fn set_tied(p: &mut Params, e: &Entry, value: f64) {
        (e.set)(p, value);
        match e.spec.name {
            "IDA_KD1" => p.ida_pbc.kd2 = value,
            "IDA_KD2" => p.ida_pbc.kd1 = value,
            _ => {}
        }
    }

    /// The values of `e` (a 48-point scan of its table range, logarithmic
    /// by magnitude) that pass the loop check with the rest kept, as the
    /// runs of neighbouring passing scan points: the stable set need not be
    /// one interval (a low observer gain can pass where a middle one fails),
    /// and its hull would name values that are refused.
    fn stable_range(&self, model: &VesselParams, e: &Entry) -> String {
        let (lo, hi) = (e.spec.min, e.spec.max);
        // Magnitudes scanned from a to b, with the sign of the range.
        let (sign, a, b) = if hi <= 0.0 {
            (-1.0, hi.abs().max(1e-2), lo.abs())
        } else {
            (1.0, lo.max(1e-2), hi)
        };
        let n = 48;
        let scan: Vec<(f64, bool)> = (0..n)
            .map(|i| {
                let v = sign * a * (b / a).powf(i as f64 / (n - 1) as f64);
                let mut p = self.clone();
                Self::set_tied(&mut p, e, v);
                let ok = p.check_spec_all().is_ok()
                    && stability::radius(&p.loop_spec(model)).is_stable();
                (v, ok)
            })
            .collect();
        let runs: Vec<String> = scan
            .chunk_by(|x, y| x.1 == y.1)
            .filter(|run| run[0].1)
            .map(|run| {
                let (x, y) = (run[0].0, run[run.len() - 1].0);
                format!("[{:.3}, {:.3}]", x.min(y), x.max(y))
            })
            .collect();
        if runs.is_empty() {
            format!("for no value in [{lo}, {hi}]")
        } else {
            format!("for values in {}", runs.join(" or "))
        }
    }

    /// Every field against its schema row.
    fn check_spec_all(&self) -> Result<(), ParamError> {
        for e in TABLE {
            check_spec(&e.spec, (e.get)(self))?;
        }
        Ok(())
    }

    /// Value of parameter `name` (MAVLink spelling), `None` if unknown.
    pub fn get(&self, name: &str) -> Option<f64> {
        entry(name).map(|e| (e.get)(self))
    }

    /// As [`get`](Self::get), as MAVLink's REAL32.
    pub fn get_f32(&self, name: &str) -> Option<f32> {
        self.get(name).map(|v| v as f32)
    }

    /// Sets parameter `name` to `value` if the whole set then passes
    /// [`validate`](Self::validate); otherwise nothing changes and the error
    /// names the parameter, the bound and the value. Returns every parameter
    /// whose value changed, with its new value (IDA_KD1 and IDA_KD2 move
    /// together), so a ground station can be told about each.
    pub fn set(
        &mut self,
        name: &str,
        value: f64,
        model: &VesselParams,
    ) -> Result<Vec<(&'static str, f64)>, ParamError> {
        let e = entry(name).ok_or_else(|| ParamError::UnknownName {
            name: name.to_string(),
        })?;
        check_spec(&e.spec, value)?;
        let mut next = self.clone();
        Self::set_tied(&mut next, e, value);
        next.validate(model).map_err(|err| match err {
            ParamError::LoopRadius { .. } => next
                .check_loop_radius(model, Some(e.spec.name))
                .err()
                .unwrap_or(err),
            other => other,
        })?;
        let changed = TABLE
            .iter()
            .filter(|t| (t.get)(&next) != (t.get)(self))
            .map(|t| (t.spec.name, (t.get)(&next)))
            .collect();
        *self = next;
        Ok(changed)
    }

    /// Sets parameter `name` after checking `value` against its schema row
    /// only (finite, in range, whole for integer kinds), without the
    /// cross-checks of [`validate`](Self::validate): for loading a parameter
    /// file, whose lines come in any order. Validate the whole set after the
    /// last line. IDA_KD1 and IDA_KD2 move together, as in [`set`](Self::set).
    pub fn set_in_range(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        let e = entry(name).ok_or_else(|| ParamError::UnknownName {
            name: name.to_string(),
        })?;
        check_spec(&e.spec, value)?;
        Self::set_tied(self, e, value);
        Ok(())
    }

    /// As [`set`](Self::set) from MAVLink's REAL32.
    pub fn set_f32(
        &mut self,
        name: &str,
        value: f32,
        model: &VesselParams,
    ) -> Result<Vec<(&'static str, f64)>, ParamError> {
        self.set(name, f64::from(value), model)
    }

    /// Parses a TOML parameter file (sections as in the module docs; missing
    /// keys take their defaults, unknown keys are refused) and validates it.
    pub fn from_toml_str(text: &str, model: &VesselParams) -> Result<Self, ParamError> {
        let p: Params = toml::from_str(text).map_err(|e| ParamError::Toml(e.to_string()))?;
        p.validate(model)?;
        Ok(p)
    }

    /// The set as TOML (round-trips through [`from_toml_str`](Self::from_toml_str)).
    pub fn to_toml_string(&self) -> Result<String, ParamError> {
        toml::to_string(self).map_err(|e| ParamError::Toml(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boat() -> VesselParams {
        VesselParams::default()
    }

    #[test]
    fn defaults_are_valid_and_match_the_schema() {
        let p = Params::default();
        p.validate(&boat()).unwrap();
        for s in specs() {
            assert_eq!(p.get(s.name), Some(s.default), "{} default", s.name);
            assert!(s.min <= s.default && s.default <= s.max, "{}", s.name);
        }
    }

    #[test]
    fn names_fit_mavlink_and_are_unique() {
        let mut names: Vec<&str> = specs().map(|s| s.name).collect();
        assert!(
            names.iter().all(|n| n.len() <= 16 && n.is_ascii()),
            "{names:?}"
        );
        let n = names.len();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), n);
        assert_eq!(PARAMS.len(), count());
    }

    #[test]
    fn contract_names_exist() {
        for n in [
            "IDA_KD1",
            "IDA_KD2",
            "IDA_S22_U",
            "IDA_S22_R",
            "IDA_DELTA",
            "IDA_CG_COMP",
            "OBS_ENABLE",
            "OBS_ALPHA_U",
            "OBS_ALPHA_V",
            "OBS_ALPHA_R",
            "CTRL_TYPE",
            "LOOP_RATE_HZ",
            "WP_SPEED",
            "WP_ACCEL",
            "WP_RADIUS",
            "SPEED_MAX",
            "FS_GCS_ENABLE",
            "FS_ACTION",
            "FS_TIMEOUT",
            "FS_EKF_THRESH",
            "FS_BOARD_TMO",
            "BATT_LOW_VOLT",
            "BATT_LOW_TIMER",
            "BATT_FS_LOW_ACT",
            "FENCE_ENABLE",
            "FENCE_ACTION",
            "FENCE_MARGIN",
            "ARMING_CHECK",
            "SYSID_THISMAV",
            "LOS_POS_P",
            "LOS_SPD_P",
            "LOS_RAT_P",
        ] {
            assert!(spec(n).is_some(), "{n} missing");
        }
    }

    #[test]
    fn paper_yaw_damping_refused_at_5_hz_with_reason() {
        let mut p = Params {
            loop_rate_hz: 5.0,
            ..Params::default()
        };
        let e = p.set("IDA_S22_R", -1700.0, &boat()).unwrap_err();
        match &e {
            ParamError::Unstable {
                name,
                value,
                pole,
                min,
                ..
            } => {
                assert_eq!(*name, "IDA_S22_R");
                assert_eq!(*value, -1700.0);
                // 1 - 1700 * 0.2 / 44.5 = -6.64; stable only above -2 m33 / Ts = -445.
                assert!((pole + 6.640).abs() < 1e-3, "{pole}");
                assert!((min + 445.0).abs() < 1e-9, "{min}");
            }
            other => panic!("wrong error {other:?}"),
        }
        let msg = e.to_string();
        assert!(
            msg.contains("IDA_S22_R") && msg.contains("-1700") && msg.contains("LOOP_RATE_HZ = 5"),
            "{msg}"
        );
        assert_eq!(
            p.ida_pbc.s22_r,
            IdaPbcGains::default().s22_r,
            "refused set changes nothing"
        );
    }

    #[test]
    fn paper_yaw_damping_accepted_at_50_hz() {
        let mut p = Params::default();
        p.set("IDA_S22_R", -1700.0, &boat()).unwrap();
        assert_eq!(p.ida_pbc.s22_r, -1700.0);
    }

    #[test]
    fn lowering_the_loop_rate_is_refused_when_gains_would_go_unstable() {
        let mut p = Params::default();
        p.set("IDA_S22_R", -1700.0, &boat()).unwrap();
        let e = p.set("LOOP_RATE_HZ", 5.0, &boat()).unwrap_err();
        assert!(
            matches!(
                e,
                ParamError::Unstable {
                    name: "IDA_S22_R",
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(p.loop_rate_hz, 50.0);
    }

    #[test]
    fn out_of_range_names_parameter_bound_and_value() {
        let mut p = Params::default();
        let e = p.set("OBS_ALPHA_U", 5000.0, &boat()).unwrap_err();
        assert_eq!(
            e,
            ParamError::OutOfRange {
                name: "OBS_ALPHA_U",
                value: 5000.0,
                min: 0.0,
                max: 1000.0
            }
        );
        assert!(e.to_string().contains("[0, 1000]"));
    }

    #[test]
    fn positive_damping_injection_is_out_of_range() {
        let e = Params::default()
            .set("IDA_S22_U", 10.0, &boat())
            .unwrap_err();
        assert!(matches!(
            e,
            ParamError::OutOfRange {
                name: "IDA_S22_U",
                ..
            }
        ));
    }

    #[test]
    fn unknown_name_is_refused() {
        let e = Params::default().set("IDA_KD3", 1.0, &boat()).unwrap_err();
        assert_eq!(
            e,
            ParamError::UnknownName {
                name: "IDA_KD3".into()
            }
        );
        assert_eq!(Params::default().get("IDA_KD3"), None);
    }

    #[test]
    fn nan_is_refused() {
        let e = Params::default()
            .set_f32("IDA_DELTA", f32::NAN, &boat())
            .unwrap_err();
        assert!(matches!(
            e,
            ParamError::NonFinite {
                name: "IDA_DELTA",
                ..
            }
        ));
    }

    #[test]
    fn enum_must_be_integer_and_in_range() {
        let mut p = Params::default();
        assert!(matches!(
            p.set("FS_ACTION", 1.5, &boat()),
            Err(ParamError::NotInteger {
                name: "FS_ACTION",
                ..
            })
        ));
        assert!(matches!(
            p.set("FS_ACTION", 3.0, &boat()),
            Err(ParamError::OutOfRange {
                name: "FS_ACTION",
                ..
            })
        ));
        p.set("FS_GCS_ENABLE", 2.0, &boat()).unwrap();
        assert_eq!(p.failsafe.gcs_enable, GcsFailsafe::EnabledContinueAuto);
        p.set("CTRL_TYPE", 1.0, &boat()).unwrap();
        assert_eq!(p.controller, ControllerKind::LosPid);
        p.set("FENCE_ACTION", 0.0, &boat()).unwrap();
        assert_eq!(p.fence.action, FenceAction::Report);
    }

    #[test]
    fn kd_set_by_name_moves_both_and_reports_both() {
        let mut p = Params::default();
        let changed = p.set_f32("IDA_KD1", 0.65, &boat()).unwrap();
        let v = f64::from(0.65f32);
        assert_eq!(changed, vec![("IDA_KD1", v), ("IDA_KD2", v)]);
        assert_eq!((p.ida_pbc.kd1, p.ida_pbc.kd2), (v, v));
    }

    #[test]
    fn unequal_kd_in_a_file_is_refused_naming_kd2() {
        let e = Params::from_toml_str("[ida_pbc]\nkd1 = 1.0\nkd2 = 1.3\n", &boat()).unwrap_err();
        assert!(
            matches!(e, ParamError::Inconsistent { name: "IDA_KD2", value, .. } if value == 1.3),
            "{e}"
        );
    }

    #[test]
    fn wp_speed_above_speed_max_is_refused() {
        let e = Params::default().set("WP_SPEED", 3.0, &boat()).unwrap_err();
        assert!(
            matches!(
                e,
                ParamError::Inconsistent {
                    name: "WP_SPEED",
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn toml_round_trip_and_unknown_key() {
        let mut p = Params::default();
        p.set("IDA_S22_R", -80.0, &boat()).unwrap();
        p.set("FS_ACTION", 1.0, &boat()).unwrap();
        let text = p.to_toml_string().unwrap();
        assert_eq!(Params::from_toml_str(&text, &boat()).unwrap(), p);
        let e = Params::from_toml_str("[ida_pbc]\nkd = 1.0\n", &boat()).unwrap_err();
        assert!(matches!(&e, ParamError::Toml(m) if m.contains("kd")), "{e}");
        let partial = Params::from_toml_str(
            "loop_rate_hz = 100.0\n[failsafe]\naction = \"rtl\"\n",
            &boat(),
        )
        .unwrap();
        assert_eq!(partial.loop_rate_hz, 100.0);
        assert_eq!(partial.failsafe.action, FailsafeAction::Rtl);
    }

    #[test]
    fn json_shape_uses_snake_case_sections() {
        let v = serde_json::to_value(Params::default()).unwrap();
        assert_eq!(v["controller"], "ida-pbc");
        assert_eq!(v["ida_pbc"]["s22_r"], -25.0);
        assert_eq!(v["observer"]["alpha_u"], 1.5);
        assert_eq!(v["failsafe"]["gcs_enable"], "enabled");
        assert_eq!(v["mission"]["wp_speed_m_s"], 1.5);
        // The schema's `field` paths point at real JSON fields.
        for s in specs() {
            let mut node = &v;
            for part in s.field.split('.') {
                node = &node[part];
            }
            assert!(!node.is_null(), "{} -> {}", s.name, s.field);
        }
    }

    #[test]
    fn baseline_gain_too_high_for_the_rate_is_refused() {
        let mut p = Params {
            loop_rate_hz: 5.0,
            controller: ControllerKind::LosPid,
            ..Params::default()
        };
        // Yaw: pole 1 - (P + d33) Ts / m33 > -1 needs P < 2 m33 / Ts - d33 = 400.5 N m s at 5 Hz.
        let e = p.set("LOS_RAT_P", 500.0, &boat()).unwrap_err();
        assert!(
            matches!(
                e,
                ParamError::Unstable {
                    name: "LOS_RAT_P",
                    ..
                }
            ),
            "{e}"
        );
        p.set("LOS_RAT_P", 300.0, &boat()).unwrap();
    }

    /// At 5 Hz OBS_ALPHA_R passes at the bottom of its range and high up but
    /// not at 0.5: the refusal's range must not name 0.5 (the hull of the
    /// passing values did, "[0.010, 1000.000]"), and every range it names
    /// passes at its ends.
    #[test]
    fn a_refusal_names_only_values_that_pass() {
        let model = boat();
        let mut p = Params {
            loop_rate_hz: 5.0,
            ..Params::default()
        };
        p.observer.alpha_r = 0.5;
        let Err(ParamError::LoopRadius { name, range, .. }) = p.validate(&model) else {
            panic!("OBS_ALPHA_R 0.5 at 5 Hz is refused by the loop check");
        };
        assert_eq!(name, "OBS_ALPHA_R");
        let runs: Vec<(f64, f64)> = range
            .trim_start_matches("for values in ")
            .split(" or ")
            .map(|r| {
                let (a, b) = r
                    .trim_matches(|c| c == '[' || c == ']')
                    .split_once(", ")
                    .unwrap_or_else(|| panic!("range text {range:?}"));
                (a.parse().unwrap(), b.parse().unwrap())
            })
            .collect();
        assert!(
            runs.iter().all(|&(a, b)| !(a..=b).contains(&0.5)),
            "{range}"
        );
        for &(a, b) in &runs {
            for v in [a, b] {
                let mut q = p.clone();
                q.observer.alpha_r = v;
                assert!(q.validate(&model).is_ok(), "{v} of {range} is refused");
            }
        }
    }
}
