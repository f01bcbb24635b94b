//! Failsafes: each one's condition, evaluated every tick, and the one place
//! ([`Vehicle::set_failsafe`]) that records a change, announces it and takes
//! the action (ArduPilot Rover's FS_ACTION / FENCE_ACTION / BATT_FS_LOW_ACT).

use super::{Failsafes, Mode, Severity, Vehicle};
use crate::params::{FailsafeAction, FenceAction, GcsFailsafe};

/// One of the failsafes of [`Failsafes`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Which {
    Gcs,
    Board,
    Sensors,
    Ekf,
    Fence,
    Collision,
    Battery,
}

impl Which {
    /// Its flag in `f`.
    fn flag(self, f: &mut Failsafes) -> &mut bool {
        match self {
            Which::Gcs => &mut f.gcs,
            Which::Board => &mut f.board,
            Which::Sensors => &mut f.sensors,
            Which::Ekf => &mut f.ekf,
            Which::Fence => &mut f.fence,
            Which::Collision => &mut f.collision,
            Which::Battery => &mut f.battery,
        }
    }

    /// What is announced when it clears (`None`: cleared silently).
    fn cleared_text(self) -> Option<&'static str> {
        match self {
            Which::Gcs => Some("GCS failsafe cleared"),
            Which::Board => Some("Board link restored"),
            Which::Sensors => Some("Sensors restored"),
            Which::Ekf => Some("EKF failsafe cleared"),
            Which::Fence => Some("Fence breach cleared"),
            // Unlatched by the user (disarm or a mode change), who knows.
            Which::Collision => None,
            Which::Battery => Some("Battery failsafe cleared"),
        }
    }
}

/// What a failsafe does when it is raised.
pub(super) struct Raised {
    /// The STATUSTEXT (severity CRITICAL).
    text: String,
    /// The mode to go to (`None`: report only).
    mode: Option<Mode>,
}

impl Raised {
    /// Announce `text` and go to `mode` (`None`: report only).
    fn new(text: impl Into<String>, mode: Option<Mode>) -> Self {
        Self {
            text: text.into(),
            mode,
        }
    }
}

/// The mode of an FS_ACTION / BATT_FS_LOW_ACT value: ArduPilot Rover's 0
/// report only, 1 RTL, 2 Hold, 3 SmartRTL-or-RTL (= RTL here), 4
/// SmartRTL-or-Hold (= Hold).
fn action_mode(action: FailsafeAction) -> Option<Mode> {
    match action {
        FailsafeAction::None => None,
        FailsafeAction::Rtl => Some(Mode::Rtl),
        FailsafeAction::Hold => Some(Mode::Hold),
    }
}

/// The mode of a FENCE_ACTION value.
fn fence_mode(action: FenceAction) -> Option<Mode> {
    match action {
        FenceAction::Report => None,
        FenceAction::Rtl => Some(Mode::Rtl),
        FenceAction::Hold => Some(Mode::Hold),
    }
}

impl Vehicle {
    /// Records failsafe `which` as `active`. Only a change does anything:
    /// raised, `raised` (called then, with the vehicle as it is) gives the
    /// text announced once and the mode taken (RTL without a position
    /// estimate falls back to HOLD); cleared, the clear text is announced once.
    pub(super) fn set_failsafe(
        &mut self,
        t_s: f64,
        which: Which,
        active: bool,
        raised: impl FnOnce(&Self) -> Raised,
    ) {
        let flag = which.flag(&mut self.failsafes);
        if *flag == active {
            return;
        }
        *flag = active;
        if !active {
            if let Some(text) = which.cleared_text() {
                self.say(t_s, Severity::Info, text);
            }
            return;
        }
        let Raised { text, mode } = raised(self);
        self.say(t_s, Severity::Critical, text);
        if let Some(m) = mode {
            if m == Mode::Rtl && !self.position_ok() {
                self.enter_mode(t_s, Mode::Hold);
            } else if self.mode != m {
                self.enter_mode(t_s, m);
            }
        }
    }

    /// A failsafe with a configured action: armed, "Failsafe: {what}, RTL"
    /// (or HOLD, or report only) and that mode; disarmed, `disarmed` only.
    fn configured(&self, what: &str, mode: Option<Mode>, disarmed: impl Into<String>) -> Raised {
        if !self.armed {
            return Raised::new(disarmed, None);
        }
        let name = match mode {
            Some(Mode::Rtl) => "RTL",
            Some(Mode::Hold) => "HOLD",
            _ => "report only",
        };
        Raised::new(format!("Failsafe: {what}, {name}"), mode)
    }

    /// Motors neutral at once (by [`Vehicle::reference_at`]), then HOLD when
    /// armed.
    fn hold(&self, text: &str) -> Raised {
        Raised::new(text, self.armed.then_some(Mode::Hold))
    }

    /// Evaluates every failsafe on the observation just taken.
    pub(super) fn update_failsafes(&mut self, t_s: f64) {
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
        self.set_failsafe(t_s, Which::Board, !o.board_alive, |v| {
            v.hold("Failsafe: board lost, motors neutral")
        });
        // Sensors lost (IMU or estimator unusable).
        // Sensor and EKF failsafes start once the estimate was usable
        // (before that, the arming checks keep the motors off).
        if o.nav.usable() && o.estimate.is_some() {
            self.nav_was_usable = true;
        }
        let sensors =
            self.nav_was_usable && o.board_alive && (!o.nav.imu_ok() || o.estimate.is_none());
        self.set_failsafe(t_s, Which::Sensors, sensors, |v| {
            v.hold("Failsafe: sensors lost, motors neutral")
        });
        // Estimate too uncertain (FS_EKF_THRESH as a 1-sigma position, m):
        // HOLD when in an autonomous mode.
        let thresh = self.params.failsafe.ekf_thresh_m;
        let ekf = self.nav_was_usable
            && o.estimate.is_some()
            && o.nav.imu_ok()
            && (!o.nav.usable() || o.nav.position_std_m.is_none_or(|s| s > thresh));
        self.set_failsafe(t_s, Which::Ekf, ekf, |v| {
            Raised::new(
                format!("Failsafe: EKF position uncertainty above {thresh:.2} m, HOLD"),
                (v.armed && v.mode.is_autonomous()).then_some(Mode::Hold),
            )
        });
        // Ground station lost (only after one was seen, as ArduPilot).
        let gcs_enable = self.params.failsafe.gcs_enable;
        let gcs = gcs_enable != GcsFailsafe::Disabled
            && self
                .last_gcs_s
                .is_some_and(|last| t_s - last > self.params.failsafe.timeout_s);
        self.set_failsafe(t_s, Which::Gcs, gcs, |v| {
            let continue_auto =
                gcs_enable == GcsFailsafe::EnabledContinueAuto && v.mode == Mode::Auto;
            if continue_auto {
                Raised::new("Failsafe: GCS lost, continuing", None)
            } else {
                let mode = action_mode(v.params.failsafe.action);
                v.configured("GCS", mode, "Failsafe: GCS lost, continuing")
            }
        });
        // Geofence.
        let fence = self.params.fence.enable
            && pos.is_some_and(|p| self.fence.breached(p, self.params.fence.margin_m));
        if fence && !self.failsafes.fence {
            self.fence_breaches = (self.fence_breaches.0.saturating_add(1), Some(t_s));
        }
        self.set_failsafe(t_s, Which::Fence, fence, |v| {
            v.configured(
                "fence breach",
                fence_mode(v.params.fence.action),
                "Fence breached",
            )
        });
        // Shore collision: latched until disarm or a mode change by the user.
        let collision =
            o.collision || (self.failsafes.collision && self.armed && self.mode == Mode::Hold);
        self.set_failsafe(t_s, Which::Collision, collision, |v| {
            v.hold("Failsafe: collision, motors neutral, HOLD")
        });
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
        // Raised when low for the timer; cleared only disarmed and not low now.
        let active = low || (self.failsafes.battery && (low_now || self.armed));
        self.set_failsafe(t_s, Which::Battery, active, |v| {
            let what = format!(
                "battery low {:.2} V < BATT_LOW_VOLT {:.2} V",
                volts.unwrap_or(f64::NAN),
                fs.batt_low_volt_v
            );
            v.configured(
                &what,
                action_mode(fs.batt_fs_low_act),
                format!("Failsafe: {what}"),
            )
        });
    }

    /// Fence breaches since start and the vehicle time of the latest (FENCE_STATUS).
    pub fn fence_breaches(&self) -> (u16, Option<f64>) {
        self.fence_breaches
    }

    /// GCS heartbeat arrived (resets the GCS failsafe timer).
    pub fn gcs_heartbeat(&mut self, t_s: f64) {
        self.last_gcs_s = Some(t_s);
    }
}
