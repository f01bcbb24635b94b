//! The vehicle side of the identification manoeuvres ([`crate::ident`]):
//! start, stop, and one open-loop step per tick.

use super::{Mode, Severity, Vehicle, VehicleError};
use crate::ident::{IdentCommand, IdentSequence};

impl Vehicle {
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

    pub(super) fn stop_ident(&mut self, t_s: f64, why: &str) {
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
    pub(super) fn step_ident(&mut self, t_s: f64) {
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
}
