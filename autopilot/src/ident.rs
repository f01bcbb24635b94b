//! Identification manoeuvres: an open-loop thrust sequence that excites the
//! model the controller uses (docs/architecture.md, "Identification
//! manoeuvres"), as in ITTC/IMO manoeuvring trials:
//!
//! 1. surge steps: both thrusters at `IDENT_SURGE_N` levels up to
//!    `IDENT_SURGE_MAX` of the forward limit, `IDENT_STEP_T` each, then a
//!    coast at zero thrust (d11, the quadratic surge damping, thruster lag);
//! 2. turning circles, starboard then port, `IDENT_TURN_T` each, at
//!    `IDENT_ZZ_THR` mean thrust and `IDENT_ZZ_DIFF` differential (yaw,
//!    sway from the turn), then both again with the outer thruster at its
//!    full forward thrust and the same differential: sway and yaw rate at two
//!    speeds keep the linear and quadratic dampings apart (with one speed
//!    the fit trades one for the other, d22 up to +20 %, and a heavily damped
//!    light hull barely sways at all);
//! 3. a zig-zag (20/20 by default): a straight approach of `IDENT_STEP_T`,
//!    then the differential thrust (the "rudder") to starboard until the
//!    heading is `IDENT_ZZ_DEG` to starboard of the approach heading, to port
//!    until it is `IDENT_ZZ_DEG` to port, ... for `IDENT_ZZ_N` switches.
//!
//! The hull is open loop in surge throughout; during the surge steps and
//! the zig-zag approach a heading hold on the differential thrust only
//! (a PD loop on the nominal yaw model, bandwidth [`HOLD_BW_RAD_S`]) keeps
//! the run straight: a real hull with unequal propellers and a hydrodynamic
//! centre aft of the CG is directionally unstable and would otherwise spin
//! up within seconds (the truth boat does, at 0.4 rad/s after 10 s).
//!
//! Pure and clock-free: every call carries the time and the estimate.

use serde::{Deserialize, Serialize};

use crate::model::VesselParams;
use crate::state::wrap_pi;

/// Bandwidth of the heading hold during straight runs, rad/s.
pub const HOLD_BW_RAD_S: f64 = 1.5;

/// Amplitudes and durations of the sequence (IDENT_*, [`crate::params`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentParams {
    /// IDENT_STEP_T: duration of each surge step, of the coast and of the
    /// zig-zag's approach, s, [2, 60].
    pub step_s: f64,
    /// IDENT_SURGE_MAX: largest surge step, fraction of the forward thrust
    /// limit per thruster, [0.1, 1].
    pub surge_max_frac: f64,
    /// IDENT_SURGE_N: number of surge steps, equally spaced up to
    /// IDENT_SURGE_MAX, [1, 6] (rounded).
    pub surge_steps: f64,
    /// IDENT_ZZ_DEG: zig-zag heading change that switches the rudder, deg, [5, 45].
    pub zigzag_deg: f64,
    /// IDENT_ZZ_THR: mean thrust per thruster in zig-zag and turns,
    /// fraction of the forward limit, [0.1, 0.8].
    pub zigzag_thrust_frac: f64,
    /// IDENT_ZZ_DIFF: differential thrust (the rudder): each thruster
    /// +/- this fraction of the forward limit, [0.05, 0.8].
    pub zigzag_diff_frac: f64,
    /// IDENT_ZZ_N: zig-zag rudder switches, [2, 12] (rounded).
    pub zigzag_switches: f64,
    /// IDENT_TURN_T: duration of each turning circle, s, [5, 120].
    pub turn_s: f64,
}

impl Default for IdentParams {
    fn default() -> Self {
        Self {
            step_s: 6.0,
            surge_max_frac: 0.8,
            surge_steps: 3.0,
            zigzag_deg: 20.0,
            zigzag_thrust_frac: 0.4,
            zigzag_diff_frac: 0.3,
            zigzag_switches: 6.0,
            turn_s: 20.0,
        }
    }
}

/// What the sequence is doing (the `ident_phase` column of the flight log).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IdentPhase {
    /// Both thrusters at one surge level.
    SurgeStep,
    /// Zero thrust, the hull coasts down.
    Coast,
    /// Turning circle to starboard.
    TurnStbd,
    /// Turning circle to port.
    TurnPort,
    /// Zig-zag (its straight approach included).
    Zigzag,
}

impl IdentPhase {
    /// The name logged in `ident_phase`.
    pub fn name(self) -> &'static str {
        match self {
            IdentPhase::SurgeStep => "surge_step",
            IdentPhase::Coast => "coast",
            IdentPhase::TurnStbd => "turn_stbd",
            IdentPhase::TurnPort => "turn_port",
            IdentPhase::Zigzag => "zigzag",
        }
    }
}

/// One tick's open-loop command.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentCommand {
    /// Left (port) thrust F1, N.
    pub left_n: f64,
    /// Right (starboard) thrust F2, N.
    pub right_n: f64,
    /// The phase it belongs to.
    pub phase: IdentPhase,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
enum Stage {
    Surge(f64),
    Coast,
    /// Turning circle: direction (+1 starboard) and whether the outer
    /// thruster runs at its full forward thrust.
    Turn(f64, bool),
    Approach,
    Zigzag,
}

/// A half-cycle of the zig-zag that has not reached the switching heading
/// after this many step durations ends the zig-zag (a boat that cannot turn
/// against the current must not run straight forever).
const ZIGZAG_TIMEOUT_STEPS: f64 = 4.0;

/// The running sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentSequence {
    p: IdentParams,
    fwd_max_n: f64,
    rev_max_n: f64,
    /// Heading hold: differential thrust per rad of heading error and per
    /// rad/s of yaw rate, N.
    hold_kp_n: f64,
    hold_kd_n: f64,
    /// Heading the straight runs hold.
    hold_psi_rad: Option<f64>,
    stages: Vec<Stage>,
    stage: usize,
    stage_t0_s: f64,
    /// Zig-zag: approach heading, rudder sign (+1 starboard), switches done.
    psi0_rad: Option<f64>,
    rudder: f64,
    switches: u32,
}

impl IdentSequence {
    /// The sequence for `p`, starting at `t0_s`, for the nominal model
    /// `model` (thrust limits; yaw inertia, damping and thruster spacing
    /// for the heading hold).
    pub fn new(p: IdentParams, t0_s: f64, model: &VesselParams) -> Self {
        // PD on psi with critical damping at HOLD_BW: m33 psi'' + d33 psi' =
        // N, N = (F1 - F2) B / 2 = dF B with F1,2 = base +/- dF.
        let w = HOLD_BW_RAD_S;
        let arm = model.thruster_spacing_m.max(1e-3);
        let hold_kp_n = model.m33_kg_m2 * w * w / arm;
        let hold_kd_n = (2.0 * model.m33_kg_m2 * w - model.d33_n_m_s).max(0.0) / arm;
        let n = p.surge_steps.round().clamp(1.0, 6.0);
        let mut stages: Vec<Stage> = (1..=n as u32)
            .map(|k| Stage::Surge(p.surge_max_frac * f64::from(k) / n))
            .collect();
        stages.extend([
            Stage::Coast,
            Stage::Turn(1.0, false),
            Stage::Turn(-1.0, false),
            Stage::Turn(1.0, true),
            Stage::Turn(-1.0, true),
            Stage::Approach,
            Stage::Zigzag,
            Stage::Coast,
        ]);
        Self {
            p,
            fwd_max_n: model.thrust_fwd_max_n,
            rev_max_n: model.thrust_rev_max_n,
            hold_kp_n,
            hold_kd_n,
            hold_psi_rad: None,
            stages,
            stage: 0,
            stage_t0_s: t0_s,
            psi0_rad: None,
            rudder: 1.0,
            switches: 0,
        }
    }

    /// Nominal duration without the zig-zag (which ends on headings), s.
    pub fn timed_duration_s(&self) -> f64 {
        let n = self.p.surge_steps.round().clamp(1.0, 6.0);
        (n + 3.0) * self.p.step_s + 4.0 * self.p.turn_s
    }

    /// The command at `t_s` with the estimate's heading and yaw rate
    /// `psi_r` (None: no estimate, the rudder holds, no heading hold); None
    /// once the sequence is over.
    pub fn step(&mut self, t_s: f64, psi_r: Option<(f64, f64)>) -> Option<IdentCommand> {
        let psi_rad = psi_r.map(|(p, _)| p);
        if self.hold_psi_rad.is_none() {
            self.hold_psi_rad = psi_rad;
        }
        loop {
            let stage = *self.stages.get(self.stage)?;
            let elapsed = t_s - self.stage_t0_s;
            // Timed stages end on their nominal time (the schedule does not
            // drift with the tick), the zig-zag on a heading.
            let end = match stage {
                Stage::Surge(_) | Stage::Coast | Stage::Approach => {
                    (elapsed >= self.p.step_s).then_some(self.stage_t0_s + self.p.step_s)
                }
                Stage::Turn(..) => {
                    (elapsed >= self.p.turn_s).then_some(self.stage_t0_s + self.p.turn_s)
                }
                Stage::Zigzag => self.zigzag_over(t_s, psi_rad).then_some(t_s),
            };
            let Some(end) = end else {
                return Some(self.command(stage, psi_r));
            };
            self.stage += 1;
            self.stage_t0_s = end;
            if self.stages.get(self.stage) == Some(&Stage::Approach) {
                self.hold_psi_rad = psi_rad;
            }
            if self.stages.get(self.stage) == Some(&Stage::Zigzag) {
                self.psi0_rad = psi_rad;
                self.rudder = 1.0;
                self.switches = 0;
            }
        }
    }

    /// True when the zig-zag is done; switches the rudder at +/- IDENT_ZZ_DEG.
    fn zigzag_over(&mut self, t_s: f64, psi_rad: Option<f64>) -> bool {
        if self.switches >= self.p.zigzag_switches.round() as u32 {
            return true;
        }
        if t_s - self.stage_t0_s > ZIGZAG_TIMEOUT_STEPS * self.p.step_s {
            return true;
        }
        let (Some(psi), Some(psi0)) = (psi_rad, self.psi0_rad.or(psi_rad)) else {
            return false;
        };
        self.psi0_rad = Some(psi0);
        let change = wrap_pi(psi - psi0);
        let target = self.p.zigzag_deg.to_radians();
        if self.rudder * change >= target {
            self.rudder = -self.rudder;
            self.switches += 1;
            // The timeout counts per half-cycle.
            self.stage_t0_s = t_s;
        }
        self.switches >= self.p.zigzag_switches.round() as u32
    }

    /// Differential thrust of the heading hold, N (limited to IDENT_ZZ_DIFF).
    fn hold_n(&self, psi_r: Option<(f64, f64)>) -> f64 {
        let (Some((psi, r)), Some(hold)) = (psi_r, self.hold_psi_rad) else {
            return 0.0;
        };
        let d = -(self.hold_kp_n * wrap_pi(psi - hold) + self.hold_kd_n * r);
        let max = self.p.zigzag_diff_frac * self.fwd_max_n;
        d.clamp(-max, max)
    }

    fn command(&self, stage: Stage, psi_r: Option<(f64, f64)>) -> IdentCommand {
        let f = self.fwd_max_n;
        let base = self.p.zigzag_thrust_frac * f;
        let diff = self.p.zigzag_diff_frac * f;
        let (l, r, phase) = match stage {
            Stage::Surge(frac) => {
                let h = self.hold_n(psi_r);
                (frac * f + h, frac * f - h, IdentPhase::SurgeStep)
            }
            Stage::Coast => (0.0, 0.0, IdentPhase::Coast),
            // F1 > F2 turns to starboard (yaw moment (F1 - F2) B / 2, eq. 3).
            Stage::Turn(s, full) => {
                let base = if full { f - diff } else { base };
                (
                    base + s * diff,
                    base - s * diff,
                    if s > 0.0 {
                        IdentPhase::TurnStbd
                    } else {
                        IdentPhase::TurnPort
                    },
                )
            }
            Stage::Approach => {
                let h = self.hold_n(psi_r);
                (base + h, base - h, IdentPhase::Zigzag)
            }
            Stage::Zigzag => (
                base + self.rudder * diff,
                base - self.rudder * diff,
                IdentPhase::Zigzag,
            ),
        };
        let clamp = |x: f64| x.clamp(-self.rev_max_n, self.fwd_max_n);
        IdentCommand {
            left_n: clamp(l),
            right_n: clamp(r),
            phase,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> VesselParams {
        VesselParams {
            thrust_fwd_max_n: 100.0,
            thrust_rev_max_n: 50.0,
            ..VesselParams::default()
        }
    }

    fn seq() -> IdentSequence {
        IdentSequence::new(IdentParams::default(), 0.0, &model())
    }

    #[test]
    fn surge_steps_rise_then_coast_then_turn_both_ways() {
        let mut s = seq();
        let at = |s: &mut IdentSequence, t: f64| s.step(t, Some((0.0, 0.0))).unwrap();
        let c = at(&mut s, 1.0);
        assert_eq!(c.phase, IdentPhase::SurgeStep);
        assert!((c.left_n - 0.8 * 100.0 / 3.0).abs() < 1e-9 && c.left_n == c.right_n);
        assert!((at(&mut s, 13.0).left_n - 80.0).abs() < 1e-9);
        assert_eq!(at(&mut s, 19.0).left_n, 0.0);
        let stbd = at(&mut s, 25.0);
        assert_eq!(stbd.phase, IdentPhase::TurnStbd);
        assert!(stbd.left_n > stbd.right_n);
        let port = at(&mut s, 45.0);
        assert_eq!(port.phase, IdentPhase::TurnPort);
        assert!(port.left_n < port.right_n);
        // The second pair: outer thruster at its full 100 N, the inner
        // 2 x IDENT_ZZ_DIFF (0.3) below it.
        let stbd = at(&mut s, 65.0);
        assert_eq!(stbd.phase, IdentPhase::TurnStbd);
        assert!((stbd.left_n - 100.0).abs() < 1e-9 && (stbd.right_n - 40.0).abs() < 1e-9);
        let port = at(&mut s, 85.0);
        assert_eq!(port.phase, IdentPhase::TurnPort);
        assert!((port.right_n - 100.0).abs() < 1e-9 && (port.left_n - 40.0).abs() < 1e-9);
        assert_eq!(at(&mut s, 105.0).phase, IdentPhase::Zigzag);
    }

    #[test]
    fn zigzag_switches_at_the_heading_change_and_ends() {
        let mut s = seq();
        let t_zz = 3.0 * 6.0 + 6.0 + 80.0 + 6.0; // steps, coast, turns, approach
        let psi0 = 1.0;
        assert_eq!(
            s.step(t_zz - 1.0, Some((psi0, 0.0))).unwrap().phase,
            IdentPhase::Zigzag
        );
        let c = s.step(t_zz + 0.01, Some((psi0, 0.0))).unwrap();
        assert!(c.left_n > c.right_n, "first rudder to starboard");
        // 19 deg to starboard: still starboard; 20 deg: port.
        let c = s
            .step(t_zz + 1.0, Some((psi0 + 19f64.to_radians(), 0.0)))
            .unwrap();
        assert!(c.left_n > c.right_n);
        let c = s
            .step(t_zz + 1.1, Some((psi0 + 20.01f64.to_radians(), 0.0)))
            .unwrap();
        assert!(c.left_n < c.right_n, "switched to port at +20 deg");
        let mut t = t_zz + 1.2;
        for k in 1..6 {
            let sign = if k % 2 == 1 { -1.0 } else { 1.0 };
            s.step(t, Some((psi0 + sign * 20.01f64.to_radians(), 0.0)));
            t += 1.0;
        }
        assert_eq!(
            s.step(t, Some((psi0, 0.0))).unwrap().phase,
            IdentPhase::Coast
        );
        assert!(
            s.step(t + 6.1, Some((psi0, 0.0))).is_none(),
            "over after the coast"
        );
    }

    #[test]
    fn a_zigzag_that_cannot_turn_times_out() {
        let mut s = seq();
        let mut t = 0.0;
        let mut last = IdentPhase::SurgeStep;
        let mut coast_at = None;
        while let Some(c) = s.step(t, Some((0.0, 0.0))) {
            if last == IdentPhase::Zigzag && c.phase == IdentPhase::Coast {
                coast_at = Some(t);
            }
            last = c.phase;
            t += 0.1;
        }
        // Approach from 104 s, zig-zag from 110 s, no switch in 4 steps of 6 s.
        let coast_at = coast_at.expect("the zig-zag ends");
        assert!(
            (coast_at - 134.0).abs() < 0.25,
            "zig-zag ended at {coast_at} s"
        );
    }

    #[test]
    fn straight_runs_hold_the_heading_with_differential_thrust_only() {
        let mut s = seq();
        s.step(0.0, Some((0.5, 0.0)));
        // Turned 0.1 rad to starboard: push the starboard thruster harder.
        let c = s.step(1.0, Some((0.6, 0.0))).unwrap();
        assert!(c.right_n > c.left_n);
        let mean = 0.5 * (c.left_n + c.right_n);
        assert!(
            (mean - 0.8 * 100.0 / 3.0).abs() < 1e-9,
            "surge stays open loop"
        );
        // On heading, at rest: no differential.
        let c = s.step(2.0, Some((0.5, 0.0))).unwrap();
        assert_eq!(c.left_n, c.right_n);
    }

    #[test]
    fn commands_stay_within_the_thruster_limits() {
        let p = IdentParams {
            surge_max_frac: 1.0,
            zigzag_thrust_frac: 0.8,
            zigzag_diff_frac: 0.8,
            ..IdentParams::default()
        };
        let mut s = IdentSequence::new(p, 0.0, &model());
        let mut t = 0.0;
        while let Some(c) = s.step(t, Some((0.3 * t, 0.3))) {
            for f in [c.left_n, c.right_n] {
                assert!((-50.0..=100.0).contains(&f), "{f} N at t {t}");
            }
            t += 0.02;
        }
        assert!(t > s.timed_duration_s());
    }
}
