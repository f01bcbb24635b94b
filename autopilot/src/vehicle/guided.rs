//! GUIDED targets (position, velocity) and MANUAL joystick input.

use nalgebra::Vector2;

use super::{GeoPoint, MAX_RANGE_M, Mode, Severity, Vehicle, VehicleError, deps};

/// Two GUIDED targets closer than this are the same one, m.
pub const SAME_TARGET_M: f64 = 0.01;

/// Two GUIDED velocity targets closer than this are the same one, m/s.
pub const SAME_VELOCITY_M_S: f64 = 0.01;

/// A GUIDED velocity target older than this is dropped and the boat slows
/// to rest, s (ArduPilot Rover's guided timeout).
pub const GUIDED_VEL_TIMEOUT_S: f64 = 3.0;

/// Joystick input older than this is dropped: motors neutral, s.
pub const MANUAL_TIMEOUT_S: f64 = 0.5;

impl Vehicle {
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

    /// Drops a GUIDED velocity target older than [`GUIDED_VEL_TIMEOUT_S`]
    /// (or any after leaving GUIDED); in GUIDED the boat then slows to rest.
    pub(super) fn expire_guided_velocity(&mut self, t_s: f64) {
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
    }
}
