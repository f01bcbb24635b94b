//! Arming: the pre-arm checks (ArduPilot's "PreArm:" texts), their periodic
//! report while disarmed, arm and disarm.

use super::{MissionItem, Mode, Severity, Vehicle, VehicleError};
use crate::nav::{InitStage, NavHealth};

/// Period of the "PreArm:" reports while disarmed, s (ArduPilot's PREARM_DISPLAY_PERIOD).
pub const PREARM_REPORT_PERIOD_S: f64 = 30.0;

/// ArduPilot's force-arm / force-disarm magic number (COMPONENT_ARM_DISARM param2).
pub const FORCE_ARM_MAGIC: f32 = 21196.0;

/// Pre-arm refusal while a single-antenna GNSS has not aligned the heading
/// (`crate::nav`, "Heading": only a forward speed-up under own thrust
/// aligns it, never drift, and a disarmed boat has no thrust).
pub const HEADING_NOT_ALIGNED: &str = "heading not aligned: single-antenna GNSS needs forward motion \
     under thrust; drift in a current does not align it: use a dual-antenna receiver";

impl Vehicle {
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
    pub(super) fn report_prearm(&mut self, t_s: f64) {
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
}
