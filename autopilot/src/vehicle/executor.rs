//! The mission executor: AUTO's walk through the stored items (DO items,
//! DO_JUMP, delays, loiters, hold times), reach detection and the current
//! item (MISSION_CURRENT, MISSION_SET_CURRENT).

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::mission::{self, cmd};
use super::plan::{PathTarget, PlanKind};
use super::status::{MissionProgress, MissionState};
use super::{
    EventKind, GeoPoint, MissionError, MissionItem, Mode, Severity, Vehicle, VehicleError, deps,
};

/// Mission execution state in AUTO.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(super) struct MissionRun {
    pub(super) current: u16,
    pub(super) started: bool,
    pub(super) complete: bool,
    /// Station keeping at a loiter item, a waypoint's hold time or a
    /// NAV_DELAY until this time (`Some(inf)` = unlimited).
    pub(super) loiter_until_s: Option<f64>,
    /// DO_JUMP executions so far (reset by a new mission or a mission reset).
    #[serde(default)]
    pub(super) jumps: mission::JumpCounts,
    /// DO items held back by a CONDITION_DELAY: run at this time, s.
    #[serde(default)]
    pub(super) deferred: Option<(f64, Vec<u16>)>,
}

impl Vehicle {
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
}

impl Vehicle {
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
    pub(super) fn build_auto_plan(&mut self, t_s: f64, start: Vector2<f64>) {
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
    pub(super) fn advance_mission(&mut self, t_s: f64) {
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
