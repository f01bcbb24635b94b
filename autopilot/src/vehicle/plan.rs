//! The active plan: what the reference is (station keeping, a REST
//! trajectory, a GUIDED pursuit, a smooth path through targets), how it is
//! built from the mode and the targets, and the REST trajectory store.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::deps::{self, HoldPoint};
use super::{Mode, Severity, Vehicle, VehicleError};
use crate::guidance::{GuidanceError, Limits, RefSample, Reference, TrajectorySpec};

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
    pub(super) reference: Option<Box<dyn Reference>>,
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

impl Vehicle {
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

    /// One tick of a GUIDED pursuit: towards the velocity target, else the
    /// position target, else to rest; at rest on its point it becomes
    /// station keeping there.
    pub(super) fn step_pursuit(&mut self, t_s: f64) {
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

    pub(super) fn current_pos(&self) -> Option<Vector2<f64>> {
        self.telemetry.observation.estimate.map(|s| s.position())
    }

    /// Position where a new plan starts: the current reference point if one
    /// is being tracked (continuity of position), else the estimate.
    pub(super) fn plan_start(&self, t_s: f64) -> Option<Vector2<f64>> {
        self.reference_at(t_s)
            .map(|r| r.pos_m)
            .or_else(|| self.current_pos())
    }

    pub(super) fn set_plan(&mut self, t_s: f64, kind: PlanKind) {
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

    pub(super) fn build_plan(&mut self, t_s: f64) {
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
}

impl Vehicle {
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
}
