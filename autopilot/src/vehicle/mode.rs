//! Flight modes with ArduPilot Rover's `custom_mode` numbers, so MAVProxy and
//! QGroundControl name them, and the vehicle's mode changes.

use serde::{Deserialize, Serialize};

use super::executor::MissionRun;
use super::{MissionItem, Severity, Vehicle, VehicleError};

/// A vehicle mode. The discriminants are ArduPilot Rover's `custom_mode`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Mode {
    /// No autonomous control. There is no RC link on this boat, so MANUAL
    /// means motors neutral (the board's own neutral); the start-up mode.
    #[default]
    Manual = 0,
    /// Motors neutral and the boat drifts, as ArduPilot Rover's HOLD (boats
    /// cannot brake). Failsafes that must stop the motors go here.
    Hold = 4,
    /// Station keeping: hold the position where LOITER was entered.
    Loiter = 5,
    /// Fly the uploaded mission from the current item.
    Auto = 10,
    /// Go home along a smooth path, then station-keep at home.
    Rtl = 11,
    /// Go to the point given by DO_REPOSITION / SET_POSITION_TARGET_GLOBAL_INT,
    /// then station-keep there; with no target yet, station-keep where entered.
    Guided = 15,
}

impl Mode {
    /// Every mode, in custom_mode order (for AVAILABLE_MODES).
    pub const ALL: [Mode; 6] = [
        Mode::Manual,
        Mode::Hold,
        Mode::Loiter,
        Mode::Auto,
        Mode::Rtl,
        Mode::Guided,
    ];

    /// ArduPilot Rover custom_mode number.
    pub fn custom_mode(self) -> u32 {
        self as u32
    }

    /// The mode for an ArduPilot Rover custom_mode number, `None` for modes
    /// this boat does not have (ACRO 1, STEERING 3, SMART_RTL 12, ...).
    pub fn from_custom_mode(n: u32) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.custom_mode() == n)
    }

    /// Upper-case name as MAVProxy prints it.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Manual => "MANUAL",
            Mode::Hold => "HOLD",
            Mode::Loiter => "LOITER",
            Mode::Auto => "AUTO",
            Mode::Rtl => "RTL",
            Mode::Guided => "GUIDED",
        }
    }

    /// ArduRover's name as QGroundControl's APM plugin spells it
    /// (ArduRoverFirmwarePlugin: "Manual", "Hold", "Loiter", "Auto", "RTL",
    /// "Guided"); QGC compares these literally, so AVAILABLE_MODES carries them.
    pub fn display_name(self) -> &'static str {
        match self {
            Mode::Manual => "Manual",
            Mode::Hold => "Hold",
            Mode::Loiter => "Loiter",
            Mode::Auto => "Auto",
            Mode::Rtl => "RTL",
            Mode::Guided => "Guided",
        }
    }

    /// The mode named `name` (case-insensitive), for the REST API.
    pub fn from_name(name: &str) -> Option<Mode> {
        Mode::ALL
            .into_iter()
            .find(|m| m.name().eq_ignore_ascii_case(name))
    }

    /// True when the mode steers the boat (needs a position estimate).
    pub fn is_autonomous(self) -> bool {
        !matches!(self, Mode::Manual | Mode::Hold)
    }
}

// ----- mode changes -------------------------------------------------------

impl Vehicle {
    /// A position estimate the autonomous modes can steer by.
    pub(super) fn position_ok(&self) -> bool {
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

    pub(super) fn enter_mode(&mut self, t_s: f64, mode: Mode) {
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_mode_numbers_are_ardupilot_rovers() {
        assert_eq!(Mode::Manual.custom_mode(), 0);
        assert_eq!(Mode::Hold.custom_mode(), 4);
        assert_eq!(Mode::Loiter.custom_mode(), 5);
        assert_eq!(Mode::Auto.custom_mode(), 10);
        assert_eq!(Mode::Rtl.custom_mode(), 11);
        assert_eq!(Mode::Guided.custom_mode(), 15);
    }

    #[test]
    fn unknown_custom_mode_is_none() {
        assert_eq!(Mode::from_custom_mode(1), None);
        assert_eq!(Mode::from_custom_mode(12), None);
        assert_eq!(Mode::from_custom_mode(15), Some(Mode::Guided));
    }

    #[test]
    fn names_round_trip() {
        for m in Mode::ALL {
            assert_eq!(Mode::from_name(&m.name().to_lowercase()), Some(m));
        }
    }
}
